//! The identification move's plan (`fracaxis ctl identify`): a [`Multisine`] position reference
//! around the current position, chosen from the running loop and checked against the axis'
//! limits before it reaches the real-time loop.
//!
//! The rule, with the plant model `[plant]` (J, B) and the gains in force:
//! - **Band**: log-spaced over `[ω_lo, ω_hi]` with ω_hi = min(1.5 ω_c, π/(10 T_s)) — around the
//!   loop's continuous gain crossover ω_c and at least 20 samples per period — and
//!   ω_lo = max(ω_c/20, 4π/(T − 2 t_f)): well below the crossover (where the damping B shows:
//!   B/J is the plant's corner), yet two whole periods of the slowest component in the steady
//!   part of the move. [`COMPONENTS`] components, equal speed amplitudes, Schroeder phases.
//! - **Duration** T ([`DEFAULT_DURATION`] s by default) with fades t_f = min(1 s, T/8) at both
//!   ends: the reference starts and ends at rest at the current position.
//! - **Torque**: the plant model's torque to follow the reference, max |J θ_ref'' + B θ_ref'|
//!   over the move, must stay within [`MAX_TORQUE_SHARE`] of the torque limit (the smaller of
//!   `[controller].torque_limit` and the drive's rated torque): the model may be off by tens of
//!   percent (that is why one identifies) and the feedback adds its share. The default
//!   amplitude is the largest that keeps it within [`DEFAULT_TORQUE_SHARE`], at most
//!   [`DEFAULT_MAX_AMPLITUDE`] rad; an explicit amplitude over the limit is refused with the
//!   figures and the largest amplitude that would pass.
//! - **Travel and speed**: the reference stays within ±amplitude of the current position (its
//!   peak excursion is the amplitude), at most [`MAX_AMPLITUDE`] rad; its peak speed must stay
//!   within half of `[safety].max_speed`.
//!
//! - **A given band** (`--band W1:W2`): 0 < W1 < W2 ≤ [`BAND_TOP_SHARE`]·π/T_s, W1 at least
//!   two periods in the steady part (4π/(T − 2 t_f)); otherwise refused with the figures.
//!
//! **Torque excitation** ([`plan_torque`], `fracaxis ctl bode --excite torque`): the same band,
//! duration, fades, components and phases, every component of the same torque amplitude
//! ([`Multisine::flat`]: the plant's 1/(Jω²) already favours the low lines), the multisine in N·m added to the torque command after the
//! law (before the host torque limit: [`crate::servo`]) while the reference is held. Its peak
//! (the amplitude) must stay within [`MAX_TORQUE_SHARE`] of the torque limit (default
//! [`DEFAULT_TORQUE_SHARE`]); the speed it drives, bounded by the sum over the components of
//! a_i ω_i |P·S|(jω_i) (P the `[plant]` model, S = 1/(1 + C·P) with the gains in force: the
//! loop answers a torque at the plant's input with P·S), must stay within half of
//! `[safety].max_speed`, and the excursion it drives off the held reference, bounded by Σ a_i
//! |P·S| — the axis' following error — within half of `[safety].following_error_limit` (so the
//! measurement does not end in a following-error fault): the default amplitude is lowered to
//! meet both, an explicit one over either is refused with the largest that passes. The
//! excursion bound is in the plan (the soft travel limits are checked with it).
//!
//! Pure computation outside the RT thread; the plan is `Copy` and crosses the request ring.

use serde::{Deserialize, Serialize};

use crate::control::freq::{controller_response, loop_figures, plant_response};
use crate::control::Gains;
use crate::plant::Plant;
use crate::trajectory::{Multisine, Peaks};

/// Sine components of the reference.
pub const COMPONENTS: usize = 12;
/// Default duration, s.
pub const DEFAULT_DURATION: f64 = 12.0;
/// The default amplitude keeps the model torque within this share of the torque limit.
pub const DEFAULT_TORQUE_SHARE: f64 = 0.25;
/// Any amplitude must keep the model torque within this share of the torque limit.
pub const MAX_TORQUE_SHARE: f64 = 0.5;
/// The default amplitude is at most this, rad.
pub const DEFAULT_MAX_AMPLITUDE: f64 = 2.0;
/// No amplitude above this, rad.
pub const MAX_AMPLITUDE: f64 = 50.0;
/// Duration bounds, s.
pub const DURATION_RANGE: (f64, f64) = (2.0, 600.0);
/// A band given (`--band`) tops out at this share of the Nyquist frequency π/T_s.
pub const BAND_TOP_SHARE: f64 = 0.5;

