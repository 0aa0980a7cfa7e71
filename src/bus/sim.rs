//! A simulated bus and clock: the host's [`CanBus`] and [`Clock`] over in-process
//! [`RotorNode`]s, with time an input the test owns.
//!
//! A [`Sim`] holds one simulated time line (a nanosecond count from 0), the nodes and the host's
//! receive queue. Its [`SimClock`] reads that count, and *sleeping* on it runs the nodes up to the
//! deadline; its [`SimBus`] is the host's end of the bus, whose `recv(timeout)` never sleeps
//! either: it steps the nodes from deadline to deadline ([`RotorNode::next_deadline`]) until a
//! frame reaches the host or the timeout has passed on the simulated clock. A frame the host sends
//! is handed to every node at the current simulated time, and what the nodes answer is queued for
//! the host at that same time (no wire time: a delay is the node's own, e.g.
//! [`crate::rotor::FaultInjection::tpdo_delay`]). So one thread runs the host and the drives,
//! every run is the same run, and an hour of bus traffic takes what its computation takes.
//!
//! Everything the rotor models comes with it: its real-world options, its own fault injection
//! (late TPDOs, heartbeat stop, EMCY faults, SYNC drops …). The wire adds its own, between the
//! host and the nodes: [`Sim::drop_where`] loses the frames a rule picks, in either direction
//! ([`first`] and [`during_syncs`] build the common rules: the first k answers of an SDO server,
//! a TPDO missing for N cycles), and [`Sim::rewrite_where`] changes frames on their way (a frame
//! forged from a real one: a TPDO1 whose statusword says Fault where the drive has none).
//!
//! Like the memory bus, a node does not receive its own frames nor those of the other nodes (no
//! rotor object consumes another drive's frames), the host's receive queue has a fixed capacity
//! (a frame that does not fit is lost and reported as an `rx_overflow` [`BusError`]), and
//! acceptance filters apply. After construction nothing here allocates (the frame log, when
//! turned on, grows only up to the capacity given). A rule must not call back into its [`Sim`]
//! (the simulation's lock is held while it runs). Not for production: the daemon's buses are
//! [`super::socketcan`] and, for benchmarks, [`super::memory`].

use std::collections::VecDeque;
use std::sync::{Arc, Mutex, MutexGuard};
use std::time::Duration;

use super::{BusError, BusEvent, BusIoError, CanBus, CanFrame, IdFilter};
use crate::canopen::cobid;
use crate::rotor::{RotorNode, RotorSettings, SettingsError};
use crate::rt::timing::Clock;

/// Events the host's receive queue holds by default.
pub const DEFAULT_CAPACITY: usize = 256;

/// Which way a frame travels.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Direction {
    /// From the host to the nodes.
    ToNodes,
    /// From a node to the host.
    ToHost,
}

/// What a wire rule sees beside the frame.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Wire {
    /// The simulated time, ns.
    pub now_ns: u64,
    /// Which way the frame travels.
    pub direction: Direction,
    /// SYNCs the host has sent so far (this one included when the frame is a SYNC).
    pub syncs: u64,
}

/// One frame on the wire, as the log keeps it.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Logged {
    /// When, ns of simulated time.
    pub at_ns: u64,
    /// Which way.
    pub direction: Direction,
    /// The frame.
    pub frame: CanFrame,
    /// A wire rule lost it.
    pub dropped: bool,
}

/// Counters of a simulation.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct SimStats {
    /// Frames the host sent.
    pub from_host: u64,
    /// Frames the nodes sent toward the host.
    pub from_nodes: u64,
    /// Frames lost by a wire rule, both directions.
    pub dropped: u64,
    /// Frames lost because the host's queue was full.
    pub overflowed: u64,
}

type Rule = Box<dyn FnMut(&CanFrame, &Wire) -> bool + Send>;
type Rewrite = Box<dyn FnMut(&mut CanFrame, &Wire) + Send>;

struct World {
    now_ns: u64,
    nodes: Vec<RotorNode>,
    inbox: VecDeque<CanFrame>,
    capacity: usize,
    overflowed: bool,
    error: Option<BusError>,
    filters: Option<Vec<IdFilter>>,
    rules: Vec<(Direction, Rule)>,
    rewrites: Vec<(Direction, Rewrite)>,
    syncs: u64,
    log: Option<(Vec<Logged>, usize)>,
    stats: SimStats,
}

