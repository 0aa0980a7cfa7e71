//! Live retuning on SIGHUP: decide whether the configuration file now on disk may replace the
//! gains of the running loop, and run that review off the services thread.
//!
//! [`review_reload`] re-reads and fully validates the file (syntax, unknown keys, units, ranges,
//! the ρ rule's bounds: all by [`AxesConfig::parse`]) and compares, for every running axis, the
//! tables it was started with and the file's, key by key, as serde reads them ([`RawConfig`],
//! with the axis's `[[axis]]` tables merged in and every default filled): every key the
//! configuration types know is compared, none is listed here. Only the gains and the torque
//! filter `[controller.filter]` are live ([`is_live`]); any other key that changed is refused by
//! `[section].key`, with its running value, its value in the file and its line. Gains and filter
//! that may be applied go to a stability check (the gain gate of [`crate::control::gate()`] in
//! the daemon — continuous and sampled loop, filter included, M_s — a stand-in in tests) with the
//! file's `[plant]` and timing. Only gains and filter come out; the caller hands them to the
//! axis, which applies them together and bumplessly.
//!
//! The gate's cost grows with `[controller].memory` (seconds for thousands of taps), so
//! [`Reviews`] runs each review on a thread of its own: the services thread goes on pinging the
//! systemd watchdog and answering the control socket ([`ReloadStatus`] says "in progress" there),
//! and a SIGHUP during a review asks for one more review after it.
//!
//! `fracaxis ctl reload` asks for the same review over the control socket and waits for its
//! verdict: [`ReloadStatus`] carries the ask to the services ([`Reviews::next_ask`]), and the
//! answer ([`verdict_reply`]) goes back to every client that asked for that review.
//!
//! This module decides; it never touches the axis, and a refusal leaves the running loop as it was.

use std::collections::BTreeSet;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU8, Ordering};
use std::sync::{Arc, OnceLock};

use serde::Serialize;
use serde_json::{json, Value};
use thiserror::Error;
use tokio::sync::{mpsc, oneshot};
use toml::de::{DeTable, DeValue};

use crate::config::{AxesConfig, AxisSetup, Config, ConfigError, RawConfig, GAIN_KEYS};
use crate::control::{FilterSpec, Gains};
use crate::plant::Plant;

