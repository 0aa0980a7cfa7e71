//! The hardware-free axis under the real-time thread, for `fracaxis bench loop` and
//! `fracaxis bench cycle`: the daemon's own [`AxisCycle`](crate::axis::cycle::AxisCycle) (SYNC → TPDO1 → servo → RPDO1) driven by
//! [`crate::rt::spawn`] exactly as `fracaxis run` drives it, but on the in-memory bus against the
//! virtual rotor's nodes running in a thread of their own — one for all by default, or one per
//! node as each drive has its own processor ([`RotorThreads`]) — (or over a SocketCAN interface such as
//! vcan0: [`run_axis_bench_on`]), in real time: its physics follow the clock, its TPDO answers
//! each SYNC as a drive would.
//!
//! [`run_axis_bench`] brings the drive up over SDO/NMT, starts the RT thread, and while the loop
//! runs keeps the axis busy from the caller's thread — moves back and forth between 0 and the
//! configuration's move distance, and a fault reset after any fault — while it counts what the
//! cycle reports: missed exchanges (`AxisEvent::TpdoMissed`, one per cycle whose TPDO1 did not
//! arrive within the TPDO timeout), faults by kind, and completed moves. The RT thread's own
//! figures (wake-up latency and compute histograms, overruns) come back in the [`RtReport`].
//! Beside the events, the wrapper that counts the cycles records, for every cycle from the first
//! (enabling included), which axes' exchange brought no TPDO1 ([`AxisBenchReport::unanswered`]):
//! one bit per cycle and axis in memory set aside before the loop starts, so that a test can
//! hold the run to what must be true on any timing — an answer comes after its SYNC and stands
//! for one cycle at most, so the cycles without one are at least the SYNCs the drive dropped, in
//! every prefix of the run — where a late answer (which carries no cycle number) may stand in
//! for the one a dropped SYNC did not get.
//!
//! It measures; it never asserts a time, and it is never part of the daemon. Set-up allocates;
//! the cycle itself is the daemon's, allocation-free.

use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::Arc;
use std::time::Duration;

use thiserror::Error;

use crate::axis::{AxisCycle, AxisEvent, AxisRequest, CycleRequest, MoveEnd, Telemetry};
use crate::bus::memory::MemoryHub;
use crate::bus::CanBus;
use crate::canopen::NodeId;
use crate::compose::{self, AxisPlan, LoopPlan};
use crate::config::Config;
use crate::drive::{DriveSettings, Feedback};
use crate::rotor::{run_nodes, FaultInjection, RotorNode, RotorSettings, RotorStats, Timing};
use crate::rt::{Clock, Cycle, CycleControl, CycleInfo, RtConfig, RtReport};
use crate::servo::FaultKind;

/// What to run.
#[derive(Debug, Clone)]
pub struct AxisBenchSpec {
    /// The axis: `[plant]`, `[controller]` (law, gains, memory, limit), `[trajectory]`, `[drive]`,
    /// `[safety]`. Its `[controller].period` is replaced by `period`.
    pub config: Config,
    /// The cycle period.
    pub period: Duration,
    /// Axes on the bus (1 ..= 16): nodes 1 ..= N, each the configuration's axis, one SYNC for
    /// all.
    pub axes: usize,
    /// How the virtual rotor serves the nodes: one thread for all of them, or a thread (and a
    /// bus endpoint) per node, as drives each have their own processor.
    pub rotor_threads: RotorThreads,
    /// Cycles to run (after bring-up; enabling the drive takes the first few).
    pub cycles: u64,
    /// SCHED_FIFO priority of the RT thread, 1..=99.
    pub priority: i32,
    /// SCHED_FIFO priority of the rotor's threads (`None`: normal scheduling). The rotor stands in
    /// for a drive, which has its own processor: giving it a priority keeps the host's load out
    /// of its answer time.
    pub rotor_priority: Option<i32>,
    /// Pin the RT thread to this CPU.
    pub cpu: Option<usize>,
    /// How long after SYNC the cycle waits for TPDO1 (`None`: the configuration's
    /// `[drive].tpdo_timeout`, by default a third of the period).
    pub tpdo_timeout: Option<Duration>,
    /// Keep the axis moving (back and forth over the configured distance) instead of holding.
    pub moves: bool,
    /// The virtual drive's SYNC watchdog (`None`: off). Its loss puts the drive in Fault and NMT
    /// pre-operational, which ends the exchange for the rest of the run; the daemon's own
    /// default is three periods.
    pub drive_sync_timeout: Option<Duration>,
    /// Faults the virtual drive of axis `i` injects (`rotor_faults[i]`; axes beyond the list
    /// inject none). A SYNC the rotor drops ([`FaultInjection::sync_drop_rate`]) is an exchange
    /// without TPDO1 — unless a late answer to an earlier SYNC stands in for it, which on wall
    /// time nothing rules out (a TPDO carries no cycle number): tests/bench_axis.rs holds the
    /// run to what any timing allows, tests/axis_sim_bench.rs the same axis, seeds and moves
    /// exactly on simulated time.
    pub rotor_faults: Vec<FaultInjection>,
}

