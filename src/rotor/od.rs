//! The virtual rotor's object dictionary: plain data objects in a [`Dictionary`], and the
//! objects with behaviour behind them (heartbeat 0x1016/0x1017, the PDO parameters
//! 0x1400/0x1401, 0x1600/0x1601, 0x1800/0x1801, 0x1A00/0x1A01, controlword 0x6040, statusword
//! 0x6041 and modes of operation 0x6060/0x6061) handled here.
//!
//! Pure data and rules: no time, no I/O, no allocation after construction. The node
//! ([`super::RotorNode`]) writes the measured values (0x6064, 0x606C, 0x6077) with
//! [`RotorOd::set_measurements`] and reads the setpoints back.

use crate::canopen::cia402::Cia402Device;
use crate::canopen::od::{Access, Dictionary, Kind, ObjectDictionary};
use crate::canopen::pdo::COB_ID_INVALID;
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
pub const PRODUCT_CODE: u32 = 0x0000_0402;
/// 0x1018 sub 3 revision number (major.minor in the high and low 16 bits).
pub const REVISION: u32 = 0x0001_0000;
/// 0x1018 sub 4 serial number.
pub const SERIAL: u32 = 1;
/// 0x6072 max torque default, per mille of rated torque.
pub const DEFAULT_MAX_TORQUE: u16 = 1000;
/// 0x6060 default: cyclic synchronous torque.
pub const DEFAULT_MODE: i8 = 10;

/// Controlword.
pub const IDX_CONTROLWORD: u16 = 0x6040;
/// Statusword.
pub const IDX_STATUSWORD: u16 = 0x6041;
/// Modes of operation.
pub const IDX_MODES: u16 = 0x6060;
/// Modes of operation display.
pub const IDX_MODES_DISPLAY: u16 = 0x6061;
/// Position actual value, counts.
pub const IDX_POSITION: u16 = 0x6064;
/// Velocity actual value, counts/s.
pub const IDX_VELOCITY: u16 = 0x606C;
/// Target torque, per mille of rated torque.
pub const IDX_TARGET_TORQUE: u16 = 0x6071;
/// Max torque, per mille of rated torque.
pub const IDX_MAX_TORQUE: u16 = 0x6072;
/// Motor rated torque, mN·m.
pub const IDX_RATED_TORQUE: u16 = 0x6076;
/// Torque actual value, per mille of rated torque.
pub const IDX_TORQUE_ACTUAL: u16 = 0x6077;
/// Position encoder resolution.
pub const IDX_ENCODER_RESOLUTION: u16 = 0x608F;
/// Supported drive modes.
pub const IDX_SUPPORTED_MODES: u16 = 0x6502;
/// Error register.
pub const IDX_ERROR_REGISTER: u16 = 0x1001;
/// CiA 402 error code (last error, 0 = none).
pub const IDX_ERROR_CODE: u16 = 0x603F;

/// Objects an RPDO may map: (index, sub, bits).
pub const RPDO_MAPPABLE: [(u16, u8, u8); 3] = [
    (IDX_CONTROLWORD, 0, 16),
    (IDX_TARGET_TORQUE, 0, 16),
    (IDX_MODES, 0, 8),
];
/// Objects a TPDO may map: (index, sub, bits).
pub const TPDO_MAPPABLE: [(u16, u8, u8); 6] = [
    (IDX_STATUSWORD, 0, 16),
    (IDX_POSITION, 0, 32),
    (IDX_VELOCITY, 0, 32),
    (IDX_TORQUE_ACTUAL, 0, 16),
    (IDX_MODES_DISPLAY, 0, 8),
    (IDX_ERROR_CODE, 0, 16),
];

/// The supported drive modes (0x6502): profile torque (bit 3) and cyclic synchronous torque
/// (bit 9).
pub fn supported_modes() -> u32 {
    ModeOfOperation::supported_mask(&[
        ModeOfOperation::ProfileTorque,
        ModeOfOperation::CyclicSyncTorque,
    ])
}

