//! The gain gate: whether a gain set may run on the axis — at the daemon's start and at every
//! SIGHUP reload.
//!
//! A gain set passes only if
//! 1. the continuous ideal is stable ([`super::stability::continuous`]: Matignon's test for
//!    commensurate orders, the argument principle for any orders),
//! 2. the loop as it runs is stable: every pole of the sampled loop — exact ZOH plant, the law's
//!    discretisation and memory, `[controller].period`, `[drive].torque_apply` — strictly inside
//!    the unit circle ([`super::sampled`]; the torque filter after the law, `[controller.filter]`,
//!    is part of that loop's controller), and
//! 3. that loop's peak sensitivity `M_s` is at most `[safety].max_sensitivity`.
//!
//! A refusal names the criterion that failed and its figure. Pure computation, offline only
//! (the analysis allocates); the daemon runs it on its services thread, never in the RT step.

use thiserror::Error;

use super::filter::FilterSpec;
use super::gains::Gains;
use super::sampled::{SampledError, SampledLoop, SampledReport};
use super::stability::{continuous, ContinuousReport, StabilityError};
use crate::plant::dynamics::PlantDynamics;
use crate::plant::Plant;

/// What the gate looks at: the loop's timing besides its gains and plant.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LoopTiming {
    /// T_s, s.
    pub period: f64,
    /// Taps per fractional term.
    pub memory: usize,
    /// Periods before the drive applies a torque (0 on receipt, 1 at the next SYNC).
    pub torque_delay: usize,
    /// The torque filter after the law (`[controller.filter]`; [`FilterSpec::NONE`] for none).
    pub filter: FilterSpec,
    /// `[plant]`'s transport delay and compliant load, part of the sampled loop
    /// ([`PlantDynamics::RIGID`] for none; the continuous ideal stays the rigid `J, B` plant).
    pub dynamics: PlantDynamics,
}

/// Both verdicts on one gain set.
#[derive(Debug, Clone, PartialEq)]
pub struct LoopVerdict {
    /// The continuous ideal (Matignon where it applies, the argument principle always).
    pub continuous: ContinuousReport,
    /// The sampled loop as it runs.
    pub sampled: SampledReport,
}