/// What the axis allows, from the configuration and the drive.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct IdentifyLimits {
    /// The model, `[plant]`.
    pub plant: Plant,
    /// T_s, s.
    pub period: f64,
    /// The torque limit, N·m: min(`[controller].torque_limit`, rated torque).
    pub torque_limit: f64,
    /// `[safety].max_speed`, rad/s.
    pub max_speed: f64,
    /// `[safety].following_error_limit`, rad (a torque excitation moves the axis off its held
    /// reference: that excursion is its following error).
    pub following_error_limit: f64,
}

impl IdentifyLimits {
    /// The limits of `config`'s axis with the model `plant`, without a drive to ask: the torque
    /// limit min(`[controller].torque_limit`, `[drive].rated_torque`) (the daemon's also heeds
    /// the drive's 0x6072, read at bring-up), `[safety].max_speed` and `following_error_limit`.
    pub fn of_config(config: &crate::config::Config, plant: Plant) -> Self {
        let rated = config.drive.rated_torque;
        IdentifyLimits {
            plant,
            period: config.controller.period,
            torque_limit: config
                .controller
                .torque_limit
                .map_or(rated, |l| l.min(rated)),
            max_speed: config.safety.max_speed,
            following_error_limit: config.safety.following_error_limit,
        }
    }
}

/// What the operator asks for (all optional).
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct IdentifySpec {
    /// Peak excursion, rad.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub amplitude: Option<f64>,
    /// Duration, s.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub duration: Option<f64>,
    /// Keep recording at least this long from the start, s (default: the duration).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub record: Option<f64>,
    /// The excitation (default: the reference).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub excite: Option<Excite>,
    /// The band `[W1, W2]`, rad/s, instead of the rule's.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub band: Option<[f64; 2]>,
}

/// The plan, as the socket reports it.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct IdentifyPlan {
    /// Peak excursion around the current position, rad.
    pub amplitude: f64,
    /// Duration, s.
    pub duration: f64,
    /// Fade-in and fade-out time, s.
    pub fade: f64,
    /// Lowest and highest frequency, rad/s.
    pub band: [f64; 2],
    /// Number of sines.
    pub components: usize,
    /// The loop's gain crossover with `[plant]` and the gains in force, rad/s.
    pub crossover: f64,
    /// max |J θ_ref'' + B θ_ref'| with `[plant]`, N·m.
    pub peak_torque: f64,
    /// The torque limit it is checked against, N·m.
    pub torque_limit: f64,
    /// max |θ_ref'|, rad/s (a torque excitation: the bound of θ' by [plant] and the loop).
    pub peak_speed: f64,
    /// Which excitation (absent in a reply of an older daemon: the reference).
    #[serde(default)]
    pub excite: Excite,
    /// The largest excursion around the starting position, rad: the amplitude for the
    /// reference; for a torque excitation the bound Σ a_i |P·S|(ω_i) by [plant] and the loop.
    #[serde(default)]
    pub excursion: f64,
}

/// Where the multisine goes.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Excite {
    /// The position reference (`ctl identify`), amplitude in rad.
    #[default]
    Reference,
    /// The torque command, after the law and before the host torque limit, the reference
    /// held; amplitude in N·m.
    Torque,
}

impl std::str::FromStr for Excite {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        match s {
            "reference" => Ok(Excite::Reference),
            "torque" => Ok(Excite::Torque),
            other => Err(format!(
                "the excitation is `reference` or `torque`, not {other:?}"
            )),
        }
    }
}

impl Excite {
    /// Its word on the command line and the wire.
    pub fn word(self) -> &'static str {
        match self {
            Excite::Reference => "reference",
            Excite::Torque => "torque",
        }
    }
}

