//! The seam between the daemon's services and the real-time loop: the [`Axis`] trait, and the
//! [`AxisSet`] of named axes the control socket serves.
//!
//! The control socket, the watchdog and the reload path see each axis only through this trait;
//! the RT thread's handle implements it, tests implement it with a fake. Moves of several axes
//! that must begin in one cycle go through the set's [`AxisGroup`]. Every method must return
//! quickly and never block on the RT thread: the services run on one tokio thread and call these
//! from async tasks. Nothing here decides policy; it only carries requests and snapshots.

use serde::{Deserialize, Serialize};
use thiserror::Error;

use crate::axis::excitation::{IdentifyPlan, IdentifySpec};
use crate::axis::telemetry::CycleSample;
use crate::control::{FilterSpec, Gains, LiveTuning};
use crate::limits::TorqueLimit;

/// What the axis is doing.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "state", rename_all = "kebab-case")]
pub enum AxisState {
    /// Power stage off or not yet enabled: no torque is applied.
    Idle,
    /// Enabled and holding its position under closed-loop control.
    Holding,
    /// Following a move towards `target`.
    Moving,
    /// Braking a move to a standstill after a stop request.
    Stopping,
    /// Torque removed after a fault; a fault reset is needed before any move.
    Fault {
        /// What went wrong, for people.
        reason: String,
    },
}

impl AxisState {
    /// A short word for people: `idle`, `holding`, `moving`, `stopping`, `fault`.
    pub fn word(&self) -> &'static str {
        match self {
            AxisState::Idle => "idle",
            AxisState::Holding => "holding",
            AxisState::Moving => "moving",
            AxisState::Stopping => "stopping",
            AxisState::Fault { .. } => "fault",
        }
    }
}

/// Loop-timing figures, µs: how late the cycles woke against their deadlines.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct LatencySummary {
    /// Median, µs.
    pub p50_us: f64,
    /// 99th percentile, µs.
    pub p99_us: f64,
    /// Largest seen, µs.
    pub max_us: f64,
}

/// A cheap snapshot of the axis, in SI units.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct AxisStatus {
    /// What it is doing.
    #[serde(flatten)]
    pub state: AxisState,
    /// θ, rad.
    pub position: f64,
    /// The target of the current or last move, rad, if there was one.
    pub target: Option<f64>,
    /// The gains in force.
    pub gains: Gains,
    /// The torque filter in force (`[controller.filter]` or as last retuned).
    #[serde(default)]
    pub filter: FilterSpec,
    /// Control cycles run since start.
    pub cycles: u64,
    /// Faults seen since start.
    pub faults: u64,
    /// Cycles whose TPDO1 did not arrive in time (missed exchanges) since start.
    #[serde(default)]
    pub missed: u64,
    /// Cycles whose TPDO2 (`[drive].feedback`: velocity and torque actual) did not arrive in
    /// time, while the loop ran, since start (no missed exchange: the position came).
    #[serde(default)]
    pub feedback_missed: u64,
    /// The host-side zero: the drive's position, rad, that counts as 0 (`ctl home`); every
    /// position, target and soft limit here counts from it.
    #[serde(default)]
    pub zero: f64,
    /// Cycle wake-up latency.
    pub latency: LatencySummary,
    /// The host torque limit in force and where it came from (decided at bring-up).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub torque_limit: Option<TorqueLimit>,
    /// Cycles since start with the law at the host torque limit (its output clipped).
    #[serde(default)]
    pub saturated_cycles: u64,
    /// Cycles since start whose statusword reported the drive's internal limit active (bit 11).
    #[serde(default)]
    pub drive_limit_cycles: u64,
}

impl AxisStatus {
    /// An axis holding at 0 with `gains` after `cycles` cycles, nothing else seen: no fault, no
    /// miss, no limit, no latency (what stand-in axes report).
    pub fn holding(gains: Gains, cycles: u64) -> Self {
        Self {
            state: AxisState::Holding,
            position: 0.0,
            target: None,
            gains,
            filter: FilterSpec::NONE,
            cycles,
            faults: 0,
            missed: 0,
            feedback_missed: 0,
            zero: 0.0,
            latency: LatencySummary::default(),
            torque_limit: None,
            saturated_cycles: 0,
            drive_limit_cycles: 0,
        }
    }
}

/// Samples from the services' ring of an axis' last cycles ([`Axis::samples`]).
#[derive(Debug, Clone, PartialEq)]
pub struct SampleWindow {
    /// The ring's samples with `k >= since`, oldest first, at most as many as asked.
    pub samples: Vec<CycleSample>,
    /// The `k` to ask for next: one past the last sample given; with none given, `since` (or
    /// one past the newest held, when `since` is beyond it).
    pub next: u64,
    /// Telemetry items the RT side's queue dropped since start (a full queue drops and counts;
    /// the loop never waits for a reader).
    pub dropped: u64,
    /// The oldest `k` the ring holds (`next` when it is empty).
    pub oldest: u64,
    /// The loop's period Ts, s.
    pub period: f64,
}