fn at(ns: u64) -> Duration {
    Duration::from_nanos(ns)
}

fn ns(d: Duration) -> u64 {
    u64::try_from(d.as_nanos()).unwrap_or(u64::MAX)
}

impl World {
    /// Apply the rewrites, then the rules of `direction`; log (the frame as rewritten); true if
    /// the frame goes on.
    fn wire(&mut self, f: &mut CanFrame, direction: Direction) -> bool {
        let w = Wire {
            now_ns: self.now_ns,
            direction,
            syncs: self.syncs,
        };
        for (d, rewrite) in &mut self.rewrites {
            if *d == direction {
                rewrite(f, &w);
            }
        }
        let f = &*f;
        let mut dropped = false;
        for (d, rule) in &mut self.rules {
            if *d == direction && rule(f, &w) {
                dropped = true;
            }
        }
        if dropped {
            self.stats.dropped += 1;
        }
        if let Some((log, cap)) = &mut self.log {
            if log.len() < *cap {
                log.push(Logged {
                    at_ns: self.now_ns,
                    direction,
                    frame: *f,
                    dropped,
                });
            }
        }
        !dropped
    }

    fn deliver_to_host(&mut self, f: &CanFrame) {
        self.stats.from_nodes += 1;
        let mut f = *f;
        if !self.wire(&mut f, Direction::ToHost) {
            return;
        }
        if let Some(filters) = &self.filters {
            if !filters.iter().any(|x| x.matches(f.id)) {
                return;
            }
        }
        if self.inbox.len() >= self.capacity {
            self.overflowed = true;
            self.stats.overflowed += 1;
        } else {
            self.inbox.push_back(f);
        }
    }

    fn deliver_from_host(&mut self, f: &CanFrame) {
        self.stats.from_host += 1;
        if f.id == cobid::SYNC && f.len <= 1 {
            self.syncs += 1;
        }
        let mut f = *f;
        if !self.wire(&mut f, Direction::ToNodes) {
            return;
        }
        let now = at(self.now_ns);
        for i in 0..self.nodes.len() {
            let out = self.nodes[i].on_frame(&f, now);
            for g in &out {
                self.deliver_to_host(g);
            }
        }
    }

    /// Every node's timers at the current time.
    fn poll_nodes(&mut self) {
        let now = at(self.now_ns);
        for i in 0..self.nodes.len() {
            let out = self.nodes[i].poll(now);
            for g in &out {
                self.deliver_to_host(g);
            }
        }
    }

    /// The earliest node deadline after now (what is due now was just polled).
    fn next_event(&self) -> Option<u64> {
        self.nodes
            .iter()
            .filter_map(RotorNode::next_deadline)
            .map(ns)
            .filter(|&t| t > self.now_ns)
            .min()
    }

    fn pop(&mut self) -> Option<BusEvent> {
        if let Some(e) = self.error.take() {
            return Some(BusEvent::Error(e));
        }
        if std::mem::take(&mut self.overflowed) {
            return Some(BusEvent::Error(BusError {
                rx_overflow: true,
                ..BusError::default()
            }));
        }
        self.inbox.pop_front().map(BusEvent::Frame)
    }

    /// Run the nodes up to `end_ns` (no later), returning early with the first event for the host.
    fn run(&mut self, end_ns: u64, stop_at_event: bool) -> Option<BusEvent> {
        loop {
            self.poll_nodes();
            if stop_at_event {
                if let Some(ev) = self.pop() {
                    return Some(ev);
                }
            }
            if self.now_ns >= end_ns {
                return None;
            }
            self.now_ns = self.next_event().map_or(end_ns, |t| t.min(end_ns));
        }
    }
}

/// A simulation: one time line, the nodes, the host's queue (see the module docs). Cheap to
/// clone: the clones share it.
#[derive(Clone)]
pub struct Sim {
    world: Arc<Mutex<World>>,
}

impl std::fmt::Debug for Sim {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let w = self.lock();
        f.debug_struct("Sim")
            .field("now_ns", &w.now_ns)
            .field("nodes", &w.nodes.len())
            .field("queued", &w.inbox.len())
            .field("stats", &w.stats)
            .finish()
    }
}

impl Default for Sim {
    fn default() -> Self {
        Self::new()
    }
}

