//! The control protocol: one JSON object per line over a Unix stream socket.
//!
//! Requests: `{"cmd":"status"}`, `{"cmd":"move","target":RAD}`, `{"cmd":"stop"}`,
//! `{"cmd":"fault-reset"}`, `{"cmd":"gains"}`,
//! `{"cmd":"identify","amplitude":RAD,"duration":S,"record":S,"excite":"reference"|"torque",
//! "band":[W1,W2]}` (all optional; with `"excite":"torque"` the amplitude is in N·m, added to
//! the torque command while the reference holds — `ctl bode --excite torque`),
//! `{"cmd":"samples","since":K,"max":N}` (the services' ring of the axis' last cycles, see
//! [`WireSample`]; `since` default 0, `max` default 1000, at most 5000),
//! `{"cmd":"reload"}` (the whole file, as SIGHUP; answered when the review ends:
//! `{"ok":true,"reload":{"applied":…,"axes":[{"axis","verdict","reason","gains","margins"}]}}`),
//! `{"cmd":"trial","gains":{"law":…,…},"excite","amplitude","duration","band"}` (proposed gains
//! for one excitation, then the running ones again; two reply lines: [`crate::daemon::trial`]).
//! Each but `reload` takes an optional `"axis":"NAME"`; with several axes, `status` without one answers for all
//! (`{"ok":true,"axes":{"a":{…},"b":{…}}}`), `stop` and `fault-reset` without one act on all,
//! and the others need one. Moves of several axes begun in one cycle:
//! `{"cmd":"move","targets":{"a":10,"b":20},"together":true,"record":S}` (with `together` each
//! is slowed to end with the longest). Each is answered by one line: `{"ok":true}` (move, stop,
//! fault-reset), `{"ok":true,"status":{…}}`,
//! `{"ok":true,"identify":{"amplitude","duration","fade","band","components","crossover",
//! "peak_torque","torque_limit","peak_speed","excite","excursion"}}` (the plan, see [`crate::axis::excitation`]),
//! `{"ok":true,"gains":{"law":…,"kp":…,…}}`,
//! `{"ok":true,"samples":[S…],"next":K2,"dropped":D,"oldest":K0}` (the samples with `k >= since`,
//! oldest first; `next` the `k` to ask for next; `dropped` the telemetry the RT side's queue
//! dropped since start; `oldest` the oldest `k` the ring holds), or `{"ok":false,"error":"…"}` — also for a line that
//! is not valid JSON or not a known request, so a client's mistake never costs it the connection.
//! While a review of the configuration file runs (SIGHUP), the replies to `status` and `gains` —
//! whose gains may change when it ends — carry `"reload":"in progress"` (see
//! [`ReloadStatus::describe`]); without a review they have no `reload` key.
//!
//! This module is pure: bytes in, bytes out, through an [`AxisSet`]. It does no I/O of its own.

use std::collections::BTreeMap;

use serde::{Deserialize, Serialize};
use serde_json::{json, Value};

use crate::axis::excitation::{Excite, IdentifySpec};
use crate::axis::service::{AxisCommand, AxisError, AxisSet, SampleWindow};
use crate::axis::CycleSample;
use crate::control::{FilterSpec, Gains};
use crate::daemon::reload::ReloadStatus;
use crate::daemon::scope::{ScopeSpec, Trigger};
use crate::daemon::trial::TrialSpec;
use crate::servo::ServoState;

/// The longest request line accepted, bytes (without the newline).
pub const MAX_LINE: usize = 4096;

