//! The services' side of the axes: [`AxisHandle`] implements [`crate::axis::service::Axis`] for
//! one axis on top of the rings to and from the RT cycle; [`LoopGroup`] begins moves of several
//! axes in one cycle ([`crate::axis::service::AxisGroup`]). All handles of a loop share its one
//! request ring (behind a lock the RT side never sees).
//!
//! It keeps a view of the axis (state, position, target, gains and torque filter, fault count, a
//! latency histogram) built from the RT side's telemetry by [`AxisHandle::absorb`], and a [`SampleRing`] of the last
//! cycles' samples (for `samples`, the scope and the flight recorder), and turns the socket's commands
//! into [`AxisRequest`]s. Its locks are taken only by service threads; the RT side never sees them:
//! it only reads the request ring and the tuning mailbox, which are wait-free. The tunings it
//! hands the loop are numbered ([`Retune`]); it keeps the last [`TUNINGS_KEPT`] of them, so the
//! loop's report of one in force ([`AxisEvent::TuningApplied`], gains and number) tells it the
//! filter too ([`AxisHandle::tuning_of`]).

use std::collections::VecDeque;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Mutex, MutexGuard};

use crate::axis::excitation::{self, Excite, IdentifyLimits, IdentifyPlan, IdentifySpec};
use crate::axis::service::{
    Axis, AxisCommand, AxisError, AxisGroup, AxisState, AxisStatus, LatencySummary, SampleWindow,
};
use crate::control::{FilterSpec, Gains, LiveTuning};
use crate::limits::AxisLimits;
use crate::rt::handoff::{EventSender, MailboxWriter};
use crate::rt::histogram::LatencyHistogram;
use crate::rt::RtStats;
use crate::servo::{FaultKind, ServoRefusal, ServoState};

use super::telemetry::{
    AxisEvent, AxisRequest, CycleRequest, CycleSample, MoveEnd, MoveSet, Retune, SetMove,
    Telemetry, MAX_AXES,
};

/// The last `capacity` samples of one axis, oldest first, in the order of their cycle index `k`
/// (which only grows). Filled on the services' side from the drained telemetry: the RT side
/// never sees it. Its memory is taken once, at [`SampleRing::new`].
#[derive(Debug, Clone)]
pub struct SampleRing {
    buf: VecDeque<CycleSample>,
    capacity: usize,
}

impl SampleRing {
    /// A ring of `capacity` samples (at least 1).
    pub fn new(capacity: usize) -> Self {
        let capacity = capacity.max(1);
        Self {
            buf: VecDeque::with_capacity(capacity),
            capacity,
        }
    }

    /// A ring holding `seconds` of samples at `period` s.
    pub fn spanning(seconds: f64, period: f64) -> Self {
        Self::new((seconds / period).ceil() as usize)
    }

    /// How many samples it holds at most.
    pub fn capacity(&self) -> usize {
        self.capacity
    }

    /// Keep `s`, forgetting the oldest when full. A sample whose `k` is not past the newest's
    /// (which the loop never sends) is ignored, so the ring stays in order.
    pub fn push(&mut self, s: CycleSample) {
        if self.buf.back().is_some_and(|b| b.k >= s.k) {
            return;
        }
        if self.buf.len() == self.capacity {
            self.buf.pop_front();
        }
        self.buf.push_back(s);
    }

    /// The oldest sample's `k`.
    pub fn oldest(&self) -> Option<u64> {
        self.buf.front().map(|s| s.k)
    }

    /// The newest sample's `k`.
    pub fn newest(&self) -> Option<u64> {
        self.buf.back().map(|s| s.k)
    }

    /// The samples with `from <= k <= to`, oldest first.
    pub fn range(&self, from: u64, to: u64) -> Vec<CycleSample> {
        let start = self.buf.partition_point(|s| s.k < from);
        self.buf
            .range(start..)
            .take_while(|s| s.k <= to)
            .copied()
            .collect()
    }