impl Sim {
    /// An empty simulation at time 0, the host's queue [`DEFAULT_CAPACITY`] events long.
    pub fn new() -> Self {
        Self::with_capacity(DEFAULT_CAPACITY)
    }

    /// An empty simulation at time 0 whose host queue holds `capacity` events (at least 1).
    pub fn with_capacity(capacity: usize) -> Self {
        let capacity = capacity.max(1);
        Self {
            world: Arc::new(Mutex::new(World {
                now_ns: 0,
                nodes: Vec::new(),
                inbox: VecDeque::with_capacity(capacity),
                capacity,
                overflowed: false,
                error: None,
                filters: None,
                rules: Vec::new(),
                rewrites: Vec::new(),
                syncs: 0,
                log: None,
                stats: SimStats::default(),
            })),
        }
    }

    fn lock(&self) -> MutexGuard<'_, World> {
        // A rule that panicked poisoned the lock; the world is still consistent (a frame at most
        // half delivered), and a test wants to see its own panic, not this one.
        self.world.lock().unwrap_or_else(|p| p.into_inner())
    }

    /// Add a node (it boots at the next step of the simulation); its index.
    pub fn add_node(&self, node: RotorNode) -> usize {
        let mut w = self.lock();
        w.nodes.push(node);
        w.nodes.len() - 1
    }

    /// Add a virtual rotor with `settings`; its index.
    pub fn add_rotor(&self, settings: RotorSettings) -> Result<usize, SettingsError> {
        Ok(self.add_node(RotorNode::new(settings)?))
    }

    /// The simulated clock.
    pub fn clock(&self) -> SimClock {
        SimClock { sim: self.clone() }
    }

    /// The host's end of the bus (one per simulation is meant; clones share its queue).
    pub fn bus(&self) -> SimBus {
        SimBus { sim: self.clone() }
    }

    /// The simulated time, ns since its origin.
    pub fn now_ns(&self) -> u64 {
        self.lock().now_ns
    }

    /// Run the nodes up to `t_ns` (what they send queues for the host): what sleeping on the
    /// [`SimClock`] does. A time already passed does nothing.
    pub fn run_until_ns(&self, t_ns: u64) {
        self.lock().run(t_ns, false);
    }

    /// Run the nodes for `d` more of simulated time (a cycle that computes that long, a stall).
    pub fn advance(&self, d: Duration) {
        let mut w = self.lock();
        let end = w.now_ns.saturating_add(ns(d));
        w.run(end, false);
    }

    /// Look at node `i`.
    ///
    /// # Panics
    /// If there is no node `i`.
    pub fn node<R>(&self, i: usize, f: impl FnOnce(&RotorNode) -> R) -> R {
        f(&self.lock().nodes[i])
    }

    /// How many nodes.
    pub fn nodes(&self) -> usize {
        self.lock().nodes.len()
    }

    /// Lose every frame travelling `direction` for which `rule` says true (several rules: a frame
    /// any of them picks is lost). Every frame of that direction is shown to every rule, in the
    /// order they were added.
    pub fn drop_where(
        &self,
        direction: Direction,
        rule: impl FnMut(&CanFrame, &Wire) -> bool + Send + 'static,
    ) {
        self.lock().rules.push((direction, Box::new(rule)));
    }

    /// Change the frames travelling `direction` as `rewrite` says, before the rules of
    /// [`drop_where`](Self::drop_where) see them (several rewrites: in the order they were added).
    /// The log shows a frame as rewritten; a node or the host sees only that.
    pub fn rewrite_where(
        &self,
        direction: Direction,
        rewrite: impl FnMut(&mut CanFrame, &Wire) + Send + 'static,
    ) {
        self.lock().rewrites.push((direction, Box::new(rewrite)));
    }

    /// Deliver a bus error event to the host (bus-off, error passive …).
    pub fn inject_error(&self, error: BusError) {
        self.lock().error = Some(error);
    }

    /// Keep a log of the frames on the wire from now on, at most `capacity` entries.
    pub fn log_frames(&self, capacity: usize) {
        self.lock().log = Some((Vec::with_capacity(capacity), capacity));
    }

    /// The log so far (empty unless [`log_frames`](Self::log_frames) was called).
    pub fn logged(&self) -> Vec<Logged> {
        self.lock()
            .log
            .as_ref()
            .map_or_else(Vec::new, |(l, _)| l.clone())
    }

    /// Counters.
    pub fn stats(&self) -> SimStats {
        self.lock().stats
    }

    /// SYNCs the host has sent so far.
    pub fn syncs(&self) -> u64 {
        self.lock().syncs
    }
}

