//! The client's side of the daemon's `samples` request: the request line and the reply, parsed
//! strictly (an unknown key is refused, so a change of the wire shape on either side shows at
//! once instead of being half read).
//!
//! `{"cmd":"samples","axis":"NAME","since":K,"max":N}` (axis left out with one axis) is answered by
//! `{"ok":true,"samples":[S…],"next":K2,"dropped":D,"oldest":K0}`, or by `{"ok":false,"error":…}`.
//! This module only parses; it does no I/O.

use serde::Deserialize;
use serde_json::Value;

/// The daemon's sample and state types, as the `samples` reply carries them.
pub use fracaxis::daemon::protocol::WireSample;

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
    fracaxis::daemon::protocol::Request::Samples {
        since: Some(since),
        max: Some(max),
        axis: axis.map(str::to_string),
    }
    .to_line()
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
