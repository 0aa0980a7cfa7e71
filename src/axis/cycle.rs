//! The real-time cycle of N axes on one bus: one SYNC → N TPDO1 (and TPDO2, the drive's velocity
//! and torque actual, where `[drive].feedback` maps it) → N servos (reference, law,
//! supervision) → N RPDO1, plus the policy the services hand in (moves, stops, fault resets,
//! gains and torque filters, shutdown).
//!
//! [`AxisCycle`] implements [`crate::rt::Cycle`]; the RT thread calls it once per period. It owns
//! the bus, the [`HostCore`] of the drives and a [`Servo`] per axis, and keeps of each axis one
//! state (`super::life::Life`: enabling, running with its recorded move, braking and why,
//! faulted with its first fault, resetting) whose transitions are written in one place, beside
//! the drive's own state (its core) and the reference's (its servo); requests arrive through one
//! wait-free ring, gains and torque filters through a wait-free mailbox per axis, and every
//! cycle's measurements and every event leave through another ring, each item naming its axis.
//! The time comes from the thread (`CycleInfo::wake_ns` starts the cycle) and from the one clock
//! the cycle is handed (the TPDO waits); the cycle reads no other. A cycle allocates nothing, takes no lock, logs nothing,
//! and makes no system call but the bus' send and receive (and the clock, a vDSO call).
//!
//! Fault reaction: any fault of an axis — found by its drive's core (heartbeat, TPDO, EMCY,
//! statusword, bus), by its servo (following error, encoder jump) — puts that servo in Fault
//! (torque 0) and that drive in Disable voltage in the *same* cycle's RPDO1. Then the
//! [`FaultPolicy`]: by default every other axis is braked to a stop on its host-side ramp under
//! its law and then disabled ([`FaultKind::PeerFault`]); with [`FaultPolicy::ThisAxis`] the others
//! run on. Overruns are the loop's: they fault every axis. An axis stays in Fault until a fault
//! reset, which clears it and re-enables its drive through the CiA 402 sequence.

use std::time::Duration;

use crate::bus::CanBus;
use crate::canopen::cia402::SW_INTERNAL_LIMIT;
use crate::drive::{pump, DriveCore, Feedback, HostCore, HostMode, Reading};
use crate::rt::handoff::{EventReceiver, EventSender, MailboxReader};
use crate::rt::timing::Clock;
use crate::rt::{Cycle, CycleControl, CycleInfo};
use crate::servo::{FaultKind, Servo, ServoOutput, ServoRefusal, ServoState};

use super::life::{Cause, Event, Life};
use super::telemetry::{
    AxisEvent, AxisRequest, CycleRequest, CycleSample, MoveEnd, MoveSet, Retune, Telemetry,
};

/// What a fault of one axis does to the others.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum FaultPolicy {
    /// Every axis stops: the others are braked to a stop under their laws, then disabled
    /// (machines whose axes work together: a gantry, a coordinated move). The default.
    #[default]
    StopAll,
    /// Only the faulted axis stops; the others run on (independent axes on one bus).
    ThisAxis,
}

/// Longest a shutdown (or a peer's fault) brakes a moving axis before it disables the drive
/// anyway, s.
pub const SHUTDOWN_BRAKE_LIMIT_S: f64 = 5.0;
/// Below this speed a braked axis counts as stopped and the drive is disabled, rad/s.
pub const SHUTDOWN_STOPPED_SPEED: f64 = 0.5;

/// One axis of the cycle.
struct Slot {
    servo: Servo,
    tuning: MailboxReader<Retune>,
    /// Where the axis is in its life (enabling, running with its recorded move, braking and
    /// why, faulted with its first fault, resetting): the one state the cycle keeps of it.
    life: Life,
    last_torque: i16,
}

impl Slot {
    /// Still moving (not holding below [`SHUTDOWN_STOPPED_SPEED`])?
    fn moving(&self) -> bool {
        !(self.servo.state() == ServoState::Holding
            && self.servo.speed().abs() < SHUTDOWN_STOPPED_SPEED)
    }
}

/// The parts of one axis for [`AxisCycle::new`].
pub struct AxisParts {
    /// The servo with its law.
    pub servo: Servo,
    /// Where its new gains and filter arrive.
    pub tuning: MailboxReader<Retune>,
}

