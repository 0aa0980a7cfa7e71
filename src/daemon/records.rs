//! Move records: for each move a CSV trace and one JSON line of its metrics in `moves.jsonl`.
//!
//! The RT thread offers [`TraceSample`]s (plain `Copy` values) to a lock-free
//! [`TraceQueue`]; it never waits and never allocates: a full queue drops the sample, and the
//! record counts the cycles it misses by their index `k`. A tokio task ([`run_recorder`]) drains
//! the queue and writes the files. A move's CSV is flushed and closed when the move ends —
//! completed, stopped or faulted — and at shutdown, when a move still open is closed as
//! interrupted. A failing disk loses records and is logged; it never reaches the loop.
//!
//! CSV columns: `t,theta_ref,theta,e,M,latency_us,saturated,drive_limit,velocity_actual,
//! torque_actual` (s, rad, rad, rad, N·m, µs, 0/1, 0/1, rad/s, N·m), numbers in their shortest
//! exact form; `saturated` is 1 in a cycle where the law was at the host torque limit (its
//! output clipped), `drive_limit` 1 where the drive's statusword reported its internal limit
//! active (bit 11); `velocity_actual` and `torque_actual` are the drive's own 0x606C and 0x6077
//! of the cycle's TPDO2 (`[drive].feedback`), empty cells where there is none (feedback off, or
//! the TPDO2 of that cycle missed). `M` is the torque the cycle commands; the drive applies it
//! after the cycle, so `torque_actual` of a cycle reports the `M` of the cycle before,
//! quantised to per mille of the rated torque (and within the drive's limit). JSON line: `{"move","csv","start",
//! "end","started_unix","outcome","samples","missing","e_max","e_mean","m_max","e_c",
//! "saturated_cycles","drive_limit_cycles"}` and, for a move ended by a fault, `"flight"`: the
//! fault's flight record ([`crate::daemon::flight`]); figures as [`MetricsAccumulator`] makes them over
//! the samples received, and the samples with each flag set.
//!
//! Each move beside its prediction ([`crate::daemon::prediction`], which says what it covers):
//! with a [`Predictor`] ([`Recorder::with_prediction`]) fed every cycle ([`Recorder::absorb`]),
//! the line also has `"predicted": {"e_max","e_mean","m_max","e_c","theta0","omega0",
//! "omega_from","memory_exact"}` (the figures the model predicts for the same cycles, and the
//! state it started from) and `"deviation_pct"`; and when the move ends its CSV is rewritten
//! with two more columns, [`PREDICTED_COLUMNS`]: `theta_pred,M_pred` (rad, N·m), the
//! prediction's θ and M of each cycle (while the move runs the file has the measured columns
//! only), and an SVG of the same name is written beside it (θ_ref and θ, e, M over t: measured
//! solid, predicted dashed), named in the line as `"svg"`. A move that cannot be predicted (no samples, the simulation refused) has
//! `"predicted": null` and says why in the log. [`DriftWatch`] turns three such moves in a row
//! beyond `[daemon].model_drift_pct` into a WARN line and a [`DriftEvent`]
//! ([`Recorder::take_drift_events`]).

use std::fs::{File, OpenOptions};
use std::io::{self, BufWriter, Write};
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::time::{Duration, SystemTime, UNIX_EPOCH};

use crossbeam_queue::ArrayQueue;
use serde_json::json;

use crate::axis::{AxisEvent, MoveEnd, Telemetry};
use crate::control::LiveTuning;
use crate::daemon::prediction::{DriftEvent, DriftWatch, Figure, MoveStart, Predictor};
use crate::metrics::MetricsAccumulator;

