//! Heartbeat: the producer (object 0x1017) and the consumer with its timeout (object 0x1016).
//!
//! A heartbeat is one byte, the producer's [`NmtState`] code, on COB-ID 0x700 + node. The
//! producer sends every `0x1017` milliseconds (0 disables it). A consumer entry of 0x1016 is a
//! u32: bits 16..23 the monitored node ID, bits 0..15 the timeout in ms (0 or node 0 disables
//! it). As in CiA 301, monitoring starts with the first heartbeat received, and a timeout is
//! reported once per loss (the next heartbeat re-arms it). Time is passed in as a
//! [`Duration`] since any fixed origin; nothing here reads a clock.

use std::time::Duration;

use super::cobid::{self, NodeId};
use super::frame::CanFrame;
use super::nmt::NmtState;

/// The heartbeat frame of `node` in `state`.
pub fn encode(node: NodeId, state: NmtState) -> CanFrame {
    CanFrame {
        id: node.heartbeat(),
        len: 1,
        data: [state.code(), 0, 0, 0, 0, 0, 0, 0],
    }
}

/// Decode a heartbeat (or boot-up) frame into (node, state). `None` for anything else.
pub fn decode(frame: &CanFrame) -> Option<(NodeId, NmtState)> {
    if frame.len != 1 || frame.id & 0x780 != cobid::HEARTBEAT_BASE {
        return None;
    }
    let node = NodeId::new((frame.id & 0x7F) as u8)?;
    Some((node, NmtState::from_code(frame.data[0])?))
}

/// Heartbeat producer: call [`poll`](Self::poll) often; it returns a frame when one is due.
#[derive(Debug, Clone)]
pub struct HeartbeatProducer {
    node: NodeId,
    period: Duration,
    next: Option<Duration>,
}

impl HeartbeatProducer {
    /// A producer with the 0x1017 value `period_ms` (0 = disabled).
    pub fn new(node: NodeId, period_ms: u16) -> Self {
        Self {
            node,
            period: Duration::from_millis(u64::from(period_ms)),
            next: None,
        }
    }

    /// Change the period (a write to 0x1017); the next heartbeat goes out at the next poll.
    pub fn set_period_ms(&mut self, period_ms: u16) {
        self.period = Duration::from_millis(u64::from(period_ms));
        self.next = None;
    }

    /// The period in ms (the value of 0x1017).
    pub fn period_ms(&self) -> u16 {
        self.period.as_millis() as u16
    }

    /// The heartbeat to send at `now`, if one is due. The first poll after creation or a period
    /// change sends at once; later ones keep a fixed cadence (`next += period`, resynchronised if
    /// more than one period was missed).
    pub fn poll(&mut self, now: Duration, state: NmtState) -> Option<CanFrame> {
        if self.period.is_zero() {
            return None;
        }
        match self.next {
            Some(next) if now < next => None,
            Some(next) => {
                let n = next + self.period;
                self.next = Some(if n <= now { now + self.period } else { n });
                Some(encode(self.node, state))
            }
            None => {
                self.next = Some(now + self.period);
                Some(encode(self.node, state))
            }
        }
    }
}

/// What a heartbeat consumer noticed.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum HeartbeatEvent {
    /// The monitored node sent its boot-up message (it has been reset).
    BootUp(NodeId),
    /// The monitored node reports a state different from its previous heartbeat (the first
    /// heartbeat received counts as a change from `None`).
    StateChanged {
        /// The node.
        node: NodeId,
        /// The state previously reported, if any.
        from: Option<NmtState>,
        /// The state now reported.
        to: NmtState,
    },
    /// No heartbeat within the consumer time since the last one.
    Timeout(NodeId),
}

/// Heartbeat consumer for one node (one entry of object 0x1016).
#[derive(Debug, Clone)]
pub struct HeartbeatConsumer {
    node: Option<NodeId>,
    timeout: Duration,
    last_state: Option<NmtState>,
    deadline: Option<Duration>,
}

impl HeartbeatConsumer {
    /// Monitor `node` with a timeout of `timeout_ms` (0 = disabled).
    pub fn new(node: NodeId, timeout_ms: u16) -> Self {
        Self {
            node: Some(node),
            timeout: Duration::from_millis(u64::from(timeout_ms)),
            last_state: None,
            deadline: None,
        }
    }

    /// A consumer from a raw 0x1016 entry (node in bits 16..23, time in bits 0..15; bits 24..31
    /// reserved). Node 0 or an invalid node gives a disabled consumer.
    pub fn from_1016(entry: u32) -> Self {
        let node = NodeId::new(((entry >> 16) & 0xFF) as u8);
        Self {
            node,
            timeout: Duration::from_millis(u64::from(entry & 0xFFFF)),
            last_state: None,
            deadline: None,
        }
    }

    /// The raw 0x1016 entry of this consumer.
    pub fn to_1016(&self) -> u32 {
        let node = self.node.map_or(0, |n| u32::from(n.get()));
        (node << 16) | (self.timeout.as_millis() as u32 & 0xFFFF)
    }

    /// The monitored node, if enabled.
    pub fn node(&self) -> Option<NodeId> {
        self.node
    }

