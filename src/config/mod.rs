//! The TOML configuration: its schema, its parsing and its validation.
//!
//! A configuration file is read in two stages: `toml` + `serde` with `deny_unknown_fields` turn the
//! text into the raw tables below (syntax errors and unknown keys are reported with file, line and
//! key by the parser itself), then [`Config::from_raw`] checks units and ranges and builds the typed
//! [`Config`]; those errors name file, line and key too, found by [`locate`]. Nothing is silently
//! ignored: a key that the chosen law does not use is an error.
//!
//! A file may describe several axes on one bus with `[[axis]]` tables (`axes.rs`, [`AxesConfig`]):
//! each axis is the top-level tables with its own `[axis.*]` tables laid over them key by key, read
//! by the same two stages, so every check and error applies per axis (`axis "b": …`, with the line
//! of the key). A file without `[[axis]]` is one axis named `"axis"`, exactly as before.
//! [`Config::load`]/[`Config::parse`] give the first axis of such a file, for the offline tools.
//! `[bus]` (bit rate, load limit) is shared; [`AxesConfig::bus_load`] is the worst-case load of the
//! cyclic traffic ([`crate::bus::load`]).
//!
//! The files: `raw.rs` the tables as written (keys, defaults), `validate.rs` [`Config::from_raw`],
//! `axes.rs` the `[[axis]]` tables and their merge, `sdo.rs` the `[[drive.sdo]]` writes stored
//! inline ([`SdoWrites`]), this one the validated types, [`locate`] and
//! [`Config::load`]/[`Config::parse`]; `tests.rs`, `tests_axes.rs`, `tests_commission.rs`.
//!
//! This module does no I/O beyond reading the one file it is given; the gains of a
//! `[controller.tune]` table are derived by [`crate::control::tuning`].

use std::path::{Path, PathBuf};

use thiserror::Error;

use crate::control::{Gains, PiLambdaDMuGains, PidGains, PiiddGains, TuneSpec};
use crate::plant::dynamics::PlantDynamics;
use crate::plant::Plant;

mod axes;
mod raw;
pub mod schema;
mod sdo;
#[cfg(test)]
mod tests;
#[cfg(test)]
mod tests_axes;
#[cfg(test)]
mod tests_commission;
mod validate;

pub use axes::{
    AxesConfig, AxisSetup, AXIS_TABLES, GAIN_KEYS, SHARED_KEYS, SHARED_TABLES, SINGLE_AXIS_NAME,
};
pub use raw::*;
pub use sdo::{SdoWrite, SdoWrites, MAX_NOTE, MAX_SDO_WRITES};

/// A configuration that could not be used, with where and why.
#[derive(Debug, Error)]
#[error("{path}{}: {message}", line.map(|l| format!(":{l}")).unwrap_or_default())]
pub struct ConfigError {
    /// The file.
    pub path: PathBuf,
    /// 1-based line of the offending key, where known.
    pub line: Option<usize>,
    /// What is wrong, naming the key.
    pub message: String,
    /// The key the error is about, where one is: what a caller tests instead of the text.
    pub key: Option<ConfigKey>,
}

/// A key of the configuration: its table (`"controller"`, `"controller.tune"`, `"bus"` …) and
/// its name within it.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ConfigKey {
    /// The table, as written between brackets (`"drive"`, `"controller.tune"`).
    pub table: String,
    /// The key in it.
    pub key: String,
}

impl ConfigKey {
    /// Is this `[table].key`?
    pub fn is(&self, table: &str, key: &str) -> bool {
        self.table == table && self.key == key
    }
}

/// The validated `[bus]`: the CAN bus that every axis of the file shares.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BusConfig {
    /// bit/s, one of [`BITRATES`] (default 1 Mbit/s).
    pub bitrate: u32,
    /// The largest share of the bus the cyclic traffic may take, 0 < max_load ≤ 1 (default 0.70).
    pub max_load: f64,
}