/// Why a reload was refused; the running gains stay in force.
#[derive(Debug, Error)]
pub enum ReloadRefusal {
    /// The file does not read, parse or validate.
    #[error("configuration refused: {0}")]
    Invalid(#[from] ConfigError),
    /// The file's axes are not the running ones (added, removed, renamed or reordered).
    #[error("{}: the axes changed from {} to {}; they cannot change while running (restart the service)", path.display(), was.join(", "), now.join(", "))]
    AxesChanged {
        /// The file.
        path: PathBuf,
        /// The running axes.
        was: Vec<String>,
        /// The file's.
        now: Vec<String>,
    },
    /// A setting changed that the running loop cannot take.
    #[error("{0}")]
    NotLive(Box<NotLive>),
    /// The stability check (the gain gate) rejected the new gains.
    #[error("new gains refused by the gain gate: {0}")]
    Unstable(String),
    /// The review itself could not run to its end.
    #[error("the review of the file failed: {0}")]
    Failed(String),
}

/// A setting that changed and cannot be applied while the loop runs.
#[derive(Debug, Error)]
#[error("{}{}: {key} changed from {was} to {now}; it cannot be applied while running (restart the service to use it){}", path.display(), line.map(|l| format!(":{l}")).unwrap_or_default(), if more.is_empty() { String::new() } else { format!("; also changed: {}", more.join(", ")) })]
pub struct NotLive {
    /// The file.
    pub path: PathBuf,
    /// Its line, where known.
    pub line: Option<usize>,
    /// `[section].key` (`name` for a top-level key, `[section]` for a whole table).
    pub key: String,
    /// The running value.
    pub was: String,
    /// The value in the file.
    pub now: String,
    /// The other settings that changed and cannot be applied live, by name, in file order.
    pub more: Vec<String>,
}

/// One key whose value differs between the running tables and the file's.
#[derive(Debug, Clone, PartialEq)]
pub struct Change {
    /// Its path in the tables: `["controller", "tune", "kp"]`, `["name"]`, `["plant"]`.
    pub path: Vec<String>,
    /// The running value (`null`: not set).
    pub was: Value,
    /// The file's.
    pub now: Value,
}

impl Change {
    /// The setting as a reader of the file names it: `[controller.tune].kp`, `name` (a
    /// top-level key), `[plant]` (a whole table given or removed), `[[drive.sdo]]` (a list of
    /// tables, compared whole).
    pub fn name(&self) -> String {
        let table = |v: &Value| v.is_object();
        let tables = |v: &Value| v.as_array().is_some_and(|a| a.iter().any(Value::is_object));
        let whole = self.path.join(".");
        if tables(&self.was) || tables(&self.now) {
            format!("[[{whole}]]")
        } else if table(&self.was) || table(&self.now) {
            format!("[{whole}]")
        } else {
            match self.path.split_last() {
                Some((key, [])) => key.clone(),
                Some((key, section)) => format!("[{}].{key}", section.join(".")),
                None => String::new(),
            }
        }
    }
}

/// A value as the refusal shows it.
fn show(v: &Value) -> String {
    match v {
        Value::Null => "none (not set)".into(),
        Value::Object(_) => "a table".into(),
        Value::Array(a) if a.iter().any(Value::is_object) => format!("{} tables", a.len()),
        other => other.to_string(),
    }
}

/// Every key whose value differs between `was` and `now`, both read by serde from a file (so
/// every key the types know, defaults filled, is there): tables are compared key by key, a key
/// missing on one side counts as not set, anything else (values, lists) is compared whole.
pub fn changes(was: &RawConfig, now: &RawConfig) -> Result<Vec<Change>, serde_json::Error> {
    fn walk(path: &mut Vec<String>, a: &Value, b: &Value, out: &mut Vec<Change>) {
        match (a, b) {
            (Value::Object(x), Value::Object(y)) => {
                let keys: BTreeSet<&String> = x.keys().chain(y.keys()).collect();
                for k in keys {
                    path.push(k.clone());
                    walk(
                        path,
                        x.get(k).unwrap_or(&Value::Null),
                        y.get(k).unwrap_or(&Value::Null),
                        out,
                    );
                    path.pop();
                }
            }
            _ if a != b => out.push(Change {
                path: path.clone(),
                was: a.clone(),
                now: b.clone(),
            }),
            _ => {}
        }
    }
    let (a, b) = (serde_json::to_value(was)?, serde_json::to_value(now)?);
    let mut out = Vec::new();
    walk(&mut Vec::new(), &a, &b, &mut out);
    Ok(out)
}

/// Whether a change of the setting at `path` may be handed to the running loop: the gains and
/// the torque filter, and nothing else. The gains are the `[controller]` keys of [`GAIN_KEYS`]
/// (the ones an `[axis.controller]` replaces as a group) with all of `[controller.tune]`; the
/// filter is all of `[controller.filter]` (its notches and low-pass, a fixed number of sections
/// the loop computes in place: [`crate::control::Law::set_filter`]). Among the gains the orders
/// λ and μ of PI^λD^μ size the law's weight tables, built before the loop starts:
/// [`review_reload`] refuses a change of them on the validated gains.
pub fn is_live(path: &[String]) -> bool {
    match path {
        [section, key, ..] if section == "controller" => {
            GAIN_KEYS.contains(&key.as_str()) || key == "filter"
        }
        _ => false,
    }
}

/// The 1-based line of byte `offset` of `source`.
fn line_at(source: &str, offset: usize) -> usize {
    source.as_bytes()[..offset.min(source.len())]
        .iter()
        .filter(|&&b| b == b'\n')
        .count()
        + 1
}

/// Where the setting at `path` is written for the `axis`-th axis: in its `[[axis]]` table if
/// set there, else at the top level; failing that the header of the nearest table that is
/// written, else none.
pub fn key_line(source: &str, axis: usize, path: &[String]) -> Option<usize> {
    /// (offset, found the key itself)
    fn find(t: &DeTable<'_>, path: &[String]) -> Option<(usize, bool)> {
        let (first, rest) = path.split_first()?;
        let (k, v) = t.get_key_value(first.as_str())?;
        if rest.is_empty() {
            return Some((k.span().start, true));
        }
        match v.get_ref().as_table() {
            Some(inner) => find(inner, rest).or(Some((v.span().start, false))),
            None => Some((k.span().start, false)),
        }
    }
    let doc = DeTable::parse(source).ok()?;
    let top = doc.get_ref();
    let own = top
        .get("axis")
        .and_then(|a| match a.get_ref() {
            DeValue::Array(items) => items.get(axis),
            _ => None,
        })
        .and_then(|item| item.get_ref().as_table())
        .and_then(|t| {
            // An axis's drive node ID is its `node_id`.
            if path == ["drive", "node_id"] {
                find(t, &path[1..])
            } else {
                find(t, path)
            }
        });
    let shared = find(top, path);
    let best = match (own, shared) {
        (Some((o, true)), _) => o,
        (_, Some((s, true))) => s,
        (Some((o, false)), _) => o,
        (None, Some((s, false))) => s,
        (None, None) => return None,
    };
    Some(line_at(source, best))
}

/// A running axis' new gains, as the review passed them, and the tables they came from (the
/// ones to compare the next reload with).
#[derive(Debug, Clone, PartialEq)]
pub struct Reviewed {
    /// The gains to hand to the loop.
    pub gains: Gains,
    /// The torque filter to hand to the loop with them.
    pub filter: FilterSpec,
    /// The axis' tables as now read.
    pub raw: RawConfig,
    /// The sampled loop's figures the gate found for them.
    pub margins: GateMargins,
}

/// The sampled loop's figures with gains the gate passed (`None`: not defined for that loop,
/// e.g. no gain crossover; [`GateMargins::default`] from a stand-in gate).
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize)]
pub struct GateMargins {
    /// Peak sensitivity M_s.
    pub ms: Option<f64>,
    /// Phase margin, degrees.
    pub pm_deg: Option<f64>,
    /// Gain margin, dB.
    pub gm_db: Option<f64>,
    /// Gain crossover, rad/s.
    pub crossover: Option<f64>,
    /// Delay margin, periods.
    pub delay_periods: Option<f64>,
}

/// The verdict of one review: per running axis, in order, its new gains or why not; `Err` when
/// the file as a whole was refused.
pub type FileVerdict = Result<Vec<Result<Reviewed, ReloadRefusal>>, ReloadRefusal>;

/// The stability check a review asks of gains that may be applied.
pub type Gate = Arc<dyn Fn(&Gains, &Plant, &Config) -> GateResult + Send + Sync>;

/// What the stability check says: the loop's figures, or why the gains are refused.
pub type GateResult = Result<GateMargins, String>;

