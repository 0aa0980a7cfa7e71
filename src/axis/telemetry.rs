//! What crosses between the real-time cycle and the services: requests in, telemetry out.
//!
//! Every type here is `Copy` and heap-free, so it travels through the wait-free rings of
//! [`crate::rt::handoff`] without the RT side ever allocating or locking.

use crate::control::{Gains, LiveTuning};
use crate::servo::{FaultKind, ServoRefusal, ServoState};
use crate::trajectory::Multisine;

/// New gains and torque filter for one axis' loop, through its tuning mailbox; `seq` numbers
/// them (per axis, from 1; 0 is the tuning the loop starts with) so the services can tell which
/// one the loop reports in force ([`AxisEvent::TuningApplied`] carries the gains and `seq`, not
/// the filter, to keep every telemetry item small).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Retune {
    /// Its number.
    pub seq: u64,
    /// The gains and the filter.
    pub tuning: LiveTuning,
}

/// A request from the services to the RT cycle.
// Inline, not boxed: requests are Copy through the wait-free ring, and a Box would be freed on
// the RT side.
#[allow(clippy::large_enum_variant)]
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum AxisRequest {
    /// Move to `target` rad; `id` names the move in the records.
    Move {
        /// rad
        target: f64,
        /// The move's record id.
        id: u64,
        /// Keep the move (and its record) open until it has this many samples, even after the
        /// profile ends (0: end with the profile).
        record_samples: u64,
    },
    /// An identification move: follow `reference` (planned around 0) around the current
    /// reference; recorded like a move.
    Identify {
        /// The reference, planned by [`crate::axis::excitation::plan`].
        reference: Multisine,
        /// The move's record id.
        id: u64,
        /// As for [`AxisRequest::Move`].
        record_samples: u64,
    },
    /// A torque excitation: hold the current reference while `torque` (N·m, planned around 0)
    /// is added to the law's output ([`crate::servo::Servo::start_torque_excitation`]);
    /// recorded like a move.
    ExciteTorque {
        /// The torque multisine, planned by [`crate::axis::excitation::plan_torque`].
        torque: Multisine,
        /// The move's record id.
        id: u64,
        /// As for [`AxisRequest::Move`].
        record_samples: u64,
    },
    /// Brake to a stop.
    Stop,
    /// "Current position is zero" ([`crate::servo::Servo::set_zero_here`]): refused unless the
    /// axis holds.
    Zero,
    /// Leave Fault and re-enable the drive.
    FaultReset,
}

/// Most axes one cycle drives (one host core's drives).
pub const MAX_AXES: usize = crate::drive::MAX_DRIVES;

/// A request to the RT cycle of all axes.
#[allow(clippy::large_enum_variant)]
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum CycleRequest {
    /// To axis `axis` (its index in the configuration's order).
    Axis {
        /// The axis.
        axis: u8,
        /// What it is to do.
        request: AxisRequest,
    },
    /// Moves of several axes, begun in the same cycle.
    Moves(MoveSet),
    /// Every axis braked to a stop, then torque 0 and Disable voltage; the loop ends (graceful
    /// shutdown).
    Shutdown,
}

/// One axis's part of a [`MoveSet`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SetMove {
    /// rad
    pub target: f64,
    /// The move's record id.
    pub id: u64,
    /// As for [`AxisRequest::Move`].
    pub record_samples: u64,
}

/// Moves of several axes begun in the same cycle; with `together`, each is slowed in time so
/// that all end when the longest does ([`crate::servo::Servo::start_move_lasting`]). If any axis
/// cannot move (not running, in fault, a bad target) none of them starts.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MoveSet {
    /// The move of axis `i`, if it takes part.
    pub moves: [Option<SetMove>; MAX_AXES],
    /// Time-scale the moves to end together.
    pub together: bool,
}

/// How a move ended, as the RT side reports it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum MoveEnd {
    /// Reached its target.
    Completed,
    /// Ended by a stop request (or superseded by a new move).
    Stopped,
    /// Ended by a fault.
    Fault(FaultKind),
    /// Ended by shutdown.
    Shutdown,
}