    /// The answer to `samples` from `since`, at most `max`, with the queue's `dropped` count
    /// and the loop's `period` (see [`SampleWindow`]).
    pub fn window(&self, since: u64, max: usize, dropped: u64, period: f64) -> SampleWindow {
        let start = self.buf.partition_point(|s| s.k < since);
        let samples: Vec<CycleSample> = self.buf.range(start..).take(max).copied().collect();
        let next = match (samples.last(), self.newest()) {
            (Some(last), _) => last.k + 1,
            (None, Some(newest)) => since.min(newest + 1),
            (None, None) => since,
        };
        SampleWindow {
            samples,
            next,
            dropped,
            oldest: self.oldest().unwrap_or(next),
            period,
        }
    }
}

/// The loop's one request ring, shared by every handle of the loop.
pub type SharedRequests = Arc<Mutex<EventSender<CycleRequest>>>;

struct View {
    state: ServoState,
    enabled: bool,
    /// A fault reset was sent and the loop has not reported Enabled (or a new fault) since:
    /// samples still in flight from the Fault phase must not put the view back in Fault.
    resetting: bool,
    position: f64,
    target: Option<f64>,
    gains: Gains,
    /// The torque filter of the tuning the loop last reported in force.
    filter: FilterSpec,
    faults: u64,
    missed: u64,
    feedback_missed: u64,
    zero: f64,
    /// Cycles with the law at the host torque limit, and with the drive's internal limit
    /// (statusword bit 11) reported.
    saturated: u64,
    drive_limit: u64,
    latency: LatencyHistogram,
}

/// The services' handle on the running axis.
pub struct AxisHandle {
    axis: u8,
    requests: SharedRequests,
    tuning: Mutex<Tunings>,
    view: Mutex<View>,
    stats: Arc<RtStats>,
    next_move: Arc<AtomicU64>,
    period: f64,
    identify: Mutex<Option<IdentifyLimits>>,
    /// Every axis' name, by index: a fault that names another axis names it so.
    names: Arc<[String]>,
    limits: Mutex<Option<AxisLimits>>,
    ring: Mutex<SampleRing>,
    /// Telemetry the RT side's queue dropped, as the services last read it.
    dropped: AtomicU64,
    flight: Mutex<Option<String>>,
}

/// Seconds of samples a handle keeps until [`AxisHandle::set_ring_span`] says otherwise:
/// `[daemon]`'s default flight recorder span and 10 s more.
pub const DEFAULT_RING_SECONDS: f64 =
    crate::config::DEFAULT_FLIGHT_PRE + crate::config::DEFAULT_FLIGHT_POST + 10.0;

/// How many of the tunings it handed the loop a handle remembers (to name the filter of the one
/// the loop reports in force). The loop takes the latest from its mailbox each cycle and the
/// services read its report within milliseconds, so the one reported is always among the last
/// few handed.
pub const TUNINGS_KEPT: usize = 16;

/// The tuning mailbox's writer and the tunings last handed through it, newest last.
struct Tunings {
    writer: MailboxWriter<Retune>,
    handed: VecDeque<Retune>,
}

fn lock<T>(m: &Mutex<T>) -> MutexGuard<'_, T> {
    // A panic while holding one of these leaves plain data behind; keep serving.
    m.lock().unwrap_or_else(|p| p.into_inner())
}

impl AxisHandle {
    /// A handle on axis `axis` (its index in the cycle) over the loop's request ring, the
    /// axis' tuning mailbox and the RT thread's live statistics; `tuning` is what the cycle
    /// starts with (its [`Retune`] number 0), `period` its Ts in seconds; `move_ids` numbers
    /// the moves of all axes (one counter per loop, so record ids never repeat across axes).
    pub fn new(
        axis: u8,
        requests: SharedRequests,
        tuning_writer: MailboxWriter<Retune>,
        stats: Arc<RtStats>,
        tuning: LiveTuning,
        period: f64,
        move_ids: Arc<AtomicU64>,
    ) -> Self {
        Self {
            axis,
            requests,
            tuning: Mutex::new(Tunings {
                writer: tuning_writer,
                handed: VecDeque::from([Retune { seq: 0, tuning }]),
            }),
            view: Mutex::new(View {
                state: ServoState::Holding,
                enabled: false,
                resetting: false,
                position: 0.0,
                target: None,
                gains: tuning.gains,
                filter: tuning.filter,
                faults: 0,
                missed: 0,
                feedback_missed: 0,
                zero: 0.0,
                saturated: 0,
                drive_limit: 0,
                latency: LatencyHistogram::new(),
            }),
            stats,
            next_move: move_ids,
            period,
            identify: Mutex::new(None),
            names: Arc::from(Vec::new()),
            limits: Mutex::new(None),
            ring: Mutex::new(SampleRing::spanning(DEFAULT_RING_SECONDS, period)),
            dropped: AtomicU64::new(0),
            flight: Mutex::new(None),
        }
    }

