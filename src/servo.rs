//! The servo cycle: one period's computation from a position reading to a torque command, and the
//! supervision that belongs to it (following error, encoder jumps).
//!
//! Data flows one way, as the physics does: encoder counts (i32, wrapping) → unwrapped counts →
//! radians → error against the reference of the current move → control law → torque limit → per
//! mille of rated torque. The state machine is Holding (a constant reference) → Moving (a planned
//! [`Profile`]: a trapezoid to a target, or the multisine of an identification move around the
//! current reference) → Holding, with Stopping (braking the reference at the acceleration limit) in
//! between when asked, and Fault, where the torque is 0 until a fault reset.
//!
//! A torque excitation (`fracaxis ctl bode --excite torque`, [`Servo::start_torque_excitation`])
//! is a move whose reference dwells where it is while a planned multisine torque d(t) is added
//! to the law's output: after the law (its terms, `[controller.filter]` and its own limit) and
//! before the host torque limit and the per-mille rounding, so the commanded M — what the drive
//! applies, and what the record's `M` column holds — is the torque that reached the plant, and
//! Θ/M is the plant whatever the law did. The law does not see d (its anti-windup judges its own
//! output); the excitation ends with its move (completed, stopped, faulted, or replaced by
//! another move).
//!
//! This module decides nothing about CAN and reads no clock: the real-time thread feeds it the
//! reading of each cycle and sends what it returns. Its step allocates nothing, locks nothing and
//! logs nothing; moves are planned in it without allocation too.

use serde::{Deserialize, Serialize};

use crate::control::law::{Law, LawError};
use crate::control::{Gains, LiveTuning};
use crate::limits::{TorqueLimit, Travel};
use crate::trajectory::{Multisine, Profile, Trapezoid};
use crate::units::{self, Unwrapper};

/// Why the axis is in Fault. Copy, so it can cross lock-free queues.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case", tag = "kind")]
pub enum FaultKind {
    /// |e| exceeded the configured following-error limit.
    FollowingError,
    /// The position changed more in one period than the axis can physically move.
    EncoderJump,
    /// The drive's heartbeat stopped.
    HeartbeatLost,
    /// No TPDO for too many consecutive cycles.
    TpdoMissing,
    /// The drive sent an emergency message.
    Emcy {
        /// The EMCY error code.
        code: u16,
    },
    /// The statusword reports Fault or Fault reaction active.
    DriveFault,
    /// The CAN controller reported bus-off, error passive or another problem.
    BusError,
    /// Too many overruns in a row: the loop cannot keep its period.
    Overruns,
    /// The drive left Operation enabled on its own.
    DriveDisabled,
    /// Another axis on the bus faulted and the fault policy stops every axis: this one was
    /// braked to a stop on its host-side ramp under its law, then disabled.
    PeerFault {
        /// The index (in the configuration's order) of the axis that faulted first.
        axis: u8,
    },
    /// The measured position crossed a soft travel limit (`[safety].min_position` /
    /// `max_position`) in closed loop: the axis was braked to a stop on its host-side ramp
    /// under its law, then disabled.
    SoftLimit {
        /// The limit crossed, rad.
        limit: f64,
        /// The position measured when it was found beyond it, rad.
        position: f64,
    },
    /// In cyclic synchronous torque mode, Operation enabled, the drive's statusword bit 12
    /// said "target torque ignored" (0) for `tpdo_missing_limit` cycles in a row.
    TargetIgnored {
        /// Cycles in a row.
        cycles: u32,
    },
}

impl FaultKind {
    /// A fixed text for the fault kind, for records and logs (no allocation: usable in the RT
    /// thread's Copy messages).
    pub fn label(&self) -> &'static str {
        match self {
            FaultKind::FollowingError => "following error over the limit",
            FaultKind::EncoderJump => "encoder jump",
            FaultKind::HeartbeatLost => "drive heartbeat lost",
            FaultKind::TpdoMissing => "TPDO missing",
            FaultKind::Emcy { .. } => "EMCY from the drive",
            FaultKind::DriveFault => "drive reports Fault",
            FaultKind::BusError => "CAN bus error",
            FaultKind::Overruns => "burst of overruns",
            FaultKind::DriveDisabled => "drive left Operation enabled",
            FaultKind::PeerFault { .. } => "another axis faulted",
            FaultKind::SoftLimit { .. } => "soft travel limit crossed",
            FaultKind::TargetIgnored { .. } => "drive ignores the target torque",
        }
    }
}

