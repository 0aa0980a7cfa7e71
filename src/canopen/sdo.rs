//! SDO vocabulary shared by the client and the server: abort codes, command specifiers and a
//! fixed-capacity byte buffer for transferred values.
//!
//! Frame layout (CiA 301 §7.2.4.3): every SDO frame has 8 bytes; byte 0 is the command
//! specifier, bytes 1–2 the index (little endian), byte 3 the sub-index, bytes 4–7 data — except
//! segments, which carry up to 7 data bytes in bytes 1–7.

use std::fmt;

/// The largest value this implementation transfers in one SDO (segmented) transfer, in bytes.
/// Enough for identity strings (0x1008–0x100A) and PDO mappings; larger values are refused
/// with [`SdoAbort::OutOfMemory`].
pub const SDO_MAX_LEN: usize = 256;

// Client command specifiers (bits 7..5 of byte 0, client → server).
pub(crate) const CCS_DOWNLOAD_SEGMENT: u8 = 0;
pub(crate) const CCS_INITIATE_DOWNLOAD: u8 = 1;
pub(crate) const CCS_INITIATE_UPLOAD: u8 = 2;
pub(crate) const CCS_UPLOAD_SEGMENT: u8 = 3;
/// Abort transfer (both directions).
pub(crate) const CS_ABORT: u8 = 4;
// Server command specifiers (server → client).
pub(crate) const SCS_UPLOAD_SEGMENT: u8 = 0;
pub(crate) const SCS_DOWNLOAD_SEGMENT: u8 = 1;
pub(crate) const SCS_INITIATE_UPLOAD: u8 = 2;
pub(crate) const SCS_INITIATE_DOWNLOAD: u8 = 3;

/// An SDO abort code (CiA 301 Table 22), with a catch-all for codes not listed here.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum SdoAbort {
    /// 0x05030000 toggle bit not alternated.
    ToggleBit,
    /// 0x05040000 SDO protocol timed out.
    Timeout,
    /// 0x05040001 client/server command specifier not valid or unknown.
    CommandSpecifier,
    /// 0x05040002 invalid block size (block mode only).
    InvalidBlockSize,
    /// 0x05040003 invalid sequence number (block mode only).
    InvalidSequence,
    /// 0x05040004 CRC error (block mode only).
    Crc,
    /// 0x05040005 out of memory.
    OutOfMemory,
    /// 0x06010000 unsupported access to an object.
    UnsupportedAccess,
    /// 0x06010001 attempt to read a write-only object.
    WriteOnly,
    /// 0x06010002 attempt to write a read-only object.
    ReadOnly,
    /// 0x06020000 object does not exist in the object dictionary.
    ObjectDoesNotExist,
    /// 0x06040041 object cannot be mapped to the PDO.
    NotMappable,
    /// 0x06040042 the number and length of the objects to be mapped would exceed PDO length.
    PdoLengthExceeded,
    /// 0x06040043 general parameter incompatibility.
    ParameterIncompatible,
    /// 0x06040047 general internal incompatibility in the device.
    InternalIncompatibility,
    /// 0x06060000 access failed due to a hardware error.
    HardwareError,
    /// 0x06070010 data type does not match, length of service parameter does not match.
    LengthMismatch,
    /// 0x06070012 data type does not match, length of service parameter too high.
    LengthTooHigh,
    /// 0x06070013 data type does not match, length of service parameter too low.
    LengthTooLow,
    /// 0x06090011 sub-index does not exist.
    SubindexDoesNotExist,
    /// 0x06090030 invalid value for parameter (value range of parameter exceeded).
    ValueRange,
    /// 0x06090031 value of parameter written too high.
    ValueTooHigh,
    /// 0x06090032 value of parameter written too low.
    ValueTooLow,
    /// 0x06090036 maximum value is less than minimum value.
    MaxBelowMin,
    /// 0x060A0023 resource not available: SDO connection.
    NoSdoConnection,
    /// 0x08000000 general error.
    General,
    /// 0x08000020 data cannot be transferred or stored to the application.
    CannotStore,
    /// 0x08000021 ... because of local control.
    LocalControl,
    /// 0x08000022 ... because of the present device state.
    DeviceState,
    /// 0x08000023 object dictionary dynamic generation fails or no object dictionary is present.
    NoDictionary,
    /// 0x08000024 no data available.
    NoData,
    /// Any other code, kept as received.
    Other(u32),
}

