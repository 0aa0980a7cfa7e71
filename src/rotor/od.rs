//! The virtual rotor's object dictionary, as specified by `sim/virtual-rotor.eds` and its table
//! `sim/virtual-rotor-od.md`: plain data objects in a [`Dictionary`], and the objects with
//! behaviour behind them (COB-ID SYNC 0x1005, heartbeat 0x1016/0x1017, the PDO parameters
//! 0x1400/0x1401, 0x1600/0x1601, 0x1800/0x1801, 0x1A00/0x1A01, controlword 0x6040, statusword
//! 0x6041 and modes of operation 0x6060/0x6061) handled here.
//!
//! Pure data and rules: no time, no I/O, no allocation after construction. The node
//! ([`super::RotorNode`]) writes the measured values (0x6064, 0x606C, 0x6077) with
//! [`RotorOd::set_measurements`] and reads the setpoints back.

use crate::canopen::cia402::{Cia402Device, CW_HOMING_START};
use crate::canopen::commissioning::InterpolationPeriod;
use crate::canopen::od::{Access, Dictionary, Kind, ObjectDictionary};
use crate::canopen::pdo::{MapEntry, PdoConfig, PdoMapping, TransmissionType};
use crate::canopen::{ModeOfOperation, NodeId, SdoAbort};

use super::RotorSettings;

/// 0x1000 device type: CiA 402 (0x0192), servo drive (type bits 0x0002).
pub const DEVICE_TYPE: u32 = 0x0002_0192;
/// 0x1008 manufacturer device name.
pub const DEVICE_NAME: &str = "fracaxis virtual rotor";
/// 0x1018 sub 1 vendor ID (0: none assigned; this is no product of a CiA member).
pub const VENDOR_ID: u32 = 0;
/// 0x1018 sub 2 product code.
pub const PRODUCT_CODE: u32 = 0x0000_0001;
/// 0x1018 sub 3 revision number (major.minor in the high and low 16 bits).
pub const REVISION: u32 = 0x0001_0000;
/// 0x1018 sub 4 serial number.
pub const SERIAL: u32 = 1;
/// 0x6072 max torque default, per mille of rated torque.
pub const DEFAULT_MAX_TORQUE: u16 = 1000;
/// 0x6060 default: cyclic synchronous torque.
pub const DEFAULT_MODE: i8 = 10;

use crate::canopen::objects as obj;

/// Objects an RPDO may map: (index, sub, bits); 0x0002..=0x0007 are the dummy entries, which
/// only skip bits of a received frame.
pub const RPDO_MAPPABLE: [(u16, u8, u8); 10] = [
    (obj::CONTROLWORD, 0, 16),
    (obj::MODES_OF_OPERATION, 0, 8),
    (obj::TARGET_TORQUE, 0, 16),
    (obj::MAX_TORQUE, 0, 16),
    (0x0002, 0, 8),
    (0x0003, 0, 16),
    (0x0004, 0, 32),
    (0x0005, 0, 8),
    (0x0006, 0, 16),
    (0x0007, 0, 32),
];
/// Objects a TPDO may map: (index, sub, bits).
pub const TPDO_MAPPABLE: [(u16, u8, u8); 11] = [
    (obj::ERROR_REGISTER, 0, 8),
    (obj::ERROR_CODE, 0, 16),
    (obj::CONTROLWORD, 0, 16),
    (obj::STATUSWORD, 0, 16),
    (obj::MODES_OF_OPERATION, 0, 8),
    (obj::MODES_OF_OPERATION_DISPLAY, 0, 8),
    (obj::POSITION_ACTUAL, 0, 32),
    (obj::VELOCITY_ACTUAL, 0, 32),
    (obj::TARGET_TORQUE, 0, 16),
    (obj::MAX_TORQUE, 0, 16),
    (obj::TORQUE_ACTUAL, 0, 16),
];

/// Is `index` one of the dummy entries 0x0002..=0x0007 (mappable into an RPDO only)?
pub fn is_dummy(index: u16) -> bool {
    (0x0002..=0x0007).contains(&index)
}

/// The supported drive modes (0x6502): profile torque (bit 3), homing (bit 5; methods 35 and 37
/// only) and cyclic synchronous torque (bit 9).
pub fn supported_modes() -> u32 {
    ModeOfOperation::supported_mask(&[
        ModeOfOperation::ProfileTorque,
        ModeOfOperation::Homing,
        ModeOfOperation::CyclicSyncTorque,
    ])
}

