//! The commissioning steps of [`Drive::bring_up`] (not real-time: blocking SDO transfers, logs):
//! - [`Drive::commission`], after the heartbeats and before the PDO mapping: 0x1006 and 0x60C2
//!   from [`DriveSettings::cycle_period`], 0x607E from [`DriveSettings::polarity`], then the
//!   `[[drive.sdo]]` writes in order, each read back;
//! - [`Drive::read_position_scale`], in place of the old 0x608F-only read: 0x608F and, with
//!   [`DriveSettings::factor_group`], 0x6091, 0x6092, 0x60A8, 0x60A9 where present, and the
//!   counts-per-radian of the load derived by [`crate::canopen::position_units::derive`].
//!
//! Missing objects: a drive that answers 0x1006, 0x60C2, 0x6091, 0x6092, 0x60A8 or 0x60A9 with
//! SDO abort 0x06020000 (object does not exist) lacks it: logged as a warning (0x1006, 0x60C2 —
//! the host produces SYNC itself either way) or taken as the factor 1 / no unit (the factor
//! group). 0x607E missing is a warning for normal polarity and an error for reversed (the drive
//! cannot reverse). Any other abort is a bring-up error naming the step, the object and the
//! CiA 301 meaning of the code ([`BringUpError`]'s display).

use std::time::Duration;

use super::fault::{BringUpCause as Cause, BringUpError, BringUpStep as Step};
use super::*;
use crate::canopen::commissioning;
use crate::canopen::objects::{
    COMMUNICATION_CYCLE_PERIOD, FEED_CONSTANT, GEAR_RATIO, INTERPOLATION_TIME_PERIOD, POLARITY,
    SI_UNIT_POSITION, SI_UNIT_VELOCITY,
};
use crate::canopen::position_units::{self, PositionObjects, Ratio};
use crate::canopen::{AbortOrigin, SdoAbort, SdoBytes};
use crate::config::Polarity;

fn err(step: Step, object: Option<(u16, u8)>, cause: Cause) -> BringUpError {
    BringUpError {
        step,
        object,
        cause,
    }
}

/// Did the drive answer "object does not exist"?
fn missing(e: &BringUpError) -> bool {
    matches!(
        e.cause,
        Cause::Sdo {
            abort: SdoAbort::ObjectDoesNotExist,
            origin: AbortOrigin::Server
        }
    )
}

impl<B: CanBus> Drive<B> {
    /// A download whose object may be missing: `Ok(false)` when the drive answers 0x06020000.
    fn download_if_present<C: FnMut() -> Duration>(
        &mut self,
        step: Step,
        obj: (u16, u8),
        data: &[u8],
        clock: &mut C,
    ) -> Result<bool, BringUpError> {
        match self.download(step, obj.0, obj.1, data, clock) {
            Ok(()) => Ok(true),
            Err(e) if missing(&e) => Ok(false),
            Err(e) => Err(e),
        }
    }

    /// An upload whose object may be missing: `Ok(None)` when the drive answers 0x06020000.
    fn upload_if_present<C: FnMut() -> Duration>(
        &mut self,
        step: Step,
        obj: (u16, u8),
        clock: &mut C,
    ) -> Result<Option<SdoBytes>, BringUpError> {
        match self.upload(step, obj, clock) {
            Ok(v) => Ok(Some(v)),
            Err(e) if missing(&e) => Ok(None),
            Err(e) => Err(e),
        }
    }

    fn u32_if_present<C: FnMut() -> Duration>(
        &mut self,
        step: Step,
        obj: (u16, u8),
        clock: &mut C,
    ) -> Result<Option<u32>, BringUpError> {
        self.upload_if_present(step, obj, clock)?
            .map(|v| super::bringup::as_u32(step, obj, v))
            .transpose()
    }

