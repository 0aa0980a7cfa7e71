//! The periodic real-time thread: set-up, the cycle loop, live statistics and the final report.
//!
//! [`spawn`] prepares the process and starts one dedicated thread that calls a [`Cycle`] once per
//! period:
//!
//! 1. on the caller's thread: `mlockall(MCL_CURRENT | MCL_FUTURE)` through nix (process-wide, never undone)
//!    and, if asked for ([`RtConfig::cpu_dma_latency_us`]), a PM QoS request on
//!    `/dev/cpu_dma_latency` held until [`RtHandle::join`];
//! 2. on the new thread, before its first cycle: CPU affinity (`sched_setaffinity` through nix, if
//!    [`RtConfig::cpu`] is set), `SCHED_FIFO` at [`RtConfig::priority`] on itself through the
//!    `thread-priority` crate (`pthread_setschedparam`), timer slack 1 ns (`PR_SET_TIMERSLACK`
//!    through nix; the kernel ignores slack for RT tasks, it matters on the fallback path), the
//!    policy read back (`thread-priority`, `pthread_getschedparam`), the stack pre-faulted by
//!    touching [`RtConfig::stack_prefault_bytes`] of it, and the histograms and timer built. The result comes back to [`spawn`] through a
//!    one-shot channel, so a refusal (`require_realtime`) is an `Err` from `spawn` itself.
//!
//!    Setting the policy on itself rather than through `pthread_attr_setschedpolicy` gives the same
//!    thread state and lets the thread be a plain `std::thread` with a `JoinHandle`.
//! 3. the loop: wait for the absolute deadline ([`PeriodicTimer`]), check the stop flag, run the
//!    cycle, measure, repeat.
//!
//! When `SCHED_FIFO` (or `mlockall`) is not permitted, the failure is returned to the caller as an
//! [`RtWarning`] in [`RtStartup::warnings`] — loud, as a value for the caller to log — and the thread
//! runs on under its normal policy; with [`RtConfig::require_realtime`] it is an [`RtError`] and no
//! cycle runs. The RT thread itself never logs.
//!
//! # What the loop does per cycle — and never does
//!
//! Per cycle: one `clock_nanosleep` (retried on `EINTR`), three `CLOCK_MONOTONIC` reads (vDSO, not
//! system calls), one relaxed atomic load of the stop flag, the [`Cycle::run_cycle`] call, two
//! histogram records, a handful of relaxed atomic stores, and on an overrun one push onto the
//! event queue. No allocation, lock, log line or other system call; `tests/rt_alloc_free.rs` checks
//! the allocation part with a counting allocator.
//!
//! # Statistics design
//!
//! Live figures (cycles, overruns, missed phases, last/max latency and compute time) are atomics in
//! [`RtStats`], written by the RT thread with relaxed stores and readable from any thread without a
//! lock ([`RtStats::snapshot`]); each figure is individually exact, a snapshot of several is not one
//! instant. The two histograms stay owned by the RT thread (no sharing, no copying during the run)
//! and are handed back whole in the [`RtReport`] returned by [`RtHandle::join`]. Overruns are also
//! pushed as [`RtEvent`]s on a bounded lock-free queue ([`RtHandle::events`]) whose drops are counted.
// Unsafe code here: the volatile writes that pre-fault the stack; every block says why it is sound (SAFETY).
#![allow(unsafe_code)]

use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{mpsc, Arc};
use std::thread::JoinHandle;
use std::time::Duration;

use nix::sched::{sched_setaffinity, CpuSet};
use nix::sys::mman::{mlockall, MlockAllFlags};
use nix::unistd::Pid;
use serde::Serialize;
use thread_priority::{
    set_thread_priority_and_policy, thread_native_id, thread_schedule_policy_param,
    RealtimeThreadSchedulePolicy, ThreadPriority, ThreadPriorityValue, ThreadSchedulePolicy,
};

use super::handoff::{event_queue, EventReceiver, EventSender, RtEvent};
use super::histogram::LatencyHistogram;
use super::timing::{Clock, PeriodicTimer};

/// How the RT thread is set up.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct RtConfig {
    /// `SCHED_FIFO` priority, 1..=99 (default 80).
    pub priority: i32,
    /// Pin the thread to this CPU (default: not pinned).
    pub cpu: Option<usize>,
    /// Refuse to start (return an error) instead of running on with a warning when `SCHED_FIFO` or
    /// `mlockall` is not permitted (default false).
    pub require_realtime: bool,
    /// The cycle period (default 1 ms); from 1 µs to 1 s.
    pub period: Duration,
    /// Bytes of the thread's stack to touch before the loop so its pages are resident (default
    /// 256 KiB, at most 64 MiB). The thread's stack is sized to this plus 1 MiB.
    pub stack_prefault_bytes: usize,
    /// Call `mlockall(MCL_CURRENT | MCL_FUTURE)` before starting (default true). It is
    /// process-wide and stays in force after the thread ends.
    pub lock_memory: bool,
    /// Capacity of the overrun event queue (default 256).
    pub event_capacity: usize,
    /// Hold a PM QoS request on `/dev/cpu_dma_latency` with this many µs while the thread runs
    /// (`Some(0)`: keep the CPUs out of deep idle states, as `cyclictest` does by default). Costs
    /// power; default `None` (leave the system's setting alone). A failure is a warning only.
    pub cpu_dma_latency_us: Option<u32>,
}