/// How the virtual rotor's nodes are spread over threads.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum RotorThreads {
    /// One thread answers every node in turn ([`run_nodes`]). The default: on a machine with
    /// few CPUs it wakes once per frame, where a thread per node wakes N times (BENCHMARKS.md §7).
    #[default]
    One,
    /// A thread and a bus endpoint per node: each node answers the SYNC on its own, as a drive
    /// with its own processor does.
    PerNode,
}

impl RotorThreads {
    /// Its name in `--rotor-threads` and the JSON report.
    pub fn label(self) -> &'static str {
        match self {
            Self::One => "one",
            Self::PerNode => "per-node",
        }
    }
}

/// What the run measured.
#[derive(Debug, Clone)]
pub struct AxisBenchReport {
    /// The RT thread's report: wake-up latency, compute time, overruns, cycles.
    pub rt: RtReport,
    /// Cycles whose TPDO1 did not arrive in time while the axis was running (all axes).
    pub missed_exchanges: u64,
    /// The same, per axis.
    pub missed_per_axis: Vec<u64>,
    /// Cycles in which at least one axis missed its exchange: the cycle's exchange (one SYNC,
    /// N TPDO1s) was incomplete. With one axis it equals `missed_exchanges`.
    pub cycles_with_miss: u64,
    /// The missed exchanges as (cycle index, axis), in cycle order (at most
    /// [`MAX_MISSES_KEPT`] kept).
    pub missed_cycles: Vec<(u64, u8)>,
    /// Per axis, the cycles whose exchange brought that axis no TPDO1 (missed, or no feedback
    /// at all), counted from the first cycle whatever the axis was doing — enabling, running,
    /// faulted — among the first [`MAX_CYCLES_RECORDED`] cycles. While an axis runs its law
    /// these are its missed exchanges; before, they are the misses enabling rides through.
    pub unanswered: Vec<Vec<u64>>,
    /// Faults, in the order they came, with the cycle index (at most [`MAX_FAULTS_KEPT`] kept).
    pub faults: Vec<(u64, FaultKind)>,
    /// All faults, including those beyond the ones kept.
    pub fault_count: u64,
    /// Moves that reached their target.
    pub moves_completed: u64,
    /// Cycle index of the first Operation enabled (None: never enabled).
    pub enabled_at: Option<u64>,
    /// Telemetry items the RT side dropped because the ring was full.
    pub telemetry_dropped: u64,
    /// Whether every rotor thread runs under SCHED_FIFO (it falls back when not permitted).
    pub rotor_realtime: bool,
    /// The rotor nodes' counters, one per axis.
    pub rotor: Vec<RotorStats>,
}

/// Faults kept by value in [`AxisBenchReport::faults`].
pub const MAX_FAULTS_KEPT: usize = 32;

/// Missed exchanges kept by value in [`AxisBenchReport::missed_cycles`].
pub const MAX_MISSES_KEPT: usize = 1024;

/// Cycles whose unanswered exchanges are recorded in [`AxisBenchReport::unanswered`] (one bit
/// per cycle and axis: 128 KiB for 16 axes).
pub const MAX_CYCLES_RECORDED: u64 = 1 << 16;

/// Why a benchmark could not run.
#[derive(Debug, Error)]
pub enum BenchError {
    /// Something in the spec cannot work.
    #[error("{0}")]
    Spec(String),
    /// The virtual rotor could not start or failed.
    #[error("virtual rotor: {0}")]
    Rotor(String),
    /// The drive could not be brought up.
    #[error("drive bring-up on the memory bus: {0}")]
    BringUp(String),
    /// The RT thread could not start or failed.
    #[error("real-time loop: {0}")]
    Rt(String),
}

