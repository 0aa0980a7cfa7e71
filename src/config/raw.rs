//! The configuration's tables as written, for `serde`: every key with its default, unknown keys
//! refused. Nothing here checks a value; [`super::Config::from_raw`] does.

use std::path::PathBuf;

use serde::{Deserialize, Serialize};

use crate::control::Criterion;

/// `[plant]`, the axis model.
#[derive(Debug, Clone, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct RawPlant {
    /// J, kg·m².
    pub inertia: f64,
    /// B, N·m·s/rad.
    pub damping: f64,
    /// δ, s: the torque's transport delay, for the offline analysis and `sim` (default 0; below
    /// `[controller].period`).
    pub transport_delay: Option<f64>,
    /// `[plant.load]`: a load behind a compliant shaft (default: a rigid axis).
    pub load: Option<RawLoad>,
}

/// `[rotor]`: the virtual rotor's own physics, read only by `virtual-rotor` (the daemon and the
/// offline tools ignore it), so the simulated axis can differ from the `[plant]` model.
#[derive(Debug, Clone, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct RawRotor {
    /// J, kg·m² (default: `[plant].inertia`).
    pub inertia: Option<f64>,
    /// B, N·m·s/rad (default: `[plant].damping`).
    pub damping: Option<f64>,
    /// Coulomb friction c, N·m, with stiction at rest while |M| ≤ c (default 0).
    #[serde(default)]
    pub coulomb: f64,
    /// Breakaway torque at rest, N·m, ≥ c (default: c).
    pub stiction: Option<f64>,
    /// −3 dB bandwidth of a first-order current loop, Hz (default: none, the torque follows at once).
    pub current_bandwidth: Option<f64>,
    /// Transport delay of the torque command, s (default 0; below the period).
    #[serde(default)]
    pub transport_delay: f64,
    /// Encoder lines per motor revolution (default: as fine as 0x6064's counts).
    pub encoder_resolution: Option<u32>,
    /// Standard deviation of Gaussian position noise, counts of 0x6064 (default 0).
    #[serde(default)]
    pub encoder_noise: f64,
    /// Seed of the noise (default 1).
    #[serde(default = "default_noise_seed")]
    pub seed: u64,
    /// `[rotor.load]`: a load behind a compliant shaft (default: a rigid rotor).
    pub load: Option<RawLoad>,
}

fn default_noise_seed() -> u64 {
    1
}

/// No `[rotor]` table: the same values as an empty one (seed 1, not 0).
impl Default for RawRotor {
    fn default() -> Self {
        Self {
            inertia: None,
            damping: None,
            coulomb: 0.0,
            stiction: None,
            current_bandwidth: None,
            transport_delay: 0.0,
            encoder_resolution: None,
            encoder_noise: 0.0,
            seed: default_noise_seed(),
            load: None,
        }
    }
}

/// `[rotor.load]` or `[plant.load]` as written.
#[derive(Debug, Clone, Copy, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct RawLoad {
    /// J_l, kg·m²: the part of the axis's inertia (`[rotor]`'s or `[plant]`'s) beyond the shaft.
    pub inertia: f64,
    /// k, N·m/rad.
    pub stiffness: f64,
    /// The shaft's damping, N·m·s/rad (default 0).
    #[serde(default)]
    pub damping: f64,
}

/// `[controller]` as written.
#[derive(Debug, Clone, PartialEq, Deserialize, Serialize)]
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
    /// `[controller.filter]`
    pub filter: Option<RawFilter>,
}

/// `[controller.filter]` as written: torque filters after the law.
#[derive(Debug, Clone, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct RawFilter {
    /// `notch = [{ frequency, depth, width | q }, …]`
    #[serde(default)]
    pub notch: Vec<RawNotch>,
    /// A first-order low-pass's corner, Hz.
    pub lowpass: Option<f64>,
}

/// One notch of `[controller.filter].notch` as written.
#[derive(Debug, Clone, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct RawNotch {
    /// The centre frequency, Hz.
    pub frequency: f64,
    /// The gain at the centre, dB (< 0).
    pub depth: f64,
    /// The width between the half-depth points, Hz (or `q`).
    pub width: Option<f64>,
    /// The quality factor frequency/width (or `width`).
    pub q: Option<f64>,
}

fn default_memory() -> usize {
    6
}