const TABLE: [(SdoAbort, u32, &str); 31] = [
    (
        SdoAbort::ToggleBit,
        0x0503_0000,
        "toggle bit not alternated",
    ),
    (SdoAbort::Timeout, 0x0504_0000, "SDO protocol timed out"),
    (
        SdoAbort::CommandSpecifier,
        0x0504_0001,
        "command specifier not valid or unknown",
    ),
    (
        SdoAbort::InvalidBlockSize,
        0x0504_0002,
        "invalid block size (block mode only)",
    ),
    (
        SdoAbort::InvalidSequence,
        0x0504_0003,
        "invalid sequence number (block mode only)",
    ),
    (SdoAbort::Crc, 0x0504_0004, "CRC error (block mode only)"),
    (SdoAbort::OutOfMemory, 0x0504_0005, "out of memory"),
    (
        SdoAbort::UnsupportedAccess,
        0x0601_0000,
        "unsupported access to an object",
    ),
    (
        SdoAbort::WriteOnly,
        0x0601_0001,
        "attempt to read a write-only object",
    ),
    (
        SdoAbort::ReadOnly,
        0x0601_0002,
        "attempt to write a read-only object",
    ),
    (
        SdoAbort::ObjectDoesNotExist,
        0x0602_0000,
        "object does not exist",
    ),
    (
        SdoAbort::NotMappable,
        0x0604_0041,
        "object cannot be mapped to the PDO",
    ),
    (
        SdoAbort::PdoLengthExceeded,
        0x0604_0042,
        "mapped objects would exceed the PDO length",
    ),
    (
        SdoAbort::ParameterIncompatible,
        0x0604_0043,
        "general parameter incompatibility",
    ),
    (
        SdoAbort::InternalIncompatibility,
        0x0604_0047,
        "general internal incompatibility in the device",
    ),
    (
        SdoAbort::HardwareError,
        0x0606_0000,
        "access failed due to a hardware error",
    ),
    (
        SdoAbort::LengthMismatch,
        0x0607_0010,
        "data type or length does not match",
    ),
    (
        SdoAbort::LengthTooHigh,
        0x0607_0012,
        "length of service parameter too high",
    ),
    (
        SdoAbort::LengthTooLow,
        0x0607_0013,
        "length of service parameter too low",
    ),
    (
        SdoAbort::SubindexDoesNotExist,
        0x0609_0011,
        "sub-index does not exist",
    ),
    (
        SdoAbort::ValueRange,
        0x0609_0030,
        "value range of parameter exceeded",
    ),
    (
        SdoAbort::ValueTooHigh,
        0x0609_0031,
        "value of parameter written too high",
    ),
    (
        SdoAbort::ValueTooLow,
        0x0609_0032,
        "value of parameter written too low",
    ),
    (
        SdoAbort::MaxBelowMin,
        0x0609_0036,
        "maximum value is less than minimum value",
    ),
    (
        SdoAbort::NoSdoConnection,
        0x060A_0023,
        "resource not available: SDO connection",
    ),
    (SdoAbort::General, 0x0800_0000, "general error"),
    (
        SdoAbort::CannotStore,
        0x0800_0020,
        "data cannot be transferred or stored",
    ),
    (
        SdoAbort::LocalControl,
        0x0800_0021,
        "data cannot be stored because of local control",
    ),
    (
        SdoAbort::DeviceState,
        0x0800_0022,
        "data cannot be stored in the present device state",
    ),
    (
        SdoAbort::NoDictionary,
        0x0800_0023,
        "object dictionary dynamic generation fails or no object dictionary is present",
    ),
    (SdoAbort::NoData, 0x0800_0024, "no data available"),
];

impl SdoAbort {
    /// The 32-bit abort code.
    pub fn code(self) -> u32 {
        if let Self::Other(c) = self {
            return c;
        }
        TABLE.iter().find(|e| e.0 == self).map_or(0, |e| e.1)
    }

