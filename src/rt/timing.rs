//! Absolute-deadline periodic timing on `CLOCK_MONOTONIC`.
//!
//! [`PeriodicTimer`] keeps the next deadline as an absolute monotonic time and advances it by whole
//! periods (`next += period`), so the schedule never drifts with the time spent in a cycle or with
//! wake-up latency. When a deadline has already passed by the time the loop asks to wait (the
//! previous cycle overran, or the thread was kept from running), those phases are skipped — the
//! deadline is moved to the first whole period after *now* — and counted in
//! [`WakeInfo::missed_phases`]; the loop never runs a burst of back-to-back catch-up cycles.
//!
//! Time is read and slept on through the [`Clock`] trait so the arithmetic is testable with a fake
//! clock. [`MonotonicClock`] is the real one: `clock_gettime(CLOCK_MONOTONIC)` (served by the vDSO,
//! no system call on Linux x86-64/arm64) and `clock_nanosleep(CLOCK_MONOTONIC, TIMER_ABSTIME)`,
//! retried on `EINTR` with the same absolute deadline.
//!
//! Nothing here allocates, locks or logs; the only system call is the sleep.
// Unsafe code here: clock_nanosleep and clock_gettime on CLOCK_MONOTONIC (libc); every block says why it is sound (SAFETY).
#![allow(unsafe_code)]

use std::time::Duration;

/// Nanoseconds per second.
const NS_PER_S: u64 = 1_000_000_000;

/// A source of monotonic time that can also sleep until an absolute time.
pub trait Clock {
    /// The current time, in nanoseconds on this clock's monotonic time line.
    fn now_ns(&self) -> u64;
    /// Sleeps until the clock reads at least `deadline_ns` (returns at once if it already does).
    /// An error is an `errno` value other than `EINTR` (which is retried, not returned).
    fn sleep_until_ns(&self, deadline_ns: u64) -> Result<(), i32>;
}

/// The system's `CLOCK_MONOTONIC`, slept on with `clock_nanosleep(TIMER_ABSTIME)`.
#[derive(Debug, Clone, Copy, Default)]
pub struct MonotonicClock;

impl Clock for MonotonicClock {
    #[inline]
    fn now_ns(&self) -> u64 {
        monotonic_now_ns()
    }

    #[inline]
    fn sleep_until_ns(&self, deadline_ns: u64) -> Result<(), i32> {
        sleep_until_monotonic_ns(deadline_ns)
    }
}

/// The one clock of fracaxis as a `Duration`: `CLOCK_MONOTONIC` since boot. Bring-up, the cycle
/// (through [`MonotonicClock`]) and the non-RT procedures all read it, so heartbeat and TPDO
/// times carry across them.
pub fn monotonic() -> std::time::Duration {
    std::time::Duration::from_nanos(monotonic_now_ns())
}

/// Reads `CLOCK_MONOTONIC` in nanoseconds.
#[inline]
pub fn monotonic_now_ns() -> u64 {
    let mut ts = libc::timespec {
        tv_sec: 0,
        tv_nsec: 0,
    };
    // SAFETY: `ts` is a valid, writable timespec; CLOCK_MONOTONIC always exists on Linux, so the
    // call cannot fail (EINVAL/EFAULT are excluded by construction).
    unsafe {
        libc::clock_gettime(libc::CLOCK_MONOTONIC, &mut ts);
    }
    // tv_sec and tv_nsec of CLOCK_MONOTONIC are non-negative.
    (ts.tv_sec as u64) * NS_PER_S + ts.tv_nsec as u64
}

/// Sleeps until `CLOCK_MONOTONIC` reads at least `deadline_ns`, using an absolute
/// `clock_nanosleep`, retried on `EINTR` (a signal handler ran) with the same deadline. Returns the
/// `errno` of any other failure.
#[inline]
pub fn sleep_until_monotonic_ns(deadline_ns: u64) -> Result<(), i32> {
    let ts = libc::timespec {
        tv_sec: (deadline_ns / NS_PER_S) as libc::time_t,
        tv_nsec: (deadline_ns % NS_PER_S) as libc::c_long,
    };
    loop {
        // SAFETY: `ts` is a valid timespec; the remaining-time pointer may be null with
        // TIMER_ABSTIME. clock_nanosleep returns the error number rather than setting errno.
        let rc = unsafe {
            libc::clock_nanosleep(
                libc::CLOCK_MONOTONIC,
                libc::TIMER_ABSTIME,
                &ts,
                std::ptr::null_mut(),
            )
        };
        match rc {
            0 => return Ok(()),
            libc::EINTR => continue,
            e => return Err(e),
        }
    }
}

