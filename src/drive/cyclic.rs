//! The cyclic exchange of [`Drive`], written for the real-time thread: no allocation, no lock,
//! no logging, time passed in; the only system calls are the bus' send and receive.

use std::time::Duration;

use super::fault::IoFailure;
use super::*;
use crate::bus::BusEvent;
use crate::canopen::cia402::controlword_toward_enabled;
#[cfg(test)]
use crate::canopen::ControlCommand;
use crate::canopen::{CanFrame, Emcy, HeartbeatEvent, NmtCommand, NmtState};

const CW_DISABLE_VOLTAGE: u16 = 0x0000;
const CW_QUICK_STOP: u16 = 0x0002;
const CW_ENABLE_OPERATION: u16 = 0x000F;

fn is_fault_state(s: Option<Cia402State>) -> bool {
    matches!(
        s,
        Some(Cia402State::Fault | Cia402State::FaultReactionActive)
    )
}

impl<B: CanBus> Drive<B> {
    /// Start a cycle at `now`: send SYNC, and the host heartbeat when it is due. `now` is also
    /// the origin of [`Drive::await_feedback`]'s `tpdo_timeout`.
    pub fn begin_cycle(&mut self, now: Duration) -> Result<(), DriveFault> {
        self.cycle_start = now;
        self.cycles += 1;
        // Whatever is queued now arrived before this cycle's SYNC: a TPDO1 among it answers an
        // earlier SYNC (it came after that cycle's window) and must not stand in for this one.
        // Drain it here; the other frames (heartbeat, EMCY, bus errors) are handled as usual.
        self.drain_before_sync(now)?;
        if self.rebooted && self.mode == HostMode::FaultReset {
            // Nothing the cycle can send brings back a mapping lost in a reboot.
            self.latch(DriveFault::NmtLeftOperational {
                state: NmtState::Initialising,
            })?;
        }
        if std::mem::take(&mut self.nmt_start_pending) {
            let node = self.settings.node_id;
            self.send_frame(&NmtCommand::Start.encode(Some(node)))?;
        }
        let sync = self.sync.next_frame();
        self.send_frame(&sync)?;
        if let Some(hb) = self.host_hb.poll(now, NmtState::Operational) {
            self.send_frame(&hb)?;
        }
        Ok(())
    }

    /// Receive until TPDO1 arrives or `tpdo_timeout` after the cycle's `now` passes, reading
    /// `clock` for the time. Frames queued behind TPDO1 are drained too, so a late TPDO of the
    /// previous cycle never stands in for this one. On the way: the drive heartbeat (lost →
    /// [`DriveFault::HeartbeatLost`], boot-up or a non-Operational state →
    /// [`DriveFault::NmtLeftOperational`]), EMCY ([`DriveFault::Emcy`]), bus-off
    /// ([`DriveFault::Bus`]; other bus error events are counted in
    /// [`Drive::bus_warnings`]) and the statusword ([`DriveFault::StatusFault`],
    /// [`DriveFault::Disabled`]). Returns `Err` only for a fault found now while none was
    /// latched; the fault is latched.
    pub fn await_feedback<C: FnMut() -> Duration>(
        &mut self,
        mut clock: C,
    ) -> Result<Feedback, DriveFault> {
        let deadline = self.cycle_start + self.settings.tpdo_timeout;
        let mut tpdo: Option<CanFrame> = None;
        loop {
            let now = clock();
            let timeout = match tpdo {
                Some(_) => Duration::ZERO,
                None if now >= deadline => break,
                None => deadline - now,
            };
            match self.bus.recv(timeout) {
                Err(e) => self.latch(DriveFault::Io(IoFailure::from_bus(&e)))?,
                Ok(None) if tpdo.is_some() => break,
                Ok(None) => {}
                Ok(Some(BusEvent::Error(e))) if e.is_fatal() => self.latch(DriveFault::Bus(e))?,
                Ok(Some(BusEvent::Error(_))) => {
                    self.bus_warnings = self.bus_warnings.wrapping_add(1)
                }
                Ok(Some(BusEvent::Frame(f))) if f.id == self.tpdo_id => tpdo = Some(f),
                Ok(Some(BusEvent::Frame(f))) => self.on_other_frame(&f, now)?,
            }
        }
        // Checked once the queue is drained, so heartbeats that waited in it while this
        // thread was late count as received (a host stall is the drive's to detect).
        if let Some(HeartbeatEvent::Timeout(_)) = self.drive_hb.poll(clock()) {
            self.latch(DriveFault::HeartbeatLost)?;
        }
        let reading = tpdo.and_then(|f| {
            let p = f.payload();
            if p.len() < 6 {
                return None;
            }
            let statusword = u16::from_le_bytes([p[0], p[1]]);
            let position = i32::from_le_bytes([p[2], p[3], p[4], p[5]]);
            Some((statusword, position))
        });
        let Some((statusword, position)) = reading else {
            self.missed = self.missed.saturating_add(1);
            if self.missed >= self.settings.tpdo_missing_limit.max(1) {
                self.latch(DriveFault::TpdoMissing {
                    cycles: self.missed,
                })?;
            }
            return Ok(Feedback::Missed {
                consecutive: self.missed,
            });
        };
        self.missed = 0;
        let state = self.on_statusword(statusword)?;
        Ok(Feedback::Fresh(Reading {
            statusword,
            position,
            state,
        }))
    }

