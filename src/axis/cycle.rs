//! The real-time cycle of one axis: SYNC → TPDO1 → servo (reference, law, supervision) → RPDO1,
//! plus the policy the services hand in (moves, stops, fault resets, gains, shutdown).
//!
//! [`AxisCycle`] implements [`crate::rt::Cycle`]; the RT thread calls it once per period. It owns
//! the [`Drive`] and the [`Servo`]; requests arrive through a wait-free ring, gains through a
//! wait-free mailbox, and every cycle's measurements and every event leave through another ring.
//! A cycle allocates nothing, takes no lock, logs nothing, and makes no system call but the bus'
//! send and receive (and reading `CLOCK_MONOTONIC`, a vDSO call).
//!
//! Fault reaction: any fault — found by the drive driver (heartbeat, TPDO, EMCY, statusword, bus),
//! by the servo (following error, encoder jump) or by timing (overruns) — puts the servo in Fault
//! (torque 0) and the drive in Disable voltage in the *same* cycle's RPDO1. The axis stays there
//! until a fault reset, which clears both and re-enables the drive through the CiA 402 sequence.

use std::time::Duration;

use crate::bus::CanBus;
use crate::control::Gains;
use crate::drive::{Drive, DriveFault, Feedback, HostMode};
use crate::rt::handoff::{EventReceiver, EventSender, MailboxReader};
use crate::rt::timing::monotonic_now_ns;
use crate::rt::{Cycle, CycleControl, CycleInfo};
use crate::servo::{FaultKind, Servo, ServoOutput, ServoState};

use super::telemetry::{AxisEvent, AxisRequest, CycleSample, MoveEnd, Telemetry};

/// The loop's clock: `CLOCK_MONOTONIC` as a `Duration`. Bring-up must use the same clock, since the
/// drive driver keeps heartbeat times across both.
pub fn monotonic() -> Duration {
    Duration::from_nanos(monotonic_now_ns())
}

/// Where the axis is in its life.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Phase {
    /// Stepping the drive to Operation enabled.
    Enabling,
    /// Closing the loop.
    Running,
    /// In Fault: torque 0, drive disabled, until a fault reset.
    Faulted,
    /// Fault reset edges until the drive leaves Fault.
    Resetting,
}

/// Longest a shutdown brakes a moving axis before it disables the drive anyway, s.
pub const SHUTDOWN_BRAKE_LIMIT_S: f64 = 5.0;
/// Below this speed a braked axis counts as stopped and the drive is disabled, rad/s.
pub const SHUTDOWN_STOPPED_SPEED: f64 = 0.5;

/// The RT cycle of one axis on bus `B`.
pub struct AxisCycle<B: CanBus> {
    drive: Drive<B>,
    servo: Servo,
    requests: EventReceiver<AxisRequest>,
    gains: MailboxReader<Gains>,
    telemetry: EventSender<Telemetry>,
    period: f64,
    overrun_limit: u32,
    phase: Phase,
    overrun_streak: u32,
    last_torque: i16,
    move_id: u64,
    /// Samples of the current move so far, and how many its record wants.
    move_samples: u64,
    record_samples: u64,
    k: u64,
    shutdown: bool,
    /// Cycles spent braking a moving axis since the shutdown request.
    shutdown_braking: u64,
}

impl<B: CanBus> AxisCycle<B> {
    /// A cycle over a drive that finished bring-up (NMT Operational, not yet enabled) and a
    /// servo with its law; `period` is Ts in seconds; `overrun_limit` overruns in a row fault.
    pub fn new(
        drive: Drive<B>,
        servo: Servo,
        requests: EventReceiver<AxisRequest>,
        gains: MailboxReader<Gains>,
        telemetry: EventSender<Telemetry>,
        period: f64,
        overrun_limit: u32,
    ) -> Self {
        Self {
            drive,
            servo,
            requests,
            gains,
            telemetry,
            period,
            overrun_limit: overrun_limit.max(1),
            phase: Phase::Enabling,
            overrun_streak: 0,
            last_torque: 0,
            move_id: 0,
            move_samples: 0,
            record_samples: 0,
            k: 0,
            shutdown: false,
            shutdown_braking: 0,
        }
    }

    /// Give the drive back (for the non-RT safe stop after the loop ends).
    pub fn into_drive(self) -> Drive<B> {
        self.drive
    }

    /// The servo (its state, gains, position).
    pub fn servo(&self) -> &Servo {
        &self.servo
    }

    /// The drive driver (its state, last controlword, latched fault).
    pub fn drive(&self) -> &Drive<B> {
        &self.drive
    }