/// The duration, fade, crossover and band of a plan (shared by both excitations): the rule of
/// the module doc, or `spec.band` checked.
fn timing(
    gains: &Gains,
    limits: &IdentifyLimits,
    spec: &IdentifySpec,
) -> Result<(f64, f64, f64, f64, f64), String> {
    let duration = spec.duration.unwrap_or(DEFAULT_DURATION);
    let (d_lo, d_hi) = DURATION_RANGE;
    if !(duration.is_finite() && (d_lo..=d_hi).contains(&duration)) {
        return Err(format!(
            "identify duration must be {d_lo} … {d_hi} s, got {duration}"
        ));
    }
    if let Some(r) = spec.record {
        if !(r.is_finite() && (0.0..=3600.0).contains(&r)) {
            return Err(format!("identify record must be 0 … 3600 s, got {r}"));
        }
    }
    let crossover = loop_figures(gains, &limits.plant)
        .map_err(|e| format!("no crossover of the loop to place the band around: {e}"))?
        .crossover;
    let fade = (duration / 8.0).min(1.0);
    let slowest = 4.0 * std::f64::consts::PI / (duration - 2.0 * fade);
    let (w_lo, w_hi) = match spec.band {
        None => {
            let w_hi = (1.5 * crossover).min(std::f64::consts::PI / (10.0 * limits.period));
            let w_lo = (crossover / 20.0).max(slowest);
            if w_lo >= w_hi {
                return Err(format!(
                    "a {duration} s move cannot hold two periods of its slowest sine below the band's top \
                     ({w_hi:.3} rad/s, crossover {crossover:.3} rad/s): make it longer"
                ));
            }
            (w_lo, w_hi)
        }
        Some([lo, hi]) => {
            let top = BAND_TOP_SHARE * std::f64::consts::PI / limits.period;
            if !(lo.is_finite() && hi.is_finite() && lo > 0.0 && lo < hi) {
                return Err(format!(
                    "a band W1:W2 needs 0 < W1 < W2 rad/s, got {lo}:{hi}"
                ));
            }
            if hi > top {
                return Err(format!(
                    "the band's top {hi} rad/s is over {:.0} % of the Nyquist frequency π/T_s \
                     ({top:.3} rad/s at T_s = {} s)",
                    BAND_TOP_SHARE * 100.0,
                    limits.period
                ));
            }
            if lo < slowest * (1.0 - 1e-12) {
                return Err(format!(
                    "the band's bottom {lo} rad/s is below {slowest:.4} rad/s: a {duration} s move \
                     holds two periods of it only from there (make it longer, or raise W1)"
                ));
            }
            (lo, hi)
        }
    };
    Ok((duration, fade, crossover, w_lo, w_hi))
}

/// Plan either excitation: [`plan`] for [`Excite::Reference`], [`plan_torque`] for
/// [`Excite::Torque`]; the multisine and the plan.
pub fn plan_any(
    gains: &Gains,
    limits: &IdentifyLimits,
    spec: &IdentifySpec,
) -> Result<(Multisine, IdentifyPlan), String> {
    match spec.excite.unwrap_or_default() {
        Excite::Reference => plan(gains, limits, spec),
        Excite::Torque => plan_torque(gains, limits, spec),
    }
}

/// Plan the identification move for `gains` within `limits`; `Err` says why not, with figures.
pub fn plan(
    gains: &Gains,
    limits: &IdentifyLimits,
    spec: &IdentifySpec,
) -> Result<(Multisine, IdentifyPlan), String> {
    if let Some(a) = spec.amplitude {
        if !(a.is_finite() && a > 0.0 && a <= MAX_AMPLITUDE) {
            return Err(format!(
                "identify amplitude must be > 0 and at most {MAX_AMPLITUDE} rad, got {a}"
            ));
        }
    }
    let (duration, fade, crossover, w_lo, w_hi) = timing(gains, limits, spec)?;
    let unit =
        Multisine::new(1.0, duration, w_lo, w_hi, COMPONENTS, fade).map_err(|e| e.to_string())?;
    let p1: Peaks = unit.peaks(Some(&limits.plant));
    let limit = limits.torque_limit;
    let by_torque = MAX_TORQUE_SHARE * limit / p1.torque;
    let by_speed = 0.5 * limits.max_speed / p1.speed;
    let amplitude = match spec.amplitude {
        Some(a) => a,
        None => (DEFAULT_TORQUE_SHARE * limit / p1.torque)
            .min(DEFAULT_MAX_AMPLITUDE)
            .min(by_speed),
    };
    if amplitude * p1.torque > MAX_TORQUE_SHARE * limit {
        return Err(format!(
            "an amplitude of {amplitude} rad over {w_lo:.3} … {w_hi:.3} rad/s in {duration} s needs \
             a peak torque J θ'' + B θ' = {:.4} N·m by [plant], over {:.0} % of the torque limit \
             {limit} N·m ({:.4} N·m): at most {:.4} rad",
            amplitude * p1.torque,
            MAX_TORQUE_SHARE * 100.0,
            MAX_TORQUE_SHARE * limit,
            by_torque
        ));
    }
    if amplitude * p1.speed > 0.5 * limits.max_speed {
        return Err(format!(
            "an amplitude of {amplitude} rad reaches {:.3} rad/s, over half of [safety].max_speed \
             {} rad/s: at most {by_speed:.4} rad",
            amplitude * p1.speed,
            limits.max_speed
        ));
    }
    let reference = Multisine::new(amplitude, duration, w_lo, w_hi, COMPONENTS, fade)
        .map_err(|e| e.to_string())?;
    Ok((
        reference,
        IdentifyPlan {
            amplitude,
            duration,
            fade,
            band: [w_lo, w_hi],
            components: COMPONENTS,
            crossover,
            peak_torque: amplitude * p1.torque,
            torque_limit: limit,
            peak_speed: amplitude * p1.speed,
            excite: Excite::Reference,
            excursion: amplitude,
        },
    ))
}