    /// Keep `seconds` of samples in the ring (its samples so far are forgotten).
    pub fn set_ring_span(&self, seconds: f64) {
        *lock(&self.ring) = SampleRing::spanning(seconds, self.period);
    }

    /// The ring's samples with `from <= k <= to`.
    pub fn ring_range(&self, from: u64, to: u64) -> Vec<CycleSample> {
        lock(&self.ring).range(from, to)
    }

    /// The newest sample's `k` in the ring.
    pub fn ring_newest(&self) -> Option<u64> {
        lock(&self.ring).newest()
    }

    /// The RT side's queue has dropped `dropped` items of telemetry since start.
    pub fn note_dropped(&self, dropped: u64) {
        self.dropped.store(dropped, Ordering::Relaxed);
    }

    /// The last fault's flight record was written as `file` (its name in the records directory).
    pub fn note_flight(&self, file: String) {
        *lock(&self.flight) = Some(file);
    }

    /// The loop's period, s.
    pub fn period(&self) -> f64 {
        self.period
    }

    /// The names of the loop's axes, by index, for the faults that name another axis (without
    /// them such a fault names the axis by its index).
    pub fn with_axis_names(mut self, names: Arc<[String]>) -> Self {
        self.names = names;
        self
    }

    /// The axis' limits as decided at bring-up: the status reports the torque limit, and moves
    /// (and identification moves) outside the travel limits are refused here with the figures.
    pub fn set_limits(&self, limits: AxisLimits) {
        *lock(&self.limits) = Some(limits);
    }

    /// The limits given by [`AxisHandle::set_limits`], if any.
    pub fn limits(&self) -> Option<AxisLimits> {
        *lock(&self.limits)
    }

    /// Allow identification moves within `limits` (the daemon sets them from the configuration
    /// and the drive; without them `identify` is refused).
    pub fn set_identify_limits(&self, limits: IdentifyLimits) {
        *lock(&self.identify) = Some(limits);
    }

    fn record_samples(&self, record: Option<f64>) -> Result<u64, AxisError> {
        match record {
            Some(r) if r.is_finite() && r >= 0.0 => Ok((r / self.period).round() as u64 + 1),
            Some(_) => Err(AxisError::Invalid(
                "move record must be a finite, non-negative duration".into(),
            )),
            None => Ok(0),
        }
    }

    /// Ask the RT cycle to shut down gracefully (every axis braked, torque 0, drives disabled).
    pub fn request_shutdown(&self) -> bool {
        lock(&self.requests).push(CycleRequest::Shutdown)
    }

    /// The axis' index in the cycle.
    pub fn index(&self) -> u8 {
        self.axis
    }

    fn send(&self, request: AxisRequest) -> Result<(), AxisError> {
        let r = CycleRequest::Axis {
            axis: self.axis,
            request,
        };
        if lock(&self.requests).push(r) {
            Ok(())
        } else {
            Err(AxisError::Unavailable(
                "the request queue to the control loop is full".into(),
            ))
        }
    }