    /// A ratio object (sub 1 / sub 2), `None` if the drive lacks the object.
    fn ratio_if_present<C: FnMut() -> Duration>(
        &mut self,
        index: u16,
        clock: &mut C,
    ) -> Result<Option<Ratio>, BringUpError> {
        let Some(num) = self.u32_if_present(Step::PositionUnits, (index, 1), clock)? else {
            return Ok(None);
        };
        let den = self.upload_u32(Step::PositionUnits, (index, 2), clock)?;
        Ok(Some(Ratio::new(num, den)))
    }

    /// 0x1006, 0x60C2, 0x607E and the `[[drive.sdo]]` writes (see the module docs).
    pub(super) fn commission<C: FnMut() -> Duration>(
        &mut self,
        clock: &mut C,
    ) -> Result<(), BringUpError> {
        let s = *self.settings();
        let node = s.node_id.get();
        match s.cycle_period {
            None => tracing::info!(
                node,
                "[drive].write_cycle_period = false: 0x1006 and 0x60C2 not written"
            ),
            Some(period) => {
                let obj = (COMMUNICATION_CYCLE_PERIOD, 0);
                let us = commissioning::cycle_period_us(period).map_err(|e| {
                    err(Step::CyclePeriod, Some(obj), Cause::BadValue(e.to_string()))
                })?;
                if self.download_if_present(Step::CyclePeriod, obj, &us.to_le_bytes(), clock)? {
                    tracing::info!(node, us, "0x1006 communication cycle period written");
                } else {
                    tracing::warn!(
                        node,
                        "the drive has no 0x1006 (communication cycle period): not written; the host produces SYNC every {us} µs all the same"
                    );
                }
                let ip = commissioning::interpolation_period(period).map_err(|e| {
                    err(
                        Step::InterpolationPeriod,
                        Some((INTERPOLATION_TIME_PERIOD, 1)),
                        Cause::BadValue(e.to_string()),
                    )
                })?;
                let present = self.download_if_present(
                    Step::InterpolationPeriod,
                    (INTERPOLATION_TIME_PERIOD, 1),
                    &[ip.value],
                    clock,
                )?;
                if present {
                    self.download(
                        Step::InterpolationPeriod,
                        INTERPOLATION_TIME_PERIOD,
                        2,
                        &[ip.index as u8],
                        clock,
                    )?;
                    tracing::info!(
                        node,
                        value = ip.value,
                        index = ip.index,
                        "0x60C2 interpolation time period written ({ip})"
                    );
                } else {
                    tracing::warn!(
                        node,
                        "the drive has no 0x60C2 (interpolation time period): not written; it must learn the period {period} s otherwise (a [[drive.sdo]] write of its own object)"
                    );
                }
            }
        }
        if let Some(p) = s.polarity {
            let reversed = p == Polarity::Reversed;
            let byte = commissioning::polarity_byte(reversed);
            let obj = (POLARITY, 0);
            if self.download_if_present(Step::Polarity, obj, &[byte], clock)? {
                tracing::info!(node, polarity = ?p, "0x607E polarity = 0x{byte:02X} written");
            } else if reversed {
                return Err(err(
                    Step::Polarity,
                    Some(obj),
                    Cause::BadValue(
                        "[drive].polarity = \"reversed\", but the drive has no 0x607E (SDO abort 0x06020000: object does not exist): it cannot reverse the axis".into(),
                    ),
                ));
            } else {
                tracing::warn!(
                    node,
                    "the drive has no 0x607E (polarity): not written; normal polarity assumed"
                );
            }
        }
        for w in s.sdo.iter() {
            let obj = (w.index, w.sub);
            let (bytes, len) = w.bytes();
            self.download(Step::ExtraSdo, w.index, w.sub, &bytes[..len], clock)?;
            let back = self.upload(Step::ExtraSdo, obj, clock)?;
            let got = w.kind.decode(back.as_slice());
            if got != Some(w.value) {
                let read = match got {
                    Some(v) => format!("{v}"),
                    None => format!(
                        "{} bytes {:02X?} (not a {})",
                        back.len(),
                        back.as_slice(),
                        w.kind
                    ),
                };
                return Err(err(
                    Step::ExtraSdo,
                    Some(obj),
                    Cause::BadValue(format!(
                        "[[drive.sdo]] (line {}) wrote {} ({}), read back {read}",
                        w.line, w.value, w.kind
                    )),
                ));
            }
            tracing::info!(node, write = %w, "[[drive.sdo]] written and read back");
        }
        Ok(())
    }

