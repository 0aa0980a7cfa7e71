//! NMT: master commands (encode/decode), the slave's NMT state machine and its boot-up message.
//!
//! An NMT command is a 2-byte frame on COB-ID 0x000: `[command specifier, target node]`, target 0
//! addressing all nodes. The slave state machine ([`NmtSlave`]) follows CiA 301: after
//! initialisation it sends the boot-up message (heartbeat COB-ID, one byte 0x00) and enters
//! Pre-operational; Start/Stop/Enter-pre-operational move between Operational, Stopped and
//! Pre-operational; the two resets return to Initialisation, which the application carries out
//! (reset its object dictionary or only the communication objects) before calling
//! [`NmtSlave::boot`] again. No I/O: frames in, frames and transitions out.

use super::cobid::{self, NodeId};
use super::frame::CanFrame;

/// An NMT command specifier.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum NmtCommand {
    /// Start remote node (0x01): to Operational.
    Start,
    /// Stop remote node (0x02): to Stopped.
    Stop,
    /// Enter pre-operational (0x80).
    EnterPreOperational,
    /// Reset node (0x81): application and communication reset.
    ResetNode,
    /// Reset communication (0x82).
    ResetCommunication,
}

impl NmtCommand {
    /// The command specifier byte.
    pub const fn code(self) -> u8 {
        match self {
            Self::Start => 0x01,
            Self::Stop => 0x02,
            Self::EnterPreOperational => 0x80,
            Self::ResetNode => 0x81,
            Self::ResetCommunication => 0x82,
        }
    }

    /// The command for a specifier byte, if it is one.
    pub const fn from_code(code: u8) -> Option<Self> {
        match code {
            0x01 => Some(Self::Start),
            0x02 => Some(Self::Stop),
            0x80 => Some(Self::EnterPreOperational),
            0x81 => Some(Self::ResetNode),
            0x82 => Some(Self::ResetCommunication),
            _ => None,
        }
    }

    /// The NMT frame sending this command to `target` (`None` = all nodes, node ID 0).
    pub fn encode(self, target: Option<NodeId>) -> CanFrame {
        let t = target.map_or(0, NodeId::get);
        CanFrame {
            id: cobid::NMT,
            len: 2,
            data: [self.code(), t, 0, 0, 0, 0, 0, 0],
        }
    }

    /// Decode an NMT frame into (command, target) — target `None` means all nodes. `None` for a
    /// frame that is not a well-formed NMT command (wrong COB-ID, length ≠ 2, unknown
    /// specifier, target > 127).
    pub fn decode(frame: &CanFrame) -> Option<(Self, Option<NodeId>)> {
        if frame.id != cobid::NMT || frame.len != 2 {
            return None;
        }
        let cmd = Self::from_code(frame.data[0])?;
        match frame.data[1] {
            0 => Some((cmd, None)),
            t => NodeId::new(t).map(|n| (cmd, Some(n))),
        }
    }
}

/// NMT state of a node, with the value it reports in its heartbeat.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum NmtState {
    /// Initialisation (reported only once, as the boot-up message 0x00).
    Initialising,
    /// Stopped (0x04): only NMT and heartbeat.
    Stopped,
    /// Operational (0x05): PDOs run.
    Operational,
    /// Pre-operational (0x7F): SDO, SYNC, EMCY, no PDOs.
    PreOperational,
}

impl NmtState {
    /// The heartbeat state byte.
    pub const fn code(self) -> u8 {
        match self {
            Self::Initialising => 0x00,
            Self::Stopped => 0x04,
            Self::Operational => 0x05,
            Self::PreOperational => 0x7F,
        }
    }

    /// The state for a heartbeat byte (bit 7, the obsolete node-guarding toggle, is ignored).
    pub const fn from_code(code: u8) -> Option<Self> {
        match code & 0x7F {
            0x00 => Some(Self::Initialising),
            0x04 => Some(Self::Stopped),
            0x05 => Some(Self::Operational),
            0x7F => Some(Self::PreOperational),
            _ => None,
        }
    }

    /// May PDOs be produced and consumed in this state?
    pub const fn pdo_allowed(self) -> bool {
        matches!(self, Self::Operational)
    }

    /// May SDOs be served in this state?
    pub const fn sdo_allowed(self) -> bool {
        matches!(self, Self::Operational | Self::PreOperational)
    }
}

/// What an NMT command did to a slave.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum NmtTransition {
    /// The state changed from the first to the second.
    Changed(NmtState, NmtState),
    /// Reset node requested: reset the application and the communication objects, then call
    /// [`NmtSlave::boot`].
    ResetNode,
    /// Reset communication requested: reset the communication objects (0x1000–0x1FFF), then
    /// call [`NmtSlave::boot`].
    ResetCommunication,
}

/// The NMT state machine of a slave node.
#[derive(Debug, Clone)]
pub struct NmtSlave {
    node: NodeId,
    state: NmtState,
}

impl NmtSlave {
    /// A node in Initialisation; call [`boot`](Self::boot) when the application is ready.
    pub fn new(node: NodeId) -> Self {
        Self {
            node,
            state: NmtState::Initialising,
        }
    }

    /// The node ID.
    pub fn node(&self) -> NodeId {
        self.node
    }

    /// The current state.
    pub fn state(&self) -> NmtState {
        self.state
    }

    /// Finish initialisation: enter Pre-operational and return the boot-up message to send.
    pub fn boot(&mut self) -> CanFrame {
        self.state = NmtState::PreOperational;
        boot_up_frame(self.node)
    }