/// The RT cycle of the axes on bus `B`, timed by clock `C`.
pub struct AxisCycle<B: CanBus, C: Clock> {
    bus: B,
    host: HostCore,
    clock: C,
    slots: Vec<Slot>,
    requests: EventReceiver<CycleRequest>,
    telemetry: EventSender<Telemetry>,
    period: f64,
    overrun_limit: u32,
    policy: FaultPolicy,
    overrun_streak: u32,
    k: u64,
    shutdown: bool,
    /// The first axis (not a peer stop) that faulted in this cycle: scratch of one cycle (cleared
    /// as it begins), which the fault policy reads.
    first_fault: Option<u8>,
}

impl<B: CanBus, C: Clock> AxisCycle<B, C> {
    /// A cycle over drives that finished bring-up (NMT Operational, not yet enabled), joined in
    /// `host` on `bus`, with one [`AxisParts`] per drive in the host's order; `period` is Ts in
    /// seconds; `overrun_limit` overruns in a row fault every axis. `clock` must be the clock
    /// the drives were brought up with (heartbeat times continue across both).
    #[allow(clippy::too_many_arguments)]
    pub fn new(
        bus: B,
        host: HostCore,
        clock: C,
        axes: Vec<AxisParts>,
        requests: EventReceiver<CycleRequest>,
        telemetry: EventSender<Telemetry>,
        period: f64,
        overrun_limit: u32,
        policy: FaultPolicy,
    ) -> Result<Self, String> {
        if axes.len() != host.drives().len() {
            return Err(format!(
                "{} servos for {} drives",
                axes.len(),
                host.drives().len()
            ));
        }
        let slots = axes
            .into_iter()
            .map(|a| Slot {
                servo: a.servo,
                tuning: a.tuning,
                life: Life::Enabling,
                last_torque: 0,
            })
            .collect();
        Ok(Self {
            bus,
            host,
            clock,
            slots,
            requests,
            telemetry,
            period,
            overrun_limit: overrun_limit.max(1),
            policy,
            overrun_streak: 0,
            k: 0,
            shutdown: false,
            first_fault: None,
        })
    }

    /// Give the bus and the drives back (for the non-RT safe stop after the loop ends).
    pub fn into_parts(self) -> (B, HostCore) {
        (self.bus, self.host)
    }

    /// The clock the cycle reads (the one its loop is to sleep on).
    pub fn clock(&self) -> &C {
        &self.clock
    }

    /// The bus (tests look at what a recorded bus has left).
    pub fn bus(&self) -> &B {
        &self.bus
    }

    /// Axes in the cycle.
    pub fn axes(&self) -> usize {
        self.slots.len()
    }

    /// Axis `i`'s servo (its state, gains, position).
    pub fn servo(&self, i: usize) -> &Servo {
        &self.slots[i].servo
    }

    /// Axis `i`'s drive core (its state, last controlword, latched fault).
    pub fn drive(&self, i: usize) -> &DriveCore {
        self.host.drive(i)
    }

    /// Put axis `i`'s zero at the drive's position `zero` rad (kept from an earlier run), before
    /// the loop runs ([`Servo::keep_zero`]).
    pub fn keep_zero(&mut self, i: usize, zero: f64) {
        self.slots[i].servo.keep_zero(zero);
    }

    /// The torque the last RPDO1 of axis `i` carried, per mille of rated torque.
    pub fn last_torque_per_mille(&self, i: usize) -> i16 {
        self.slots[i].last_torque
    }

    fn emit(&mut self, axis: usize, event: AxisEvent) {
        // A full ring drops the event and counts it (EventSender::dropped): never block here.
        self.telemetry.push(Telemetry::Event {
            axis: axis as u8,
            k: self.k,
            event,
        });
    }

    /// Axis `i`'s velocity (rad/s) and torque (N·m) actual of `reading`'s TPDO2, in the
    /// position's scale (the servo's counts per radian) and the drive's rated torque; NaN
    /// without one.
    fn actual(&self, i: usize, reading: Option<&Reading>) -> (f64, f64) {
        match reading.and_then(|r| r.actual) {
            Some(a) => a.si(
                self.slots[i].servo.config().counts_per_rad,
                self.host.drive(i).info().rated_torque,
            ),
            None => (f64::NAN, f64::NAN),
        }
    }

