//! COB-IDs of the CiA 301 predefined connection set, and the node identifier.
//!
//! Function codes (upper 4 bits of the 11-bit identifier) plus the node ID:
//! NMT `0x000`, SYNC `0x080`, EMCY `0x080 + node`, TPDO1..4 `0x180/0x280/0x380/0x480 + node`,
//! RPDO1..4 `0x200/0x300/0x400/0x500 + node`, SDO server→client `0x580 + node`,
//! SDO client→server `0x600 + node`, heartbeat/boot-up `0x700 + node`.
//!
//! TPDO/RPDO are named from the *device's* point of view, as in CiA 301: a drive transmits its
//! TPDO1 on `0x180 + node`, and the host receives it there.

use std::fmt;

/// NMT command COB-ID.
pub const NMT: u16 = 0x000;
/// SYNC COB-ID.
pub const SYNC: u16 = 0x080;
/// EMCY base (add the node ID).
pub const EMCY_BASE: u16 = 0x080;
/// TPDO1..4 bases (add the node ID).
pub const TPDO_BASE: [u16; 4] = [0x180, 0x280, 0x380, 0x480];
/// RPDO1..4 bases (add the node ID).
pub const RPDO_BASE: [u16; 4] = [0x200, 0x300, 0x400, 0x500];
/// SDO server → client base (add the node ID).
pub const SDO_TX_BASE: u16 = 0x580;
/// SDO client → server base (add the node ID).
pub const SDO_RX_BASE: u16 = 0x600;
/// Heartbeat / boot-up base (add the node ID).
pub const HEARTBEAT_BASE: u16 = 0x700;

/// A CANopen node ID, 1..=127.
#[derive(Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub struct NodeId(u8);

impl NodeId {
    /// `Some` for 1..=127, `None` otherwise.
    pub const fn new(id: u8) -> Option<Self> {
        if id >= 1 && id <= 127 {
            Some(Self(id))
        } else {
            None
        }
    }

    /// The raw ID.
    pub const fn get(self) -> u8 {
        self.0
    }

    /// EMCY COB-ID `0x080 + node`.
    pub const fn emcy(self) -> u16 {
        EMCY_BASE + self.0 as u16
    }

    /// TPDO`n` COB-ID (`n` in 1..=4), transmitted by the device. `None` for another `n`.
    pub const fn tpdo(self, n: u8) -> Option<u16> {
        if n >= 1 && n <= 4 {
            Some(TPDO_BASE[(n - 1) as usize] + self.0 as u16)
        } else {
            None
        }
    }

    /// RPDO`n` COB-ID (`n` in 1..=4), received by the device. `None` for another `n`.
    pub const fn rpdo(self, n: u8) -> Option<u16> {
        if n >= 1 && n <= 4 {
            Some(RPDO_BASE[(n - 1) as usize] + self.0 as u16)
        } else {
            None
        }
    }

    /// SDO server → client COB-ID `0x580 + node` (responses of the device).
    pub const fn sdo_tx(self) -> u16 {
        SDO_TX_BASE + self.0 as u16
    }

    /// SDO client → server COB-ID `0x600 + node` (requests to the device).
    pub const fn sdo_rx(self) -> u16 {
        SDO_RX_BASE + self.0 as u16
    }

    /// Heartbeat / boot-up COB-ID `0x700 + node`.
    pub const fn heartbeat(self) -> u16 {
        HEARTBEAT_BASE + self.0 as u16
    }
}

impl fmt::Debug for NodeId {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "NodeId({})", self.0)
    }
}

impl fmt::Display for NodeId {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{}", self.0)
    }
}

/// What an identifier means in the predefined connection set.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum CobKind {
    /// NMT command (0x000).
    Nmt,
    /// SYNC (0x080).
    Sync,
    /// EMCY of a node.
    Emcy(NodeId),
    /// TPDO `n` (1..=4) of a node.
    Tpdo(u8, NodeId),
    /// RPDO `n` (1..=4) of a node.
    Rpdo(u8, NodeId),
    /// SDO response of a node's server (0x580 + node).
    SdoTx(NodeId),
    /// SDO request to a node's server (0x600 + node).
    SdoRx(NodeId),
    /// Heartbeat or boot-up of a node.
    Heartbeat(NodeId),
    /// Anything else (TIME 0x100, LSS, out of range, ...).
    Other(u16),
}

/// Classify an identifier by the predefined connection set.
pub fn classify(id: u16) -> CobKind {
    if id == NMT {
        return CobKind::Nmt;
    }
    if id == SYNC {
        return CobKind::Sync;
    }
    let function = id & 0x780;
    let Some(node) = NodeId::new((id & 0x7F) as u8) else {
        return CobKind::Other(id);
    };
    match function {
        0x080 => CobKind::Emcy(node),
        0x180 => CobKind::Tpdo(1, node),
        0x280 => CobKind::Tpdo(2, node),
        0x380 => CobKind::Tpdo(3, node),
        0x480 => CobKind::Tpdo(4, node),
        0x200 => CobKind::Rpdo(1, node),
        0x300 => CobKind::Rpdo(2, node),
        0x400 => CobKind::Rpdo(3, node),
        0x500 => CobKind::Rpdo(4, node),
        0x580 => CobKind::SdoTx(node),
        0x600 => CobKind::SdoRx(node),
        0x700 => CobKind::Heartbeat(node),
        _ => CobKind::Other(id),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn predefined_set() {
        let n = NodeId::new(5).unwrap();
        assert_eq!(n.emcy(), 0x85);
        assert_eq!(n.tpdo(1), Some(0x185));
        assert_eq!(n.tpdo(4), Some(0x485));
        assert_eq!(n.rpdo(1), Some(0x205));
        assert_eq!(n.rpdo(4), Some(0x505));
        assert_eq!(n.tpdo(0), None);
        assert_eq!(n.rpdo(5), None);
        assert_eq!(n.sdo_tx(), 0x585);
        assert_eq!(n.sdo_rx(), 0x605);
        assert_eq!(n.heartbeat(), 0x705);
        assert_eq!(NodeId::new(0), None);
        assert_eq!(NodeId::new(128), None);
        assert!(NodeId::new(127).is_some());
    }

    #[test]
    fn classify_round_trip() {
        for id in 1..=127u8 {
            let n = NodeId::new(id).unwrap();
            assert_eq!(classify(n.emcy()), CobKind::Emcy(n));
            for k in 1..=4 {
                assert_eq!(classify(n.tpdo(k).unwrap()), CobKind::Tpdo(k, n));
                assert_eq!(classify(n.rpdo(k).unwrap()), CobKind::Rpdo(k, n));
            }
            assert_eq!(classify(n.sdo_tx()), CobKind::SdoTx(n));
            assert_eq!(classify(n.sdo_rx()), CobKind::SdoRx(n));
            assert_eq!(classify(n.heartbeat()), CobKind::Heartbeat(n));
        }
        assert_eq!(classify(0x000), CobKind::Nmt);
        assert_eq!(classify(0x080), CobKind::Sync);
        assert_eq!(classify(0x100), CobKind::Other(0x100));
        assert_eq!(classify(0x700), CobKind::Other(0x700));
        assert_eq!(classify(0x7E5), CobKind::Other(0x7E5));
    }
}