impl std::fmt::Display for FaultKind {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            FaultKind::FollowingError => write!(f, "following error over the limit"),
            FaultKind::EncoderJump => write!(f, "encoder jump no physical motion could make"),
            FaultKind::HeartbeatLost => write!(f, "drive heartbeat lost"),
            FaultKind::TpdoMissing => write!(f, "TPDO missing"),
            FaultKind::Emcy { code } => write!(f, "EMCY 0x{code:04X} from the drive"),
            FaultKind::DriveFault => write!(f, "drive reports Fault"),
            FaultKind::BusError => write!(f, "CAN bus error"),
            FaultKind::Overruns => write!(f, "burst of overruns"),
            FaultKind::DriveDisabled => write!(f, "drive left Operation enabled"),
            FaultKind::PeerFault { axis } => write!(
                f,
                "axis {axis} faulted; the fault policy stops every axis (braked, then disabled)"
            ),
            FaultKind::SoftLimit { limit, position } => write!(
                f,
                "soft travel limit {limit} rad crossed: position {position} rad (braked to a stop, then disabled)"
            ),
            FaultKind::TargetIgnored { cycles } => write!(
                f,
                "drive ignores the target torque: statusword bit 12 clear for {cycles} cycles in Operation enabled, cyclic synchronous torque"
            ),
        }
    }
}

/// What the axis is doing.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case", tag = "state")]
pub enum ServoState {
    /// Holding a constant reference.
    Holding,
    /// Following a planned move.
    Moving,
    /// Braking the reference to a stop.
    Stopping,
    /// Torque off until a fault reset.
    Fault {
        /// The first fault seen.
        fault: FaultKind,
    },
}

/// Limits and scales of the servo cycle, SI units.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ServoConfig {
    /// Ts, s.
    pub period: f64,
    /// 0x6064 counts per radian of the load ([`crate::drive::DriveInfo::counts_per_rad`]).
    pub counts_per_rad: f64,
    /// Rated torque, N·m (the unit of the per-mille command).
    pub rated_torque: f64,
    /// Largest torque command, per mille of rated (the drive's 0x6072 caps it too).
    pub max_torque_per_mille: u16,
    /// Following-error limit, rad (|e| above it faults); infinite to disable.
    pub following_error_limit: f64,
    /// Fastest physically possible speed, rad/s: a reading that implies more is an encoder jump.
    pub max_speed: f64,
    /// Acceleration limit of planned moves and of stops, rad/s².
    pub accel: f64,
    /// Speed limit of planned moves, rad/s.
    pub speed: f64,
    /// The largest acceleration a planned move may have, rad/s² (`[safety].max_accel`; infinite:
    /// none). A move whose trapezoid would exceed it, or [`ServoConfig::max_speed`], is refused.
    pub max_accel: f64,
    /// Soft travel limits: moves to a target outside are refused; a measured position beyond
    /// one in closed loop is reported once in [`ServoOutput::travel_crossed`].
    pub travel: Travel,
}

impl ServoConfig {
    /// The servo of an axis configured by `config` — `[safety]` supervision, `[trajectory]` move
    /// limits, the torque limit of `[controller]` — at `period` seconds, with the scales the drive
    /// itself reported (rated torque 0x6076 in N·m, counts per radian of the load from its factor
    /// group 0x608F, 0x6091, 0x6092, 0x60A8), the torque limit that of [`TorqueLimit::offline`]
    /// (the daemon uses [`ServoConfig::for_axis_limited`] with the limit decided at bring-up).
    pub fn for_axis(
        config: &crate::config::Config,
        period: f64,
        rated_torque: f64,
        counts_per_rad: f64,
    ) -> Result<Self, String> {
        let limit = TorqueLimit::effective(
            config.controller.torque_limit,
            config.drive.max_torque,
            rated_torque,
        );
        Self::for_axis_limited(config, period, rated_torque, counts_per_rad, limit.value)
    }