    /// Send RPDO1: the controlword the host mode needs now and `torque_per_mille` (0x6071, per
    /// mille of the rated torque). The torque is sent only in [`HostMode::Running`]; every other
    /// mode sends 0. With a fault latched it sends torque 0 and Disable voltage.
    pub fn send_command(&mut self, torque_per_mille: i16) -> Result<(), DriveFault> {
        let (cw, torque) = if self.fault.is_some() {
            (CW_DISABLE_VOLTAGE, 0)
        } else {
            match self.mode {
                HostMode::Disabled => (CW_DISABLE_VOLTAGE, 0),
                HostMode::Enabling { .. } => {
                    (controlword_toward_enabled(self.statusword, self.last_cw), 0)
                }
                HostMode::Running => (CW_ENABLE_OPERATION, torque_per_mille),
                HostMode::QuickStopping => (CW_QUICK_STOP, 0),
                HostMode::FaultReset => match self.state {
                    Some(Cia402State::Fault) => {
                        (controlword_toward_enabled(self.statusword, self.last_cw), 0)
                    }
                    _ => (CW_DISABLE_VOLTAGE, 0),
                },
            }
        };
        self.send_rpdo(cw, torque)
    }

    /// Ask for Operation enabled (through the enable sequence in the next cycles). Refused with
    /// the latched fault while one is latched: call [`Drive::fault_reset`] first.
    pub fn enable(&mut self) -> Result<(), DriveFault> {
        if let Some(f) = self.fault {
            return Err(f);
        }
        if self.mode != HostMode::Running {
            self.mode = HostMode::Enabling {
                seen_healthy: false,
            };
        }
        Ok(())
    }

    /// Power stage off at once (Disable voltage): the drive coasts.
    pub fn disable(&mut self) {
        self.mode = HostMode::Disabled;
    }

    /// Quick stop: the drive brakes by its own quick-stop ramp, then disables.
    pub fn quick_stop(&mut self) {
        self.mode = match self.mode {
            HostMode::Running | HostMode::Enabling { .. } => HostMode::QuickStopping,
            _ => HostMode::Disabled,
        };
    }

    /// Clear the latched fault and send fault-reset edges until the drive leaves Fault; the mode
    /// then becomes [`HostMode::Disabled`] (call [`Drive::enable`] to run again). A drive whose
    /// last heartbeat reported Pre-operational or Stopped (a drive that lost the host's
    /// heartbeat goes there, CiA 301 0x1029) is sent NMT start with the next SYNC, so its PDOs
    /// run again; its PDO mapping survives those states. A drive that rebooted (boot-up seen)
    /// has lost its mapping and needs a new bring-up (restart fracaxis): the next cycle latches
    /// [`DriveFault::NmtLeftOperational`] again.
    pub fn fault_reset(&mut self) {
        self.fault = None;
        self.missed = 0;
        self.mode = HostMode::FaultReset;
        self.nmt_start_pending = !self.rebooted
            && matches!(
                self.drive_hb.last_state(),
                Some(NmtState::PreOperational | NmtState::Stopped)
            );
    }

    /// Latch `f` as the drive's fault (the first one wins); the host mode becomes Disabled.
    /// `Err(f)` when newly latched, `Ok` when another fault was latched already.
    fn latch(&mut self, f: DriveFault) -> Result<(), DriveFault> {
        if self.fault.is_some() {
            self.suppressed = self.suppressed.wrapping_add(1);
            return Ok(());
        }
        self.fault = Some(f);
        self.mode = HostMode::Disabled;
        Err(f)
    }

