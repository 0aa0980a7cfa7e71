//! The virtual rotor: a CiA 402 servo drive in cyclic synchronous torque mode whose motor is the
//! exact physics of [`crate::plant`] — the stand-in for the paper's Kollmorgen AKD.
//!
//! [`RotorNode`] is sans-I/O, like [`crate::canopen`]: received frames and the current time go
//! in ([`RotorNode::on_frame`], [`RotorNode::poll`]), frames to send come out in a fixed
//! [`Outbox`]. `now` is a [`Duration`] since the runner's origin (its start); the
//! fault-injection triggers of [`FaultInjection`] are on that clock ([`Trigger::At`]) or at a
//! count of the SYNCs the node received ([`Trigger::Sync`]: the host's cycles, the same however
//! long a loaded machine took to bring the axis up). The node never reads a clock,
//! does I/O, sleeps, logs or allocates after construction. [`run`] holds the event loop over a
//! [`crate::bus::CanBus`] for one node or several on one bus ([`run::run_loop`],
//! [`run::run_nodes`]) and thread helpers ([`run::spawn_on_bus`], [`run::spawn_many_on_bus`])
//! for tests and benchmarks; the `virtual-rotor` binary (`sim/`) runs the same loop on SocketCAN.
//!
//! Behaviour:
//! - Boot: the first [`poll`](RotorNode::poll) sends the boot-up message; NMT follows CiA 301
//!   (reset communication restores 0x1000–0x1FFF, reset node also the application; both boot
//!   again). Leaving Operational while the drive is switched on disables it (Disable voltage),
//!   so the rotor never runs on without PDOs.
//! - The object dictionary is the one of `sim/virtual-rotor.eds` / `sim/virtual-rotor-od.md`
//!   ([`od`]).
//! - Heartbeat produced per 0x1017; the host's heartbeat consumed per 0x1016 sub 1 (armed by
//!   the first heartbeat received). A timeout sends EMCY 0x8130 (manufacturer byte 0 = 1) and
//!   faults the drive. An RPDO event timer (sub 5) is a deadline: once an RPDO came, the next
//!   must follow within it, else EMCY 0x8250. Communication faults also move NMT to
//!   Pre-operational (CiA 301's default error behaviour).
//! - RPDOs of type 254/255 are written on receipt, of types 0..=240 at the next SYNC.
//! - SYNC: the rotor is sampled and each enabled synchronous TPDO is sent in Operational
//!   (type 1..=240 on every n-th SYNC, type 0 when its data changed). Event-driven TPDOs (254,
//!   255) go out on their event timer (sub 5) if it is set.
//! - Torque: 0x6071 (per mille of 0x6076) limited to ±0x6072 acts only in Operation enabled
//!   (statusword bit 11 while limiting; bit 12, target torque used, set in cyclic synchronous
//!   torque while Operation enabled); it takes effect on receipt or at the next SYNC
//!   ([`TorqueApply`], from `[drive].torque_apply`), and never before its RPDO is written.
//! - Physics: `J θ'' + B θ' + c·sign θ' = M` with stiction at rest while |M| ≤ c
//!   ([`friction`]; c = 0 by default, set by `[rotor].coulomb`), J and B from `[plant]` unless
//!   `[rotor]` overrides them (so the rotor can differ from the model the daemon is given).
//!   `[rotor]` may add a breakaway torque, a current loop, a compliant load, encoder lines and
//!   noise ([`crate::plant::real_world`]: the encoder reads the motor) and a transport delay of
//!   the command ([`actuator`]); in real time `[rt].slowdown` runs the physics slower than the
//!   clock.
//!   [`Timing::RealTime`]: the state is integrated exactly (ZOH, stick/slip events within the
//!   interval) from event to event with the torque in force, so a torque change at any instant
//!   is honoured. Physics,
//!   [`Timing::Lockstep`]: only SYNCs move time, each by exactly one nominal period: at SYNC k
//!   the rotor first advances `period` under the torque in force, then is sampled; the first
//!   SYNC after entering Operation enabled restarts the rotor at rest at θ = 0 without
//!   advancing. Runs are then deterministic whatever the bus timing.
//! - Loss of SYNC: once a SYNC has been seen in Operation enabled, no SYNC for longer than
//!   [`RotorSettings::sync_timeout`] (wall time, both timings) sends EMCY 0x8130 (manufacturer
//!   byte 0 = 2) and faults the drive. The default ([`default_sync_timeout`]) is 3 nominal
//!   periods in real time and max(3 periods, 500 ms) in lockstep, where a host may step slower
//!   than real time (a loaded machine, a VM).
//! - Faults set 0x1001 and 0x603F, put the drive through Fault reaction active to Fault at once
//!   (torque off); a fault reset sends the EMCY "error reset" (0x0000).
//! - Short RPDOs are dropped with EMCY 0x8210 (PDO not processed due to length error).
//! - Homing (0x6060 = 6): methods 35 and 37 (0x6098) on the rising edge of controlword bit 4 in
//!   Operation enabled make the current position read 0x607C; no torque in mode 6; statusword
//!   bits 13, 12, 10 as CiA 402's homing table (`sim/virtual-rotor-od.md`). The procedure ends
//!   at once unless [`FaultInjection::homing`] makes it late or endless (in progress, `0 0 0`).

pub mod actuator;
pub use crate::plant::friction;
pub mod od;
pub mod run;

use std::time::Duration;

use crate::canopen::cia402::Cia402State;
use crate::canopen::cia402::{
    ModeOfOperation, SW_HOMING_ERROR, SW_INTERNAL_LIMIT, SW_TARGET_REACHED, SW_TARGET_USED,
};
use crate::canopen::commissioning::POLARITY_POSITION;
use crate::canopen::emcy::{self, Emcy};
use crate::canopen::heartbeat::{self, HeartbeatConsumer, HeartbeatEvent, HeartbeatProducer};
use crate::canopen::pdo::TransmissionType;
use crate::canopen::pdo::MAX_ENTRIES;
pub use crate::canopen::position_units::Ratio;
use crate::canopen::{CanFrame, NmtCommand, NmtSlave, NmtState, NmtTransition, NodeId};
use crate::canopen::{ObjectDictionary, SdoServer};
use crate::config::{Config, ConfigError, TorqueApply};
use crate::plant::real_world::{AxisModel, AxisState, Noise, RealWorld, RealWorldError};
use crate::plant::{Plant, PlantState};
use crate::units::per_mille_to_torque;

pub use od::RotorOd;
pub use run::{
    check_nodes, run_loop, run_nodes, spawn_many_on_bus, spawn_on_bus, RotorHandle, RotorsHandle,
    RunError,
};