    /// 0x608F and the factor group; the scale into [`DriveInfo`] (see the module docs).
    pub(super) fn read_position_scale<C: FnMut() -> Duration>(
        &mut self,
        clock: &mut C,
    ) -> Result<(), BringUpError> {
        let s = *self.settings();
        let inc_obj = (POSITION_ENCODER_RESOLUTION, 1);
        let increments = self.upload_u32(Step::Resolution, inc_obj, clock)?;
        let revolutions =
            self.upload_u32(Step::Resolution, (POSITION_ENCODER_RESOLUTION, 2), clock)?;
        let mut o = PositionObjects {
            resolution: Ratio::new(increments, revolutions),
            gear: None,
            feed: None,
            si_position: None,
        };
        let mut si_velocity = None;
        if s.factor_group {
            o.gear = self.ratio_if_present(GEAR_RATIO, clock)?;
            o.feed = self.ratio_if_present(FEED_CONSTANT, clock)?;
            o.si_position =
                self.u32_if_present(Step::PositionUnits, (SI_UNIT_POSITION, 0), clock)?;
            si_velocity = self.u32_if_present(Step::PositionUnits, (SI_UNIT_VELOCITY, 0), clock)?;
        }
        let scale = position_units::derive(&o).map_err(|e| {
            err(
                Step::PositionUnits,
                Some(e.object),
                Cause::BadValue(e.message),
            )
        })?;
        let show = |r: Option<Ratio>| r.map_or("absent (1)".to_string(), |r| r.to_string());
        tracing::info!(
            node = s.node_id.get(),
            resolution = %o.resolution,
            gear = %show(o.gear),
            feed = %show(o.feed),
            si_position = %o.si_position.map_or("absent".into(), |v| format!("0x{v:08X}")),
            si_velocity = %si_velocity.map_or("absent".into(), |v: u32| format!("0x{v:08X}")),
            counts_per_rev = scale.counts_per_rev,
            counts_per_rad = scale.counts_per_rad,
            basis = scale.basis,
            "position scale of 0x6064 (the load, after the gear)"
        );
        if scale.increments_per_count > 1.0 + 1e-9 {
            tracing::warn!(
                node = s.node_id.get(),
                increments_per_count = scale.increments_per_count,
                "the drive's position unit spans {:.3} encoder increments: the loop sees {} counts per revolution, coarser than the encoder",
                scale.increments_per_count,
                scale.counts_per_rev
            );
        }
        let c = self.c();
        c.info.counts_per_rev =
            (o.resolution.value().round()).clamp(0.0, f64::from(u32::MAX)) as u32;
        c.info.counts_per_rad = scale.counts_per_rad;
        c.info.position_objects = o;
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn only_object_does_not_exist_from_the_drive_is_missing() {
        let e = |abort, origin| err(Step::CyclePeriod, None, Cause::Sdo { abort, origin });
        assert!(missing(&e(
            SdoAbort::ObjectDoesNotExist,
            AbortOrigin::Server
        )));
        assert!(!missing(&e(
            SdoAbort::ObjectDoesNotExist,
            AbortOrigin::Client
        )));
        assert!(!missing(&e(SdoAbort::ValueRange, AbortOrigin::Server)));
        assert!(!missing(&e(
            SdoAbort::SubindexDoesNotExist,
            AbortOrigin::Server
        )));
    }
}