/// One bit per (cycle, axis) of the first [`MAX_CYCLES_RECORDED`] cycles: set when that cycle's
/// exchange brought the axis no TPDO1. Allocated before the loop; the RT thread only sets bits
/// (a relaxed `fetch_or`: no allocation, no lock, no system call), and the caller reads them once
/// the thread has been joined.
struct Unanswered {
    axes: usize,
    cycles: u64,
    bits: Box<[AtomicU64]>,
}

impl Unanswered {
    fn new(axes: usize, cycles: u64) -> Self {
        let cycles = cycles.min(MAX_CYCLES_RECORDED);
        let words = (cycles as usize * axes).div_ceil(64);
        Self {
            axes,
            cycles,
            bits: (0..words).map(|_| AtomicU64::new(0)).collect(),
        }
    }

    fn set(&self, k: u64, axis: usize) {
        if k < self.cycles && axis < self.axes {
            let bit = k as usize * self.axes + axis;
            self.bits[bit / 64].fetch_or(1 << (bit % 64), Ordering::Relaxed);
        }
    }

    fn is_set(&self, k: u64, axis: usize) -> bool {
        let bit = k as usize * self.axes + axis;
        self.bits[bit / 64].load(Ordering::Relaxed) & (1 << (bit % 64)) != 0
    }

    /// Per axis, the cycles recorded.
    fn lists(&self) -> Vec<Vec<u64>> {
        (0..self.axes)
            .map(|a| (0..self.cycles).filter(|&k| self.is_set(k, a)).collect())
            .collect()
    }
}

/// The daemon's cycle, stopped after a fixed number of cycles, each cycle's unanswered
/// exchanges recorded.
struct Counted<B: CanBus, K: Clock> {
    inner: AxisCycle<B, K>,
    cycles: u64,
    unanswered: Arc<Unanswered>,
}

impl<B: CanBus, K: Clock> From<Counted<B, K>> for AxisCycle<B, K> {
    fn from(c: Counted<B, K>) -> Self {
        c.inner
    }
}

impl<B: CanBus, K: Clock> Cycle for Counted<B, K> {
    fn run_cycle(&mut self, info: &CycleInfo) -> CycleControl {
        let c = self.inner.run_cycle(info);
        for i in 0..self.inner.axes() {
            if !matches!(self.inner.drive(i).feedback(), Some(Feedback::Fresh(_))) {
                self.unanswered.set(info.index, i);
            }
        }
        if info.index + 1 >= self.cycles {
            CycleControl::Stop
        } else {
            c
        }
    }
}

/// Put the calling thread under SCHED_FIFO at `priority`; false when refused.
fn set_fifo(priority: i32) -> bool {
    crate::rt::thread::set_fifo(priority).is_ok()
}

/// The virtual rotor's threads, stopped together.
struct RotorPool {
    stop: Arc<AtomicBool>,
    threads: Vec<std::thread::JoinHandle<Vec<RotorStats>>>,
    realtime: bool,
}

/// One thread per bus of `buses`, serving its share of `settings`: all of them when there is
/// one bus, else one node each.
fn spawn_rotors<D: CanBus + Send + 'static>(
    buses: Vec<D>,
    settings: Vec<RotorSettings>,
    priority: Option<i32>,
) -> Result<RotorPool, BenchError> {
    let stop = Arc::new(AtomicBool::new(false));
    let mut all = RotorPool {
        stop: Arc::clone(&stop),
        threads: Vec::new(),
        realtime: true,
    };
    let groups: Vec<Vec<RotorSettings>> = if buses.len() == 1 {
        vec![settings]
    } else if buses.len() == settings.len() {
        settings.into_iter().map(|s| vec![s]).collect()
    } else {
        return Err(BenchError::Spec(format!(
            "{} rotor buses for {} nodes: give one, or one per node",
            buses.len(),
            settings.len()
        )));
    };
    for (bus, group) in buses.into_iter().zip(groups) {
        match spawn_rotor(bus, group, priority, Arc::clone(&stop)) {
            Ok((thread, rt)) => {
                all.threads.push(thread);
                all.realtime &= rt;
            }
            Err(e) => {
                all.stop();
                return Err(e);
            }
        }
    }
    Ok(all)
}

