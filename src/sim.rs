//! The discrete-time closed-loop simulation (the paper's DTS, Section 8.2).
//!
//! At instant k: `e_k = θ_ref(k·Ts) − θ(k·Ts)`, the law computes `M_k` from e_0 … e_k, and the torque
//! is held over the next period on the exact zero-order-hold plant. Two things a real drive adds
//! can be modelled so that the daemon's measurements over CAN can be predicted: the moment the
//! drive applies a torque (`[drive].torque_apply`: on receipt, or at the next SYNC — one period
//! later) and the quantisation at the CANopen boundary (encoder counts, per mille of rated torque).
//!
//! What else a real axis adds (`[rotor]`'s friction with breakaway, current loop, compliant
//! load, transport delay, encoder lines and noise: [`crate::plant::real_world`]) is modelled
//! by [`SimSpec::as_driven`] when the configuration's `[rotor]` has it, on the same equations the
//! virtual rotor integrates and with its lockstep timing: the torque M_k, applied at k·Ts (or one
//! period later), reaches the motor `transport_delay` later.
//!
//! The law is built from the configuration's `[controller]` as the daemon builds it
//! ([`Law::of_controller`]), torque filter (`[controller.filter]`) included: the simulation runs
//! the filter code the loop runs.
//!
//! [`simulate_batch`] runs many moves that differ only in their gains (a sweep of ρ, say) side by
//! side, [`LANES`] at a time, sharing the reference and the Grünwald–Letnikov weights; each lane
//! applies the rules [`Law::step`] applies, the same functions (`control::rules`: difference, sum of
//! the terms, anti-windup hold, limit) and the same weights ([`scaled_gl_weights`]), so its figures
//! agree with [`simulate`]'s to rounding (only the order of the GL sums' additions differs).
//!
//! Offline only: it allocates its trace and is never called from the real-time loop.
// Unsafe code here: the batched simulation's AVX2 build of the lane loop, behind a runtime feature check; every block says why it is sound (SAFETY).
#![allow(unsafe_code)]

use std::fs::File;
use std::io::{BufWriter, Write};
use std::path::Path;

use serde::Serialize;
use thiserror::Error;

use crate::config::{Config, ControllerConfig, TorqueApply, TrajectoryConfig};
use crate::control::gl::scaled_gl_weights;
use crate::control::law::{Law, LawError};
use crate::control::rules::{self, Coefs, Terms};
use crate::control::Gains;
use crate::daemon::records::{self, CSV_COLUMNS};
use crate::metrics::{Metrics, MetricsAccumulator};
use crate::plant::real_world::{AxisModel, AxisState, Noise, RealWorld, RealWorldError};
use crate::plant::{Plant, PlantState};
use crate::trajectory::{TrajectoryError, Trapezoid};
use crate::units;

/// Why a simulation cannot run.
#[derive(Debug, Error)]
pub enum SimError {
    /// The configuration has no `[trajectory]`.
    #[error("the configuration has no [trajectory] table: the simulation needs a move")]
    NoTrajectory,
    /// The configuration has no `[plant]`.
    #[error("the configuration has no [plant] table: the simulation needs the axis model (inertia, damping)")]
    NoPlant,
    /// The law could not be built.
    #[error("control law: {0}")]
    Law(#[from] LawError),
    /// The move could not be planned.
    #[error("trajectory: {0}")]
    Trajectory(#[from] TrajectoryError),
    /// Real-world options that cannot work on this plant and period.
    #[error("[rotor]: {0}")]
    RealWorld(#[from] RealWorldError),
    /// A simulation from a given state asked of an axis with real-world options.
    #[error("a move from a given state is simulated on the rigid plant only ([rotor]'s real-world options are the virtual rotor's, not the daemon's model)")]
    RealWorldFromState,
    /// Encoder noise without the quantisation that gives its counts.
    #[error(
        "encoder noise is in counts of 0x6064: it needs the drive's quantisation (--as-driven)"
    )]
    NoiseWithoutCounts,
}

/// How the CANopen boundary quantises what crosses it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Quantisation {
    /// Encoder counts per revolution.
    pub counts_per_rev: u32,
    /// Rated torque, N·m: the torque crosses as per mille of it.
    pub rated_torque: f64,
    /// The largest per-mille command, as the daemon's servo clamps it: ⌊limit / rated × 1000⌋
    /// of the host torque limit ([`crate::servo::ServoConfig::for_axis_limited`]).
    pub max_per_mille: u16,
}