    fn push_sample(
        &mut self,
        i: usize,
        info: &CycleInfo,
        out: &ServoOutput,
        torque: f64,
        actual: (f64, f64),
        missed: bool,
    ) {
        let sample = CycleSample {
            axis: i as u8,
            k: self.k,
            t: self.k as f64 * self.period,
            reference: out.reference,
            position: out.position,
            error: out.error,
            torque,
            torque_law: out.torque_law,
            velocity_actual: actual.0,
            torque_actual: actual.1,
            latency_ns: info.latency_ns,
            state: self.slots[i].servo.state(),
            move_id: self.slots[i].life.move_id(),
            saturated: out.saturated,
            drive_limit: out.drive_limit,
            missed,
        };
        self.telemetry.push(Telemetry::Sample(sample));
    }

    /// Axis `i`'s life after `event`; the recorded move the transition ended is reported
    /// ended by `end`.
    fn transition(&mut self, i: usize, event: Event, end: MoveEnd) {
        let (life, ended) = self.slots[i].life.next(event);
        self.slots[i].life = life;
        if let Some(r) = ended {
            self.emit(i, AxisEvent::MoveEnded { id: r.id, end });
        }
    }

    fn end_move(&mut self, i: usize, end: MoveEnd) {
        self.transition(i, Event::MoveEnded, end);
    }

    /// Enter Fault from any source: axis `i`'s torque goes to 0 and its drive to Disable voltage
    /// in this cycle's RPDO1.
    fn enter_fault(&mut self, i: usize, fault: FaultKind) {
        if matches!(self.slots[i].life, Life::Faulted { .. }) {
            return;
        }
        let s = &mut self.slots[i];
        s.servo.fault(fault);
        s.last_torque = 0;
        if self.host.drive(i).fault().is_none() {
            self.host.drive_mut(i).disable();
        }
        self.transition(i, Event::Fault(fault), MoveEnd::Fault(fault));
        self.emit(i, AxisEvent::Fault(fault));
        if !matches!(fault, FaultKind::PeerFault { .. }) && self.first_fault.is_none() {
            self.first_fault = Some(i as u8);
        }
    }

    /// `[daemon].fault_policy` for this cycle's first fault, if any: with stop-all every axis
    /// that runs begins braking (to fault with the peer fault when it has), one that is not yet
    /// running faults at once. Idempotent: an axis braking or faulted already is left as it is.
    fn apply_fault_policy(&mut self) {
        let (Some(a), FaultPolicy::StopAll) = (self.first_fault, self.policy) else {
            return;
        };
        for i in 0..self.slots.len() {
            match self.slots[i].life {
                Life::Running { .. } | Life::Braking { .. } => self.brake(i, Cause::Peer(a)),
                Life::Enabling | Life::Resetting => {
                    self.enter_fault(i, FaultKind::PeerFault { axis: a })
                }
                Life::Faulted { .. } => {}
            }
        }
    }

    /// Why axis `i` cannot start a move now, if it cannot.
    fn cannot_move(&self, i: usize) -> Option<ServoRefusal> {
        self.slots[i].life.refusal(self.shutdown)
    }

    /// A move (or identification move) axis `i`'s servo began towards `target`, or refused.
    fn started(&mut self, i: usize, r: Result<f64, ServoRefusal>, id: u64, record_samples: u64) {
        match r {
            Ok(target) => {
                let wanted = record_samples;
                self.transition(i, Event::MoveBegun { id, wanted }, MoveEnd::Stopped);
                self.emit(i, AxisEvent::MoveStarted { id, target });
            }
            Err(e) => self.emit(i, AxisEvent::Refused(e)),
        }
    }