    /// [`ServoConfig::for_axis`] with the host torque limit `torque_limit` N·m (see
    /// [`crate::limits`]).
    pub fn for_axis_limited(
        config: &crate::config::Config,
        period: f64,
        rated_torque: f64,
        counts_per_rad: f64,
        torque_limit: f64,
    ) -> Result<Self, String> {
        let t = config.trajectory.ok_or_else(|| {
            format!(
                "{}: the daemon needs [trajectory] accel and speed: they limit every move",
                config.path.display()
            )
        })?;
        // The law's anti-windup must know the limit the command will actually meet.
        let max_torque_per_mille = ((torque_limit / rated_torque) * 1000.0)
            .floor()
            .clamp(0.0, i16::MAX as f64) as u16;
        Ok(Self {
            period,
            counts_per_rad,
            rated_torque,
            max_torque_per_mille,
            following_error_limit: config.safety.following_error_limit,
            max_speed: config.safety.max_speed,
            accel: t.accel,
            speed: t.speed,
            max_accel: config.safety.max_accel.unwrap_or(f64::INFINITY),
            travel: Travel::of(config),
        })
    }
}

/// What one cycle produced.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ServoOutput {
    /// The torque to command, per mille of rated torque (0 in Fault).
    pub torque_per_mille: i16,
    /// The same in N·m, after the limit and the rounding (what the drive will apply).
    pub torque: f64,
    /// The torque the law asked for before any limit (its own and the per-mille range), N·m
    /// (0 in Fault).
    pub torque_law: f64,
    /// θ, rad (unwrapped).
    pub position: f64,
    /// θ_ref, rad.
    pub reference: f64,
    /// e = θ_ref − θ, rad.
    pub error: f64,
    /// A fault raised by this cycle, if any (the state is already Fault).
    pub fault: Option<FaultKind>,
    /// The law was at its own torque limit this cycle ([`Law::saturated`]).
    pub saturated: bool,
    /// The drive reported its internal limit active (statusword bit 11) this cycle; the law
    /// held its integrators as at its own limit.
    pub drive_limit: bool,
    /// The measured position was found beyond a soft travel limit this cycle (reported once
    /// per crossing: again only after the axis was back within the limits): `(limit, position)`,
    /// rad. The servo is already braking its reference ([`Servo::stop`]); the cycle faults the
    /// axis once it stopped.
    pub travel_crossed: Option<(f64, f64)>,
}

/// A command refused by the servo.
#[derive(Debug, Clone, Copy, PartialEq, thiserror::Error)]
pub enum ServoRefusal {
    /// Moves are refused in Fault.
    #[error("the axis is in fault ({0}): send fault-reset first")]
    InFault(FaultKind),
    /// The target is not a finite number.
    #[error("move target must be a finite number of radians")]
    BadTarget,
    /// Fault reset outside Fault.
    #[error("no fault to reset")]
    NoFault,
    /// The axis is not closing its loop yet (its drive is still being enabled).
    #[error("the axis is not running yet (its drive is being enabled)")]
    NotRunning,
    /// Zeroing is refused unless the axis holds still, its loop closed.
    #[error("the axis must hold still to take its position as zero (it is moving, stopping or has no position yet)")]
    NotHolding,
    /// Zero would lie outside the soft travel limits, which are in the zeroed frame.
    #[error("zero is outside the soft travel limits [{min}, {max}] rad ([safety].min_position / max_position, which count from the zero): the axis would stand beyond them")]
    ZeroOutsideTravel {
        /// rad
        min: f64,
        /// rad
        max: f64,
    },
    /// The target lies outside the soft travel limits.
    #[error("move target {target} rad is outside the soft travel limits [{min}, {max}] rad ([safety].min_position / max_position)")]
    OutsideTravel {
        /// rad
        target: f64,
        /// rad
        min: f64,
        /// rad
        max: f64,
    },
    /// The move's trapezoid would exceed `[safety].max_speed` or `max_accel`.
    #[error("the move would reach {speed} rad/s and {accel} rad/s², beyond [safety].max_speed {max_speed} rad/s or max_accel {max_accel} rad/s²")]
    TooFast {
        /// The trapezoid's peak speed, rad/s.
        speed: f64,
        /// Its acceleration, rad/s².
        accel: f64,
        /// rad/s
        max_speed: f64,
        /// rad/s²
        max_accel: f64,
    },
}