/// EMCY error code for a short RPDO (CiA 301: PDO not processed due to length error).
pub const CODE_PDO_LENGTH: u16 = 0x8210;
/// EMCY error code for a missed RPDO deadline (CiA 301: RPDO timeout).
pub const CODE_RPDO_TIMEOUT: u16 = 0x8250;
/// Manufacturer byte 0 of EMCY 0x8130 when the host's heartbeat timed out.
pub const HEARTBEAT_LOSS: u8 = 1;
/// Manufacturer byte 0 of EMCY 0x8130 when SYNC was lost.
pub const SYNC_LOSS: u8 = 2;
/// EMCY error code for a parameter the drive cannot run with (CiA 301 0x63xx data set, 0x6320
/// parameter error): sent with [`INTERPOLATION_MISMATCH`] when 0x60C2 disagrees with the period.
pub const CODE_PARAMETER: u16 = 0x6320;
/// Manufacturer byte 0 of EMCY 0x6320 when 0x60C2 differs from the SYNC period by more than 1 %.
pub const INTERPOLATION_MISMATCH: u8 = 3;
/// Capacity of an [`Outbox`].
pub const OUTBOX_CAP: usize = 16;
/// Most TPDO frames held back by [`FaultInjection::tpdo_delay`] at once (more are dropped and
/// counted in [`RotorStats::delay_overflow`]).
pub const DELAY_CAP: usize = 64;

/// How time moves the physics.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Timing {
    /// By the `now` passed in: exact integration between events.
    RealTime,
    /// By SYNCs only, one nominal period each: deterministic runs.
    Lockstep,
}

/// Faults to inject (all off by default).
#[derive(Debug, Clone, PartialEq, Default)]
pub struct FaultInjection {
    /// Share of received frames dropped, 0..=1 (seeded by `seed`).
    pub drop_rate: f64,
    /// Share of received SYNCs dropped, 0..=1 (seeded by `seed`): the exchanges of those cycles
    /// are lost (no TPDO answers them) while the bring-up, heartbeats and RPDOs go through.
    pub sync_drop_rate: f64,
    /// Seed of the random generator (drops and encoder noise).
    pub seed: u64,
    /// Delay of every TPDO after its SYNC.
    pub tpdo_delay: Duration,
    /// Stop producing heartbeats from this trigger on (a heartbeat due at the trigger's instant
    /// or later is not sent).
    pub stop_heartbeat_at: Option<Trigger>,
    /// Raise a drive fault (EMCY 0x2310, over-current) at this trigger.
    pub fault_at: Option<Trigger>,
    /// Uniform noise of ±this many counts on the reported position.
    pub encoder_noise: u32,
    /// From this trigger on, ignore the target torque: apply none and clear statusword bit 12
    /// (target used) in cyclic synchronous torque, as a drive whose torque input is taken
    /// elsewhere does.
    pub ignore_target_at: Option<Trigger>,
    /// How long a homing start (methods 35 and 37) takes to complete: at once by default, as
    /// homing on the current position does on a drive; a later or no completion stands for a
    /// drive whose homing stalls (statusword bits 13, 12, 10 read `0 0 0`, in progress, until
    /// then).
    pub homing: HomingCompletion,
    /// A limit inside the drive below 0x6072, per mille of the rated torque (as a current limit
    /// such as the AKD's 0x6073 is): the applied torque is clamped to it, and statusword bit 11
    /// is set while |0x6071| exceeds it. `None`: 0x6072 alone limits.
    pub internal_limit: Option<u16>,
}

/// When an injected fault begins ([`FaultInjection`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Trigger {
    /// At this time on the node's clock (`now`, since its runner started): the first
    /// [`RotorNode::poll`] at or after it.
    At(Duration),
    /// At the N-th SYNC the node is handed (N ≥ 1), counted from its start whatever its NMT
    /// state, NMT resets included, and before the injected drops ([`FaultInjection::drop_rate`],
    /// [`FaultInjection::sync_drop_rate`]): a count of the host's cycles, which the host (or the
    /// test) owns, not of the time a loaded machine takes to bring the axis up. The fault is
    /// raised as that SYNC is handled: after the physics step it ends (lockstep), before the
    /// sample and the TPDOs it answers, so those already report it.
    Sync(u64),
}

impl From<Duration> for Trigger {
    fn from(t: Duration) -> Self {
        Trigger::At(t)
    }
}

impl std::fmt::Display for Trigger {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Trigger::At(t) => write!(f, "{} s after the start", t.as_secs_f64()),
            Trigger::Sync(n) => write!(f, "SYNC {n}"),
        }
    }
}

impl Trigger {
    /// The time, for a time trigger.
    fn time(self) -> Option<Duration> {
        match self {
            Trigger::At(t) => Some(t),
            Trigger::Sync(_) => None,
        }
    }
}

/// When a homing start completes ([`FaultInjection::homing`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum HomingCompletion {
    /// As it starts (the default: homing on the current position does not move the axis).
    #[default]
    AtOnce,
    /// This long after the start (the controlword's bit 4 rising edge).
    After(Duration),
    /// Never: the procedure stays in progress until the mode is left.
    Never,
}

/// Everything a [`RotorNode`] needs.
#[derive(Debug, Clone, PartialEq)]
pub struct RotorSettings {
    /// Node ID of the drive.
    pub node: NodeId,
    /// J and B.
    pub plant: Plant,
    /// What a real axis adds to J and B (all off by default): friction with breakaway, current
    /// loop, compliant load, transport delay, encoder resolution and noise
    /// ([`crate::plant::real_world`]).
    pub real_world: RealWorld,
    /// Rated torque, N·m (0x6076 = this in mN·m; 0x6071 is per mille of it).
    pub rated_torque: f64,
    /// Encoder counts per motor revolution (0x608F sub 1).
    pub counts_per_rev: u32,
    /// 0x6091 gear ratio, motor revolutions per load revolution (default 1/1). The physics are
    /// the load's; 0x6064 counts `counts_per_rev × gear` per load revolution without a feed.
    pub gear: Ratio,
    /// 0x6092 feed constant (`None`: the object does not exist, the default): with it, 0x6064
    /// counts `feed` per load revolution (CiA 402: position units = increments / position factor).
    pub feed: Option<Ratio>,
    /// When a received target torque takes effect.
    pub torque_apply: TorqueApply,
    /// Real time or lockstep.
    pub timing: Timing,
    /// Nominal SYNC period (the lockstep step; the base of the SYNC watchdog).
    pub period: Duration,
    /// Real time: the physics run this many times slower than the clock (`[rt].slowdown`, for a
    /// daemon whose loop is slowed down as much on a machine too slow for the period; 1 by
    /// default, ≥ 1). The SYNC watchdog's default and the transport delay scale with it.
    pub slowdown: u32,
    /// SYNC-loss timeout (`None`: no SYNC watchdog).
    pub sync_timeout: Option<Duration>,
    /// Initial 0x1017, ms (0 = no heartbeat).
    pub heartbeat_ms: u16,
    /// Initial heartbeat consumer 0x1016 sub 1: (host node, timeout ms); `None` = disabled.
    pub consumer: Option<(NodeId, u16)>,
    /// Fault injection.
    pub faults: FaultInjection,
}

