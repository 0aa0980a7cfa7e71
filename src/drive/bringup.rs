//! Bring-up and the other blocking, non-real-time procedures of [`Drive`]: the SDO
//! configuration, [`Drive::run_until_enabled`] and [`Drive::safe_stop`].

use std::time::Duration;

use super::fault::{BringUpCause as Cause, BringUpError, BringUpStep as Step};
use super::*;
use crate::bus::BusEvent;
use crate::canopen::cia402::{
    MODES_OF_OPERATION, MODES_OF_OPERATION_DISPLAY, STATUSWORD, SUPPORTED_DRIVE_MODES,
};
use crate::canopen::heartbeat;
use crate::canopen::{CanFrame, NmtCommand, NmtState, SdoBytes, SdoOutcome, SdoStep};

fn err(step: Step, object: Option<(u16, u8)>, cause: Cause) -> BringUpError {
    BringUpError {
        step,
        object,
        cause,
    }
}

impl<B: CanBus> Drive<B> {
    /// Bring the drive on `bus` up as the module docs describe, ending in NMT Operational with
    /// the power stage still off ([`HostMode::Disabled`]). `clock` gives the time (any fixed
    /// origin; [`crate::rt::monotonic`] will do). Blocks for at most the sum of the step timeouts.
    pub fn bring_up<C: FnMut() -> Duration>(
        bus: B,
        settings: DriveSettings,
        mut clock: C,
    ) -> Result<Self, BringUpError> {
        let node = settings.node_id;
        let host = HostCore::new(
            vec![DriveCore::new(settings)],
            settings.host_node_id,
            settings.host_heartbeat_ms,
        )
        .map_err(|e| err(Step::Filters, None, Cause::BadValue(e.to_string())))?;
        let mut d = Drive { bus, host };
        let filters = d.host.filters();
        d.bus
            .set_filters(&filters)
            .map_err(|e| err(Step::Filters, None, Cause::Io(e)))?;

        // 1. The drive is there: a boot-up or any heartbeat.
        d.wait_heartbeat(Step::WaitBoot, &mut clock, |_| true, "boot-up or heartbeat")?;
        // 1b. It is the device meant: nothing is written to a node that is not a CiA 402 drive,
        // or not the configured vendor's product (a wrong node_id must not remap another device).
        let obj = (DEVICE_TYPE, 0);
        let device_type = d.first_contact(obj, &mut clock)?;
        if device_type & 0xFFFF != PROFILE_402 {
            return Err(err(
                Step::Identity,
                Some(obj),
                Cause::BadValue(format!(
                    "device type 0x{device_type:08X} names profile {}, not CiA 402: node {} is not a drive (check [drive].node_id)",
                    device_type & 0xFFFF,
                    node.get()
                )),
            ));
        }
        for (sub, want, what) in [
            (1, settings.vendor_id, "vendor ID"),
            (2, settings.product_code, "product code"),
        ] {
            if let Some(want) = want {
                let obj = (IDENTITY, sub);
                let got = d.upload_u32(Step::Identity, obj, &mut clock)?;
                if got != want {
                    return Err(err(
                        Step::Identity,
                        Some(obj),
                        Cause::BadValue(format!(
                            "{what} 0x{got:08X}, but [drive] expects 0x{want:08X}: node {} is another device (check [drive].node_id)",
                            node.get()
                        )),
                    ));
                }
            }
        }
        // 2. Reset communication: PDO and heartbeat parameters back to their defaults.
        d.send(
            Step::ResetCommunication,
            None,
            &NmtCommand::ResetCommunication.encode(Some(node)),
        )?;
        d.wait_heartbeat(
            Step::ResetCommunication,
            &mut clock,
            |s| s == NmtState::Initialising,
            "boot-up message",
        )?;
        // 3. Heartbeats, both directions.
        d.download(
            Step::ProducerHeartbeat,
            PRODUCER_HEARTBEAT,
            0,
            &settings.drive_heartbeat_ms.to_le_bytes(),
            &mut clock,
        )?;
        d.download(
            Step::ConsumerHeartbeat,
            CONSUMER_HEARTBEAT,
            1,
            &settings.consumer_entry().to_le_bytes(),
            &mut clock,
        )?;
        // 3b. Commissioning: cycle period, polarity, [[drive.sdo]] (commission.rs).
        d.commission(&mut clock)?;
        // 4. PDOs.
        d.remap(
            Step::RemapRpdo1,
            pdo::PdoDirection::Rpdo,
            1,
            u32::from(d.core().rpdo_id()),
            settings.rpdo_transmission(),
            &rpdo1_mapping(),
            &mut clock,
        )?;
        d.remap(
            Step::RemapTpdo1,
            pdo::PdoDirection::Tpdo,
            1,
            u32::from(d.core().tpdo_id()) | pdo::COB_ID_NO_RTR,
            TransmissionType::SyncEvery(1),
            &tpdo1_mapping(),
            &mut clock,
        )?;
        // 4b. [drive].feedback: TPDO2 = velocity actual + torque actual, every SYNC. A refusal
        // fails bring-up (the error names the object); with feedback off TPDO2 is not touched.
        if settings.feedback {
            d.remap(
                Step::RemapTpdo2,
                pdo::PdoDirection::Tpdo,
                2,
                u32::from(d.core().tpdo2_id()) | pdo::COB_ID_NO_RTR,
                TransmissionType::SyncEvery(1),
                &tpdo2_mapping(),
                &mut clock,
            )?;
        }
        // 5. Scales.
        let obj = (RATED_TORQUE, 0);
        let mnm = d.upload_u32(Step::RatedTorque, obj, &mut clock)?;
        if mnm == 0 {
            return Err(err(
                Step::RatedTorque,
                Some(obj),
                Cause::BadValue("rated torque 0 mN·m".into()),
            ));
        }
        d.c().info.rated_torque = f64::from(mnm) / 1000.0;
        d.read_position_scale(&mut clock)?;
        // 5b. The drive's own torque limit, 0x6072 (per mille of the rated torque).
        d.c().info.max_torque = d.max_torque_step(&mut clock)?;
        // 6. Mode of operation.
        let obj = (SUPPORTED_DRIVE_MODES, 0);
        let modes = d.upload_u32(Step::SupportedModes, obj, &mut clock)?;
        d.c().info.supported_modes = modes;
        let mode = [ModeOfOperation::CyclicSyncTorque, ModeOfOperation::ProfileTorque]
            .into_iter()
            .find(|m| modes & m.supported_bit() != 0)
            .ok_or_else(|| {
                err(
                    Step::SupportedModes,
                    Some(obj),
                    Cause::BadValue(format!(
                        "the drive supports neither cyclic synchronous torque nor profile torque (0x6502 = 0x{modes:08X})"
                    )),
                )
            })?;
        // 5c. [drive].homing_method: CiA 402 homing on the current position (homing.rs), in
        // mode 6 before the torque mode is selected.
        if let Some(method) = settings.homing {
            d.c().info.homed = Some(d.home(method, &mut clock)?);
        }
        d.c().info.mode = mode;
        d.select_mode(mode, &mut clock)?;
        // 7. Where the drive's state machine is.
        let obj = (STATUSWORD, 0);
        let sw = d
            .upload(Step::Statusword, obj, &mut clock)?
            .to_u16()
            .map_err(|a| {
                err(
                    Step::Statusword,
                    Some(obj),
                    Cause::BadValue(format!("0x6041 is not two bytes: {a}")),
                )
            })?;
        d.c().statusword = sw;
        d.c().state = Cia402State::from_statusword(sw);
        d.c().info.statusword = sw;
        // 8. Operational.
        d.send(Step::Start, None, &NmtCommand::Start.encode(Some(node)))?;
        d.wait_heartbeat(
            Step::Start,
            &mut clock,
            |s| s == NmtState::Operational,
            "heartbeat reporting Operational",
        )?;
        tracing::info!(
            node = node.get(),
            rated_torque = d.core().info().rated_torque,
            max_torque = ?d.core().info().max_torque,
            counts_per_rev = d.core().info().counts_per_rev,
            counts_per_rad = d.core().info().counts_per_rad,
            mode = ?d.core().info().mode,
            feedback = settings.feedback,
            statusword = format_args!("0x{sw:04X}"),
            "drive brought up"
        );
        Ok(d)
    }