    fn axis_request(&mut self, i: usize, r: AxisRequest) {
        match r {
            AxisRequest::Move {
                target,
                id,
                record_samples,
            } => {
                let r = match self.cannot_move(i) {
                    Some(why) => Err(why),
                    None => self.slots[i].servo.start_move(target).map(|()| target),
                };
                self.started(i, r, id, record_samples);
            }
            AxisRequest::Identify {
                reference,
                id,
                record_samples,
            } => {
                let r = match self.cannot_move(i) {
                    Some(why) => Err(why),
                    None => self.slots[i].servo.start_identify(reference),
                };
                self.started(i, r, id, record_samples);
            }
            AxisRequest::ExciteTorque {
                torque,
                id,
                record_samples,
            } => {
                let r = match self.cannot_move(i) {
                    Some(why) => Err(why),
                    None => self.slots[i].servo.start_torque_excitation(torque),
                };
                self.started(i, r, id, record_samples);
            }
            AxisRequest::Stop => self.slots[i].servo.stop(),
            AxisRequest::Zero => {
                let r = match self.cannot_move(i) {
                    Some(why) => Err(why),
                    None => self.slots[i].servo.set_zero_here(),
                };
                match r {
                    Ok(zero) => self.emit(i, AxisEvent::Zeroed { zero }),
                    Err(e) => self.emit(i, AxisEvent::Refused(e)),
                }
            }
            AxisRequest::FaultReset => {
                if matches!(self.slots[i].life, Life::Faulted { .. }) {
                    self.host.drive_mut(i).fault_reset();
                    let _ = self.slots[i].servo.fault_reset();
                    self.slots[i].life = self.slots[i].life.next(Event::FaultReset).0;
                }
            }
        }
    }

    /// Start a move set: all its moves in this cycle, or none.
    fn start_moves(&mut self, set: &MoveSet) {
        let n = self.slots.len();
        let mut longest = 0.0f64;
        for (i, m) in set.moves.iter().enumerate() {
            let Some(m) = m else { continue };
            let why = if i >= n {
                Some(ServoRefusal::BadTarget)
            } else {
                self.cannot_move(i).or_else(|| {
                    self.slots[i]
                        .servo
                        .move_duration(m.target)
                        .map(|d| longest = longest.max(d))
                        .map_or(Some(ServoRefusal::BadTarget), |()| None)
                })
            };
            if let Some(why) = why {
                for (j, other) in set.moves.iter().enumerate().take(n) {
                    if other.is_some() {
                        self.emit(j, AxisEvent::MovesRefused { axis: i as u8, why });
                    }
                }
                return;
            }
        }
        let lasting = if set.together { longest } else { 0.0 };
        for (i, m) in set.moves.iter().enumerate().take(n) {
            let Some(m) = *m else { continue };
            let r = self.slots[i]
                .servo
                .start_move_lasting(m.target, lasting)
                .map(|()| m.target);
            self.started(i, r, m.id, m.record_samples);
        }
    }

    fn take_requests(&mut self) {
        while let Some(r) = self.requests.pop() {
            match r {
                CycleRequest::Axis { axis, request } if usize::from(axis) < self.slots.len() => {
                    self.axis_request(usize::from(axis), request)
                }
                // The services address only the axes they were given: nothing to do.
                CycleRequest::Axis { .. } => {}
                CycleRequest::Moves(set) => self.start_moves(&set),
                CycleRequest::Shutdown => self.shutdown = true,
            }
        }
        for i in 0..self.slots.len() {
            if let Some(r) = self.slots[i].tuning.poll() {
                let seq = r.seq;
                match self.slots[i].servo.retune(&r.tuning) {
                    Ok(()) => self.emit(
                        i,
                        AxisEvent::TuningApplied {
                            gains: r.tuning.gains,
                            seq,
                        },
                    ),
                    Err(_) => self.emit(i, AxisEvent::TuningRefused { seq }),
                }
            }
        }
    }

    /// Begin braking axis `i` for `why` (if it runs and is not braking yet).
    fn brake(&mut self, i: usize, why: Cause) {
        let s = &mut self.slots[i];
        if !matches!(s.life, Life::Running { .. }) {
            return;
        }
        s.servo.stop();
        match why {
            Cause::Shutdown => {
                self.transition(i, Event::Brake(why), MoveEnd::Shutdown);
                let s = &self.slots[i];
                let speed = s.servo.speed();
                if s.moving() {
                    self.emit(i, AxisEvent::ShutdownBraking { speed });
                }
            }
            Cause::Peer(a) => {
                let fault = FaultKind::PeerFault { axis: a };
                self.transition(i, Event::Brake(why), MoveEnd::Fault(fault));
                self.emit(i, AxisEvent::PeerStopping { axis: a });
            }
            Cause::Travel { limit, position } => {
                let fault = FaultKind::SoftLimit { limit, position };
                self.transition(i, Event::Brake(why), MoveEnd::Fault(fault));
                self.emit(i, AxisEvent::TravelStopping { limit, position });
            }
        }
    }