/// The default SYNC-loss timeout for `timing` and `period` (see the module docs).
pub fn default_sync_timeout(timing: Timing, period: Duration) -> Duration {
    let three = period.saturating_mul(3);
    match timing {
        Timing::RealTime => three,
        Timing::Lockstep => three.max(Duration::from_millis(500)),
    }
}

/// Settings that cannot work.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum SettingsError {
    /// J ≤ 0, B < 0 or not finite.
    #[error("plant: inertia must be > 0 and damping ≥ 0 (finite), got J = {0}, B = {1}")]
    Plant(f64, f64),
    /// Real-world options that cannot work.
    #[error("real-world options: {0}")]
    RealWorld(#[from] RealWorldError),
    /// Rated torque ≤ 0 or not finite.
    #[error("rated torque must be a finite value > 0 N·m, got {0}")]
    RatedTorque(f64),
    /// counts_per_rev = 0.
    #[error("counts per revolution must be > 0")]
    CountsPerRev,
    /// A gear ratio or feed constant with a zero term.
    #[error("gear ratio and feed constant need non-zero terms, got gear {0}, feed {1}")]
    Factor(Ratio, Ratio),
    /// Zero period.
    #[error("the nominal SYNC period must be > 0")]
    Period,
    /// A slowdown of 0.
    #[error("the slowdown must be ≥ 1")]
    Slowdown,
    /// A fault injected at SYNC 0 (the count starts at 1, the first SYNC).
    #[error("a fault injected at a SYNC count needs a count ≥ 1 (1 is the first SYNC received)")]
    SyncCount,
    /// Drop rate outside 0..=1.
    #[error("drop rate must be within 0..=1, got {0}")]
    DropRate(f64),
}

impl RotorSettings {
    /// The paper's rotor (J = 1.04e-3 kg·m², B = 1.45e-3 N·m·s/rad), rated torque 3.4 N·m,
    /// 2²⁰ counts/rev, on-receipt torque, period 6 ms, heartbeat 100 ms, no consumer, no
    /// faults.
    pub fn paper(node: NodeId, timing: Timing) -> Self {
        let period = Duration::from_millis(6);
        Self {
            node,
            plant: Plant {
                inertia: 1.04e-3,
                damping: 1.45e-3,
            },
            real_world: RealWorld::default(),
            rated_torque: 3.4,
            counts_per_rev: 1 << 20,
            gear: Ratio::new(1, 1),
            feed: None,
            torque_apply: TorqueApply::OnReceipt,
            timing,
            period,
            slowdown: 1,
            sync_timeout: Some(default_sync_timeout(timing, period)),
            heartbeat_ms: 100,
            consumer: None,
            faults: FaultInjection::default(),
        }
    }

    /// From a validated configuration: `[plant]` with the overrides of `[rotor]` (its own
    /// inertia, damping and real-world options), `[drive]`, and `[controller].period` as the
    /// nominal period; heartbeat 100 ms, no consumer, no faults. Refuses a configuration without
    /// `[plant]`: the rotor's physics are the plant unless `[rotor]` gives both J and B.
    pub fn from_config(cfg: &Config, node: NodeId, timing: Timing) -> Result<Self, ConfigError> {
        let period = Duration::from_secs_f64(cfg.controller.period.max(1e-6));
        Ok(Self {
            node,
            plant: cfg.rotor_plant("the virtual rotor")?,
            real_world: cfg.rotor.real_world,
            rated_torque: cfg.drive.rated_torque,
            counts_per_rev: cfg.drive.counts_per_rev,
            gear: Ratio::new(1, 1),
            feed: None,
            torque_apply: cfg.drive.torque_apply,
            timing,
            period,
            slowdown: cfg.rt.slowdown,
            sync_timeout: Some(default_sync_timeout(
                timing,
                period * cfg.rt.slowdown.max(1),
            )),
            heartbeat_ms: 100,
            consumer: None,
            faults: FaultInjection::default(),
        })
    }

    /// Check the settings.
    pub fn validate(&self) -> Result<(), SettingsError> {
        let (j, b) = (self.plant.inertia, self.plant.damping);
        if !(j.is_finite() && b.is_finite() && j > 0.0 && b >= 0.0) {
            return Err(SettingsError::Plant(j, b));
        }
        if self.period.is_zero() {
            return Err(SettingsError::Period);
        }
        if self.slowdown == 0 {
            return Err(SettingsError::Slowdown);
        }
        self.real_world
            .validate(&self.plant, self.period.as_secs_f64())?;
        if !(self.rated_torque.is_finite() && self.rated_torque > 0.0) {
            return Err(SettingsError::RatedTorque(self.rated_torque));
        }
        if self.counts_per_rev == 0 {
            return Err(SettingsError::CountsPerRev);
        }
        let feed = self.feed.unwrap_or(Ratio::new(1, 1));
        if [self.gear.num, self.gear.den, feed.num, feed.den].contains(&0) {
            return Err(SettingsError::Factor(self.gear, feed));
        }
        if self.period.is_zero() {
            return Err(SettingsError::Period);
        }
        let f = &self.faults;
        for t in [f.stop_heartbeat_at, f.fault_at, f.ignore_target_at] {
            if t == Some(Trigger::Sync(0)) {
                return Err(SettingsError::SyncCount);
            }
        }
        for p in [self.faults.drop_rate, self.faults.sync_drop_rate] {
            if !(0.0..=1.0).contains(&p) {
                return Err(SettingsError::DropRate(p));
            }
        }
        Ok(())
    }

    /// 0x6064 counts per load revolution: the feed constant if there is one, else the encoder
    /// increments times the gear ratio.
    pub fn counts_per_load_rev(&self) -> f64 {
        self.feed.map_or(
            f64::from(self.counts_per_rev) * self.gear.value(),
            Ratio::value,
        )
    }

    /// The 0x1016 sub 1 value of [`consumer`](Self::consumer).
    pub fn consumer_1016(&self) -> u32 {
        self.consumer
            .map_or(0, |(n, ms)| (u32::from(n.get()) << 16) | u32::from(ms))
    }
}