/// What one wait for the next deadline found.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct WakeInfo {
    /// The absolute deadline that was waited for, in clock nanoseconds.
    pub deadline_ns: u64,
    /// The clock's reading just after the sleep returned.
    pub wake_ns: u64,
    /// `wake_ns − deadline_ns`: how late the thread woke (0 if the clock read exactly the deadline).
    pub latency_ns: u64,
    /// Deadlines that had already passed before the wait began and were skipped.
    pub missed_phases: u64,
}

/// Why a [`PeriodicTimer`] could not be built.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
pub enum TimerError {
    /// The period was zero.
    #[error("the timer period must be longer than zero")]
    ZeroPeriod,
    /// The period does not fit in 64-bit nanoseconds.
    #[error("the timer period is too long (more than 2^64 ns)")]
    PeriodTooLong,
    /// The sleep failed with this `errno` (not `EINTR`, which is retried).
    #[error("clock_nanosleep failed with errno {0}")]
    Sleep(i32),
}

/// A periodic schedule of absolute deadlines: `start + period`, `start + 2·period`, …, skipping
/// (and counting) deadlines that are already past when the wait begins.
#[derive(Debug)]
pub struct PeriodicTimer<C: Clock = MonotonicClock> {
    clock: C,
    period_ns: u64,
    next_ns: u64,
}

impl PeriodicTimer<MonotonicClock> {
    /// A timer on `CLOCK_MONOTONIC` whose first deadline is one period from now.
    pub fn monotonic(period: Duration) -> Result<Self, TimerError> {
        Self::with_clock(MonotonicClock, period)
    }
}

impl<C: Clock> PeriodicTimer<C> {
    /// A timer on `clock` whose first deadline is one period after the clock's current reading.
    pub fn with_clock(clock: C, period: Duration) -> Result<Self, TimerError> {
        let period_ns = u64::try_from(period.as_nanos()).map_err(|_| TimerError::PeriodTooLong)?;
        if period_ns == 0 {
            return Err(TimerError::ZeroPeriod);
        }
        let next_ns = clock.now_ns().saturating_add(period_ns);
        Ok(Self {
            clock,
            period_ns,
            next_ns,
        })
    }

    /// The period in nanoseconds.
    pub fn period_ns(&self) -> u64 {
        self.period_ns
    }

    /// The deadline the next [`wait_next`](Self::wait_next) will wait for, unless it is already
    /// past by then.
    pub fn next_deadline_ns(&self) -> u64 {
        self.next_ns
    }

    /// The clock the timer sleeps on.
    pub fn clock(&self) -> &C {
        &self.clock
    }

    /// Moves the next deadline to `deadline_ns` (e.g. to align the schedule to another clock event).
    pub fn reset_next(&mut self, deadline_ns: u64) {
        self.next_ns = deadline_ns;
    }

    /// Skips the deadlines that are strictly before `now_ns`, returning how many were skipped; the
    /// next deadline becomes the first one at or after `now_ns` on the same phase grid.
    pub fn skip_missed(&mut self, now_ns: u64) -> u64 {
        if now_ns <= self.next_ns {
            return 0;
        }
        // Deadlines next, next+P, …, next+(m−1)·P are < now; next+m·P ≥ now.
        let late = now_ns - self.next_ns;
        let missed = late.div_ceil(self.period_ns);
        self.next_ns = self
            .next_ns
            .saturating_add(missed.saturating_mul(self.period_ns));
        missed
    }