impl Quantisation {
    /// `torque` N·m as it crosses: per mille of the rated torque, clamped to `max_per_mille`.
    pub fn torque(&self, torque: f64) -> f64 {
        units::per_mille_to_torque(
            units::torque_to_per_mille(torque, self.rated_torque, self.max_per_mille),
            self.rated_torque,
        )
    }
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
    /// What a real axis adds (all off: the paper's rigid rotor, exact ZOH). Its encoder noise
    /// is in counts, so it needs `quantisation`.
    pub real_world: RealWorld,
}

impl SimSpec {
    /// The paper's DTS for this configuration: torque applied at once, no quantisation.
    pub fn ideal(config: &Config) -> Result<Self, SimError> {
        // The torque limit the daemon would run with against a drive reporting `[drive]`'s
        // figures: never none (`crate::limits`).
        let mut controller = config.controller.clone();
        controller.torque_limit = Some(crate::limits::TorqueLimit::offline(config).value);
        Ok(Self {
            plant: config.plant.ok_or(SimError::NoPlant)?,
            controller,
            trajectory: config.trajectory.ok_or(SimError::NoTrajectory)?,
            horizon: config.horizon,
            torque_apply: TorqueApply::OnReceipt,
            quantisation: None,
            // `[plant]`'s transport delay and compliant load, integrated as the virtual rotor
            // integrates `[rotor]`'s (none: the paper's exact ZOH, byte for byte).
            real_world: RealWorld {
                transport_delay: config.plant_dynamics.transport_delay,
                load: config.plant_dynamics.load,
                ..RealWorld::default()
            },
        })
    }

    /// The delay and compliant load of [`Self::real_world`], for the sampled-loop analysis of
    /// the simulated axis (its other real-world options are not part of that linear loop).
    pub fn plant_dynamics(&self) -> crate::plant::dynamics::PlantDynamics {
        crate::plant::dynamics::PlantDynamics {
            transport_delay: self.real_world.transport_delay,
            load: self.real_world.load,
        }
    }