    /// Fold one piece of telemetry into the view (items of other axes are ignored).
    pub fn absorb(&self, t: &Telemetry) {
        if t.axis() != self.axis {
            return;
        }
        let mut v = lock(&self.view);
        match *t {
            Telemetry::Sample(s) => {
                lock(&self.ring).push(s);
                if !(v.resetting && matches!(s.state, ServoState::Fault { .. })) {
                    v.state = s.state;
                }
                v.position = s.position;
                v.saturated += u64::from(s.saturated);
                v.drive_limit += u64::from(s.drive_limit);
                v.latency.record(s.latency_ns);
            }
            Telemetry::Event { event, .. } => match event {
                AxisEvent::Enabled => {
                    v.enabled = true;
                    v.resetting = false;
                }
                AxisEvent::Fault(f) => {
                    v.resetting = false;
                    v.faults += 1;
                    v.state = ServoState::Fault { fault: f };
                    v.target = None;
                }
                AxisEvent::MoveStarted { target, .. } => v.target = Some(target),
                AxisEvent::MoveEnded {
                    end: MoveEnd::Completed,
                    ..
                } => {}
                AxisEvent::MoveEnded { .. } => v.target = None,
                AxisEvent::ShutDown => v.enabled = false,
                AxisEvent::TpdoMissed { .. } => v.missed += 1,
                AxisEvent::FeedbackMissed { .. } => v.feedback_missed += 1,
                AxisEvent::Zeroed { zero } => {
                    v.position -= zero - v.zero;
                    v.target = v.target.map(|t| t - (zero - v.zero));
                    v.zero = zero;
                }
                // The loop confirmed them: only now are they the gains and filter in force.
                AxisEvent::TuningApplied { gains, seq } => {
                    v.gains = gains;
                    match self.tuning_of(seq) {
                        Some(t) => v.filter = t.filter,
                        None => tracing::warn!(
                            axis = self.axis,
                            seq,
                            "the loop reports tuning {seq} in force, older than the {TUNINGS_KEPT} last handed: its filter is not known here"
                        ),
                    }
                }
                _ => {}
            },
        }
    }

    /// Tuning number `seq` as handed to the loop, if it is among the last [`TUNINGS_KEPT`].
    pub fn tuning_of(&self, seq: u64) -> Option<LiveTuning> {
        lock(&self.tuning)
            .handed
            .iter()
            .find(|r| r.seq == seq)
            .map(|r| r.tuning)
    }

    /// The zero the loop was started with (kept from an earlier run), for the status.
    pub fn note_zero(&self, zero: f64) {
        lock(&self.view).zero = zero;
    }

    /// The fault the axis is in, if it is.
    pub fn fault(&self) -> Option<FaultKind> {
        match lock(&self.view).state {
            ServoState::Fault { fault } => Some(fault),
            _ => None,
        }
    }
}

impl AxisHandle {
    /// Check a move to `target` against the axis' state and number it.
    fn plan_move(&self, target: f64, record: Option<f64>) -> Result<SetMove, AxisError> {
        if !target.is_finite() {
            return Err(AxisError::Invalid(
                "move target must be a finite number of radians".into(),
            ));
        }
        if let Some(l) = *lock(&self.limits) {
            if !l.travel.contains(target) {
                return Err(AxisError::Invalid(
                    ServoRefusal::OutsideTravel {
                        target,
                        min: l.travel.min,
                        max: l.travel.max,
                    }
                    .to_string(),
                ));
            }
        }
        let state = state_of(&lock(&self.view), &self.names);
        let wrong = |detail: &str| AxisError::WrongState {
            state: state.word().into(),
            detail: detail.into(),
        };
        match state {
            AxisState::Fault { .. } => Err(wrong("send fault-reset first")),
            AxisState::Idle => Err(wrong("the drive is not enabled yet")),
            _ => Ok(SetMove {
                target,
                record_samples: self.record_samples(record)?,
                id: self.next_move.fetch_add(1, Ordering::Relaxed),
            }),
        }
    }
}

/// The handles of one loop, to begin moves of several axes in one cycle.
pub struct LoopGroup {
    handles: Vec<Arc<AxisHandle>>,
    requests: SharedRequests,
}

impl LoopGroup {
    /// A group over the handles of one loop (in the cycle's order) and its request ring.
    pub fn new(handles: Vec<Arc<AxisHandle>>, requests: SharedRequests) -> Self {
        Self { handles, requests }
    }
}