/// The CSV column of t, s.
pub const COL_T: &str = "t";
/// The CSV column of θ_ref, rad.
pub const COL_THETA_REF: &str = "theta_ref";
/// The CSV column of θ as measured, rad.
pub const COL_THETA: &str = "theta";
/// The CSV column of e = θ_ref − θ, rad.
pub const COL_ERROR: &str = "e";
/// The CSV column of M as commanded, N·m.
pub const COL_TORQUE: &str = "M";
/// The CSV column of the cycle's wake-up latency, µs.
pub const COL_LATENCY: &str = "latency_us";
/// The CSV column of the law at the host torque limit, 0/1.
pub const COL_SATURATED: &str = "saturated";
/// The CSV column of the drive's internal limit (statusword bit 11), 0/1.
pub const COL_DRIVE_LIMIT: &str = "drive_limit";
/// The CSV column of the drive's velocity actual (0x606C, TPDO2), rad/s; empty without it.
pub const COL_VELOCITY_ACTUAL: &str = "velocity_actual";
/// The CSV column of the drive's torque actual (0x6077, TPDO2), N·m; empty without it.
pub const COL_TORQUE_ACTUAL: &str = "torque_actual";
/// The CSV header, in the order the columns are written; readers find columns by name
/// ([`crate::identify::Record::from_csv`]).
pub const CSV_COLUMNS: [&str; 10] = [
    COL_T,
    COL_THETA_REF,
    COL_THETA,
    COL_ERROR,
    COL_TORQUE,
    COL_LATENCY,
    COL_SATURATED,
    COL_DRIVE_LIMIT,
    COL_VELOCITY_ACTUAL,
    COL_TORQUE_ACTUAL,
];

/// The prediction's θ, rad, in a move's CSV once the move has ended.
pub const COL_THETA_PRED: &str = "theta_pred";
/// The prediction's M, N·m, likewise.
pub const COL_TORQUE_PRED: &str = "M_pred";
/// The columns a move's CSV has after [`CSV_COLUMNS`] once its prediction is in.
pub const PREDICTED_COLUMNS: [&str; 2] = [COL_THETA_PRED, COL_TORQUE_PRED];

/// How a move ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum MoveOutcome {
    /// It reached its target.
    Completed,
    /// A stop request ended it.
    Stopped,
    /// A fault ended it; the reason is one of the RT side's fixed texts.
    Fault(&'static str),
}

impl MoveOutcome {
    /// `completed`, `stopped` or `fault: <reason>`.
    pub fn text(&self) -> String {
        match self {
            MoveOutcome::Completed => "completed".into(),
            MoveOutcome::Stopped => "stopped".into(),
            MoveOutcome::Fault(reason) => format!("fault: {reason}"),
        }
    }
}

/// What a [`TraceSample`] is.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Mark {
    /// A move begins at `t`; the measured fields are not used.
    Start,
    /// One control cycle of the move.
    Sample,
    /// The move ends at `t` with this outcome; the measured fields are not used.
    End(MoveOutcome),
}

/// One cycle of a move as the RT thread hands it over. `Copy`, no heap.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TraceSample {
    /// The move it belongs to.
    pub move_id: u64,
    /// The cycle index; consecutive samples of a move have consecutive `k`.
    pub k: u64,
    /// What this is.
    pub mark: Mark,
    /// Time, s.
    pub t: f64,
    /// θ_ref, rad.
    pub theta_ref: f64,
    /// θ, rad.
    pub theta: f64,
    /// e = θ_ref − θ, rad.
    pub error: f64,
    /// M, N·m.
    pub torque: f64,
    /// How late the cycle woke, µs.
    pub latency_us: u32,
    /// The law was at the host torque limit.
    pub saturated: bool,
    /// The drive reported its internal limit active (statusword bit 11).
    pub drive_limit: bool,
    /// The drive's velocity actual, rad/s (NaN: none this cycle).
    pub velocity_actual: f64,
    /// The drive's torque actual, N·m (NaN: none this cycle).
    pub torque_actual: f64,
}

impl TraceSample {
    /// The record's sample of one cycle the RT side measured (of move `s.move_id`).
    pub fn of_cycle(s: &crate::axis::CycleSample) -> Self {
        Self {
            move_id: s.move_id,
            k: s.k,
            mark: Mark::Sample,
            t: s.t,
            theta_ref: s.reference,
            theta: s.position,
            error: s.error,
            torque: s.torque,
            latency_us: (s.latency_ns / 1000).min(u32::MAX as u64) as u32,
            saturated: s.saturated,
            drive_limit: s.drive_limit,
            velocity_actual: s.velocity_actual,
            torque_actual: s.torque_actual,
        }
    }

    /// The start marker of move `move_id` at cycle `k`, time `t`.
    pub fn start(move_id: u64, k: u64, t: f64) -> Self {
        Self::marker(move_id, k, t, Mark::Start)
    }

    /// The end marker of move `move_id` at cycle `k`, time `t`.
    pub fn end(move_id: u64, k: u64, t: f64, outcome: MoveOutcome) -> Self {
        Self::marker(move_id, k, t, Mark::End(outcome))
    }