    /// The abort for a 32-bit code (known codes map to their variant, others to `Other`).
    pub fn from_code(code: u32) -> Self {
        TABLE
            .iter()
            .find(|e| e.1 == code)
            .map_or(Self::Other(code), |e| e.0)
    }
}

impl From<u32> for SdoAbort {
    fn from(code: u32) -> Self {
        Self::from_code(code)
    }
}

impl From<SdoAbort> for u32 {
    fn from(a: SdoAbort) -> Self {
        a.code()
    }
}

impl fmt::Display for SdoAbort {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let code = self.code();
        match TABLE.iter().find(|e| e.1 == code) {
            Some(e) => write!(f, "SDO abort {code:#010x}: {}", e.2),
            None => write!(f, "SDO abort {code:#010x}: unknown code"),
        }
    }
}

impl std::error::Error for SdoAbort {}

/// A transferred value: up to [`SDO_MAX_LEN`] bytes, stored inline (no allocation).
#[derive(Clone, Copy, PartialEq, Eq)]
pub struct SdoBytes {
    buf: [u8; SDO_MAX_LEN],
    len: u16,
}

impl Default for SdoBytes {
    fn default() -> Self {
        Self {
            buf: [0; SDO_MAX_LEN],
            len: 0,
        }
    }
}

impl fmt::Debug for SdoBytes {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "SdoBytes({:02X?})", self.as_slice())
    }
}

impl SdoBytes {
    /// Copy `data`; `None` if it is longer than [`SDO_MAX_LEN`].
    pub fn from_slice(data: &[u8]) -> Option<Self> {
        let mut s = Self::default();
        s.extend(data).then_some(s)
    }

    /// The bytes.
    pub fn as_slice(&self) -> &[u8] {
        &self.buf[..usize::from(self.len)]
    }

    /// Number of bytes.
    pub fn len(&self) -> usize {
        usize::from(self.len)
    }

    /// No bytes?
    pub fn is_empty(&self) -> bool {
        self.len == 0
    }

    /// Append; `false` (and nothing appended) if the capacity would be exceeded.
    pub(crate) fn extend(&mut self, data: &[u8]) -> bool {
        let l = usize::from(self.len);
        if l + data.len() > SDO_MAX_LEN {
            return false;
        }
        self.buf[l..l + data.len()].copy_from_slice(data);
        self.len = (l + data.len()) as u16;
        true
    }

    pub(crate) fn clear(&mut self) {
        self.len = 0;
    }

    fn exact<const N: usize>(&self) -> Result<[u8; N], SdoAbort> {
        self.as_slice()
            .try_into()
            .map_err(|_| SdoAbort::LengthMismatch)
    }

    /// The value as a u8 (exactly 1 byte, else [`SdoAbort::LengthMismatch`]).
    pub fn to_u8(&self) -> Result<u8, SdoAbort> {
        self.exact::<1>().map(|b| b[0])
    }
    /// The value as a little-endian u16 (exactly 2 bytes).
    pub fn to_u16(&self) -> Result<u16, SdoAbort> {
        self.exact().map(u16::from_le_bytes)
    }
    /// The value as a little-endian u32 (exactly 4 bytes).
    pub fn to_u32(&self) -> Result<u32, SdoAbort> {
        self.exact().map(u32::from_le_bytes)
    }
    /// The value as an i8 (exactly 1 byte).
    pub fn to_i8(&self) -> Result<i8, SdoAbort> {
        self.exact::<1>().map(|b| b[0] as i8)
    }
    /// The value as a little-endian i16 (exactly 2 bytes).
    pub fn to_i16(&self) -> Result<i16, SdoAbort> {
        self.exact().map(i16::from_le_bytes)
    }
    /// The value as a little-endian i32 (exactly 4 bytes).
    pub fn to_i32(&self) -> Result<i32, SdoAbort> {
        self.exact().map(i32::from_le_bytes)
    }
    /// The value as text (VISIBLE_STRING; invalid UTF-8 is replaced, trailing NULs dropped).
    pub fn to_string_lossy(&self) -> String {
        let s = self.as_slice();
        let end = s.iter().rposition(|&b| b != 0).map_or(0, |p| p + 1);
        String::from_utf8_lossy(&s[..end]).into_owned()
    }
}