/// A request as a client sends it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
/// Its variants' names are the commands ([`commands`]); each refuses a key it does not have.
#[serde(tag = "cmd", rename_all = "kebab-case", deny_unknown_fields)]
pub enum Request {
    /// The axis snapshot (all axes' without `axis`, when there are several).
    Status {
        /// The axis, by name.
        #[serde(default, skip_serializing_if = "Option::is_none")]
        axis: Option<String>,
    },
    /// Move to `target`, rad; or several axes to their `targets` in one cycle.
    Move {
        /// rad (one axis).
        #[serde(default, skip_serializing_if = "Option::is_none")]
        target: Option<f64>,
        /// Axis name → rad (several axes, begun in the same cycle).
        #[serde(default, skip_serializing_if = "Option::is_none")]
        targets: Option<BTreeMap<String, f64>>,
        /// With `targets`: slow each move in time so that all end together.
        #[serde(default, skip_serializing_if = "std::ops::Not::not")]
        together: bool,
        /// Keep recording the move for at least this many seconds from its start (its record then
        /// spans the settling after the profile ends, as the paper's metrics over 2 s do).
        #[serde(default, skip_serializing_if = "Option::is_none")]
        record: Option<f64>,
        /// The axis, by name (with `target`).
        #[serde(default, skip_serializing_if = "Option::is_none")]
        axis: Option<String>,
    },
    /// Stop the move and hold (every axis without `axis`).
    Stop {
        /// The axis, by name.
        #[serde(default, skip_serializing_if = "Option::is_none")]
        axis: Option<String>,
    },
    /// "Current position is zero" (every axis without `axis`): refused unless holding; the
    /// zero is kept in `[daemon].state` across restarts.
    Home {
        /// The axis, by name.
        #[serde(default, skip_serializing_if = "Option::is_none")]
        axis: Option<String>,
    },
    /// Clear a fault (every faulted axis without `axis`).
    FaultReset {
        /// The axis, by name.
        #[serde(default, skip_serializing_if = "Option::is_none")]
        axis: Option<String>,
    },
    /// The gains in force, and the torque filter (`{"ok":true,"gains":{…},"filter":{…}}`).
    Gains {
        /// The axis, by name.
        #[serde(default, skip_serializing_if = "Option::is_none")]
        axis: Option<String>,
    },
    /// The services' ring of the axis' last cycles, from `since` on.
    Samples {
        /// The first cycle index wanted (default 0: the oldest held).
        #[serde(default, skip_serializing_if = "Option::is_none")]
        since: Option<u64>,
        /// At most this many (default [`SAMPLES_DEFAULT`], at most [`SAMPLES_MAX`]).
        #[serde(default, skip_serializing_if = "Option::is_none")]
        max: Option<usize>,
        /// The axis, by name.
        #[serde(default, skip_serializing_if = "Option::is_none")]
        axis: Option<String>,
    },
    /// A triggered capture from the ring ([`crate::daemon::scope`]): answered when complete.
    Scope {
        /// What starts it.
        trigger: Trigger,
        /// Seconds before the trigger.
        #[serde(default, skip_serializing_if = "Option::is_none")]
        pre: Option<f64>,
        /// Seconds after it.
        #[serde(default, skip_serializing_if = "Option::is_none")]
        post: Option<f64>,
        /// Give up after this many seconds without a trigger.
        #[serde(default, skip_serializing_if = "Option::is_none")]
        timeout: Option<f64>,
        /// The axis, by name.
        #[serde(default, skip_serializing_if = "Option::is_none")]
        axis: Option<String>,
    },
    /// An identification move around the current position (see [`crate::axis::excitation`]).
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
        /// `"reference"` (default) or `"torque"` (`ctl bode --excite torque`: the amplitude in
        /// N·m, added to the torque command, the reference held).
        #[serde(default, skip_serializing_if = "Option::is_none")]
        excite: Option<Excite>,
        /// `[W1, W2]`, rad/s, instead of the plan's band.
        #[serde(default, skip_serializing_if = "Option::is_none")]
        band: Option<[f64; 2]>,
        /// The axis, by name.
        #[serde(default, skip_serializing_if = "Option::is_none")]
        axis: Option<String>,
    },
    /// Review the configuration file as SIGHUP does, answered with the verdict when the review
    /// ends ([`crate::daemon::reload::verdict_reply`]); always the whole file, every axis.
    Reload {},
    /// Run `gains` for one excitation (the keys of `identify` but `record`), then the running
    /// gains again ([`crate::daemon::trial`]): gated as a reload; answered with two lines, when
    /// the excitation begins and when it has ended and the running gains are back.
    Trial {
        /// The gains to try (the running law; `{"law":"pid","kp":…,…}`).
        gains: Gains,
        /// The torque filter to try with them, as `[controller.filter]` is written
        /// (`{"notch":[{"frequency","depth","width"}],"lowpass"}`); the running one when absent.
        #[serde(default, skip_serializing_if = "Option::is_none")]
        filter: Option<FilterSpec>,
        /// Peak amplitude (rad for the reference, N·m for the torque).
        #[serde(default, skip_serializing_if = "Option::is_none")]
        amplitude: Option<f64>,
        /// Duration, s.
        #[serde(default, skip_serializing_if = "Option::is_none")]
        duration: Option<f64>,
        /// `"reference"` (default) or `"torque"`.
        #[serde(default, skip_serializing_if = "Option::is_none")]
        excite: Option<Excite>,
        /// `[W1, W2]`, rad/s, instead of the plan's band.
        #[serde(default, skip_serializing_if = "Option::is_none")]
        band: Option<[f64; 2]>,
        /// The axis, by name.
        #[serde(default, skip_serializing_if = "Option::is_none")]
        axis: Option<String>,
    },
}

/// `samples` without `max`.
pub const SAMPLES_DEFAULT: usize = 1000;
/// The most samples one `samples` request may ask for.
pub const SAMPLES_MAX: usize = 5000;