impl AxisGroup for LoopGroup {
    fn move_together(
        &self,
        moves: &[(usize, f64)],
        together: bool,
        record: Option<f64>,
    ) -> Result<(), AxisError> {
        let mut set = MoveSet {
            moves: [None; MAX_AXES],
            together,
        };
        if moves.is_empty() {
            return Err(AxisError::Invalid("no axis to move".into()));
        }
        for &(i, target) in moves {
            let h = self.handles.get(i).ok_or_else(|| {
                AxisError::Invalid(format!("axis index {i} is not one of this loop's"))
            })?;
            if set.moves[i].is_some() {
                return Err(AxisError::Invalid(format!(
                    "axis index {i} is given two targets"
                )));
            }
            set.moves[i] = Some(h.plan_move(target, record)?);
        }
        if lock(&self.requests).push(CycleRequest::Moves(set)) {
            Ok(())
        } else {
            Err(AxisError::Unavailable(
                "the request queue to the control loop is full".into(),
            ))
        }
    }
}

/// A fault as the services say it: one that names another axis names it by its name.
fn fault_text(fault: &FaultKind, names: &[String]) -> String {
    match fault {
        FaultKind::PeerFault { axis } => match names.get(usize::from(*axis)) {
            Some(name) => format!(
                "axis {name} faulted; the fault policy stops every axis (braked, then disabled)"
            ),
            None => fault.to_string(),
        },
        f => f.to_string(),
    }
}

fn state_of(v: &View, names: &[String]) -> AxisState {
    if !v.enabled && !matches!(v.state, ServoState::Fault { .. }) {
        return AxisState::Idle;
    }
    match v.state {
        ServoState::Holding => AxisState::Holding,
        ServoState::Moving => AxisState::Moving,
        ServoState::Stopping => AxisState::Stopping,
        ServoState::Fault { fault } => AxisState::Fault {
            reason: fault_text(&fault, names),
        },
    }
}

impl Axis for AxisHandle {
    fn status(&self) -> AxisStatus {
        let v = lock(&self.view);
        let us = |ns: Option<u64>| ns.map(|n| n as f64 / 1e3).unwrap_or(0.0);
        let latency = LatencySummary {
            p50_us: us(v.latency.percentile(50.0)),
            p99_us: us(v.latency.percentile(99.0)),
            max_us: us(v.latency.max()),
        };
        AxisStatus {
            state: state_of(&v, &self.names),
            position: v.position,
            target: v.target,
            gains: v.gains,
            filter: v.filter,
            cycles: self.stats.snapshot().cycles,
            faults: v.faults,
            missed: v.missed,
            feedback_missed: v.feedback_missed,
            zero: v.zero,
            latency,
            torque_limit: lock(&self.limits).map(|l| l.torque),
            saturated_cycles: v.saturated,
            drive_limit_cycles: v.drive_limit,
        }
    }

    fn command(&self, cmd: AxisCommand) -> Result<(), AxisError> {
        let state = state_of(&lock(&self.view), &self.names);
        let wrong = |detail: &str| AxisError::WrongState {
            state: state.word().into(),
            detail: detail.into(),
        };
        match cmd {
            AxisCommand::Move { target, record } => {
                let m = self.plan_move(target, record)?;
                self.send(AxisRequest::Move {
                    target: m.target,
                    id: m.id,
                    record_samples: m.record_samples,
                })
            }
            AxisCommand::Stop => self.send(AxisRequest::Stop),
            AxisCommand::Home => match state {
                AxisState::Holding => self.send(AxisRequest::Zero),
                _ => Err(wrong(
                    "the current position becomes zero only while the axis holds still (stop the move, reset the fault, or wait for the drive to be enabled)",
                )),
            },
            AxisCommand::FaultReset => match state {
                AxisState::Fault { .. } => {
                    self.send(AxisRequest::FaultReset)?;
                    // The loop now re-enables the drive: idle until it reports Enabled (or a
                    // new fault if the drive cannot leave Fault).
                    let mut v = lock(&self.view);
                    v.state = ServoState::Holding;
                    v.enabled = false;
                    v.resetting = true;
                    Ok(())
                }
                _ => Err(wrong("there is no fault to reset")),
            },
        }
    }