/// The homing methods the rotor runs (0x6098): 35 and 37 home on the current position; 0 is
/// "no method" (a start then fails with statusword bit 13).
pub const HOMING_METHODS: [i8; 3] = [0, 35, 37];

/// The default PDO parameters of `node`, all valid: RPDO1 = 0x6040 + 0x6071 on 0x200+n, RPDO2 =
/// 0x6040 + 0x6060 on 0x300+n (both type 255); TPDO1 = 0x6041 + 0x6064 on 0x180+n, TPDO2 =
/// 0x606C + 0x6077 + 0x6061 on 0x280+n (both type 1, every SYNC).
pub fn default_pdos(node: NodeId) -> ([PdoConfig; 2], [PdoConfig; 2]) {
    let m = |e: &[MapEntry]| PdoMapping::new(e).unwrap_or_default();
    let n = u32::from(node.get());
    let rpdo = [
        PdoConfig::new(
            0x200 + n,
            TransmissionType::EventProfile,
            m(&[
                MapEntry::new(obj::CONTROLWORD, 0, 16),
                MapEntry::new(obj::TARGET_TORQUE, 0, 16),
            ]),
        ),
        PdoConfig::new(
            0x300 + n,
            TransmissionType::EventProfile,
            m(&[
                MapEntry::new(obj::CONTROLWORD, 0, 16),
                MapEntry::new(obj::MODES_OF_OPERATION, 0, 8),
            ]),
        ),
    ];
    let tpdo = [
        PdoConfig::new(
            0x180 + n,
            TransmissionType::SyncEvery(1),
            m(&[
                MapEntry::new(obj::STATUSWORD, 0, 16),
                MapEntry::new(obj::POSITION_ACTUAL, 0, 32),
            ]),
        ),
        PdoConfig::new(
            0x280 + n,
            TransmissionType::SyncEvery(1),
            m(&[
                MapEntry::new(obj::VELOCITY_ACTUAL, 0, 32),
                MapEntry::new(obj::TORQUE_ACTUAL, 0, 16),
                MapEntry::new(obj::MODES_OF_OPERATION_DISPLAY, 0, 8),
            ]),
        ),
    ];
    (rpdo, tpdo)
}

/// The rotor's object dictionary.
#[derive(Debug, Clone)]
pub struct RotorOd {
    table: Dictionary,
    dev: Cia402Device,
    rpdo: [PdoConfig; 2],
    tpdo: [PdoConfig; 2],
    tpdo_inhibit: [u16; 2],
    sync_cob: u32,
    heartbeat_ms: u16,
    consumer_1016: u32,
    controlword: u16,
    comm_changed: bool,
    /// A rising edge of controlword bit 4 in Operation enabled and mode 6 came: the node runs
    /// the homing method ([`RotorOd::take_homing_start`]).
    homing_start: bool,
}

fn u32_of(data: &[u8]) -> Result<u32, SdoAbort> {
    Ok(u32::from_le_bytes(
        data.try_into().map_err(|_| SdoAbort::LengthMismatch)?,
    ))
}

fn u16_of(data: &[u8]) -> Result<u16, SdoAbort> {
    Ok(u16::from_le_bytes(
        data.try_into().map_err(|_| SdoAbort::LengthMismatch)?,
    ))
}

fn put(buf: &mut [u8], v: &[u8]) -> Result<usize, SdoAbort> {
    let dst = buf.get_mut(..v.len()).ok_or(SdoAbort::OutOfMemory)?;
    dst.copy_from_slice(v);
    Ok(v.len())
}