/// A rule for [`Sim::drop_where`]: the first `count` frames with identifier `id`.
pub fn first(id: u16, count: u64) -> impl FnMut(&CanFrame, &Wire) -> bool + Send + 'static {
    let mut seen = 0u64;
    move |f, _| {
        if f.id != id {
            return false;
        }
        seen += 1;
        seen <= count
    }
}

/// A rule for [`Sim::drop_where`]: every frame with identifier `id` sent while the host's SYNC
/// count is in `syncs` (SYNC n and what follows it until SYNC n + 1 belong to count n): the
/// answers to those SYNCs, e.g. a TPDO missing for `syncs.len()` cycles.
pub fn during_syncs(
    id: u16,
    syncs: std::ops::Range<u64>,
) -> impl FnMut(&CanFrame, &Wire) -> bool + Send + 'static {
    move |f, w| f.id == id && syncs.contains(&w.syncs)
}

/// The simulation's clock: reads its time; sleeping runs the nodes to the deadline.
#[derive(Clone, Debug)]
pub struct SimClock {
    sim: Sim,
}

impl SimClock {
    /// The simulated time as the bring-up and the drives read it (since the origin).
    pub fn now(&self) -> Duration {
        at(self.sim.now_ns())
    }

    /// The simulation.
    pub fn sim(&self) -> &Sim {
        &self.sim
    }
}

impl Clock for SimClock {
    fn now_ns(&self) -> u64 {
        self.sim.now_ns()
    }

    fn sleep_until_ns(&self, deadline_ns: u64) -> Result<(), i32> {
        self.sim.run_until_ns(deadline_ns);
        Ok(())
    }
}

/// The host's end of a simulated bus (see the module docs).
#[derive(Clone, Debug)]
pub struct SimBus {
    sim: Sim,
}

impl SimBus {
    /// The simulation.
    pub fn sim(&self) -> &Sim {
        &self.sim
    }
}

impl CanBus for SimBus {
    fn send(&mut self, frame: &CanFrame) -> Result<(), BusIoError> {
        if frame.id > 0x7FF || frame.len > 8 {
            return Err(BusIoError::Rejected(
                "identifier above 0x7FF or more than 8 bytes",
            ));
        }
        self.sim.lock().deliver_from_host(frame);
        Ok(())
    }

    fn recv(&mut self, timeout: Duration) -> Result<Option<BusEvent>, BusIoError> {
        let mut w = self.sim.lock();
        let end = w.now_ns.saturating_add(ns(timeout));
        Ok(w.run(end, true))
    }