fn spawn_rotor<D: CanBus + Send + 'static>(
    mut bus: D,
    settings: Vec<RotorSettings>,
    priority: Option<i32>,
    stop: Arc<AtomicBool>,
) -> Result<(std::thread::JoinHandle<Vec<RotorStats>>, bool), BenchError> {
    let mut nodes = settings
        .into_iter()
        .map(RotorNode::new)
        .collect::<Result<Vec<_>, _>>()
        .map_err(|e| BenchError::Rotor(e.to_string()))?;
    let flag = stop;
    let (tx, rx) = std::sync::mpsc::sync_channel(1);
    let thread = std::thread::Builder::new()
        .name("virtual-rotor".into())
        .spawn(move || {
            let rt = priority.is_some_and(set_fifo);
            let _ = tx.send(rt);
            let _ = run_nodes(&mut bus, &mut nodes, &flag);
            nodes.iter().map(RotorNode::stats).collect()
        })
        .map_err(|e| BenchError::Rotor(e.to_string()))?;
    let realtime = rx
        .recv()
        .map_err(|_| BenchError::Rotor("the rotor thread ended at start".into()))?;
    Ok((thread, realtime))
}

impl RotorPool {
    /// Stop every thread; the nodes' counters in node order.
    fn stop(self) -> Vec<RotorStats> {
        self.stop.store(true, Ordering::Relaxed);
        self.threads
            .into_iter()
            .flat_map(|t| t.join().unwrap_or_default())
            .collect()
    }
}

/// Run the daemon's cycle for `spec.cycles` periods on the memory bus against the virtual rotor
/// and count what happened (see the module docs).
pub fn run_axis_bench(spec: &AxisBenchSpec) -> Result<AxisBenchReport, BenchError> {
    let rotor_buses = match spec.rotor_threads {
        RotorThreads::One => 1,
        RotorThreads::PerNode => spec.axes.max(1),
    };
    let mut ends = MemoryHub::hub(1 + rotor_buses, 256);
    let host = ends.remove(0);
    run_axis_bench_on(spec, host, ends)
}