/// The servo cycle of one axis.
#[derive(Debug)]
pub struct Servo {
    config: ServoConfig,
    law: Law,
    unwrapper: Unwrapper,
    state: ServoState,
    /// The last position read, rad (None before the first reading); after a missed exchange,
    /// the position predicted for it.
    position: Option<f64>,
    /// The last change of position per period, rad: the rule for a missed exchange repeats it.
    last_step: f64,
    /// Deadlines the loop skipped since the last cycle stepped (the thread was kept from
    /// running): the next reading then spans 1 + this many periods.
    skipped_phases: u64,
    /// The reference while Holding; the start of the move or stop otherwise.
    hold: f64,
    profile: Option<Profile>,
    /// Speed of the reference when a stop began, rad/s.
    stop_speed: f64,
    /// Cycles since the current move or stop began.
    elapsed_cycles: u64,
    /// Take the next reading as the hold reference (at start and after a fault reset).
    hold_next_reading: bool,
    /// The soft-limit check is armed: the position was within the travel limits since the last
    /// crossing (and since start).
    travel_armed: bool,
    /// The host-side zero: the drive's position (0x6064 unwrapped, in rad) that counts as 0.
    /// Every position, reference, move target and soft limit is relative to it.
    zero: f64,
    /// The torque multisine (N·m, around 0) added to the law's output while the current move
    /// (a dwell) runs: [`Servo::start_torque_excitation`].
    injection: Option<Multisine>,
}

impl Servo {
    /// A servo with this law, in Holding, taking the first reading as its reference.
    pub fn new(config: ServoConfig, law: Law) -> Self {
        Self {
            config,
            law,
            unwrapper: Unwrapper::new(),
            state: ServoState::Holding,
            position: None,
            last_step: 0.0,
            skipped_phases: 0,
            hold: 0.0,
            profile: None,
            stop_speed: 0.0,
            elapsed_cycles: 0,
            hold_next_reading: true,
            injection: None,
            travel_armed: false,
            zero: 0.0,
        }
    }

    /// This servo with its zero at the drive's position `zero` rad (0x6064 unwrapped over its
    /// counts per radian): the zero kept from an earlier run, set before the first reading.
    pub fn with_zero(mut self, zero: f64) -> Self {
        self.zero = zero;
        self
    }

    /// Put the zero at the drive's position `zero` rad, as [`Servo::with_zero`]: before the
    /// first reading only (later it would move every position at once).
    pub fn keep_zero(&mut self, zero: f64) {
        self.zero = zero;
    }

    /// The host-side zero: the drive's position, rad, that counts as 0.
    pub fn zero(&self) -> f64 {
        self.zero
    }

    /// Take the current position as zero ("current position is zero"): only while holding with
    /// a position read, and only if 0 lies within the soft travel limits (they count from the
    /// zero). Position and hold reference shift together, so the error, the law and the torque
    /// are unchanged: the axis does not move. The new zero (the drive's position, rad).
    pub fn set_zero_here(&mut self) -> Result<f64, ServoRefusal> {
        if let ServoState::Fault { fault } = self.state {
            return Err(ServoRefusal::InFault(fault));
        }
        let (ServoState::Holding, Some(here)) = (self.state, self.position) else {
            return Err(ServoRefusal::NotHolding);
        };
        let travel = self.config.travel;
        if !travel.contains(0.0) {
            return Err(ServoRefusal::ZeroOutsideTravel {
                min: travel.min,
                max: travel.max,
            });
        }
        self.zero += here;
        self.position = Some(0.0);
        self.hold -= here;
        Ok(self.zero)
    }

    /// The limits and scales it runs with.
    pub fn config(&self) -> &ServoConfig {
        &self.config
    }

