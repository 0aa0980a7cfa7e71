//! The control protocol: one JSON object per line over a Unix stream socket.
//!
//! Requests: `{"cmd":"status"}`, `{"cmd":"move","target":RAD}`, `{"cmd":"stop"}`,
//! `{"cmd":"fault-reset"}`, `{"cmd":"gains"}`,
//! `{"cmd":"identify","amplitude":RAD,"duration":S,"record":S}` (all three optional). Each is
//! answered by one line: `{"ok":true}` (move, stop, fault-reset), `{"ok":true,"status":{…}}`,
//! `{"ok":true,"identify":{"amplitude","duration","fade","band","components","crossover",
//! "peak_torque","torque_limit","peak_speed"}}` (the plan, see [`super::excitation`]),
//! `{"ok":true,"gains":{"law":…,"kp":…,…}}`, or `{"ok":false,"error":"…"}` — also for a line that
//! is not valid JSON or not a known request, so a client's mistake never costs it the connection.
//!
//! This module is pure: bytes in, bytes out, through an [`Axis`]. It does no I/O of its own.

use serde::{Deserialize, Serialize};
use serde_json::{json, Value};

use super::axis::{Axis, AxisCommand};
use super::excitation::IdentifySpec;

/// The longest request line accepted, bytes (without the newline).
pub const MAX_LINE: usize = 4096;

/// A request as a client sends it.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(tag = "cmd", rename_all = "kebab-case")]
pub enum Request {
    /// The axis snapshot.
    Status,
    /// Move to `target`, rad.
    Move {
        /// rad
        target: f64,
        /// Keep recording the move for at least this many seconds from its start (its record then
        /// spans the settling after the profile ends, as the paper's metrics over 2 s do).
        #[serde(default, skip_serializing_if = "Option::is_none")]
        record: Option<f64>,
    },
    /// Stop the move and hold.
    Stop,
    /// Clear a fault.
    FaultReset,
    /// The gains in force.
    Gains,
    /// An identification move around the current position (see [`super::excitation`]).
    Identify {
        /// Peak excursion, rad (default: chosen from the torque limit).
        #[serde(default, skip_serializing_if = "Option::is_none")]
        amplitude: Option<f64>,
        /// Duration, s.
        #[serde(default, skip_serializing_if = "Option::is_none")]
        duration: Option<f64>,
        /// Keep recording at least this long from the start, s.
        #[serde(default, skip_serializing_if = "Option::is_none")]
        record: Option<f64>,
    },
}

impl Request {
    /// The request as one line of JSON, newline included.
    pub fn to_line(&self) -> String {
        let mut s = serde_json::to_string(self).expect("a request always serialises");
        s.push('\n');
        s
    }
}

/// The answer to a failed request, as a JSON value.
pub fn error_reply(message: &str) -> Value {
    json!({ "ok": false, "error": message })
}

/// Parse one request line (without its newline).
pub fn parse_request(line: &[u8]) -> Result<Request, String> {
    let text = std::str::from_utf8(line).map_err(|_| "request is not UTF-8".to_string())?;
    let text = text.trim();
    if text.is_empty() {
        return Err(
            "empty request: send one JSON object per line, e.g. {\"cmd\":\"status\"}".into(),
        );
    }
    let value: Value =
        serde_json::from_str(text).map_err(|e| format!("request is not valid JSON: {e}"))?;
    let cmd = value
        .get("cmd")
        .ok_or("request has no \"cmd\" (status, move, stop, fault-reset, gains, identify)")?;
    let cmd = cmd.as_str().ok_or("\"cmd\" must be a string")?.to_string();
    // serde ignores extra keys of unit variants even with deny_unknown_fields: check them here.
    if let Some(object) = value.as_object() {
        let allowed: &[&str] = match cmd.as_str() {
            "move" => &["cmd", "target", "record"],
            "identify" => &["cmd", "amplitude", "duration", "record"],
            _ => &["cmd"],
        };
        if let Some(extra) = object.keys().find(|k| !allowed.contains(&k.as_str())) {
            return Err(format!("unknown key \"{extra}\" in a \"{cmd}\" request"));
        }
    }
    let request: Request = serde_json::from_value(value).map_err(|e| {
        if ["status", "move", "stop", "fault-reset", "gains", "identify"].contains(&cmd.as_str()) {
            format!("bad \"{cmd}\" request: {e}")
        } else {
            format!("unknown cmd \"{cmd}\" (status, move, stop, fault-reset, gains, identify)")
        }
    })?;
    if let Request::Move { target, record } = request {
        if !target.is_finite() {
            return Err(format!("move target must be finite, got {target}"));
        }
        if let Some(r) = record {
            if !(r.is_finite() && (0.0..=3600.0).contains(&r)) {
                return Err(format!("move record must be 0 … 3600 s, got {r}"));
            }
        }
    }
    Ok(request)
}

/// Carry out one request on the axis and build its reply.
pub fn execute(axis: &dyn Axis, request: Request) -> Value {
    let command = |cmd| match axis.command(cmd) {
        Ok(()) => json!({ "ok": true }),
        Err(e) => error_reply(&e.to_string()),
    };
    match request {
        Request::Status => json!({ "ok": true, "status": axis.status() }),
        Request::Gains => json!({ "ok": true, "gains": axis.status().gains }),
        Request::Move { target, record } => command(AxisCommand::Move { target, record }),
        Request::Stop => command(AxisCommand::Stop),
        Request::FaultReset => command(AxisCommand::FaultReset),
        Request::Identify {
            amplitude,
            duration,
            record,
        } => match axis.identify(IdentifySpec {
            amplitude,
            duration,
            record,
        }) {
            Ok(plan) => json!({ "ok": true, "identify": plan }),
            Err(e) => error_reply(&e.to_string()),
        },
    }
}