/// A request to the axis.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(tag = "cmd", rename_all = "kebab-case")]
pub enum AxisCommand {
    /// Move to an absolute position, rad.
    Move {
        /// rad
        target: f64,
        /// Record the move for at least this many seconds from its start.
        #[serde(default, skip_serializing_if = "Option::is_none")]
        record: Option<f64>,
    },
    /// Stop the current move and hold.
    Stop,
    /// Clear a fault and bring the drive back to holding.
    FaultReset,
    /// Take the current position as zero (refused unless holding).
    Home,
}

/// Why the axis refused a request.
#[derive(Debug, Clone, PartialEq, Error, Serialize, Deserialize)]
#[serde(tag = "kind", content = "detail", rename_all = "kebab-case")]
pub enum AxisError {
    /// The request does not fit what the axis is doing now.
    #[error("not possible while {state}: {detail}")]
    WrongState {
        /// The state word, as [`AxisState::word`].
        state: String,
        /// What would be needed.
        detail: String,
    },
    /// A value is out of range (a non-finite target, a target beyond the travel…).
    #[error("invalid request: {0}")]
    Invalid(String),
    /// The gains cannot be taken (another law, a refused value…).
    #[error("gains refused: {0}")]
    Gains(String),
    /// The real-time loop is not running or did not take the request.
    #[error("axis unavailable: {0}")]
    Unavailable(String),
}

/// The axis as the services see it; implemented by the RT thread's handle.
pub trait Axis: Send + Sync {
    /// A cheap snapshot.
    fn status(&self) -> AxisStatus;
    /// Hand a command to the loop; `Ok` means it was accepted, not that it is done.
    fn command(&self, cmd: AxisCommand) -> Result<(), AxisError>;
    /// Hand new gains and torque filter to the loop, applied together and bumplessly at a cycle
    /// boundary.
    fn retune(&self, tuning: LiveTuning) -> Result<(), AxisError>;
    /// Plan an identification move ([`crate::axis::excitation`]) and hand it to the loop;
    /// `Ok` gives the plan (accepted, not done). By default: not available.
    fn identify(&self, spec: IdentifySpec) -> Result<IdentifyPlan, AxisError> {
        let _ = spec;
        Err(AxisError::Unavailable(
            "this axis does not run identification moves".into(),
        ))
    }
    /// The cycle counter: it advances while the loop runs (the watchdog's evidence of life).
    fn progressed(&self) -> u64;
    /// The flight record (`fault-<unix ms>-<axis>.csv`, in the axis' records directory) of its
    /// last fault, once written (`ctl status` shows it as `flight_record`). By default: none.
    fn flight_record(&self) -> Option<String> {
        None
    }
    /// The last cycles' samples kept on the services' side, from cycle `since` on, at most
    /// `max`. By default: not available.
    fn samples(&self, since: u64, max: usize) -> Result<SampleWindow, AxisError> {
        let _ = (since, max);
        Err(AxisError::Unavailable(
            "this axis keeps no samples of its cycles".into(),
        ))
    }
}

/// Several axes begun on one cycle: implemented by the loop's group of handles.
pub trait AxisGroup: Send + Sync {
    /// Start moves of the axes (index in the set, target rad) in the same cycle, time-scaled
    /// to end together with `together`, each recorded at least `record` s. All or none start.
    fn move_together(
        &self,
        moves: &[(usize, f64)],
        together: bool,
        record: Option<f64>,
    ) -> Result<(), AxisError>;
}

/// The named axes of one loop, in the configuration's order.
#[derive(Clone)]
pub struct AxisSet {
    axes: Vec<(String, std::sync::Arc<dyn Axis>)>,
    group: Option<std::sync::Arc<dyn AxisGroup>>,
}

impl AxisSet {
    /// A set of one axis (named "axis", the name a configuration without `[[axis]]` gives).
    pub fn single(axis: std::sync::Arc<dyn Axis>) -> Self {
        Self {
            axes: vec![("axis".into(), axis)],
            group: None,
        }
    }

    /// A set of named axes and, for moves begun together, their group.
    pub fn new(
        axes: Vec<(String, std::sync::Arc<dyn Axis>)>,
        group: Option<std::sync::Arc<dyn AxisGroup>>,
    ) -> Self {
        Self { axes, group }
    }

    /// The names, in order.
    pub fn names(&self) -> impl Iterator<Item = &str> {
        self.axes.iter().map(|(n, _)| n.as_str())
    }

    /// How many axes.
    pub fn len(&self) -> usize {
        self.axes.len()
    }

    /// No axis at all?
    pub fn is_empty(&self) -> bool {
        self.axes.is_empty()
    }

    /// The axes with their names.
    pub fn iter(&self) -> impl Iterator<Item = (&str, &dyn Axis)> {
        self.axes.iter().map(|(n, a)| (n.as_str(), a.as_ref()))
    }