    /// The last state the node reported.
    pub fn last_state(&self) -> Option<NmtState> {
        self.last_state
    }

    /// Is monitoring armed (a heartbeat was seen and no timeout reported since)?
    pub fn is_armed(&self) -> bool {
        self.deadline.is_some()
    }

    /// Feed any frame received at `now`.
    pub fn on_frame(&mut self, frame: &CanFrame, now: Duration) -> Option<HeartbeatEvent> {
        let me = self.node?;
        let (node, state) = decode(frame)?;
        if node != me {
            return None;
        }
        if !self.timeout.is_zero() {
            self.deadline = Some(now + self.timeout);
        }
        let from = self.last_state;
        self.last_state = Some(state);
        if state == NmtState::Initialising {
            return Some(HeartbeatEvent::BootUp(node));
        }
        if from == Some(state) {
            None
        } else {
            Some(HeartbeatEvent::StateChanged {
                node,
                from,
                to: state,
            })
        }
    }

    /// Check the timeout at `now`. Reports [`HeartbeatEvent::Timeout`] once, when `now` passes
    /// the deadline, then disarms until the next heartbeat.
    pub fn poll(&mut self, now: Duration) -> Option<HeartbeatEvent> {
        let deadline = self.deadline?;
        if now > deadline {
            self.deadline = None;
            self.last_state = None;
            return self.node.map(HeartbeatEvent::Timeout);
        }
        None
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn ms(v: u64) -> Duration {
        Duration::from_millis(v)
    }

    #[test]
    fn producer_cadence() {
        let node = NodeId::new(2).unwrap();
        let mut p = HeartbeatProducer::new(node, 100);
        let f = p.poll(ms(0), NmtState::PreOperational).unwrap();
        assert_eq!((f.id, f.payload()), (0x702, &[0x7F][..]));
        assert!(p.poll(ms(99), NmtState::PreOperational).is_none());
        assert!(p.poll(ms(100), NmtState::Operational).is_some());
        assert!(p.poll(ms(150), NmtState::Operational).is_none());
        // Late by 30 ms: still due at 200 ms on the original grid.
        assert!(p.poll(ms(230), NmtState::Operational).is_some());
        assert!(p.poll(ms(299), NmtState::Operational).is_none());
        assert!(p.poll(ms(300), NmtState::Operational).is_some());
        p.set_period_ms(0);
        assert!(p.poll(ms(1000), NmtState::Operational).is_none());
    }

    #[test]
    fn consumer_timeout_with_passed_in_time() {
        let node = NodeId::new(7).unwrap();
        // 0x1016 entry: node 7, 50 ms.
        let mut c = HeartbeatConsumer::from_1016(0x0007_0032);
        assert_eq!(c.node(), Some(node));
        assert_eq!(c.to_1016(), 0x0007_0032);
        // Not armed before the first heartbeat: no timeout however late.
        assert_eq!(c.poll(ms(10_000)), None);
        let hb = encode(node, NmtState::Operational);
        assert_eq!(
            c.on_frame(&hb, ms(10_000)),
            Some(HeartbeatEvent::StateChanged {
                node,
                from: None,
                to: NmtState::Operational
            })
        );
        assert_eq!(c.on_frame(&hb, ms(10_040)), None);
        assert_eq!(c.poll(ms(10_090)), None); // exactly 50 ms: not yet late
        assert_eq!(c.poll(ms(10_091)), Some(HeartbeatEvent::Timeout(node)));
        assert_eq!(c.poll(ms(10_200)), None); // reported once
        assert!(!c.is_armed());
        // Another node's heartbeat does not re-arm it.
        let other = encode(NodeId::new(8).unwrap(), NmtState::Operational);
        assert_eq!(c.on_frame(&other, ms(10_300)), None);
        assert!(!c.is_armed());
        assert_eq!(
            c.on_frame(&super::super::nmt::boot_up_frame(node), ms(10_400)),
            Some(HeartbeatEvent::BootUp(node))
        );
        assert!(c.is_armed());
    }

    #[test]
    fn disabled_consumers() {
        let mut c = HeartbeatConsumer::from_1016(0x0000_0064);
        assert_eq!(c.node(), None);
        let hb = encode(NodeId::new(1).unwrap(), NmtState::Operational);
        assert_eq!(c.on_frame(&hb, ms(0)), None);
        let mut c = HeartbeatConsumer::new(NodeId::new(1).unwrap(), 0);
        assert!(c.on_frame(&hb, ms(0)).is_some());
        assert_eq!(c.poll(ms(1_000_000)), None);
    }

    #[test]
    fn decode_rejects() {
        assert_eq!(decode(&CanFrame::new(0x705, &[0x05, 0]).unwrap()), None);
        assert_eq!(decode(&CanFrame::new(0x700, &[0x05]).unwrap()), None);
        assert_eq!(decode(&CanFrame::new(0x705, &[0x06]).unwrap()), None);
        assert_eq!(
            decode(&CanFrame::new(0x77F, &[0x05]).unwrap()),
            Some((NodeId::new(127).unwrap(), NmtState::Operational))
        );
    }
}
