//! The cyclic exchange of one [`Drive`] with its bus: the [`HostCore`] rules through the
//! [`super::pump`], with each call's newly latched fault as its `Err`. Written for the real-time
//! thread as the core is: no allocation, no lock, no logging, time passed in; the only system
//! calls are the bus' send and receive.

use std::time::Duration;

use super::*;

impl<B: CanBus> Drive<B> {
    fn new_fault(&mut self) -> Result<(), DriveFault> {
        match self.host.take_new_fault(0) {
            Some(f) => Err(f),
            None => Ok(()),
        }
    }

    /// Start a cycle at `now`: drop a stale TPDO1 queued from an earlier cycle, send SYNC and the
    /// host heartbeat when it is due. `now` is also the origin of the `tpdo_timeout` of
    /// [`Drive::await_feedback`].
    pub fn begin_cycle(&mut self, now: Duration) -> Result<(), DriveFault> {
        pump::begin(&mut self.bus, &mut self.host, now);
        self.new_fault()
    }

    /// Receive until TPDO1 arrives or `tpdo_timeout` after the cycle's `now` passes, reading
    /// `clock` for the time; the rules are [`DriveCore`]'s. Returns `Err` only for a fault found
    /// now while none was latched; the fault is latched.
    pub fn await_feedback<C: FnMut() -> Duration>(
        &mut self,
        mut clock: C,
    ) -> Result<Feedback, DriveFault> {
        pump::await_feedback(&mut self.bus, &mut self.host, &mut clock);
        self.new_fault()?;
        Ok(self.core().feedback().unwrap_or(Feedback::Missed {
            consecutive: self.core().settings().tpdo_missing_limit,
        }))
    }

    /// Send RPDO1: see [`DriveCore::command`].
    pub fn send_command(&mut self, torque_per_mille: i16) -> Result<(), DriveFault> {
        self.host.command(0, torque_per_mille);
        pump::flush(&mut self.bus, &mut self.host);
        self.new_fault()
    }

    /// Send RPDO1 with exactly `cw` and `torque`.
    pub(super) fn send_rpdo(&mut self, cw: u16, torque: i16) -> Result<(), DriveFault> {
        self.host.command_raw(0, cw, torque);
        pump::flush(&mut self.bus, &mut self.host);
        self.new_fault()
    }

    /// Ask for Operation enabled: see [`DriveCore::enable`].
    pub fn enable(&mut self) -> Result<(), DriveFault> {
        self.c().enable()
    }

    /// Power stage off at once (Disable voltage): the drive coasts.
    pub fn disable(&mut self) {
        self.c().disable()
    }

    /// Quick stop: the drive brakes by its own quick-stop ramp, then disables.
    pub fn quick_stop(&mut self) {
        self.c().quick_stop()
    }

    /// Clear the latched fault: see [`DriveCore::fault_reset`].
    pub fn fault_reset(&mut self) {
        self.c().fault_reset()
    }
}