/// The validated `[rt]`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct RtSection {
    /// SCHED_FIFO priority, 1…99 (default 80).
    pub priority: i32,
    /// CPU to pin the loop to (default: none).
    pub cpu: Option<usize>,
    /// Refuse to start without SCHED_FIFO and locked memory (default: warn and run on).
    pub require_realtime: bool,
    /// The loop runs every `slowdown` × `[controller].period` of wall time, and the virtual
    /// rotor's real-time physics run `slowdown` times slower than the wall clock, so that a
    /// machine too slow for the period (an emulated VM) still closes a real-time loop whose
    /// timing errors shrink by that factor. 1 (the default) for every real axis: a real
    /// drive's physics do not slow down. 1…100.
    pub slowdown: u32,
    /// While the loop runs, hold a PM QoS request on `/dev/cpu_dma_latency` of this many µs
    /// (0 keeps every CPU out of idle states that take longer to leave, as `cyclictest` does);
    /// default none: the system's setting stands. At most [`MAX_CPU_DMA_LATENCY_US`]. The
    /// device missing or closed to the service is a warning, not a refusal.
    pub cpu_dma_latency_us: Option<u32>,
}

/// The largest `[rt].cpu_dma_latency_us`: 1 s. The kernel takes any `i32`, but a request
/// above a second leaves every idle state allowed — it would hold nothing.
pub const MAX_CPU_DMA_LATENCY_US: u32 = 1_000_000;

/// The validated `[safety]`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SafetySection {
    /// |e| above this faults the axis, rad (default 2π: one revolution).
    pub following_error_limit: f64,
    /// The fastest the axis can physically turn, rad/s: a position step implying more is an
    /// encoder jump and faults the axis (default 1000 rad/s).
    pub max_speed: f64,
    /// This many overruns in a row fault the axis (default 5).
    pub overrun_limit: u32,
    /// The gain gate accepts a gain set only if the sampled loop's peak sensitivity
    /// M_s = max |1/(1 + L(e^{jωT_s}))| is at most this (default 2.0, 6 dB).
    pub max_sensitivity: f64,
    /// The largest acceleration of a planned move, rad/s² (default: none).
    pub max_accel: Option<f64>,
    /// Soft travel limit below, rad (default: none): moves beyond it are refused, and crossing it
    /// in closed loop brakes the axis to a stop and faults it.
    pub min_position: Option<f64>,
    /// Soft travel limit above, rad (default: none), as `min_position`.
    pub max_position: Option<f64>,
}

/// The validated `[rotor]`: the virtual rotor's own physics where they differ from `[plant]`.
/// Read by `virtual-rotor` and by `fracaxis sim --as-driven` (which predicts what the daemon
/// measures against that rotor); the daemon and the other offline tools use `[plant]` alone.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct RotorSection {
    /// J, kg·m², if the rotor's differs from `[plant].inertia` (the whole axis, motor and load).
    pub inertia: Option<f64>,
    /// B, N·m·s/rad, if the rotor's differs from `[plant].damping`.
    pub damping: Option<f64>,
    /// Friction, current loop, compliant load, transport delay, encoder (all off by default).
    pub real_world: crate::plant::real_world::RealWorld,
}

/// The validated `[daemon]`. Relative paths are taken relative to the configuration file's
/// directory, so the daemon and `fracaxis ctl --config` agree wherever they are started.
#[derive(Debug, Clone, PartialEq)]
pub struct DaemonConfig {
    /// The control socket's path.
    pub socket: PathBuf,
    /// The directory of move records.
    pub records: PathBuf,
    /// The directory of the daemon's state: `NAME.zero.json`, each axis' zero (`ctl home`).
    pub state: PathBuf,
    /// One of [`LOG_LEVELS`].
    pub log_level: String,
    /// `fault_policy = "stop-all"` (the default): a fault on any axis stops every axis (the
    /// others braked under their laws, then disabled); `"this-axis"`: only the faulted one.
    pub stop_all_on_fault: bool,
    /// The flight recorder's span before each fault, s.
    pub flight_pre: f64,
    /// … and after it, s.
    pub flight_post: f64,
    /// The deviation of a move from its prediction beyond which, three moves in a row, the
    /// daemon warns that the axis left its model, % (> 0).
    pub model_drift_pct: f64,
}

