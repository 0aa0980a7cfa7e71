//! The host side of one CiA 402 servo drive over CANopen: bring-up, the cyclic exchange of the
//! real-time loop, and the fault reaction.
//!
//! **Bring-up** ([`Drive::bring_up`], not real-time: it blocks, allocates, may log): wait for the
//! drive's boot-up or heartbeat; NMT reset communication and wait for the boot-up again; write
//! the drive's heartbeat producer time (0x1017) and its consumer entry for the host (0x1016:1 =
//! host node-id << 16 | host heartbeat × factor ms); commission (`commission.rs`): 0x1006
//! communication cycle period and 0x60C2 interpolation time period from the period, 0x607E
//! polarity, then the `[[drive.sdo]]` writes, each read back; remap RPDO1 = controlword 0x6040 +
//! target torque 0x6071 and TPDO1 = statusword 0x6041 + position actual value 0x6064
//! (transmission type 1, every SYNC) in the standard order of [`pdo::remap_sequence`], and with
//! [`DriveSettings::feedback`] TPDO2 = velocity actual 0x606C + torque actual 0x6077 (type 1;
//! the four objects are 96 bits, more than one frame holds, hence a second TPDO; a drive that
//! refuses the mapping fails bring-up, naming the object); read the
//! rated torque 0x6076 (mN·m) and the position scale: 0x608F and the factor group 0x6091, 0x6092,
//! 0x60A8 where present ([`crate::canopen::position_units`]; the position is the load's, after
//! the gear: [`DriveInfo::counts_per_rad`]); write the max torque 0x6072 (per mille of the
//! rated torque) from [`DriveSettings::max_torque`] and read it back, or read it (a drive
//! without 0x6072 is limited by its rated torque); read 0x6502; with [`DriveSettings::homing`]
//! home the drive on its current position (`homing.rs`: mode 6, methods 35/37, the power stage
//! on by SDO and off again, [`DriveInfo::homed`]); select cyclic synchronous torque
//! (0x6060 = 10), or profile torque (4) when CST is missing;
//! check 0x6061; read 0x6041; NMT start. Every wait has its own timeout ([`DriveSettings`]), and
//! every failure names the step, the object (index:sub) and the SDO abort code
//! ([`BringUpError`]).
//!
//! **Enabling** goes through RPDO1 in the cycle, never through SDO writes of 0x6040: a real
//! drive (Kollmorgen AKD) follows the controlword of the RPDO once PDOs run, and an SDO write
//! would be overwritten by the next RPDO anyway. The host keeps a small state machine
//! ([`HostMode`]): the RT code says [`Drive::enable`], [`Drive::disable`],
//! [`Drive::quick_stop`] or [`Drive::fault_reset`], and [`Drive::send_command`] puts the
//! controlword the drive needs *now* into the RPDO (Shutdown → Switch on → Enable operation,
//! preceded by a rising edge of the fault-reset bit when the drive is in Fault).
//! [`Drive::run_until_enabled`] drives those cycles from a non-RT thread when wanted.
//!
//! **The cycle** (real-time: no allocation, no lock, no log, no clock read of its own — time is
//! passed in; the only system calls are the bus' send and receive):
//! 1. [`Drive::begin_cycle`]`(now)` sends SYNC (the host is the SYNC producer) and the host
//!    heartbeat when due;
//! 2. [`Drive::await_feedback`]`(clock)` receives until TPDO1 (and TPDO2 with
//!    [`DriveSettings::feedback`]) arrives or `tpdo_timeout` after `now` passes, handling on the way the drive heartbeat, EMCY and bus error events. A single
//!    missing TPDO gives [`Feedback::Missed`]: the caller decides whether to hold the last
//!    torque or send zero (fracaxis' servo holds: it cannot step its law without a position);
//!    `tpdo_missing_limit` consecutive misses raise [`DriveFault::TpdoMissing`];
//! 3. [`Drive::send_command`]`(torque_per_mille)` sends RPDO1.
//!
//! **Faults** ([`DriveFault`], mapped onto [`crate::servo::FaultKind`] by [`DriveFault::kind`]):
//! heartbeat lost, TPDO missing, EMCY, statusword fault, bus-off and interface errors, the drive
//! leaving Operation enabled or NMT Operational. The first fault is *latched*: it is returned once,
//! as the `Err` of the call that found it, and from then on [`Drive::send_command`] sends torque 0
//! with controlword Disable voltage whatever it is given, until [`Drive::fault_reset`]. So a
//! fault found in `await_feedback` of cycle k is acted on by the `send_command` of the same cycle,
//! which meets the upstream rule "torque 0 and drive disabled within two cycles of the fault".
//! The reset sends the drive NMT start first when its heartbeat says Pre-operational or Stopped
//! (where a drive goes when it loses the host's heartbeat); a drive that rebooted stays faulted.
//!
//! This module never reads the configuration file and never spawns; it talks to the bus only
//! through [`CanBus`].

