//! The TOML configuration: its schema, its parsing and its validation.
//!
//! A configuration file is read in two stages: `toml` + `serde` with `deny_unknown_fields` turn the
//! text into the raw tables below (syntax errors and unknown keys are reported with file, line and
//! key by the parser itself), then [`Config::from_raw`] checks units and ranges and builds the typed
//! [`Config`]; those errors name file, line and key too, found by [`locate`]. Nothing is silently
//! ignored: a key that the chosen law does not use is an error.
//!
//! This module does no I/O beyond reading the one file it is given; the gains of a
//! `[controller.tune]` table are derived by [`crate::control::tuning`].

use std::path::{Path, PathBuf};

use serde::Deserialize;
use thiserror::Error;

use crate::control::{Criterion, Gains, PiLambdaDMuGains, PidGains, PiiddGains, TuneSpec};
use crate::plant::Plant;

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
}

/// `[plant]`, the axis model.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RawPlant {
    /// J, kg·m².
    pub inertia: f64,
    /// B, N·m·s/rad.
    pub damping: f64,
}

/// `[controller]` as written.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RawController {
    /// "pid" | "pilambdadmu" | "piidd"
    pub law: String,
    /// Ts, s.
    pub period: f64,
    /// Taps of each fractional term.
    #[serde(default = "default_memory")]
    pub memory: usize,
    /// Optional symmetric torque limit, N·m.
    pub torque_limit: Option<f64>,
    #[allow(missing_docs)]
    pub kp: Option<f64>,
    #[allow(missing_docs)]
    pub ki: Option<f64>,
    #[allow(missing_docs)]
    pub kd: Option<f64>,
    #[allow(missing_docs)]
    pub khi: Option<f64>,
    #[allow(missing_docs)]
    pub khd: Option<f64>,
    #[allow(missing_docs)]
    pub kfi: Option<f64>,
    #[allow(missing_docs)]
    pub kfd: Option<f64>,
    #[allow(missing_docs)]
    pub lambda: Option<f64>,
    #[allow(missing_docs)]
    pub mu: Option<f64>,
    /// `[controller.tune]`
    pub tune: Option<RawTune>,
}

fn default_memory() -> usize {
    6
}

/// `[controller.tune]` as written.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RawTune {
    #[allow(missing_docs)]
    pub kp: f64,
    #[allow(missing_docs)]
    pub ki: f64,
    #[allow(missing_docs)]
    pub kd: f64,
    #[allow(missing_docs)]
    pub rho: f64,
    /// "H" (default) or "L".
    #[serde(default = "default_criterion")]
    pub criterion: Criterion,
}

fn default_criterion() -> Criterion {
    Criterion::High
}

/// `[trajectory]` as written.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RawTrajectory {
    /// Only "trapezoid" for now.
    #[serde(default = "default_kind")]
    pub kind: String,
    /// rad/s²
    pub accel: f64,
    /// rad/s
    pub speed: f64,
    /// rad
    pub distance: f64,
}

fn default_kind() -> String {
    "trapezoid".into()
}

/// `[sim]` as written.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RawSim {
    /// s
    #[serde(default = "default_horizon")]
    pub horizon: f64,
}

fn default_horizon() -> f64 {
    2.0
}

impl Default for RawSim {
    fn default() -> Self {
        Self {
            horizon: default_horizon(),
        }
    }
}

/// When the drive applies a received target torque.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize, serde::Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum TorqueApply {
    /// As soon as the RPDO arrives (the paper's DTS: M_k acts from instant k).
    OnReceipt,
    /// At the next SYNC (M_k acts from instant k+1: one period of delay).
    NextSync,
}

