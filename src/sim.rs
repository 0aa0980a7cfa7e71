//! The discrete-time closed-loop simulation (the paper's DTS, Section 8.2).
//!
//! At instant k: `e_k = θ_ref(k·Ts) − θ(k·Ts)`, the law computes `M_k` from e_0 … e_k, and the torque
//! is held over the next period on the exact zero-order-hold plant. Two things a real drive adds
//! can be modelled so that the daemon's measurements over CAN can be predicted: the moment the
//! drive applies a torque (`[drive].torque_apply`: on receipt, or at the next SYNC — one period
//! later) and the quantisation at the CANopen boundary (encoder counts, per mille of rated torque).
//!
//! Offline only: it allocates its trace and is never called from the real-time loop.

use serde::Serialize;
use thiserror::Error;

use crate::config::{Config, ControllerConfig, TorqueApply, TrajectoryConfig};
use crate::control::law::{Law, LawError};
use crate::metrics::{Metrics, MetricsAccumulator};
use crate::plant::{Plant, PlantState};
use crate::trajectory::{TrajectoryError, Trapezoid};
use crate::units;

/// Why a simulation cannot run.
#[derive(Debug, Error)]
pub enum SimError {
    /// The configuration has no `[trajectory]`.
    #[error("the configuration has no [trajectory] table: the simulation needs a move")]
    NoTrajectory,
    /// The law could not be built.
    #[error("control law: {0}")]
    Law(#[from] LawError),
    /// The move could not be planned.
    #[error("trajectory: {0}")]
    Trajectory(#[from] TrajectoryError),
}

/// How the CANopen boundary quantises what crosses it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Quantisation {
    /// Encoder counts per revolution.
    pub counts_per_rev: u32,
    /// Rated torque, N·m: the torque crosses as per mille of it.
    pub rated_torque: f64,
}

/// Everything one simulated move needs.
#[derive(Debug, Clone, PartialEq)]
pub struct SimSpec {
    /// The axis.
    pub plant: Plant,
    /// The law, its period, memory and limit.
    pub controller: ControllerConfig,
    /// The move (from 0 to `distance`).
    pub trajectory: TrajectoryConfig,
    /// Simulated time, s: samples k = 0 … round(horizon/Ts).
    pub horizon: f64,
    /// When the drive applies M_k.
    pub torque_apply: TorqueApply,
    /// Quantise position and torque as the drive does; `None` for the paper's ideal DTS.
    pub quantisation: Option<Quantisation>,
}

impl SimSpec {
    /// The paper's DTS for this configuration: torque applied at once, no quantisation.
    pub fn ideal(config: &Config) -> Result<Self, SimError> {
        Ok(Self {
            plant: config.plant,
            controller: config.controller.clone(),
            trajectory: config.trajectory.ok_or(SimError::NoTrajectory)?,
            horizon: config.horizon,
            torque_apply: TorqueApply::OnReceipt,
            quantisation: None,
        })
    }

    /// What the daemon should measure over CAN with this configuration's `[drive]`: its torque
    /// timing and its quantisation.
    pub fn as_driven(config: &Config) -> Result<Self, SimError> {
        Ok(Self {
            torque_apply: config.drive.torque_apply,
            quantisation: Some(Quantisation {
                counts_per_rev: config.drive.counts_per_rev,
                rated_torque: config.drive.rated_torque,
            }),
            ..Self::ideal(config)?
        })
    }

    /// Number of samples simulated: k = 0 … round(horizon/Ts).
    pub fn samples(&self) -> usize {
        (self.horizon / self.controller.period).round() as usize + 1
    }
}

/// One sample of a simulated (or measured) move.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Sample {
    /// t = k·Ts, s.
    pub t: f64,
    /// θ_ref, rad.
    pub theta_ref: f64,
    /// θ, rad (as the controller saw it).
    pub theta: f64,
    /// e = θ_ref − θ, rad.
    pub error: f64,
    /// M_k, N·m (as commanded).
    pub torque: f64,
}

/// The result of a simulated move.
#[derive(Debug, Clone, PartialEq)]
pub struct SimRun {
    /// The trace, one sample per period (empty unless asked for).
    pub trace: Vec<Sample>,
    /// The Table 2 figures.
    pub metrics: Metrics,
}

/// Simulate one move; `record` keeps the trace.
///
/// The per-step loop is monomorphised over the options (quantisation, torque timing, recording),
/// so the ideal DTS — the case every sweep runs — carries no branch on them.
pub fn simulate(spec: &SimSpec, record: bool) -> Result<SimRun, SimError> {
    let ts = spec.controller.period;
    let c = &spec.controller;
    let law = Law::new(c.gains, ts, c.memory, c.torque_limit)?;
    let profile = Trapezoid::new(
        0.0,
        spec.trajectory.distance,
        spec.trajectory.accel,
        spec.trajectory.speed,
    )?;
    let next_sync = spec.torque_apply == TorqueApply::NextSync;
    let run = Run {
        law,
        profile,
        zoh: spec.plant.zoh(ts),
        ts,
        n: spec.samples(),
        q: spec.quantisation.unwrap_or(Quantisation {
            counts_per_rev: 1,
            rated_torque: 1.0,
        }),
    };
    Ok(match (spec.quantisation.is_some(), next_sync, record) {
        (false, false, false) => run.go::<false, false, false>(),
        (false, false, true) => run.go::<false, false, true>(),
        (false, true, false) => run.go::<false, true, false>(),
        (false, true, true) => run.go::<false, true, true>(),
        (true, false, false) => run.go::<true, false, false>(),
        (true, false, true) => run.go::<true, false, true>(),
        (true, true, false) => run.go::<true, true, false>(),
        (true, true, true) => run.go::<true, true, true>(),
    })
}

/// One move ready to run.
struct Run {
    law: Law,
    profile: Trapezoid,
    zoh: crate::plant::ZohStep,
    ts: f64,
    n: usize,
    /// Used only when quantising.
    q: Quantisation,
}

impl Run {
    /// The loop: `QUANT` quantises at the CANopen boundary, `NEXT_SYNC` delays the torque one
    /// period, `RECORD` keeps the trace.
    #[inline(never)]
    fn go<const QUANT: bool, const NEXT_SYNC: bool, const RECORD: bool>(mut self) -> SimRun {
        let ts = self.ts;
        let n = self.n;
        let q = self.q;
        let rad_per_count = units::rad_per_count(q.counts_per_rev);
        let mut trace = Vec::with_capacity(if RECORD { n } else { 0 });
        let mut acc = MetricsAccumulator::new(ts);
        let mut state = PlantState::default();
        let mut pending = 0.0; // the torque the drive applies next, for NextSync
        for k in 0..n {
            let t = k as f64 * ts;
            let theta = if QUANT {
                let counts = (state.position / rad_per_count).round();
                units::counts_to_rad(counts as i64, q.counts_per_rev)
            } else {
                state.position
            };
            let theta_ref = self.profile.sample(t).position;
            let error = theta_ref - theta;
            let mut torque = self.law.step(error);
            if QUANT {
                torque = units::per_mille_to_torque(
                    units::torque_to_per_mille(torque, q.rated_torque, i16::MAX as u16),
                    q.rated_torque,
                );
            }
            acc.add(error, torque);
            if RECORD {
                trace.push(Sample {
                    t,
                    theta_ref,
                    theta,
                    error,
                    torque,
                });
            }
            let applied = if NEXT_SYNC {
                std::mem::replace(&mut pending, torque)
            } else {
                torque
            };
            state = self.zoh.apply(state, applied);
        }
        SimRun {
            trace,
            metrics: acc.metrics(),
        }
    }
}