/// Frames to send, in order; a fixed buffer (no allocation).
#[derive(Debug, Clone, Copy)]
pub struct Outbox {
    frames: [CanFrame; OUTBOX_CAP],
    len: usize,
}

impl Default for Outbox {
    fn default() -> Self {
        Self {
            frames: [CanFrame::default(); OUTBOX_CAP],
            len: 0,
        }
    }
}

impl Outbox {
    /// The frames.
    pub fn as_slice(&self) -> &[CanFrame] {
        &self.frames[..self.len]
    }

    /// Number of frames.
    pub fn len(&self) -> usize {
        self.len
    }

    /// No frames?
    pub fn is_empty(&self) -> bool {
        self.len == 0
    }

    /// Iterate over the frames.
    pub fn iter(&self) -> std::slice::Iter<'_, CanFrame> {
        self.as_slice().iter()
    }

    fn room(&self) -> bool {
        self.len < OUTBOX_CAP
    }

    fn push(&mut self, f: CanFrame) -> bool {
        if self.room() {
            self.frames[self.len] = f;
            self.len += 1;
            true
        } else {
            false
        }
    }
}

impl<'a> IntoIterator for &'a Outbox {
    type Item = &'a CanFrame;
    type IntoIter = std::slice::Iter<'a, CanFrame>;
    fn into_iter(self) -> Self::IntoIter {
        self.iter()
    }
}

/// Counters of what the node did.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct RotorStats {
    /// Frames received (before drops).
    pub received: u64,
    /// Frames dropped by [`FaultInjection::drop_rate`].
    pub dropped: u64,
    /// SYNCs processed.
    pub syncs: u64,
    /// TPDOs produced.
    pub tpdos: u64,
    /// EMCYs produced.
    pub emcys: u64,
    /// TPDOs lost because the delay queue was full.
    pub delay_overflow: u64,
    /// Frames lost because an [`Outbox`] was full.
    pub outbox_overflow: u64,
}

/// SplitMix64: a small, good, seedable generator (drops and noise must be reproducible).
#[derive(Debug, Clone)]
struct Rng(u64);

impl Rng {
    fn next_u64(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }

    /// Uniform in [0, 1).
    fn unit(&mut self) -> f64 {
        (self.next_u64() >> 11) as f64 / (1u64 << 53) as f64
    }

    /// Uniform integer in −n..=n.
    fn symmetric(&mut self, n: u32) -> i64 {
        if n == 0 {
            return 0;
        }
        let span = 2 * u64::from(n) + 1;
        (self.next_u64() % span) as i64 - i64::from(n)
    }
}

/// A FIFO of frames due at given times (delays are constant, so due times are in order).
#[derive(Debug, Clone)]
struct DelayQueue {
    items: [(Duration, CanFrame); DELAY_CAP],
    head: usize,
    len: usize,
}

impl DelayQueue {
    fn new() -> Self {
        Self {
            items: [(Duration::ZERO, CanFrame::default()); DELAY_CAP],
            head: 0,
            len: 0,
        }
    }

    fn push(&mut self, due: Duration, f: CanFrame) -> bool {
        if self.len == DELAY_CAP {
            return false;
        }
        self.items[(self.head + self.len) % DELAY_CAP] = (due, f);
        self.len += 1;
        true
    }

    fn front_due(&self) -> Option<Duration> {
        (self.len > 0).then(|| self.items[self.head].0)
    }

    fn pop(&mut self) -> Option<CanFrame> {
        if self.len == 0 {
            return None;
        }
        let f = self.items[self.head].1;
        self.head = (self.head + 1) % DELAY_CAP;
        self.len -= 1;
        Some(f)
    }

    fn clear(&mut self) {
        self.len = 0;
    }
}

/// The virtual rotor node (see the module docs).
#[derive(Debug, Clone)]
pub struct RotorNode {
    s: RotorSettings,
    od: RotorOd,
    nmt: NmtSlave,
    sdo: SdoServer,
    sync_count: u32,
    held_rpdo: [Option<CanFrame>; 2],
    rpdo_deadline: [Option<Duration>; 2],
    hb: HeartbeatProducer,
    hb_due: Option<Duration>,
    consumer: HeartbeatConsumer,
    host_seen: Option<Duration>,
    physics: AxisModel,
    state: AxisState,
    /// The command at the current loop's input (after the transport delay).
    in_force: f64,
    actuator: actuator::DelayLine,
    noise: Noise,
    t_phys: Option<Duration>,
    latched: i16,
    fresh: bool,
    last_sync: Option<Duration>,
    fault_done: bool,
    /// `ignore_target_at` has come: no torque, bit 12 clear.
    ignoring: bool,
    /// `stop_heartbeat_at` has come: no heartbeat from now on.
    hb_stopped: bool,
    /// SYNCs handed to the node since it started (the count of [`Trigger::Sync`]).
    syncs_seen: u64,
    rng: Rng,
    delayed: DelayQueue,
    event_due: [Option<Duration>; 2],
    last_tpdo: [Option<CanFrame>; 2],
    prev_drive: Cia402State,
    /// Counts added to the encoder's for 0x6064, fixed by homing (0 until then).
    home_shift: i64,
    /// The result of the last homing start, while the mode display is 6.
    homing: Homing,
    stats: RotorStats,
}

/// Where the homing procedure stands (mode 6): statusword bits 13, 12, 10.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Homing {
    /// Not started, or the mode was left: `0 0 1`.
    NotStarted,
    /// Started, to complete at this time (`None`: never): `0 0 0`.
    InProgress(Option<Duration>),
    /// Completed: `0 1 1`.
    Attained,
    /// Failed with the axis at rest: `1 0 1`.
    Failed,
}

impl RotorNode {
    /// A node in Initialisation; the first [`poll`](Self::poll) boots it.
    pub fn new(settings: RotorSettings) -> Result<Self, SettingsError> {
        settings.validate()?;
        let s = settings;
        let od = RotorOd::new(&s);
        let prev_drive = od.device().state();
        Ok(Self {
            nmt: NmtSlave::new(s.node),
            sdo: SdoServer::new(s.node),
            sync_count: 0,
            held_rpdo: [None; 2],
            rpdo_deadline: [None; 2],
            hb: HeartbeatProducer::new(s.node, s.heartbeat_ms),
            hb_due: None,
            consumer: HeartbeatConsumer::from_1016(s.consumer_1016()),
            host_seen: None,
            physics: AxisModel::new(s.plant, s.real_world, s.period.as_secs_f64()),
            state: AxisState::default(),
            in_force: 0.0,
            actuator: actuator::DelayLine::default(),
            noise: Noise::new(s.real_world.seed),
            t_phys: None,
            latched: 0,
            fresh: false,
            last_sync: None,
            fault_done: false,
            ignoring: false,
            hb_stopped: false,
            syncs_seen: 0,
            rng: Rng(s.faults.seed),
            delayed: DelayQueue::new(),
            event_due: [None; 2],
            last_tpdo: [None; 2],
            prev_drive,
            home_shift: 0,
            homing: Homing::NotStarted,
            stats: RotorStats::default(),
            od,
            s,
        })
    }