impl Default for RtConfig {
    fn default() -> Self {
        Self {
            priority: 80,
            cpu: None,
            require_realtime: false,
            period: Duration::from_millis(1),
            stack_prefault_bytes: 256 * 1024,
            lock_memory: true,
            event_capacity: 256,
            cpu_dma_latency_us: None,
        }
    }
}

/// Largest accepted [`RtConfig::stack_prefault_bytes`].
pub const MAX_STACK_PREFAULT: usize = 64 << 20;

impl RtConfig {
    /// Checks the ranges; the error names the field and the accepted range.
    pub fn validate(&self) -> Result<(), RtError> {
        if !(1..=99).contains(&self.priority) {
            return Err(RtError::InvalidConfig(format!(
                "priority {} is outside the SCHED_FIFO range 1..=99",
                self.priority
            )));
        }
        if self.period < Duration::from_micros(1) || self.period > Duration::from_secs(1) {
            return Err(RtError::InvalidConfig(format!(
                "period {:?} is outside 1 µs ..= 1 s",
                self.period
            )));
        }
        if self.stack_prefault_bytes > MAX_STACK_PREFAULT {
            return Err(RtError::InvalidConfig(format!(
                "stack_prefault_bytes {} exceeds {} (64 MiB)",
                self.stack_prefault_bytes, MAX_STACK_PREFAULT
            )));
        }
        if let Some(us) = self.cpu_dma_latency_us {
            if us > i32::MAX as u32 {
                return Err(RtError::InvalidConfig(format!(
                    "cpu_dma_latency_us {us} exceeds {}",
                    i32::MAX
                )));
            }
        }
        if let Some(cpu) = self.cpu {
            if cpu >= CpuSet::count() {
                return Err(RtError::InvalidConfig(format!(
                    "cpu {cpu} is beyond the largest CPU number {}",
                    CpuSet::count() - 1
                )));
            }
        }
        Ok(())
    }
}

/// What the cycle sees each period.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct CycleInfo {
    /// 0 for the first cycle, then +1 per cycle run (skipped phases do not count).
    pub index: u64,
    /// The absolute `CLOCK_MONOTONIC` deadline of this cycle, ns.
    pub deadline_ns: u64,
    /// When the thread woke (monotonic ns).
    pub wake_ns: u64,
    /// `wake_ns − deadline_ns`.
    pub latency_ns: u64,
    /// Deadlines skipped just before this cycle because they had already passed.
    pub missed_phases: u64,
    /// The period, ns.
    pub period_ns: u64,
}

impl CycleInfo {
    /// Cycle `index` run on time at `now_ns` (no latency, no skipped phase), as a caller that
    /// steps a cycle itself (a test rig, a replay, an example) hands it.
    pub fn on_time(index: u64, now_ns: u64, period_ns: u64) -> Self {
        Self {
            index,
            deadline_ns: now_ns,
            wake_ns: now_ns,
            latency_ns: 0,
            missed_phases: 0,
            period_ns,
        }
    }
}

/// What the cycle wants next.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum CycleControl {
    /// Run again at the next deadline.
    Continue,
    /// End the loop after this cycle.
    Stop,
}

/// The work done once per period on the RT thread. It must not allocate, lock, log or make system
/// calls other than its own I/O (the CAN exchange).
pub trait Cycle {
    /// Runs one cycle.
    fn run_cycle(&mut self, info: &CycleInfo) -> CycleControl;
}

/// A scheduling policy read back from the kernel.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum SchedPolicy {
    /// `SCHED_OTHER` (the normal time-sharing policy).
    Other,
    /// `SCHED_FIFO`.
    Fifo,
    /// `SCHED_RR`.
    RoundRobin,
    /// `SCHED_BATCH`.
    Batch,
    /// `SCHED_IDLE`.
    Idle,
    /// Any other value.
    Unknown(i32),
}

/// A degradation the caller should report loudly; the thread runs on regardless.
#[derive(Debug, Clone, PartialEq, Eq, Serialize)]
#[serde(tag = "warning", rename_all = "snake_case")]
pub enum RtWarning {
    /// `mlockall` failed: page faults may stall the loop.
    MemoryNotLocked {
        /// The OS error text.
        reason: String,
    },
    /// `SCHED_FIFO` was refused: the loop runs under the normal policy, with no latency guarantee.
    NoRealtime {
        /// The priority that was asked for.
        priority: i32,
        /// The OS error text.
        reason: String,
    },
    /// `PR_SET_TIMERSLACK` failed (matters only without `SCHED_FIFO`).
    TimerSlack {
        /// The OS error text.
        reason: String,
    },
    /// The `/dev/cpu_dma_latency` request could not be made: deep idle states may add wake-up
    /// latency.
    CpuDmaLatency {
        /// The OS error text.
        reason: String,
    },
}

impl std::fmt::Display for RtWarning {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Self::MemoryNotLocked { reason } => write!(
                f,
                "mlockall(MCL_CURRENT|MCL_FUTURE) failed ({reason}): memory is not locked, page \
                 faults can delay the real-time loop"
            ),
            Self::NoRealtime { priority, reason } => write!(
                f,
                "SCHED_FIFO priority {priority} was refused ({reason}): the loop runs WITHOUT \
                 real-time scheduling and its timing is not guaranteed (grant CAP_SYS_NICE or \
                 an rtprio limit, or set require_realtime = true to refuse to run)"
            ),
            Self::TimerSlack { reason } => write!(f, "PR_SET_TIMERSLACK failed ({reason})"),
            Self::CpuDmaLatency { reason } => write!(
                f,
                "cannot hold a /dev/cpu_dma_latency request ({reason}): CPU idle states may add \
                 wake-up latency"
            ),
        }
    }
}