    fn marker(move_id: u64, k: u64, t: f64, mark: Mark) -> Self {
        Self {
            move_id,
            k,
            mark,
            t,
            theta_ref: 0.0,
            theta: 0.0,
            error: 0.0,
            torque: 0.0,
            latency_us: 0,
            saturated: false,
            drive_limit: false,
            velocity_actual: f64::NAN,
            torque_actual: f64::NAN,
        }
    }
}

/// A measured value as its CSV cell: the number, or nothing when there is none (NaN).
struct Cell(f64);

impl std::fmt::Display for Cell {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        if self.0.is_nan() {
            Ok(())
        } else {
            write!(f, "{}", self.0)
        }
    }
}

/// The CSV header line ([`CSV_COLUMNS`]).
pub fn write_csv_header(w: &mut impl Write) -> io::Result<()> {
    writeln!(w, "{}", CSV_COLUMNS.join(","))
}

/// One sample as its CSV line, in the order of [`CSV_COLUMNS`].
pub fn write_csv_row(w: &mut impl Write, s: &TraceSample) -> io::Result<()> {
    writeln!(
        w,
        "{},{},{},{},{},{},{},{},{},{}",
        s.t,
        s.theta_ref,
        s.theta,
        s.error,
        s.torque,
        s.latency_us,
        u8::from(s.saturated),
        u8::from(s.drive_limit),
        Cell(s.velocity_actual),
        Cell(s.torque_actual)
    )
}

/// The queue from the RT thread to the recorder.
pub type TraceQueue = ArrayQueue<TraceSample>;

/// Offer a sample from the RT thread: never blocks or allocates; false if the queue was full and
/// the sample dropped.
#[inline]
pub fn offer(queue: &TraceQueue, sample: TraceSample) -> bool {
    queue.push(sample).is_ok()
}

/// The file of the metrics lines, inside the records directory.
pub const MOVES_FILE: &str = "moves.jsonl";

struct OpenMove {
    id: u64,
    csv_name: String,
    csv: BufWriter<File>,
    metrics: MetricsAccumulator,
    start: f64,
    last_t: f64,
    started_unix: f64,
    next_k: Option<u64>,
    missing: u64,
    saturated: u64,
    drive_limit: u64,
    /// The state the move began in, taken at its first cycle ([`Recorder::absorb`]).
    prediction_start: Option<MoveStart>,
    /// The cycle index of the first sample.
    first_k: Option<u64>,
    /// θ_ref of each cycle from the first (a lost cycle repeats the one before).
    reference: Vec<f64>,
    /// Whether each cycle's sample came.
    measured: Vec<bool>,
    /// The samples, for the CSV with the prediction (only with a predictor).
    rows: Vec<TraceSample>,
}

/// Writes move records into a directory.
pub struct Recorder {
    dir: PathBuf,
    period: f64,
    open: Option<OpenMove>,
    /// A move whose record failed: its remaining samples are skipped.
    failed: Option<u64>,
    /// The flight record of the fault that ends the open move ([`Recorder::set_flight`]).
    flight: Option<String>,
    /// Predicts each move, if there is a model.
    predictor: Option<Predictor>,
    drift: DriftWatch,
    drift_events: Vec<DriftEvent>,
}

impl Recorder {
    /// Records into `dir` (created if missing), metrics over samples `period` s apart.
    pub fn new(dir: &Path, period: f64) -> io::Result<Self> {
        std::fs::create_dir_all(dir).map_err(|e| {
            io::Error::new(e.kind(), format!("cannot create {}: {e}", dir.display()))
        })?;
        Ok(Self {
            dir: dir.to_owned(),
            period,
            open: None,
            failed: None,
            flight: None,
            predictor: None,
            drift: DriftWatch::new(crate::config::DEFAULT_MODEL_DRIFT_PCT),
            drift_events: Vec::new(),
        })
    }

    /// Predict each move with `predictor` and warn when [`crate::daemon::prediction::DRIFT_MOVES`]
    /// moves in a row deviate beyond `drift_pct` % ([`crate::daemon::prediction`]).
    pub fn with_prediction(mut self, predictor: Predictor, drift_pct: f64) -> Self {
        self.predictor = Some(predictor);
        self.drift = DriftWatch::new(drift_pct);
        self
    }

    /// The drift warnings raised since the last call, oldest first (each was also logged).
    pub fn take_drift_events(&mut self) -> Vec<DriftEvent> {
        std::mem::take(&mut self.drift_events)
    }

