//! Timing measurement of the bare RT loop, for comparison with `cyclictest` (not a pass/fail test:
//! it asserts only counts). Run it on purpose:
//!
//! ```text
//! FRACAXIS_IDLE_CYCLES=10000 cargo test --test rt_idle_loop -- --ignored --nocapture
//! ```
//!
//! It prints one JSON line: the report's startup, counts and latency/compute summaries.

use std::time::Duration;

use fracaxis::rt::run_idle_loop;

#[test]
#[ignore = "a measurement (takes cycles × 1 ms); run with --ignored"]
fn idle_loop_latency() {
    let cycles: u64 = std::env::var("FRACAXIS_IDLE_CYCLES")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(10_000);
    let priority: i32 = std::env::var("FRACAXIS_IDLE_PRIORITY")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(80);
    let r = run_idle_loop(Duration::from_millis(1), cycles, priority).unwrap();
    assert_eq!(r.cycles, cycles);
    let out = serde_json::json!({
        "startup": r.startup,
        "cycles": r.cycles,
        "overruns": r.overruns,
        "missed_phases": r.missed_phases,
        "latency": r.latency.summary(),
        "compute": r.compute.summary(),
    });
    println!("{out}");
}

/// With `require_realtime`, the thread either really runs under `SCHED_FIFO` at the requested
/// priority (read back from the kernel) or `spawn` refuses with a real-time error and no cycle
/// runs; without it, the loop always runs and says loudly when it did not get `SCHED_FIFO`.
/// Run this binary as an unprivileged user to exercise the refusal and fallback branches.
#[test]
fn require_realtime_gets_fifo_or_refuses() {
    use fracaxis::rt::{spawn, IdleCycle, RtConfig, RtError, RtWarning, SchedPolicy};
    let strict = RtConfig {
        priority: 42,
        period: Duration::from_micros(500),
        require_realtime: true,
        ..RtConfig::default()
    };
    // Once with mlockall (refused first if memory cannot be locked), once without it (so the
    // SCHED_FIFO refusal itself is reached).
    for lock_memory in [true, false] {
        let config = RtConfig {
            lock_memory,
            ..strict.clone()
        };
        match spawn(config, IdleCycle { cycles: 20 }) {
            Ok(h) => {
                assert!(h.startup().realtime);
                assert_eq!(h.startup().policy, SchedPolicy::Fifo);
                assert_eq!(h.startup().priority, 42);
                assert_eq!(h.startup().memory_locked, lock_memory);
                let (r, _) = h.join().unwrap();
                assert_eq!(r.cycles, 20);
            }
            Err(e @ RtError::MemoryLock(_)) if lock_memory => {
                eprintln!("refused as required: {e}");
            }
            Err(e @ RtError::Realtime { priority: 42, .. }) => {
                eprintln!("refused as required: {e}");
            }
            Err(e) => panic!("unexpected error: {e}"),
        }
    }
    let lenient = RtConfig {
        require_realtime: false,
        ..strict
    };
    let h = spawn(lenient, IdleCycle { cycles: 20 }).expect("runs without SCHED_FIFO too");
    let s = h.startup().clone();
    for w in &s.warnings {
        eprintln!("warning: {w}");
    }
    if !s.realtime {
        assert!(s
            .warnings
            .iter()
            .any(|w| matches!(w, RtWarning::NoRealtime { priority: 42, .. })));
        assert_ne!(s.policy, SchedPolicy::Fifo);
    }
    let (r, _) = h.join().unwrap();
    assert_eq!(r.cycles, 20);
}