/// Why the RT thread could not start.
#[derive(Debug, thiserror::Error)]
pub enum RtError {
    /// A configuration value is out of range.
    #[error("invalid real-time configuration: {0}")]
    InvalidConfig(String),
    /// `mlockall` failed and `require_realtime` is set.
    #[error("mlockall(MCL_CURRENT|MCL_FUTURE) failed and require_realtime is set: {0}")]
    MemoryLock(std::io::Error),
    /// `SCHED_FIFO` was refused and `require_realtime` is set.
    #[error("SCHED_FIFO priority {priority} refused and require_realtime is set: {source}")]
    Realtime {
        /// The priority asked for.
        priority: i32,
        /// The OS error.
        source: std::io::Error,
    },
    /// Pinning to the CPU failed (e.g. no such CPU, or not in the allowed set).
    #[error("cannot pin the real-time thread to CPU {cpu}: {source}")]
    Affinity {
        /// The CPU asked for.
        cpu: usize,
        /// The OS error.
        source: std::io::Error,
    },
    /// The thread could not be created.
    #[error("cannot create the real-time thread: {0}")]
    Spawn(std::io::Error),
    /// The timer could not be built.
    #[error("cannot build the periodic timer: {0}")]
    Timer(#[from] super::timing::TimerError),
    /// The RT thread panicked (inside the cycle).
    #[error("the real-time thread panicked")]
    Panicked,
}

/// How the RT thread was actually set up.
#[derive(Debug, Clone, PartialEq, Eq, Serialize)]
pub struct RtStartup {
    /// Whether the thread runs under `SCHED_FIFO`.
    pub realtime: bool,
    /// The policy read back with `pthread_getschedparam`.
    pub policy: SchedPolicy,
    /// The priority read back with `pthread_getschedparam`.
    pub priority: i32,
    /// Whether `mlockall` succeeded (false also when `lock_memory` is off).
    pub memory_locked: bool,
    /// The CPU the thread is pinned to.
    pub cpu: Option<usize>,
    /// The `/dev/cpu_dma_latency` request held while the thread runs, µs.
    pub cpu_dma_latency_us: Option<u32>,
    /// Degradations to report loudly.
    pub warnings: Vec<RtWarning>,
}

/// Live statistics of the RT thread, written with relaxed atomic stores by the RT thread and
/// readable from any thread. Also carries the stop flag.
#[derive(Debug, Default)]
pub struct RtStats {
    stop: AtomicBool,
    running: AtomicBool,
    cycles: AtomicU64,
    overruns: AtomicU64,
    missed_phases: AtomicU64,
    last_latency_ns: AtomicU64,
    max_latency_ns: AtomicU64,
    last_compute_ns: AtomicU64,
    max_compute_ns: AtomicU64,
}

/// A copy of [`RtStats`]' figures.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize)]
pub struct RtStatsSnapshot {
    /// Whether the loop is running.
    pub running: bool,
    /// Cycles run.
    pub cycles: u64,
    /// Overruns (see [`RtReport::overruns`]).
    pub overruns: u64,
    /// Deadlines skipped in total.
    pub missed_phases: u64,
    /// Wake-up latency of the latest cycle, ns.
    pub last_latency_ns: u64,
    /// Largest wake-up latency so far, ns.
    pub max_latency_ns: u64,
    /// Compute time of the latest cycle, ns.
    pub last_compute_ns: u64,
    /// Largest compute time so far, ns.
    pub max_compute_ns: u64,
}

impl RtStats {
    /// Asks the loop to stop; it ends at its next wake-up without running another cycle.
    pub fn request_stop(&self) {
        self.stop.store(true, Ordering::Release);
    }

    /// Whether a stop was requested.
    pub fn stop_requested(&self) -> bool {
        self.stop.load(Ordering::Acquire)
    }

    /// The current figures (each exact; together not necessarily from the same cycle).
    pub fn snapshot(&self) -> RtStatsSnapshot {
        let l = |a: &AtomicU64| a.load(Ordering::Relaxed);
        RtStatsSnapshot {
            running: self.running.load(Ordering::Relaxed),
            cycles: l(&self.cycles),
            overruns: l(&self.overruns),
            missed_phases: l(&self.missed_phases),
            last_latency_ns: l(&self.last_latency_ns),
            max_latency_ns: l(&self.max_latency_ns),
            last_compute_ns: l(&self.last_compute_ns),
            max_compute_ns: l(&self.max_compute_ns),
        }
    }
}

/// Why the loop ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(tag = "reason", rename_all = "snake_case")]
pub enum EndReason {
    /// [`RtStats::request_stop`] / [`RtHandle::stop`].
    StopRequested,
    /// The cycle returned [`CycleControl::Stop`].
    CycleStopped,
    /// `clock_nanosleep` failed with this errno (cannot happen with a valid deadline).
    SleepFailed {
        /// The errno.
        errno: i32,
    },
}

/// Everything the RT thread measured, handed back by [`RtHandle::join`].
#[derive(Debug, Clone, Serialize)]
pub struct RtReport {
    /// How the thread was set up (policy and priority read back from the kernel).
    pub startup: RtStartup,
    /// The period, ns.
    pub period_ns: u64,
    /// Cycles run.
    pub cycles: u64,
    /// Cycles that ended after the following deadline (compute time > period always implies
    /// this), plus cycles that began with skipped phases not already explained by an overrun of
    /// the cycle before.
    pub overruns: u64,
    /// Deadlines skipped in total.
    pub missed_phases: u64,
    /// Wake-up latency (actual wake − deadline), ns, one value per cycle.
    pub latency: LatencyHistogram,
    /// Compute time (end of cycle − wake), ns, one value per cycle.
    pub compute: LatencyHistogram,
    /// Overrun events dropped because the event queue was full.
    pub events_dropped: u64,
    /// Why the loop ended.
    pub ended: EndReason,
}

/// The running RT thread.
pub struct RtHandle<C> {
    thread: JoinHandle<(C, Option<LoopResult>)>,
    stats: Arc<RtStats>,
    startup: RtStartup,
    events: EventReceiver<RtEvent>,
    /// The PM QoS request: the kernel drops it when this file is closed (after the thread ends).
    _pm_qos: Option<std::fs::File>,
}

impl<C> std::fmt::Debug for RtHandle<C> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("RtHandle")
            .field("startup", &self.startup)
            .field("stats", &self.stats.snapshot())
            .finish()
    }
}

