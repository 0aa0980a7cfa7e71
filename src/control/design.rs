//! A PID from the plant alone, placed on the *sampled* loop (`fracaxis design`).
//!
//! The rule: the loop as it runs — the PID as [`super::Law`] discretises it,
//! `C(x) = K_p + K_d (1 − x)/T_s + K_i T_s/(1 − x)` with `x = e^{−jωT_s}`, on the exact
//! zero-order-hold plant with `[drive].torque_apply`'s delay `x^d` ([`SampledLoop`]) — must cross
//! 0 dB at the requested `ω_c` with the requested phase margin `P`:
//!
//! `L(e^{jω_cT_s}) = C · G · x^d = e^{j(P − 180°)}`.
//!
//! The integral corner is tied to the crossover by a stated ratio, `K_i = K_p · ω_c / r` (r = 100
//! by default: the integral's phase lag at ω_c stays small, and the PID's zeros far enough apart
//! for the ρ rule). Then `C = K_p A + K_d B` with
//! `A = 1 + (ω_c/r) T_s/(1 − x)` and `B = (1 − x)/T_s`, linear in the two real unknowns
//! K_p, K_d: one complex equation, two real ones, solved exactly. A request that needs
//! K_p ≤ 0 or K_d < 0 (too much phase asked at that frequency, or a crossover beyond what a PID
//! can reach) is refused with the gains it would need.
//!
//! Without a crossover the rule takes the fastest one (on a log scan up to the Nyquist frequency,
//! refined by bisection) whose design is sampled-stable, crosses 0 dB once there, and keeps the
//! sampled peak sensitivity M_s within the given bound (the gain gate's `[safety].max_sensitivity`)
//! and, when a ρ is given, leaves the PID's zeros real with ρ < ρ_max so the ρ rule applies (at
//! high crossovers the phase margin is bought by K_d alone and K_p falls towards 0) and gives a
//! C_H and a C_L that the daemon's gain gate ([`super::gate::gate`]) admits with the spec's
//! memory — so that every design it returns can run. With [`DesignSpec::rho_fallback`] a
//! crossover also passes when another ρ gives an admitted pair ([`admitted_rho`]), as
//! `fracaxis design` falls back at an explicit crossover; the ρ given is kept unless the
//! fallback buys more than [`FALLBACK_GAIN`] times its crossover (a fallback ρ near 1 makes
//! C_H and C_L hardly fractional). Without it a torque filter whose lag has ρ = 4 refused at
//! every useful crossover drove the scan down to ≈ 1 rad/s (config/pid-notch.toml).
//!
//! Every design is verified by [`SampledLoop::report`]: the reported crossover and phase margin
//! are those asked for (to the report's own accuracy), or the design is refused.
//!
//! A torque filter after the law (`[controller.filter]`, [`DesignSpec::filter`]) is part of the
//! loop placed: `L = C·F·G·x^d`, so the crossover and margin asked for are the filtered loop's.
//! So is `[plant]`'s transport delay and compliant load ([`DesignSpec::dynamics`]). The rule
//! does not yet propose a notch for the load's resonance.
//!
//! Pure computation, offline.

use std::f64::consts::PI;

use num_complex::Complex64;
use thiserror::Error;

use super::filter::FilterSpec;
use super::gains::{Criterion, Gains, PidGains, TuneSpec};
use super::gate::{gate, LoopTiming};
use super::sampled::{SampledError, SampledLoop, SampledReport};
use super::tuning::{rho_max, tune};
use crate::plant::dynamics::PlantDynamics;
use crate::plant::Plant;

/// Why no PID could be designed.
#[derive(Debug, Error, PartialEq)]
pub enum DesignError {
    /// The loop could not be built (plant, period).
    #[error("{0}")]
    Loop(#[from] SampledError),
    /// A request outside what the rule can give.
    #[error("{0}")]
    Request(String),
}

/// What to design.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DesignSpec {
    /// The sampled loop's gain crossover, rad/s; `None`: the fastest admissible (module doc).
    pub crossover: Option<f64>,
    /// The phase margin at that crossover, degrees.
    pub phase_margin_deg: f64,
    /// r in `K_i = K_p ω_c / r` (default 100: with r = 30 the PID's zeros lie less than
    /// ρ² = 16 apart at a 60° margin, and ρ = 4 cannot follow).
    pub corner_ratio: f64,
    /// The largest sampled M_s the automatic crossover may give.
    pub max_sensitivity: f64,
    /// The automatic crossover also keeps the ρ rule applicable with this ρ (real PID zeros and
    /// ρ < ρ_max), and its C_H and C_L admitted by the gain gate, so that they can follow.
    pub rho: Option<f64>,
    /// Taps of C_H's and C_L's half-order filters (`[controller].memory`), for the gate's verdict
    /// on them; used only with `rho`.
    pub memory: usize,
    /// With `rho`: the automatic crossover also accepts a design whose C_H and C_L the gate
    /// refuses at `rho` when another ρ in (1, ρ_max) gives an admitted pair ([`admitted_rho`]) —
    /// the fallback `fracaxis design` makes at an explicit crossover when no `--rho` is given —
    /// and takes it when it is more than [`FALLBACK_GAIN`] times faster than with `rho`.
    pub rho_fallback: bool,
    /// `[plant]`'s transport delay and compliant load: part of the loop the PID is placed on.
    pub dynamics: PlantDynamics,
    /// The torque filter after the law (`[controller.filter]`): part of the loop the PID is
    /// placed on, so the margin asked for is the filtered loop's.
    pub filter: FilterSpec,
}

