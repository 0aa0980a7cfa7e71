//! EMCY: emergency messages (COB-ID 0x080 + node, 8 bytes).
//!
//! Layout (CiA 301 §7.2.7.3.1): bytes 0–1 the error code (little endian), byte 2 the error
//! register (object 0x1001), bytes 3–7 manufacturer-specific. Error code 0x0000 signals
//! "error reset / no error". Encode on the producer side, decode on the consumer side.

use super::cobid::{self, NodeId};
use super::frame::CanFrame;

/// Error code: error reset or no error.
pub const CODE_NO_ERROR: u16 = 0x0000;
/// Error code: generic error.
pub const CODE_GENERIC: u16 = 0x1000;
/// Error code: continuous over-current (device output side).
pub const CODE_OVERCURRENT: u16 = 0x2310;
/// Error code: DC-link over-voltage.
pub const CODE_DC_LINK_OVERVOLTAGE: u16 = 0x3210;
/// Error code: drive temperature too high.
pub const CODE_DRIVE_TEMPERATURE: u16 = 0x4310;
/// Error code: position sensor (incremental sensor 1) fault.
pub const CODE_SENSOR: u16 = 0x7305;
/// Error code: life guard error or heartbeat error.
pub const CODE_HEARTBEAT: u16 = 0x8130;
/// Error code: following error (CiA 402).
pub const CODE_FOLLOWING_ERROR: u16 = 0x8611;

/// Error register (0x1001) bit 0: generic error (set whenever any error is present).
pub const REG_GENERIC: u8 = 0x01;
/// Error register bit 1: current.
pub const REG_CURRENT: u8 = 0x02;
/// Error register bit 2: voltage.
pub const REG_VOLTAGE: u8 = 0x04;
/// Error register bit 3: temperature.
pub const REG_TEMPERATURE: u8 = 0x08;
/// Error register bit 4: communication error (overrun, error state).
pub const REG_COMMUNICATION: u8 = 0x10;
/// Error register bit 5: device-profile-specific.
pub const REG_PROFILE: u8 = 0x20;
/// Error register bit 7: manufacturer-specific.
pub const REG_MANUFACTURER: u8 = 0x80;

/// One emergency message.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Default)]
pub struct Emcy {
    /// Error code (CiA 301 Table 21 / CiA 402 codes).
    pub code: u16,
    /// Error register, object 0x1001.
    pub register: u8,
    /// Manufacturer-specific bytes.
    pub manufacturer: [u8; 5],
}

impl Emcy {
    /// An emergency with no manufacturer data.
    pub const fn new(code: u16, register: u8) -> Self {
        Self {
            code,
            register,
            manufacturer: [0; 5],
        }
    }

    /// Is this the "error reset / no error" message?
    pub const fn is_reset(&self) -> bool {
        self.code == CODE_NO_ERROR
    }

    /// The frame `node` sends.
    pub fn encode(&self, node: NodeId) -> CanFrame {
        let c = self.code.to_le_bytes();
        let m = self.manufacturer;
        CanFrame {
            id: node.emcy(),
            len: 8,
            data: [c[0], c[1], self.register, m[0], m[1], m[2], m[3], m[4]],
        }
    }

    /// Decode an EMCY frame into (sender, message). `None` for another COB-ID or length ≠ 8.
    pub fn decode(frame: &CanFrame) -> Option<(NodeId, Self)> {
        if frame.len != 8 || frame.id & 0x780 != cobid::EMCY_BASE {
            return None;
        }
        let node = NodeId::new((frame.id & 0x7F) as u8)?;
        let d = frame.data;
        Some((
            node,
            Self {
                code: u16::from_le_bytes([d[0], d[1]]),
                register: d[2],
                manufacturer: [d[3], d[4], d[5], d[6], d[7]],
            },
        ))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn layout_and_round_trip() {
        let node = NodeId::new(0x12).unwrap();
        let e = Emcy {
            code: CODE_FOLLOWING_ERROR,
            register: REG_GENERIC | REG_PROFILE,
            manufacturer: [1, 2, 3, 4, 5],
        };
        let f = e.encode(node);
        assert_eq!(f.id, 0x92);
        assert_eq!(f.payload(), &[0x11, 0x86, 0x21, 1, 2, 3, 4, 5]);
        assert_eq!(Emcy::decode(&f), Some((node, e)));
        assert!(Emcy::new(0, 0).is_reset());
        // SYNC (0x080) is not an EMCY, nor is a short frame.
        assert_eq!(Emcy::decode(&CanFrame::new(0x80, &[0; 8]).unwrap()), None);
        assert_eq!(Emcy::decode(&CanFrame::new(0x81, &[0; 7]).unwrap()), None);
    }
}