impl RotorOd {
    /// The dictionary at power-on (or after reset node) for `s`.
    pub fn new(s: &RotorSettings) -> Self {
        let mut t = Dictionary::new();
        t.insert_value(
            obj::DEVICE_TYPE,
            0,
            Access::Ro,
            Kind::U32,
            i64::from(DEVICE_TYPE),
        );
        t.insert_value(obj::ERROR_REGISTER, 0, Access::Ro, Kind::U8, 0);
        t.insert_str(0x1008, 0, DEVICE_NAME);
        t.insert_value(
            obj::COB_ID_EMCY,
            0,
            Access::Ro,
            Kind::U32,
            i64::from(s.node.emcy()),
        );
        t.insert_value(obj::IDENTITY, 0, Access::Ro, Kind::U8, 4);
        t.insert_value(
            obj::IDENTITY,
            1,
            Access::Ro,
            Kind::U32,
            i64::from(VENDOR_ID),
        );
        t.insert_value(
            obj::IDENTITY,
            2,
            Access::Ro,
            Kind::U32,
            i64::from(PRODUCT_CODE),
        );
        t.insert_value(obj::IDENTITY, 3, Access::Ro, Kind::U32, i64::from(REVISION));
        t.insert_value(obj::IDENTITY, 4, Access::Ro, Kind::U32, i64::from(SERIAL));
        t.insert_value(obj::ERROR_CODE, 0, Access::Ro, Kind::U16, 0);
        t.insert_value(obj::POSITION_ACTUAL, 0, Access::Ro, Kind::I32, 0);
        t.insert_value(obj::VELOCITY_ACTUAL, 0, Access::Ro, Kind::I32, 0);
        t.insert_value(obj::TARGET_TORQUE, 0, Access::Rw, Kind::I16, 0);
        t.insert_value(
            obj::MAX_TORQUE,
            0,
            Access::Rw,
            Kind::U16,
            i64::from(DEFAULT_MAX_TORQUE),
        );
        t.set_range(obj::MAX_TORQUE, 0, 0, i64::from(i16::MAX));
        let rated_mnm = (s.rated_torque * 1000.0)
            .round()
            .clamp(0.0, f64::from(u32::MAX));
        t.insert_value(
            obj::RATED_TORQUE,
            0,
            Access::Ro,
            Kind::U32,
            rated_mnm as i64,
        );
        t.insert_value(obj::TORQUE_ACTUAL, 0, Access::Ro, Kind::I16, 0);
        t.insert_value(obj::POSITION_ENCODER_RESOLUTION, 0, Access::Ro, Kind::U8, 2);
        t.insert_value(
            obj::POSITION_ENCODER_RESOLUTION,
            1,
            Access::Ro,
            Kind::U32,
            i64::from(s.counts_per_rev),
        );
        t.insert_value(
            obj::POSITION_ENCODER_RESOLUTION,
            2,
            Access::Ro,
            Kind::U32,
            1,
        );
        // Commissioning objects (issue 10): 0x1006, 0x607E, 0x6091, 0x6092 (with a feed),
        // 0x60C2. The rotor scales 0x6064 by the factor group as it stands in the dictionary.
        t.insert_value(obj::COMMUNICATION_CYCLE_PERIOD, 0, Access::Rw, Kind::U32, 0);
        t.insert_value(obj::POLARITY, 0, Access::Rw, Kind::U8, 0);
        t.insert_value(obj::HOME_OFFSET, 0, Access::Rw, Kind::I32, 0);
        t.insert_value(obj::HOMING_METHOD, 0, Access::Rw, Kind::I8, 0);
        t.insert_value(obj::GEAR_RATIO, 0, Access::Ro, Kind::U8, 2);
        for (sub, v) in [(1, s.gear.num), (2, s.gear.den)] {
            t.insert_value(obj::GEAR_RATIO, sub, Access::Rw, Kind::U32, i64::from(v));
            t.set_range(obj::GEAR_RATIO, sub, 1, i64::from(u32::MAX));
        }
        if let Some(f) = s.feed {
            t.insert_value(obj::FEED_CONSTANT, 0, Access::Ro, Kind::U8, 2);
            for (sub, v) in [(1, f.num), (2, f.den)] {
                t.insert_value(obj::FEED_CONSTANT, sub, Access::Rw, Kind::U32, i64::from(v));
                t.set_range(obj::FEED_CONSTANT, sub, 1, i64::from(u32::MAX));
            }
        }
        t.insert_value(obj::INTERPOLATION_TIME_PERIOD, 0, Access::Ro, Kind::U8, 2);
        t.insert_value(obj::INTERPOLATION_TIME_PERIOD, 1, Access::Rw, Kind::U8, 0);
        t.insert_value(obj::INTERPOLATION_TIME_PERIOD, 2, Access::Rw, Kind::I8, -3);
        t.set_range(obj::INTERPOLATION_TIME_PERIOD, 2, -128, 63);
        t.insert_value(
            obj::SUPPORTED_DRIVE_MODES,
            0,
            Access::Ro,
            Kind::U32,
            i64::from(supported_modes()),
        );
        let mut dev = Cia402Device::new(supported_modes());
        dev.finish_init();
        // DEFAULT_MODE is in supported_modes(), so this cannot fail.
        let _ = dev.set_mode_of_operation(DEFAULT_MODE);
        let (rpdo, tpdo) = default_pdos(s.node);
        Self {
            table: t,
            dev,
            rpdo,
            tpdo,
            tpdo_inhibit: [0; 2],
            sync_cob: 0x80,
            heartbeat_ms: s.heartbeat_ms,
            consumer_1016: s.consumer_1016(),
            controlword: 0,
            comm_changed: true,
            homing_start: false,
        }
    }