    fn retune(&self, tuning: LiveTuning) -> Result<(), AxisError> {
        let v = lock(&self.view);
        if std::mem::discriminant(&tuning.gains) != std::mem::discriminant(&v.gains) {
            return Err(AxisError::Gains(format!(
                "the running law is {}; a {} gain set needs a restart",
                v.gains.law_name(),
                tuning.gains.law_name()
            )));
        }
        tuning
            .filter
            .check(self.period)
            .map_err(|e| AxisError::Gains(format!("[controller.filter]: {e}")))?;
        // The view changes when the loop reports the tuning in effect (`absorb`), not here.
        let mut t = lock(&self.tuning);
        let seq = t.handed.back().map_or(0, |r| r.seq) + 1;
        let r = Retune { seq, tuning };
        if t.handed.len() == TUNINGS_KEPT {
            t.handed.pop_front();
        }
        t.handed.push_back(r);
        t.writer.publish(r);
        Ok(())
    }

    fn progressed(&self) -> u64 {
        self.stats.snapshot().cycles
    }

    fn samples(&self, since: u64, max: usize) -> Result<SampleWindow, AxisError> {
        Ok(lock(&self.ring).window(
            since,
            max,
            self.dropped.load(Ordering::Relaxed),
            self.period,
        ))
    }

    fn flight_record(&self) -> Option<String> {
        lock(&self.flight).clone()
    }

    fn identify(&self, spec: IdentifySpec) -> Result<IdentifyPlan, AxisError> {
        let Some(limits) = *lock(&self.identify) else {
            return Err(AxisError::Unavailable(
                "identification moves need the axis' limits, which this loop was not given".into(),
            ));
        };
        let (state, gains, position) = {
            let v = lock(&self.view);
            (state_of(&v, &self.names), v.gains, v.position)
        };
        if state != AxisState::Holding {
            return Err(AxisError::WrongState {
                state: state.word().into(),
                detail: "an identification move starts from holding (stop the move, reset the fault or wait for the drive)".into(),
            });
        }
        let (multisine, plan) = excitation::plan_any(&gains, &limits, &spec)
            .map_err(|e| AxisError::Invalid(format!("identification move refused: {e}")))?;
        if let Some(l) = *lock(&self.limits) {
            let (lo, hi) = (position - plan.excursion, position + plan.excursion);
            if !(l.travel.contains(lo) && l.travel.contains(hi)) {
                return Err(AxisError::Invalid(format!(
                    "identification move refused: it would sweep {lo} … {hi} rad (±{} rad around {position} rad), outside the soft travel limits [{}, {}] rad",
                    plan.excursion, l.travel.min, l.travel.max
                )));
            }
        }
        let record_samples = self.record_samples(spec.record)?;
        let id = self.next_move.fetch_add(1, Ordering::Relaxed);
        self.send(match plan.excite {
            Excite::Reference => AxisRequest::Identify {
                reference: multisine,
                id,
                record_samples,
            },
            Excite::Torque => AxisRequest::ExciteTorque {
                torque: multisine,
                id,
                record_samples,
            },
        })?;
        Ok(plan)
    }
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;

    /// A sample of cycle `k` at Ts = 6 ms with e = k·1e-3 rad.
    pub(crate) fn sample(k: u64) -> CycleSample {
        CycleSample {
            axis: 0,
            k,
            t: k as f64 * 0.006,
            reference: 1.0,
            position: 1.0 - k as f64 * 1e-3,
            error: k as f64 * 1e-3,
            torque: 0.5,
            torque_law: 0.75,
            velocity_actual: f64::NAN,
            torque_actual: 0.25,
            latency_ns: 12_500,
            state: ServoState::Moving,
            move_id: 0,
            saturated: true,
            drive_limit: false,
            missed: false,
        }
    }