    /// The settings.
    pub fn settings(&self) -> &RotorSettings {
        &self.s
    }

    /// The NMT state.
    pub fn nmt_state(&self) -> NmtState {
        self.nmt.state()
    }

    /// The CiA 402 state.
    pub fn drive_state(&self) -> Cia402State {
        self.od.device().state()
    }

    /// The statusword (0x6041).
    pub fn statusword(&self) -> u16 {
        self.od.device().statusword()
    }

    /// The rotor's state (θ rad, θ' rad/s) as last integrated: the motor's, where the encoder
    /// is.
    pub fn plant_state(&self) -> PlantState {
        self.state.motor
    }

    /// The whole state as last integrated: motor, load, delivered torque.
    pub fn axis_state(&self) -> AxisState {
        self.state
    }

    /// The torque commanded now, N·m (0 unless Operation enabled): what acts on the rotor after
    /// the transport delay and through the current loop, when `[rotor]` has them, else at once.
    /// With 0x607E's position polarity bit the setpoint acts negated (see [`od`]: the rotor's choice, as CiA 402 defines 0x607E
    /// for position and velocity values only).
    pub fn torque(&self) -> f64 {
        let mode = self.od.device().mode_of_operation_display();
        let torque_mode = mode == ModeOfOperation::CyclicSyncTorque.code()
            || mode == ModeOfOperation::ProfileTorque.code();
        if self.od.device().torque_enabled() && torque_mode && !self.ignoring {
            let lim = self.torque_limit_per_mille();
            let m = per_mille_to_torque(self.latched.clamp(-lim, lim), self.s.rated_torque);
            if self.od.polarity() & POLARITY_POSITION != 0 {
                -m
            } else {
                m
            }
        } else {
            0.0
        }
    }

    /// The limit on the applied torque, per mille: 0x6072, or the injected internal limit
    /// ([`FaultInjection::internal_limit`]) where lower.
    fn torque_limit_per_mille(&self) -> i16 {
        let lim = self.od.max_torque().min(i16::MAX as u16);
        let lim = self.s.faults.internal_limit.map_or(lim, |l| l.min(lim));
        lim as i16
    }

    /// The object dictionary (read access for tests and tools).
    pub fn od(&self) -> &RotorOd {
        &self.od
    }

    /// Counters.
    pub fn stats(&self) -> RotorStats {
        self.stats
    }

    /// The earliest time at which [`poll`](Self::poll) has something to do (a heartbeat, a
    /// timeout, a delayed TPDO, an injected fault), if any. `Some(Duration::ZERO)` before boot.
    pub fn next_deadline(&self) -> Option<Duration> {
        if self.nmt.state() == NmtState::Initialising {
            return Some(Duration::ZERO);
        }
        let tiny = Duration::from_micros(1);
        let mut d: Option<Duration> = None;
        let mut take = |t: Option<Duration>| {
            if let Some(t) = t {
                d = Some(d.map_or(t, |x| x.min(t)));
            }
        };
        let hb_on = !self.hb_stopped
            && self
                .s
                .faults
                .stop_heartbeat_at
                .and_then(Trigger::time)
                .is_none_or(|t| self.hb_due.is_none_or(|due| due < t));
        if hb_on && self.hb.period_ms() > 0 {
            take(Some(self.hb_due.unwrap_or(Duration::ZERO)));
        }
        if self.consumer.is_armed() {
            let timeout = Duration::from_millis(u64::from(self.consumer.to_1016() & 0xFFFF));
            take(self.host_seen.map(|t| t + timeout + tiny));
        }
        if let (Some(t), Some(to)) = (self.last_sync, self.s.sync_timeout) {
            take(Some(t + to + tiny));
        }
        if !self.fault_done {
            take(self.s.faults.fault_at.and_then(Trigger::time));
        }
        if !self.ignoring {
            take(self.s.faults.ignore_target_at.and_then(Trigger::time));
        }
        if let Homing::InProgress(due) = self.homing {
            take(due);
        }
        take(self.delayed.front_due());
        for d in self.event_due {
            take(d);
        }
        for d in self.rpdo_deadline {
            take(d.map(|t| t + tiny));
        }
        d
    }

    /// Handle one received frame at `now`.
    pub fn on_frame(&mut self, frame: &CanFrame, now: Duration) -> Outbox {
        let mut out = Outbox::default();
        self.stats.received += 1;
        if self.s.faults.drop_rate > 0.0 && self.rng.unit() < self.s.faults.drop_rate {
            self.stats.dropped += 1;
            return out;
        }
        self.advance_to(now);
        if let Some(t) = self.nmt.on_frame(frame) {
            self.on_nmt(t, now, &mut out);
            self.bookkeeping(now, &mut out);
            return out;
        }
        let st = self.nmt.state();
        if st == NmtState::Initialising {
            return out;
        }
        // The host's heartbeat.
        if let Some((n, _)) = heartbeat::decode(frame) {
            if Some(n) == self.consumer.node() {
                self.host_seen = Some(now);
                if let Some(HeartbeatEvent::Timeout(_)) = self.consumer.on_frame(frame, now) {
                    // on_frame never reports a timeout; kept exhaustive for clarity.
                }
            }
            return out;
        }
        let is_sync = frame.id == self.od.sync_id() && frame.len <= 1;
        if is_sync {
            self.syncs_seen = self.syncs_seen.saturating_add(1);
        }
        let dropped = is_sync
            && self.s.faults.sync_drop_rate > 0.0
            && self.rng.unit() < self.s.faults.sync_drop_rate;
        if dropped {
            self.stats.dropped += 1;
        }
        if is_sync && (dropped || st == NmtState::Stopped) {
            // Not handled as a SYNC, still counted: the triggers at this count fire.
            if self.sync_triggers(&mut out) {
                self.bookkeeping(now, &mut out);
            }
            return out;
        }
        if is_sync {
            self.sync_count = self.sync_count.wrapping_add(1);
            self.on_sync(now, &mut out);
            self.bookkeeping(now, &mut out);
            return out;
        }
        if st.sdo_allowed() && frame.id == self.s.node.sdo_rx() {
            self.measure();
            if let Some(r) = self.sdo.on_frame(frame, &mut self.od) {
                self.push(&mut out, r);
            }
            self.bookkeeping(now, &mut out);
            return out;
        }
        if st.pdo_allowed() {
            for i in 0..2 {
                let p = self.od.rpdo(i);
                if !(p.enabled() && p.can_id() == frame.id) {
                    continue;
                }
                if usize::from(frame.len) < p.mapping().byte_len() {
                    self.emcy(&mut out, CODE_PDO_LENGTH, emcy::REG_COMMUNICATION, 0);
                    continue;
                }
                let ms = u64::from(p.event_timer_ms());
                self.rpdo_deadline[i] = (ms > 0).then(|| now + Duration::from_millis(ms));
                if matches!(p.transmission(), 254 | 255) {
                    self.write_rpdo(i, frame);
                } else {
                    self.held_rpdo[i] = Some(*frame);
                }
            }
            self.bookkeeping(now, &mut out);
        }
        out
    }