    /// The loop installed `tuning` (its [`AxisEvent::TuningApplied`], the filter found by the
    /// tuning's number): the predictor's shadow law takes it as the loop's did.
    pub fn tuning_applied(&mut self, tuning: LiveTuning) {
        if let Some(p) = self.predictor.as_mut() {
            p.tuning_applied(tuning);
        }
    }

    /// What the loop reported, as the daemon's services hand it on: every cycle feeds the
    /// predictor's shadow law, a move's cycles and its start and end markers the record.
    /// Installed tunings reach the predictor through [`Recorder::tuning_applied`] (the event
    /// names its filter by number only). Errors are logged (a record that fails is abandoned).
    pub fn absorb(&mut self, t: &Telemetry) {
        let sample = match *t {
            Telemetry::Sample(s) => {
                if let (Some(p), Some(open)) = (&self.predictor, self.open.as_mut()) {
                    if s.move_id == open.id && open.first_k.is_none() {
                        open.prediction_start = Some(p.start_of(&s));
                    }
                }
                if let Some(p) = self.predictor.as_mut() {
                    p.observe(&s);
                }
                if s.move_id == 0 {
                    return;
                }
                TraceSample::of_cycle(&s)
            }
            Telemetry::Event {
                k,
                event: AxisEvent::MoveStarted { id, .. },
                ..
            } => TraceSample::start(id, k, k as f64 * self.period),
            Telemetry::Event {
                k,
                event: AxisEvent::MoveEnded { id, end },
                ..
            } => {
                let outcome = match end {
                    MoveEnd::Completed => MoveOutcome::Completed,
                    MoveEnd::Stopped => MoveOutcome::Stopped,
                    MoveEnd::Fault(f) => MoveOutcome::Fault(f.label()),
                    MoveEnd::Shutdown => MoveOutcome::Fault("daemon shutdown"),
                };
                TraceSample::end(id, k, k as f64 * self.period, outcome)
            }
            _ => return,
        };
        if let Err(e) = self.record(sample) {
            tracing::error!("move record: {e}");
        }
    }

    /// The fault about to end the open move has the flight record `file`
    /// ([`crate::daemon::flight`]): the move's line in `moves.jsonl` names it as `"flight"`.
    pub fn set_flight(&mut self, file: String) {
        self.flight = Some(file);
    }

    /// Whether a move's record is open.
    pub fn in_move(&self) -> bool {
        self.open.is_some()
    }

    /// Take one sample. Errors are the disk's; the move in question is abandoned.
    pub fn record(&mut self, s: TraceSample) -> io::Result<()> {
        let result = self.record_inner(s);
        if result.is_err() {
            self.failed = self.open.take().map(|m| m.id).or(Some(s.move_id));
        }
        result
    }

    fn record_inner(&mut self, s: TraceSample) -> io::Result<()> {
        match s.mark {
            Mark::Start => {
                if let Some(open) = &self.open {
                    let text = format!("interrupted: move {} started", s.move_id);
                    let id = open.id;
                    tracing::warn!(move_id = id, "move had no end marker");
                    self.close(s.t, &text, false)?;
                }
                self.failed = None;
                self.flight = None;
                self.open = Some(self.begin(s)?);
            }
            Mark::Sample => {
                let Some(m) = self.open.as_mut().filter(|m| m.id == s.move_id) else {
                    return Ok(()); // outside a move, or of a move whose record failed
                };
                if let Some(next) = m.next_k {
                    m.missing += s.k.saturating_sub(next);
                }
                m.next_k = Some(s.k + 1);
                if self.predictor.is_some() {
                    let first = *m.first_k.get_or_insert(s.k);
                    let i = s.k.saturating_sub(first) as usize;
                    while m.reference.len() < i {
                        let last = m.reference.last().copied().unwrap_or(s.theta_ref);
                        m.reference.push(last);
                        m.measured.push(false);
                    }
                    if m.reference.len() == i {
                        m.reference.push(s.theta_ref);
                        m.measured.push(true);
                        m.rows.push(s);
                    }
                } else {
                    m.first_k.get_or_insert(s.k);
                }
                m.last_t = s.t;
                m.metrics.add(s.error, s.torque);
                m.saturated += u64::from(s.saturated);
                m.drive_limit += u64::from(s.drive_limit);
                write_csv_row(&mut m.csv, &s)?;
            }
            Mark::End(outcome) => {
                if self.open.as_ref().is_some_and(|m| m.id == s.move_id) {
                    let counts = matches!(outcome, MoveOutcome::Completed | MoveOutcome::Stopped);
                    self.close(s.t, &outcome.text(), counts)?;
                }
            }
        }
        Ok(())
    }

