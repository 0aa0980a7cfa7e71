//! The CAN frame as the CANopen layer sees it: an 11-bit identifier and up to eight data bytes.
//!
//! This type is deliberately independent of any CAN driver (no `socketcan` types here): the bus
//! layer converts at its boundary. It is `Copy`, fixed-size and never allocates, so frames can
//! travel through lock-free queues of the real-time loop.

use std::fmt;

/// The largest 11-bit CAN identifier.
pub const MAX_STANDARD_ID: u16 = 0x7FF;

/// A classic CAN data frame with an 11-bit identifier (CANopen uses no extended identifiers and no
/// remote frames in this subset).
///
/// Invariants, kept by [`CanFrame::new`]: `id <= 0x7FF`, `len <= 8`, and the bytes of `data`
/// beyond `len` are zero. Code that builds the struct literally should keep them too; every
/// decoder in this crate checks `len` and never reads past it, so a frame that breaks the last
/// invariant is handled, not trusted.
#[derive(Clone, Copy, PartialEq, Eq, Hash, Default)]
pub struct CanFrame {
    /// 11-bit identifier (COB-ID); see [`crate::canopen::cobid`].
    pub id: u16,
    /// Number of valid data bytes, 0..=8.
    pub len: u8,
    /// Payload; bytes `len..8` are zero.
    pub data: [u8; 8],
}

/// Why a frame could not be built.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
pub enum FrameError {
    /// The identifier does not fit in 11 bits.
    #[error("CAN identifier {0:#x} does not fit in 11 bits")]
    IdOutOfRange(u32),
    /// More than eight data bytes.
    #[error("CAN payload of {0} bytes exceeds 8")]
    TooLong(usize),
}

impl CanFrame {
    /// A frame with identifier `id` and payload `data`.
    pub fn new(id: u16, data: &[u8]) -> Result<Self, FrameError> {
        if id > MAX_STANDARD_ID {
            return Err(FrameError::IdOutOfRange(u32::from(id)));
        }
        if data.len() > 8 {
            return Err(FrameError::TooLong(data.len()));
        }
        let mut d = [0u8; 8];
        d[..data.len()].copy_from_slice(data);
        Ok(Self {
            id,
            len: data.len() as u8,
            data: d,
        })
    }

    /// A frame with a full 8-byte payload. Only the identifier is checked.
    pub fn new8(id: u16, data: [u8; 8]) -> Result<Self, FrameError> {
        if id > MAX_STANDARD_ID {
            return Err(FrameError::IdOutOfRange(u32::from(id)));
        }
        Ok(Self { id, len: 8, data })
    }

    /// The valid payload bytes (`len` clamped to 8, so a hand-built frame cannot cause a panic).
    pub fn payload(&self) -> &[u8] {
        &self.data[..usize::from(self.len.min(8))]
    }
}

impl fmt::Debug for CanFrame {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "CanFrame({:03X} [{}]", self.id, self.len)?;
        for b in self.payload() {
            write!(f, " {b:02X}")?;
        }
        write!(f, ")")
    }
}

impl fmt::Display for CanFrame {
    /// candump style: `581#4B00100000000000`.
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{:03X}#", self.id)?;
        for b in self.payload() {
            write!(f, "{b:02X}")?;
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn builds_and_checks() {
        let f = CanFrame::new(0x601, &[0x40, 0x00, 0x10, 0x00]).unwrap();
        assert_eq!(f.len, 4);
        assert_eq!(f.payload(), &[0x40, 0x00, 0x10, 0x00]);
        assert_eq!(f.data[4..], [0; 4]);
        assert_eq!(f.to_string(), "601#40001000");
        assert_eq!(
            CanFrame::new(0x800, &[]),
            Err(FrameError::IdOutOfRange(0x800))
        );
        assert_eq!(CanFrame::new(1, &[0; 9]), Err(FrameError::TooLong(9)));
        let bad = CanFrame {
            id: 1,
            len: 200,
            data: [1; 8],
        };
        assert_eq!(bad.payload().len(), 8);
    }
}