    /// Has axis `i`'s braking ended (stopped, or the time limit reached)? Counts a cycle.
    fn braked(&mut self, i: usize) -> bool {
        let limit = (SHUTDOWN_BRAKE_LIMIT_S / self.period).ceil() as u64;
        let s = &mut self.slots[i];
        let moving = s.moving();
        s.life = s.life.next(Event::BrakeCycle).0;
        match s.life {
            Life::Braking { cycles, .. } => !moving || cycles > limit,
            _ => true,
        }
    }

    /// The last cycle of a shutdown: every move ends, torque 0 and Disable voltage to all.
    fn finish_shutdown(&mut self, now: Duration) -> CycleControl {
        for i in 0..self.slots.len() {
            self.end_move(i, MoveEnd::Shutdown);
            self.host.drive_mut(i).disable();
        }
        pump::begin(&mut self.bus, &mut self.host, now);
        for i in 0..self.slots.len() {
            self.host.command(i, 0);
            self.slots[i].last_torque = 0;
            let _ = self.host.take_new_fault(i);
            self.emit(i, AxisEvent::ShutDown);
        }
        pump::flush(&mut self.bus, &mut self.host);
        CycleControl::Stop
    }

    /// The servo part of axis `i`'s cycle: its torque command, per mille.
    fn step_axis(&mut self, i: usize, info: &CycleInfo) -> i16 {
        if let Some(f) = self.host.take_new_fault(i) {
            self.enter_fault(i, f.kind());
        }
        match self.slots[i].life {
            Life::Enabling => {
                if self.host.drive(i).mode() == HostMode::Running {
                    self.slots[i].life = self.slots[i].life.next(Event::DriveEnabled).0;
                    self.emit(i, AxisEvent::Enabled);
                } else if let Err(f) = self.host.drive_mut(i).enable() {
                    self.enter_fault(i, f.kind());
                }
            }
            Life::Resetting => {
                let d = self.host.drive(i);
                if d.mode() == HostMode::Disabled && d.fault().is_none() {
                    match self.host.drive_mut(i).enable() {
                        Ok(()) => self.slots[i].life = self.slots[i].life.next(Event::DriveReset).0,
                        Err(f) => self.enter_fault(i, f.kind()),
                    }
                }
            }
            Life::Running { .. } | Life::Braking { .. } | Life::Faulted { .. } => {}
        }
        let feedback = self.host.drive(i).feedback();
        let fresh = match &feedback {
            Some(Feedback::Fresh(r)) => Some(r),
            _ => None,
        };
        let actual = self.actual(i, fresh);
        if let (Life::Faulted { .. }, Some(Feedback::Fresh(reading))) =
            (self.slots[i].life, feedback)
        {
            // Torque stays 0; stepping the servo keeps its position (and the status) current.
            let out = self.slots[i].servo.step(reading.position);
            self.push_sample(i, info, &out, 0.0, actual, false);
            return 0;
        }
        if !self.slots[i].life.closed_loop() {
            return 0;
        }
        // A missed exchange still advances the reference and the law one period, on the
        // position the servo's stated rule predicts (`Servo::step_missed`): time never slips.
        let before = self.slots[i].servo.state();
        let missed = matches!(feedback, Some(Feedback::Missed { .. }));
        let out = match feedback {
            Some(Feedback::Fresh(reading)) => {
                if reading.actual.is_none() && self.host.drive(i).settings().feedback {
                    let consecutive = self.host.drive(i).feedback_missed();
                    self.emit(i, AxisEvent::FeedbackMissed { consecutive });
                }
                let limited = reading.statusword & SW_INTERNAL_LIMIT != 0;
                self.slots[i].servo.step_limited(reading.position, limited)
            }
            Some(Feedback::Missed { consecutive }) => {
                self.emit(i, AxisEvent::TpdoMissed { consecutive });
                self.slots[i].servo.step_missed()
            }
            None => return 0,
        };
        if let Some(f) = out.fault {
            // The faulting cycle's sample (the |e| or the jump that faulted) belongs to the
            // move: hand it over before the move ends; its RPDO carries 0.
            self.push_sample(i, info, &out, 0.0, actual, missed);
            self.enter_fault(i, f);
            return 0;
        }
        self.push_sample(i, info, &out, out.torque, actual, missed);
        if let Some((limit, position)) = out.travel_crossed {
            // Braked on the host-side ramp under the law (the servo already stops its
            // reference), then faulted below once it holds.
            self.brake(i, Cause::Travel { limit, position });
        }
        // A move ends with its stop, with its profile, or once its record has the samples asked
        // for — after this cycle's sample, which belongs to it. (While a shutdown brakes the
        // axis the move goes on; the shutdown ends it.)
        if self.slots[i].life.recording().is_some() && !self.shutdown {
            let s = &mut self.slots[i];
            s.life = s.life.next(Event::MoveSample).0;
            let holding = s.servo.state() == ServoState::Holding;
            let recorded = s.life.recording().is_some_and(|r| r.samples >= r.wanted);
            if before == ServoState::Stopping && holding {
                self.end_move(i, MoveEnd::Stopped);
            } else if holding && recorded {
                self.end_move(i, MoveEnd::Completed);
            }
        }
        out.torque_per_mille
    }