/// The servo's state as a sample carries it.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum WireState {
    /// Holding position.
    Holding,
    /// Following a move.
    Moving,
    /// Braking to a stop.
    Stopping,
    /// In fault: torque 0.
    Fault,
}

impl WireState {
    /// The word sent for it (as `ctl status` names the state).
    pub fn word(self) -> &'static str {
        match self {
            WireState::Holding => "holding",
            WireState::Moving => "moving",
            WireState::Stopping => "stopping",
            WireState::Fault => "fault",
        }
    }
}

impl From<ServoState> for WireState {
    fn from(s: ServoState) -> Self {
        match s {
            ServoState::Holding => WireState::Holding,
            ServoState::Moving => WireState::Moving,
            ServoState::Stopping => WireState::Stopping,
            ServoState::Fault { .. } => WireState::Fault,
        }
    }
}

/// One cycle's sample as `samples` (and `scope`) send it, SI units.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct WireSample {
    /// Cycle index.
    pub k: u64,
    /// The loop's time, s: k·Ts (cycles run).
    pub t: f64,
    /// θ_ref, rad.
    pub theta_ref: f64,
    /// θ, rad.
    pub theta: f64,
    /// e = θ_ref − θ, rad.
    pub e: f64,
    /// M commanded, after the limits, N·m.
    pub m: f64,
    /// M the law asked for, before the limits, N·m.
    pub m_law: f64,
    /// The drive's torque actual 0x6077, N·m; null when not mapped or missed.
    pub torque_actual: Option<f64>,
    /// The drive's velocity actual 0x606C, rad/s; null when not mapped or missed.
    pub velocity_actual: Option<f64>,
    /// Wake-up latency, µs.
    pub latency_us: f64,
    /// The law was at the host torque limit.
    pub saturated: bool,
    /// The drive reported its internal limit (statusword bit 11).
    pub drive_limit: bool,
    /// The cycle's exchange was missed (θ predicted).
    pub missed: bool,
    /// The servo's state after the cycle.
    pub state: WireState,
}

impl From<&CycleSample> for WireSample {
    fn from(s: &CycleSample) -> Self {
        let known = |x: f64| (!x.is_nan()).then_some(x);
        Self {
            k: s.k,
            t: s.t,
            theta_ref: s.reference,
            theta: s.position,
            e: s.error,
            m: s.torque,
            m_law: s.torque_law,
            torque_actual: known(s.torque_actual),
            velocity_actual: known(s.velocity_actual),
            latency_us: s.latency_ns as f64 / 1e3,
            saturated: s.saturated,
            drive_limit: s.drive_limit,
            missed: s.missed,
            state: s.state.into(),
        }
    }
}

/// The reply to `samples`.
pub fn samples_reply(w: &SampleWindow) -> Value {
    let samples: Vec<WireSample> = w.samples.iter().map(WireSample::from).collect();
    json!({
        "ok": true,
        "samples": samples,
        "next": w.next,
        "dropped": w.dropped,
        "oldest": w.oldest,
    })
}

impl Request {
    /// A `scope` request's capture.
    pub fn scope(&self) -> Option<ScopeSpec> {
        match *self {
            Request::Scope {
                trigger,
                pre,
                post,
                timeout,
                ..
            } => Some(ScopeSpec {
                trigger,
                pre,
                post,
                timeout,
            }),
            _ => None,
        }
    }

    /// A `trial` request's gains and excitation, and its axis.
    pub fn trial(&self) -> Option<(TrialSpec, Option<&str>)> {
        match self {
            Request::Trial {
                gains,
                filter,
                amplitude,
                duration,
                excite,
                band,
                axis,
            } => Some((
                TrialSpec {
                    gains: *gains,
                    filter: *filter,
                    excitation: IdentifySpec {
                        amplitude: *amplitude,
                        duration: *duration,
                        record: None,
                        excite: *excite,
                        band: *band,
                    },
                },
                axis.as_deref(),
            )),
            _ => None,
        }
    }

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

/// The request names, `"status"`, `"move"` …: the variants of [`Request`] as serde names them
/// (read from the type, not listed here).
pub fn commands() -> &'static [&'static str] {
    crate::config::schema::variants::<Request>("cmd").unwrap_or(&[])
}

/// [`commands`] for an error text: `status, move, …`.
fn command_list() -> String {
    commands().join(", ")
}