/// The daemon's stability check, at start and on every reload: the gain gate
/// ([`crate::control::gate()`]) on `gains` with `plant`, run with `config`'s period, memory and
/// torque timing, against its `[safety].max_sensitivity`. `Err` names the failing criterion.
pub fn gain_gate(gains: &Gains, plant: &Plant, config: &Config) -> GateResult {
    let timing = crate::control::SampledLoop::timing_of(config);
    match crate::control::gate(gains, plant, timing, config.safety.max_sensitivity) {
        Ok(v) => {
            let s = &v.sampled;
            tracing::info!(
                ms = s.ms,
                spectral_radius = s.spectral_radius,
                phase_margin_deg = s.phase_margin_deg,
                gain_margin_db = s.gain_margin_db,
                delay_margin_periods = s.delay_periods,
                "gain gate passed: continuous and sampled loop stable, M_s {:.3} ≤ {}",
                s.ms,
                config.safety.max_sensitivity
            );
            Ok(GateMargins {
                ms: Some(s.ms),
                pm_deg: s.phase_margin_deg,
                gm_db: s.gain_margin_db,
                crossover: s.crossover,
                delay_periods: s.delay_periods,
            })
        }
        Err(e) => Err(e.to_string()),
    }
}

/// Review the file at `path` as a replacement for the running axes `current` (the tables each
/// was started with, or last retuned from): per axis, the new gains if they may be applied
/// live, else why not. `check` is the stability test of the gains with the plant, run as the
/// (unchanged) rest of the file says (`Err` carries its reason).
pub fn review_reload(
    current: &[AxisSetup],
    path: &Path,
    check: &(dyn Fn(&Gains, &Plant, &Config) -> GateResult + Sync),
) -> FileVerdict {
    // As AxesConfig::load, keeping the text to point at the offending line.
    let source = std::fs::read_to_string(path).map_err(|e| ConfigError {
        path: path.to_owned(),
        line: None,
        message: format!("cannot read: {e}"),
        key: None,
    })?;
    let file = AxesConfig::parse(&source, path)?;
    let names = |axes: &[AxisSetup]| axes.iter().map(|a| a.name.clone()).collect::<Vec<_>>();
    if names(current) != names(&file.axes) {
        return Err(ReloadRefusal::AxesChanged {
            path: path.to_owned(),
            was: names(current),
            now: names(&file.axes),
        });
    }
    Ok(current
        .iter()
        .zip(&file.axes)
        .enumerate()
        .map(|(i, (running, new))| review_axis(running, new, i, &source, path, check))
        .collect())
}

/// [`review_reload`] for the `index`-th axis: `running` as it runs, `new` as the file has it.
fn review_axis(
    running: &AxisSetup,
    new: &AxisSetup,
    index: usize,
    source: &str,
    path: &Path,
    check: &(dyn Fn(&Gains, &Plant, &Config) -> GateResult + Sync),
) -> Result<Reviewed, ReloadRefusal> {
    let plant = new
        .config
        .plant_for("a reload (the gain gate's check of the new gains)")?;
    let all = changes(&running.raw, &new.raw)
        .map_err(|e| ReloadRefusal::Failed(format!("cannot compare the settings: {e}")))?;
    let orders = |g: &Gains| match g {
        Gains::PiLambdaDMu(x) => Some((x.lambda, x.mu)),
        _ => None,
    };
    let orders_changed =
        orders(&running.config.controller.gains) != orders(&new.config.controller.gains);
    let mut fixed: Vec<(Option<usize>, Change)> = all
        .into_iter()
        .filter(|c| {
            !is_live(&c.path)
                // λ, μ: gain keys, but the law's shape (see is_live).
                || (orders_changed
                    && matches!(&c.path[..], [s, k] if s == "controller" && (k == "lambda" || k == "mu")))
        })
        .map(|c| (key_line(source, index, &c.path), c))
        .collect();
    fixed.sort_by_key(|(line, _)| line.unwrap_or(usize::MAX));
    if let Some(((line, first), rest)) = fixed.split_first().map(|(f, r)| (f.clone(), r)) {
        return Err(ReloadRefusal::NotLive(Box::new(NotLive {
            path: path.to_owned(),
            line,
            key: first.name(),
            was: show(&first.was),
            now: show(&first.now),
            more: rest.iter().map(|(_, c)| c.name()).collect(),
        })));
    }
    let gains = new.config.controller.gains;
    let margins = check(&gains, &plant, &new.config).map_err(ReloadRefusal::Unstable)?;
    Ok(Reviewed {
        gains,
        filter: new.config.controller.filter,
        raw: new.raw.clone(),
        margins,
    })
}

/// Whether a review runs, as the control socket reports it.
#[derive(Debug, Default)]
pub struct ReloadStatus {
    state: AtomicU8,
    /// Where `ctl reload` asks go: to the [`Reviews`] that made this status.
    asks: OnceLock<mpsc::UnboundedSender<ReloadAsk>>,
    /// The trials of gains ([`crate::daemon::trial`]) where the daemon serves them.
    trials: OnceLock<Arc<crate::daemon::trial::Trials>>,
}

/// A `ctl reload` waiting for its review's verdict: the reply goes back through it.
pub type ReloadAsk = oneshot::Sender<Value>;

/// The `ctl reload` asks as they come ([`Reviews::take_asks`]).
#[derive(Debug)]
pub struct ReloadAsks(mpsc::UnboundedReceiver<ReloadAsk>);