impl Default for DesignSpec {
    fn default() -> Self {
        Self {
            crossover: None,
            phase_margin_deg: 50.0,
            corner_ratio: 100.0,
            max_sensitivity: 2.0,
            rho: None,
            memory: 6,
            rho_fallback: false,
            dynamics: PlantDynamics::RIGID,
            filter: FilterSpec::NONE,
        }
    }
}

/// A designed PID and its sampled loop's figures.
#[derive(Debug, Clone, PartialEq)]
pub struct Designed {
    /// The gains.
    pub gains: PidGains,
    /// The crossover placed, rad/s.
    pub crossover: f64,
    /// The phase margin placed, degrees.
    pub phase_margin_deg: f64,
    /// The sampled loop's report (stability, margins, M_s).
    pub report: SampledReport,
}

/// The PID whose sampled loop crosses 0 dB at `wc` with phase margin `pm_deg` (module doc),
/// without verification.
pub fn pid_at(
    plant: &Plant,
    period: f64,
    torque_delay: usize,
    wc: f64,
    pm_deg: f64,
    corner_ratio: f64,
) -> Result<PidGains, DesignError> {
    pid_at_filtered(
        plant,
        period,
        torque_delay,
        wc,
        pm_deg,
        corner_ratio,
        &FilterSpec::NONE,
        &PlantDynamics::RIGID,
    )
}

/// [`pid_at`] on the loop with the torque filter `filter` after the law and `[plant]`'s
/// `dynamics` (transport delay, compliant load) in `G`: `L = C·F·G·x^d`.
#[allow(clippy::too_many_arguments)] // the loop's parts, each named as the module doc names it
pub fn pid_at_filtered(
    plant: &Plant,
    period: f64,
    torque_delay: usize,
    wc: f64,
    pm_deg: f64,
    corner_ratio: f64,
    filter: &FilterSpec,
    dynamics: &PlantDynamics,
) -> Result<PidGains, DesignError> {
    let nyquist = PI / period;
    if !(wc.is_finite() && wc > 0.0 && wc < nyquist) {
        return Err(DesignError::Request(format!(
            "the crossover must lie in (0, π/T_s = {nyquist:.4}) rad/s, got {wc}"
        )));
    }
    check_request(pm_deg, corner_ratio, None)?;
    // F(x)·G(x)·x^d, read off the project's sampled loop with a unit gain.
    let unit = Gains::Pid(PidGains {
        kp: 1.0,
        ki: 0.0,
        kd: 0.0,
    });
    let g = SampledLoop::new(&unit, plant, period, 1, torque_delay)?
        .with_filter(filter)?
        .with_dynamics(dynamics)?
        .open_loop(wc);
    let target = Complex64::from_polar(1.0, (pm_deg - 180.0).to_radians()) / g;
    let x = Complex64::from_polar(1.0, -wc * period);
    let wi = wc / corner_ratio;
    let a = 1.0 + wi * period / (1.0 - x);
    let b = (1.0 - x) / period;
    let det = a.re * b.im - a.im * b.re;
    let kp = (target.re * b.im - target.im * b.re) / det;
    let kd = (a.re * target.im - a.im * target.re) / det;
    if !(kp > 0.0 && kd >= 0.0 && kp.is_finite() && kd.is_finite()) {
        return Err(DesignError::Request(format!(
            "a crossover at {wc:.4} rad/s with {pm_deg}° of phase margin needs K_p = {kp:.4e}, \
             K_d = {kd:.4e}: a PID must have K_p > 0 and K_d ≥ 0 (ask for a lower crossover or \
             less phase margin)"
        )));
    }
    Ok(PidGains {
        kp,
        ki: kp * wi,
        kd,
    })
}