    /// The current state.
    pub fn state(&self) -> ServoState {
        self.state
    }

    /// The law's gains.
    pub fn gains(&self) -> Gains {
        self.law.gains()
    }

    /// Where the current move ends (the hold position when not moving), rad.
    pub fn target(&self) -> f64 {
        match (self.state, self.profile) {
            (ServoState::Moving, Some(p)) => p.target(),
            _ => self.hold,
        }
    }

    /// The axis' speed over the last period, rad/s (0 before two readings).
    pub fn speed(&self) -> f64 {
        self.last_step / self.config.period
    }

    /// The last position read, rad.
    pub fn position(&self) -> Option<f64> {
        self.position
    }

    /// Change the gains and the torque filter bumplessly at this cycle boundary, both or
    /// neither ([`Law::retune`]).
    pub fn retune(&mut self, t: &LiveTuning) -> Result<(), LawError> {
        self.law.retune(t.gains, &t.filter)
    }

    /// The reference at this cycle, rad, advancing the move's clock.
    fn reference(&mut self) -> f64 {
        let t = self.elapsed_cycles as f64 * self.config.period;
        match self.state {
            ServoState::Moving => match self.profile {
                Some(p) if t < p.duration() => {
                    self.elapsed_cycles += 1;
                    p.sample(t).position
                }
                Some(p) => {
                    self.hold = p.target();
                    self.state = ServoState::Holding;
                    self.hold
                }
                None => self.hold,
            },
            ServoState::Stopping => {
                let v0 = self.stop_speed;
                let t_stop = v0.abs() / self.config.accel;
                if t < t_stop {
                    self.elapsed_cycles += 1;
                    self.hold + v0 * t - 0.5 * v0.signum() * self.config.accel * t * t
                } else {
                    self.hold += 0.5 * v0 * t_stop;
                    self.state = ServoState::Holding;
                    self.hold
                }
            }
            _ => self.hold,
        }
    }

    /// Start a trapezoidal move from the current reference to `target` rad.
    pub fn start_move(&mut self, target: f64) -> Result<(), ServoRefusal> {
        self.start_move_lasting(target, 0.0)
    }

    /// How long a move from the current reference to `target` takes at the configured
    /// acceleration and speed, s (`None` for a target the servo would refuse).
    pub fn move_duration(&self, target: f64) -> Option<f64> {
        let from = self.current_reference();
        Trapezoid::new(from, target, self.config.accel, self.config.speed)
            .ok()
            .map(|p| p.duration())
    }

    /// Start a move to `target` that lasts `duration` s if that is longer than its own duration:
    /// the profile of [`Servo::start_move`] slowed in time by s = duration / own duration (speed
    /// ÷ s, acceleration ÷ s²), so several axes started together end together. A shorter
    /// `duration` (0, say) is the move at its own pace.
    pub fn start_move_lasting(&mut self, target: f64, duration: f64) -> Result<(), ServoRefusal> {
        if let ServoState::Fault { fault } = self.state {
            return Err(ServoRefusal::InFault(fault));
        }
        if !target.is_finite() {
            return Err(ServoRefusal::BadTarget);
        }
        let travel = self.config.travel;
        if !travel.contains(target) {
            return Err(ServoRefusal::OutsideTravel {
                target,
                min: travel.min,
                max: travel.max,
            });
        }
        let from = self.current_reference();
        let own = self.move_duration(target).unwrap_or(0.0);
        let s = if duration.is_finite() && own > 0.0 && duration > own {
            duration / own
        } else {
            1.0
        };
        // Limits were validated with the configuration, so planning cannot fail here; if it
        // did, holding is the safe answer.
        let (accel, speed) = (self.config.accel / (s * s), self.config.speed / s);
        let peak = Trapezoid::new(from, target, accel, speed)
            .map(|p| p.peak_speed())
            .unwrap_or(speed);
        if peak > self.config.max_speed || accel > self.config.max_accel {
            return Err(ServoRefusal::TooFast {
                speed: peak,
                accel,
                max_speed: self.config.max_speed,
                max_accel: self.config.max_accel,
            });
        }
        match Trapezoid::new(from, target, accel, speed) {
            Ok(p) => {
                self.begin(from, Profile::Trapezoid(p));
                Ok(())
            }
            Err(_) => Err(ServoRefusal::BadTarget),
        }
    }