    /// Write 0x6060 = `mode` and wait (up to `enable_timeout`) for 0x6061 to show it.
    pub(super) fn select_mode<C: FnMut() -> Duration>(
        &mut self,
        mode: ModeOfOperation,
        clock: &mut C,
    ) -> Result<(), BringUpError> {
        self.download(
            Step::SetMode,
            MODES_OF_OPERATION,
            0,
            &[mode.code() as u8],
            clock,
        )?;
        let obj = (MODES_OF_OPERATION_DISPLAY, 0);
        let give_up = clock() + self.c().settings.enable_timeout;
        loop {
            let shown = self.upload(Step::CheckMode, obj, clock)?;
            let shown = shown.to_i8().map_err(|a| {
                err(
                    Step::CheckMode,
                    Some(obj),
                    Cause::BadValue(format!("0x6061 is not one byte: {a}")),
                )
            })?;
            if shown == mode.code() {
                return Ok(());
            }
            if clock() >= give_up {
                return Err(err(
                    Step::CheckMode,
                    Some(obj),
                    Cause::BadValue(format!(
                        "0x6061 shows mode {shown}, not the {} written to 0x6060",
                        mode.code()
                    )),
                ));
            }
            self.idle(Step::CheckMode, clock, Duration::from_millis(1))?;
        }
    }