impl ReloadAsks {
    /// The next ask; never ready when none comes. Cancel-safe.
    pub async fn next(&mut self) -> ReloadAsk {
        match self.0.recv().await {
            Some(ask) => ask,
            None => std::future::pending().await,
        }
    }
}

pub(crate) const IDLE: u8 = 0;
pub(crate) const REVIEWING: u8 = 1;
pub(crate) const QUEUED: u8 = 2;

impl ReloadStatus {
    /// `None` when no review runs, else what to tell a client: "in progress", and whether
    /// another review will follow.
    pub fn describe(&self) -> Option<&'static str> {
        match self.state.load(Ordering::Acquire) {
            REVIEWING => Some("in progress"),
            QUEUED => Some("in progress; one more review follows (SIGHUP during this one)"),
            _ => None,
        }
    }

    /// Serve trials of gains ([`crate::daemon::trial`]) with `trials` (once; later calls are
    /// refused with `false`).
    pub fn set_trials(&self, trials: Arc<crate::daemon::trial::Trials>) -> bool {
        self.trials.set(trials).is_ok()
    }

    /// The trials of gains, where this daemon serves them.
    pub fn trials(&self) -> Option<&Arc<crate::daemon::trial::Trials>> {
        self.trials.get()
    }

    pub(crate) fn set(&self, state: u8) {
        self.state.store(state, Ordering::Release);
    }

    /// Ask the services for a review of the file, as SIGHUP does; the receiver gets the reply
    /// for the client ([`verdict_reply`]) when it ends. `None` where no daemon reviews (a stand-in
    /// without [`Reviews`]) or the services are gone.
    pub fn ask(&self) -> Option<oneshot::Receiver<Value>> {
        let (tx, rx) = oneshot::channel();
        self.asks.get()?.send(tx).ok()?;
        Some(rx)
    }
}

/// What a SIGHUP did.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Asked {
    /// A review began.
    Started,
    /// A review runs: one more follows it.
    Queued,
    /// A review runs and one more is already due.
    AlreadyQueued,
}

/// The reviews of the file, each on a thread of its own, one at a time.
pub struct Reviews {
    path: PathBuf,
    gate: Gate,
    status: Arc<ReloadStatus>,
    running: Option<tokio::sync::oneshot::Receiver<FileVerdict>>,
    queued: bool,
    asks: Option<mpsc::UnboundedReceiver<ReloadAsk>>,
    /// `ctl reload`s waiting for the review that runs, and for the one queued after it.
    waiting: Vec<ReloadAsk>,
    waiting_next: Vec<ReloadAsk>,
}

/// What one review did for one axis, as `ctl reload` reports it.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct AxisReload {
    /// The axis' name.
    pub axis: String,
    /// "applied" (new gains handed to the loop), "unchanged" (the file's gains are the running
    /// ones) or "refused" (the running gains are kept).
    pub verdict: &'static str,
    /// Why it was refused.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub reason: Option<String>,
    /// The gains in force after the review.
    pub gains: Gains,
    /// The torque filter in force after the review.
    pub filter: FilterSpec,
    /// The sampled loop's figures for the file's gains, where the gate passed them.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub margins: Option<GateMargins>,
}

/// The reply to `ctl reload`: `{"ok":true,"reload":{"applied":…,"axes":[…]}}`, `applied` false
/// if any axis was refused; a file refused as a whole has `"refused":"<why>"` and every axis
/// refused with that reason.
pub fn verdict_reply(axes: &[AxisReload], file_refused: Option<&str>) -> Value {
    let applied = axes.iter().all(|a| a.verdict != "refused") && file_refused.is_none();
    let mut reload = json!({ "applied": applied, "axes": axes });
    if let (Some(why), Some(o)) = (file_refused, reload.as_object_mut()) {
        o.insert("refused".into(), json!(why));
    }
    json!({ "ok": true, "reload": reload })
}

impl Reviews {
    /// Reviews of the file at `path`, gains checked by `gate`.
    pub fn new(path: &Path, gate: Gate) -> Self {
        let (tx, asks) = mpsc::unbounded_channel();
        let status = Arc::new(ReloadStatus::default());
        let _ = status.asks.set(tx);
        Self {
            path: path.to_owned(),
            gate,
            status,
            running: None,
            queued: false,
            asks: Some(asks),
            waiting: Vec::new(),
            waiting_next: Vec::new(),
        }
    }

    /// The `ctl reload` asks from the control socket, for the loop that serves them (once:
    /// `None` after the first call). Each goes to [`request_for`](Self::request_for).
    pub fn take_asks(&mut self) -> Option<ReloadAsks> {
        self.asks.take().map(ReloadAsks)
    }

    /// A `ctl reload`: [`request`](Self::request), its reply due when the review that will
    /// read the file as it is now ends (the one begun, or the one queued after a running one).
    pub fn request_for(&mut self, current: &[AxisSetup], ask: ReloadAsk) -> Asked {
        let asked = self.request(current);
        match asked {
            Asked::Started => self.waiting.push(ask),
            Asked::Queued | Asked::AlreadyQueued => self.waiting_next.push(ask),
        }
        asked
    }

    /// Send `reply` to every `ctl reload` waiting for the review that just ended.
    pub fn answer(&mut self, reply: &Value) {
        for ask in self.waiting.drain(..) {
            let _ = ask.send(reply.clone());
        }
    }