fn check_record(r: Option<f64>) -> Result<(), String> {
    match r {
        Some(r) if !(r.is_finite() && (0.0..=3600.0).contains(&r)) => {
            Err(format!("move record must be 0 … 3600 s, got {r}"))
        }
        _ => Ok(()),
    }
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
        .ok_or_else(|| format!("request has no \"cmd\" ({})", command_list()))?;
    let cmd = cmd.as_str().ok_or("\"cmd\" must be a string")?.to_string();
    // Unknown keys are refused by serde, naming the request's keys.
    let request: Request = serde_json::from_value(value).map_err(|e| {
        if commands().contains(&cmd.as_str()) {
            format!("bad \"{cmd}\" request: {e}")
        } else {
            format!("unknown cmd \"{cmd}\" ({})", command_list())
        }
    })?;
    if let Some(spec) = request.scope() {
        spec.spans()?;
    }
    if let Request::Samples { max: Some(m), .. } = &request {
        if !(1..=SAMPLES_MAX).contains(m) {
            return Err(format!(
                "\"max\" of a samples request must be 1 … {SAMPLES_MAX}, got {m}"
            ));
        }
    }
    if let Request::Move {
        target,
        targets,
        together,
        record,
        axis,
    } = &request
    {
        match (target, targets) {
            (Some(t), None) if !t.is_finite() => {
                return Err(format!("move target must be finite, got {t}"))
            }
            (Some(_), None) if *together => {
                return Err("\"together\" goes with \"targets\" (several axes)".into())
            }
            (Some(_), None) => {}
            (None, Some(ts)) => {
                if axis.is_some() {
                    return Err("\"targets\" names its axes: leave out \"axis\"".into());
                }
                if ts.is_empty() {
                    return Err("\"targets\" is empty".into());
                }
                if let Some((n, t)) = ts.iter().find(|(_, t)| !t.is_finite()) {
                    return Err(format!("move target of axis {n:?} must be finite, got {t}"));
                }
            }
            (Some(_), Some(_)) => {
                return Err("a move has \"target\" (one axis) or \"targets\", not both".into())
            }
            (None, None) => return Err("a move needs \"target\" (rad) or \"targets\"".into()),
        }
        check_record(*record)?;
    }
    Ok(request)
}

fn done(r: Result<(), AxisError>) -> Value {
    match r {
        Ok(()) => json!({ "ok": true }),
        Err(e) => error_reply(&e.to_string()),
    }
}

/// `cmd` to the named axis, or to every axis (in order; all are tried, the first error is
/// answered) when there are several and none is named.
fn each(axes: &AxisSet, axis: Option<&str>, cmd: AxisCommand) -> Value {
    if axis.is_some() || axes.len() == 1 {
        return done(axes.pick(axis).and_then(|a| a.command(cmd)));
    }
    let mut first = None;
    for (name, a) in axes.iter() {
        if let Err(e) = a.command(cmd) {
            first.get_or_insert(format!("axis {name}: {e}"));
        }
    }
    match first {
        None => json!({ "ok": true }),
        Some(e) => error_reply(&e),
    }
}

/// An axis' status as `status` answers it: the snapshot, and the last fault's flight record
/// (`flight_record`) once there is one.
fn status_of(a: &dyn crate::axis::service::Axis) -> Value {
    let mut v = json!(a.status());
    if let (Some(file), Some(o)) = (a.flight_record(), v.as_object_mut()) {
        o.insert("flight_record".into(), json!(file));
    }
    v
}