    /// Write the mapped values of an RPDO frame (dummy entries skip their bits). A value the
    /// object refuses (e.g. an unsupported mode) is dropped; the others are still written.
    fn write_rpdo(&mut self, i: usize, frame: &CanFrame) {
        let mapping = *self.od.rpdo(i).mapping();
        let Ok(vals) = mapping.unpack(frame) else {
            return;
        };
        for (e, v) in mapping.entries().iter().zip(vals.iter()).take(MAX_ENTRIES) {
            if od::is_dummy(e.index) || e.bits % 8 != 0 {
                continue;
            }
            let n = usize::from(e.bits / 8);
            let _ = self.od.write(e.index, e.sub, &v.to_le_bytes()[..n]);
        }
    }

    /// Timers at `now`: boot (first call), heartbeat, consumer and SYNC timeouts, injected
    /// faults, delayed and event-timer TPDOs.
    pub fn poll(&mut self, now: Duration) -> Outbox {
        let mut out = Outbox::default();
        if self.nmt.state() == NmtState::Initialising {
            self.t_phys.get_or_insert(now);
            let f = self.nmt.boot();
            self.push(&mut out, f);
        }
        self.advance_to(now);
        let due = |t: Option<Trigger>| t.and_then(Trigger::time).is_some_and(|t| now >= t);
        if !self.fault_done && due(self.s.faults.fault_at) {
            self.fault_done = true;
            self.fault(&mut out, emcy::CODE_OVERCURRENT, emcy::REG_CURRENT, 0);
        }
        if !self.ignoring && due(self.s.faults.ignore_target_at) {
            self.ignoring = true;
        }
        if due(self.s.faults.stop_heartbeat_at) {
            self.hb_stopped = true;
        }
        if let Homing::InProgress(Some(t)) = self.homing {
            if now >= t {
                self.homing = Homing::Attained;
            }
        }
        if let Some(HeartbeatEvent::Timeout(_)) = self.consumer.poll(now) {
            self.host_seen = None;
            self.comm_fault(now, &mut out, emcy::CODE_HEARTBEAT, HEARTBEAT_LOSS);
        }
        if let (Some(t), Some(to)) = (self.last_sync, self.s.sync_timeout) {
            if now > t + to {
                self.last_sync = None;
                self.comm_fault(now, &mut out, emcy::CODE_HEARTBEAT, SYNC_LOSS);
            }
        }
        for i in 0..2 {
            if self.rpdo_deadline[i].is_some_and(|t| now > t) {
                self.rpdo_deadline[i] = None;
                self.comm_fault(now, &mut out, CODE_RPDO_TIMEOUT, i as u8 + 1);
            }
        }
        if !self.hb_stopped && self.hb.period_ms() > 0 && self.hb_due.is_none_or(|d| now >= d) {
            if let Some(f) = self.hb.poll(now, self.nmt.state()) {
                self.push(&mut out, f);
            }
            // Mirror the producer's cadence: next = now + period (it keeps a fixed grid; a
            // deadline at or before its own is enough for the runner).
            let p = Duration::from_millis(u64::from(self.hb.period_ms()));
            self.hb_due = Some(self.hb_due.map_or(now + p, |d| {
                let n = d + p;
                if n <= now {
                    now + p
                } else {
                    n
                }
            }));
        }
        if self.nmt.state() == NmtState::Operational {
            for i in 0..2 {
                if let Some(due) = self.event_due[i] {
                    if now >= due {
                        let ms = u64::from(self.od.tpdo(i).event_timer_ms());
                        let inhibit = u64::from(self.od.tpdo_inhibit(i)) * 100;
                        let next = (now + Duration::from_millis(ms))
                            .max(now + Duration::from_micros(inhibit));
                        self.event_due[i] = (ms > 0).then_some(next);
                        self.measure();
                        self.send_tpdo(i, now, &mut out);
                    }
                }
            }
        }
        while self.delayed.front_due().is_some_and(|d| now >= d) && out.room() {
            if let Some(f) = self.delayed.pop() {
                out.push(f);
            }
        }
        self.bookkeeping(now, &mut out);
        out
    }

    fn push(&mut self, out: &mut Outbox, f: CanFrame) {
        if !out.push(f) {
            self.stats.outbox_overflow += 1;
        }
    }

    /// Real time: integrate from the last event to `now` under the command in force, switching
    /// at each delayed change due on the way.
    fn advance_to(&mut self, now: Duration) {
        if self.s.timing != Timing::RealTime {
            return;
        }
        let Some(mut t) = self.t_phys else {
            self.t_phys = Some(now);
            return;
        };
        while let Some((due, command)) = self.actuator.pop_due(now) {
            self.integrate(&mut t, due);
            self.in_force = command;
        }
        self.integrate(&mut t, now);
        self.t_phys = Some(t);
    }

    /// Integrate from `*t` to `to` (if later) under the command in force.
    fn integrate(&mut self, t: &mut Duration, to: Duration) {
        if to > *t {
            let h = (to - *t).as_secs_f64() / f64::from(self.s.slowdown);
            self.state = self.physics.advance(self.state, self.in_force, h);
            *t = to;
        }
    }

    /// Real time, after an event at `now`: a changed command enters the delay line (or, without
    /// a delay, is in force at once: the physics are already at `now`).
    fn command_changed(&mut self, now: Duration) {
        if self.s.timing != Timing::RealTime {
            return;
        }
        let c = self.torque();
        if c == self.actuator.last() {
            return;
        }
        let delay = self.s.real_world.transport_delay * f64::from(self.s.slowdown);
        if delay == 0.0 {
            self.actuator.reset(c);
            self.in_force = c;
        } else if let Some((due, early)) =
            self.actuator.push(now + Duration::from_secs_f64(delay), c)
        {
            // The line was full: the oldest change takes effect now, not at its time.
            let _ = due;
            self.in_force = early;
        }
    }