    /// Start an identification move: `reference` (planned around 0) followed around the
    /// current reference, which is its centre; returns that centre, rad.
    pub fn start_identify(&mut self, reference: Multisine) -> Result<f64, ServoRefusal> {
        if let ServoState::Fault { fault } = self.state {
            return Err(ServoRefusal::InFault(fault));
        }
        let from = self.current_reference();
        self.begin(from, Profile::Multisine(reference.around(from)));
        Ok(from)
    }

    /// Start a torque excitation: the reference dwells at the current reference for the
    /// multisine's duration while `torque` (N·m, planned around 0) is added to the law's output
    /// (module doc); returns where it dwells, rad.
    pub fn start_torque_excitation(&mut self, torque: Multisine) -> Result<f64, ServoRefusal> {
        if let ServoState::Fault { fault } = self.state {
            return Err(ServoRefusal::InFault(fault));
        }
        let from = self.current_reference();
        self.begin(
            from,
            Profile::Dwell {
                at: from,
                duration: torque.duration(),
            },
        );
        self.injection = Some(torque.around(0.0));
        Ok(from)
    }

    /// The torque excitation's sample of this cycle, N·m (0 without one); called after
    /// [`Servo::reference`], which advanced the move's clock. The excitation ends when the
    /// move does.
    fn injected(&mut self) -> f64 {
        match (self.state, self.injection) {
            (ServoState::Moving, Some(m)) => {
                let t = self.elapsed_cycles.saturating_sub(1) as f64 * self.config.period;
                m.sample(t).position
            }
            _ => {
                self.injection = None;
                0.0
            }
        }
    }

    fn begin(&mut self, from: f64, profile: Profile) {
        self.injection = None;
        self.hold = from;
        self.profile = Some(profile);
        self.elapsed_cycles = 0;
        self.state = ServoState::Moving;
    }

    /// Brake the reference to a stop at the acceleration limit (nothing to do when holding).
    pub fn stop(&mut self) {
        if let (ServoState::Moving, Some(p)) = (self.state, self.profile) {
            let t = self.elapsed_cycles as f64 * self.config.period;
            let sp = p.sample(t);
            self.hold = sp.position;
            self.stop_speed = sp.speed;
            self.elapsed_cycles = 0;
            self.state = ServoState::Stopping;
        }
    }

    /// Enter Fault from outside the cycle (bus, drive, timing supervision).
    pub fn fault(&mut self, fault: FaultKind) {
        if !matches!(self.state, ServoState::Fault { .. }) {
            self.state = ServoState::Fault { fault };
            self.law.reset();
        }
    }

    /// Leave Fault: hold wherever the next reading finds the axis, with the law's memory cleared.
    pub fn fault_reset(&mut self) -> Result<(), ServoRefusal> {
        if !matches!(self.state, ServoState::Fault { .. }) {
            return Err(ServoRefusal::NoFault);
        }
        self.law.reset();
        self.hold = self.position.unwrap_or(0.0);
        self.hold_next_reading = true;
        self.profile = None;
        self.state = ServoState::Holding;
        Ok(())
    }

    fn current_reference(&self) -> f64 {
        let t = self.elapsed_cycles as f64 * self.config.period;
        match (self.state, self.profile) {
            (ServoState::Moving, Some(p)) => p.sample(t).position,
            _ => self.hold,
        }
    }

    /// The loop skipped `phases` deadlines before this cycle (`CycleInfo::missed_phases`): the
    /// next reading may lie up to 1 + `phases` periods of motion after the last (a drive in real
    /// time moved on meanwhile), so the encoder-jump check allows `[safety].max_speed` over that
    /// span. The reference and the law still advance one period per cycle run: a drive stepped
    /// by SYNCs (the virtual rotor in lockstep) did not move in the periods no SYNC came, so
    /// nothing else can be assumed of them.
    pub fn skipped_phases(&mut self, phases: u64) {
        self.skipped_phases = self.skipped_phases.saturating_add(phases);
    }