    /// Reset communication: the communication objects (0x1000–0x1FFF) back to their defaults,
    /// the application objects kept.
    pub fn reset_communication(&mut self, s: &RotorSettings) {
        let (rpdo, tpdo) = default_pdos(s.node);
        self.rpdo = rpdo;
        self.tpdo = tpdo;
        self.tpdo_inhibit = [0; 2];
        self.sync_cob = 0x80;
        self.heartbeat_ms = s.heartbeat_ms;
        self.consumer_1016 = s.consumer_1016();
        self.comm_changed = true;
        let _ = self.table.set_local(obj::ERROR_REGISTER, 0, &[0]);
        let _ = self
            .table
            .set_local(obj::COMMUNICATION_CYCLE_PERIOD, 0, &0u32.to_le_bytes());
    }

    /// 0x607E.
    pub fn polarity(&self) -> u8 {
        self.table.read_u8(obj::POLARITY, 0).unwrap_or(0)
    }

    /// 0x1006, µs (0: not set).
    pub fn cycle_period_us(&self) -> u32 {
        self.table
            .read_array::<4>(obj::COMMUNICATION_CYCLE_PERIOD, 0)
            .map(u32::from_le_bytes)
            .unwrap_or(0)
    }

    /// 0x60C2, `None` while its value (sub 1) is 0: not set.
    pub fn interpolation_period(&self) -> Option<InterpolationPeriod> {
        let value = self.table.read_u8(obj::INTERPOLATION_TIME_PERIOD, 1).ok()?;
        let index = self
            .table
            .read_array::<1>(obj::INTERPOLATION_TIME_PERIOD, 2)
            .map(|b| b[0] as i8)
            .ok()?;
        (value != 0).then_some(InterpolationPeriod { value, index })
    }

    /// 0x6064 counts per load revolution from the factor group as it stands: 0x6092 where it
    /// exists, else 0x608F × 0x6091 (see [`crate::canopen::position_units`]).
    pub fn counts_per_load_rev(&self) -> f64 {
        let ratio = |index: u16| -> Option<f64> {
            let a = self.table.read_array::<4>(index, 1).ok()?;
            let b = self.table.read_array::<4>(index, 2).ok()?;
            let (a, b) = (u32::from_le_bytes(a), u32::from_le_bytes(b));
            (a != 0 && b != 0).then(|| f64::from(a) / f64::from(b))
        };
        ratio(obj::FEED_CONSTANT).unwrap_or_else(|| {
            ratio(obj::POSITION_ENCODER_RESOLUTION).unwrap_or(1.0)
                * ratio(obj::GEAR_RATIO).unwrap_or(1.0)
        })
    }

    /// The CiA 402 state machine.
    pub fn device(&self) -> &Cia402Device {
        &self.dev
    }

    /// The CiA 402 state machine, for fault injection.
    pub fn device_mut(&mut self) -> &mut Cia402Device {
        &mut self.dev
    }

    /// RPDO `i` (0-based) parameters.
    pub fn rpdo(&self, i: usize) -> &PdoConfig {
        &self.rpdo[i]
    }

    /// TPDO `i` (0-based) parameters.
    pub fn tpdo(&self, i: usize) -> &PdoConfig {
        &self.tpdo[i]
    }

    /// TPDO `i` (0-based) inhibit time (sub 3), in units of 100 µs.
    pub fn tpdo_inhibit(&self, i: usize) -> u16 {
        self.tpdo_inhibit[i]
    }

    /// The SYNC identifier (0x1005 bits 10..0).
    pub fn sync_id(&self) -> u16 {
        (self.sync_cob & 0x7FF) as u16
    }

    /// 0x1017, ms.
    pub fn heartbeat_ms(&self) -> u16 {
        self.heartbeat_ms
    }

    /// 0x1016 sub 1.
    pub fn consumer_1016(&self) -> u32 {
        self.consumer_1016
    }