    /// Bring-up step 1b's first SDO exchange, the upload of `obj` (0x1000): a node that has just
    /// booted may be slow to answer, and one lost answer must not end the bring-up. An upload the
    /// host aborts for silence ([`SdoAbort::Timeout`](crate::canopen::SdoAbort::Timeout), after
    /// `sdo_timeout`) is asked again while `boot_timeout` since the first try has not passed;
    /// then the bring-up fails with [`Cause::Unanswered`] (how many tries, over how long). Any
    /// other outcome (an answer, the drive's own abort, a bus failure) ends the retries.
    fn first_contact<C: FnMut() -> Duration>(
        &mut self,
        obj: (u16, u8),
        clock: &mut C,
    ) -> Result<u32, BringUpError> {
        let start = clock();
        let boot_timeout = self.c().settings.boot_timeout;
        let mut tries = 0u32;
        loop {
            tries += 1;
            match self.upload(Step::Identity, obj, clock) {
                Err(BringUpError {
                    cause:
                        Cause::Sdo {
                            abort: crate::canopen::SdoAbort::Timeout,
                            origin: crate::canopen::AbortOrigin::Client,
                        },
                    ..
                }) => {
                    let waited = clock() - start;
                    if waited >= boot_timeout {
                        return Err(err(
                            Step::Identity,
                            Some(obj),
                            Cause::Unanswered { tries, waited },
                        ));
                    }
                    tracing::warn!(
                        node = self.c().settings.node_id.get(),
                        tries,
                        waited_ms = waited.as_millis() as u64,
                        "no answer to the first SDO upload (0x{:04X}:{:02X}); asking again",
                        obj.0,
                        obj.1
                    );
                }
                Err(e) => return Err(e),
                Ok(v) => return as_u32(Step::Identity, obj, v),
            }
        }
    }

    /// Wait `d` on the clock by receiving (the heartbeat consumer is fed on the way): the bus is
    /// the only thing that waits, so a simulated bus advances its clock instead of sleeping.
    pub(super) fn idle<C: FnMut() -> Duration>(
        &mut self,
        step: Step,
        clock: &mut C,
        d: Duration,
    ) -> Result<(), BringUpError> {
        let until = clock() + d;
        loop {
            let now = clock();
            if now >= until {
                return Ok(());
            }
            self.recv_bringup(step, None, until - now, now)?;
        }
    }

    /// Bring-up step 5b: with [`DriveSettings::max_torque`], write it to 0x6072 in per mille of
    /// the rated torque just read and read it back; without, read 0x6072 (a drive without the
    /// object, abort 0x06020000, is limited by its rated torque: `None`). The limit in N·m.
    fn max_torque_step<C: FnMut() -> Duration>(
        &mut self,
        clock: &mut C,
    ) -> Result<Option<f64>, BringUpError> {
        let obj = (MAX_TORQUE, 0);
        let rated = self.c().info.rated_torque;
        let read = |d: &mut Self, clock: &mut C| -> Result<u16, BringUpError> {
            d.upload(Step::MaxTorque, obj, clock)?
                .to_u16()
                .map_err(|a| {
                    err(
                        Step::MaxTorque,
                        Some(obj),
                        Cause::BadValue(format!("0x6072 is not a 2-byte UNSIGNED16: {a}")),
                    )
                })
        };
        let per_mille = match self.c().settings.max_torque {
            Some(t) => {
                let pm = per_mille_of(t, rated)
                    .map_err(|why| err(Step::MaxTorque, Some(obj), Cause::BadValue(why)))?;
                self.download(Step::MaxTorque, MAX_TORQUE, 0, &pm.to_le_bytes(), clock)?;
                let back = read(self, clock)?;
                if back != pm {
                    return Err(err(
                        Step::MaxTorque,
                        Some(obj),
                        Cause::BadValue(format!(
                            "0x6072 reads back {back} ‰ after {pm} ‰ was written ([drive].max_torque = {t} N·m)"
                        )),
                    ));
                }
                pm
            }
            None => match read(self, clock) {
                Ok(pm) => pm,
                Err(BringUpError {
                    cause:
                        Cause::Sdo {
                            abort: crate::canopen::SdoAbort::ObjectDoesNotExist,
                            ..
                        },
                    ..
                }) => return Ok(None),
                Err(e) => return Err(e),
            },
        };
        if per_mille == 0 {
            return Err(err(
                Step::MaxTorque,
                Some(obj),
                Cause::BadValue(
                    "0x6072 is 0 ‰: the drive would apply no torque (set [drive].max_torque)"
                        .into(),
                ),
            ));
        }
        Ok(Some(f64::from(per_mille) * rated / 1000.0))
    }