mod bringup;
mod commission;
mod core;
mod cyclic;
mod fault;
mod homing;
mod host;
pub mod pump;

use std::time::Duration;

use crate::bus::CanBus;
use crate::canopen::position_units::PositionObjects;
use crate::canopen::{pdo, Cia402State, ModeOfOperation, NodeId, TransmissionType};
use crate::config::{DriveConfig, HomingMethod, Polarity, SdoWrites, TorqueApply};

pub use self::core::{DriveCore, Outbox, Sender, OUTBOX_CAPACITY};
pub use fault::{BringUpCause, BringUpError, BringUpStep, DriveFault, IoFailure};
pub use host::{HostCore, HostError};

/// Most drives one host core serves on one bus (one cycle's outbox is sized for them).
pub const MAX_DRIVES: usize = 16;

pub use crate::canopen::objects::{
    CONSUMER_HEARTBEAT, DEVICE_TYPE, IDENTITY, MAX_TORQUE, POSITION_ACTUAL,
    POSITION_ENCODER_RESOLUTION, PRODUCER_HEARTBEAT, RATED_TORQUE, TARGET_TORQUE, TORQUE_ACTUAL,
    VELOCITY_ACTUAL,
};
/// The device profile number of CiA 402 drives in 0x1000's low 16 bits.
pub const PROFILE_402: u32 = 402;

/// How the host talks to one drive. Defaults are those of [`DriveSettings::default`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DriveSettings {
    /// The drive's node ID. Default 1.
    pub node_id: NodeId,
    /// The host's node ID (heartbeat producer, monitored by the drive). Default 127.
    pub host_node_id: NodeId,
    /// Silence after which an SDO transfer is aborted. Default 200 ms.
    pub sdo_timeout: Duration,
    /// Wait for a boot-up (or first heartbeat, or Operational after NMT start). Default 5 s.
    pub boot_timeout: Duration,
    /// The drive's heartbeat period, written to its 0x1017. Default 100 ms.
    pub drive_heartbeat_ms: u16,
    /// The host's heartbeat period. Default 100 ms.
    pub host_heartbeat_ms: u16,
    /// A heartbeat is lost after `factor × period` without one, in both directions (the host's
    /// consumer of the drive, and the drive's 0x1016 entry for the host). Default 3.
    pub heartbeat_timeout_factor: u16,
    /// How long after [`Drive::begin_cycle`]'s `now` TPDO1 is awaited; keep it well inside the
    /// period. Default 2 ms (a third of the paper's 6 ms period).
    pub tpdo_timeout: Duration,
    /// Consecutive cycles without TPDO1 before [`DriveFault::TpdoMissing`]. Default 3.
    pub tpdo_missing_limit: u32,
    /// Longest wait for Operation enabled in [`Drive::run_until_enabled`] and for the mode of
    /// operation display to follow 0x6060. Default 1 s.
    pub enable_timeout: Duration,
    /// How long [`Drive::safe_stop`] lets the drive's own quick-stop ramp run (while it reports
    /// Quick stop active) before Disable voltage. Default 500 ms.
    pub quick_stop_time: Duration,
    /// When the drive applies the target torque: RPDO1 transmission type 255 (on receipt) or 1
    /// (at the next SYNC). Default on receipt, as the paper's discretisation assumes.
    pub torque_apply: TorqueApply,
    /// The vendor ID 0x1018:1 must report (checked before anything is written), if set.
    pub vendor_id: Option<u32>,
    /// The product code 0x1018:2 must report (checked before anything is written), if set.
    pub product_code: Option<u32>,
    /// Write 0x1006 (communication cycle period, µs) and 0x60C2 (interpolation time period)
    /// for this period, s, at bring-up; `None`: write neither (and say so in the log). Default
    /// 6 ms, the paper's period (as `tpdo_timeout`'s default assumes).
    pub cycle_period: Option<f64>,
    /// Write 0x607E at bring-up; `None`: leave the drive's polarity as it is. Default normal.
    pub polarity: Option<Polarity>,
    /// Read the CiA 402 factor group besides 0x608F — 0x6091 gear ratio, 0x6092 feed constant,
    /// 0x60A8/0x60A9 SI units, each where the drive has it — for the scale of 0x6064
    /// ([`crate::canopen::position_units`]). Default true; false: 0x608F alone (a drive known to
    /// report increments; the replay of a recording made before these reads existed).
    pub factor_group: bool,
    /// `[[drive.sdo]]`: written in order after fracaxis' own commissioning writes (so they can
    /// override them), before the PDO mapping, each read back.
    pub sdo: SdoWrites,
    /// The torque limit to write to 0x6072 at bring-up, N·m (`[drive].max_torque`); `None`: read
    /// 0x6072 instead. Default none.
    pub max_torque: Option<f64>,
    /// `[drive].feedback`: map TPDO2 = velocity actual 0x606C + torque actual 0x6077 at bring-up
    /// (a refusal fails it) and await it every cycle with TPDO1 ([`Reading::actual`]); a
    /// missing TPDO2 is counted, and `tpdo_missing_limit` in a row latch
    /// [`DriveFault::FeedbackMissing`]. False: TPDO2 is neither mapped nor read (the drive's own
    /// TPDO2, if it runs one, goes on unread). Default true.
    pub feedback: bool,
    /// `[drive].homing_method`: CiA 402 homing on the current position at bring-up (`homing.rs`),
    /// before the torque mode is selected; `None`: no drive homing. Default none.
    pub homing: Option<HomingMethod>,
    /// Longest wait for the drive to report homing attained. Default 2 s.
    pub homing_timeout: Duration,
}