/// Answer one request line (without its newline): the reply line, newline included.
pub fn answer(axis: &dyn Axis, line: &[u8]) -> String {
    let reply = match parse_request(line) {
        Ok(request) => execute(axis, request),
        Err(message) => error_reply(&message),
    };
    let mut s = reply.to_string();
    s.push('\n');
    s
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::daemon::axis::fake::FakeAxis;
    use crate::daemon::axis::AxisState;

    fn reply(axis: &FakeAxis, line: &str) -> Value {
        let text = answer(axis, line.as_bytes());
        assert!(text.ends_with('\n') && !text[..text.len() - 1].contains('\n'));
        serde_json::from_str(&text).unwrap()
    }

    #[test]
    fn status_carries_the_snapshot() {
        let axis = FakeAxis::new();
        let r = reply(&axis, r#"{"cmd":"status"}"#);
        assert_eq!(r["ok"], true);
        assert_eq!(r["status"]["state"], "holding");
        assert_eq!(r["status"]["position"], 0.5);
        assert_eq!(r["status"]["gains"]["law"], "pid");
        assert_eq!(r["status"]["gains"]["kd"], 0.035);
        assert_eq!(r["status"]["latency"]["p99_us"], 40.0);
    }

    #[test]
    fn move_reaches_the_axis_with_its_target() {
        let axis = FakeAxis::new();
        assert_eq!(
            reply(&axis, r#" {"cmd":"move","target":-80.0} "#),
            json!({"ok":true})
        );
        assert_eq!(
            axis.commands.lock().unwrap()[..],
            [AxisCommand::Move {
                target: -80.0,
                record: None
            }]
        );
        assert_eq!(axis.status().state, AxisState::Moving);
    }

    #[test]
    fn stop_reset_and_gains() {
        let axis = FakeAxis::new();
        assert_eq!(reply(&axis, r#"{"cmd":"stop"}"#)["ok"], true);
        assert_eq!(reply(&axis, r#"{"cmd":"fault-reset"}"#)["ok"], true);
        assert_eq!(
            axis.commands.lock().unwrap()[..],
            [AxisCommand::Stop, AxisCommand::FaultReset]
        );
        let g = reply(&axis, r#"{"cmd":"gains"}"#);
        assert_eq!(
            g,
            json!({"ok":true,"gains":{"law":"pid","kp":0.25,"ki":0.005,"kd":0.035}})
        );
    }

    #[test]
    fn identify_reaches_the_axis_and_its_refusal_is_a_reply() {
        // The fake axis does not run identification moves (the trait's default).
        let axis = FakeAxis::new();
        let r = reply(&axis, r#"{"cmd":"identify","amplitude":0.5,"duration":8}"#);
        assert_eq!(r["ok"], false);
        assert!(
            r["error"].as_str().unwrap().contains("identification"),
            "{r}"
        );
        assert_eq!(
            parse_request(br#"{"cmd":"identify"}"#),
            Ok(Request::Identify {
                amplitude: None,
                duration: None,
                record: None
            })
        );
    }

    #[test]
    fn axis_refusal_becomes_an_error_reply() {
        let axis = FakeAxis::new();
        axis.status.lock().unwrap().state = AxisState::Fault {
            reason: "following error".into(),
        };
        let r = reply(&axis, r#"{"cmd":"move","target":1.0}"#);
        assert_eq!(r["ok"], false);
        assert!(
            r["error"].as_str().unwrap().contains("reset the fault"),
            "{r}"
        );
        assert!(axis.commands.lock().unwrap().is_empty());
    }

    #[test]
    fn malformed_requests_are_answered_with_a_reason() {
        let axis = FakeAxis::new();
        for (line, needle) in [
            ("not json", "not valid JSON"),
            ("", "empty request"),
            (r#"{"target":1}"#, "no \"cmd\""),
            (r#"{"cmd":3}"#, "must be a string"),
            (r#"{"cmd":"jump"}"#, "unknown cmd \"jump\""),
            (r#"{"cmd":"move"}"#, "bad \"move\" request"),
            (r#"{"cmd":"move","target":"far"}"#, "bad \"move\" request"),
            (r#"{"cmd":"stop","force":true}"#, "force"),
            (r#"{"cmd":"identify","target":1}"#, "target"),
            (
                r#"{"cmd":"identify","amplitude":"big"}"#,
                "bad \"identify\"",
            ),
        ] {
            let r = reply(&axis, line);
            assert_eq!(r["ok"], false, "{line}");
            let e = r["error"].as_str().unwrap();
            assert!(e.contains(needle), "{line}: {e}");
        }
        let r = answer(&axis, b"\xff\xfe");
        assert!(r.contains("not UTF-8"), "{r}");
        assert!(axis.commands.lock().unwrap().is_empty());
    }

    #[test]
    fn requests_round_trip_through_their_line_form() {
        for r in [
            Request::Status,
            Request::Move {
                target: 2.5,
                record: None,
            },
            Request::Stop,
            Request::FaultReset,
            Request::Gains,
            Request::Identify {
                amplitude: Some(0.5),
                duration: None,
                record: Some(14.0),
            },
        ] {
            let line = r.to_line();
            assert_eq!(parse_request(line.trim_end().as_bytes()), Ok(r));
        }
        assert_eq!(Request::FaultReset.to_line(), "{\"cmd\":\"fault-reset\"}\n");
    }
}