    /// Warn (log) where the drive's reported scales differ from the configured ones; the drive's
    /// values are the ones used.
    pub fn warn_if_config_differs(&self, rated_torque: f64, counts_per_rev: u32) {
        if (rated_torque - self.info().rated_torque).abs() > 1e-9 * rated_torque.abs().max(1.0) {
            tracing::warn!(
                configured = rated_torque,
                drive = self.info().rated_torque,
                "[drive].rated_torque differs from the drive's 0x6076; using the drive's"
            );
        }
        let drive_per_rev = self.info().counts_per_rad * std::f64::consts::TAU;
        if (f64::from(counts_per_rev) - drive_per_rev).abs() > 1e-6 * drive_per_rev {
            tracing::warn!(
                configured = counts_per_rev,
                drive = drive_per_rev,
                "[drive].counts_per_rev differs from the counts per load revolution of the drive's factor group (0x608F, 0x6091, 0x6092, 0x60A8); using the drive's"
            );
        }
    }

    /// Run cycles of `period` (waiting on the bus between them, [`pump::idle_until`]) with [`Drive::enable`] until the drive
    /// reports Operation enabled, within `enable_timeout`. Not for the RT thread: use it
    /// before handing the drive over, or in tests.
    pub fn run_until_enabled<C: FnMut() -> Duration>(
        &mut self,
        mut clock: C,
        period: Duration,
    ) -> Result<(), BringUpError> {
        let fail = |cause| {
            err(
                Step::Enable,
                Some((crate::canopen::cia402::CONTROLWORD, 0)),
                cause,
            )
        };
        self.enable().map_err(|f| fail(Cause::Fault(f)))?;
        let give_up = clock() + self.c().settings.enable_timeout;
        loop {
            let start = clock();
            self.begin_cycle(start).map_err(|f| fail(Cause::Fault(f)))?;
            self.await_feedback(&mut clock)
                .map_err(|f| fail(Cause::Fault(f)))?;
            self.send_command(0).map_err(|f| fail(Cause::Fault(f)))?;
            if self.c().mode == HostMode::Running {
                return Ok(());
            }
            if clock() >= give_up {
                return Err(fail(Cause::Timeout {
                    awaited: "Operation enabled",
                    waited: self.c().settings.enable_timeout,
                }));
            }
            pump::idle_until(&mut self.bus, &mut self.host, &mut clock, start + period);
        }
    }

