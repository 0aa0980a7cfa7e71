//! The periodic real-time thread: `SCHED_FIFO`, `mlockall`, absolute deadlines, latency
//! histograms and lock-free hand-offs — independent of what the cycle does.
//!
//! * [`timing`] — absolute `CLOCK_MONOTONIC` deadlines; skipped phases are counted.
//! * [`histogram`] — a fixed-size latency histogram that never allocates after construction.
//! * [`thread`] — set-up, the loop around a [`Cycle`], live [`RtStats`] and the final [`RtReport`].
//! * [`handoff`] — a latest-value mailbox into the RT thread and an event queue out of it.
//!
//! What the cycle path must never do: allocate, lock, log, or make a system call other than the
//! sleep and the cycle's own I/O. Everything that may (set-up, reporting) happens before the first
//! cycle or on the caller's side.

pub mod handoff;
pub mod histogram;
pub mod thread;
pub mod timing;

pub use handoff::{
    event_queue, mailbox, EventReceiver, EventSender, MailboxReader, MailboxWriter, RtEvent,
};
pub use histogram::{HistogramSummary, LatencyHistogram};
pub use thread::{
    run_idle_loop, spawn, Cycle, CycleControl, CycleInfo, EndReason, IdleCycle, RtConfig, RtError,
    RtHandle, RtReport, RtStartup, RtStats, RtStatsSnapshot, RtWarning, SchedPolicy,
};
pub use timing::{monotonic, Clock, MonotonicClock, PeriodicTimer, TimerError, WakeInfo};
