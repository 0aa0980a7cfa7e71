//! CiA 402 homing on the current position at bring-up ([`DriveSettings::homing`], methods 35
//! and 37): the drive makes the position where the axis stands its home, and its 0x6064 reads
//! its home offset 0x607C there from then on. Not real-time (blocking SDO transfers); run by
//! [`Drive::bring_up`] before the torque mode is selected and before NMT start, so no PDO runs
//! and the controlword goes by SDO.
//!
//! The procedure, each step under [`BringUpStep::Homing`] and naming its object on failure:
//! 1. 0x6502 must have bit 5 (homing mode); 0x6060 = 6, confirmed by 0x6061;
//! 2. 0x6098 = the method, read back (a drive without that method aborts the write: the error
//!    names 0x6098 and the abort's meaning);
//! 3. the power stage on: controlwords toward Operation enabled, each after a statusword read
//!    (a drive in Fault gets a fault reset), within `enable_timeout`. Methods 35 and 37 do not
//!    move the axis; in mode 6 the drive applies no torque command of fracaxis;
//! 4. controlword bit 4 rising (0x001F): homing operation start; the statusword is read until
//!    bit 12 (homing attained) with bit 10 (target reached), or bit 13 (homing error), or
//!    `homing_timeout`;
//! 5. whatever came of it: bit 4 low, then Shutdown (0x0006): the power stage off again, as
//!    bring-up leaves every drive ([`HostMode::Disabled`]);
//! 6. 0x6064 read: the position at the home, logged and kept in [`DriveInfo::homed`].
//!
//! This module does not decide what the host's zero becomes after a homing: that is the
//! daemon's (`daemon::run`: a zero kept by `ctl home` was measured against the old reference).

use std::time::Duration;

use super::fault::{BringUpCause as Cause, BringUpError, BringUpStep as Step};
use super::*;
use crate::canopen::cia402::{
    controlword_toward_enabled, ControlCommand, CW_HOMING_START, HOMING_METHOD, SW_HOMING_ATTAINED,
    SW_HOMING_ERROR, SW_TARGET_REACHED,
};
use crate::canopen::objects::{CONTROLWORD, POSITION_ACTUAL, STATUSWORD, SUPPORTED_DRIVE_MODES};

fn err(object: (u16, u8), cause: Cause) -> BringUpError {
    BringUpError {
        step: Step::Homing,
        object: Some(object),
        cause,
    }
}

impl<B: CanBus> Drive<B> {
    /// Run homing `method` as the module docs describe; the position at the home.
    pub(super) fn home<C: FnMut() -> Duration>(
        &mut self,
        method: HomingMethod,
        clock: &mut C,
    ) -> Result<Homed, BringUpError> {
        let modes = self.c().info.supported_modes;
        if modes & ModeOfOperation::Homing.supported_bit() == 0 {
            return Err(err(
                (SUPPORTED_DRIVE_MODES, 0),
                Cause::BadValue(format!(
                    "the drive has no homing mode (0x6502 = 0x{modes:08X}, bit 5 clear): remove [drive].homing_method, and set the zero with `fracaxis ctl home`"
                )),
            ));
        }
        self.select_mode(ModeOfOperation::Homing, clock)?;
        let code = method.code();
        self.download(Step::Homing, HOMING_METHOD, 0, &[code as u8], clock)?;
        let back = self
            .upload(Step::Homing, (HOMING_METHOD, 0), clock)?
            .to_i8()
            .map_err(|a| {
                err(
                    (HOMING_METHOD, 0),
                    Cause::BadValue(format!("0x6098 is not one byte: {a}")),
                )
            })?;
        if back != code {
            return Err(err(
                (HOMING_METHOD, 0),
                Cause::BadValue(format!("0x6098 reads back {back} after {code} was written")),
            ));
        }
        let mut last = 0u16;
        let outcome = self
            .power_on_by_sdo(&mut last, clock)
            .and_then(|()| self.start_homing(method, clock));
        // Bit 4 low and the power stage off, whatever came of it (best effort after an error:
        // the first error is the one reported).
        let off = self
            .controlword(ControlCommand::EnableOperation.controlword(), clock)
            .and_then(|()| self.controlword(ControlCommand::Shutdown.controlword(), clock));
        outcome?;
        off?;
        let obj = (POSITION_ACTUAL, 0);
        let position = self
            .upload(Step::Homing, obj, clock)?
            .to_i32()
            .map_err(|a| {
                err(
                    obj,
                    Cause::BadValue(format!("0x6064 is not a 4-byte INTEGER32: {a}")),
                )
            })?;
        tracing::info!(
            node = self.c().settings.node_id.get(),
            method = code,
            position,
            "drive homed on its current position: 0x6064 reads {position} counts here (its home offset 0x607C)"
        );
        Ok(Homed { method, position })
    }