    fn drain_before_sync(&mut self, now: Duration) -> Result<(), DriveFault> {
        // Bounded: a babbling bus cannot hold the cycle here (await_feedback drains the rest).
        for _ in 0..64 {
            match self.bus.recv(Duration::ZERO) {
                Err(e) => return self.latch(DriveFault::Io(IoFailure::from_bus(&e))),
                Ok(None) => return Ok(()),
                Ok(Some(BusEvent::Error(e))) if e.is_fatal() => self.latch(DriveFault::Bus(e))?,
                Ok(Some(BusEvent::Error(_))) => {
                    self.bus_warnings = self.bus_warnings.wrapping_add(1)
                }
                Ok(Some(BusEvent::Frame(f))) if f.id == self.tpdo_id => {}
                Ok(Some(BusEvent::Frame(f))) => self.on_other_frame(&f, now)?,
            }
        }
        Ok(())
    }

    fn on_other_frame(&mut self, f: &CanFrame, now: Duration) -> Result<(), DriveFault> {
        let node = self.settings.node_id;
        if f.id == node.emcy() {
            if let Some((_, e)) = Emcy::decode(f) {
                if !e.is_reset() {
                    self.latch(DriveFault::Emcy(e))?;
                }
            }
            return Ok(());
        }
        match self.drive_hb.on_frame(f, now) {
            Some(HeartbeatEvent::BootUp(_)) => {
                self.rebooted = true;
                self.latch(DriveFault::NmtLeftOperational {
                    state: NmtState::Initialising,
                })
            }
            Some(HeartbeatEvent::StateChanged { to, .. }) if to != NmtState::Operational => {
                self.latch(DriveFault::NmtLeftOperational { state: to })
            }
            _ => Ok(()),
        }
    }

    /// Track the drive's state and the host mode; find statusword faults.
    fn on_statusword(&mut self, sw: u16) -> Result<Cia402State, DriveFault> {
        let prev = self.state;
        let Some(state) = Cia402State::from_statusword(sw) else {
            self.statusword = sw;
            self.state = None;
            self.latch(DriveFault::StatusFault { statusword: sw })?;
            return Ok(Cia402State::NotReadyToSwitchOn);
        };
        self.statusword = sw;
        self.state = Some(state);
        let now_fault = is_fault_state(Some(state));
        let entered_fault = now_fault && !is_fault_state(prev) && prev.is_some();
        match self.mode {
            HostMode::Running if state != Cia402State::OperationEnabled => {
                self.latch(if now_fault {
                    DriveFault::StatusFault { statusword: sw }
                } else {
                    DriveFault::Disabled { state }
                })?;
            }
            HostMode::Running => {}
            HostMode::Enabling { seen_healthy } => {
                if now_fault && seen_healthy {
                    self.latch(DriveFault::StatusFault { statusword: sw })?;
                } else if state == Cia402State::OperationEnabled {
                    self.mode = HostMode::Running;
                } else if !now_fault {
                    self.mode = HostMode::Enabling { seen_healthy: true };
                }
            }
            HostMode::QuickStopping | HostMode::Disabled => {
                if entered_fault {
                    self.latch(DriveFault::StatusFault { statusword: sw })?;
                } else if self.mode == HostMode::QuickStopping
                    && !matches!(
                        state,
                        Cia402State::OperationEnabled | Cia402State::QuickStopActive
                    )
                {
                    self.mode = HostMode::Disabled;
                }
            }
            HostMode::FaultReset => {
                if !now_fault {
                    self.mode = HostMode::Disabled;
                }
            }
        }
        Ok(state)
    }

    pub(super) fn send_rpdo(&mut self, cw: u16, torque: i16) -> Result<(), DriveFault> {
        let c = cw.to_le_bytes();
        let t = torque.to_le_bytes();
        let f = CanFrame {
            id: self.rpdo_id,
            len: 4,
            data: [c[0], c[1], t[0], t[1], 0, 0, 0, 0],
        };
        self.last_cw = cw;
        self.last_torque = torque;
        self.send_frame(&f)
    }

    fn send_frame(&mut self, f: &CanFrame) -> Result<(), DriveFault> {
        match self.bus.send(f) {
            Ok(()) => Ok(()),
            Err(e) => {
                let fault = DriveFault::Io(IoFailure::from_bus(&e));
                self.latch(fault)?;
                Err(fault)
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn controlwords_are_the_cia402_commands() {
        assert_eq!(
            CW_DISABLE_VOLTAGE,
            ControlCommand::DisableVoltage.controlword()
        );
        assert_eq!(CW_QUICK_STOP, ControlCommand::QuickStop.controlword());
        assert_eq!(
            CW_ENABLE_OPERATION,
            ControlCommand::EnableOperation.controlword()
        );
    }
}