/// `[controller.tune]` as written.
#[derive(Debug, Clone, PartialEq, Deserialize, Serialize)]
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
#[derive(Debug, Clone, PartialEq, Deserialize, Serialize)]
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
#[derive(Debug, Clone, PartialEq, Deserialize, Serialize)]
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
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize, Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum TorqueApply {
    /// As soon as the RPDO arrives (the paper's DTS: M_k acts from instant k).
    OnReceipt,
    /// At the next SYNC (M_k acts from instant k+1: one period of delay).
    NextSync,
}

/// `[drive]` as written.
#[derive(Debug, Clone, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct RawDrive {
    /// N·m (0x6076 holds mN·m).
    #[serde(default = "default_rated_torque")]
    pub rated_torque: f64,
    /// Counts of 0x6064 per revolution of the load, for the virtual rotor and the simulation; the
    /// daemon uses what the drive's factor group (0x608F, 0x6091, 0x6092, 0x60A8) gives.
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
    /// The 0x1018:1 vendor ID the drive must report before anything is written to it.
    #[serde(default)]
    pub vendor_id: Option<u32>,
    /// The 0x1018:2 product code the drive must report before anything is written to it.
    #[serde(default)]
    pub product_code: Option<u32>,
    /// Write 0x1006 (communication cycle period) and 0x60C2 (interpolation time period) from
    /// `[controller].period` at bring-up.
    #[serde(default = "default_write_cycle_period")]
    pub write_cycle_period: bool,
    /// 0x607E: "normal" or "reversed" (position and velocity polarity).
    #[serde(default)]
    pub polarity: Polarity,
    /// `[[drive.sdo]]`: extra writes at bring-up, in file order.
    #[serde(default)]
    pub sdo: Vec<RawSdoWrite>,
    /// N·m: written to the drive's 0x6072 (per mille of its rated torque 0x6076) at bring-up;
    /// none: 0x6072 is read from the drive (or the rated torque where it has none).
    #[serde(default)]
    pub max_torque: Option<f64>,
    /// Map TPDO2 = velocity actual 0x606C + torque actual 0x6077 (every SYNC) at bring-up and
    /// record them; false: TPDO2 is left as the drive has it and not read.
    #[serde(default = "default_feedback")]
    pub feedback: bool,
    /// CiA 402 homing at bring-up with this method (0x6098): 35 or 37, "homing on the current
    /// position"; none: no drive homing (`ctl home` still sets the host-side zero).
    #[serde(default)]
    pub homing_method: Option<i64>,
    /// Longest wait for the drive to report homing attained (statusword bit 12), ms.
    #[serde(default = "default_homing_timeout_ms")]
    pub homing_timeout_ms: u64,
}

fn default_write_cycle_period() -> bool {
    true
}
fn default_feedback() -> bool {
    true
}
fn default_homing_timeout_ms() -> u64 {
    2000
}

/// `[drive].polarity`: the sense of the drive's position and velocity (object 0x607E).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Deserialize, Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum Polarity {
    /// 0x607E = 0.
    #[default]
    Normal,
    /// 0x607E = 0xC0: position and velocity (and, with them, torque) reversed in the drive.
    Reversed,
}

/// One `[[drive.sdo]]` as written; the spans give the lines of errors.
#[derive(Debug, Clone, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct RawSdoWrite {
    /// Object index, 0x0000…0xFFFF.
    pub index: toml::Spanned<i64>,
    /// Sub-index, 0…255.
    pub sub: toml::Spanned<i64>,
    /// "u8" | "u16" | "u32" | "i8" | "i16" | "i32".
    #[serde(rename = "type")]
    pub kind: toml::Spanned<String>,
    /// The value, within the type's range.
    pub value: toml::Spanned<i64>,
    /// Why it is written.
    #[serde(default)]
    pub note: Option<toml::Spanned<String>>,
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
            vendor_id: None,
            product_code: None,
            write_cycle_period: default_write_cycle_period(),
            polarity: Polarity::Normal,
            sdo: Vec::new(),
            max_torque: None,
            feedback: default_feedback(),
            homing_method: None,
            homing_timeout_ms: default_homing_timeout_ms(),
        }
    }
}

/// The whole file as written.
#[derive(Debug, Clone, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct RawConfig {
    /// The controller's name in legends and tables (a top-level key, before the first table).
    pub name: Option<String>,
    /// Optional: only the commands that need the loop (sim, bode's loop part, stability, the
    /// daemon, the virtual rotor) require it.
    pub plant: Option<RawPlant>,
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
    #[allow(missing_docs)]
    #[serde(default)]
    pub rotor: RawRotor,
    #[allow(missing_docs)]
    #[serde(default)]
    pub bus: RawBus,
}