/// Carry out one request on the axes and build its reply.
pub fn execute(axes: &AxisSet, request: Request) -> Value {
    match request {
        Request::Status { axis: None } if axes.len() > 1 => {
            let all: serde_json::Map<String, Value> = axes
                .iter()
                .map(|(n, a)| (n.to_string(), status_of(a)))
                .collect();
            json!({ "ok": true, "axes": all })
        }
        Request::Status { axis } => match axes.pick(axis.as_deref()) {
            Ok(a) => json!({ "ok": true, "status": status_of(a) }),
            Err(e) => error_reply(&e.to_string()),
        },
        Request::Gains { axis } => match axes.pick(axis.as_deref()) {
            Ok(a) => {
                let s = a.status();
                json!({ "ok": true, "gains": s.gains, "filter": s.filter })
            }
            Err(e) => error_reply(&e.to_string()),
        },
        Request::Move {
            target: Some(target),
            record,
            axis,
            ..
        } => done(
            axes.pick(axis.as_deref())
                .and_then(|a| a.command(AxisCommand::Move { target, record })),
        ),
        Request::Move {
            targets: Some(targets),
            together,
            record,
            ..
        } => {
            let moves: Result<Vec<(usize, f64)>, AxisError> = targets
                .iter()
                .map(|(n, &t)| axes.index(n).map(|i| (i, t)))
                .collect();
            done(moves.and_then(|m| match axes.group() {
                Some(g) => g.move_together(&m, together, record),
                None => Err(AxisError::Unavailable(
                    "this loop cannot begin moves of several axes together".into(),
                )),
            }))
        }
        Request::Move { .. } => error_reply("a move needs \"target\" (rad) or \"targets\""),
        Request::Stop { axis } => each(axes, axis.as_deref(), AxisCommand::Stop),
        Request::Home { axis } => each(axes, axis.as_deref(), AxisCommand::Home),
        Request::FaultReset { axis } => {
            if axis.is_none() && axes.len() > 1 {
                // Every faulted axis; the others are fine as they are.
                let faulted: Vec<&str> = axes
                    .iter()
                    .filter(|(_, a)| a.status().state.word() == "fault")
                    .map(|(n, _)| n)
                    .collect();
                if faulted.is_empty() {
                    return error_reply("no axis is in fault");
                }
                let mut first = None;
                for n in faulted {
                    if let Err(e) = axes
                        .pick(Some(n))
                        .and_then(|a| a.command(AxisCommand::FaultReset))
                    {
                        first.get_or_insert(format!("axis {n}: {e}"));
                    }
                }
                return first.map_or_else(|| json!({ "ok": true }), |e| error_reply(&e));
            }
            each(axes, axis.as_deref(), AxisCommand::FaultReset)
        }
        Request::Samples { since, max, axis } => match axes
            .pick(axis.as_deref())
            .and_then(|a| a.samples(since.unwrap_or(0), max.unwrap_or(SAMPLES_DEFAULT)))
        {
            Ok(w) => samples_reply(&w),
            Err(e) => error_reply(&e.to_string()),
        },
        // It waits for its trigger: the control socket answers it ([`reply`]).
        Request::Scope { .. } => error_reply(
            "a scope request is answered by the control socket once its capture is complete",
        ),
        Request::Identify {
            amplitude,
            duration,
            record,
            excite,
            band,
            axis,
        } => match axes.pick(axis.as_deref()).and_then(|a| {
            a.identify(IdentifySpec {
                amplitude,
                duration,
                record,
                excite,
                band,
            })
        }) {
            Ok(plan) => json!({ "ok": true, "identify": plan }),
            Err(e) => error_reply(&e.to_string()),
        },
        // Reviews run in the daemon's services (the control socket hands the request there).
        Request::Reload {} => error_reply("reload: no daemon reviews its file here"),
        // It holds its connection for the excitation: the control socket serves it.
        Request::Trial { .. } => error_reply(
            "a trial is served by the control socket on its own connection (two reply lines)",
        ),
    }
}

/// Answer one request line as [`answer`] does, a `scope` request once its capture is complete
/// ([`crate::daemon::scope::capture`]) and a `reload` once the services' review ends
/// ([`ReloadStatus::ask`]): both wait without blocking the thread.
pub async fn reply(axes: &AxisSet, reload: &ReloadStatus, line: &[u8]) -> String {
    match parse_request(line) {
        Ok(Request::Scope {
            trigger,
            pre,
            post,
            timeout,
            axis,
        }) => {
            let spec = ScopeSpec {
                trigger,
                pre,
                post,
                timeout,
            };
            let mut s = crate::daemon::scope::capture(axes, axis.as_deref(), &spec)
                .await
                .to_string();
            s.push('\n');
            s
        }
        Ok(Request::Reload {}) => {
            let reply = match reload.ask() {
                Some(rx) => rx.await.unwrap_or_else(|_| {
                    error_reply("the review ended without a verdict (the daemon is stopping)")
                }),
                None => error_reply("reload: no daemon reviews its file here"),
            };
            let mut s = reply.to_string();
            s.push('\n');
            s
        }
        _ => answer(axes, reload, line),
    }
}