    /// Did a homing start (controlword bit 4 rising in Operation enabled, mode 6) come since the
    /// last call? Clears the flag.
    pub fn take_homing_start(&mut self) -> bool {
        std::mem::take(&mut self.homing_start)
    }

    /// 0x6098.
    pub fn homing_method(&self) -> i8 {
        self.table
            .read_array::<1>(obj::HOMING_METHOD, 0)
            .map(i8::from_le_bytes)
            .unwrap_or(0)
    }

    /// 0x607C, counts.
    pub fn home_offset(&self) -> i32 {
        self.table
            .read_array::<4>(obj::HOME_OFFSET, 0)
            .map(i32::from_le_bytes)
            .unwrap_or(0)
    }

    /// Was 0x1016 or 0x1017 written (or reset) since the last call? Clears the flag.
    pub fn take_comm_changed(&mut self) -> bool {
        std::mem::take(&mut self.comm_changed)
    }

    /// 0x6071, per mille.
    pub fn target_torque(&self) -> i16 {
        self.table
            .read_array::<2>(obj::TARGET_TORQUE, 0)
            .map(i16::from_le_bytes)
            .unwrap_or(0)
    }

    /// 0x6072, per mille.
    pub fn max_torque(&self) -> u16 {
        self.table.read_u16(obj::MAX_TORQUE, 0).unwrap_or(0)
    }

    /// Store the measured values: 0x6064 counts, 0x606C counts/s, 0x6077 per mille.
    pub fn set_measurements(&mut self, position: i32, velocity: i32, torque: i16) {
        let _ = self
            .table
            .set_local(obj::POSITION_ACTUAL, 0, &position.to_le_bytes());
        let _ = self
            .table
            .set_local(obj::VELOCITY_ACTUAL, 0, &velocity.to_le_bytes());
        let _ = self
            .table
            .set_local(obj::TORQUE_ACTUAL, 0, &torque.to_le_bytes());
    }

    /// Record an error: 0x1001 gets `register` (0 clears it) and 0x603F `code`.
    pub fn set_error(&mut self, code: u16, register: u8) {
        let _ = self.table.set_local(obj::ERROR_REGISTER, 0, &[register]);
        let _ = self
            .table
            .set_local(obj::ERROR_CODE, 0, &code.to_le_bytes());
    }

    /// 0x1001.
    pub fn error_register(&self) -> u8 {
        self.table.read_u8(obj::ERROR_REGISTER, 0).unwrap_or(0)
    }

    /// A listed object of `list` with its type's size, else [`SdoAbort::NotMappable`].
    fn mappable(list: &[(u16, u8, u8)], e: MapEntry) -> Result<(), SdoAbort> {
        if list.contains(&(e.index, e.sub, e.bits)) {
            Ok(())
        } else {
            Err(SdoAbort::NotMappable)
        }
    }
}

impl ObjectDictionary for RotorOd {
    fn read(&self, index: u16, sub: u8, buf: &mut [u8]) -> Result<usize, SdoAbort> {
        let only0 = |v: &[u8], buf: &mut [u8]| {
            if sub == 0 {
                put(buf, v)
            } else {
                Err(SdoAbort::SubindexDoesNotExist)
            }
        };
        match index {
            0x1016 => match sub {
                0 => put(buf, &[1]),
                1 => put(buf, &self.consumer_1016.to_le_bytes()),
                _ => Err(SdoAbort::SubindexDoesNotExist),
            },
            0x1017 => only0(&self.heartbeat_ms.to_le_bytes(), buf),
            obj::COB_ID_SYNC => only0(&self.sync_cob.to_le_bytes(), buf),
            0x1400 | 0x1401 => self.rpdo[usize::from(index - 0x1400)].read_comm(sub, buf),
            0x1800 | 0x1801 if sub == 3 => put(
                buf,
                &self.tpdo_inhibit[usize::from(index - 0x1800)].to_le_bytes(),
            ),
            0x1600 | 0x1601 => self.rpdo[usize::from(index - 0x1600)].read_mapping(sub, buf),
            0x1800 | 0x1801 => self.tpdo[usize::from(index - 0x1800)].read_comm(sub, buf),
            0x1A00 | 0x1A01 => self.tpdo[usize::from(index - 0x1A00)].read_mapping(sub, buf),
            obj::CONTROLWORD => only0(&self.controlword.to_le_bytes(), buf),
            obj::STATUSWORD => only0(&self.dev.statusword().to_le_bytes(), buf),
            obj::MODES_OF_OPERATION => only0(&self.dev.mode_of_operation().to_le_bytes(), buf),
            obj::MODES_OF_OPERATION_DISPLAY => {
                only0(&self.dev.mode_of_operation_display().to_le_bytes(), buf)
            }
            _ => self.table.read(index, sub, buf),
        }
    }