    /// Answer every waiting `ctl reload` with an error (the daemon is stopping).
    fn turn_away(&mut self, why: &str) {
        let reply = json!({ "ok": false, "error": why });
        for ask in self.waiting.drain(..).chain(self.waiting_next.drain(..)) {
            let _ = ask.send(reply.clone());
        }
    }

    /// What the control socket reports.
    pub fn status(&self) -> Arc<ReloadStatus> {
        self.status.clone()
    }

    /// Whether a review runs (its verdict not yet taken).
    pub fn busy(&self) -> bool {
        self.running.is_some()
    }

    /// A SIGHUP: begin reviewing the file against the running axes `current`, or, while a review
    /// runs, ask for one more after it.
    pub fn request(&mut self, current: &[AxisSetup]) -> Asked {
        if self.busy() {
            let again = std::mem::replace(&mut self.queued, true);
            self.status.set(QUEUED);
            return if again {
                Asked::AlreadyQueued
            } else {
                Asked::Queued
            };
        }
        self.start(current);
        Asked::Started
    }

    fn start(&mut self, current: &[AxisSetup]) {
        let (tx, rx) = tokio::sync::oneshot::channel();
        let (axes, path, gate) = (current.to_vec(), self.path.clone(), self.gate.clone());
        let work = move || {
            let _ = tx.send(review_reload(&axes, &path, gate.as_ref()));
        };
        self.status.set(REVIEWING);
        self.running = Some(rx);
        // A thread that cannot start drops the sender: the verdict is then `Failed`.
        if let Err(e) = std::thread::Builder::new()
            .name("fracaxis-review".into())
            .spawn(work)
        {
            tracing::error!("cannot start the review's thread: {e}");
        }
    }

    /// The verdict of the review that runs; never ready when none runs. Cancel-safe: dropped
    /// before it is ready, the review goes on and a later call gets its verdict.
    pub async fn verdict(&mut self) -> FileVerdict {
        let Some(rx) = self.running.as_mut() else {
            return std::future::pending().await;
        };
        let verdict = rx.await.unwrap_or_else(|_| {
            Err(ReloadRefusal::Failed(
                "its thread ended without a verdict".into(),
            ))
        });
        self.running = None;
        verdict
    }

    /// After a verdict was applied: begin the review a SIGHUP asked for meanwhile, against the
    /// axes as they now run (true), or report no reload in progress (false).
    pub fn finish(&mut self, current: &[AxisSetup]) -> bool {
        if std::mem::take(&mut self.queued) {
            self.waiting = std::mem::take(&mut self.waiting_next);
            self.start(current);
            true
        } else {
            self.status.set(IDLE);
            false
        }
    }