    /// Waits for the next deadline (after skipping any that are already past) and advances the
    /// schedule by one period. No allocation, lock or log; one `clock_nanosleep` (plus its `EINTR`
    /// retries) and two clock reads.
    #[inline]
    pub fn wait_next(&mut self) -> Result<WakeInfo, TimerError> {
        let now = self.clock.now_ns();
        let missed_phases = self.skip_missed(now);
        let deadline_ns = self.next_ns;
        self.clock
            .sleep_until_ns(deadline_ns)
            .map_err(TimerError::Sleep)?;
        let wake_ns = self.clock.now_ns();
        self.next_ns = deadline_ns.saturating_add(self.period_ns);
        Ok(WakeInfo {
            deadline_ns,
            wake_ns,
            latency_ns: wake_ns.saturating_sub(deadline_ns),
            missed_phases,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::cell::Cell;

    /// A clock that only moves when told to: sleeping jumps to the deadline plus a scripted lateness.
    #[derive(Debug)]
    struct FakeClock {
        now: Cell<u64>,
        lateness: Cell<u64>,
    }

    impl Clock for &FakeClock {
        fn now_ns(&self) -> u64 {
            self.now.get()
        }
        fn sleep_until_ns(&self, deadline_ns: u64) -> Result<(), i32> {
            let t = self.now.get().max(deadline_ns) + self.lateness.get();
            self.now.set(t);
            Ok(())
        }
    }

    fn fake(start: u64) -> FakeClock {
        FakeClock {
            now: Cell::new(start),
            lateness: Cell::new(0),
        }
    }

    #[test]
    fn on_time_cycles_follow_the_grid_without_drift() {
        let clock = fake(5_000);
        let mut t = PeriodicTimer::with_clock(&clock, Duration::from_micros(1)).unwrap();
        for k in 1..=100u64 {
            // Each cycle "computes" for 300 ns; the deadline grid is start + k·1000 regardless.
            let w = t.wait_next().unwrap();
            assert_eq!(w.deadline_ns, 5_000 + k * 1_000);
            assert_eq!(w.latency_ns, 0);
            assert_eq!(w.missed_phases, 0);
            clock.now.set(clock.now.get() + 300);
        }
    }

    #[test]
    fn lateness_is_measured_from_the_deadline() {
        let clock = fake(0);
        clock.lateness.set(37);
        let mut t = PeriodicTimer::with_clock(&clock, Duration::from_nanos(1_000)).unwrap();
        let w = t.wait_next().unwrap();
        assert_eq!((w.deadline_ns, w.wake_ns, w.latency_ns), (1_000, 1_037, 37));
        // The next deadline stays on the grid (2000), not 1037 + 1000.
        let w = t.wait_next().unwrap();
        assert_eq!((w.deadline_ns, w.latency_ns), (2_000, 37));
    }

    #[test]
    fn an_overrun_skips_whole_periods_and_counts_them() {
        let clock = fake(0);
        let mut t = PeriodicTimer::with_clock(&clock, Duration::from_nanos(1_000)).unwrap();
        let w = t.wait_next().unwrap();
        assert_eq!(w.deadline_ns, 1_000);
        // The cycle computes 2.5 periods: deadlines 2000 and 3000 pass (now = 3500); next is 4000.
        clock.now.set(3_500);
        let w = t.wait_next().unwrap();
        assert_eq!(w.missed_phases, 2);
        assert_eq!(w.deadline_ns, 4_000);
        assert_eq!(w.latency_ns, 0);
        // Then back on the grid.
        let w = t.wait_next().unwrap();
        assert_eq!((w.deadline_ns, w.missed_phases), (5_000, 0));
    }

    #[test]
    fn a_deadline_reached_exactly_is_not_missed() {
        let clock = fake(0);
        let mut t = PeriodicTimer::with_clock(&clock, Duration::from_nanos(1_000)).unwrap();
        t.wait_next().unwrap();
        clock.now.set(2_000); // exactly the next deadline
        let w = t.wait_next().unwrap();
        assert_eq!((w.deadline_ns, w.missed_phases), (2_000, 0));
        clock.now.set(3_001); // one nanosecond past 3000
        let w = t.wait_next().unwrap();
        assert_eq!((w.deadline_ns, w.missed_phases), (4_000, 1));
    }

    #[test]
    fn skip_missed_matches_a_brute_force_count() {
        let period = 700u64;
        for start in [0u64, 1, 699, 12_345] {
            for now in start..start + 10 * period {
                let clock = fake(start);
                let mut t =
                    PeriodicTimer::with_clock(&clock, Duration::from_nanos(period)).unwrap();
                let first = t.next_deadline_ns();
                // Brute force: count grid points first + i·P strictly before now.
                let mut brute = 0u64;
                let mut d = first;
                while d < now {
                    brute += 1;
                    d += period;
                }
                assert_eq!(t.skip_missed(now), brute, "start {start} now {now}");
                assert_eq!(t.next_deadline_ns(), d);
                assert!(t.next_deadline_ns() >= now);
                assert_eq!((t.next_deadline_ns() - first) % period, 0);
            }
        }
    }

    #[test]
    fn zero_period_is_refused() {
        let clock = fake(0);
        assert_eq!(
            PeriodicTimer::with_clock(&clock, Duration::ZERO).unwrap_err(),
            TimerError::ZeroPeriod
        );
    }

    #[test]
    fn the_real_clock_sleeps_to_an_absolute_deadline() {
        // Only ordering is asserted (no wall-clock bounds): waking is never before the deadline.
        let mut t = PeriodicTimer::monotonic(Duration::from_micros(200)).unwrap();
        for _ in 0..5 {
            let w = t.wait_next().unwrap();
            assert!(w.wake_ns >= w.deadline_ns);
            assert_eq!(w.latency_ns, w.wake_ns - w.deadline_ns);
        }
        // A deadline in the past returns at once.
        sleep_until_monotonic_ns(0).unwrap();
    }
}