/// A rare event of the RT cycle, for the log and the status.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum AxisEvent {
    /// The drive reached Operation enabled; the loop holds position.
    Enabled,
    /// A fault: torque 0, drive disabled.
    Fault(FaultKind),
    /// A request was refused.
    Refused(ServoRefusal),
    /// A shutdown found the axis moving: it is braked on the host-side ramp first.
    ShutdownBraking {
        /// The axis' speed when braking began, rad/s.
        speed: f64,
    },
    /// A new tuning took effect at this cycle (the law took it: these are the gains in force,
    /// with the filter of [`Retune`] `seq`).
    TuningApplied {
        /// The gains now in force.
        gains: Gains,
        /// The [`Retune`] they came with.
        seq: u64,
    },
    /// A new tuning could not be installed (the law refused it); the running one stays.
    TuningRefused {
        /// The [`Retune`] refused.
        seq: u64,
    },
    /// One TPDO did not arrive in time: the cycle stepped the servo on the position its rule
    /// predicts (`Servo::step_missed`); `consecutive` so far.
    TpdoMissed {
        /// Misses in a row.
        consecutive: u32,
    },
    /// The cycle's TPDO2 (`[drive].feedback`: velocity and torque actual) did not arrive in
    /// time; TPDO1 did, so the loop stepped as usual (this is no missed exchange); the cycle's
    /// velocity and torque actual are unknown. `consecutive` so far.
    FeedbackMissed {
        /// Misses in a row.
        consecutive: u32,
    },
    /// The current position became zero: `zero` is the drive's position (0x6064 over its
    /// counts per radian, rad) that now counts as 0 (the services keep it in the state
    /// directory).
    Zeroed {
        /// rad, in the drive's frame.
        zero: f64,
    },
    /// A move began (an identification move too: its target is its centre).
    MoveStarted {
        /// The move's id.
        id: u64,
        /// Its target, rad.
        target: f64,
    },
    /// A move ended.
    MoveEnded {
        /// The move's id.
        id: u64,
        /// How.
        end: MoveEnd,
    },
    /// The drive is disabled and the loop is ending.
    ShutDown,
    /// A move set was refused as a whole: the axis named could not start its part.
    MovesRefused {
        /// The axis that could not move.
        axis: u8,
        /// Why.
        why: ServoRefusal,
    },
    /// The fault policy stops this axis because axis `axis` faulted: it is braked on its
    /// host-side ramp, then disabled (a [`FaultKind::PeerFault`]).
    PeerStopping {
        /// The axis that faulted.
        axis: u8,
    },
    /// The axis was found beyond a soft travel limit: it is braked on its host-side ramp
    /// under its law, then faulted ([`FaultKind::SoftLimit`]).
    TravelStopping {
        /// The limit crossed, rad.
        limit: f64,
        /// The position found beyond it, rad.
        position: f64,
    },
}

impl Telemetry {
    /// The axis this is about.
    pub fn axis(&self) -> u8 {
        match self {
            Telemetry::Sample(s) => s.axis,
            Telemetry::Event { axis, .. } => *axis,
        }
    }
}

/// One cycle as the RT side measured it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CycleSample {
    /// The axis (its index in the configuration's order).
    pub axis: u8,
    /// Cycle index (cycles run; deadlines the loop skipped do not count).
    pub k: u64,
    /// k·Ts, s (the loop's time in cycles run).
    pub t: f64,
    /// θ_ref, rad.
    pub reference: f64,
    /// θ, rad.
    pub position: f64,
    /// e, rad.
    pub error: f64,
    /// M, N·m, as commanded (after the limits; 0 in a faulting or faulted cycle).
    pub torque: f64,
    /// The torque the law asked for before the limits, N·m (0 where the cycle commands 0 for a
    /// fault).
    pub torque_law: f64,
    /// The drive's velocity actual 0x606C of this cycle's TPDO2, rad/s (the position's scale
    /// and polarity); NaN with `[drive].feedback = false` or when TPDO2 did not come.
    pub velocity_actual: f64,
    /// The drive's torque actual 0x6077 of this cycle's TPDO2, N·m (per mille of the rated
    /// torque); NaN as `velocity_actual`.
    pub torque_actual: f64,
    /// Wake-up latency, ns.
    pub latency_ns: u64,
    /// The servo's state after the cycle.
    pub state: ServoState,
    /// The move this cycle belongs to (0: none).
    pub move_id: u64,
    /// The law was at its own torque limit (the host torque limit) this cycle.
    pub saturated: bool,
    /// The drive reported its internal limit active (statusword bit 11) this cycle.
    pub drive_limit: bool,
    /// The cycle's TPDO1 did not come in time: θ is the servo's prediction
    /// (`Servo::step_missed`), the drive's actuals are unknown.
    pub missed: bool,
}

/// Everything the RT side reports, in order.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Telemetry {
    /// One cycle with feedback.
    Sample(CycleSample),
    /// An event.
    Event {
        /// The axis (its index in the configuration's order).
        axis: u8,
        /// The cycle it happened in.
        k: u64,
        /// What happened.
        event: AxisEvent,
    },
}