    /// The torque delivered to the motor now, N·m: the current loop's output, else the command
    /// in force.
    pub fn actual_torque(&self) -> f64 {
        if self.s.real_world.current_bandwidth.is_some() {
            self.state.torque
        } else {
            self.in_force
        }
    }

    /// The encoder's reading in 0x6064 counts before the home shift and the noise: the motor's
    /// angle through the encoder lines, the gear, the factor group and the polarity.
    fn encoder_counts(&self) -> f64 {
        let per_rad = self.od.counts_per_load_rev() / std::f64::consts::TAU;
        let sign = if self.od.polarity() & POLARITY_POSITION != 0 {
            -1.0
        } else {
            1.0
        };
        let seen = self
            .s
            .real_world
            .encoder_angle(self.state.motor.position, self.s.gear.value());
        sign * seen * per_rad
    }

    /// A homing start (mode 6): methods 35 and 37 make the current position the home, where
    /// 0x6064 reads 0x607C from now on; any other method (0) fails.
    ///
    /// With [`FaultInjection::homing`] later than at once, the procedure is in progress until
    /// its completion (the home is the position at the start: the axis does not move).
    fn home(&mut self, now: Duration) {
        self.homing = match self.od.homing_method() {
            35 | 37 => {
                let here = self.encoder_counts().round() as i64;
                self.home_shift = i64::from(self.od.home_offset()) - here;
                self.measure();
                match self.s.faults.homing {
                    HomingCompletion::AtOnce => Homing::Attained,
                    HomingCompletion::After(d) => Homing::InProgress(now.checked_add(d)),
                    HomingCompletion::Never => Homing::InProgress(None),
                }
            }
            _ => Homing::Failed,
        };
    }

    /// The triggers at this SYNC count ([`Trigger::Sync`]); true if one fired.
    fn sync_triggers(&mut self, out: &mut Outbox) -> bool {
        let n = self.syncs_seen;
        let hit = |t: Option<Trigger>| matches!(t, Some(Trigger::Sync(k)) if n >= k);
        let f = self.s.faults.clone();
        let mut fired = false;
        if !self.fault_done && hit(f.fault_at) {
            self.fault_done = true;
            self.fault(out, emcy::CODE_OVERCURRENT, emcy::REG_CURRENT, 0);
            fired = true;
        }
        if !self.ignoring && hit(f.ignore_target_at) {
            self.ignoring = true;
            // Bit 12 clear at once, so that the TPDOs answering this SYNC report it (the
            // bookkeeping after them would be too late; in mode 6 bit 12 is homing attained).
            if self.od.device().mode_of_operation_display() != ModeOfOperation::Homing.code() {
                self.od.device_mut().set_flag(SW_TARGET_USED, false);
            }
            fired = true;
        }
        if !self.hb_stopped && hit(f.stop_heartbeat_at) {
            self.hb_stopped = true;
            fired = true;
        }
        fired
    }

    /// Update 0x6064, 0x606C and 0x6077 from the rotor's state.
    fn measure(&mut self) {
        let per_rad = self.od.counts_per_load_rev() / std::f64::consts::TAU;
        let polarity = self.od.polarity();
        let sign = |bit: u8| if polarity & bit != 0 { -1.0 } else { 1.0 };
        let noise = self.rng.symmetric(self.s.faults.encoder_noise) as f64
            + self.noise.gaussian(self.s.real_world.encoder_noise);
        let counts = (self.encoder_counts() + noise).round();
        // Wrap through i64 (exact for |c| < 2⁶³) as a real encoder register does.
        let pos = (counts as i64).wrapping_add(self.home_shift) as i32;
        let vel = (sign(crate::canopen::commissioning::POLARITY_VELOCITY)
            * self.state.motor.speed
            * per_rad)
            .round();
        let vel = if vel.is_nan() {
            0
        } else {
            vel.clamp(f64::from(i32::MIN), f64::from(i32::MAX)) as i32
        };
        let tq = (self.actual_torque() / self.s.rated_torque * 1000.0)
            .round()
            .clamp(f64::from(i16::MIN), f64::from(i16::MAX)) as i16;
        self.od.set_measurements(pos, vel, tq);
    }

    fn on_sync(&mut self, now: Duration, out: &mut Outbox) {
        self.stats.syncs += 1;
        if self.s.timing == Timing::Lockstep {
            let command = self.torque();
            if self.fresh {
                self.fresh = false;
                self.state = AxisState::default();
            } else {
                // The interval's first `transport_delay` s still under the previous command.
                let d = self.s.real_world.transport_delay;
                self.state = if d == 0.0 {
                    self.physics.step(self.state, command)
                } else {
                    let s = self.physics.advance(self.state, self.in_force, d);
                    self.physics
                        .advance(s, command, self.s.period.as_secs_f64() - d)
                };
            }
            self.in_force = command;
        }
        self.sync_triggers(out);
        self.measure();
        if self.od.device().torque_enabled() {
            self.last_sync = Some(now);
        }
        if self.nmt.state() == NmtState::Operational {
            let count = self.sync_count;
            for i in 0..2 {
                let p = self.od.tpdo(i);
                if !p.enabled() {
                    continue;
                }
                match TransmissionType::from_code(p.transmission()) {
                    Some(t @ TransmissionType::SyncEvery(_)) if t.fires_on_sync(count) => {
                        self.send_tpdo(i, now, out);
                    }
                    Some(TransmissionType::SyncAcyclic) => {
                        let f = p.mapping().pack_from_od(p.can_id(), &self.od).ok();
                        if f.is_some() && f != self.last_tpdo[i] {
                            self.send_tpdo(i, now, out);
                        }
                    }
                    _ => {}
                }
            }
        }
        // Synchronous RPDOs received since the last SYNC take effect now.
        for i in 0..2 {
            if let Some(f) = self.held_rpdo[i].take() {
                self.write_rpdo(i, &f);
            }
        }
        if self.s.torque_apply == TorqueApply::NextSync {
            self.latched = self.od.target_torque();
        }
    }

    fn send_tpdo(&mut self, i: usize, now: Duration, out: &mut Outbox) {
        let p = self.od.tpdo(i);
        let Ok(f) = p.mapping().pack_from_od(p.can_id(), &self.od) else {
            return;
        };
        self.last_tpdo[i] = Some(f);
        self.stats.tpdos += 1;
        let delay = self.s.faults.tpdo_delay;
        if delay.is_zero() {
            self.push(out, f);
        } else if !self.delayed.push(now + delay, f) {
            self.stats.delay_overflow += 1;
        }
    }