    #[test]
    fn the_ring_keeps_the_last_capacity_samples_in_order() {
        // 12.5 s at 6 ms: 2083.3 → 2084 samples.
        assert_eq!(SampleRing::spanning(12.5, 0.006).capacity(), 2084);
        let mut r = SampleRing::new(5);
        for k in 10..20 {
            r.push(sample(k));
        }
        // An old k is not taken (the ring stays ordered).
        r.push(sample(3));
        assert_eq!((r.oldest(), r.newest()), (Some(15), Some(19)));
        let w = r.window(0, 1000, 7, 0.006);
        let ks: Vec<u64> = w.samples.iter().map(|s| s.k).collect();
        assert_eq!(ks, [15, 16, 17, 18, 19]);
        assert_eq!((w.next, w.oldest, w.dropped), (20, 15, 7));
        let w = r.window(17, 2, 0, 0.006);
        let ks: Vec<u64> = w.samples.iter().map(|s| s.k).collect();
        assert_eq!((ks, w.next), (vec![17, 18], 19));
        // Caught up: nothing new, ask for the same again.
        let w = r.window(20, 10, 0, 0.006);
        assert_eq!((w.samples.len(), w.next), (0, 20));
        // Beyond the newest (a client of an earlier run): back to one past the newest.
        assert_eq!(r.window(500, 10, 0, 0.006).next, 20);
        let ks: Vec<u64> = r.range(16, 18).iter().map(|s| s.k).collect();
        assert_eq!(ks, [16, 17, 18]);
        let empty = SampleRing::new(4).window(3, 10, 0, 0.006);
        assert_eq!((empty.next, empty.oldest), (3, 3));
    }

    /// Tunings are numbered as handed; the loop's report of one (gains and number) puts its
    /// filter in the status, an older report the older filter; one the handle never handed (or
    /// forgot) leaves the filter as it was. A filter the period cannot take is refused here,
    /// before the mailbox.
    #[test]
    fn the_loops_report_of_a_tuning_names_its_filter() {
        use crate::control::filter::{Notch, Width};
        use crate::control::PidGains;
        let (writer, mut reader) = crate::rt::handoff::mailbox(Retune {
            seq: 0,
            tuning: LiveTuning {
                gains: Gains::Pid(PidGains {
                    kp: 0.25,
                    ki: 0.005,
                    kd: 0.035,
                }),
                filter: FilterSpec::NONE,
            },
        });
        let (tx, _rx) = crate::rt::event_queue(4);
        let h = AxisHandle::new(
            0,
            Arc::new(Mutex::new(tx)),
            writer,
            Arc::new(RtStats::default()),
            reader.latest().tuning,
            0.006,
            Arc::new(AtomicU64::new(1)),
        );
        let gains = h.status().gains;
        let notch = |hz| {
            FilterSpec::new(
                &[Notch {
                    frequency: hz,
                    depth_db: -20.0,
                    width: Width::Hz(5.0),
                }],
                None,
            )
            .unwrap()
        };
        let (a, b) = (notch(30.0), notch(45.0));
        h.retune(LiveTuning { gains, filter: a }).unwrap();
        h.retune(LiveTuning { gains, filter: b }).unwrap();
        // The loop sees only the latest.
        let r = reader.poll().unwrap();
        assert_eq!((r.seq, r.tuning.filter), (2, b));
        let applied = |seq| Telemetry::Event {
            axis: 0,
            k: 1,
            event: AxisEvent::TuningApplied { gains, seq },
        };
        assert!(
            h.status().filter.is_none(),
            "not in force before the loop says so"
        );
        h.absorb(&applied(1));
        assert_eq!(h.status().filter, a);
        h.absorb(&applied(2));
        assert_eq!(h.status().filter, b);
        h.absorb(&applied(99));
        assert_eq!(h.status().filter, b);
        assert_eq!(h.tuning_of(0).unwrap().filter, FilterSpec::NONE);
        // 100 Hz is beyond Nyquist at 6 ms: refused, nothing handed.
        let e = h.retune(LiveTuning {
            gains,
            filter: FilterSpec::new(&[], Some(100.0)).unwrap(),
        });
        assert!(e.unwrap_err().to_string().contains("[controller.filter]"));
        assert!(reader.poll().is_none());
    }

    #[test]
    fn a_peer_fault_names_the_other_axis_by_its_name() {
        let names = ["a".to_string(), "b".to_string()];
        let t = fault_text(&FaultKind::PeerFault { axis: 1 }, &names);
        assert!(t.starts_with("axis b faulted;"), "{t}");
        // Without the names (a handle built alone), the index.
        let t = fault_text(&FaultKind::PeerFault { axis: 1 }, &[]);
        assert!(t.starts_with("axis 1 faulted;"), "{t}");
        let t = fault_text(&FaultKind::Emcy { code: 0x2310 }, &names);
        assert_eq!(t, "EMCY 0x2310 from the drive");
    }
}