/// `[drive]` as written.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RawDrive {
    /// N·m (0x6076 holds mN·m).
    #[serde(default = "default_rated_torque")]
    pub rated_torque: f64,
    /// Encoder counts per revolution (0x608F).
    #[serde(default = "default_counts_per_rev")]
    pub counts_per_rev: u32,
    /// When the drive applies a target torque; the simulation models the same.
    #[serde(default = "default_torque_apply")]
    pub torque_apply: TorqueApply,
    /// The drive's CANopen node ID, 1…127.
    #[serde(default = "default_node_id")]
    pub node_id: u8,
    /// The CAN interface (SocketCAN name).
    #[serde(default = "default_interface")]
    pub interface: String,
    /// The host's node ID (its heartbeat), 1…127, not the drive's.
    #[serde(default = "default_host_node_id")]
    pub host_node_id: u8,
    /// SDO timeout, ms.
    #[serde(default = "default_sdo_timeout_ms")]
    pub sdo_timeout_ms: u64,
    /// Wait for boot-up / heartbeat / Operational, ms.
    #[serde(default = "default_boot_timeout_ms")]
    pub boot_timeout_ms: u64,
    /// The drive's heartbeat period (its 0x1017), ms.
    #[serde(default = "default_heartbeat_ms")]
    pub heartbeat_ms: u16,
    /// The host's heartbeat period, ms.
    #[serde(default = "default_heartbeat_ms")]
    pub host_heartbeat_ms: u16,
    /// A heartbeat is lost after this many periods without one (both directions).
    #[serde(default = "default_heartbeat_timeout_factor")]
    pub heartbeat_timeout_factor: u16,
    /// How long after SYNC the TPDO is awaited, µs (default: a third of the period).
    pub tpdo_timeout_us: Option<u64>,
    /// Consecutive cycles without TPDO before a fault.
    #[serde(default = "default_tpdo_missing_limit")]
    pub tpdo_missing_limit: u32,
    /// Longest wait for Operation enabled and for the mode display, ms.
    #[serde(default = "default_enable_timeout_ms")]
    pub enable_timeout_ms: u64,
    /// The drive is the virtual rotor in lockstep (its physics advance per SYNC, not per second).
    #[serde(default)]
    pub lockstep: bool,
}

fn default_node_id() -> u8 {
    1
}
fn default_interface() -> String {
    "vcan0".into()
}
fn default_host_node_id() -> u8 {
    127
}
fn default_sdo_timeout_ms() -> u64 {
    200
}
fn default_boot_timeout_ms() -> u64 {
    5000
}
fn default_heartbeat_ms() -> u16 {
    100
}
fn default_heartbeat_timeout_factor() -> u16 {
    3
}
fn default_tpdo_missing_limit() -> u32 {
    3
}
fn default_enable_timeout_ms() -> u64 {
    1000
}

fn default_rated_torque() -> f64 {
    3.4
}
fn default_counts_per_rev() -> u32 {
    1 << 20
}
fn default_torque_apply() -> TorqueApply {
    TorqueApply::OnReceipt
}

impl Default for RawDrive {
    fn default() -> Self {
        Self {
            rated_torque: default_rated_torque(),
            counts_per_rev: default_counts_per_rev(),
            torque_apply: default_torque_apply(),
            node_id: default_node_id(),
            interface: default_interface(),
            host_node_id: default_host_node_id(),
            sdo_timeout_ms: default_sdo_timeout_ms(),
            boot_timeout_ms: default_boot_timeout_ms(),
            heartbeat_ms: default_heartbeat_ms(),
            host_heartbeat_ms: default_heartbeat_ms(),
            heartbeat_timeout_factor: default_heartbeat_timeout_factor(),
            tpdo_timeout_us: None,
            tpdo_missing_limit: default_tpdo_missing_limit(),
            enable_timeout_ms: default_enable_timeout_ms(),
            lockstep: false,
        }
    }
}