    fn begin(&self, s: TraceSample) -> io::Result<OpenMove> {
        let now = SystemTime::now()
            .duration_since(UNIX_EPOCH)
            .unwrap_or(Duration::ZERO);
        let csv_name = format!("move-{}-{}.csv", now.as_millis(), s.move_id);
        let path = self.dir.join(&csv_name);
        let file = File::create(&path).map_err(|e| {
            io::Error::new(e.kind(), format!("cannot create {}: {e}", path.display()))
        })?;
        let mut csv = BufWriter::new(file);
        write_csv_header(&mut csv)?;
        Ok(OpenMove {
            id: s.move_id,
            csv_name,
            csv,
            metrics: MetricsAccumulator::new(self.period),
            start: s.t,
            last_t: s.t,
            started_unix: now.as_secs_f64(),
            next_k: None,
            missing: 0,
            saturated: 0,
            drive_limit: 0,
            prediction_start: None,
            first_k: None,
            reference: Vec::new(),
            measured: Vec::new(),
            rows: Vec::new(),
        })
    }

    /// Flush and close the open move's CSV and append its metrics line; `counts`: the move
    /// ended as the model can predict (completed or stopped), so it counts toward the drift
    /// warning.
    fn close(&mut self, end: f64, outcome: &str, counts: bool) -> io::Result<()> {
        let Some(m) = self.open.take() else {
            return Ok(());
        };
        let mut file = m.csv.into_inner().map_err(|e| e.into_error())?;
        file.flush()?;
        drop(file);
        let f = m.metrics.metrics();
        let mut predicted = serde_json::Value::Null;
        let mut svg_name = None;
        let mut deviation = serde_json::Value::Null;
        if let (Some(p), Some(start)) = (&self.predictor, &m.prediction_start) {
            match p.predict(start, &m.reference, &m.measured) {
                Ok(pred) if m.metrics.samples() > 0 => {
                    let pf = pred.metrics;
                    let dev = p.deviation_pct(&f, &pf);
                    predicted = json!({
                        "e_max": pf.e_max,
                        "e_mean": pf.e_mean,
                        "m_max": pf.m_max,
                        "e_c": pf.e_c,
                        "theta0": start.theta,
                        "omega0": start.omega,
                        "omega_from": start.omega_from.text(),
                        "memory_exact": start.memory_exact,
                    });
                    deviation = json!(dev);
                    let path = self.dir.join(&m.csv_name);
                    if let Err(e) = write_predicted_csv(&path, &m.rows, m.first_k, &pred) {
                        tracing::warn!(move_id = m.id, "the move's CSV lacks its prediction: {e}");
                    }
                    let svg = path.with_extension("svg");
                    let title = format!(
                        "move {} ({outcome}): measured solid, predicted dashed",
                        m.id
                    );
                    match move_figure(&title, &m.rows, m.first_k, &pred).write_svg(&svg) {
                        Ok(()) => {
                            svg_name = svg.file_name().map(|n| n.to_string_lossy().into_owned())
                        }
                        Err(e) => tracing::warn!(move_id = m.id, "the move's SVG is lost: {e}"),
                    }
                    if counts {
                        if let Some(event) = self.drift.observe(m.id, dev, Figure::all(&f, &pf)) {
                            tracing::warn!(move_id = m.id, "{event}");
                            self.drift_events.push(event);
                        }
                    }
                }
                Ok(_) => {}
                Err(e) => tracing::warn!(move_id = m.id, "no prediction of the move: {e}"),
            }
        }
        let mut line = json!({
            "move": m.id,
            "csv": m.csv_name,
            "start": m.start,
            "end": end,
            "started_unix": m.started_unix,
            "outcome": outcome,
            "samples": m.metrics.samples(),
            "missing": m.missing,
            "e_max": f.e_max,
            "e_mean": f.e_mean,
            "m_max": f.m_max,
            "e_c": f.e_c,
            "saturated_cycles": m.saturated,
            "drive_limit_cycles": m.drive_limit,
        });
        if let (Some(o), true) = (line.as_object_mut(), self.predictor.is_some()) {
            o.insert("predicted".into(), predicted);
            o.insert("deviation_pct".into(), deviation);
            if let Some(svg) = svg_name {
                o.insert("svg".into(), json!(svg));
            }
        }
        if let (Some(flight), Some(o)) = (self.flight.take(), line.as_object_mut()) {
            o.insert("flight".into(), json!(flight));
        }
        let path = self.dir.join(MOVES_FILE);
        let mut log = OpenOptions::new()
            .create(true)
            .append(true)
            .open(&path)
            .map_err(|e| {
                io::Error::new(e.kind(), format!("cannot open {}: {e}", path.display()))
            })?;
        writeln!(log, "{line}")?;
        log.flush()?;
        tracing::info!(move_id = m.id, outcome, e_max = f.e_max, "move recorded");
        Ok(())
    }