    /// What the daemon should measure over CAN with this configuration's `[drive]` against the
    /// virtual rotor of its `[rotor]`: the drive's torque timing and quantisation, the rotor's
    /// J and B (`[plant]`'s where `[rotor]` gives none) and its real-world options.
    pub fn as_driven(config: &Config) -> Result<Self, SimError> {
        Ok(Self {
            plant: config
                .rotor_plant("the simulation")
                .map_err(|_| SimError::NoPlant)?,
            real_world: config.rotor.real_world,
            torque_apply: config.drive.torque_apply,
            quantisation: Some(Quantisation {
                counts_per_rev: config.drive.counts_per_rev,
                rated_torque: config.drive.rated_torque,
                max_per_mille: ((crate::limits::TorqueLimit::offline(config).value
                    / config.drive.rated_torque)
                    * 1000.0)
                    .floor()
                    .clamp(0.0, i16::MAX as f64) as u16,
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

impl Sample {
    /// This sample as a row of the daemon's move record ([`CSV_COLUMNS`], in their order): the
    /// columns a simulation does not have (latency, the limit flags, the drive's own feedback)
    /// are `None`, written as empty cells, as the daemon writes a missing TPDO2.
    pub fn record_row(&self) -> [Option<f64>; CSV_COLUMNS.len()] {
        let mut row = [None; CSV_COLUMNS.len()];
        for (cell, name) in row.iter_mut().zip(CSV_COLUMNS) {
            *cell = match name {
                records::COL_T => Some(self.t),
                records::COL_THETA_REF => Some(self.theta_ref),
                records::COL_THETA => Some(self.theta),
                records::COL_ERROR => Some(self.error),
                records::COL_TORQUE => Some(self.torque),
                _ => None,
            };
        }
        row
    }
}

/// A simulated trace as the daemon's move record (header [`CSV_COLUMNS`], numbers in their
/// shortest exact form, empty cells where the simulation has no figure), so that every reader
/// of records — `fracaxis identify` among them — reads a simulation as it reads a measurement.
pub fn write_record_csv(trace: &[Sample], path: &Path) -> std::io::Result<()> {
    let mut out = BufWriter::new(File::create(path)?);
    writeln!(out, "{}", CSV_COLUMNS.join(","))?;
    for s in trace {
        let cells: Vec<String> = s
            .record_row()
            .iter()
            .map(|c| c.map_or(String::new(), |v| v.to_string()))
            .collect();
        writeln!(out, "{}", cells.join(","))?;
    }
    out.flush()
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
    let law = Law::of_controller(c, ts, c.torque_limit)?;
    let profile = Trapezoid::new(
        0.0,
        spec.trajectory.distance,
        spec.trajectory.accel,
        spec.trajectory.speed,
    )?;
    let next_sync = spec.torque_apply == TorqueApply::NextSync;
    if !spec.real_world.is_ideal() {
        return simulate_real_world(spec, law, profile, record);
    }
    let run = Run {
        law,
        reference: |k: usize| profile.sample(k as f64 * ts).position,
        zoh: spec.plant.zoh(ts),
        ts,
        n: spec.samples(),
        q: spec.quantisation.unwrap_or(UNQUANTISED),
        start: Start::default(),
    };
    Ok(run.dispatch(spec.quantisation.is_some(), next_sync, record))
}

/// No quantisation: what [`Run`] carries when it does not quantise (unused then).
const UNQUANTISED: Quantisation = Quantisation {
    counts_per_rev: 1,
    rated_torque: 1.0,
    max_per_mille: i16::MAX as u16,
};

/// Where a move simulated by [`simulate_from`] begins: the plant's state and the torque the
/// drive has yet to apply.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Start {
    /// θ and ω at sample 0.
    pub state: PlantState,
    /// With `[drive].torque_apply = "next-sync"`: the torque commanded the cycle before sample
    /// 0, which the drive applies over the first period (ignored on receipt).
    pub pending: f64,
}

/// Simulate a move that follows `reference` (θ_ref of sample k = 0, 1, …: one sample each) from
/// `start`, under `law` as it stands (a law already stepped over the errors before the move
/// carries their memory), with `spec`'s plant, torque timing and quantisation; `spec`'s
/// trajectory and horizon are not used. The same loop as [`simulate`]'s; the trace's t is
/// k·Ts from sample 0. Only the rigid plant: a `spec` with real-world options is refused.
pub fn simulate_from(
    spec: &SimSpec,
    law: Law,
    start: Start,
    reference: &[f64],
    record: bool,
) -> Result<SimRun, SimError> {
    if !spec.real_world.is_ideal() {
        return Err(SimError::RealWorldFromState);
    }
    let run = Run {
        law,
        reference: |k: usize| reference[k],
        zoh: spec.plant.zoh(spec.controller.period),
        ts: spec.controller.period,
        n: reference.len(),
        q: spec.quantisation.unwrap_or(UNQUANTISED),
        start,
    };
    Ok(run.dispatch(
        spec.quantisation.is_some(),
        spec.torque_apply == TorqueApply::NextSync,
        record,
    ))
}

/// One move ready to run: θ_ref of sample k is `reference(k)`.
struct Run<R: Fn(usize) -> f64> {
    law: Law,
    reference: R,
    zoh: crate::plant::ZohStep,
    ts: f64,
    n: usize,
    /// Used only when quantising.
    q: Quantisation,
    start: Start,
}

impl<R: Fn(usize) -> f64> Run<R> {
    /// [`Run::go`] monomorphised over the options.
    fn dispatch(self, quantise: bool, next_sync: bool, record: bool) -> SimRun {
        match (quantise, next_sync, record) {
            (false, false, false) => self.go::<false, false, false>(),
            (false, false, true) => self.go::<false, false, true>(),
            (false, true, false) => self.go::<false, true, false>(),
            (false, true, true) => self.go::<false, true, true>(),
            (true, false, false) => self.go::<true, false, false>(),
            (true, false, true) => self.go::<true, false, true>(),
            (true, true, false) => self.go::<true, true, false>(),
            (true, true, true) => self.go::<true, true, true>(),
        }
    }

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
        let mut state = self.start.state;
        let mut pending = self.start.pending; // the torque the drive applies next, for NextSync
        for k in 0..n {
            let t = k as f64 * ts;
            let theta = if QUANT {
                let counts = (state.position / rad_per_count).round();
                units::counts_to_rad(counts as i64, q.counts_per_rev)
            } else {
                state.position
            };
            let theta_ref = (self.reference)(k);
            let error = theta_ref - theta;
            let mut torque = self.law.step(error);
            if QUANT {
                torque = q.torque(torque);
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

/// [`simulate`] with [`SimSpec::real_world`]: the axis of [`AxisModel`], the encoder's lines and
/// noise before the counts, the torque reaching the motor `transport_delay` after it is applied
/// (as the virtual rotor in lockstep). Not monomorphised: a real-world run is one move, not a
/// sweep.
fn simulate_real_world(
    spec: &SimSpec,
    mut law: Law,
    profile: Trapezoid,
    record: bool,
) -> Result<SimRun, SimError> {
    let ts = spec.controller.period;
    let rw = spec.real_world;
    rw.validate(&spec.plant, ts)?;
    if rw.encoder_noise > 0.0 && spec.quantisation.is_none() {
        return Err(SimError::NoiseWithoutCounts);
    }
    let model = AxisModel::new(spec.plant, rw, ts);
    let mut noise = Noise::new(rw.seed);
    let n = spec.samples();
    let mut trace = Vec::with_capacity(if record { n } else { 0 });
    let mut acc = MetricsAccumulator::new(ts);
    let mut state = AxisState::default();
    let mut in_force = 0.0; // the command reaching the motor
    let mut pending = 0.0; // NextSync: the torque the drive applies next
    let d = rw.transport_delay;
    for k in 0..n {
        let t = k as f64 * ts;
        let angle = rw.encoder_angle(state.motor.position, 1.0);
        let theta = match spec.quantisation {
            Some(q) => {
                let per_count = units::rad_per_count(q.counts_per_rev);
                let counts = (angle / per_count + noise.gaussian(rw.encoder_noise)).round();
                units::counts_to_rad(counts as i64, q.counts_per_rev)
            }
            None => angle,
        };
        let theta_ref = profile.sample(t).position;
        let error = theta_ref - theta;
        let mut torque = law.step(error);
        if let Some(q) = spec.quantisation {
            torque = q.torque(torque);
        }
        acc.add(error, torque);
        if record {
            trace.push(Sample {
                t,
                theta_ref,
                theta,
                error,
                torque,
            });
        }
        let applied = if spec.torque_apply == TorqueApply::NextSync {
            std::mem::replace(&mut pending, torque)
        } else {
            torque
        };
        state = if d == 0.0 {
            model.step(state, applied)
        } else {
            let s = model.advance(state, in_force, d);
            model.advance(s, applied, ts - d)
        };
        in_force = applied;
    }
    Ok(SimRun {
        trace,
        metrics: acc.metrics(),
    })
}

/// Moves a batch runs side by side.
pub const LANES: usize = 8;

/// Can `b` run in the same batch as `a`: everything but the gains equal, no quantisation (either torque timing), and the
/// same kind of law with the same fractional orders.
fn batchable(a: &SimSpec, b: &SimSpec) -> bool {
    a.quantisation.is_none()
        && b.quantisation.is_none()
        && a.real_world.is_ideal()
        && b.real_world.is_ideal()
        && a.torque_apply == b.torque_apply
        && a.plant == b.plant
        && a.trajectory == b.trajectory
        && a.horizon == b.horizon
        && a.controller.period == b.controller.period
        && a.controller.memory == b.controller.memory
        && a.controller.torque_limit == b.controller.torque_limit
        // The lanes run the law's rules without a torque filter: a filtered move runs alone,
        // through the law itself.
        && a.controller.filter.is_none()
        && b.controller.filter.is_none()
        && std::mem::discriminant(&a.controller.gains)
            == std::mem::discriminant(&b.controller.gains)
        && rules::orders(&a.controller.gains) == rules::orders(&b.controller.gains)
}

/// The figures of each move in `specs`, in order. Runs of consecutive specs that differ only in
/// their gains (unquantised, either torque timing) go [`LANES`] at a time through one loop; any other spec is
/// simulated alone by [`simulate`].
pub fn simulate_batch(specs: &[SimSpec]) -> Result<Vec<Metrics>, SimError> {
    let mut out = Vec::with_capacity(specs.len());
    let mut i = 0;
    while i < specs.len() {
        let first = &specs[i];
        let mut n = 1;
        while n < LANES && i + n < specs.len() && batchable(first, &specs[i + n]) {
            n += 1;
        }
        // A lone move runs alone: the lanes would repeat it LANES times.
        if n == 1 {
            out.push(simulate(first, false)?.metrics);
        } else {
            out.extend_from_slice(&simulate_lanes(&specs[i..i + n])?[..n]);
        }
        i += n;
    }
    Ok(out)
}

/// Up to [`LANES`] batchable moves in one loop (unused lanes repeat the first move).
fn simulate_lanes(specs: &[SimSpec]) -> Result<[Metrics; LANES], SimError> {
    let s0 = &specs[0];
    let c = &s0.controller;
    let ts = c.period;
    let m = c.memory;
    // The scalar law validates every lane's gains, period, memory and limit.
    for s in specs {
        Law::new(s.controller.gains, ts, m, c.torque_limit)?;
    }
    let profile = Trapezoid::new(
        0.0,
        s0.trajectory.distance,
        s0.trajectory.accel,
        s0.trajectory.speed,
    )?;
    let zoh = s0.plant.zoh(ts);
    let n = s0.samples();

    // Unused lanes repeat the last move.
    let gains: [&Gains; LANES] =
        std::array::from_fn(|l| &specs[l.min(specs.len() - 1)].controller.gains);
    let coefs = gains.map(|g| Coefs::of(g, ts));
    let kp = coefs.map(|c| c.kp);
    let ki_ts = coefs.map(|c| c.ki_ts);
    let kd = coefs.map(|c| c.kd);
    let kfi = coefs.map(|c| c.kfi);
    let kfd = coefs.map(|c| c.kfd);
    // Weights, newest sample first, scaled by Ts^{−α} (the law's, bit for bit); a PID has none
    // (all zero). The orders were validated by `Law::new` above.
    let weights = |alpha: Option<f64>| match alpha {
        None => vec![0.0; m],
        Some(alpha) => scaled_gl_weights(alpha, ts, m),
    };
    let orders = rules::orders(&c.gains);
    let wi = weights(orders.map(|(a, _)| -a));
    let wd = weights(orders.map(|(_, b)| b));
    let p = LaneParams {
        m,
        n,
        ts,
        wi,
        wd,
        kp,
        kd,
        kfi,
        kfd,
        ki_ts,
        limit: c.torque_limit,
        profile,
        zoh,
    };
    let next_sync = s0.torque_apply == TorqueApply::NextSync;
    #[cfg(target_arch = "x86_64")]
    if std::arch::is_x86_feature_detected!("avx2") {
        // SAFETY: the CPU has AVX2 (checked just above); the function is otherwise safe.
        return Ok(unsafe {
            if next_sync {
                lanes_loop_avx2::<true>(&p)
            } else {
                lanes_loop_avx2::<false>(&p)
            }
        });
    }
    Ok(if next_sync {
        lanes_loop::<true>(&p)
    } else {
        lanes_loop::<false>(&p)
    })
}

/// What the lanes share, and each lane's gains.
struct LaneParams {
    m: usize,
    n: usize,
    ts: f64,
    wi: Vec<f64>,
    wd: Vec<f64>,
    kp: [f64; LANES],
    kd: [f64; LANES],
    kfi: [f64; LANES],
    kfd: [f64; LANES],
    ki_ts: [f64; LANES],
    limit: Option<f64>,
    profile: Trapezoid,
    zoh: crate::plant::ZohStep,
}

/// [`lanes_loop`] compiled for AVX2 (four lanes per instruction; no FMA, so it rounds exactly as
/// the baseline build does).
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
unsafe fn lanes_loop_avx2<const NEXT_SYNC: bool>(p: &LaneParams) -> [Metrics; LANES] {
    lanes_loop::<NEXT_SYNC>(p)
}

/// The batch's loop: [`Law::step`]'s rules (`control::rules`), lane by lane, and the exact ZOH plant; `NEXT_SYNC`
/// applies each torque one period late (`[drive].torque_apply = "next-sync"`).
#[inline(always)]
fn lanes_loop<const NEXT_SYNC: bool>(p: &LaneParams) -> [Metrics; LANES] {
    let LaneParams {
        m,
        n,
        ts,
        ref wi,
        ref wd,
        kp,
        kd,
        kfi,
        kfd,
        ki_ts,
        limit,
        profile,
        zoh,
    } = *p;
    // Histories, newest first: hd[j][l] = e_{k−j} after this step's push; hi the same for the
    // samples the integral took (it skips those it held back).
    let mut hd = vec![[0.0f64; LANES]; m];
    let mut hi = vec![[0.0f64; LANES]; m];

    let mut e_prev = [0.0f64; LANES];
    let mut integral = [0.0f64; LANES];
    let mut fi_out = [0.0f64; LANES];
    let mut pos = [0.0f64; LANES];
    let mut speed = [0.0f64; LANES];
    let mut e_max = [0.0f64; LANES];
    let mut e_sum = [0.0f64; LANES];
    let mut m_max = [0.0f64; LANES];
    let mut m_sq = [0.0f64; LANES];
    let mut pending = [0.0f64; LANES];
    for step in 0..n {
        let theta_ref = profile.sample(step as f64 * ts).position;
        let e: [f64; LANES] = std::array::from_fn(|l| theta_ref - pos[l]);
        hd.copy_within(0..m - 1, 1);
        hd[0] = e;
        let mut fd = [0.0f64; LANES];
        let mut fi_next: [f64; LANES] = std::array::from_fn(|l| wi[0] * e[l]);
        for j in 0..m {
            for l in 0..LANES {
                fd[l] += wd[j] * hd[j][l];
            }
        }
        for j in 1..m {
            for l in 0..LANES {
                fi_next[l] += wi[j] * hi[j - 1][l];
            }
        }
        let mut take = [true; LANES];
        for l in 0..LANES {
            let c = Coefs {
                kp: kp[l],
                ki_ts: ki_ts[l],
                kd: kd[l],
                kfi: kfi[l],
                kfd: kfd[l],
            };
            let t = Terms {
                e: e[l],
                d1: rules::difference(e[l], e_prev[l], ts),
                fd: fd[l],
                q: integral[l],
                fi_out: fi_out[l],
                fi_next: fi_next[l],
            };
            let o = rules::step(&c, limit, &t);
            integral[l] = o.q;
            fi_out[l] = o.fi_out;
            take[l] = o.take;
            e_prev[l] = e[l];
            let mk = o.torque;
            e_max[l] = e_max[l].max(e[l].abs());
            e_sum[l] += e[l].abs();
            m_max[l] = m_max[l].max(mk.abs());
            m_sq[l] += mk * mk;
            let applied = if NEXT_SYNC {
                std::mem::replace(&mut pending[l], mk)
            } else {
                mk
            };
            let st = zoh.apply(
                PlantState {
                    position: pos[l],
                    speed: speed[l],
                },
                applied,
            );
            pos[l] = st.position;
            speed[l] = st.speed;
        }
        if take == [true; LANES] {
            hi.copy_within(0..m - 1, 1);
            hi[0] = e;
        } else {
            for j in (1..m).rev() {
                for l in 0..LANES {
                    if take[l] {
                        hi[j][l] = hi[j - 1][l];
                    }
                }
            }
            for l in 0..LANES {
                if take[l] {
                    hi[0][l] = e[l];
                }
            }
        }
    }
    let samples = n.max(1) as f64;
    std::array::from_fn(|l| Metrics {
        e_max: e_max[l],
        e_mean: e_sum[l] / samples,
        m_max: m_max[l],
        e_c: m_sq[l] * ts,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::control::{PiLambdaDMuGains, PidGains, PiiddGains};

    fn preset(name: &str) -> Config {
        Config::load(
            &std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
                .join("config")
                .join(name),
        )
        .unwrap()
    }

    fn close(a: f64, b: f64) -> bool {
        (a - b).abs() <= 1e-9 * a.abs().max(b.abs()).max(1e-12)
    }

    /// The real-world path against the exact one, each limit by a second method: with no option
    /// but a transport delay d it is the on-receipt DTS at d → 0 and the next-SYNC DTS (a delay of
    /// one whole period, the exact path's own loop) as d → Ts.
    #[test]
    fn transport_delay_spans_on_receipt_to_next_sync() {
        let c = preset("piidd-h.toml");
        let driven = SimSpec::as_driven(&c).unwrap();
        let on_receipt = simulate(&driven, false).unwrap().metrics;
        let next_sync = simulate(
            &SimSpec {
                torque_apply: TorqueApply::NextSync,
                ..driven.clone()
            },
            false,
        )
        .unwrap()
        .metrics;
        let delayed = |d: f64| {
            let spec = SimSpec {
                real_world: RealWorld {
                    transport_delay: d,
                    ..RealWorld::default()
                },
                ..driven.clone()
            };
            assert!(!spec.real_world.is_ideal());
            simulate(&spec, false).unwrap().metrics
        };
        let ts = c.controller.period;
        let (near0, near_ts) = (delayed(1e-9 * ts), delayed((1.0 - 1e-9) * ts));
        for (a, b, what) in [
            (near0.e_max, on_receipt.e_max, "e_max at d → 0"),
            (near0.e_mean, on_receipt.e_mean, "e_mean at d → 0"),
            (near_ts.e_max, next_sync.e_max, "e_max at d → Ts"),
            (near_ts.e_mean, next_sync.e_mean, "e_mean at d → Ts"),
        ] {
            assert!(((a - b) / b).abs() < 1e-6, "{what}: {a} vs {b}");
        }
        // In between, the figures move from one to the other.
        let half = delayed(0.5 * ts);
        let (lo, hi) = if on_receipt.e_mean < next_sync.e_mean {
            (on_receipt.e_mean, next_sync.e_mean)
        } else {
            (next_sync.e_mean, on_receipt.e_mean)
        };
        assert!(half.e_mean > lo && half.e_mean < hi, "{half:?}");
    }

    #[test]
    fn noise_without_counts_is_refused() {
        let spec = SimSpec {
            real_world: RealWorld {
                encoder_noise: 1.0,
                ..RealWorld::default()
            },
            ..SimSpec::ideal(&preset("pid.toml")).unwrap()
        };
        assert!(matches!(
            simulate(&spec, false),
            Err(SimError::NoiseWithoutCounts)
        ));
    }

    /// The batch against the scalar simulation (itself checked against Table 2) for every law,
    /// with and without a torque limit that the anti-windup hold has to act on, in runs longer
    /// and shorter than a batch, with a non-batchable spec in between.
    #[test]
    fn batch_agrees_with_the_scalar_simulation() {
        let base = SimSpec::ideal(&preset("piidd-h.toml")).unwrap();
        let mut specs = Vec::new();
        for limit in [None, Some(0.3)] {
            for i in 0..11 {
                let f = 1.0 + 0.07 * i as f64;
                let mut s = base.clone();
                s.controller.torque_limit = limit;
                s.controller.gains = match i % 3 {
                    0 => Gains::Piidd(PiiddGains {
                        kp: 0.33 * f,
                        ki: 0.005,
                        khi: 0.093 * f,
                        kd: 0.035,
                        khd: 0.25 / f,
                    }),
                    1 => Gains::Pid(PidGains {
                        kp: 0.25 * f,
                        ki: 0.005,
                        kd: 0.035 * f,
                    }),
                    _ => Gains::PiLambdaDMu(PiLambdaDMuGains {
                        kp: 0.3 * f,
                        kfi: 0.05,
                        kfd: 0.1,
                        lambda: 0.7,
                        mu: 0.4,
                    }),
                };
                specs.push(s);
            }
            let mut long = base.clone();
            long.controller.memory = 40;
            long.controller.torque_limit = limit;
            specs.extend(std::iter::repeat_n(long, 9));
        }
        // The torque one period late, batched too.
        for i in 0..10 {
            let mut s = base.clone();
            s.torque_apply = TorqueApply::NextSync;
            s.controller.gains = Gains::Pid(PidGains {
                kp: 0.2 + 0.01 * i as f64,
                ki: 0.005,
                kd: 0.03,
            });
            specs.push(s);
        }
        let mut driven = SimSpec::as_driven(&preset("piidd-l.toml")).unwrap();
        driven.torque_apply = TorqueApply::NextSync;
        specs.insert(5, driven);
        // Same kind, sorted, so most of them batch.
        specs.sort_by_key(|s| s.controller.gains.law_name());
        let batch = simulate_batch(&specs).unwrap();
        assert_eq!(batch.len(), specs.len());
        let mut saturated = 0;
        for (s, b) in specs.iter().zip(&batch) {
            let a = simulate(s, false).unwrap().metrics;
            if s.controller.torque_limit.is_some_and(|l| a.m_max >= l) {
                saturated += 1;
            }
            for (x, y) in [
                (a.e_max, b.e_max),
                (a.e_mean, b.e_mean),
                (a.m_max, b.m_max),
                (a.e_c, b.e_c),
            ] {
                assert!(
                    close(x, y),
                    "{:?}: scalar {x} batch {y}",
                    s.controller.gains
                );
            }
        }
        assert!(
            saturated > 5,
            "the limit must bite in some runs: {saturated}"
        );
    }
}