impl<C> RtHandle<C> {
    /// How the thread was set up, with the warnings to report.
    pub fn startup(&self) -> &RtStartup {
        &self.startup
    }

    /// The live statistics (shareable: clone the `Arc` into a signal handler or status task).
    pub fn stats(&self) -> &Arc<RtStats> {
        &self.stats
    }

    /// The overrun events coming from the RT thread.
    pub fn events(&mut self) -> &mut EventReceiver<RtEvent> {
        &mut self.events
    }

    /// Asks the loop to stop (see [`RtStats::request_stop`]).
    pub fn stop(&self) {
        self.stats.request_stop();
    }

    /// Whether the thread has ended.
    pub fn is_finished(&self) -> bool {
        self.thread.is_finished()
    }

    /// Waits for the loop to end (it does not stop it: call [`stop`](Self::stop) first, or let the
    /// cycle return [`CycleControl::Stop`]) and returns the report and the cycle.
    pub fn join(self) -> Result<(RtReport, C), RtError> {
        let joined = self.thread.join();
        drop(self._pm_qos);
        let (cycle, r) = joined.map_err(|_| RtError::Panicked)?;
        // `None` only when set-up failed, which `spawn` already returned as an error.
        let r = r.ok_or(RtError::Panicked)?;
        Ok((
            RtReport {
                startup: self.startup,
                period_ns: r.period_ns,
                cycles: r.cycles,
                overruns: r.overruns,
                missed_phases: r.missed_phases,
                latency: r.latency,
                compute: r.compute,
                events_dropped: self.events.dropped(),
                ended: r.ended,
            },
            cycle,
        ))
    }
}

/// What the loop hands back through the JoinHandle.
struct LoopResult {
    period_ns: u64,
    cycles: u64,
    overruns: u64,
    missed_phases: u64,
    latency: LatencyHistogram,
    compute: LatencyHistogram,
    ended: EndReason,
}

/// Locks all current and future pages of the process.
fn lock_memory() -> Result<(), std::io::Error> {
    mlockall(MlockAllFlags::MCL_CURRENT | MlockAllFlags::MCL_FUTURE)?;
    Ok(())
}

/// Pins the calling thread to `cpu`.
fn pin_to_cpu(cpu: usize) -> Result<(), std::io::Error> {
    let mut set = CpuSet::new();
    set.set(cpu)?;
    // Pid 0: the calling thread.
    sched_setaffinity(Pid::from_raw(0), &set)?;
    Ok(())
}

/// A `thread-priority` error as an OS error (the errno where there is one).
fn priority_error(e: thread_priority::Error) -> std::io::Error {
    match e {
        thread_priority::Error::OS(errno) => std::io::Error::from_raw_os_error(errno),
        other => std::io::Error::new(std::io::ErrorKind::InvalidInput, other.to_string()),
    }
}

/// Sets `SCHED_FIFO` at `priority` (1..=99) on the calling thread (also the bench's rotor
/// thread).
pub(crate) fn set_fifo(priority: i32) -> Result<(), std::io::Error> {
    let value = u8::try_from(priority)
        .ok()
        .and_then(|p| ThreadPriorityValue::try_from(p).ok())
        .ok_or_else(|| {
            std::io::Error::new(
                std::io::ErrorKind::InvalidInput,
                format!("SCHED_FIFO priority {priority} is outside 1..=99"),
            )
        })?;
    set_thread_priority_and_policy(
        thread_native_id(),
        ThreadPriority::Crossplatform(value),
        ThreadSchedulePolicy::Realtime(RealtimeThreadSchedulePolicy::Fifo),
    )
    .map_err(priority_error)
}