/// The bit rates of CiA 301 (bit/s) that `[bus].bitrate` accepts.
pub const BITRATES: [u32; 8] = [
    10_000, 20_000, 50_000, 125_000, 250_000, 500_000, 800_000, 1_000_000,
];

/// `[bus]` as written: the CAN bus that all axes share.
#[derive(Debug, Clone, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct RawBus {
    /// bit/s, one of [`BITRATES`].
    #[serde(default = "default_bitrate")]
    pub bitrate: u32,
    /// The largest share of the bus the cyclic traffic may take, 0 < max_load ≤ 1.
    #[serde(default = "default_max_load")]
    pub max_load: f64,
}

fn default_bitrate() -> u32 {
    1_000_000
}
fn default_max_load() -> f64 {
    0.70
}

impl Default for RawBus {
    fn default() -> Self {
        Self {
            bitrate: default_bitrate(),
            max_load: default_max_load(),
        }
    }
}

/// `[rt]` as written: the real-time thread.
#[derive(Debug, Clone, PartialEq, Deserialize, Serialize)]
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
    /// Run the loop every `slowdown` periods of wall time, against a virtual rotor whose physics
    /// run as many times slower (simulations only; default 1).
    #[serde(default = "default_slowdown")]
    pub slowdown: u32,
    /// Hold a `/dev/cpu_dma_latency` request of this many µs while the loop runs (0: keep the
    /// CPUs out of deep idle states, as cyclictest does); default none.
    pub cpu_dma_latency_us: Option<u32>,
}

fn default_slowdown() -> u32 {
    1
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
            slowdown: default_slowdown(),
            cpu_dma_latency_us: None,
        }
    }
}

/// `[safety]` as written: the supervision of the loop.
#[derive(Debug, Clone, PartialEq, Deserialize, Serialize)]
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
    /// The largest peak sensitivity M_s of the sampled loop that the gain gate accepts.
    #[serde(default = "default_max_sensitivity")]
    pub max_sensitivity: f64,
    /// rad/s²: the largest acceleration of a planned move (none: no limit beyond `[trajectory]`).
    #[serde(default)]
    pub max_accel: Option<f64>,
    /// rad: the soft travel limit below (none: no limit).
    #[serde(default)]
    pub min_position: Option<f64>,
    /// rad: the soft travel limit above (none: no limit).
    #[serde(default)]
    pub max_position: Option<f64>,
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
fn default_max_sensitivity() -> f64 {
    2.0
}

impl Default for RawSafety {
    fn default() -> Self {
        Self {
            following_error_limit: default_following_error_limit(),
            max_speed: default_max_speed(),
            overrun_limit: default_overrun_limit(),
            max_sensitivity: default_max_sensitivity(),
            max_accel: None,
            min_position: None,
            max_position: None,
        }
    }
}

/// Where the daemon listens when `[daemon].socket` is not given.
pub const DEFAULT_SOCKET: &str = "/run/fracaxis/fracaxis.sock";
/// Where the daemon writes move records when `[daemon].records` is not given.
pub const DEFAULT_RECORDS: &str = "/var/lib/fracaxis/records";
/// Where the daemon keeps its state (the axes' zeros, `ctl home`) unless `[daemon].state` says.
pub const DEFAULT_STATE: &str = "/var/lib/fracaxis/state";
/// The log levels `[daemon].log_level` accepts.
pub const LOG_LEVELS: [&str; 6] = ["off", "error", "warn", "info", "debug", "trace"];

/// `[daemon]` as written: the services around the loop.
#[derive(Debug, Clone, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct RawDaemon {
    /// The control socket's path.
    #[serde(default = "default_socket")]
    pub socket: PathBuf,
    /// The directory of move records.
    #[serde(default = "default_records")]
    pub records: PathBuf,
    /// The directory of the daemon's state: each axis' zero (`ctl home`), kept across restarts.
    #[serde(default = "default_state")]
    pub state: PathBuf,
    /// One of [`LOG_LEVELS`]; `RUST_LOG` overrides it.
    #[serde(default = "default_log_level")]
    pub log_level: String,
    /// What a fault of one axis does to the others: "stop-all" (default) or "this-axis".
    #[serde(default = "default_fault_policy")]
    pub fault_policy: String,
    /// The flight recorder keeps this many seconds before each fault.
    #[serde(default = "default_flight_pre")]
    pub flight_pre: f64,
    /// … and this many after it.
    #[serde(default = "default_flight_post")]
    pub flight_post: f64,
    /// A move deviating from its prediction by more than this, %, three moves in a row, is
    /// warned of ([`crate::daemon::prediction`]).
    #[serde(default = "default_model_drift_pct")]
    pub model_drift_pct: f64,
}