    fn statusword_by_sdo<C: FnMut() -> Duration>(
        &mut self,
        clock: &mut C,
    ) -> Result<u16, BringUpError> {
        let obj = (STATUSWORD, 0);
        self.upload(Step::Homing, obj, clock)?
            .to_u16()
            .map_err(|a| {
                err(
                    obj,
                    Cause::BadValue(format!("0x6041 is not two bytes: {a}")),
                )
            })
    }

    fn controlword<C: FnMut() -> Duration>(
        &mut self,
        cw: u16,
        clock: &mut C,
    ) -> Result<(), BringUpError> {
        self.download(Step::Homing, CONTROLWORD, 0, &cw.to_le_bytes(), clock)
    }

    /// Controlwords toward Operation enabled by SDO until the statusword shows it (`last`: the
    /// controlword written last, for the fault-reset edge).
    fn power_on_by_sdo<C: FnMut() -> Duration>(
        &mut self,
        last: &mut u16,
        clock: &mut C,
    ) -> Result<(), BringUpError> {
        let waited = self.c().settings.enable_timeout;
        let give_up = clock() + waited;
        loop {
            let sw = self.statusword_by_sdo(clock)?;
            if Cia402State::from_statusword(sw) == Some(Cia402State::OperationEnabled) {
                return Ok(());
            }
            if clock() >= give_up {
                return Err(err(
                    (STATUSWORD, 0),
                    Cause::Timeout {
                        awaited: "Operation enabled for homing",
                        waited,
                    },
                ));
            }
            let cw = controlword_toward_enabled(sw, *last);
            self.controlword(cw, clock)?;
            *last = cw;
        }
    }

    /// Bit 4 rising, then the statusword until homing attained or a homing error.
    fn start_homing<C: FnMut() -> Duration>(
        &mut self,
        method: HomingMethod,
        clock: &mut C,
    ) -> Result<(), BringUpError> {
        self.controlword(
            ControlCommand::EnableOperation.controlword() | CW_HOMING_START,
            clock,
        )?;
        let waited = self.c().settings.homing_timeout;
        let give_up = clock() + waited;
        loop {
            let sw = self.statusword_by_sdo(clock)?;
            if sw & SW_HOMING_ERROR != 0 {
                return Err(err(
                    (STATUSWORD, 0),
                    Cause::BadValue(format!(
                        "the drive reports a homing error (statusword 0x{sw:04X}, bit 13) for method {}",
                        method.code()
                    )),
                ));
            }
            if sw & (SW_HOMING_ATTAINED | SW_TARGET_REACHED)
                == SW_HOMING_ATTAINED | SW_TARGET_REACHED
            {
                return Ok(());
            }
            if Cia402State::from_statusword(sw) != Some(Cia402State::OperationEnabled) {
                return Err(err(
                    (STATUSWORD, 0),
                    Cause::BadValue(format!(
                        "the drive left Operation enabled while homing (statusword 0x{sw:04X})"
                    )),
                ));
            }
            if clock() >= give_up {
                return Err(err(
                    (STATUSWORD, 0),
                    Cause::Timeout {
                        awaited: "homing attained (statusword bits 12 and 10)",
                        waited,
                    },
                ));
            }
            self.idle(Step::Homing, clock, Duration::from_millis(1))?;
        }
    }
}