/// Reads back the calling thread's policy and priority.
fn read_sched() -> (SchedPolicy, i32) {
    use thread_priority::NormalThreadSchedulePolicy as Normal;
    use RealtimeThreadSchedulePolicy as Realtime;
    let Ok((policy, params)) = thread_schedule_policy_param(thread_native_id()) else {
        return (SchedPolicy::Unknown(-1), 0);
    };
    let policy = match policy {
        ThreadSchedulePolicy::Normal(Normal::Other) => SchedPolicy::Other,
        ThreadSchedulePolicy::Normal(Normal::Batch) => SchedPolicy::Batch,
        ThreadSchedulePolicy::Normal(Normal::Idle) => SchedPolicy::Idle,
        ThreadSchedulePolicy::Realtime(Realtime::Fifo) => SchedPolicy::Fifo,
        ThreadSchedulePolicy::Realtime(Realtime::RoundRobin) => SchedPolicy::RoundRobin,
        ThreadSchedulePolicy::Realtime(Realtime::Deadline) => {
            SchedPolicy::Unknown(libc::SCHED_DEADLINE)
        }
    };
    (policy, params.sched_priority)
}

/// Sets the calling thread's timer slack to 1 ns.
fn set_timer_slack() -> Result<(), std::io::Error> {
    nix::sys::prctl::set_timerslack(1)?;
    Ok(())
}

/// Opens `/dev/cpu_dma_latency` and writes the request (a native-endian `i32`, µs); the request
/// holds while the file stays open.
fn hold_cpu_dma_latency(us: u32) -> Result<std::fs::File, std::io::Error> {
    use std::io::Write;
    let mut f = std::fs::OpenOptions::new()
        .write(true)
        .open("/dev/cpu_dma_latency")?;
    let value =
        i32::try_from(us).map_err(|_| std::io::Error::from(std::io::ErrorKind::InvalidInput))?;
    f.write_all(&value.to_ne_bytes())?;
    Ok(f)
}

/// Size of one pre-faulting frame.
const PREFAULT_CHUNK: usize = 16 * 1024;

/// Touches at least `bytes` of stack below the current frame, one page at a time, by recursing
/// with a `PREFAULT_CHUNK`-byte array per frame; the pages stay resident (and, after `mlockall`,
/// locked) for the loop.
#[inline(never)]
fn prefault_stack(bytes: usize) {
    if bytes == 0 {
        return;
    }
    let mut chunk = [0u8; PREFAULT_CHUNK];
    let page = 4096;
    let mut i = 0;
    while i < PREFAULT_CHUNK {
        // SAFETY: i < PREFAULT_CHUNK, inside the array; volatile so the writes are not elided.
        unsafe { std::ptr::write_volatile(chunk.as_mut_ptr().add(i), 1) };
        i += page;
    }
    std::hint::black_box(&chunk);
    prefault_stack(bytes.saturating_sub(PREFAULT_CHUNK));
    std::hint::black_box(&chunk);
}

/// Starts the RT thread running `cycle` every `config.period` (see the module docs for the order
/// of the set-up steps). Returns once the thread is set up and about to wait for its first
/// deadline; the warnings in [`RtHandle::startup`] are for the caller to report.
pub fn spawn<C: Cycle + Send + 'static>(
    config: RtConfig,
    cycle: C,
) -> Result<RtHandle<C>, RtError> {
    config.validate()?;
    let mut warnings = Vec::new();
    let mut memory_locked = false;
    if config.lock_memory {
        match lock_memory() {
            Ok(()) => memory_locked = true,
            Err(e) if config.require_realtime => return Err(RtError::MemoryLock(e)),
            Err(e) => warnings.push(RtWarning::MemoryNotLocked {
                reason: e.to_string(),
            }),
        }
    }

    let mut pm_qos = None;
    if let Some(us) = config.cpu_dma_latency_us {
        match hold_cpu_dma_latency(us) {
            Ok(f) => pm_qos = Some(f),
            Err(e) => warnings.push(RtWarning::CpuDmaLatency {
                reason: e.to_string(),
            }),
        }
    }
    let cpu_dma_latency_us = pm_qos.as_ref().and(config.cpu_dma_latency_us);

    let stats = Arc::new(RtStats::default());
    let (events_tx, events_rx) = event_queue::<RtEvent>(config.event_capacity);
    let (ready_tx, ready_rx) = mpsc::sync_channel::<Result<RtStartup, RtError>>(1);
    let thread_stats = Arc::clone(&stats);
    let stack_size = config.stack_prefault_bytes + (1 << 20);

    let thread = std::thread::Builder::new()
        .name("fracaxis-rt".into())
        .stack_size(stack_size)
        .spawn(move || {
            let mut cycle = cycle;
            let setup = set_up_thread(&config, memory_locked, cpu_dma_latency_us, warnings);
            let startup = match setup {
                Ok(s) => s,
                Err(e) => {
                    let _ = ready_tx.send(Err(e));
                    return (cycle, None);
                }
            };
            let timer = match PeriodicTimer::monotonic(config.period) {
                Ok(t) => t,
                Err(e) => {
                    let _ = ready_tx.send(Err(e.into()));
                    return (cycle, None);
                }
            };
            let mut state = LoopState::new(timer.period_ns());
            thread_stats.running.store(true, Ordering::Relaxed);
            if ready_tx.send(Ok(startup)).is_err() {
                return (cycle, None);
            }
            drop(ready_tx);
            let ended = run_loop(timer, &mut cycle, &thread_stats, events_tx, &mut state);
            thread_stats.running.store(false, Ordering::Relaxed);
            (cycle, Some(state.finish(ended)))
        })
        .map_err(RtError::Spawn)?;

    let startup = match ready_rx.recv() {
        Ok(Ok(s)) => s,
        Ok(Err(e)) => {
            let _ = thread.join();
            return Err(e);
        }
        Err(_) => {
            let _ = thread.join();
            return Err(RtError::Panicked);
        }
    };
    Ok(RtHandle {
        thread,
        stats,
        startup,
        events: events_rx,
        _pm_qos: pm_qos,
    })
}