impl Default for DriveSettings {
    fn default() -> Self {
        Self {
            node_id: NodeId::new(1).expect("1 is a node ID"),
            host_node_id: NodeId::new(127).expect("127 is a node ID"),
            sdo_timeout: Duration::from_millis(200),
            boot_timeout: Duration::from_secs(5),
            drive_heartbeat_ms: 100,
            host_heartbeat_ms: 100,
            heartbeat_timeout_factor: 3,
            tpdo_timeout: Duration::from_millis(2),
            tpdo_missing_limit: 3,
            enable_timeout: Duration::from_secs(1),
            quick_stop_time: Duration::from_millis(500),
            torque_apply: TorqueApply::OnReceipt,
            vendor_id: None,
            product_code: None,
            cycle_period: Some(0.006),
            polarity: Some(Polarity::Normal),
            factor_group: true,
            sdo: SdoWrites::default(),
            max_torque: None,
            feedback: true,
            homing: None,
            homing_timeout: Duration::from_secs(2),
        }
    }
}

impl DriveSettings {
    /// The settings of a validated `[drive]` table for a loop of `period` s (`[controller].period`:
    /// the value of 0x1006 and 0x60C2 unless `write_cycle_period = false`).
    pub fn from_config(c: &DriveConfig, period: f64) -> Self {
        let d = Self::default();
        Self {
            node_id: NodeId::new(c.node_id).unwrap_or(d.node_id),
            host_node_id: NodeId::new(c.host_node_id).unwrap_or(d.host_node_id),
            sdo_timeout: c.sdo_timeout,
            boot_timeout: c.boot_timeout,
            drive_heartbeat_ms: c.heartbeat_ms,
            host_heartbeat_ms: c.host_heartbeat_ms,
            heartbeat_timeout_factor: c.heartbeat_timeout_factor,
            tpdo_timeout: c.tpdo_timeout,
            tpdo_missing_limit: c.tpdo_missing_limit,
            enable_timeout: c.enable_timeout,
            quick_stop_time: Duration::from_millis(500),
            torque_apply: c.torque_apply,
            vendor_id: c.vendor_id,
            product_code: c.product_code,
            cycle_period: c.write_cycle_period.then_some(period),
            polarity: Some(c.polarity),
            factor_group: true,
            sdo: c.sdo,
            max_torque: c.max_torque,
            feedback: c.feedback,
            homing: c.homing_method,
            homing_timeout: c.homing_timeout,
        }
    }

    /// The host's consumer timeout of the drive heartbeat, ms (saturating at 65535).
    pub fn drive_heartbeat_timeout_ms(&self) -> u16 {
        self.drive_heartbeat_ms
            .saturating_mul(self.heartbeat_timeout_factor.max(1))
    }

    /// The drive's consumer timeout of the host heartbeat, ms (saturating at 65535).
    pub fn host_heartbeat_timeout_ms(&self) -> u16 {
        self.host_heartbeat_ms
            .saturating_mul(self.heartbeat_timeout_factor.max(1))
    }