    /// Take everything queued; returns how many samples were taken.
    pub fn drain(&mut self, queue: &TraceQueue) -> usize {
        let mut n = 0;
        while let Some(s) = queue.pop() {
            n += 1;
            if self.failed == Some(s.move_id) && s.mark != Mark::Start {
                continue;
            }
            if let Err(e) = self.record(s) {
                tracing::warn!(move_id = s.move_id, dir = %self.dir.display(), "move record lost: {e}");
            }
        }
        n
    }

    /// At shutdown: close a move still open as `interrupted: <why>`, its last sample's time as
    /// its end.
    pub fn finish(&mut self, why: &str) -> io::Result<()> {
        let end = match &self.open {
            Some(m) => m.last_t,
            None => return Ok(()),
        };
        self.close(end, &format!("interrupted: {why}"), false)
    }
}

/// A move's figure: θ_ref and θ, e, M over t, measured solid and predicted dashed.
fn move_figure(
    title: &str,
    rows: &[TraceSample],
    first_k: Option<u64>,
    pred: &crate::daemon::prediction::Prediction,
) -> crate::plot::Figure {
    use crate::plot::{Figure, Series};
    let first = first_k.unwrap_or(0);
    let at = |s: &TraceSample| s.k.saturating_sub(first) as usize;
    let series =
        |label: &str, color: usize, dashed: bool, y: &dyn Fn(&TraceSample) -> Option<f64>| Series {
            label: label.into(),
            points: rows.iter().filter_map(|s| y(s).map(|v| (s.t, v))).collect(),
            color,
            dashed,
        };
    let theta_pred = |s: &TraceSample| pred.theta.get(at(s)).copied();
    Figure::time_history(
        title,
        vec![
            series("θ_ref", 2, false, &|s| Some(s.theta_ref)),
            series("θ measured", 0, false, &|s| Some(s.theta)),
            series("θ predicted", 1, true, &theta_pred),
        ],
        vec![
            series("e measured", 0, false, &|s| Some(s.error)),
            series("e predicted", 1, true, &|s| {
                theta_pred(s).map(|t| s.theta_ref - t)
            }),
        ],
        vec![
            series("M measured", 0, false, &|s| Some(s.torque)),
            series("M predicted", 1, true, &|s| pred.torque.get(at(s)).copied()),
        ],
    )
}

/// Rewrite a move's CSV at `path` with the prediction's columns ([`PREDICTED_COLUMNS`]): each
/// sample's row, then θ and M predicted for its cycle. Written beside and renamed over, so the
/// file is whole at every instant.
fn write_predicted_csv(
    path: &Path,
    rows: &[TraceSample],
    first_k: Option<u64>,
    pred: &crate::daemon::prediction::Prediction,
) -> io::Result<()> {
    let Some(first) = first_k else {
        return Ok(());
    };
    let mut tmp = path.as_os_str().to_owned();
    tmp.push(".tmp");
    let tmp = PathBuf::from(tmp);
    let mut w = BufWriter::new(File::create(&tmp)?);
    writeln!(
        w,
        "{},{}",
        CSV_COLUMNS.join(","),
        PREDICTED_COLUMNS.join(",")
    )?;
    for s in rows {
        let mut line = Vec::with_capacity(128);
        write_csv_row(&mut line, s)?;
        line.pop(); // its newline
        w.write_all(&line)?;
        let i = s.k.saturating_sub(first) as usize;
        match (pred.theta.get(i), pred.torque.get(i)) {
            (Some(th), Some(m)) => writeln!(w, ",{th},{m}")?,
            _ => writeln!(w, ",,")?,
        }
    }
    w.into_inner().map_err(|e| e.into_error())?.sync_all()?;
    std::fs::rename(&tmp, path)
}