/// The validated controller settings.
#[derive(Debug, Clone, PartialEq)]
pub struct ControllerConfig {
    /// The law and its gains (derived by the ρ rule where `[controller.tune]` says so).
    pub gains: Gains,
    /// Ts, s.
    pub period: f64,
    /// Taps of each fractional term.
    pub memory: usize,
    /// Symmetric torque limit, N·m, if any.
    pub torque_limit: Option<f64>,
    /// The ρ-rule request the gains came from, if they did.
    pub tune: Option<TuneSpec>,
    /// `[controller.filter]`: notches and a low-pass between the law and its torque limit
    /// (checked against `period`; [`crate::control::filter::FilterSpec::NONE`] when absent).
    pub filter: crate::control::filter::FilterSpec,
}

/// The validated `[trajectory]`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TrajectoryConfig {
    /// rad/s²
    pub accel: f64,
    /// rad/s
    pub speed: f64,
    /// rad
    pub distance: f64,
}

/// The validated `[drive]`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DriveConfig {
    /// N·m
    pub rated_torque: f64,
    /// counts of 0x6064 per load revolution (the rotor, the simulation; the daemon uses the drive's)
    pub counts_per_rev: u32,
    /// when a target torque takes effect
    pub torque_apply: TorqueApply,
    /// the drive's node ID, 1…127
    pub node_id: u8,
    /// the CAN interface
    pub interface: IfName,
    /// the host's node ID, 1…127
    pub host_node_id: u8,
    /// SDO timeout
    pub sdo_timeout: std::time::Duration,
    /// boot-up / heartbeat / Operational wait
    pub boot_timeout: std::time::Duration,
    /// the drive's heartbeat period, ms
    pub heartbeat_ms: u16,
    /// the host's heartbeat period, ms
    pub host_heartbeat_ms: u16,
    /// heartbeat timeout in periods
    pub heartbeat_timeout_factor: u16,
    /// TPDO wait after SYNC
    pub tpdo_timeout: std::time::Duration,
    /// consecutive missing TPDOs before a fault
    pub tpdo_missing_limit: u32,
    /// wait for Operation enabled and the mode display
    pub enable_timeout: std::time::Duration,
    /// The drive is a simulation in lockstep (`virtual-rotor --lockstep`): its physics advance by
    /// one period per SYNC whatever the clock says, so the loop may wait for a TPDO past the period
    /// (`tpdo_timeout_us` up to 1 s) and overruns do not fault. Never for a real axis. Default false.
    pub lockstep: bool,
    /// The vendor ID (0x1018:1) the drive must report, if configured.
    pub vendor_id: Option<u32>,
    /// The product code (0x1018:2) the drive must report, if configured.
    pub product_code: Option<u32>,
    /// Write 0x1006 and 0x60C2 from `[controller].period` at bring-up (default true).
    pub write_cycle_period: bool,
    /// 0x607E, written at bring-up (default normal).
    pub polarity: Polarity,
    /// `[[drive.sdo]]`, written in this order after the identity check, before the PDO mapping.
    pub sdo: SdoWrites,
    /// The drive's torque limit to write to 0x6072 at bring-up, N·m (none: read 0x6072).
    pub max_torque: Option<f64>,
    /// Map TPDO2 = 0x606C velocity actual + 0x6077 torque actual and record them (default true).
    pub feedback: bool,
    /// CiA 402 homing on the current position at bring-up (0x6098 = 35 or 37); none: no drive
    /// homing (default).
    pub homing_method: Option<HomingMethod>,
    /// Longest wait for homing attained (default 2 s).
    pub homing_timeout: std::time::Duration,
}