    /// One period. Public for hardware-free tests that step the cycle without the RT thread.
    pub fn step(&mut self, info: &CycleInfo) -> CycleControl {
        self.k = info.index;
        self.first_fault = None;
        let now = Duration::from_nanos(info.wake_ns);
        if info.missed_phases > 0 {
            // A drive in real time moved on meanwhile: the readings may span the skipped periods.
            for s in &mut self.slots {
                s.servo.skipped_phases(info.missed_phases);
            }
            self.overrun_streak += 1;
            if self.overrun_streak >= self.overrun_limit {
                for i in 0..self.slots.len() {
                    self.enter_fault(i, FaultKind::Overruns);
                }
            }
        } else {
            self.overrun_streak = 0;
        }
        self.take_requests();
        // Graceful, in two parts. Every axis that moves is first braked under its running law:
        // the reference decelerates at [trajectory].accel (the servo's stop ramp, host side)
        // until it holds and the axis is slower than SHUTDOWN_STOPPED_SPEED, for at most
        // SHUTDOWN_BRAKE_LIMIT_S; disabling at speed would let it coast. Then torque 0 and
        // Disable voltage to all; the services take the drives back, put them in NMT
        // pre-operational and flush the records.
        if self.shutdown {
            let mut all_braked = true;
            for i in 0..self.slots.len() {
                if self.slots[i].life.closed_loop() {
                    self.brake(i, Cause::Shutdown);
                    all_braked &= self.braked(i);
                }
            }
            if all_braked {
                return self.finish_shutdown(now);
            }
        }

        let clock = &self.clock;
        pump::exchange(&mut self.bus, &mut self.host, now, || {
            Duration::from_nanos(clock.now_ns())
        });
        for i in 0..self.slots.len() {
            let torque = self.step_axis(i, info);
            let torque = if self.slots[i].life.closed_loop() {
                torque
            } else {
                0
            };
            self.slots[i].last_torque = torque;
        }
        // The fault policy, and the end of a peer's braking.
        self.apply_fault_policy();
        for i in 0..self.slots.len() {
            let Life::Braking { brake, .. } = self.slots[i].life else {
                continue;
            };
            let Some(fault) = brake.fault() else { continue };
            if self.braked(i) {
                // A crossing's brake has ended: its fault is this axis' own, recorded as this
                // cycle's first fault if none was (a peer's braking end is a peer fault, which
                // is not).
                self.enter_fault(i, fault);
                self.slots[i].last_torque = 0;
            }
        }
        // A crossing's fault entered just now is a fault like any other: the policy applies to
        // it in this cycle (the others begin braking; their braking is counted from the next).
        self.apply_fault_policy();
        for i in 0..self.slots.len() {
            self.host.command(i, self.slots[i].last_torque);
        }
        pump::flush(&mut self.bus, &mut self.host);
        // A send that failed is found here; it is acted on in the next cycle's RPDO (the frame
        // did not go out anyway).
        CycleControl::Continue
    }
}

impl<B: CanBus, C: Clock> Cycle for AxisCycle<B, C> {
    fn run_cycle(&mut self, info: &CycleInfo) -> CycleControl {
        self.step(info)
    }
}