/// `[daemon].flight_pre` when not given, s.
pub const DEFAULT_FLIGHT_PRE: f64 = 2.0;
/// `[daemon].flight_post` when not given, s.
pub const DEFAULT_FLIGHT_POST: f64 = 0.5;
/// `[daemon].model_drift_pct` when not given, %.
pub const DEFAULT_MODEL_DRIFT_PCT: f64 = 20.0;
/// The longest `[daemon].flight_pre` or `flight_post`, s (the services keep this much and more of
/// every axis' samples in memory).
pub const MAX_FLIGHT_SPAN: f64 = 60.0;

fn default_flight_pre() -> f64 {
    DEFAULT_FLIGHT_PRE
}
fn default_flight_post() -> f64 {
    DEFAULT_FLIGHT_POST
}
fn default_model_drift_pct() -> f64 {
    DEFAULT_MODEL_DRIFT_PCT
}

fn default_fault_policy() -> String {
    "stop-all".into()
}

fn default_socket() -> PathBuf {
    DEFAULT_SOCKET.into()
}
fn default_records() -> PathBuf {
    DEFAULT_RECORDS.into()
}
fn default_state() -> PathBuf {
    DEFAULT_STATE.into()
}
fn default_log_level() -> String {
    "info".into()
}

impl Default for RawDaemon {
    fn default() -> Self {
        Self {
            socket: default_socket(),
            records: default_records(),
            state: default_state(),
            log_level: default_log_level(),
            fault_policy: default_fault_policy(),
            flight_pre: default_flight_pre(),
            flight_post: default_flight_post(),
            model_drift_pct: default_model_drift_pct(),
        }
    }
}

/// The key written at byte `offset` of the TOML text `source`, as `[table].key` (`key` at the top
/// level), for a parse error whose own message names no key ("invalid type: …, expected f64",
/// "duplicate key"). The key is the one whose `key = value` line holds the offset (or, for a
/// value spread over several lines, the nearest such line before it), its table the nearest
/// `[table]` / `[[table]]` header before that. `None` on a header line or before any key.
pub(super) fn key_at(source: &str, offset: usize) -> Option<String> {
    let mut end = offset.min(source.len());
    while !source.is_char_boundary(end) {
        end -= 1;
    }
    let before = &source[..end];
    let line_start = before.rfind('\n').map_or(0, |i| i + 1);
    let line_end = source[line_start..]
        .find('\n')
        .map_or(source.len(), |i| line_start + i);
    let upto = &source[..line_end];
    let mut key = None;
    let mut table = None;
    for line in upto.lines().rev() {
        let t = line.trim_start();
        if t.starts_with('[') {
            // A header line itself names no key.
            key.as_ref()?;
            let name = t.trim_start_matches('[');
            table = name.split(']').next().map(|n| n.trim().to_string());
            break;
        }
        if key.is_none() && !t.starts_with('#') {
            if let Some((k, _)) = t.split_once('=') {
                key = Some(k.trim().trim_matches('"').trim_matches('\'').to_string());
            }
        }
    }
    let key = key?;
    Some(match table {
        Some(t) => format!("[{t}].{key}"),
        None => key,
    })
}

/// A TOML parse error's message with the key it is about in front ([`key_at`]).
pub(super) fn name_key(
    source: &str,
    span: Option<std::ops::Range<usize>>,
    message: &str,
) -> String {
    match span.and_then(|s| key_at(source, s.start)) {
        Some(key) => format!("{key}: {message}"),
        None => message.to_string(),
    }
}

#[cfg(test)]
mod key_at_tests {
    use super::key_at;

    #[test]
    fn names_the_key_and_its_table() {
        let src =
            "top = 1\n[controller]\nlaw = \"pid\"\nmemory = 2.5\n[[axis]]\nname = [\n  1,\n]\n";
        let at = |needle: &str| key_at(src, src.find(needle).unwrap());
        assert_eq!(at("1\n"), Some("top".into()));
        assert_eq!(at("2.5"), Some("[controller].memory".into()));
        assert_eq!(at("memory"), Some("[controller].memory".into()));
        assert_eq!(at("  1,"), Some("[axis].name".into()));
        assert_eq!(at("[[axis]]"), None);
    }
}