/// The whole file as written.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RawConfig {
    #[allow(missing_docs)]
    pub plant: RawPlant,
    #[allow(missing_docs)]
    pub controller: RawController,
    #[allow(missing_docs)]
    pub trajectory: Option<RawTrajectory>,
    #[allow(missing_docs)]
    #[serde(default)]
    pub sim: RawSim,
    #[allow(missing_docs)]
    #[serde(default)]
    pub drive: RawDrive,
    #[allow(missing_docs)]
    #[serde(default)]
    pub daemon: RawDaemon,
    #[allow(missing_docs)]
    #[serde(default)]
    pub rt: RawRt,
    #[allow(missing_docs)]
    #[serde(default)]
    pub safety: RawSafety,
}

/// `[rt]` as written: the real-time thread.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RawRt {
    /// SCHED_FIFO priority, 1…99.
    #[serde(default = "default_priority")]
    pub priority: i32,
    /// Pin the loop to this CPU.
    pub cpu: Option<usize>,
    /// Refuse to start without SCHED_FIFO and locked memory.
    #[serde(default)]
    pub require_realtime: bool,
}

fn default_priority() -> i32 {
    80
}

impl Default for RawRt {
    fn default() -> Self {
        Self {
            priority: default_priority(),
            cpu: None,
            require_realtime: false,
        }
    }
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
}

/// `[safety]` as written: the supervision of the loop.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RawSafety {
    /// rad
    #[serde(default = "default_following_error_limit")]
    pub following_error_limit: f64,
    /// rad/s
    #[serde(default = "default_max_speed")]
    pub max_speed: f64,
    /// consecutive cycles
    #[serde(default = "default_overrun_limit")]
    pub overrun_limit: u32,
}

fn default_following_error_limit() -> f64 {
    std::f64::consts::TAU
}
fn default_max_speed() -> f64 {
    1000.0
}
fn default_overrun_limit() -> u32 {
    5
}

impl Default for RawSafety {
    fn default() -> Self {
        Self {
            following_error_limit: default_following_error_limit(),
            max_speed: default_max_speed(),
            overrun_limit: default_overrun_limit(),
        }
    }
}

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
}

/// Where the daemon listens when `[daemon].socket` is not given.
pub const DEFAULT_SOCKET: &str = "/run/fracaxis/fracaxis.sock";
/// Where the daemon writes move records when `[daemon].records` is not given.
pub const DEFAULT_RECORDS: &str = "/var/lib/fracaxis/records";
/// The log levels `[daemon].log_level` accepts.
pub const LOG_LEVELS: [&str; 6] = ["off", "error", "warn", "info", "debug", "trace"];

/// `[daemon]` as written: the services around the loop.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RawDaemon {
    /// The control socket's path.
    #[serde(default = "default_socket")]
    pub socket: PathBuf,
    /// The directory of move records.
    #[serde(default = "default_records")]
    pub records: PathBuf,
    /// One of [`LOG_LEVELS`]; `RUST_LOG` overrides it.
    #[serde(default = "default_log_level")]
    pub log_level: String,
}

fn default_socket() -> PathBuf {
    DEFAULT_SOCKET.into()
}
fn default_records() -> PathBuf {
    DEFAULT_RECORDS.into()
}
fn default_log_level() -> String {
    "info".into()
}

impl Default for RawDaemon {
    fn default() -> Self {
        Self {
            socket: default_socket(),
            records: default_records(),
            log_level: default_log_level(),
        }
    }
}