    fn emcy(&mut self, out: &mut Outbox, code: u16, register: u8, detail: u8) {
        if self.nmt.state() == NmtState::Stopped || self.nmt.state() == NmtState::Initialising {
            return;
        }
        let mut e = Emcy::new(code, register);
        e.manufacturer[0] = detail;
        self.stats.emcys += 1;
        let f = e.encode(self.s.node);
        self.push(out, f);
    }

    /// A drive fault: error objects, EMCY, Fault reaction active → Fault (torque off at once).
    fn fault(&mut self, out: &mut Outbox, code: u16, register: u8, detail: u8) {
        let register = register | emcy::REG_GENERIC;
        self.od.set_error(code, register);
        self.emcy(out, code, register, detail);
        let dev = self.od.device_mut();
        dev.inject_fault();
        dev.complete_fault_reaction();
    }

    /// A communication error (heartbeat, SYNC or RPDO deadline lost): drive fault, and NMT to
    /// Pre-operational (CiA 301's default error behaviour).
    fn comm_fault(&mut self, now: Duration, out: &mut Outbox, code: u16, detail: u8) {
        self.fault(out, code, emcy::REG_COMMUNICATION, detail);
        if let Some(t) = self.nmt.apply(NmtCommand::EnterPreOperational) {
            self.on_nmt(t, now, out);
        }
    }

    fn on_nmt(&mut self, t: NmtTransition, now: Duration, out: &mut Outbox) {
        match t {
            NmtTransition::Changed(NmtState::Operational, _) => {
                let dev = self.od.device_mut();
                if dev.state().voltage_enabled() && dev.state() != Cia402State::Fault {
                    dev.on_controlword(0); // Disable voltage
                }
                self.held_rpdo = [None; 2];
                self.rpdo_deadline = [None; 2];
            }
            NmtTransition::Changed(..) => {}
            NmtTransition::ResetNode | NmtTransition::ResetCommunication => {
                if t == NmtTransition::ResetNode {
                    self.od = RotorOd::new(&self.s);
                    self.home_shift = 0;
                    self.latched = 0;
                    self.fresh = false;
                } else {
                    self.od.reset_communication(&self.s);
                }
                self.sdo.reset();
                self.sync_count = 0;
                self.held_rpdo = [None; 2];
                self.rpdo_deadline = [None; 2];
                self.hb = HeartbeatProducer::new(self.s.node, self.od.heartbeat_ms());
                self.hb_due = None;
                self.consumer = HeartbeatConsumer::from_1016(self.od.consumer_1016());
                self.host_seen = None;
                self.last_sync = None;
                self.delayed.clear();
                self.event_due = [None; 2];
                self.last_tpdo = [None; 2];
                let f = self.nmt.boot();
                self.push(out, f);
                let _ = now;
            }
        }
    }

    /// Does 0x60C2 agree with the nominal SYNC period within 1 % (or is it unset, value 0)? The
    /// nominal period ([`RotorSettings::period`], `[controller].period`) is the reference, not
    /// the intervals measured between SYNCs: in lockstep those follow the host's pace, not the
    /// period, and in real time on a shared machine one interval's jitter can exceed 1 %.
    fn interpolation_ok(&self) -> bool {
        self.od.interpolation_period().is_none_or(|w| {
            crate::canopen::commissioning::interpolation_matches(
                w,
                self.s.period.as_secs_f64(),
                0.01,
            )
        })
    }

    /// After anything that may have changed objects: follow the drive state, the heartbeat
    /// objects, event timers and the on-receipt torque.
    fn bookkeeping(&mut self, now: Duration, out: &mut Outbox) {
        let st = self.od.device().state();
        if st != self.prev_drive && st == Cia402State::OperationEnabled && !self.interpolation_ok()
        {
            // AKD-like: no Operation enabled while 0x60C2 disagrees with the SYNC period.
            self.fault(out, CODE_PARAMETER, 0, INTERPOLATION_MISMATCH);
        }
        let st = self.od.device().state();
        if st != self.prev_drive {
            if st == Cia402State::OperationEnabled {
                self.fresh = self.s.timing == Timing::Lockstep;
                self.last_sync = None;
            } else {
                self.last_sync = None;
            }
            if self.prev_drive == Cia402State::Fault {
                self.od.set_error(0, 0);
                self.emcy(out, emcy::CODE_NO_ERROR, 0, 0);
            }
            self.prev_drive = st;
        }
        if self.od.take_comm_changed() {
            if self.hb.period_ms() != self.od.heartbeat_ms() {
                self.hb.set_period_ms(self.od.heartbeat_ms());
                self.hb_due = None;
            }
            if self.consumer.to_1016() != self.od.consumer_1016() & 0x00FF_FFFF {
                self.consumer = HeartbeatConsumer::from_1016(self.od.consumer_1016());
                self.host_seen = None;
            }
        }
        for i in 0..2 {
            let p = self.od.tpdo(i);
            let event = matches!(p.transmission(), 254 | 255)
                && p.enabled()
                && self.nmt.state() == NmtState::Operational;
            let ms = u64::from(p.event_timer_ms());
            if event && ms > 0 {
                self.event_due[i].get_or_insert(now + Duration::from_millis(ms));
            } else {
                self.event_due[i] = None;
            }
        }
        if self.s.torque_apply == TorqueApply::OnReceipt {
            self.latched = self.od.target_torque();
        }
        let limited = self.od.device().torque_enabled()
            && i32::from(self.od.target_torque()).abs() > i32::from(self.torque_limit_per_mille());
        self.od.device_mut().set_flag(SW_INTERNAL_LIMIT, limited);
        // Bit 12 in cyclic synchronous torque: the target torque is used (Operation enabled).
        let mode = self.od.device().mode_of_operation_display();
        let cst = mode == ModeOfOperation::CyclicSyncTorque.code();
        let homing_mode = mode == ModeOfOperation::Homing.code();
        if !homing_mode {
            self.homing = Homing::NotStarted;
        } else if self.od.take_homing_start() {
            self.home(now);
        }
        let used = cst && self.od.device().torque_enabled() && !self.ignoring;
        let attained = homing_mode && self.homing == Homing::Attained;
        // SW_TARGET_USED and SW_HOMING_ATTAINED are both bit 12, by mode.
        self.od
            .device_mut()
            .set_flag(SW_TARGET_USED, used || attained);
        let failed = homing_mode && self.homing == Homing::Failed;
        self.od.device_mut().set_flag(SW_HOMING_ERROR, failed);
        // Bit 10 in mode 6: no procedure is in progress.
        let in_progress = matches!(self.homing, Homing::InProgress(_));
        self.od
            .device_mut()
            .set_flag(SW_TARGET_REACHED, homing_mode && !in_progress);
        self.command_changed(now);
    }
}

#[cfg(test)]
mod tests;