/// The phase margin in (0°, 90°), the corner ratio above 1 and ρ (where given) above 1: what
/// no crossover can change, refused before any is tried.
fn check_request(pm_deg: f64, corner_ratio: f64, rho: Option<f64>) -> Result<(), DesignError> {
    if !(pm_deg.is_finite() && pm_deg > 0.0 && pm_deg < 90.0) {
        return Err(DesignError::Request(format!(
            "the phase margin must lie in (0°, 90°), got {pm_deg}°"
        )));
    }
    if !(corner_ratio.is_finite() && corner_ratio > 1.0) {
        return Err(DesignError::Request(format!(
            "the integral corner ratio must be > 1, got {corner_ratio}"
        )));
    }
    if let Some(rho) = rho.filter(|r| !(r.is_finite() && *r > 1.0)) {
        return Err(DesignError::Request(format!(
            "ρ must lie in (1, ρ_max) for the ρ rule, got {rho}"
        )));
    }
    Ok(())
}

/// Design at `wc` and verify on the sampled loop's report: stable, and its (smallest-margin)
/// crossover is the one placed.
fn verified(
    plant: &Plant,
    period: f64,
    torque_delay: usize,
    wc: f64,
    spec: &DesignSpec,
) -> Result<Designed, DesignError> {
    let gains = pid_at_filtered(
        plant,
        period,
        torque_delay,
        wc,
        spec.phase_margin_deg,
        spec.corner_ratio,
        &spec.filter,
        &spec.dynamics,
    )?;
    let report = SampledLoop::new(&Gains::Pid(gains), plant, period, 1, torque_delay)?
        .with_filter(&spec.filter)?
        .with_dynamics(&spec.dynamics)?
        .report();
    if !report.stable {
        return Err(DesignError::Request(format!(
            "the PID placed at {wc:.4} rad/s, {}° (kp {:.4e}, ki {:.4e}, kd {:.4e}) gives an \
             unstable sampled loop ({})",
            spec.phase_margin_deg,
            gains.kp,
            gains.ki,
            gains.kd,
            report.spectral_radius_text()
        )));
    }
    let same = report
        .crossover
        .is_some_and(|w| (w - wc).abs() <= 1e-6 * wc)
        && report
            .phase_margin_deg
            .is_some_and(|p| (p - spec.phase_margin_deg).abs() <= 1e-3);
    if !same {
        return Err(DesignError::Request(format!(
            "the PID placed at {wc:.4} rad/s, {}° has another 0 dB crossover with a smaller \
             margin ({:?} rad/s, {:?}°)",
            spec.phase_margin_deg, report.crossover, report.phase_margin_deg
        )));
    }
    Ok(Designed {
        gains,
        crossover: wc,
        phase_margin_deg: spec.phase_margin_deg,
        report,
    })
}

/// The PID of the rule (module documentation) for this plant, period and torque delay.
pub fn design_pid(
    plant: &Plant,
    period: f64,
    torque_delay: usize,
    spec: &DesignSpec,
) -> Result<Designed, DesignError> {
    check_request(spec.phase_margin_deg, spec.corner_ratio, spec.rho)?;
    if let Some(wc) = spec.crossover {
        return verified(plant, period, torque_delay, wc, spec);
    }
    if !spec.rho_fallback {
        return fastest(plant, period, torque_delay, spec, false);
    }
    // ρ as given where that costs at most a factor FALLBACK_GAIN of crossover; else the
    // fastest crossover with the ρ it falls back to.
    let loose = fastest(plant, period, torque_delay, spec, true)?;
    match fastest(plant, period, torque_delay, spec, false) {
        Ok(strict) if strict.crossover * FALLBACK_GAIN >= loose.crossover => Ok(strict),
        _ => Ok(loose),
    }
}

/// With [`DesignSpec::rho_fallback`], the automatic crossover keeps the ρ given unless another
/// ρ admits a crossover more than this factor faster.
pub const FALLBACK_GAIN: f64 = 2.0;

/// The fastest admissible crossover (module documentation); `fallback`: a crossover also
/// passes when [`admitted_rho`] finds a ρ for it.
fn fastest(
    plant: &Plant,
    period: f64,
    torque_delay: usize,
    spec: &DesignSpec,
    fallback: bool,
) -> Result<Designed, DesignError> {
    let timing = LoopTiming {
        period,
        memory: spec.memory,
        torque_delay,
        filter: spec.filter,
        dynamics: spec.dynamics,
    };
    let ok = |wc: f64| {
        verified(plant, period, torque_delay, wc, spec)
            .ok()
            .filter(|d| d.report.ms <= spec.max_sensitivity)
            .filter(|d| {
                spec.rho.is_none_or(|rho| {
                    (rho_max(&d.gains).is_ok_and(|m| rho < m)
                        && fractional_admitted(&d.gains, rho, plant, timing, spec.max_sensitivity))
                        || (fallback
                            && admitted_rho(&d.gains, plant, timing, spec.max_sensitivity)
                                .is_some())
                })
            })
    };
    let nyquist = PI / period;
    let n = 120;
    let at = |i: usize| nyquist * 1e-3 * (0.999e3f64).powf(i as f64 / n as f64);
    let best = (0..=n).rev().find_map(|i| ok(at(i)).map(|d| (i, d)));
    let Some((i, mut d)) = best else {
        return Err(DesignError::Request(format!(
            "no crossover below π/T_s gives a stable sampled loop with {}° of phase margin and \
             M_s ≤ {}{}",
            spec.phase_margin_deg,
            spec.max_sensitivity,
            spec.rho.map_or(String::new(), |r| format!(
                " and a ρ rule with ρ = {r} whose C_H and C_L the gain gate admits (memory {})",
                spec.memory
            ))
        )));
    };
    if i < n {
        let (mut lo, mut hi) = (at(i), at(i + 1));
        for _ in 0..40 {
            let mid = (lo * hi).sqrt();
            match ok(mid) {
                Some(m) => {
                    lo = mid;
                    d = m;
                }
                None => hi = mid,
            }
        }
    }
    Ok(d)
}

