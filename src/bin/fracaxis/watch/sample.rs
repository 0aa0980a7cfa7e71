//! The client's side of the daemon's `samples` request: the request line and the reply, parsed
//! strictly (an unknown key is refused, so a change of the wire shape on either side shows at
//! once instead of being half read).
//!
//! `{"cmd":"samples","axis":"NAME","since":K,"max":N}` (axis left out with one axis) is answered by
//! `{"ok":true,"samples":[S…],"next":K2,"dropped":D,"oldest":K0}`, or by `{"ok":false,"error":…}`.
//! This module only parses; it does no I/O.

use serde::Deserialize;
use serde_json::{json, Value};

/// What the servo was doing in a sample's cycle.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum WireState {
    /// Holding a constant reference.
    Holding,
    /// Following a planned move.
    Moving,
    /// Braking the reference to a stop.
    Stopping,
    /// Torque off until a fault reset.
    Fault,
}

impl WireState {
    /// The word the daemon sends.
    pub fn word(self) -> &'static str {
        match self {
            WireState::Holding => "holding",
            WireState::Moving => "moving",
            WireState::Stopping => "stopping",
            WireState::Fault => "fault",
        }
    }
}

/// One control cycle as the daemon reports it (the daemon's `WireSample`, key for key).
#[derive(Debug, Clone, Copy, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct WireSample {
    /// Cycle index.
    pub k: u64,
    /// Time since the loop's first cycle, s.
    pub t: f64,
    /// θ_ref, rad.
    pub theta_ref: f64,
    /// θ, rad.
    pub theta: f64,
    /// e = θ_ref − θ, rad.
    pub e: f64,
    /// M commanded after the limits, N·m.
    pub m: f64,
    /// M as the law computed it, before the limits, N·m.
    pub m_law: f64,
    /// The drive's torque actual (0x6077), N·m, where mapped.
    pub torque_actual: Option<f64>,
    /// The drive's velocity actual (0x606C), rad/s, where mapped.
    pub velocity_actual: Option<f64>,
    /// How late the cycle woke against its deadline, µs.
    pub latency_us: f64,
    /// The law was at the host torque limit.
    pub saturated: bool,
    /// The drive reported its internal limit (statusword bit 11).
    pub drive_limit: bool,
    /// The cycle's TPDO did not arrive in time (a missed exchange).
    pub missed: bool,
    /// The servo's state after the cycle.
    pub state: WireState,
}

/// The reply to `samples`.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SamplesReply {
    /// Always true here (a refusal is [`SamplesError::Refused`]).
    pub ok: bool,
    /// The samples from `since` on, in order.
    pub samples: Vec<WireSample>,
    /// The `since` to ask with next.
    pub next: u64,
    /// Samples lost since the daemon started (its ring was full).
    pub dropped: u64,
    /// The oldest cycle index the daemon still holds.
    pub oldest: u64,
}

/// Why a `samples` reply could not be used.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum SamplesError {
    /// The daemon answered `{"ok":false,"error":…}`.
    #[error("the daemon refused samples: {0}")]
    Refused(String),
    /// The reply is not in the documented shape.
    #[error("unexpected samples reply ({0})")]
    Shape(String),
}

/// The request line (newline included): samples of `axis` (None with one axis) from cycle
/// `since` on, at most `max`.
pub fn request_line(axis: Option<&str>, since: u64, max: usize) -> String {
    let mut v = json!({ "cmd": "samples", "since": since, "max": max });
    if let Some(a) = axis {
        v["axis"] = json!(a);
    }
    let mut s = v.to_string();
    s.push('\n');
    s
}

/// Parse one reply line.
pub fn parse_reply(line: &str) -> Result<SamplesReply, SamplesError> {
    let v: Value = serde_json::from_str(line).map_err(|e| SamplesError::Shape(e.to_string()))?;
    if v.get("ok") == Some(&Value::Bool(false)) {
        let why = v["error"].as_str().unwrap_or("no reason given");
        return Err(SamplesError::Refused(why.to_string()));
    }
    let r: SamplesReply =
        serde_json::from_value(v).map_err(|e| SamplesError::Shape(e.to_string()))?;
    if !r.ok {
        return Err(SamplesError::Shape("\"ok\" is not true".into()));
    }
    Ok(r)
}