    fn write(&mut self, index: u16, sub: u8, data: &[u8]) -> Result<(), SdoAbort> {
        let sub0 = || {
            if sub == 0 {
                Ok(())
            } else {
                Err(SdoAbort::SubindexDoesNotExist)
            }
        };
        match index {
            0x1016 => match sub {
                0 => Err(SdoAbort::ReadOnly),
                1 => {
                    let v = u32_of(data)?;
                    if v & 0xFF00_0000 != 0 {
                        return Err(SdoAbort::ValueRange);
                    }
                    self.consumer_1016 = v;
                    self.comm_changed = true;
                    Ok(())
                }
                _ => Err(SdoAbort::SubindexDoesNotExist),
            },
            0x1017 => {
                sub0()?;
                self.heartbeat_ms = u16_of(data)?;
                self.comm_changed = true;
                Ok(())
            }
            obj::COB_ID_SYNC => {
                sub0()?;
                let v = u32_of(data)?;
                if v & 0x7FFF_F800 != 0 {
                    return Err(SdoAbort::ValueRange);
                }
                self.sync_cob = v;
                Ok(())
            }
            0x1400 | 0x1401 => {
                if sub == 2 {
                    let [t] = <[u8; 1]>::try_from(data).map_err(|_| SdoAbort::LengthMismatch)?;
                    if !matches!(t, 0..=240 | 254 | 255) {
                        return Err(SdoAbort::ValueRange);
                    }
                }
                self.rpdo[usize::from(index - 0x1400)].write_comm(sub, data)
            }
            0x1800 | 0x1801 => {
                let i = usize::from(index - 0x1800);
                match sub {
                    2 => {
                        let [t] =
                            <[u8; 1]>::try_from(data).map_err(|_| SdoAbort::LengthMismatch)?;
                        if !matches!(t, 1..=240 | 254 | 255) {
                            return Err(SdoAbort::ValueRange);
                        }
                        self.tpdo[i].write_comm(sub, data)
                    }
                    3 => {
                        self.tpdo_inhibit[i] = u16_of(data)?;
                        Ok(())
                    }
                    _ => self.tpdo[i].write_comm(sub, data),
                }
            }
            0x1600 | 0x1601 => {
                self.rpdo[usize::from(index - 0x1600)]
                    .write_mapping(sub, data, |e| Self::mappable(&RPDO_MAPPABLE, e))
            }
            0x1A00 | 0x1A01 => {
                self.tpdo[usize::from(index - 0x1A00)]
                    .write_mapping(sub, data, |e| Self::mappable(&TPDO_MAPPABLE, e))
            }
            obj::CONTROLWORD => {
                sub0()?;
                let cw = u16_of(data)?;
                let rising = cw & CW_HOMING_START != 0 && self.controlword & CW_HOMING_START == 0;
                self.controlword = cw;
                self.dev.on_controlword(cw);
                if rising
                    && self.dev.torque_enabled()
                    && self.dev.mode_of_operation_display() == ModeOfOperation::Homing.code()
                {
                    self.homing_start = true;
                }
                Ok(())
            }
            obj::HOMING_METHOD => {
                sub0()?;
                let [m] = <[u8; 1]>::try_from(data).map_err(|_| SdoAbort::LengthMismatch)?;
                if !HOMING_METHODS.contains(&(m as i8)) {
                    return Err(SdoAbort::ValueRange);
                }
                self.table.write(index, sub, data)
            }
            obj::MODES_OF_OPERATION => {
                sub0()?;
                let [m] = <[u8; 1]>::try_from(data).map_err(|_| SdoAbort::LengthMismatch)?;
                self.dev.set_mode_of_operation(m as i8)
            }
            obj::STATUSWORD | obj::MODES_OF_OPERATION_DISPLAY => {
                sub0()?;
                Err(SdoAbort::ReadOnly)
            }
            // The table answers a range violation as too high / too low; the EDS asks for
            // the plain "value range exceeded".
            _ => self.table.write(index, sub, data).map_err(|e| match e {
                SdoAbort::ValueTooHigh | SdoAbort::ValueTooLow => SdoAbort::ValueRange,
                e => e,
            }),
        }
    }
}