    /// Shutdown began: no further review; the one that runs is left to end on its own.
    pub fn abandon(&mut self) {
        self.turn_away("the daemon is stopping: the file is not reviewed");
        self.queued = false;
        self.running = None;
        self.status.set(IDLE);
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::control::PidGains;

    const PID: &str = "[plant]
inertia = 1.04e-3
damping = 1.45e-3

[controller]
law = \"pid\"
period = 0.006
kp = 0.25
ki = 0.005
kd = 0.035

[trajectory]
accel = 500.0
speed = 100.0
distance = 80.0
";

    const PIIDD: &str = "[plant]
inertia = 1.04e-3
damping = 1.45e-3

[controller]
law = \"piidd\"
period = 0.006

[controller.tune]
kp = 0.25
ki = 0.005
kd = 0.035
rho = 4.0
";

    /// Two axes on one bus; b retunes its own kp.
    const TWO: &str = "[plant]
inertia = 1.04e-3
damping = 1.45e-3

[controller]
law = \"pid\"
period = 0.006
kp = 0.25
ki = 0.005
kd = 0.035

[[axis]]
name = \"a\"
node_id = 1

[[axis]]
name = \"b\"
node_id = 2
[axis.controller]
kp = 0.3
";

    struct Dir(PathBuf);
    impl Drop for Dir {
        fn drop(&mut self) {
            let _ = std::fs::remove_dir_all(&self.0);
        }
    }

    /// The running axes from `running`, and the path of a file holding `on_disk`.
    fn setup(name: &str, running: &str, on_disk: &str) -> (Dir, Vec<AxisSetup>, PathBuf) {
        let dir =
            std::env::temp_dir().join(format!("fracaxis-reload-{}-{name}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("axis.toml");
        let current = AxesConfig::parse(running, &path).unwrap().axes;
        std::fs::write(&path, on_disk).unwrap();
        (Dir(dir), current, path)
    }

    fn stable(_: &Gains, _: &Plant, _: &Config) -> GateResult {
        Ok(GateMargins::default())
    }

    /// The one axis' verdict.
    fn one(
        current: &[AxisSetup],
        path: &Path,
        check: &(dyn Fn(&Gains, &Plant, &Config) -> GateResult + Sync),
    ) -> Result<Gains, ReloadRefusal> {
        let mut v = review_reload(current, path, check)?;
        assert_eq!(v.len(), 1);
        v.remove(0).map(|r| r.gains)
    }

    fn not_live(e: ReloadRefusal) -> (String, String, String, Option<usize>, Vec<String>) {
        match e {
            ReloadRefusal::NotLive(n) => (n.key, n.was, n.now, n.line, n.more),
            other => panic!("not a NotLive refusal: {other}"),
        }
    }

    #[test]
    fn new_gains_are_accepted_and_checked_with_the_plant() {
        let (_d, current, path) = setup("ok", PID, &PID.replace("kp = 0.25", "kp = 0.3"));
        let seen = std::sync::Mutex::new(None);
        let gains = one(&current, &path, &|g, p, _| {
            *seen.lock().unwrap() = Some((*g, *p));
            Ok(GateMargins::default())
        })
        .unwrap();
        let expected = Gains::Pid(PidGains {
            kp: 0.3,
            ki: 0.005,
            kd: 0.035,
        });
        assert_eq!(gains, expected);
        let (g, p) = seen.into_inner().unwrap().unwrap();
        assert_eq!(g, expected);
        assert_eq!((p.inertia, p.damping), (1.04e-3, 1.45e-3));
    }

    /// `[controller.filter]` is live: a notch added (and then changed) is handed out with the
    /// gains, and the gate sees the loop with it.
    #[test]
    fn a_new_torque_filter_is_accepted_and_gated_with_it() {
        let notch = "\n[[controller.filter.notch]]\nfrequency = 40.0\ndepth = -20.0\nwidth = 8.0\n";
        let with = format!("{PID}{notch}");
        let (_d, current, path) = setup("filter", PID, &with);
        let seen = std::sync::Mutex::new(None);
        let mut v = review_reload(&current, &path, &|_, _, c| {
            *seen.lock().unwrap() = Some(c.controller.filter);
            Ok(GateMargins::default())
        })
        .unwrap();
        let r = v.remove(0).unwrap();
        let n: Vec<_> = r.filter.notches().copied().collect();
        assert_eq!(n.len(), 1);
        assert_eq!(
            (n[0].frequency, n[0].depth_db, n[0].width_hz()),
            (40.0, -20.0, 8.0)
        );
        assert_eq!(seen.into_inner().unwrap(), Some(r.filter));
        // The gains are the running ones: only the filter changed.
        assert_eq!(r.gains, current[0].config.controller.gains);
        // Removing it again is a change too, to no filter.
        let (_d2, current2, path2) = setup("filter-off", &with, PID);
        let r = review_reload(&current2, &path2, &stable)
            .unwrap()
            .remove(0)
            .unwrap();
        assert!(r.filter.is_none());
    }

    #[test]
    fn a_file_without_plant_is_refused_naming_it() {
        let start = PID.find("[plant]").unwrap();
        let end = start + PID[start..].find("[controller]").unwrap();
        let text = format!("{}{}", &PID[..start], &PID[end..]);
        let (_d, current, path) = setup("noplant", PID, &text);
        let e = one(&current, &path, &stable).unwrap_err();
        assert!(matches!(e, ReloadRefusal::Invalid(_)), "{e}");
        assert!(e.to_string().contains("needs a [plant] table"), "{e}");
    }

    /// Nothing but the gains is live: even the keys only the offline simulation reads are
    /// refused by name rather than taken and left unused.
    #[test]
    fn distance_and_horizon_are_refused_by_name() {
        let text = PID.replace("distance = 80.0", "distance = 40.0") + "\n[sim]\nhorizon = 3.0\n";
        let (_d, current, path) = setup("sim", PID, &text);
        let (key, was, now, line, more) = not_live(one(&current, &path, &stable).unwrap_err());
        assert_eq!(
            (key.as_str(), was.as_str(), now.as_str()),
            ("[trajectory].distance", "80.0", "40.0")
        );
        assert_eq!(line, Some(15));
        // [sim].horizon: the default 2 s before, 3 s now.
        assert_eq!(more, ["[sim].horizon"]);
    }

    #[test]
    fn a_default_written_out_is_no_change() {
        // memory defaults to 6 taps, [daemon].log_level to "info": writing them is no change.
        let text = PID.replace("period = 0.006", "period = 0.006\nmemory = 6")
            + "\n[daemon]\nlog_level = \"info\"\n";
        let (_d, current, path) = setup("defaults", PID, &text);
        assert!(one(&current, &path, &stable).is_ok());
    }

    /// The settings issue 19 found ignored: the state directory and the fault policy.
    #[test]
    fn state_and_fault_policy_are_refused_by_name_with_their_line() {
        for (extra, key, now) in [
            (
                "state = \"/tmp/elsewhere\"",
                "[daemon].state",
                "\"/tmp/elsewhere\"",
            ),
            (
                "fault_policy = \"this-axis\"",
                "[daemon].fault_policy",
                "\"this-axis\"",
            ),
        ] {
            let text = format!("{PID}\n[daemon]\n{extra}\n");
            let (_d, current, path) = setup("daemon", PID, &text);
            let e = one(&current, &path, &stable).unwrap_err();
            assert!(e.to_string().contains("restart"), "{e}");
            let (k, _, n, line, _) = not_live(e);
            assert_eq!((k.as_str(), n.as_str()), (key, now));
            assert_eq!(line, Some(18));
        }
    }

    #[test]
    fn broken_file_is_refused_with_its_line() {
        let (_d, current, path) = setup("syntax", PID, &PID.replace("ki = 0.005", "ki = "));
        let e = one(&current, &path, &stable).unwrap_err();
        assert!(
            matches!(&e, ReloadRefusal::Invalid(c) if c.line == Some(9)),
            "{e}"
        );
    }

    #[test]
    fn period_in_the_wrong_unit_is_refused() {
        let (_d, current, path) = setup("unit", PID, &PID.replace("period = 0.006", "period = 6"));
        let e = one(&current, &path, &stable).unwrap_err().to_string();
        assert!(e.contains("period") && e.contains("seconds"), "{e}");
    }

    #[test]
    fn negative_gain_is_refused() {
        let (_d, current, path) = setup("neg", PID, &PID.replace("kd = 0.035", "kd = -0.035"));
        let e = one(&current, &path, &stable).unwrap_err().to_string();
        assert!(e.contains("kd") && e.contains("-0.035"), "{e}");
    }

    #[test]
    fn rho_beyond_its_maximum_is_refused() {
        // The PID's corners are ω_c1,c2 = (kp ∓ √(kp² − 4 ki kd)) / (2 kd): 0.0201 and 7.122 rad/s,
        // so ρ_max = (ω_c2/ω_c1)^½ ≈ 18.8 and ρ = 25 is out of range.
        let (_d, current, path) = setup("rho", PIIDD, &PIIDD.replace("rho = 4.0", "rho = 25.0"));
        let e = one(&current, &path, &stable).unwrap_err().to_string();
        assert!(e.contains("rho = 25") && e.contains("18.8"), "{e}");
        // And a ρ inside the range is taken.
        let (_d, current, path) = setup("rho2", PIIDD, &PIIDD.replace("rho = 4.0", "rho = 3.0"));
        assert!(matches!(one(&current, &path, &stable), Ok(Gains::Piidd(_))));
    }

    #[test]
    fn changed_period_is_named_as_not_live() {
        let (_d, current, path) = setup(
            "period",
            PID,
            &PID.replace("period = 0.006", "period = 0.004"),
        );
        let e = one(&current, &path, &stable).unwrap_err();
        assert!(e.to_string().contains("restart"), "{e}");
        let (key, was, now, line, more) = not_live(e);
        assert_eq!(key, "[controller].period");
        assert_eq!((was.as_str(), now.as_str()), ("0.006", "0.004"));
        assert_eq!(line, Some(7));
        assert!(more.is_empty(), "{more:?}");
    }

    #[test]
    fn other_fixed_settings_are_named() {
        for (from, to, key) in [
            ("law = \"pid\"\nperiod = 0.006\nkp = 0.25\nki = 0.005\nkd = 0.035",
             "law = \"piidd\"\nperiod = 0.006\nkp = 0.25\nki = 0.005\nkhi = 0.0\nkd = 0.035\nkhd = 0.0",
             "[controller].law"),
            ("inertia = 1.04e-3", "inertia = 2e-3", "[plant].inertia"),
            ("period = 0.006", "period = 0.006\nmemory = 8", "[controller].memory"),
            ("speed = 100.0", "speed = 50.0", "[trajectory].speed"),
        ] {
            let text = PID.replace(from, to);
            assert_ne!(text, PID);
            let (_d, current, path) = setup("fixed", PID, &text);
            let (k, ..) = not_live(one(&current, &path, &stable).unwrap_err());
            assert_eq!(k, key);
        }
        let text = format!("{PID}\n[drive]\ncounts_per_rev = 4096\n");
        let (_d, current, path) = setup("drive", PID, &text);
        let e = one(&current, &path, &stable).unwrap_err().to_string();
        assert!(
            e.contains("[drive].counts_per_rev") && e.contains("4096"),
            "{e}"
        );
    }

    /// PI^λD^μ: its gains are live, its orders are not (they size the weight tables).
    #[test]
    fn the_orders_of_pilambdadmu_are_refused_its_gains_taken() {
        let pld = PID
            .replace("law = \"pid\"", "law = \"pilambdadmu\"")
            .replace("kd = 0.035", "kfd = 0.035\nlambda = 0.5\nmu = 0.5")
            .replace("ki = 0.005", "kfi = 0.005");
        let (_d, current, path) = setup("pld", &pld, &pld.replace("mu = 0.5", "mu = 0.75"));
        let (k, was, now, ..) = not_live(one(&current, &path, &stable).unwrap_err());
        assert_eq!(
            (k.as_str(), was.as_str(), now.as_str()),
            ("[controller].mu", "0.5", "0.75")
        );
        let (_d, current, path) = setup("pld2", &pld, &pld.replace("kp = 0.25", "kp = 0.3"));
        match one(&current, &path, &stable).unwrap() {
            Gains::PiLambdaDMu(g) => assert_eq!((g.kp, g.lambda, g.mu), (0.3, 0.5, 0.5)),
            other => panic!("{other:?}"),
        }
    }

    /// A key changed inside one `[[axis]]` table is reviewed for that axis: the other axis'
    /// new gains are taken, this one's refusal names the key and the line in its own table.
    #[test]
    fn a_key_of_one_axis_table_is_reviewed_for_that_axis() {
        let text = TWO
            .replace("kp = 0.3\n", "kp = 0.35\n[axis.drive]\nheartbeat_ms = 50\n")
            .replace("kp = 0.25", "kp = 0.2");
        let (_d, current, path) = setup("two", TWO, &text);
        let v = review_reload(&current, &path, &stable).unwrap();
        assert_eq!(v.len(), 2);
        assert!(
            matches!(&v[0], Ok(r) if matches!(r.gains, Gains::Pid(g) if g.kp == 0.2)),
            "{v:?}"
        );
        match v.into_iter().nth(1).unwrap() {
            Err(e) => {
                let (k, was, now, line, more) = not_live(e);
                assert_eq!(
                    (k.as_str(), was.as_str(), now.as_str()),
                    ("[drive].heartbeat_ms", "100", "50")
                );
                assert_eq!(line, Some(22));
                assert!(more.is_empty());
            }
            Ok(r) => panic!("axis b taken: {r:?}"),
        }
        // A key of the top-level tables that both inherit is refused for both.
        let text = TWO.replace("damping = 1.45e-3", "damping = 2e-3");
        let (_d, current, path) = setup("two-top", TWO, &text);
        for v in review_reload(&current, &path, &stable).unwrap() {
            let (k, _, _, line, _) = not_live(v.unwrap_err());
            assert_eq!((k.as_str(), line), ("[plant].damping", Some(3)));
        }
        // An axis added, or renamed, is refused for the file.
        let text = format!("{TWO}\n[[axis]]\nname = \"c\"\nnode_id = 3\n");
        let (_d, current, path) = setup("three", TWO, &text);
        let e = review_reload(&current, &path, &stable).unwrap_err();
        assert!(
            matches!(&e, ReloadRefusal::AxesChanged { now, .. } if now.len() == 3),
            "{e}"
        );
    }

    #[test]
    fn unstable_verdict_is_refused_with_its_reason() {
        let (_d, current, path) = setup("unstable", PID, &PID.replace("kp = 0.25", "kp = 90.0"));
        let e = one(&current, &path, &|_, _, _| {
            Err("root at arg 12° < 45°".into())
        })
        .unwrap_err();
        assert!(
            matches!(&e, ReloadRefusal::Unstable(r) if r.contains("12°")),
            "{e}"
        );
        assert!(e.to_string().contains("gain gate"), "{e}");
    }

    /// The daemon's own check: gains stable in the continuous ideal but not as sampled at 6 ms
    /// are refused, naming the spectral radius; the paper's PID passes.
    #[test]
    fn the_gain_gate_refuses_a_sampled_unstable_set() {
        let hot = PID
            .replace("kp = 0.25", "kp = 25.0")
            .replace("ki = 0.005", "ki = 0.5")
            .replace("kd = 0.035", "kd = 3.5");
        let (_d, current, path) = setup("sampled", PID, &hot);
        let e = one(&current, &path, &gain_gate).unwrap_err().to_string();
        assert!(
            e.contains("sampled loop unstable") && e.contains("spectral radius"),
            "{e}"
        );
        let (_d, current, path) = setup("paper", PID, PID);
        assert!(one(&current, &path, &gain_gate).is_ok());
    }

    /// A reloaded file whose `[trajectory]` would exceed `[safety].max_speed` or `max_accel` is
    /// refused as invalid, with the figures (before any live-change rule is looked at).
    #[test]
    fn a_trapezoid_beyond_the_safety_limits_is_refused() {
        for (extra, want) in [
            (
                "\n[safety]\nmax_speed = 80.0\n",
                "[trajectory].speed 100 rad/s exceeds [safety].max_speed 80 rad/s",
            ),
            (
                "\n[safety]\nmax_accel = 400.0\n",
                "[trajectory].accel 500 rad/s² exceeds [safety].max_accel 400 rad/s²",
            ),
        ] {
            let (_d, current, path) = setup("safety", PID, &format!("{PID}{extra}"));
            let e = one(&current, &path, &stable).unwrap_err();
            assert!(matches!(e, ReloadRefusal::Invalid(_)), "{e}");
            assert!(e.to_string().contains(want), "{e}");
        }
    }

    #[test]
    fn missing_file_is_refused() {
        let (_d, current, path) = setup("missing", PID, PID);
        std::fs::remove_file(&path).unwrap();
        let e = one(&current, &path, &stable).unwrap_err().to_string();
        assert!(e.contains("cannot read"), "{e}");
    }

    /// The review on its thread: a SIGHUP during it asks for exactly one more; the status
    /// says so until the verdicts are taken.
    #[test]
    fn reviews_run_one_at_a_time_and_a_request_meanwhile_queues_one_more() {
        let (_d, current, path) = setup("worker", PID, &PID.replace("kp = 0.25", "kp = 0.3"));
        let (go_tx, go_rx) = std::sync::mpsc::channel::<()>();
        let go_rx = std::sync::Mutex::new(go_rx);
        let calls = Arc::new(std::sync::atomic::AtomicUsize::new(0));
        let counted = calls.clone();
        let mut reviews = Reviews::new(
            &path,
            Arc::new(move |_: &Gains, _: &Plant, _: &Config| {
                counted.fetch_add(1, Ordering::SeqCst);
                go_rx.lock().unwrap().recv().map_err(|e| e.to_string())?;
                Ok(GateMargins::default())
            }),
        );
        let status = reviews.status();
        assert_eq!(status.describe(), None);
        assert_eq!(reviews.request(&current), Asked::Started);
        assert_eq!(status.describe(), Some("in progress"));
        assert_eq!(reviews.request(&current), Asked::Queued);
        assert_eq!(reviews.request(&current), Asked::AlreadyQueued);
        assert!(status.describe().unwrap().contains("one more"));
        let rt = tokio::runtime::Builder::new_current_thread()
            .build()
            .unwrap();
        go_tx.send(()).unwrap();
        let v = rt.block_on(reviews.verdict()).unwrap();
        assert!(matches!(&v[0], Ok(r) if matches!(r.gains, Gains::Pid(g) if g.kp == 0.3)));
        assert!(status.describe().is_some(), "in progress until applied");
        assert!(reviews.finish(&current), "the queued review begins");
        go_tx.send(()).unwrap();
        rt.block_on(reviews.verdict()).unwrap();
        assert!(!reviews.finish(&current));
        assert_eq!(status.describe(), None);
        assert_eq!(
            calls.load(Ordering::SeqCst),
            2,
            "three requests, two reviews"
        );
    }
}