/// Build an 8-byte SDO frame.
pub(crate) fn sdo_frame(id: u16, cmd: u8, index: u16, sub: u8, data: [u8; 4]) -> super::CanFrame {
    let i = index.to_le_bytes();
    super::CanFrame {
        id,
        len: 8,
        data: [cmd, i[0], i[1], sub, data[0], data[1], data[2], data[3]],
    }
}

/// Build an abort frame.
pub(crate) fn abort_frame(id: u16, index: u16, sub: u8, abort: SdoAbort) -> super::CanFrame {
    sdo_frame(id, CS_ABORT << 5, index, sub, abort.code().to_le_bytes())
}

/// (index, sub) of an SDO frame's multiplexer.
pub(crate) fn mux(f: &super::CanFrame) -> (u16, u8) {
    (u16::from_le_bytes([f.data[1], f.data[2]]), f.data[3])
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn abort_codes_match_cia301() {
        // Figures from CiA 301 Table 22, typed independently of TABLE.
        let cases = [
            (SdoAbort::ObjectDoesNotExist, 0x0602_0000u32),
            (SdoAbort::SubindexDoesNotExist, 0x0609_0011),
            (SdoAbort::ReadOnly, 0x0601_0002),
            (SdoAbort::WriteOnly, 0x0601_0001),
            (SdoAbort::LengthMismatch, 0x0607_0010),
            (SdoAbort::ValueRange, 0x0609_0030),
            (SdoAbort::Timeout, 0x0504_0000),
            (SdoAbort::CommandSpecifier, 0x0504_0001),
            (SdoAbort::General, 0x0800_0000),
            (SdoAbort::ToggleBit, 0x0503_0000),
            (SdoAbort::InvalidBlockSize, 0x0504_0002),
            (SdoAbort::InvalidSequence, 0x0504_0003),
            (SdoAbort::Crc, 0x0504_0004),
            (SdoAbort::InternalIncompatibility, 0x0604_0047),
            (SdoAbort::MaxBelowMin, 0x0609_0036),
            (SdoAbort::NoSdoConnection, 0x060A_0023),
            (SdoAbort::DeviceState, 0x0800_0022),
            (SdoAbort::NoDictionary, 0x0800_0023),
            (SdoAbort::NoData, 0x0800_0024),
        ];
        // CiA 301 Table 22 lists 31 codes; each has its own entry here.
        assert_eq!(TABLE.len(), 31);
        for (a, c) in cases {
            assert_eq!(u32::from(a), c);
            assert_eq!(SdoAbort::from(c), a);
        }
        for e in TABLE {
            assert_eq!(SdoAbort::from_code(e.1), e.0);
        }
        assert_eq!(SdoAbort::from(0x1234_5678), SdoAbort::Other(0x1234_5678));
        assert_eq!(SdoAbort::Other(0x1234_5678).code(), 0x1234_5678);
        assert_eq!(
            SdoAbort::ReadOnly.to_string(),
            "SDO abort 0x06010002: attempt to write a read-only object"
        );
        assert!(SdoAbort::Other(7).to_string().contains("unknown"));
    }

    #[test]
    fn bytes_conversions() {
        let b = SdoBytes::from_slice(&[0x92, 0x01, 0x02, 0x00]).unwrap();
        assert_eq!(b.to_u32(), Ok(0x0002_0192));
        assert_eq!(b.to_u16(), Err(SdoAbort::LengthMismatch));
        assert_eq!(SdoBytes::from_slice(&[0xFF]).unwrap().to_i8(), Ok(-1));
        assert_eq!(
            SdoBytes::from_slice(&[0xFE, 0xFF]).unwrap().to_i16(),
            Ok(-2)
        );
        assert!(SdoBytes::from_slice(&[0; SDO_MAX_LEN + 1]).is_none());
        assert_eq!(
            SdoBytes::from_slice(b"drive\0\0")
                .unwrap()
                .to_string_lossy(),
            "drive"
        );
    }
}