/// The validated `[daemon]`. Relative paths are taken relative to the configuration file's
/// directory, so the daemon and `fracaxis ctl --config` agree wherever they are started.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct DaemonConfig {
    /// The control socket's path.
    pub socket: PathBuf,
    /// The directory of move records.
    pub records: PathBuf,
    /// One of [`LOG_LEVELS`].
    pub log_level: String,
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
    /// counts per revolution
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
    /// `[plant]`
    pub plant: Plant,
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
    /// Read, parse and validate a configuration file.
    pub fn load(path: &Path) -> Result<Self, ConfigError> {
        let source = std::fs::read_to_string(path).map_err(|e| ConfigError {
            path: path.to_owned(),
            line: None,
            message: format!("cannot read: {e}"),
        })?;
        Self::parse(&source, path)
    }

    /// Parse and validate configuration text; `path` names it in errors.
    pub fn parse(source: &str, path: &Path) -> Result<Self, ConfigError> {
        let raw: RawConfig = toml::from_str(source).map_err(|e| ConfigError {
            path: path.to_owned(),
            line: e
                .span()
                .map(|s| source[..s.start.min(source.len())].matches('\n').count() + 1),
            message: e.message().to_string(),
        })?;
        Self::from_raw(raw, source, path)
    }

    /// Validate raw tables; `source` is used to point at the offending line.
    pub fn from_raw(raw: RawConfig, source: &str, path: &Path) -> Result<Self, ConfigError> {
        let err = |section: &str, key: &str, message: String| ConfigError {
            path: path.to_owned(),
            line: locate(source, section, key),
            message,
        };
        let positive = |section: &str, key: &str, v: f64| {
            if v.is_finite() && v > 0.0 {
                Ok(v)
            } else {
                Err(err(
                    section,
                    key,
                    format!("[{section}].{key} must be positive and finite, got {v}"),
                ))
            }
        };
        let non_negative = |section: &str, key: &str, v: f64| {
            if v.is_finite() && v >= 0.0 {
                Ok(v)
            } else {
                Err(err(
                    section,
                    key,
                    format!("[{section}].{key} must be zero or positive, got {v}"),
                ))
            }
        };

        let plant = Plant {
            inertia: positive("plant", "inertia", raw.plant.inertia)?,
            damping: non_negative("plant", "damping", raw.plant.damping)?,
        };

        let c = &raw.controller;
        let period = positive("controller", "period", c.period)?;
        if period > 1.0 {
            return Err(err("controller", "period", format!("[controller].period is in seconds; {period} s is not a control period (at most 1 s)")));
        }
        if c.memory == 0 || c.memory > MAX_MEMORY {
            return Err(err(
                "controller",
                "memory",
                format!(
                    "[controller].memory must be 1 … {MAX_MEMORY} taps, got {}",
                    c.memory
                ),
            ));
        }
        let torque_limit = match c.torque_limit {
            Some(v) => Some(positive("controller", "torque_limit", v)?),
            None => None,
        };

        let all: [(&str, Option<f64>); 9] = [
            ("kp", c.kp),
            ("ki", c.ki),
            ("kd", c.kd),
            ("khi", c.khi),
            ("khd", c.khd),
            ("kfi", c.kfi),
            ("kfd", c.kfd),
            ("lambda", c.lambda),
            ("mu", c.mu),
        ];
        let (used, tunable): (&[&str], bool) = match c.law.as_str() {
            "pid" => (&["kp", "ki", "kd"], false),
            "piidd" => (&["kp", "ki", "khi", "kd", "khd"], true),
            "pilambdadmu" => (&["kp", "kfi", "kfd", "lambda", "mu"], false),
            other => {
                return Err(err("controller", "law", format!("[controller].law must be \"pid\", \"pilambdadmu\" or \"piidd\", got \"{other}\"")))
            }
        };
        for (name, value) in all {
            if value.is_some() && !used.contains(&name) {
                return Err(err(
                    "controller",
                    name,
                    format!(
                        "[controller].{name} is not a gain of law \"{}\" (it takes {})",
                        c.law,
                        used.join(", ")
                    ),
                ));
            }
            if let Some(v) = value {
                non_negative("controller", name, v)?;
            }
        }
        let get = |name: &str| -> Result<f64, ConfigError> {
            all.iter()
                .find(|(n, _)| *n == name)
                .and_then(|(_, v)| *v)
                .ok_or_else(|| {
                    err(
                        "controller",
                        name,
                        format!("[controller].{name} is required by law \"{}\"", c.law),
                    )
                })
        };

        let tune = match (&c.tune, tunable) {
            (Some(_), false) => {
                return Err(err(
                    "controller.tune",
                    "rho",
                    format!(
                        "[controller.tune] derives piidd gains; law \"{}\" cannot use it",
                        c.law
                    ),
                ))
            }
            (Some(t), true) => {
                if let Some((name, _)) = all[..5].iter().find(|(_, v)| v.is_some()) {
                    return Err(err("controller", name, format!("[controller].{name} is given while [controller.tune] derives the gains: keep one of the two")));
                }
                Some(TuneSpec {
                    pid: PidGains {
                        kp: positive("controller.tune", "kp", t.kp)?,
                        ki: positive("controller.tune", "ki", t.ki)?,
                        kd: positive("controller.tune", "kd", t.kd)?,
                    },
                    rho: t.rho,
                    criterion: t.criterion,
                })
            }
            (None, _) => None,
        };

        let gains = match (c.law.as_str(), tune) {
            ("piidd", Some(spec)) => {
                Gains::Piidd(crate::control::tuning::tune(&spec).map_err(|e| {
                    err("controller.tune", "rho", format!("[controller.tune]: {e}"))
                })?)
            }
            ("pid", _) => Gains::Pid(PidGains {
                kp: get("kp")?,
                ki: get("ki")?,
                kd: get("kd")?,
            }),
            ("piidd", None) => Gains::Piidd(PiiddGains {
                kp: get("kp")?,
                ki: get("ki")?,
                khi: get("khi")?,
                kd: get("kd")?,
                khd: get("khd")?,
            }),
            _ => {
                let g = PiLambdaDMuGains {
                    kp: get("kp")?,
                    kfi: get("kfi")?,
                    kfd: get("kfd")?,
                    lambda: get("lambda")?,
                    mu: get("mu")?,
                };
                for (name, v) in [("lambda", g.lambda), ("mu", g.mu)] {
                    if !(v > 0.0 && v <= 2.0) {
                        return Err(err(
                            "controller",
                            name,
                            format!("[controller].{name} is a fractional order in (0, 2], got {v}"),
                        ));
                    }
                }
                Gains::PiLambdaDMu(g)
            }
        };

        let trajectory = match &raw.trajectory {
            None => None,
            Some(t) => {
                if t.kind != "trapezoid" {
                    return Err(err(
                        "trajectory",
                        "kind",
                        format!(
                            "[trajectory].kind must be \"trapezoid\", got \"{}\"",
                            t.kind
                        ),
                    ));
                }
                Some(TrajectoryConfig {
                    accel: positive("trajectory", "accel", t.accel)?,
                    speed: positive("trajectory", "speed", t.speed)?,
                    distance: {
                        if !t.distance.is_finite() {
                            return Err(err(
                                "trajectory",
                                "distance",
                                format!("[trajectory].distance must be finite, got {}", t.distance),
                            ));
                        }
                        t.distance
                    },
                })
            }
        };

        let horizon = positive("sim", "horizon", raw.sim.horizon)?;
        if horizon / period > 1e9 {
            return Err(err(
                "sim",
                "horizon",
                format!("[sim].horizon {horizon} s is more than 10⁹ periods"),
            ));
        }

        let d = &raw.drive;
        let drive = DriveConfig {
            rated_torque: positive("drive", "rated_torque", d.rated_torque)?,
            counts_per_rev: if d.counts_per_rev == 0 {
                return Err(err(
                    "drive",
                    "counts_per_rev",
                    "[drive].counts_per_rev must be positive".into(),
                ));
            } else {
                d.counts_per_rev
            },
            torque_apply: d.torque_apply,
            node_id: d.node_id,
            interface: IfName::new(&d.interface).ok_or_else(|| {
                err(
                    "drive",
                    "interface",
                    format!(
                        "[drive].interface must be a network interface name (1…15 letters, digits, _ - .), got {:?}",
                        d.interface
                    ),
                )
            })?,
            host_node_id: d.host_node_id,
            sdo_timeout: std::time::Duration::from_millis(d.sdo_timeout_ms),
            boot_timeout: std::time::Duration::from_millis(d.boot_timeout_ms),
            heartbeat_ms: d.heartbeat_ms,
            host_heartbeat_ms: d.host_heartbeat_ms,
            heartbeat_timeout_factor: d.heartbeat_timeout_factor,
            tpdo_timeout: match d.tpdo_timeout_us {
                Some(us) => std::time::Duration::from_micros(us),
                None => std::time::Duration::from_secs_f64(period / 3.0),
            },
            tpdo_missing_limit: d.tpdo_missing_limit,
            enable_timeout: std::time::Duration::from_millis(d.enable_timeout_ms),
            lockstep: d.lockstep,
        };
        for (key, id) in [
            ("node_id", drive.node_id),
            ("host_node_id", drive.host_node_id),
        ] {
            if !(1..=127).contains(&id) {
                return Err(err(
                    "drive",
                    key,
                    format!("[drive].{key} must be a CANopen node ID 1…127, got {id}"),
                ));
            }
        }
        if drive.node_id == drive.host_node_id {
            return Err(err(
                "drive",
                "host_node_id",
                format!(
                    "[drive].host_node_id must differ from [drive].node_id ({})",
                    drive.node_id
                ),
            ));
        }
        for (key, v) in [
            ("sdo_timeout_ms", d.sdo_timeout_ms),
            ("boot_timeout_ms", d.boot_timeout_ms),
            ("enable_timeout_ms", d.enable_timeout_ms),
            ("heartbeat_ms", u64::from(d.heartbeat_ms)),
            ("host_heartbeat_ms", u64::from(d.host_heartbeat_ms)),
            (
                "heartbeat_timeout_factor",
                u64::from(d.heartbeat_timeout_factor),
            ),
            ("tpdo_missing_limit", u64::from(d.tpdo_missing_limit)),
        ] {
            if v == 0 {
                return Err(err("drive", key, format!("[drive].{key} must be positive")));
            }
        }
        for (key, ms) in [
            ("heartbeat_ms", d.heartbeat_ms),
            ("host_heartbeat_ms", d.host_heartbeat_ms),
        ] {
            if u32::from(ms) * u32::from(d.heartbeat_timeout_factor) > 0xFFFF {
                return Err(err(
                    "drive",
                    key,
                    format!(
                        "[drive].{key} × heartbeat_timeout_factor = {} ms exceeds the 65535 ms a heartbeat consumer (0x1016) holds",
                        u32::from(ms) * u32::from(d.heartbeat_timeout_factor)
                    ),
                ));
            }
        }
        if drive.lockstep {
            if drive.tpdo_timeout.is_zero()
                || drive.tpdo_timeout > std::time::Duration::from_secs(1)
            {
                return Err(err(
                    "drive",
                    "tpdo_timeout_us",
                    format!(
                        "[drive].tpdo_timeout_us must be positive and at most 1 s with lockstep = true, got {} µs",
                        drive.tpdo_timeout.as_micros()
                    ),
                ));
            }
        } else if drive.tpdo_timeout.is_zero() || drive.tpdo_timeout.as_secs_f64() >= period {
            return Err(err(
                "drive",
                "tpdo_timeout_us",
                format!(
                    "[drive].tpdo_timeout_us must be positive and shorter than the period ({} µs), got {} µs (only a lockstep simulation, [drive].lockstep = true, may wait longer)",
                    (period * 1e6).round(),
                    drive.tpdo_timeout.as_micros()
                ),
            ));
        }

        let dm = &raw.daemon;
        let base = path.parent().unwrap_or(Path::new(""));
        let resolve = |key: &str, p: &Path| {
            if p.as_os_str().is_empty() {
                Err(err(
                    "daemon",
                    key,
                    format!("[daemon].{key} must not be empty"),
                ))
            } else {
                Ok(base.join(p))
            }
        };
        let daemon = DaemonConfig {
            socket: resolve("socket", &dm.socket)?,
            records: resolve("records", &dm.records)?,
            log_level: if LOG_LEVELS.contains(&dm.log_level.as_str()) {
                dm.log_level.clone()
            } else {
                return Err(err(
                    "daemon",
                    "log_level",
                    format!(
                        "[daemon].log_level must be one of {}, got \"{}\"",
                        LOG_LEVELS.join(", "),
                        dm.log_level
                    ),
                ));
            },
        };

        let rt = RtSection {
            priority: if (1..=99).contains(&raw.rt.priority) {
                raw.rt.priority
            } else {
                return Err(err(
                    "rt",
                    "priority",
                    format!(
                        "[rt].priority is a SCHED_FIFO priority, 1 … 99, got {}",
                        raw.rt.priority
                    ),
                ));
            },
            cpu: raw.rt.cpu,
            require_realtime: raw.rt.require_realtime,
        };
        let sf = &raw.safety;
        let safety = SafetySection {
            following_error_limit: positive(
                "safety",
                "following_error_limit",
                sf.following_error_limit,
            )?,
            max_speed: positive("safety", "max_speed", sf.max_speed)?,
            overrun_limit: if sf.overrun_limit == 0 {
                return Err(err(
                    "safety",
                    "overrun_limit",
                    "[safety].overrun_limit must be at least 1".into(),
                ));
            } else {
                sf.overrun_limit
            },
        };

        Ok(Config {
            path: path.to_owned(),
            plant,
            controller: ControllerConfig {
                gains,
                period,
                memory: c.memory,
                torque_limit,
                tune,
            },
            trajectory,
            horizon,
            drive,
            daemon,
            rt,
            safety,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const PID: &str = r#"
[plant]
inertia = 1.04e-3
damping = 1.45e-3

[controller]
law = "pid"
period = 0.006
kp = 0.25
ki = 0.005
kd = 0.035

[trajectory]
accel = 500.0
speed = 100.0
distance = 80.0
"#;

    fn parse(s: &str) -> Result<Config, ConfigError> {
        Config::parse(s, Path::new("test.toml"))
    }

    #[test]
    fn rt_and_safety_defaults_and_ranges() {
        let c = parse(PID).unwrap();
        assert_eq!(
            c.rt,
            RtSection {
                priority: 80,
                cpu: None,
                require_realtime: false
            }
        );
        assert_eq!(c.safety.overrun_limit, 5);
        let e = parse(&format!("{PID}\n[rt]\npriority = 100\n")).unwrap_err();
        assert!(e.message.contains("1 … 99"), "{}", e.message);
        let e = parse(&format!("{PID}\n[safety]\nmax_speed = -1.0\n")).unwrap_err();
        assert!(e.message.contains("max_speed"), "{}", e.message);
    }

    #[test]
    fn pid_preset_parses_with_defaults() {
        let c = parse(PID).unwrap();
        assert_eq!(
            c.controller.gains,
            Gains::Pid(PidGains {
                kp: 0.25,
                ki: 0.005,
                kd: 0.035
            })
        );
        assert_eq!(c.controller.memory, 6);
        assert_eq!(c.horizon, 2.0);
        assert_eq!(c.drive.counts_per_rev, 1 << 20);
    }

    #[test]
    fn unknown_key_names_file_line_and_key() {
        let text = PID.replace("kd = 0.035", "kd = 0.035\nkdd = 1.0");
        let e = parse(&text).unwrap_err();
        let shown = e.to_string();
        assert!(shown.starts_with("test.toml:12:"), "{shown}");
        assert!(shown.contains("kdd"), "{shown}");
    }

    #[test]
    fn gain_of_another_law_is_refused_not_ignored() {
        let text = PID.replace("kd = 0.035", "kd = 0.035\nkhd = 0.2");
        let e = parse(&text).unwrap_err();
        assert_eq!(e.line, Some(12));
        assert!(e.message.contains("khd"), "{}", e.message);
    }

    #[test]
    fn negative_inertia_and_millisecond_period_are_refused_with_their_line() {
        let e = parse(&PID.replace("inertia = 1.04e-3", "inertia = -1.0")).unwrap_err();
        assert_eq!(e.line, Some(3));
        let e = parse(&PID.replace("period = 0.006", "period = 6.0")).unwrap_err();
        assert_eq!(e.line, Some(8));
        assert!(e.message.contains("seconds"));
    }

    #[test]
    fn daemon_section_defaults_and_relative_paths() {
        let c = Config::parse(PID, Path::new("etc/axis.toml")).unwrap();
        assert_eq!(c.daemon.socket, PathBuf::from(DEFAULT_SOCKET));
        assert_eq!(c.daemon.records, PathBuf::from(DEFAULT_RECORDS));
        assert_eq!(c.daemon.log_level, "info");
        let text = format!("{PID}\n[daemon]\nsocket = \"run/a.sock\"\nlog_level = \"debug\"\n");
        let c = Config::parse(&text, Path::new("etc/axis.toml")).unwrap();
        assert_eq!(c.daemon.socket, PathBuf::from("etc/run/a.sock"));
        assert_eq!(c.daemon.log_level, "debug");
    }

    #[test]
    fn bad_log_level_and_unknown_daemon_key_are_named() {
        let text = format!("{PID}\n[daemon]\nlog_level = \"loud\"\n");
        let e = parse(&text).unwrap_err();
        // PID's lines, the blank line, `[daemon]`, then the key.
        assert_eq!(e.line, Some(PID.lines().count() + 3), "{e}");
        assert!(e.message.contains("log_level"), "{e}");
        let text = format!("{PID}\n[daemon]\nsockett = \"x\"\n");
        let e = parse(&text).unwrap_err();
        assert!(e.to_string().contains("sockett"), "{e}");
    }

    #[test]
    fn drive_link_defaults_and_checks() {
        let c = parse(PID).unwrap();
        assert_eq!(c.drive.node_id, 1);
        assert_eq!(c.drive.host_node_id, 127);
        assert_eq!(c.drive.interface.as_str(), "vcan0");
        assert_eq!(c.drive.heartbeat_ms, 100);
        // A third of the 6 ms period.
        assert_eq!(c.drive.tpdo_timeout, std::time::Duration::from_millis(2));
        let text =
            format!("{PID}\n[drive]\nnode_id = 3\ninterface = \"can1\"\ntpdo_timeout_us = 1500\n");
        let c = parse(&text).unwrap();
        assert_eq!((c.drive.node_id, c.drive.interface.as_str()), (3, "can1"));
        assert_eq!(c.drive.tpdo_timeout, std::time::Duration::from_micros(1500));
        let header = PID.lines().count() + 2;
        let e = parse(&format!("{PID}\n[drive]\nnode_id = 128\n")).unwrap_err();
        assert_eq!(e.line, Some(header + 1), "{e}");
        assert!(e.message.contains("node_id"), "{e}");
        let e = parse(&format!("{PID}\n[drive]\nhost_node_id = 1\n")).unwrap_err();
        assert!(e.message.contains("differ"), "{e}");
        let e = parse(&format!("{PID}\n[drive]\ntpdo_timeout_us = 6000\n")).unwrap_err();
        assert_eq!(e.line, Some(header + 1), "{e}");
        let e = parse(&format!("{PID}\n[drive]\ninterface = \"a/b\"\n")).unwrap_err();
        assert!(e.message.contains("interface"), "{e}");
        let e = parse(&format!("{PID}\n[drive]\nheartbeat_ms = 30000\n")).unwrap_err();
        assert!(e.message.contains("65535"), "{e}");
        let e = parse(&format!("{PID}\n[drive]\nsdo_timeout = 3\n")).unwrap_err();
        assert!(e.to_string().contains("sdo_timeout"), "{e}");
    }

    #[test]
    fn missing_gain_is_named() {
        let e = parse(&PID.replace("ki = 0.005\n", "")).unwrap_err();
        assert!(e.message.contains("ki is required"), "{}", e.message);
    }
}