    /// The torque the last RPDO1 carried, per mille of rated torque.
    pub fn last_torque_per_mille(&self) -> i16 {
        self.last_torque
    }

    fn emit(&mut self, event: AxisEvent) {
        // A full ring drops the event and counts it (EventSender::dropped): never block here.
        self.telemetry.push(Telemetry::Event { k: self.k, event });
    }

    fn push_sample(&mut self, info: &CycleInfo, out: &ServoOutput) {
        let torque = if self.phase == Phase::Running {
            out.torque
        } else {
            0.0
        };
        self.push_sample_torque(info, out, torque);
    }

    fn push_sample_torque(&mut self, info: &CycleInfo, out: &ServoOutput, torque: f64) {
        self.telemetry.push(Telemetry::Sample(CycleSample {
            k: self.k,
            t: self.k as f64 * self.period,
            reference: out.reference,
            position: out.position,
            error: out.error,
            torque,
            latency_ns: info.latency_ns,
            state: self.servo.state(),
            move_id: self.move_id,
        }));
    }

    fn end_move(&mut self, end: MoveEnd) {
        if self.move_id != 0 {
            let id = std::mem::take(&mut self.move_id);
            self.emit(AxisEvent::MoveEnded { id, end });
        }
    }

    /// Enter Fault from any source: the servo's torque goes to 0 and the drive to Disable voltage
    /// in this cycle's RPDO1.
    fn enter_fault(&mut self, fault: FaultKind) {
        if self.phase == Phase::Faulted {
            return;
        }
        self.servo.fault(fault);
        if self.drive.fault().is_none() {
            self.drive.disable();
        }
        self.phase = Phase::Faulted;
        self.last_torque = 0;
        self.end_move(MoveEnd::Fault(fault));
        self.emit(AxisEvent::Fault(fault));
    }

    fn on_drive(&mut self, r: Result<(), DriveFault>) {
        if let Err(f) = r {
            self.enter_fault(f.kind());
        }
    }

    /// Outside Running a move cannot start: say why if in Fault. True when refused.
    fn refuse_unless_running(&mut self) -> bool {
        if self.phase == Phase::Running {
            return false;
        }
        if let ServoState::Fault { fault } = self.servo.state() {
            self.emit(AxisEvent::Refused(crate::servo::ServoRefusal::InFault(
                fault,
            )));
        }
        true
    }

    /// A move (or identification move) the servo began towards `target`, or refused.
    fn started(
        &mut self,
        r: Result<f64, crate::servo::ServoRefusal>,
        id: u64,
        record_samples: u64,
    ) {
        match r {
            Ok(target) => {
                self.end_move(MoveEnd::Stopped);
                self.move_id = id;
                self.move_samples = 0;
                self.record_samples = record_samples;
                self.emit(AxisEvent::MoveStarted { id, target });
            }
            Err(e) => self.emit(AxisEvent::Refused(e)),
        }
    }

    fn take_requests(&mut self) {
        while let Some(r) = self.requests.pop() {
            match r {
                AxisRequest::Move {
                    target,
                    id,
                    record_samples,
                } => {
                    if self.refuse_unless_running() {
                        continue;
                    }
                    let r = self.servo.start_move(target).map(|()| target);
                    self.started(r, id, record_samples);
                }
                AxisRequest::Identify {
                    reference,
                    id,
                    record_samples,
                } => {
                    if self.refuse_unless_running() {
                        continue;
                    }
                    let r = self.servo.start_identify(reference);
                    self.started(r, id, record_samples);
                }
                AxisRequest::Stop => self.servo.stop(),
                AxisRequest::FaultReset => {
                    if self.phase == Phase::Faulted {
                        self.drive.fault_reset();
                        let _ = self.servo.fault_reset();
                        self.phase = Phase::Resetting;
                    }
                }
                AxisRequest::Shutdown => self.shutdown = true,
            }
        }
        if let Some(g) = self.gains.poll() {
            match self.servo.set_gains(g) {
                Ok(()) => self.emit(AxisEvent::GainsApplied(g)),
                Err(_) => self.emit(AxisEvent::GainsRefused),
            }
        }
    }