/// The loop's response to a unit torque added at the plant's input, with `[plant]` and the
/// gains (continuous model): Θ/D = P·S = P/(1 + C·P).
fn torque_to_position(gains: &Gains, plant: &Plant, w: f64) -> num_complex::Complex64 {
    let p = plant_response(plant, w);
    p / (1.0 + controller_response(gains, w) * p)
}

/// Plan a torque excitation (`fracaxis ctl bode --excite torque`, rule in the module doc):
/// the multisine is in N·m, added to the law's output while the reference is held.
pub fn plan_torque(
    gains: &Gains,
    limits: &IdentifyLimits,
    spec: &IdentifySpec,
) -> Result<(Multisine, IdentifyPlan), String> {
    let limit = limits.torque_limit;
    if let Some(a) = spec.amplitude {
        if !(a.is_finite() && a > 0.0) {
            return Err(format!(
                "a torque excitation's amplitude must be > 0 N·m, got {a}"
            ));
        }
    }
    let (duration, fade, crossover, w_lo, w_hi) = timing(gains, limits, spec)?;
    let unit =
        Multisine::flat(1.0, duration, w_lo, w_hi, COMPONENTS, fade).map_err(|e| e.to_string())?;
    // Bounds of the steady response per N·m of peak torque: the sum of the components'
    // amplitudes through Θ/D = P·S (and jω·P·S for the speed).
    let (mut x1, mut v1) = (0.0, 0.0);
    for (a, w, _) in unit.components() {
        let g = torque_to_position(gains, &limits.plant, w).norm();
        x1 += a.abs() * g;
        v1 += a.abs() * w * g;
    }
    let by_speed = 0.5 * limits.max_speed / v1;
    let by_error = 0.5 * limits.following_error_limit / x1;
    let most = (MAX_TORQUE_SHARE * limit).min(by_speed).min(by_error);
    let amplitude = match spec.amplitude {
        Some(a) => a,
        None => (DEFAULT_TORQUE_SHARE * limit).min(by_speed).min(by_error),
    };
    if amplitude > MAX_TORQUE_SHARE * limit {
        return Err(format!(
            "a torque excitation of {amplitude} N·m is over {:.0} % of the torque limit {limit} N·m \
             ({:.4} N·m): at most {most:.4} N·m",
            MAX_TORQUE_SHARE * 100.0,
            MAX_TORQUE_SHARE * limit,
        ));
    }
    if amplitude * v1 > 0.5 * limits.max_speed {
        return Err(format!(
            "a torque excitation of {amplitude} N·m over {w_lo:.3} … {w_hi:.3} rad/s would reach up \
             to {:.3} rad/s by [plant] and the loop, over half of [safety].max_speed {} rad/s: at \
             most {most:.4} N·m",
            amplitude * v1,
            limits.max_speed
        ));
    }
    if amplitude * x1 > 0.5 * limits.following_error_limit {
        return Err(format!(
            "a torque excitation of {amplitude} N·m over {w_lo:.3} … {w_hi:.3} rad/s would move the \
             axis up to {:.4} rad off its held reference by [plant] and the loop, over half of \
             [safety].following_error_limit {} rad: at most {most:.4} N·m",
            amplitude * x1,
            limits.following_error_limit
        ));
    }
    let torque = Multisine::flat(amplitude, duration, w_lo, w_hi, COMPONENTS, fade)
        .map_err(|e| e.to_string())?;
    Ok((
        torque,
        IdentifyPlan {
            amplitude,
            duration,
            fade,
            band: [w_lo, w_hi],
            components: COMPONENTS,
            crossover,
            peak_torque: amplitude,
            torque_limit: limit,
            peak_speed: amplitude * v1,
            excite: Excite::Torque,
            excursion: amplitude * x1,
        },
    ))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::control::PidGains;

    const PID: Gains = Gains::Pid(PidGains {
        kp: 0.25,
        ki: 0.005,
        kd: 0.035,
    });

    fn limits() -> IdentifyLimits {
        IdentifyLimits {
            plant: Plant {
                inertia: 1.04e-3,
                damping: 1.45e-3,
            },
            period: 0.006,
            torque_limit: 3.4,
            max_speed: 1000.0,
            following_error_limit: std::f64::consts::TAU,
        }
    }

    #[test]
    fn defaults_on_the_papers_pid_axis() {
        let (m, p) = plan(&PID, &limits(), &IdentifySpec::default()).unwrap();
        eprintln!("{p:?}");
        let wc = p.crossover;
        assert!(wc > 20.0 && wc < 60.0, "{wc}");
        assert!((p.band[1] - (1.5 * wc).min(std::f64::consts::PI / 0.06)).abs() < 1e-9);
        assert!((p.band[0] - (wc / 20.0).max(4.0 * std::f64::consts::PI / 10.0)).abs() < 1e-9);
        assert_eq!(p.duration, DEFAULT_DURATION);
        // Either the torque share or the default cap decides the amplitude.
        assert!(p.peak_torque <= DEFAULT_TORQUE_SHARE * 3.4 * (1.0 + 1e-9));
        assert!(p.amplitude <= DEFAULT_MAX_AMPLITUDE);
        // The model torque checked is that of the reference itself, independently recomputed.
        let pl = limits().plant;
        let worst = (0..=(12.0 / 1e-4) as usize)
            .map(|k| {
                let s = m.sample(k as f64 * 1e-4);
                (pl.inertia * s.accel + pl.damping * s.speed).abs()
            })
            .fold(0.0, f64::max);
        assert!(
            (worst - p.peak_torque).abs() <= 0.01 * p.peak_torque,
            "{worst} vs {}",
            p.peak_torque
        );
    }

    #[test]
    fn too_large_an_amplitude_is_refused_with_the_figures() {
        let spec = IdentifySpec {
            amplitude: Some(40.0),
            ..Default::default()
        };
        let e = plan(&PID, &limits(), &spec).unwrap_err();
        assert!(e.contains("over 50 % of the torque limit 3.4 N·m"), "{e}");
        let most: f64 = e
            .rsplit("at most ")
            .next()
            .unwrap()
            .trim_end_matches(" rad")
            .parse()
            .unwrap();
        // The largest amplitude it names passes.
        let ok = IdentifySpec {
            amplitude: Some(most * 0.999),
            ..Default::default()
        };
        let (_, p) = plan(&PID, &limits(), &ok).unwrap();
        assert!(p.peak_torque <= 0.5 * 3.4);
        for (spec, needle) in [
            (
                IdentifySpec {
                    duration: Some(1.0),
                    ..Default::default()
                },
                "duration",
            ),
            (
                IdentifySpec {
                    amplitude: Some(-1.0),
                    ..Default::default()
                },
                "amplitude",
            ),
        ] {
            let e = plan(&PID, &limits(), &spec).unwrap_err();
            assert!(e.contains(needle), "{e}");
        }
    }

    #[test]
    fn a_torque_plan_keeps_the_guards_and_bounds_its_speed_by_the_loop() {
        let torque_within = |amplitude: Option<f64>, l: IdentifyLimits| {
            let spec = IdentifySpec {
                amplitude,
                excite: Some(Excite::Torque),
                ..Default::default()
            };
            plan_any(&PID, &l, &spec)
        };
        let torque = |amplitude: Option<f64>, max_speed: f64| {
            torque_within(
                amplitude,
                IdentifyLimits {
                    max_speed,
                    ..limits()
                },
            )
        };
        let (m, p) = torque(None, 1000.0).unwrap();
        assert_eq!(p.excite, Excite::Torque);
        // The default: 25 % of the torque limit, the multisine's own peak.
        assert!((p.amplitude - 0.25 * 3.4).abs() < 1e-12, "{p:?}");
        let peak = m.peaks(None).excursion;
        assert!((peak / p.amplitude - 1.0).abs() < 0.01, "{peak}");
        // Equal torque amplitudes.
        let a: Vec<f64> = m.components().map(|c| c.0).collect();
        assert!(a.iter().all(|x| (x / a[0] - 1.0).abs() < 1e-12), "{a:?}");
        // The speed bound is Σ a_i ω_i |P S|, recomputed here from P = 1/(s(Js + B)) and the
        // PID C = kp + ki/s + kd s.
        let pl = limits().plant;
        let ps = |w: f64| {
            let s = num_complex::Complex64::new(0.0, w);
            let p = 1.0 / (s * (pl.inertia * s + pl.damping));
            let c = 0.25 + 0.005 / s + 0.035 * s;
            (p / (1.0 + c * p)).norm()
        };
        let bound: f64 = m.components().map(|(a, w, _)| a * w * ps(w)).sum();
        assert!(
            (p.peak_speed / bound - 1.0).abs() < 1e-9,
            "{} vs {bound}",
            p.peak_speed
        );
        // Over 50 % of the limit: refused, naming the most that passes.
        let e = torque(Some(2.0), 1000.0).unwrap_err();
        assert!(e.contains("over 50 % of the torque limit 3.4 N·m"), "{e}");
        // A low max_speed lowers the default and refuses a larger explicit amplitude.
        let slow = 0.5 * p.peak_speed;
        let (_, q) = torque(None, slow).unwrap();
        assert!(q.peak_speed <= 0.5 * slow * (1.0 + 1e-9), "{q:?}");
        let e = torque(Some(p.amplitude), slow).unwrap_err();
        assert!(e.contains("over half of [safety].max_speed"), "{e}");
        // The excursion bound is Σ a_i |P S| (the same P and C): a following-error limit under
        // twice the default's excursion lowers the default to half of it and refuses more.
        let excursion: f64 = m.components().map(|(a, w, _)| a * ps(w)).sum();
        assert!((p.excursion / excursion - 1.0).abs() < 1e-9, "{p:?}");
        let tight = |amplitude: Option<f64>| {
            torque_within(
                amplitude,
                IdentifyLimits {
                    following_error_limit: p.excursion,
                    ..limits()
                },
            )
        };
        let (_, q) = tight(None).unwrap();
        assert!(
            (q.excursion / (0.5 * p.excursion) - 1.0).abs() < 1e-9,
            "{q:?}"
        );
        assert!(
            (q.amplitude / (0.5 * p.amplitude) - 1.0).abs() < 1e-9,
            "{q:?}"
        );
        let e = tight(Some(p.amplitude)).unwrap_err();
        assert!(
            e.contains("over half of [safety].following_error_limit"),
            "{e}"
        );
    }

    #[test]
    fn a_given_band_is_used_or_refused_with_the_figures() {
        let spec = |band| IdentifySpec {
            band: Some(band),
            ..Default::default()
        };
        let (m, p) = plan(&PID, &limits(), &spec([3.0, 40.0])).unwrap();
        assert_eq!(p.band, [3.0, 40.0]);
        let w: Vec<f64> = m.components().map(|c| c.1).collect();
        assert!((w[0] - 3.0).abs() < 1e-12 && (w[COMPONENTS - 1] - 40.0).abs() < 1e-9);
        // Nyquist at 6 ms is 523.6 rad/s: the top may be up to half of it.
        for (band, needle) in [
            ([3.0, 300.0], "Nyquist"),
            ([0.5, 40.0], "below"),
            ([40.0, 3.0], "0 < W1 < W2"),
        ] {
            let e = plan(&PID, &limits(), &spec(band)).unwrap_err();
            assert!(e.contains(needle), "{band:?}: {e}");
        }
    }
}