/// Whether the ρ rule's C_H and C_L from `pid` with `rho` both pass the gain gate.
pub fn fractional_admitted(
    pid: &PidGains,
    rho: f64,
    plant: &Plant,
    timing: LoopTiming,
    max_sensitivity: f64,
) -> bool {
    [Criterion::High, Criterion::Low]
        .into_iter()
        .all(|criterion| {
            tune(&TuneSpec {
                pid: *pid,
                rho,
                criterion,
            })
            .is_ok_and(|g| gate(&Gains::Piidd(g), plant, timing, max_sensitivity).is_ok())
        })
}

/// A ρ for `pid` whose C_H and C_L both pass the gain gate: of ρ = 4 (the paper's) and a scan
/// of (1, ρ_max) the largest admitted, or `None` when none is (or the PID's zeros are complex).
pub fn admitted_rho(
    pid: &PidGains,
    plant: &Plant,
    timing: LoopTiming,
    max_sensitivity: f64,
) -> Option<f64> {
    let top = rho_max(pid).ok()?;
    let n = 24;
    std::iter::once(4.0)
        .filter(|&r| r < top)
        .chain((1..n).rev().map(|i| {
            // Two decimals (rounded down), so the figure printed is the one judged.
            let r = 1.0 + (top - 1.0) * i as f64 / n as f64;
            (r * 100.0).floor() / 100.0
        }))
        .filter(|&r| r > 1.0 && r < top)
        .find(|&r| fractional_admitted(pid, r, plant, timing, max_sensitivity))
}

#[cfg(test)]
mod tests {
    use super::*;

    const PAPER: Plant = Plant {
        inertia: 1.04e-3,
        damping: 1.45e-3,
    };

    #[test]
    fn the_placed_crossover_and_margin_are_the_reports() {
        for (wc, pm, d) in [(30.0, 60.0, 0), (60.0, 45.0, 0), (20.0, 50.0, 1)] {
            let spec = DesignSpec {
                crossover: Some(wc),
                phase_margin_deg: pm,
                ..DesignSpec::default()
            };
            let got = design_pid(&PAPER, 0.006, d, &spec).unwrap();
            assert!((got.report.crossover.unwrap() - wc).abs() < 1e-6 * wc);
            assert!((got.report.phase_margin_deg.unwrap() - pm).abs() < 1e-3);
            assert!((got.gains.ki - got.gains.kp * wc / spec.corner_ratio).abs() < 1e-12);
        }
    }

    #[test]
    fn the_automatic_crossover_is_the_fastest_within_the_bound() {
        let spec = DesignSpec::default();
        let d = design_pid(&PAPER, 0.006, 0, &spec).unwrap();
        assert!(d.report.ms <= 2.0, "{:?}", d.report);
        // With a ρ, the fractional designs the automatic crossover gives pass the gate too.
        let with_rho = DesignSpec {
            rho: Some(4.0),
            corner_ratio: 100.0,
            ..spec
        };
        let t = LoopTiming {
            period: 0.006,
            memory: 6,
            torque_delay: 0,
            filter: crate::control::FilterSpec::NONE,
            dynamics: PlantDynamics::RIGID,
        };
        let d4 = design_pid(&PAPER, 0.006, 0, &with_rho).unwrap();
        assert!(fractional_admitted(&d4.gains, 4.0, &PAPER, t, 2.0));
        let faster = DesignSpec {
            crossover: Some(d.crossover * 1.01),
            ..spec
        };
        let f = design_pid(&PAPER, 0.006, 0, &faster);
        assert!(f.is_err() || f.unwrap().report.ms > 2.0);
    }

    #[test]
    fn impossible_requests_are_refused() {
        let spec = DesignSpec {
            crossover: Some(600.0),
            ..DesignSpec::default()
        };
        assert!(design_pid(&PAPER, 0.006, 0, &spec).is_err());
    }
}