    /// One period. Public for hardware-free tests that step the cycle without the RT thread.
    pub fn step(&mut self, info: &CycleInfo) -> CycleControl {
        self.k = info.index;
        if info.missed_phases > 0 {
            self.overrun_streak += 1;
            if self.overrun_streak >= self.overrun_limit {
                self.enter_fault(FaultKind::Overruns);
            }
        } else {
            self.overrun_streak = 0;
        }
        self.take_requests();
        // Graceful, in two parts. An axis that moves is first braked under the running law: the
        // reference decelerates at [trajectory].accel (the servo's stop ramp, host side) until it
        // holds and the axis is slower than SHUTDOWN_STOPPED_SPEED, for at most
        // SHUTDOWN_BRAKE_LIMIT; disabling at speed would let it coast. Then torque 0 and Disable
        // voltage; the services take the drive back, put it in NMT pre-operational and flush the
        // records.
        let moving = !(self.servo.state() == ServoState::Holding
            && self.servo.speed().abs() < SHUTDOWN_STOPPED_SPEED);
        let brake_limit = (SHUTDOWN_BRAKE_LIMIT_S / self.period).ceil() as u64;
        if self.shutdown
            && self.phase == Phase::Running
            && moving
            && self.shutdown_braking < brake_limit
        {
            if self.shutdown_braking == 0 {
                self.servo.stop();
                self.emit(AxisEvent::ShutdownBraking {
                    speed: self.servo.speed(),
                });
            }
            self.shutdown_braking += 1;
        } else if self.shutdown {
            self.end_move(MoveEnd::Shutdown);
            self.drive.disable();
            let r = self.drive.begin_cycle(monotonic());
            self.on_drive(r);
            let _ = self.drive.send_command(0);
            self.emit(AxisEvent::ShutDown);
            return CycleControl::Stop;
        }

        let r = self.drive.begin_cycle(monotonic());
        self.on_drive(r);
        let feedback = match self.drive.await_feedback(monotonic) {
            Ok(f) => Some(f),
            Err(f) => {
                self.enter_fault(f.kind());
                None
            }
        };

        match self.phase {
            Phase::Enabling => {
                if self.drive.mode() == HostMode::Running {
                    self.phase = Phase::Running;
                    self.emit(AxisEvent::Enabled);
                } else if let Err(f) = self.drive.enable() {
                    self.enter_fault(f.kind());
                }
            }
            Phase::Resetting => {
                if self.drive.mode() == HostMode::Disabled && self.drive.fault().is_none() {
                    match self.drive.enable() {
                        Ok(()) => self.phase = Phase::Enabling,
                        Err(f) => self.enter_fault(f.kind()),
                    }
                }
            }
            Phase::Running | Phase::Faulted => {}
        }

        let mut torque = 0;
        if let (Phase::Faulted, Some(Feedback::Fresh(reading))) = (self.phase, feedback) {
            // Torque stays 0; stepping the servo keeps its position (and the status) current.
            let out = self.servo.step(reading.position);
            self.push_sample(info, &out);
        }
        if self.phase == Phase::Running {
            // A missed exchange still advances the reference and the law one period, on the
            // position the servo's stated rule predicts (`Servo::step_missed`): time never slips.
            let before = self.servo.state();
            let out = match feedback {
                Some(Feedback::Fresh(reading)) => Some(self.servo.step(reading.position)),
                Some(Feedback::Missed { consecutive }) => {
                    self.emit(AxisEvent::TpdoMissed { consecutive });
                    Some(self.servo.step_missed())
                }
                None => None,
            };
            if let Some(out) = out {
                if let Some(f) = out.fault {
                    // The faulting cycle's sample (the |e| or the jump that faulted) belongs
                    // to the move: hand it over before the move ends; its RPDO carries 0.
                    self.push_sample_torque(info, &out, 0.0);
                    self.enter_fault(f);
                } else {
                    torque = out.torque_per_mille;
                    self.push_sample(info, &out);
                    // A move ends with its stop, with its profile, or once its record has the
                    // samples asked for — after this cycle's sample, which belongs to it.
                    // (While a shutdown brakes the axis the move goes on; the shutdown ends it.)
                    if self.move_id != 0 && !self.shutdown {
                        self.move_samples += 1;
                        let holding = self.servo.state() == ServoState::Holding;
                        if before == ServoState::Stopping && holding {
                            self.end_move(MoveEnd::Stopped);
                        } else if holding && self.move_samples >= self.record_samples {
                            self.end_move(MoveEnd::Completed);
                        }
                    }
                }
            }
        }
        if self.phase != Phase::Running {
            torque = 0;
        }
        self.last_torque = torque;
        let r = self.drive.send_command(torque);
        self.on_drive(r);
        CycleControl::Continue
    }
}

impl<B: CanBus> Cycle for AxisCycle<B> {
    fn run_cycle(&mut self, info: &CycleInfo) -> CycleControl {
        self.step(info)
    }
}