    /// Stop the drive safely: torque 0 with Quick stop, in cycles of `period`, until the drive
    /// is out of Operation enabled and either out of Quick stop active too or has been in it for
    /// `quick_stop_time` (drives with quick-stop option codes 5–8 stay there); then Disable
    /// voltage; then the drive's consumer of the host heartbeat is disarmed (SDO write
    /// 0x1016:1 = 0, so that the host's exit does not fault the drive); then NMT Enter
    /// pre-operational (PDOs stop). Not for the RT thread. Faults on the way do not interrupt it
    /// (they make it send Disable voltage at once, the aim anyway). Errors: an interface
    /// failure, the drive still in Operation enabled after `enable_timeout`, or the disarming
    /// write refused or unanswered (Disable voltage and pre-operational are sent all the same).
    pub fn safe_stop<C: FnMut() -> Duration>(
        &mut self,
        mut clock: C,
        period: Duration,
    ) -> Result<(), BringUpError> {
        self.quick_stop();
        let give_up = clock() + self.c().settings.enable_timeout;
        let mut ramp_end: Option<Duration> = None;
        let mut timed_out = false;
        loop {
            let start = clock();
            let _ = self.begin_cycle(start);
            let _ = self.await_feedback(&mut clock);
            self.send_command(0)
                .map_err(|f| err(Step::SafeStop, None, Cause::Fault(f)))?;
            match self.c().state {
                Some(Cia402State::OperationEnabled) => {}
                Some(Cia402State::QuickStopActive) => {
                    let end = *ramp_end.get_or_insert(start + self.c().settings.quick_stop_time);
                    if start >= end {
                        break;
                    }
                }
                _ => break,
            }
            if self.core().fault().is_some() {
                break;
            }
            if start >= give_up {
                timed_out = self.c().state == Some(Cia402State::OperationEnabled);
                break;
            }
            pump::idle_until(&mut self.bus, &mut self.host, &mut clock, start + period);
        }
        // Disable voltage and pre-operational in any case.
        self.c().mode = HostMode::Disabled;
        self.send_rpdo(0x0000, 0)
            .map_err(|f| err(Step::SafeStop, None, Cause::Fault(f)))?;
        // Disarm the drive's consumer of the host heartbeat (0x1016:1 = 0) while that heartbeat
        // still runs: the host stops producing it when it exits, and an armed consumer would then
        // fault the drive (EMCY 0x8130) a timeout after a clean stop. A failure here does not
        // stop the shutdown; it is reported after pre-operational was sent.
        let disarmed = self.download(
            Step::SafeStop,
            CONSUMER_HEARTBEAT,
            1,
            &0u32.to_le_bytes(),
            &mut clock,
        );
        let node = self.c().settings.node_id;
        self.send(
            Step::SafeStop,
            None,
            &NmtCommand::EnterPreOperational.encode(Some(node)),
        )?;
        if timed_out {
            return Err(err(
                Step::SafeStop,
                None,
                Cause::Timeout {
                    awaited: "the drive to leave Operation enabled on Quick stop",
                    waited: self.c().settings.enable_timeout,
                },
            ));
        }
        disarmed
    }

    fn send(
        &mut self,
        step: Step,
        object: Option<(u16, u8)>,
        f: &CanFrame,
    ) -> Result<(), BringUpError> {
        self.bus
            .send(f)
            .map_err(|e| err(step, object, Cause::Io(e)))
    }

    /// Receive one event (up to `timeout`), feeding the heartbeat consumer; bus-off is an error.
    fn recv_bringup(
        &mut self,
        step: Step,
        object: Option<(u16, u8)>,
        timeout: Duration,
        now: Duration,
    ) -> Result<Option<CanFrame>, BringUpError> {
        match self.bus.recv(timeout) {
            Err(e) => Err(err(step, object, Cause::Io(e))),
            Ok(None) => Ok(None),
            Ok(Some(BusEvent::Error(e))) if e.is_fatal() => Err(err(step, object, Cause::Bus(e))),
            Ok(Some(BusEvent::Error(_))) => {
                self.c().bus_warnings += 1;
                Ok(None)
            }
            Ok(Some(BusEvent::Frame(f))) => {
                self.c().drive_hb.on_frame(&f, now);
                Ok(Some(f))
            }
        }
    }

    /// Wait up to `boot_timeout` for a heartbeat (or boot-up) of the drive whose state passes `ok`.
    fn wait_heartbeat<C: FnMut() -> Duration>(
        &mut self,
        step: Step,
        clock: &mut C,
        ok: impl Fn(NmtState) -> bool,
        awaited: &'static str,
    ) -> Result<(), BringUpError> {
        let node = self.c().settings.node_id;
        let deadline = clock() + self.c().settings.boot_timeout;
        loop {
            let now = clock();
            if now >= deadline {
                return Err(err(
                    step,
                    None,
                    Cause::Timeout {
                        awaited,
                        waited: self.c().settings.boot_timeout,
                    },
                ));
            }
            if let Some(f) = self.recv_bringup(step, None, deadline - now, now)? {
                if let Some((n, s)) = heartbeat::decode(&f) {
                    if n == node && ok(s) {
                        return Ok(());
                    }
                }
            }
        }
    }

    fn transfer<C: FnMut() -> Duration>(
        &mut self,
        step: Step,
        obj: (u16, u8),
        first: CanFrame,
        clock: &mut C,
    ) -> Result<SdoBytes, BringUpError> {
        self.send(step, Some(obj), &first)?;
        loop {
            let now = clock();
            let st = self.c().sdo.poll(now);
            if let Some(v) = self.sdo_step(step, obj, st)? {
                return Ok(v);
            }
            let wait = self.c().settings.sdo_timeout.min(Duration::from_millis(20));
            if let Some(f) = self.recv_bringup(step, Some(obj), wait, now)? {
                let st = self.c().sdo.on_frame(&f, clock());
                if let Some(v) = self.sdo_step(step, obj, st)? {
                    return Ok(v);
                }
            }
        }
    }