/// Drain `queue` into `recorder` every `poll` until `shutdown`, then drain what is left and close
/// an open move.
pub async fn run_recorder(
    mut recorder: Recorder,
    queue: Arc<TraceQueue>,
    poll: Duration,
    shutdown: impl std::future::Future<Output = ()>,
) {
    tokio::pin!(shutdown);
    let mut ticks = tokio::time::interval(poll);
    ticks.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Delay);
    loop {
        tokio::select! {
            _ = &mut shutdown => break,
            _ = ticks.tick() => { recorder.drain(&queue); }
        }
    }
    recorder.drain(&queue);
    if let Err(e) = recorder.finish("daemon shutdown") {
        tracing::warn!("last move record lost: {e}");
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use serde_json::Value;

    struct Dir(PathBuf);
    impl Drop for Dir {
        fn drop(&mut self) {
            let _ = std::fs::remove_dir_all(&self.0);
        }
    }

    fn dir(name: &str) -> Dir {
        let d =
            std::env::temp_dir().join(format!("fracaxis-records-{}-{name}", std::process::id()));
        let _ = std::fs::remove_dir_all(&d);
        Dir(d)
    }

    fn sample(move_id: u64, k: u64, t: f64, r: f64, th: f64, m: f64, lat: u32) -> TraceSample {
        TraceSample {
            move_id,
            k,
            mark: Mark::Sample,
            t,
            theta_ref: r,
            theta: th,
            error: r - th,
            torque: m,
            latency_us: lat,
            saturated: m.abs() >= 3.0,
            drive_limit: lat == 30,
            // The drive's feedback of some cycles only: none where the latency is odd.
            velocity_actual: if lat % 2 == 0 { th * 10.0 } else { f64::NAN },
            torque_actual: if lat % 2 == 0 { m / 2.0 } else { f64::NAN },
        }
    }

    fn lines(dir: &Path) -> Vec<Value> {
        std::fs::read_to_string(dir.join(MOVES_FILE))
            .unwrap()
            .lines()
            .map(|l| serde_json::from_str(l).unwrap())
            .collect()
    }

    fn close(a: f64, b: f64) -> bool {
        (a - b).abs() <= 1e-15 * b.abs().max(1.0)
    }

    #[test]
    fn moves_are_written_with_metrics_computed_by_hand() {
        let d = dir("hand");
        let q = TraceQueue::new(64);
        let mut rec = Recorder::new(&d.0, 0.006).unwrap();
        // Move 1: three samples, e = 0.5, −0.25, 0.125 and M = 0.5, −1.5, 1.0.
        assert!(offer(&q, TraceSample::start(1, 100, 0.6)));
        offer(&q, sample(1, 101, 0.606, 1.0, 0.5, 0.5, 12));
        offer(&q, sample(1, 102, 0.612, 2.0, 2.25, -1.5, 30));
        offer(&q, sample(1, 103, 0.618, 3.0, 2.875, 1.0, 7));
        offer(&q, TraceSample::end(1, 104, 0.624, MoveOutcome::Completed));
        // Move 2: cycle 202 lost, then a fault.
        offer(&q, TraceSample::start(2, 200, 1.2));
        offer(&q, sample(2, 201, 1.206, 0.0, 0.25, 2.0, 5));
        offer(&q, sample(2, 203, 1.218, 0.0, -0.5, -3.0, 6));
        offer(
            &q,
            TraceSample::end(2, 204, 1.224, MoveOutcome::Fault("following error")),
        );
        // A stray sample outside any move is ignored.
        offer(&q, sample(3, 300, 2.0, 1.0, 1.0, 1.0, 1));
        assert_eq!(rec.drain(&q), 10);
        assert!(!rec.in_move());

        let l = lines(&d.0);
        assert_eq!(l.len(), 2);
        let a = &l[0];
        assert_eq!(
            (a["move"].as_u64(), a["outcome"].as_str()),
            (Some(1), Some("completed"))
        );
        assert_eq!(
            (a["start"].as_f64(), a["end"].as_f64()),
            (Some(0.6), Some(0.624))
        );
        assert_eq!(
            (a["samples"].as_u64(), a["missing"].as_u64()),
            (Some(3), Some(0))
        );
        assert_eq!(a["e_max"].as_f64(), Some(0.5));
        assert!(close(a["e_mean"].as_f64().unwrap(), 0.875 / 3.0));
        assert_eq!(a["m_max"].as_f64(), Some(1.5));
        // (0.25 + 2.25 + 1.0) N²m² × 0.006 s
        assert!(close(a["e_c"].as_f64().unwrap(), 0.021));
        let csv = std::fs::read_to_string(d.0.join(a["csv"].as_str().unwrap())).unwrap();
        assert_eq!(
            csv,
            "t,theta_ref,theta,e,M,latency_us,saturated,drive_limit,velocity_actual,torque_actual\n\
             0.606,1,0.5,0.5,0.5,12,0,0,5,0.25\n\
             0.612,2,2.25,-0.25,-1.5,30,0,1,22.5,-0.75\n\
             0.618,3,2.875,0.125,1,7,0,0,,\n"
        );
        assert_eq!(
            (
                a["saturated_cycles"].as_u64(),
                a["drive_limit_cycles"].as_u64()
            ),
            (Some(0), Some(1))
        );

        let b = &l[1];
        assert_eq!(b["outcome"], "fault: following error");
        assert_eq!(
            (b["samples"].as_u64(), b["missing"].as_u64()),
            (Some(2), Some(1))
        );
        assert_eq!(b["e_max"].as_f64(), Some(0.5));
        assert_eq!(b["e_mean"].as_f64(), Some(0.375));
        assert_eq!(b["m_max"].as_f64(), Some(3.0));
        assert_eq!(b["saturated_cycles"].as_u64(), Some(1));
        assert!(close(b["e_c"].as_f64().unwrap(), 13.0 * 0.006));
        let csv = std::fs::read_to_string(d.0.join(b["csv"].as_str().unwrap())).unwrap();
        assert_eq!(csv.lines().count(), 3, "{csv}");
        assert_ne!(a["csv"], b["csv"]);
    }

    #[test]
    fn full_queue_drops_instead_of_waiting() {
        let q = TraceQueue::new(2);
        assert!(offer(&q, TraceSample::start(1, 0, 0.0)));
        assert!(offer(&q, sample(1, 1, 0.1, 0.0, 0.0, 0.0, 0)));
        assert!(!offer(&q, sample(1, 2, 0.2, 0.0, 0.0, 0.0, 0)));
    }

    #[test]
    fn a_start_without_end_closes_the_previous_move_as_interrupted() {
        let d = dir("restart");
        let mut rec = Recorder::new(&d.0, 0.5).unwrap();
        rec.record(TraceSample::start(1, 0, 0.0)).unwrap();
        rec.record(sample(1, 1, 0.5, 1.0, 0.0, 2.0, 0)).unwrap();
        rec.record(TraceSample::start(2, 5, 2.5)).unwrap();
        rec.record(TraceSample::end(2, 6, 3.0, MoveOutcome::Stopped))
            .unwrap();
        let l = lines(&d.0);
        assert_eq!(l[0]["outcome"], "interrupted: move 2 started");
        assert_eq!(l[0]["e_c"].as_f64(), Some(2.0));
        assert_eq!(l[1]["outcome"], "stopped");
        assert_eq!(l[1]["samples"].as_u64(), Some(0));
    }

    #[tokio::test]
    async fn the_task_drains_and_closes_an_open_move_at_shutdown() {
        let d = dir("task");
        let q = Arc::new(TraceQueue::new(16));
        let rec = Recorder::new(&d.0, 0.25).unwrap();
        offer(&q, TraceSample::start(7, 0, 10.0));
        offer(&q, sample(7, 1, 10.25, 1.0, 0.0, 0.5, 3));
        offer(&q, sample(7, 2, 10.5, 1.0, 0.5, 1.0, 4));
        let (tx, rx) = tokio::sync::oneshot::channel::<()>();
        tx.send(()).unwrap();
        run_recorder(rec, q.clone(), Duration::from_millis(10), async move {
            let _ = rx.await;
        })
        .await;
        assert!(q.is_empty());
        let l = lines(&d.0);
        assert_eq!(l.len(), 1);
        assert_eq!(l[0]["outcome"], "interrupted: daemon shutdown");
        assert_eq!(l[0]["end"].as_f64(), Some(10.5));
        assert!(close(l[0]["e_c"].as_f64().unwrap(), 1.25 * 0.25));
        let csv = std::fs::read_to_string(d.0.join(l[0]["csv"].as_str().unwrap())).unwrap();
        assert_eq!(csv.lines().count(), 3);
    }
}