    fn set_filters(&mut self, filters: &[IdFilter]) -> Result<(), BusIoError> {
        let mut w = self.sim.lock();
        let v = w.filters.get_or_insert_with(Vec::new);
        v.clear();
        v.extend_from_slice(filters);
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::canopen::{heartbeat, NmtState, NodeId};
    use crate::rotor::Timing;

    fn rotor() -> RotorSettings {
        RotorSettings::paper(NodeId::new(1).unwrap(), Timing::RealTime)
    }

    /// The rotor boots at the first step and then beats every 100 ms (its default 0x1017) on the
    /// simulated clock: the boot-up and its first beat at 0 (the producer starts at once), then
    /// beats at exactly 100, 200, 300, 400 ms, however long the host waits in one call.
    #[test]
    fn heartbeats_come_at_their_exact_simulated_times() {
        let sim = Sim::new();
        sim.add_rotor(rotor()).unwrap();
        let mut bus = sim.bus();
        let mut seen = Vec::new();
        while sim.now_ns() < 350_000_000 {
            if let Some(BusEvent::Frame(f)) = bus.recv(Duration::from_secs(1)).unwrap() {
                let (_, s) = heartbeat::decode(&f).unwrap();
                seen.push((sim.now_ns(), s));
            }
        }
        assert_eq!(
            seen,
            [
                (0, NmtState::Initialising),
                (0, NmtState::PreOperational),
                (100_000_000, NmtState::PreOperational),
                (200_000_000, NmtState::PreOperational),
                (300_000_000, NmtState::PreOperational),
                (400_000_000, NmtState::PreOperational),
            ]
        );
    }

    /// A receive that times out leaves the clock at exactly its end; sleeping queues what the
    /// nodes sent meanwhile, in order.
    #[test]
    fn a_timeout_ends_on_the_clock_and_sleeping_queues_frames() {
        let sim = Sim::new();
        sim.add_rotor(rotor()).unwrap();
        let mut bus = sim.bus();
        let clock = sim.clock();
        clock.sleep_until_ns(250_000_000).unwrap();
        assert_eq!(clock.now_ns(), 250_000_000);
        let mut n = 0;
        while let Some(BusEvent::Frame(_)) = bus.recv(Duration::ZERO).unwrap() {
            n += 1;
        }
        assert_eq!(n, 4, "boot-up, beats at 0, 100 and 200 ms");
        assert_eq!(bus.recv(Duration::from_millis(30)).unwrap(), None);
        assert_eq!(clock.now_ns(), 280_000_000);
    }

    /// An SDO upload is answered at the time it is asked; a rule loses the first answer.
    #[test]
    fn sdo_answers_and_a_lost_first_answer() {
        let sim = Sim::new();
        sim.add_rotor(rotor()).unwrap();
        sim.drop_where(Direction::ToHost, first(0x581, 1));
        let mut bus = sim.bus();
        bus.set_filters(&[IdFilter::exact(0x581)]).unwrap();
        sim.advance(Duration::from_millis(5));
        let ask = CanFrame::new(0x601, &[0x40, 0x00, 0x10, 0, 0, 0, 0, 0]).unwrap();
        bus.send(&ask).unwrap();
        assert_eq!(bus.recv(Duration::from_millis(200)).unwrap(), None);
        assert_eq!(sim.now_ns(), 205_000_000);
        bus.send(&ask).unwrap();
        match bus.recv(Duration::from_millis(200)).unwrap() {
            Some(BusEvent::Frame(f)) => assert_eq!((f.id, f.data[0] & 0xE0), (0x581, 0x40)),
            other => panic!("{other:?}"),
        }
        assert_eq!(sim.now_ns(), 205_000_000, "answered at once");
        assert_eq!(sim.stats().dropped, 1);
    }

    /// A full host queue loses frames and says so once.
    #[test]
    fn overflow_is_reported() {
        let sim = Sim::with_capacity(2);
        sim.add_rotor(rotor()).unwrap();
        let mut bus = sim.bus();
        sim.advance(Duration::from_millis(450));
        // Boot-up, beats at 0, 100, 200, 300, 400 ms: six frames, two kept.
        assert_eq!(sim.stats().overflowed, 4);
        match bus.recv(Duration::ZERO).unwrap() {
            Some(BusEvent::Error(e)) => assert!(e.rx_overflow),
            other => panic!("{other:?}"),
        }
        assert!(matches!(
            bus.recv(Duration::ZERO).unwrap(),
            Some(BusEvent::Frame(_))
        ));
    }

    /// A rewrite changes what the host receives and the log shows the rewritten frame: the
    /// heartbeats' NMT state byte forced to Operational (0x05) from 150 ms on, the earlier ones
    /// as the rotor sent them (Pre-operational, 0x7F).
    #[test]
    fn a_rewrite_changes_the_frame_the_host_receives_and_the_log() {
        let sim = Sim::new();
        sim.add_rotor(rotor()).unwrap();
        sim.log_frames(16);
        sim.rewrite_where(Direction::ToHost, |f, w| {
            if f.id == 0x701 && w.now_ns >= 150_000_000 {
                f.data[0] = 0x05;
            }
        });
        let mut bus = sim.bus();
        let mut seen = Vec::new();
        while sim.now_ns() < 250_000_000 {
            if let Some(BusEvent::Frame(f)) = bus.recv(Duration::from_secs(1)).unwrap() {
                seen.push((sim.now_ns(), f.data[0]));
            }
        }
        let want = [
            (0, 0x00),
            (0, 0x7F),
            (100_000_000, 0x7F),
            (200_000_000, 0x05),
            (300_000_000, 0x05),
        ];
        assert_eq!(seen, want);
        let logged: Vec<(u64, u8)> = sim
            .logged()
            .iter()
            .map(|l| (l.at_ns, l.frame.data[0]))
            .collect();
        assert_eq!(logged, want);
    }
}