    /// The index of the axis named `name`.
    pub fn index(&self, name: &str) -> Result<usize, AxisError> {
        self.axes
            .iter()
            .position(|(n, _)| n == name)
            .ok_or_else(|| {
                AxisError::Invalid(format!(
                    "no axis {name:?}; the axes are {}",
                    self.names().collect::<Vec<_>>().join(", ")
                ))
            })
    }

    /// The axis named `name`, or the only one when `name` is `None`; several axes and no name is
    /// an error that lists them.
    pub fn pick(&self, name: Option<&str>) -> Result<&dyn Axis, AxisError> {
        match name {
            Some(n) => Ok(self.axes[self.index(n)?].1.as_ref()),
            None if self.axes.len() == 1 => Ok(self.axes[0].1.as_ref()),
            None => Err(AxisError::Invalid(format!(
                "{} axes run here: name one with \"axis\" (ctl --axis NAME): {}",
                self.axes.len(),
                self.names().collect::<Vec<_>>().join(", ")
            ))),
        }
    }

    /// The group that begins moves of several axes together, if the loop has one.
    pub fn group(&self) -> Option<&dyn AxisGroup> {
        self.group.as_deref()
    }

    /// The cycle counter of the loop (all axes share it): the watchdog's evidence of life.
    pub fn progressed(&self) -> u64 {
        self.axes.first().map_or(0, |(_, a)| a.progressed())
    }
}

#[cfg(test)]
pub(crate) mod fake {
    //! A fake axis for the services' tests: it records what it is asked and answers by rule.

    use std::sync::atomic::{AtomicU64, Ordering};
    use std::sync::Mutex;

    use super::*;
    use crate::axis::handle::SampleRing;
    use crate::control::PidGains;

    /// Records commands; refuses moves while in fault and non-finite targets.
    pub struct FakeAxis {
        pub status: Mutex<AxisStatus>,
        pub commands: Mutex<Vec<AxisCommand>>,
        pub cycles: AtomicU64,
        /// What `samples` answers from (period 6 ms); tests push into it.
        pub ring: Mutex<SampleRing>,
    }

    impl FakeAxis {
        pub fn new() -> Self {
            Self {
                status: Mutex::new(AxisStatus {
                    state: AxisState::Holding,
                    position: 0.5,
                    target: None,
                    gains: Gains::Pid(PidGains {
                        kp: 0.25,
                        ki: 0.005,
                        kd: 0.035,
                    }),
                    filter: FilterSpec::NONE,
                    cycles: 0,
                    faults: 0,
                    missed: 0,
                    feedback_missed: 0,
                    zero: 0.0,
                    latency: LatencySummary {
                        p50_us: 12.0,
                        p99_us: 40.0,
                        max_us: 95.0,
                    },
                    torque_limit: None,
                    saturated_cycles: 0,
                    drive_limit_cycles: 0,
                }),
                commands: Mutex::new(Vec::new()),
                cycles: AtomicU64::new(0),
                ring: Mutex::new(SampleRing::new(64)),
            }
        }
    }

    impl Axis for FakeAxis {
        fn status(&self) -> AxisStatus {
            let mut s = self.status.lock().unwrap().clone();
            s.cycles = self.cycles.load(Ordering::Relaxed);
            s
        }
        fn command(&self, cmd: AxisCommand) -> Result<(), AxisError> {
            let mut s = self.status.lock().unwrap();
            match (&s.state, cmd) {
                (AxisState::Fault { .. }, AxisCommand::Move { .. }) => {
                    return Err(AxisError::WrongState {
                        state: "fault".into(),
                        detail: "reset the fault first".into(),
                    })
                }
                (_, AxisCommand::Move { target, .. }) => {
                    s.state = AxisState::Moving;
                    s.target = Some(target);
                }
                (_, AxisCommand::Stop) => s.state = AxisState::Stopping,
                (_, AxisCommand::FaultReset) => s.state = AxisState::Holding,
                (_, AxisCommand::Home) => {
                    s.target = s.target.map(|t| t - s.position);
                    s.zero += s.position;
                    s.position = 0.0;
                }
            }
            self.commands.lock().unwrap().push(cmd);
            Ok(())
        }
        fn retune(&self, t: LiveTuning) -> Result<(), AxisError> {
            let mut s = self.status.lock().unwrap();
            if t.gains.law_name() != s.gains.law_name() {
                return Err(AxisError::Gains("another law".into()));
            }
            s.gains = t.gains;
            s.filter = t.filter;
            Ok(())
        }
        fn progressed(&self) -> u64 {
            self.cycles.load(Ordering::Relaxed)
        }
        fn samples(&self, since: u64, max: usize) -> Result<SampleWindow, AxisError> {
            Ok(self.ring.lock().unwrap().window(since, max, 0, 0.006))
        }
    }
}