    /// Feed any frame; acts on NMT commands addressed to this node or to all. A command that
    /// leaves the state unchanged (e.g. Start when Operational) yields `None`; a reset yields
    /// its request and puts the machine in Initialisation.
    pub fn on_frame(&mut self, frame: &CanFrame) -> Option<NmtTransition> {
        let (cmd, target) = NmtCommand::decode(frame)?;
        if target.is_some_and(|t| t != self.node) {
            return None;
        }
        self.apply(cmd)
    }

    /// Apply a command directly (already decoded and addressed to this node).
    pub fn apply(&mut self, cmd: NmtCommand) -> Option<NmtTransition> {
        if self.state == NmtState::Initialising {
            // Not yet booted: CiA 301 Initialisation finishes on its own; commands are ignored.
            return None;
        }
        let to = match cmd {
            NmtCommand::Start => NmtState::Operational,
            NmtCommand::Stop => NmtState::Stopped,
            NmtCommand::EnterPreOperational => NmtState::PreOperational,
            NmtCommand::ResetNode => {
                self.state = NmtState::Initialising;
                return Some(NmtTransition::ResetNode);
            }
            NmtCommand::ResetCommunication => {
                self.state = NmtState::Initialising;
                return Some(NmtTransition::ResetCommunication);
            }
        };
        let from = self.state;
        if from == to {
            return None;
        }
        self.state = to;
        Some(NmtTransition::Changed(from, to))
    }
}

/// The boot-up message of `node`: heartbeat COB-ID, one byte 0x00.
pub fn boot_up_frame(node: NodeId) -> CanFrame {
    CanFrame {
        id: node.heartbeat(),
        len: 1,
        data: [0; 8],
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn n(id: u8) -> NodeId {
        NodeId::new(id).unwrap()
    }

    #[test]
    fn command_frames_are_cia301() {
        // CiA 301 Table "NMT module control": byte 0 = CS, byte 1 = node ID.
        let f = NmtCommand::Start.encode(Some(n(3)));
        assert_eq!((f.id, f.payload()), (0, &[0x01, 0x03][..]));
        assert_eq!(NmtCommand::Stop.encode(None).payload(), &[0x02, 0x00]);
        assert_eq!(
            NmtCommand::EnterPreOperational.encode(None).payload(),
            &[0x80, 0]
        );
        assert_eq!(NmtCommand::ResetNode.encode(None).payload(), &[0x81, 0]);
        assert_eq!(
            NmtCommand::ResetCommunication.encode(None).payload(),
            &[0x82, 0]
        );
        for c in [
            NmtCommand::Start,
            NmtCommand::Stop,
            NmtCommand::EnterPreOperational,
            NmtCommand::ResetNode,
            NmtCommand::ResetCommunication,
        ] {
            assert_eq!(
                NmtCommand::decode(&c.encode(Some(n(9)))),
                Some((c, Some(n(9))))
            );
            assert_eq!(NmtCommand::decode(&c.encode(None)), Some((c, None)));
        }
        assert_eq!(
            NmtCommand::decode(&CanFrame::new(0, &[0x03, 0]).unwrap()),
            None
        );
        assert_eq!(
            NmtCommand::decode(&CanFrame::new(0, &[0x01]).unwrap()),
            None
        );
        assert_eq!(
            NmtCommand::decode(&CanFrame::new(0, &[0x01, 200]).unwrap()),
            None
        );
        assert_eq!(
            NmtCommand::decode(&CanFrame::new(1, &[0x01, 0]).unwrap()),
            None
        );
    }

    #[test]
    fn slave_state_machine() {
        let mut s = NmtSlave::new(n(4));
        assert_eq!(s.state(), NmtState::Initialising);
        assert_eq!(s.on_frame(&NmtCommand::Start.encode(None)), None);
        let boot = s.boot();
        assert_eq!((boot.id, boot.payload()), (0x704, &[0u8][..]));
        assert_eq!(s.state(), NmtState::PreOperational);
        // Addressed to another node: ignored.
        assert_eq!(s.on_frame(&NmtCommand::Start.encode(Some(n(5)))), None);
        assert_eq!(
            s.on_frame(&NmtCommand::Start.encode(Some(n(4)))),
            Some(NmtTransition::Changed(
                NmtState::PreOperational,
                NmtState::Operational
            ))
        );
        assert!(s.state().pdo_allowed());
        assert_eq!(s.on_frame(&NmtCommand::Start.encode(None)), None);
        assert_eq!(
            s.on_frame(&NmtCommand::Stop.encode(None)),
            Some(NmtTransition::Changed(
                NmtState::Operational,
                NmtState::Stopped
            ))
        );
        assert!(!s.state().sdo_allowed());
        assert_eq!(
            s.on_frame(&NmtCommand::EnterPreOperational.encode(None)),
            Some(NmtTransition::Changed(
                NmtState::Stopped,
                NmtState::PreOperational
            ))
        );
        assert_eq!(
            s.on_frame(&NmtCommand::ResetCommunication.encode(None)),
            Some(NmtTransition::ResetCommunication)
        );
        assert_eq!(s.state(), NmtState::Initialising);
        s.boot();
        assert_eq!(
            s.on_frame(&NmtCommand::ResetNode.encode(Some(n(4)))),
            Some(NmtTransition::ResetNode)
        );
        assert_eq!(s.state(), NmtState::Initialising);
    }

    #[test]
    fn state_codes() {
        for st in [
            NmtState::Initialising,
            NmtState::Stopped,
            NmtState::Operational,
            NmtState::PreOperational,
        ] {
            assert_eq!(NmtState::from_code(st.code()), Some(st));
        }
        assert_eq!(NmtState::from_code(0x85), Some(NmtState::Operational));
        assert_eq!(NmtState::from_code(0x01), None);
    }
}