    /// The 0x1016:1 entry written to the drive: host node-id << 16 | timeout ms.
    pub fn consumer_entry(&self) -> u32 {
        (u32::from(self.host_node_id.get()) << 16) | u32::from(self.host_heartbeat_timeout_ms())
    }

    fn rpdo_transmission(&self) -> TransmissionType {
        match self.torque_apply {
            TorqueApply::OnReceipt => TransmissionType::EventProfile,
            TorqueApply::NextSync => TransmissionType::SyncEvery(1),
        }
    }
}

/// What the drive reported during bring-up.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DriveInfo {
    /// Rated torque, N·m (0x6076 / 1000): the unit of the per-mille torque command.
    pub rated_torque: f64,
    /// Encoder increments per motor revolution (0x608F:1 / 0x608F:2, rounded).
    pub counts_per_rev: u32,
    /// 0x6064 counts per radian of the load (the driving shaft after the gear), derived from
    /// the factor group ([`crate::canopen::position_units`]): the scale of every position.
    pub counts_per_rad: f64,
    /// The factor group as the drive reported it (`None`: object absent).
    pub position_objects: PositionObjects,
    /// The drive's max torque 0x6072 in N·m (per mille × rated torque), as written from
    /// [`DriveSettings::max_torque`] and read back, or as read; `None` if the drive has no 0x6072.
    pub max_torque: Option<f64>,
    /// Supported drive modes (0x6502).
    pub supported_modes: u32,
    /// The torque mode selected (cyclic synchronous torque, or profile torque).
    pub mode: ModeOfOperation,
    /// The statusword read at the end of bring-up.
    pub statusword: u16,
    /// The drive's homing at bring-up ([`DriveSettings::homing`]), if it ran.
    pub homed: Option<Homed>,
}

/// A homing the drive completed at bring-up.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Homed {
    /// The method run (0x6098).
    pub method: HomingMethod,
    /// 0x6064 read right after, counts: the drive's home offset 0x607C (as this drive applies it).
    pub position: i32,
}

/// One TPDO1 as received, with the cycle's TPDO2 where [`DriveSettings::feedback`] maps it.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Reading {
    /// 0x6041.
    pub statusword: u16,
    /// 0x6064, encoder counts (wrapping).
    pub position: i32,
    /// The CiA 402 state the statusword encodes.
    pub state: Cia402State,
    /// This cycle's TPDO2; `None` with feedback off, or when it did not come.
    pub actual: Option<Actual>,
}

/// One TPDO2 as received: the drive's own measurements, in its units.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Actual {
    /// 0x606C velocity actual value, counts of 0x6064 per second (polarity 0x607E applied by
    /// the drive, as for the position).
    pub velocity: i32,
    /// 0x6077 torque actual value, per mille of the rated torque 0x6076.
    pub torque: i16,
}

impl Actual {
    /// The velocity in rad/s for `counts_per_rad` ([`DriveInfo::counts_per_rad`], the
    /// position's scale) and the torque in N·m of `rated_torque` N·m.
    pub fn si(&self, counts_per_rad: f64, rated_torque: f64) -> (f64, f64) {
        (
            f64::from(self.velocity) / counts_per_rad,
            crate::units::per_mille_to_torque(self.torque, rated_torque),
        )
    }
}

/// The outcome of [`Drive::await_feedback`].
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Feedback {
    /// TPDO1 of this cycle (the newest one, if more were queued).
    Fresh(Reading),
    /// No TPDO1 in time (or a malformed one); fewer than `tpdo_missing_limit` in a row, or the
    /// fault was raised already. `send_command` must still be called.
    Missed {
        /// Consecutive cycles without TPDO1.
        consecutive: u32,
    },
}

/// What the host wants from the drive; decides the controlword [`Drive::send_command`] sends.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum HostMode {
    /// Power stage off: controlword Disable voltage (0x0000), torque 0.
    Disabled,
    /// Stepping toward Operation enabled, torque 0 (fault reset edge first if in Fault).
    Enabling {
        /// A non-fault state was seen since enabling began (a Fault after that is a fault).
        seen_healthy: bool,
    },
    /// Operation enabled: controlword Enable operation (0x000F), torque as commanded.
    Running,
    /// Controlword Quick stop (0x0002), torque 0, until the drive is Switch on disabled.
    QuickStopping,
    /// Fault reset edges (0x0080 / 0x0000) until the drive leaves Fault, then Disabled.
    FaultReset,
}