/// Step 2 of the set-up, on the RT thread itself.
fn set_up_thread(
    config: &RtConfig,
    memory_locked: bool,
    cpu_dma_latency_us: Option<u32>,
    mut warnings: Vec<RtWarning>,
) -> Result<RtStartup, RtError> {
    if let Some(cpu) = config.cpu {
        pin_to_cpu(cpu).map_err(|source| RtError::Affinity { cpu, source })?;
    }
    match set_fifo(config.priority) {
        Ok(()) => {}
        Err(source) if config.require_realtime => {
            return Err(RtError::Realtime {
                priority: config.priority,
                source,
            })
        }
        Err(e) => warnings.push(RtWarning::NoRealtime {
            priority: config.priority,
            reason: e.to_string(),
        }),
    }
    if let Err(e) = set_timer_slack() {
        warnings.push(RtWarning::TimerSlack {
            reason: e.to_string(),
        });
    }
    let (policy, priority) = read_sched();
    let realtime = policy == SchedPolicy::Fifo;
    if config.require_realtime && !realtime {
        return Err(RtError::Realtime {
            priority: config.priority,
            source: std::io::Error::other(format!("policy read back is {policy:?}")),
        });
    }
    prefault_stack(config.stack_prefault_bytes);
    Ok(RtStartup {
        realtime,
        policy,
        priority,
        memory_locked,
        cpu: config.cpu,
        cpu_dma_latency_us,
        warnings,
    })
}

/// The loop's own counters and histograms, built before the first cycle.
struct LoopState {
    period_ns: u64,
    cycles: u64,
    overruns: u64,
    missed_phases: u64,
    max_latency_ns: u64,
    max_compute_ns: u64,
    latency: LatencyHistogram,
    compute: LatencyHistogram,
}

impl LoopState {
    fn new(period_ns: u64) -> Self {
        Self {
            period_ns,
            cycles: 0,
            overruns: 0,
            missed_phases: 0,
            max_latency_ns: 0,
            max_compute_ns: 0,
            latency: LatencyHistogram::new(),
            compute: LatencyHistogram::new(),
        }
    }

    fn finish(self, ended: EndReason) -> LoopResult {
        LoopResult {
            period_ns: self.period_ns,
            cycles: self.cycles,
            overruns: self.overruns,
            missed_phases: self.missed_phases,
            latency: self.latency,
            compute: self.compute,
            ended,
        }
    }
}

/// The periodic loop. Everything here runs every cycle: no allocation, lock, log or system call
/// other than the sleep (see the module docs).
fn run_loop<C: Cycle, K: Clock>(
    mut timer: PeriodicTimer<K>,
    cycle: &mut C,
    stats: &RtStats,
    mut events: EventSender<RtEvent>,
    st: &mut LoopState,
) -> EndReason {
    let period_ns = st.period_ns;
    let mut previous_overran = false;
    loop {
        let wake = match timer.wait_next() {
            Ok(w) => w,
            Err(super::timing::TimerError::Sleep(errno)) => {
                return EndReason::SleepFailed { errno }
            }
            Err(_) => {
                return EndReason::SleepFailed {
                    errno: libc::EINVAL,
                }
            }
        };
        if stats.stop.load(Ordering::Relaxed) {
            return EndReason::StopRequested;
        }
        let info = CycleInfo {
            index: st.cycles,
            deadline_ns: wake.deadline_ns,
            wake_ns: wake.wake_ns,
            latency_ns: wake.latency_ns,
            missed_phases: wake.missed_phases,
            period_ns,
        };
        let control = cycle.run_cycle(&info);
        let end_ns = timer.clock().now_ns();
        let compute_ns = end_ns.saturating_sub(wake.wake_ns);

        st.latency.record(wake.latency_ns);
        st.compute.record(compute_ns);
        st.cycles += 1;
        st.missed_phases += wake.missed_phases;
        st.max_latency_ns = st.max_latency_ns.max(wake.latency_ns);
        st.max_compute_ns = st.max_compute_ns.max(compute_ns);
        let late_end = end_ns > wake.deadline_ns.saturating_add(period_ns);
        let overrun = late_end || (wake.missed_phases > 0 && !previous_overran);
        previous_overran = late_end;
        if overrun {
            st.overruns += 1;
            events.push(RtEvent::Overrun {
                cycle: info.index,
                latency_ns: wake.latency_ns,
                compute_ns,
                missed_phases: wake.missed_phases,
            });
        }

        stats.cycles.store(st.cycles, Ordering::Relaxed);
        stats.overruns.store(st.overruns, Ordering::Relaxed);
        stats
            .missed_phases
            .store(st.missed_phases, Ordering::Relaxed);
        stats
            .last_latency_ns
            .store(wake.latency_ns, Ordering::Relaxed);
        stats
            .max_latency_ns
            .store(st.max_latency_ns, Ordering::Relaxed);
        stats.last_compute_ns.store(compute_ns, Ordering::Relaxed);
        stats
            .max_compute_ns
            .store(st.max_compute_ns, Ordering::Relaxed);

        if control == CycleControl::Stop {
            return EndReason::CycleStopped;
        }
    }
}