/// Why a gain set may not run.
#[derive(Debug, Error, Clone, PartialEq)]
pub enum GateRefusal {
    /// Matignon: a root in the unstable sector.
    #[error("continuous loop unstable (Matignon): a root of the characteristic polynomial has |arg| = {worst_arg_deg:.1}° ≤ {edge_deg:.1}°")]
    ContinuousUnstable {
        /// The smallest |arg| of the roots, degrees.
        worst_arg_deg: f64,
        /// The stability boundary qπ/2, degrees.
        edge_deg: f64,
    },
    /// Matignon: a root on the boundary (or σ = 0: no position feedback).
    #[error("continuous loop only marginally stable (Matignon): a root on the boundary |arg| = {edge_deg:.1}° or at σ = 0")]
    ContinuousMarginal {
        /// The stability boundary qπ/2, degrees.
        edge_deg: f64,
    },
    /// Non-commensurate orders: zeros of the characteristic function in the right half-plane.
    #[error("continuous loop unstable (argument principle): {zeros} closed-loop pole(s) in the right half-plane")]
    ContinuousUnstableCount {
        /// How many.
        zeros: usize,
    },
    /// Non-commensurate orders: a zero of the characteristic function on the imaginary axis.
    #[error("continuous loop only marginally stable (argument principle): a closed-loop pole on the imaginary axis or at s = 0")]
    ContinuousMarginalAxis,
    /// A pole of the sampled loop on or outside the unit circle.
    #[error("sampled loop unstable at T_s = {period} s, memory {memory}, torque delay {delay} period(s): {poles} pole(s) on or outside the unit circle, {}", radius_text(*.spectral_radius))]
    SampledUnstable {
        /// Poles on or outside the unit circle.
        poles: usize,
        /// The largest pole modulus, where it was computed (module [`super::sampled`]).
        spectral_radius: Option<f64>,
        /// T_s, s.
        period: f64,
        /// Taps.
        memory: usize,
        /// Periods.
        delay: usize,
    },
    /// Stable, but too little robustness.
    #[error("sampled loop too sensitive: peak sensitivity M_s = {ms:.3} > [safety].max_sensitivity = {limit}")]
    Sensitivity {
        /// M_s of the sampled loop.
        ms: f64,
        /// The limit.
        limit: f64,
    },
    /// The continuous test could not be run.
    #[error("continuous stability cannot be decided: {0}")]
    Continuous(#[from] StabilityError),
    /// The sampled analysis could not be run.
    #[error("sampled stability cannot be decided: {0}")]
    Sampled(#[from] SampledError),
}

fn radius_text(r: Option<f64>) -> String {
    match r {
        Some(r) => format!("spectral radius {r:.6} ≥ 1"),
        None => "spectral radius not computed at this memory".into(),
    }
}

/// Both verdicts on `gains` with `plant` run as `timing` says.
pub fn judge(gains: &Gains, plant: &Plant, timing: LoopTiming) -> Result<LoopVerdict, GateRefusal> {
    let continuous = continuous(gains, plant)?;
    let sampled = SampledLoop::new(
        gains,
        plant,
        timing.period,
        timing.memory,
        timing.torque_delay,
    )?
    .with_filter(&timing.filter)?
    .with_dynamics(&timing.dynamics)?
    .report();
    Ok(LoopVerdict {
        continuous,
        sampled,
    })
}

impl LoopVerdict {
    /// The gate's rule (module documentation), the first failing criterion named.
    pub fn admit(&self, max_sensitivity: f64) -> Result<(), GateRefusal> {
        let cont = &self.continuous;
        match &cont.matignon {
            Some(c) => {
                let edge_deg = c.q * 90.0;
                if !c.stable && !c.marginal {
                    let worst_arg_deg = c
                        .roots
                        .iter()
                        .map(|r| r.arg_deg.abs())
                        .fold(f64::INFINITY, f64::min);
                    return Err(GateRefusal::ContinuousUnstable {
                        worst_arg_deg,
                        edge_deg,
                    });
                }
                if c.marginal {
                    return Err(GateRefusal::ContinuousMarginal { edge_deg });
                }
            }
            None => {
                if let Some(zeros) = cont.count.right_half_plane_zeros.filter(|&z| z > 0) {
                    return Err(GateRefusal::ContinuousUnstableCount { zeros });
                }
                if !cont.stable {
                    return Err(GateRefusal::ContinuousMarginalAxis);
                }
            }
        }
        let s = &self.sampled;
        if !s.stable {
            return Err(GateRefusal::SampledUnstable {
                poles: s.unstable_poles.max(1),
                spectral_radius: s.spectral_radius,
                period: s.period,
                memory: s.memory,
                delay: s.torque_delay,
            });
        }
        if s.ms.is_nan() || s.ms > max_sensitivity {
            return Err(GateRefusal::Sensitivity {
                ms: s.ms,
                limit: max_sensitivity,
            });
        }
        Ok(())
    }
}

/// Judge and admit in one call: `Ok` carries the verdict for the log.
pub fn gate(
    gains: &Gains,
    plant: &Plant,
    timing: LoopTiming,
    max_sensitivity: f64,
) -> Result<LoopVerdict, GateRefusal> {
    let v = judge(gains, plant, timing)?;
    v.admit(max_sensitivity)?;
    Ok(v)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::control::PidGains;

    const PAPER: Plant = Plant {
        inertia: 1.04e-3,
        damping: 1.45e-3,
    };
    const T6: LoopTiming = LoopTiming {
        period: 0.006,
        memory: 6,
        torque_delay: 0,
        filter: FilterSpec::NONE,
        dynamics: PlantDynamics::RIGID,
    };

    fn pid(kp: f64, ki: f64, kd: f64) -> Gains {
        Gains::Pid(PidGains { kp, ki, kd })
    }

    #[test]
    fn each_criterion_refuses_by_name() {
        assert!(gate(&pid(0.25, 0.005, 0.035), &PAPER, T6, 2.0).is_ok());
        // The gains: continuous-stable, sampled-unstable at 6 ms.
        let e = gate(&pid(25.0, 0.5, 3.5), &PAPER, T6, 2.0).unwrap_err();
        assert!(
            matches!(e, GateRefusal::SampledUnstable { spectral_radius: Some(r), poles, .. } if r > 1.0 && poles >= 1),
            "{e}"
        );
        assert!(e.to_string().contains("spectral radius"), "{e}");
        let e = gate(&pid(0.25, 0.005, -0.5), &PAPER, T6, 2.0).unwrap_err();
        assert!(matches!(e, GateRefusal::ContinuousUnstable { .. }), "{e}");
        let e = gate(&pid(0.0, 0.0, 0.035), &PAPER, T6, 2.0).unwrap_err();
        assert!(matches!(e, GateRefusal::ContinuousMarginal { .. }), "{e}");
        // The paper's PID has M_s ≈ 1.20 at 6 ms: a limit of 1.1 refuses it, naming both figures.
        let e = gate(&pid(0.25, 0.005, 0.035), &PAPER, T6, 1.1).unwrap_err();
        assert!(
            matches!(e, GateRefusal::Sensitivity { ms, limit } if ms > 1.1 && limit == 1.1),
            "{e}"
        );
    }
}