/// The default PDO parameters of `node`: RPDO1 = 0x6040 + 0x6071 on 0x200+n (event-driven,
/// 255), RPDO2 disabled and empty; TPDO1 = 0x6041 + 0x6064 on 0x180+n every SYNC (type 1),
/// TPDO2 = 0x606C + 0x6077 on 0x280+n, type 1, disabled (COB-ID bit 31).
pub fn default_pdos(node: NodeId) -> ([PdoConfig; 2], [PdoConfig; 2]) {
    let m = |e: &[MapEntry]| PdoMapping::new(e).unwrap_or_default();
    let n = u32::from(node.get());
    let rpdo = [
        PdoConfig::new(
            0x200 + n,
            TransmissionType::EventProfile,
            m(&[
                MapEntry::new(IDX_CONTROLWORD, 0, 16),
                MapEntry::new(IDX_TARGET_TORQUE, 0, 16),
            ]),
        ),
        PdoConfig::new(
            (0x300 + n) | COB_ID_INVALID,
            TransmissionType::EventProfile,
            PdoMapping::default(),
        ),
    ];
    let tpdo = [
        PdoConfig::new(
            0x180 + n,
            TransmissionType::SyncEvery(1),
            m(&[
                MapEntry::new(IDX_STATUSWORD, 0, 16),
                MapEntry::new(IDX_POSITION, 0, 32),
            ]),
        ),
        PdoConfig::new(
            (0x280 + n) | COB_ID_INVALID,
            TransmissionType::SyncEvery(1),
            m(&[
                MapEntry::new(IDX_VELOCITY, 0, 32),
                MapEntry::new(IDX_TORQUE_ACTUAL, 0, 16),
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
    heartbeat_ms: u16,
    consumer_1016: u32,
    controlword: u16,
    comm_changed: bool,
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
        t.insert_value(0x1000, 0, Access::Ro, Kind::U32, i64::from(DEVICE_TYPE));
        t.insert_value(IDX_ERROR_REGISTER, 0, Access::Ro, Kind::U8, 0);
        t.insert_str(0x1008, 0, DEVICE_NAME);
        t.insert_value(0x1018, 0, Access::Ro, Kind::U8, 4);
        t.insert_value(0x1018, 1, Access::Ro, Kind::U32, i64::from(VENDOR_ID));
        t.insert_value(0x1018, 2, Access::Ro, Kind::U32, i64::from(PRODUCT_CODE));
        t.insert_value(0x1018, 3, Access::Ro, Kind::U32, i64::from(REVISION));
        t.insert_value(0x1018, 4, Access::Ro, Kind::U32, i64::from(SERIAL));
        t.insert_value(IDX_ERROR_CODE, 0, Access::Ro, Kind::U16, 0);
        t.insert_value(IDX_POSITION, 0, Access::Ro, Kind::I32, 0);
        t.insert_value(IDX_VELOCITY, 0, Access::Ro, Kind::I32, 0);
        t.insert_value(IDX_TARGET_TORQUE, 0, Access::Rw, Kind::I16, 0);
        t.insert_value(
            IDX_MAX_TORQUE,
            0,
            Access::Rw,
            Kind::U16,
            i64::from(DEFAULT_MAX_TORQUE),
        );
        t.set_range(IDX_MAX_TORQUE, 0, 0, i64::from(i16::MAX));
        let rated_mnm = (s.rated_torque * 1000.0)
            .round()
            .clamp(0.0, f64::from(u32::MAX));
        t.insert_value(IDX_RATED_TORQUE, 0, Access::Ro, Kind::U32, rated_mnm as i64);
        t.insert_value(IDX_TORQUE_ACTUAL, 0, Access::Ro, Kind::I16, 0);
        t.insert_value(IDX_ENCODER_RESOLUTION, 0, Access::Ro, Kind::U8, 2);
        t.insert_value(
            IDX_ENCODER_RESOLUTION,
            1,
            Access::Ro,
            Kind::U32,
            i64::from(s.counts_per_rev),
        );
        t.insert_value(IDX_ENCODER_RESOLUTION, 2, Access::Ro, Kind::U32, 1);
        t.insert_value(
            IDX_SUPPORTED_MODES,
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
            heartbeat_ms: s.heartbeat_ms,
            consumer_1016: s.consumer_1016(),
            controlword: 0,
            comm_changed: true,
        }
    }

    /// Reset communication: the communication objects (0x1000–0x1FFF) back to their defaults,
    /// the application objects kept.
    pub fn reset_communication(&mut self, s: &RotorSettings) {
        let (rpdo, tpdo) = default_pdos(s.node);
        self.rpdo = rpdo;
        self.tpdo = tpdo;
        self.heartbeat_ms = s.heartbeat_ms;
        self.consumer_1016 = s.consumer_1016();
        self.comm_changed = true;
        let _ = self.table.set_local(IDX_ERROR_REGISTER, 0, &[0]);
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

    /// 0x1017, ms.
    pub fn heartbeat_ms(&self) -> u16 {
        self.heartbeat_ms
    }

    /// 0x1016 sub 1.
    pub fn consumer_1016(&self) -> u32 {
        self.consumer_1016
    }

    /// Was 0x1016 or 0x1017 written (or reset) since the last call? Clears the flag.
    pub fn take_comm_changed(&mut self) -> bool {
        std::mem::take(&mut self.comm_changed)
    }

    /// 0x6071, per mille.
    pub fn target_torque(&self) -> i16 {
        self.table
            .read_array::<2>(IDX_TARGET_TORQUE, 0)
            .map(i16::from_le_bytes)
            .unwrap_or(0)
    }

    /// 0x6072, per mille.
    pub fn max_torque(&self) -> u16 {
        self.table.read_u16(IDX_MAX_TORQUE, 0).unwrap_or(0)
    }

    /// Store the measured values: 0x6064 counts, 0x606C counts/s, 0x6077 per mille.
    pub fn set_measurements(&mut self, position: i32, velocity: i32, torque: i16) {
        let _ = self
            .table
            .set_local(IDX_POSITION, 0, &position.to_le_bytes());
        let _ = self
            .table
            .set_local(IDX_VELOCITY, 0, &velocity.to_le_bytes());
        let _ = self
            .table
            .set_local(IDX_TORQUE_ACTUAL, 0, &torque.to_le_bytes());
    }

    /// Record an error: 0x1001 gets `register` (0 clears it) and 0x603F `code`.
    pub fn set_error(&mut self, code: u16, register: u8) {
        let _ = self.table.set_local(IDX_ERROR_REGISTER, 0, &[register]);
        let _ = self.table.set_local(IDX_ERROR_CODE, 0, &code.to_le_bytes());
    }

    /// 0x1001.
    pub fn error_register(&self) -> u8 {
        self.table.read_u8(IDX_ERROR_REGISTER, 0).unwrap_or(0)
    }

    fn mappable(table: &Dictionary, list: &[(u16, u8, u8)], e: MapEntry) -> Result<(), SdoAbort> {
        match list.iter().find(|(i, s, _)| *i == e.index && *s == e.sub) {
            Some(&(_, _, bits)) if bits == e.bits => Ok(()),
            Some(_) => Err(SdoAbort::PdoLengthExceeded),
            None => {
                let special = matches!(
                    e.index,
                    0x1016
                        | 0x1017
                        | 0x1400
                        | 0x1401
                        | 0x1600
                        | 0x1601
                        | 0x1800
                        | 0x1801
                        | 0x1A00
                        | 0x1A01
                );
                if special || table.entry(e.index, e.sub).is_some() {
                    Err(SdoAbort::NotMappable)
                } else {
                    Err(SdoAbort::ObjectDoesNotExist)
                }
            }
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
            0x1400 | 0x1401 => self.rpdo[usize::from(index - 0x1400)].read_comm(sub, buf),
            0x1600 | 0x1601 => self.rpdo[usize::from(index - 0x1600)].read_mapping(sub, buf),
            0x1800 | 0x1801 => self.tpdo[usize::from(index - 0x1800)].read_comm(sub, buf),
            0x1A00 | 0x1A01 => self.tpdo[usize::from(index - 0x1A00)].read_mapping(sub, buf),
            IDX_CONTROLWORD => only0(&self.controlword.to_le_bytes(), buf),
            IDX_STATUSWORD => only0(&self.dev.statusword().to_le_bytes(), buf),
            IDX_MODES => only0(&self.dev.mode_of_operation().to_le_bytes(), buf),
            IDX_MODES_DISPLAY => only0(&self.dev.mode_of_operation_display().to_le_bytes(), buf),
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
                    self.consumer_1016 = u32_of(data)?;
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
            0x1400 | 0x1401 => self.rpdo[usize::from(index - 0x1400)].write_comm(sub, data),
            0x1800 | 0x1801 => self.tpdo[usize::from(index - 0x1800)].write_comm(sub, data),
            0x1600 | 0x1601 => {
                let table = &self.table;
                self.rpdo[usize::from(index - 0x1600)]
                    .write_mapping(sub, data, |e| Self::mappable(table, &RPDO_MAPPABLE, e))
            }
            0x1A00 | 0x1A01 => {
                let table = &self.table;
                self.tpdo[usize::from(index - 0x1A00)]
                    .write_mapping(sub, data, |e| Self::mappable(table, &TPDO_MAPPABLE, e))
            }
            IDX_CONTROLWORD => {
                sub0()?;
                let cw = u16_of(data)?;
                self.controlword = cw;
                self.dev.on_controlword(cw);
                Ok(())
            }
            IDX_MODES => {
                sub0()?;
                let [m] = <[u8; 1]>::try_from(data).map_err(|_| SdoAbort::LengthMismatch)?;
                self.dev.set_mode_of_operation(m as i8)
            }
            IDX_STATUSWORD | IDX_MODES_DISPLAY => {
                sub0()?;
                Err(SdoAbort::ReadOnly)
            }
            _ => self.table.write(index, sub, data),
        }
    }
}