/// A cycle that does nothing for a fixed number of cycles: measures the loop's own timing.
#[derive(Debug, Clone, Copy)]
pub struct IdleCycle {
    /// Cycles to run.
    pub cycles: u64,
}

impl Cycle for IdleCycle {
    fn run_cycle(&mut self, info: &CycleInfo) -> CycleControl {
        if info.index + 1 >= self.cycles {
            CycleControl::Stop
        } else {
            CycleControl::Continue
        }
    }
}

/// Runs `cycles` empty cycles (at least one) every `period` at `SCHED_FIFO` `priority` (falling back
/// with a warning in the report when not permitted) and returns the report: the loop's own
/// wake-up latency, for `fracaxis bench loop` and comparison with `cyclictest`. Set up as
/// `cyclictest -m` is: memory locked and a `/dev/cpu_dma_latency` request of 0 µs held while it
/// runs (each a warning in the report if refused).
pub fn run_idle_loop(period: Duration, cycles: u64, priority: i32) -> Result<RtReport, RtError> {
    let config = RtConfig {
        priority,
        period,
        cpu_dma_latency_us: Some(0),
        ..RtConfig::default()
    };
    let handle = spawn(
        config,
        IdleCycle {
            cycles: cycles.max(1),
        },
    )?;
    handle.join().map(|(report, _)| report)
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::cell::Cell;

    /// A clock moved only by the test's cycle (compute time) and by sleeping (to the deadline).
    #[derive(Debug)]
    struct FakeClock {
        now: Cell<u64>,
    }

    impl Clock for &FakeClock {
        fn now_ns(&self) -> u64 {
            self.now.get()
        }
        fn sleep_until_ns(&self, deadline_ns: u64) -> Result<(), i32> {
            self.now.set(self.now.get().max(deadline_ns));
            Ok(())
        }
    }

    /// A cycle that "computes" for scripted durations and records what it was told.
    struct Scripted<'a> {
        clock: &'a FakeClock,
        compute: &'a [u64],
        seen: Vec<CycleInfo>,
    }

    impl Cycle for Scripted<'_> {
        fn run_cycle(&mut self, info: &CycleInfo) -> CycleControl {
            self.seen.push(*info);
            let k = info.index as usize;
            self.clock.now.set(self.clock.now.get() + self.compute[k]);
            if k + 1 == self.compute.len() {
                CycleControl::Stop
            } else {
                CycleControl::Continue
            }
        }
    }

    #[test]
    fn overruns_and_missed_phases_are_counted_once_each() {
        let clock = FakeClock { now: Cell::new(0) };
        let timer = PeriodicTimer::with_clock(&clock, Duration::from_nanos(1_000)).unwrap();
        // Worked by hand, period 1000, first deadline 1000:
        // c0 wakes 1000, ends 1100.  c1 wakes 2000, ends 4500 > 3000: overrun.
        // c2: deadlines 3000, 4000 passed → 2 missed (same overrun), wakes 5000, ends 5100.
        // c3 wakes 6000, ends 7100 > 7000: overrun.  c4: 7000 passed → 1 missed, wakes 8000.
        let compute = [100, 2_500, 100, 1_100, 100];
        let mut cycle = Scripted {
            clock: &clock,
            compute: &compute,
            seen: Vec::new(),
        };
        let stats = RtStats::default();
        let (tx, mut rx) = event_queue(16);
        let mut st = LoopState::new(1_000);
        let ended = run_loop(timer, &mut cycle, &stats, tx, &mut st);
        assert_eq!(ended, EndReason::CycleStopped);
        let deadlines: Vec<u64> = cycle.seen.iter().map(|i| i.deadline_ns).collect();
        assert_eq!(deadlines, [1_000, 2_000, 5_000, 6_000, 8_000]);
        let missed: Vec<u64> = cycle.seen.iter().map(|i| i.missed_phases).collect();
        assert_eq!(missed, [0, 0, 2, 0, 1]);
        assert_eq!((st.cycles, st.overruns, st.missed_phases), (5, 2, 3));
        assert_eq!(st.compute.max(), Some(2_500));
        assert_eq!(st.compute.min(), Some(100));
        assert_eq!(st.latency.max(), Some(0));
        assert_eq!(st.latency.count(), 5);
        let s = stats.snapshot();
        assert_eq!((s.cycles, s.overruns, s.missed_phases), (5, 2, 3));
        assert_eq!((s.max_compute_ns, s.last_compute_ns), (2_500, 100));
        let ev: Vec<RtEvent> = rx.drain().collect();
        assert_eq!(
            ev,
            [
                RtEvent::Overrun {
                    cycle: 1,
                    latency_ns: 0,
                    compute_ns: 2_500,
                    missed_phases: 0
                },
                RtEvent::Overrun {
                    cycle: 3,
                    latency_ns: 0,
                    compute_ns: 1_100,
                    missed_phases: 0
                },
            ]
        );
    }

    #[test]
    fn a_stop_request_ends_the_loop_before_the_next_cycle() {
        let clock = FakeClock { now: Cell::new(0) };
        let timer = PeriodicTimer::with_clock(&clock, Duration::from_nanos(1_000)).unwrap();
        let compute = [0u64; 10];
        let mut cycle = Scripted {
            clock: &clock,
            compute: &compute,
            seen: Vec::new(),
        };
        let stats = RtStats::default();
        stats.request_stop();
        let (tx, _rx) = event_queue(1);
        let mut st = LoopState::new(1_000);
        assert_eq!(
            run_loop(timer, &mut cycle, &stats, tx, &mut st),
            EndReason::StopRequested
        );
        assert!(cycle.seen.is_empty());
    }

    #[test]
    fn bad_configurations_are_refused_by_name() {
        let bad = |c: RtConfig| match spawn(c, IdleCycle { cycles: 1 }) {
            Err(RtError::InvalidConfig(m)) => m,
            other => panic!("expected InvalidConfig, got {other:?}"),
        };
        let lock = |c: RtConfig| RtConfig {
            lock_memory: false,
            ..c
        };
        assert!(bad(lock(RtConfig {
            priority: 0,
            ..RtConfig::default()
        }))
        .contains("priority 0"));
        assert!(bad(lock(RtConfig {
            priority: 100,
            ..RtConfig::default()
        }))
        .contains("1..=99"));
        assert!(bad(lock(RtConfig {
            period: Duration::ZERO,
            ..RtConfig::default()
        }))
        .contains("period"));
        assert!(bad(lock(RtConfig {
            stack_prefault_bytes: MAX_STACK_PREFAULT + 1,
            ..RtConfig::default()
        }))
        .contains("stack_prefault_bytes"));
        assert!(bad(lock(RtConfig {
            cpu: Some(1 << 20),
            ..RtConfig::default()
        }))
        .contains("cpu"));
    }

    #[test]
    fn the_real_thread_runs_stops_and_reports() {
        // Works with or without SCHED_FIFO permission; only counts are asserted.
        let config = RtConfig {
            period: Duration::from_micros(500),
            lock_memory: false,
            ..RtConfig::default()
        };
        let handle = spawn(config, IdleCycle { cycles: 50 }).unwrap();
        let startup = handle.startup().clone();
        assert_eq!(startup.realtime, startup.policy == SchedPolicy::Fifo);
        if startup.realtime {
            assert_eq!(startup.priority, 80);
        } else {
            assert!(startup
                .warnings
                .iter()
                .any(|w| matches!(w, RtWarning::NoRealtime { .. })));
        }
        let (report, _) = handle.join().unwrap();
        assert_eq!(report.ended, EndReason::CycleStopped);
        assert_eq!(report.cycles, 50);
        assert_eq!(report.latency.count(), 50);
        assert_eq!(report.compute.count(), 50);
        assert!(report.overruns <= report.cycles);
    }

    #[test]
    fn a_cpu_dma_latency_request_is_held_while_running() {
        use std::io::Read;
        let config = RtConfig {
            period: Duration::from_micros(500),
            lock_memory: false,
            cpu_dma_latency_us: Some(7),
            ..RtConfig::default()
        };
        let handle = spawn(config, IdleCycle { cycles: u64::MAX }).unwrap();
        match handle.startup().cpu_dma_latency_us {
            Some(us) => {
                assert_eq!(us, 7);
                // The kernel's aggregate target (the smallest request held) is at most ours.
                let mut buf = [0u8; 4];
                std::fs::File::open("/dev/cpu_dma_latency")
                    .and_then(|mut f| f.read_exact(&mut buf))
                    .unwrap();
                assert!(i32::from_ne_bytes(buf) <= 7);
            }
            None => assert!(handle
                .startup()
                .warnings
                .iter()
                .any(|w| matches!(w, RtWarning::CpuDmaLatency { .. }))),
        }
        handle.stop();
        handle.join().unwrap();
    }

    /// Records the CPU each cycle ran on (a test-only system call in the cycle).
    struct WhereAmI {
        cpus: Vec<usize>,
    }

    impl Cycle for WhereAmI {
        fn run_cycle(&mut self, info: &CycleInfo) -> CycleControl {
            self.cpus
                .push(nix::sched::sched_getcpu().unwrap_or(usize::MAX));
            if info.index + 1 == 20 {
                CycleControl::Stop
            } else {
                CycleControl::Continue
            }
        }
    }

    #[test]
    fn pinning_keeps_every_cycle_on_the_chosen_cpu_and_a_missing_cpu_is_an_error() {
        let config = RtConfig {
            period: Duration::from_micros(300),
            lock_memory: false,
            cpu: Some(0),
            ..RtConfig::default()
        };
        let handle = spawn(
            config.clone(),
            WhereAmI {
                cpus: Vec::with_capacity(20),
            },
        )
        .unwrap();
        assert_eq!(handle.startup().cpu, Some(0));
        let (_, cycle) = handle.join().unwrap();
        assert_eq!(cycle.cpus, vec![0; 20]);

        let missing = RtConfig {
            cpu: Some(1000), // valid for CPU_SETSIZE, but no such CPU here
            ..config
        };
        match spawn(missing, IdleCycle { cycles: 1 }) {
            Err(RtError::Affinity { cpu: 1000, .. }) => {}
            other => panic!("expected an affinity error, got {other:?}"),
        }
    }

    #[test]
    fn an_external_stop_ends_a_running_thread() {
        let config = RtConfig {
            period: Duration::from_micros(200),
            lock_memory: false,
            ..RtConfig::default()
        };
        let handle = spawn(config, IdleCycle { cycles: u64::MAX }).unwrap();
        while handle.stats().snapshot().cycles < 5 {
            std::thread::yield_now();
        }
        handle.stop();
        let (report, _) = handle.join().unwrap();
        assert_eq!(report.ended, EndReason::StopRequested);
        assert!(report.cycles >= 5);
        assert_eq!(report.latency.count(), report.cycles);
    }
}