/// One drive with its bus, for the procedures that own the bus for a while (bring-up, enabling,
/// the safe stop, single-drive tests): a [`HostCore`] of one [`DriveCore`] and the [`pump`].
/// Several drives on one bus are brought up one after another on `&mut bus` and their cores
/// joined in one [`HostCore`] ([`Drive::into_core`]).
#[derive(Debug)]
pub struct Drive<B: CanBus> {
    bus: B,
    host: HostCore,
}

impl<B: CanBus> Drive<B> {
    fn c(&mut self) -> &mut DriveCore {
        self.host.drive_mut(0)
    }

    fn core(&self) -> &DriveCore {
        self.host.drive(0)
    }

    /// What the drive reported during bring-up.
    pub fn info(&self) -> &DriveInfo {
        self.core().info()
    }

    /// The settings in use.
    pub fn settings(&self) -> &DriveSettings {
        self.core().settings()
    }

    /// The host-side mode.
    pub fn mode(&self) -> HostMode {
        self.core().mode()
    }

    /// The latched fault, if any.
    pub fn fault(&self) -> Option<DriveFault> {
        self.core().fault()
    }

    /// Faults found while one was already latched (not reported separately).
    pub fn suppressed_faults(&self) -> u32 {
        self.core().suppressed_faults()
    }

    /// Non-fatal bus error events seen (error warning, error passive, overflows …).
    pub fn bus_warnings(&self) -> u32 {
        self.core().bus_warnings()
    }

    /// The last statusword received (bring-up's SDO read until the first TPDO1).
    pub fn statusword(&self) -> u16 {
        self.core().statusword()
    }

    /// The CiA 402 state of the last statusword.
    pub fn state(&self) -> Option<Cia402State> {
        self.core().state()
    }

    /// The controlword sent in the last RPDO1.
    pub fn last_controlword(&self) -> u16 {
        self.core().last_controlword()
    }

    /// The target torque sent in the last RPDO1, per mille.
    pub fn last_torque(&self) -> i16 {
        self.core().last_torque()
    }

    /// Cycles begun since bring-up.
    pub fn cycles(&self) -> u64 {
        self.core().cycles()
    }

    /// Cycles whose TPDO2 did not come ([`DriveSettings::feedback`]; see
    /// [`DriveCore::feedback_misses`]).
    pub fn feedback_misses(&self) -> u64 {
        self.core().feedback_misses()
    }

    /// The bus, e.g. to inject errors in tests.
    pub fn bus_mut(&mut self) -> &mut B {
        &mut self.bus
    }

    /// Give the bus back.
    pub fn into_bus(self) -> B {
        self.bus
    }

    /// The drive's core (to join with others in one [`HostCore`]) and the bus.
    pub fn into_core(self) -> (DriveCore, B) {
        let mut drives = self.host.into_drives();
        (drives.remove(0), self.bus)
    }

    /// A drive over `bus` and a core that was brought up on it (the safe stop after the loop).
    pub fn from_core(core: DriveCore, bus: B) -> Self {
        let s = *core.settings();
        let host = HostCore::new(vec![core], s.host_node_id, s.host_heartbeat_ms)
            .expect("one drive whose node differs from the host's (checked at bring-up)");
        Self { bus, host }
    }
}

/// RPDO1's mapping: controlword, target torque.
pub fn rpdo1_mapping() -> pdo::PdoMapping {
    pdo::PdoMapping::new(&[
        pdo::MapEntry::new(crate::canopen::cia402::CONTROLWORD, 0, 16),
        pdo::MapEntry::new(TARGET_TORQUE, 0, 16),
    ])
    .expect("32 bits in two entries is a valid mapping")
}

/// TPDO2's mapping ([`DriveSettings::feedback`]): velocity actual value, torque actual value.
pub fn tpdo2_mapping() -> pdo::PdoMapping {
    pdo::PdoMapping::new(&[
        pdo::MapEntry::new(VELOCITY_ACTUAL, 0, 32),
        pdo::MapEntry::new(TORQUE_ACTUAL, 0, 16),
    ])
    .expect("48 bits in two entries is a valid mapping")
}

/// TPDO1's mapping: statusword, position actual value.
pub fn tpdo1_mapping() -> pdo::PdoMapping {
    pdo::PdoMapping::new(&[
        pdo::MapEntry::new(crate::canopen::cia402::STATUSWORD, 0, 16),
        pdo::MapEntry::new(POSITION_ACTUAL, 0, 32),
    ])
    .expect("48 bits in two entries is a valid mapping")
}