    /// One cycle: the drive's position register in, the torque command out.
    pub fn step(&mut self, raw_position: i32) -> ServoOutput {
        self.step_limited(raw_position, false)
    }

    /// [`Servo::step`] told whether the drive reports its internal limit active (statusword
    /// bit 11): the law then holds its integrators as at its own limit
    /// ([`Law::step_limited`]).
    pub fn step_limited(&mut self, raw_position: i32, drive_limit: bool) -> ServoOutput {
        let counts = self.unwrapper.update(raw_position);
        let position = counts as f64 / self.config.counts_per_rad - self.zero;
        self.step_at(position, drive_limit)
    }

    /// One cycle whose exchange was missed (no position arrived). Time does not slip: the
    /// reference and the law advance one period as in any cycle, on a position predicted by a
    /// stated rule — the last measured change per period repeated (constant speed):
    /// `θ̂_k = θ_{k−1} + (θ_{k−1} − θ_{k−2})`, and again from θ̂ for consecutive misses. The law's
    /// histories thus hold one sample per period, and the derivative spans one period. Before any
    /// reading (nothing to predict from) the torque is 0.
    pub fn step_missed(&mut self) -> ServoOutput {
        match self.position {
            Some(last) => self.step_at(last + self.last_step, false),
            None => ServoOutput {
                torque_per_mille: 0,
                torque: 0.0,
                torque_law: 0.0,
                position: 0.0,
                reference: self.hold,
                error: 0.0,
                fault: None,
                saturated: false,
                drive_limit: false,
                travel_crossed: None,
            },
        }
    }

    /// The cycle on position `position` (rad), read or predicted.
    fn step_at(&mut self, position: f64, drive_limit: bool) -> ServoOutput {
        let span = 1.0 + std::mem::take(&mut self.skipped_phases) as f64;
        let previous = self.position.replace(position);
        self.last_step = previous.map_or(0.0, |p| position - p);
        // At start and after a fault reset the previous reading may be long stale: take this
        // one as the reference and as the base of the jump check.
        let rehome = std::mem::take(&mut self.hold_next_reading);
        if rehome {
            self.last_step = 0.0;
        }
        if rehome && matches!(self.state, ServoState::Holding) {
            self.hold = position;
        }
        let live = !matches!(self.state, ServoState::Fault { .. });
        let mut fault = None;
        if let (Some(prev), false, true) = (previous, rehome, live) {
            let jump_limit = self.config.max_speed * self.config.period * span;
            if (position - prev).abs() > jump_limit {
                fault = Some(FaultKind::EncoderJump);
            }
        }
        let reference = self.reference();
        let injected = self.injected();
        let error = reference - position;
        if fault.is_none() && error.abs() > self.config.following_error_limit && live {
            fault = Some(FaultKind::FollowingError);
        }
        if let Some(f) = fault {
            self.fault(f);
        }
        let faulted = matches!(self.state, ServoState::Fault { .. });
        // Soft travel limits: a crossing is reported once, and the reference braked from here;
        // the check re-arms once the axis is back within the limits.
        let mut travel_crossed = None;
        match self.config.travel.crossed(position) {
            None => self.travel_armed = true,
            Some(limit) if self.travel_armed && !faulted => {
                self.travel_armed = false;
                travel_crossed = Some((limit, position));
                self.stop();
            }
            Some(_) => {}
        }
        let (torque_per_mille, torque, torque_law) = if faulted {
            (0, 0.0, 0.0)
        } else {
            let m = self.law.step_limited(error, drive_limit) + injected;
            let pm = units::torque_to_per_mille(
                m,
                self.config.rated_torque,
                self.config.max_torque_per_mille,
            );
            (
                pm,
                units::per_mille_to_torque(pm, self.config.rated_torque),
                self.law.demand(),
            )
        };
        ServoOutput {
            torque_per_mille,
            torque,
            torque_law,
            position,
            reference,
            error,
            fault,
            saturated: !faulted && self.law.saturated(),
            drive_limit: !faulted && drive_limit,
            travel_crossed,
        }
    }
}