/// `[drive].homing_method`: the CiA 402 homing methods fracaxis runs, both "homing on the
/// current position" (the axis does not move): the drive makes where it stands its home, and
/// its 0x6064 reads its home offset 0x607C there. 35 is the number of the 2008 edition of
/// CiA 402, deprecated for 37 since; drives implement one or both.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum HomingMethod {
    /// 0x6098 = 35.
    CurrentPosition35,
    /// 0x6098 = 37.
    CurrentPosition37,
}

impl HomingMethod {
    /// From a 0x6098 value; `None` for any method but 35 and 37.
    pub fn from_code(code: i64) -> Option<Self> {
        match code {
            35 => Some(Self::CurrentPosition35),
            37 => Some(Self::CurrentPosition37),
            _ => None,
        }
    }

    /// The 0x6098 value.
    pub fn code(self) -> i8 {
        match self {
            Self::CurrentPosition35 => 35,
            Self::CurrentPosition37 => 37,
        }
    }
}

/// A network interface name as Linux takes it (at most 15 bytes, IFNAMSIZ − 1), stored inline
/// so [`DriveConfig`] stays `Copy`.
#[derive(Clone, Copy, PartialEq, Eq)]
pub struct IfName {
    buf: [u8; 15],
    len: u8,
}

impl IfName {
    /// `None` unless `name` is 1…15 bytes of ASCII letters, digits, `_`, `-`, `.`.
    pub fn new(name: &str) -> Option<Self> {
        let b = name.as_bytes();
        let ok = (1..=15).contains(&b.len())
            && b.iter()
                .all(|c| c.is_ascii_alphanumeric() || matches!(c, b'_' | b'-' | b'.'));
        if !ok {
            return None;
        }
        let mut buf = [0u8; 15];
        buf[..b.len()].copy_from_slice(b);
        Some(Self {
            buf,
            len: b.len() as u8,
        })
    }

    /// The name.
    pub fn as_str(&self) -> &str {
        // Only ASCII is ever stored.
        std::str::from_utf8(&self.buf[..usize::from(self.len)]).unwrap_or("")
    }
}

impl std::fmt::Debug for IfName {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{:?}", self.as_str())
    }
}

impl std::fmt::Display for IfName {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.as_str())
    }
}

/// A validated configuration.
#[derive(Debug, Clone, PartialEq)]
pub struct Config {
    /// Where it was read from.
    pub path: PathBuf,
    /// The top-level `name`, if given: the controller's label in legends (see [`Config::label`]).
    pub name: Option<String>,
    /// `[plant]`, if given; [`Config::plant_for`] gives it to the commands that need it.
    pub plant: Option<Plant>,
    /// `[plant].transport_delay` and `[plant.load]` ([`PlantDynamics::RIGID`] when absent):
    /// part of the sampled loop of `stability`, `bode`, `design`, `compare` and the gain gate,
    /// and of `sim`'s plant.
    pub plant_dynamics: PlantDynamics,
    /// `[controller]`
    pub controller: ControllerConfig,
    /// `[trajectory]`, if given.
    pub trajectory: Option<TrajectoryConfig>,
    /// `[sim].horizon`, s.
    pub horizon: f64,
    /// `[drive]`
    pub drive: DriveConfig,
    /// `[daemon]`
    pub daemon: DaemonConfig,
    /// `[rt]`
    pub rt: RtSection,
    /// `[safety]`
    pub safety: SafetySection,
    /// `[rotor]` (the virtual rotor only)
    pub rotor: RotorSection,
}

/// Largest fractional memory accepted, taps.
pub const MAX_MEMORY: usize = 1 << 16;