    fn sdo_step(
        &mut self,
        step: Step,
        obj: (u16, u8),
        st: SdoStep,
    ) -> Result<Option<SdoBytes>, BringUpError> {
        if let Some(f) = st.send {
            self.send(step, Some(obj), &f)?;
        }
        match st.outcome {
            None => Ok(None),
            Some(SdoOutcome::Uploaded { data, .. }) => Ok(Some(data)),
            Some(SdoOutcome::Downloaded { .. }) => Ok(Some(SdoBytes::default())),
            Some(SdoOutcome::Aborted { abort, origin, .. }) => {
                Err(err(step, Some(obj), Cause::Sdo { abort, origin }))
            }
        }
    }

    /// Map PDO `n` of `dir` on `cob_id` with `transmission` and `mapping`: CiA 301's sequence
    /// (disable, clear, entries, count, enable), each write an SDO download under `step`.
    #[allow(clippy::too_many_arguments)]
    fn remap<C: FnMut() -> Duration>(
        &mut self,
        step: Step,
        dir: pdo::PdoDirection,
        n: u8,
        cob_id: u32,
        transmission: TransmissionType,
        mapping: &pdo::PdoMapping,
        clock: &mut C,
    ) -> Result<(), BringUpError> {
        let seq = pdo::remap_sequence(dir, n, cob_id, transmission, mapping)
            .map_err(|e| err(step, None, Cause::BadValue(e.to_string())))?;
        for w in seq.as_slice() {
            self.download(step, w.index, w.sub, w.data(), clock)?;
        }
        Ok(())
    }

    pub(super) fn download<C: FnMut() -> Duration>(
        &mut self,
        step: Step,
        index: u16,
        sub: u8,
        data: &[u8],
        clock: &mut C,
    ) -> Result<(), BringUpError> {
        let obj = (index, sub);
        let first = self
            .c()
            .sdo
            .start_download(index, sub, data, clock())
            .map_err(|e| err(step, Some(obj), Cause::BadValue(e.to_string())))?;
        self.transfer(step, obj, first, clock).map(|_| ())
    }

    pub(super) fn upload<C: FnMut() -> Duration>(
        &mut self,
        step: Step,
        obj: (u16, u8),
        clock: &mut C,
    ) -> Result<SdoBytes, BringUpError> {
        let first = self
            .c()
            .sdo
            .start_upload(obj.0, obj.1, clock())
            .map_err(|e| err(step, Some(obj), Cause::BadValue(e.to_string())))?;
        self.transfer(step, obj, first, clock)
    }

    pub(super) fn upload_u32<C: FnMut() -> Duration>(
        &mut self,
        step: Step,
        obj: (u16, u8),
        clock: &mut C,
    ) -> Result<u32, BringUpError> {
        as_u32(step, obj, self.upload(step, obj, clock)?)
    }
}

/// An uploaded value of `obj` as the UNSIGNED32 it must be, or the bring-up error that says not.
pub(super) fn as_u32(step: Step, obj: (u16, u8), v: SdoBytes) -> Result<u32, BringUpError> {
    v.to_u32().map_err(|a| {
        err(
            step,
            Some(obj),
            Cause::BadValue(format!(
                "{:04X}:{:02X} is not a 4-byte UNSIGNED32: {a}",
                obj.0, obj.1
            )),
        )
    })
}

/// `torque` N·m as the per mille of `rated` N·m that 0x6072 (UNSIGNED16) holds, rounded to the
/// nearest; refused (with the figures) at 0 ‰ or beyond 65535 ‰.
pub(crate) fn per_mille_of(torque: f64, rated: f64) -> Result<u16, String> {
    let pm = (torque / rated * 1000.0).round();
    if !(pm >= 1.0 && pm <= f64::from(u16::MAX)) {
        return Err(format!(
            "[drive].max_torque {torque} N·m is {pm} ‰ of the drive's rated torque {rated} N·m; 0x6072 holds 1 … 65535 ‰ (at most {} N·m)",
            rated * f64::from(u16::MAX) / 1000.0
        ));
    }
    Ok(pm as u16)
}