/// Answer one request line (without its newline): the reply line, newline included; `reload`
/// is reported in the replies that depend on it.
pub fn answer(axes: &AxisSet, reload: &ReloadStatus, line: &[u8]) -> String {
    let reply = match parse_request(line) {
        Ok(request) => {
            let reports = matches!(request, Request::Status { .. } | Request::Gains { .. });
            let mut reply = execute(axes, request);
            if let (true, Some(state), Some(object)) =
                (reports, reload.describe(), reply.as_object_mut())
            {
                object.insert("reload".into(), json!(state));
            }
            reply
        }
        Err(message) => error_reply(&message),
    };
    let mut s = reply.to_string();
    s.push('\n');
    s
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::axis::service::fake::FakeAxis;
    use crate::axis::service::{Axis, AxisState};
    use crate::servo::ServoState;
    use std::sync::Arc;

    fn set(axis: &Arc<FakeAxis>) -> AxisSet {
        AxisSet::single(axis.clone())
    }

    fn reply(axis: &Arc<FakeAxis>, line: &str) -> Value {
        let text = answer(&set(axis), &ReloadStatus::default(), line.as_bytes());
        assert!(text.ends_with('\n') && !text[..text.len() - 1].contains('\n'));
        serde_json::from_str(&text).unwrap()
    }

    #[test]
    fn status_carries_the_snapshot() {
        let axis = Arc::new(FakeAxis::new());
        let r = reply(&axis, r#"{"cmd":"status"}"#);
        assert_eq!(r["ok"], true);
        assert_eq!(r["status"]["state"], "holding");
        assert_eq!(r["status"]["position"], 0.5);
        assert_eq!(r["status"]["gains"]["law"], "pid");
        assert_eq!(r["status"]["gains"]["kd"], 0.035);
        assert_eq!(r["status"]["latency"]["p99_us"], 40.0);
    }

    #[test]
    fn status_and_gains_say_while_a_review_runs() {
        let axis = Arc::new(FakeAxis::new());
        let reload = ReloadStatus::default();
        let ask = |line: &str| -> Value {
            serde_json::from_str(&answer(&set(&axis), &reload, line.as_bytes())).unwrap()
        };
        assert_eq!(ask(r#"{"cmd":"status"}"#).get("reload"), None);
        reload.set(crate::daemon::reload::REVIEWING);
        let r = ask(r#"{"cmd":"status"}"#);
        assert_eq!(
            (&r["reload"], &r["status"]["state"]),
            (&json!("in progress"), &json!("holding"))
        );
        assert_eq!(ask(r#"{"cmd":"gains"}"#)["reload"], "in progress");
        // A command does not depend on it.
        assert_eq!(ask(r#"{"cmd":"stop"}"#), json!({"ok":true}));
        reload.set(crate::daemon::reload::IDLE);
        assert_eq!(ask(r#"{"cmd":"gains"}"#).get("reload"), None);
    }

    #[test]
    fn move_reaches_the_axis_with_its_target() {
        let axis = Arc::new(FakeAxis::new());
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
    fn samples_come_from_the_ring_in_the_wire_shape() {
        let axis = Arc::new(FakeAxis::new());
        for k in 100..110 {
            let mut s = crate::axis::handle::tests::sample(k);
            s.missed = k == 105;
            s.state = if k < 108 {
                ServoState::Moving
            } else {
                ServoState::Fault {
                    fault: crate::servo::FaultKind::Emcy { code: 0x2310 },
                }
            };
            axis.ring.lock().unwrap().push(s);
        }
        let r = reply(&axis, r#"{"cmd":"samples","since":104,"max":3}"#);
        assert_eq!(
            (&r["ok"], &r["next"], &r["oldest"], &r["dropped"]),
            (&json!(true), &json!(107), &json!(100), &json!(0))
        );
        let s: Vec<WireSample> = serde_json::from_value(r["samples"].clone()).unwrap();
        assert_eq!(s.iter().map(|s| s.k).collect::<Vec<_>>(), [104, 105, 106]);
        // Exactly the keys of the protocol, each from its own field of the sample.
        assert_eq!(
            r["samples"][0],
            json!({"k":104,"t":104.0*0.006,"theta_ref":1.0,"theta":1.0-104.0*1e-3,"e":104.0*1e-3,
                   "m":0.5,"m_law":0.75,"torque_actual":0.25,"velocity_actual":null,
                   "latency_us":12.5,"saturated":true,"drive_limit":false,"missed":false,
                   "state":"moving"})
        );
        assert_eq!(r["samples"][1]["missed"], true);
        let r = reply(&axis, r#"{"cmd":"samples","since":108}"#);
        assert_eq!(r["samples"][0]["state"], "fault");
        assert_eq!(r["next"], 110);
        // Defaults: from the oldest, up to 1000.
        let r = reply(&axis, r#"{"cmd":"samples"}"#);
        assert_eq!(r["samples"].as_array().unwrap().len(), 10);
        for (line, needle) in [
            (r#"{"cmd":"samples","max":5001}"#, "1 … 5000"),
            (r#"{"cmd":"samples","max":0}"#, "1 … 5000"),
            (r#"{"cmd":"samples","since":-1}"#, "bad \"samples\""),
            (
                r#"{"cmd":"samples","from":3}"#,
                "bad \"samples\" request: unknown field `from`, expected one of `since`, `max`, `axis`",
            ),
        ] {
            let r = reply(&axis, line);
            assert!(r["error"].as_str().unwrap().contains(needle), "{line}: {r}");
        }
        // An unknown key in a sample is refused by its reader.
        let mut extra = serde_json::to_value(s[0]).unwrap();
        extra["x"] = json!(1);
        assert!(serde_json::from_value::<WireSample>(extra).is_err());
    }

    #[test]
    fn stop_reset_and_gains() {
        let axis = Arc::new(FakeAxis::new());
        assert_eq!(reply(&axis, r#"{"cmd":"stop"}"#)["ok"], true);
        assert_eq!(reply(&axis, r#"{"cmd":"fault-reset"}"#)["ok"], true);
        assert_eq!(
            axis.commands.lock().unwrap()[..],
            [AxisCommand::Stop, AxisCommand::FaultReset]
        );
        let g = reply(&axis, r#"{"cmd":"gains"}"#);
        assert_eq!(
            g,
            json!({"ok":true,"gains":{"law":"pid","kp":0.25,"ki":0.005,"kd":0.035},
                   "filter":{"notch":[],"lowpass":null}})
        );
    }

    #[test]
    fn identify_reaches_the_axis_and_its_refusal_is_a_reply() {
        // The fake axis does not run identification moves (the trait's default).
        let axis = Arc::new(FakeAxis::new());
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
                record: None,
                excite: None,
                band: None,
                axis: None
            })
        );
        // `ctl bode`'s request: the torque excitation over a given band.
        assert_eq!(
            parse_request(br#"{"cmd":"identify","excite":"torque","band":[2,60],"amplitude":0.3}"#),
            Ok(Request::Identify {
                amplitude: Some(0.3),
                duration: None,
                record: None,
                excite: Some(Excite::Torque),
                band: Some([2.0, 60.0]),
                axis: None
            })
        );
        assert!(parse_request(br#"{"cmd":"identify","excite":"speed"}"#).is_err());
    }

    #[test]
    fn axis_refusal_becomes_an_error_reply() {
        let axis = Arc::new(FakeAxis::new());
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
        let axis = Arc::new(FakeAxis::new());
        for (line, needle) in [
            ("not json", "not valid JSON"),
            ("", "empty request"),
            (r#"{"target":1}"#, "no \"cmd\""),
            (r#"{"cmd":3}"#, "must be a string"),
            (
                r#"{"cmd":"jump"}"#,
                "unknown cmd \"jump\" (status, move, stop, home, fault-reset, gains, samples, scope, identify, reload, trial)",
            ),
            (r#"{"cmd":"move"}"#, "a move needs \"target\""),
            (r#"{"cmd":"move","target":"far"}"#, "bad \"move\" request"),
            (
                r#"{"cmd":"stop","force":true}"#,
                "unknown field `force`, expected `axis`",
            ),
            (r#"{"cmd":"reload","axis":"a"}"#, "unknown field `axis`"),
            (
                r#"{"cmd":"identify","target":1}"#,
                "unknown field `target`, expected one of `amplitude`, `duration`, `record`, `excite`, `band`, `axis`",
            ),
            (
                r#"{"cmd":"identify","amplitude":"big"}"#,
                "bad \"identify\"",
            ),
            (r#"{"cmd":"trial"}"#, "missing field `gains`"),
            (
                r#"{"cmd":"trial","gains":{"law":"pid","kp":1,"ki":0,"kd":0},"record":3}"#,
                "unknown field `record`",
            ),
            (
                r#"{"cmd":"trial","gains":{"law":"pid","kp":1,"ki":0,"kd":0}}"#,
                "served by the control socket",
            ),
        ] {
            let r = reply(&axis, line);
            assert_eq!(r["ok"], false, "{line}");
            let e = r["error"].as_str().unwrap();
            assert!(e.contains(needle), "{line}: {e}");
        }
        let r = answer(&set(&axis), &ReloadStatus::default(), b"\xff\xfe");
        assert!(r.contains("not UTF-8"), "{r}");
        assert!(axis.commands.lock().unwrap().is_empty());
    }

    #[test]
    fn requests_round_trip_through_their_line_form() {
        let mut seen = std::collections::BTreeSet::new();
        for r in [
            Request::Home { axis: None },
            Request::Samples {
                since: Some(3),
                max: Some(10),
                axis: None,
            },
            Request::Scope {
                trigger: crate::daemon::scope::Trigger::Move,
                pre: Some(0.1),
                post: Some(0.2),
                timeout: None,
                axis: None,
            },
            Request::Reload {},
            Request::Status { axis: None },
            Request::Status {
                axis: Some("b".into()),
            },
            Request::Move {
                target: Some(2.5),
                targets: None,
                together: false,
                record: None,
                axis: None,
            },
            Request::Move {
                target: None,
                targets: Some([("a".to_string(), 1.0), ("b".to_string(), -2.0)].into()),
                together: true,
                record: Some(3.0),
                axis: None,
            },
            Request::Stop { axis: None },
            Request::FaultReset { axis: None },
            Request::Gains { axis: None },
            Request::Identify {
                amplitude: Some(0.5),
                duration: None,
                record: Some(14.0),
                excite: Some(Excite::Reference),
                band: Some([1.5, 40.0]),
                axis: Some("a".into()),
            },
            Request::Trial {
                gains: Gains::Pid(crate::control::PidGains {
                    kp: 0.3,
                    ki: 0.006,
                    kd: 0.04,
                }),
                filter: Some(
                    FilterSpec::new(
                        &[crate::control::filter::Notch {
                            frequency: 150.0,
                            depth_db: -20.0,
                            width: crate::control::filter::Width::Hz(30.0),
                        }],
                        None,
                    )
                    .unwrap(),
                ),
                amplitude: None,
                duration: Some(6.0),
                excite: Some(Excite::Torque),
                band: None,
                axis: None,
            },
        ] {
            let line = r.to_line();
            let v: Value = serde_json::from_str(&line).unwrap();
            seen.insert(v["cmd"].as_str().unwrap().to_string());
            assert_eq!(parse_request(line.trim_end().as_bytes()), Ok(r));
        }
        // The names of the commands, read from the type, are those the examples' lines carry.
        assert_eq!(
            commands()
                .iter()
                .map(|c| c.to_string())
                .collect::<std::collections::BTreeSet<_>>(),
            seen
        );
        assert_eq!(
            Request::FaultReset { axis: None }.to_line(),
            "{\"cmd\":\"fault-reset\"}\n"
        );
    }

    /// Two fake axes, "a" and "b", and a group that records what it was asked.
    type Asked = Vec<(Vec<(usize, f64)>, bool)>;
    struct Group(std::sync::Mutex<Asked>);
    impl crate::axis::service::AxisGroup for Group {
        fn move_together(
            &self,
            moves: &[(usize, f64)],
            together: bool,
            _record: Option<f64>,
        ) -> Result<(), AxisError> {
            self.0.lock().unwrap().push((moves.to_vec(), together));
            Ok(())
        }
    }

    #[test]
    fn several_axes_are_addressed_by_name() {
        let a = Arc::new(FakeAxis::new());
        let b = Arc::new(FakeAxis::new());
        let group = Arc::new(Group(Default::default()));
        let set = AxisSet::new(
            vec![
                ("a".into(), a.clone() as Arc<dyn Axis>),
                ("b".into(), b.clone() as Arc<dyn Axis>),
            ],
            Some(group.clone()),
        );
        let ask = |line: &str| -> Value {
            serde_json::from_str(&answer(&set, &ReloadStatus::default(), line.as_bytes())).unwrap()
        };
        // Status without a name: every axis, by name.
        let r = ask(r#"{"cmd":"status"}"#);
        assert_eq!(r["axes"]["a"]["state"], "holding", "{r}");
        assert_eq!(r["axes"]["b"]["state"], "holding", "{r}");
        // A one-axis move needs a name, and reaches only that axis.
        let r = ask(r#"{"cmd":"move","target":1.0}"#);
        assert!(r["error"].as_str().unwrap().contains("name one"), "{r}");
        assert_eq!(ask(r#"{"cmd":"move","target":1.0,"axis":"b"}"#)["ok"], true);
        assert!(a.commands.lock().unwrap().is_empty());
        assert_eq!(b.commands.lock().unwrap().len(), 1);
        let r = ask(r#"{"cmd":"gains","axis":"c"}"#);
        assert!(
            r["error"].as_str().unwrap().contains("no axis \"c\""),
            "{r}"
        );
        // Stop without a name: both.
        assert_eq!(ask(r#"{"cmd":"stop"}"#)["ok"], true);
        assert_eq!(a.commands.lock().unwrap()[..], [AxisCommand::Stop]);
        // Several targets go to the group, by index, in one request.
        let r = ask(r#"{"cmd":"move","targets":{"b":20,"a":10},"together":true}"#);
        assert_eq!(r["ok"], true, "{r}");
        assert_eq!(
            group.0.lock().unwrap()[..],
            [(vec![(0, 10.0), (1, 20.0)], true)]
        );
        for (line, needle) in [
            (r#"{"cmd":"move","targets":{"a":1,"z":2}}"#, "no axis \"z\""),
            (r#"{"cmd":"move","target":1,"targets":{"a":1}}"#, "not both"),
            (r#"{"cmd":"move","target":1,"together":true}"#, "together"),
            (r#"{"cmd":"move","targets":{}}"#, "empty"),
            (r#"{"cmd":"move"}"#, "needs"),
        ] {
            let r = ask(line);
            assert_eq!(r["ok"], false, "{line}");
            assert!(r["error"].as_str().unwrap().contains(needle), "{line}: {r}");
        }
    }
}