/// [`run_axis_bench`] on any bus: the host's cycle on `host`, the virtual rotor on
/// `rotor_buses` — one bus for one thread serving every node, or one per node (sockets on one
/// SocketCAN interface, say).
pub fn run_axis_bench_on<H, D>(
    spec: &AxisBenchSpec,
    host: H,
    rotor_buses: Vec<D>,
) -> Result<AxisBenchReport, BenchError>
where
    H: CanBus + Send + 'static,
    D: CanBus + Send + 'static,
{
    if spec.cycles == 0 {
        return Err(BenchError::Spec("cycles must be at least 1".into()));
    }
    let period_s = spec.period.as_secs_f64();
    if !(1e-5..=1.0).contains(&period_s) {
        return Err(BenchError::Spec(format!(
            "period {:?} is outside 10 µs … 1 s",
            spec.period
        )));
    }
    let mut config = spec.config.clone();
    config.controller.period = period_s;
    let t = config.trajectory.ok_or_else(|| {
        BenchError::Spec("the configuration needs a [trajectory] (accel and speed)".into())
    })?;
    if !(1..=crate::axis::MAX_AXES).contains(&spec.axes) {
        return Err(BenchError::Spec(format!(
            "{} axes: 1 … {} on one bus",
            spec.axes,
            crate::axis::MAX_AXES
        )));
    }
    let mut plans = Vec::with_capacity(spec.axes);
    let mut rotors = Vec::with_capacity(spec.axes);
    for i in 0..spec.axes {
        let mut c = config.clone();
        c.drive.node_id = i as u8 + 1;
        let node = NodeId::new(c.drive.node_id).expect("1 … 16 are node IDs");
        let mut rs = RotorSettings::from_config(&c, node, Timing::RealTime)
            .map_err(|e| BenchError::Spec(e.to_string()))?;
        rs.sync_timeout = spec.drive_sync_timeout;
        if let Some(f) = spec.rotor_faults.get(i) {
            rs.faults = f.clone();
        }
        rotors.push(rs);
        let mut settings = DriveSettings::from_config(&c.drive, c.controller.period);
        settings.tpdo_timeout = spec
            .tpdo_timeout
            .unwrap_or_else(|| Duration::from_secs_f64(period_s / 3.0));
        plans.push(AxisPlan {
            name: format!("axis{}", i + 1),
            config: c,
            settings,
        });
    }
    let rotor = spawn_rotors(rotor_buses, rotors, spec.rotor_priority)?;
    let loop_plan = LoopPlan {
        period: period_s,
        overrun_limit: config.safety.overrun_limit,
        policy: Default::default(),
    };
    let assembly = match compose::bring_up(host, &plans, loop_plan) {
        Ok(a) => a,
        Err(e) => {
            rotor.stop();
            return Err(BenchError::BringUp(e.to_string()));
        }
    };
    let requests = assembly.ends.requests.clone();
    let rt_config = RtConfig {
        priority: spec.priority,
        cpu: spec.cpu,
        period: spec.period,
        // As cyclictest does by default: keep the CPUs out of deep idle states while measuring.
        cpu_dma_latency_us: Some(0),
        ..RtConfig::default()
    };
    let cycles = spec.cycles;
    let unanswered = Arc::new(Unanswered::new(spec.axes, cycles));
    let record = Arc::clone(&unanswered);
    let mut handle = match assembly.start_as(rt_config, |inner| Counted {
        inner,
        cycles,
        unanswered: record,
    }) {
        Ok(h) => h,
        Err(e) => {
            rotor.stop();
            return Err(BenchError::Rt(e.to_string()));
        }
    };

    let mut missed = 0u64;
    let mut missed_per_axis = vec![0u64; spec.axes];
    let mut cycles_with_miss = 0u64;
    let mut missed_cycles = Vec::new();
    let mut last_missed_cycle = None;
    let mut targets = vec![t.distance; spec.axes];
    let mut faults = Vec::new();
    let mut fault_count = 0u64;
    let mut moves_completed = 0u64;
    let mut enabled_at = None;
    let mut next_id = 1u64;
    let push = |axis: u8, request: AxisRequest| {
        requests
            .lock()
            .unwrap_or_else(|p| p.into_inner())
            .push(CycleRequest::Axis { axis, request })
    };
    let mut absorb = |tel: Telemetry| {
        let Telemetry::Event { axis, k, event } = tel else {
            return;
        };
        match event {
            AxisEvent::TpdoMissed { .. } => {
                missed += 1;
                // Events come in cycle order: a new cycle index is a new incomplete cycle.
                if last_missed_cycle != Some(k) {
                    last_missed_cycle = Some(k);
                    cycles_with_miss += 1;
                }
                if let Some(m) = missed_per_axis.get_mut(usize::from(axis)) {
                    *m += 1;
                }
                if missed_cycles.len() < MAX_MISSES_KEPT {
                    missed_cycles.push((k, axis));
                }
            }
            AxisEvent::Fault(f) => {
                fault_count += 1;
                if faults.len() < MAX_FAULTS_KEPT {
                    faults.push((k, f));
                }
                push(axis, AxisRequest::FaultReset);
            }
            AxisEvent::Enabled => {
                enabled_at.get_or_insert(k);
                if spec.moves {
                    push(
                        axis,
                        AxisRequest::Move {
                            target: t.distance,
                            id: next_id,
                            record_samples: 0,
                        },
                    );
                    next_id += 1;
                }
            }
            AxisEvent::MoveEnded {
                end: MoveEnd::Completed,
                ..
            } => {
                moves_completed += 1;
                let target = &mut targets[usize::from(axis)];
                *target = if *target == 0.0 { t.distance } else { 0.0 };
                let target = *target;
                push(
                    axis,
                    AxisRequest::Move {
                        target,
                        id: next_id,
                        record_samples: 0,
                    },
                );
                next_id += 1;
            }
            _ => {}
        }
    };
    while !handle.is_finished() {
        std::thread::sleep(Duration::from_millis(2));
        for tel in handle.ends.telemetry.drain() {
            absorb(tel);
        }
    }
    let (report, stopped, mut ends) = match handle.join() {
        Ok(r) => r,
        Err(e) => {
            rotor.stop();
            return Err(BenchError::Rt(e.to_string()));
        }
    };
    for tel in ends.telemetry.drain() {
        absorb(tel);
    }
    let telemetry_dropped = ends.telemetry.dropped();
    // Leave the rotor as the daemon leaves a drive; a failure here does not spoil the figures.
    let _ = stopped.shut_down(spec.period);
    let rotor_realtime = rotor.realtime;
    let rotor_stats = rotor.stop();
    Ok(AxisBenchReport {
        rt: report,
        missed_exchanges: missed,
        missed_per_axis,
        cycles_with_miss,
        missed_cycles,
        unanswered: unanswered.lists(),
        faults,
        fault_count,
        moves_completed,
        enabled_at,
        telemetry_dropped,
        rotor_realtime,
        rotor: rotor_stats,
    })
}