/// The 1-based line where `key` is set inside table `[section]` of `source`, if it is.
pub fn locate(source: &str, section: &str, key: &str) -> Option<usize> {
    let mut current = String::new();
    for (i, line) in source.lines().enumerate() {
        let t = line.trim();
        if let Some(rest) = t.strip_prefix('[') {
            current = rest
                .trim_start_matches('[')
                .split(']')
                .next()
                .unwrap_or("")
                .trim()
                .to_string();
            continue;
        }
        if current == section {
            if let Some((k, _)) = t.split_once('=') {
                if k.trim().trim_matches('"') == key {
                    return Some(i + 1);
                }
            }
        }
    }
    // The table header itself, for a missing key.
    source
        .lines()
        .position(|l| l.trim() == format!("[{section}]"))
        .map(|i| i + 1)
}

impl Config {
    /// `[plant]`, or an error saying that `need` (a command, "the daemon", …) needs it.
    pub fn plant_for(&self, need: &str) -> Result<Plant, ConfigError> {
        self.plant.ok_or_else(|| ConfigError {
            path: self.path.clone(),
            line: None,
            message: format!(
                "{need} needs a [plant] table (inertia = J kg·m², damping = B N·m·s/rad); this file has none"
            ),
            key: None,
        })
    }

    /// The virtual rotor's axis: `[plant]` with `[rotor]`'s J and B where given (`who` names
    /// the tool in the error when there is neither).
    pub fn rotor_plant(&self, who: &str) -> Result<Plant, ConfigError> {
        let r = &self.rotor;
        match (r.inertia, r.damping, self.plant) {
            (Some(inertia), Some(damping), _) => Ok(Plant { inertia, damping }),
            (j, b, Some(p)) => Ok(Plant {
                inertia: j.unwrap_or(p.inertia),
                damping: b.unwrap_or(p.damping),
            }),
            (_, _, None) => self.plant_for(who),
        }
    }

    /// The controller's label for legends and tables: the top-level `name` if given, else one
    /// from the law and, for gains derived by the ρ rule, its criterion — "PID", "PII½DD½ C_H",
    /// "PII½DD½ C_L", "PII½DD½", "PI^λD^μ (λ=0.5, μ=0.5)".
    pub fn label(&self) -> String {
        if let Some(n) = &self.name {
            return n.clone();
        }
        match (&self.controller.gains, &self.controller.tune) {
            (Gains::Pid(_), _) => "PID".into(),
            (Gains::Piidd(_), Some(t)) => match t.criterion {
                crate::control::Criterion::High => "PII½DD½ C_H".into(),
                crate::control::Criterion::Low => "PII½DD½ C_L".into(),
            },
            (Gains::Piidd(_), None) => "PII½DD½".into(),
            (Gains::PiLambdaDMu(g), _) => format!("PI^λD^μ (λ={}, μ={})", g.lambda, g.mu),
        }
    }

    /// Read, parse and validate a configuration file. With `[[axis]]` tables: the first axis's
    /// configuration (every axis is validated); [`AxesConfig::load`] gives them all.
    pub fn load(path: &Path) -> Result<Self, ConfigError> {
        Self::first(AxesConfig::load(path)?)
    }

    /// Parse and validate configuration text; `path` names it in errors. With `[[axis]]` tables:
    /// the first axis's configuration (every axis is validated); [`AxesConfig::parse`] gives them all.
    pub fn parse(source: &str, path: &Path) -> Result<Self, ConfigError> {
        Self::first(AxesConfig::parse(source, path)?)
    }

    /// Read one axis of a configuration file: its only axis, or the `[[axis]]` named `axis`
    /// ([`AxesConfig::select`]: a file of several axes needs the name).
    pub fn load_axis(path: &Path, axis: Option<&str>) -> Result<Self, ConfigError> {
        AxesConfig::load(path)?.select(axis)
    }

    fn first(axes: AxesConfig) -> Result<Self, ConfigError> {
        let path = axes.path;
        axes.axes
            .into_iter()
            .next()
            .map(|a| a.config)
            .ok_or(ConfigError {
                path,
                line: None,
                message: "no axis".into(),
                key: None,
            })
    }
}
