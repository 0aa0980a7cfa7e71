//! The real RT thread runs 2000 cycles at 1 ms and allocates nothing in its loop.
//!
//! A counting global allocator counts allocations, reallocations and frees made on a thread while
//! that thread is counting (tests/support/counting_alloc.rs). The cycle sets the flag at cycle 1 and clears it at the
//! last cycle, so everything the loop does in between — the sleep, the clock reads, the histogram
//! records, the statistics stores, plus the mailbox reads and event pushes this cycle makes — is
//! counted, and nothing any other thread does is.

use std::time::Duration;

#[path = "support/counting_alloc.rs"]
mod counting_alloc;
use counting_alloc::{start as start_counting, stop as stop_counting};

use fracaxis::rt::{
    event_queue, mailbox, spawn, Cycle, CycleControl, CycleInfo, EventSender, MailboxReader,
    RtConfig,
};

#[derive(Clone, Copy)]
struct Gains {
    kp: f64,
    seq: u64,
}

struct Probe {
    last: u64,
    gains: MailboxReader<Gains>,
    events: EventSender<u64>,
    kp_sum: f64,
    newest_seq: u64,
    counted: Option<u64>,
    measured_cycles: u64,
}

impl Cycle for Probe {
    fn run_cycle(&mut self, info: &CycleInfo) -> CycleControl {
        if info.index == 1 {
            start_counting();
        }
        let g = self.gains.latest();
        self.kp_sum += g.kp;
        self.newest_seq = self.newest_seq.max(g.seq);
        self.events.push(info.index);
        if info.index == self.last {
            self.counted = Some(stop_counting());
            self.measured_cycles = self.last - 1;
            return CycleControl::Stop;
        }
        CycleControl::Continue
    }
}

#[test]
fn the_rt_loop_does_not_allocate() {
    const CYCLES: u64 = 2000;
    let (mut gains_tx, gains_rx) = mailbox(Gains { kp: 0.0, seq: 0 });
    let (events_tx, mut events_rx) = event_queue::<u64>(64);
    let probe = Probe {
        last: CYCLES - 1,
        gains: gains_rx,
        events: events_tx,
        kp_sum: 0.0,
        newest_seq: 0,
        counted: None,
        measured_cycles: 0,
    };
    let config = RtConfig {
        period: Duration::from_millis(1),
        ..RtConfig::default()
    };
    let handle = spawn(config, probe).expect("the RT thread starts (with or without SCHED_FIFO)");
    for w in &handle.startup().warnings {
        eprintln!("warning: {w}");
    }
    eprintln!(
        "policy {:?} priority {} memory locked {}",
        handle.startup().policy,
        handle.startup().priority,
        handle.startup().memory_locked
    );

    // Meanwhile the non-RT side publishes gains and drains events, allocating freely.
    let mut received = Vec::new();
    let mut seq = 0u64;
    while !handle.is_finished() {
        seq += 1;
        gains_tx.publish(Gains { kp: 1.0, seq });
        received.extend(events_rx.drain());
        std::thread::sleep(Duration::from_micros(300));
    }
    let (report, probe) = handle.join().unwrap();
    received.extend(events_rx.drain());

    assert_eq!(report.cycles, CYCLES);
    assert_eq!(probe.measured_cycles, CYCLES - 2);
    assert_eq!(
        probe.counted,
        Some(0),
        "the RT thread allocated or freed during its loop"
    );
    // The hand-offs really were exercised during the measured cycles.
    assert!(probe.newest_seq > 0 && probe.newest_seq <= seq);
    assert_eq!(
        received.len() as u64 + events_rx.dropped(),
        CYCLES,
        "every cycle's event arrived or was counted as dropped"
    );
    eprintln!(
        "latency p50 {:?} p99 {:?} max {:?} ns; overruns {}",
        report.latency.percentile(50.0),
        report.latency.percentile(99.0),
        report.latency.max(),
        report.overruns
    );
}

#[test]
fn the_counter_sees_allocations_on_its_own_thread_only() {
    // The instrument itself: a Box and a Vec growth on the counting thread are seen …
    start_counting();
    let b = std::hint::black_box(Box::new(7u64));
    let mut v: Vec<u8> = Vec::with_capacity(1);
    v.extend_from_slice(&[1, 2, 3, 4, 5, 6, 7, 8, 9]);
    drop(std::hint::black_box(b));
    let n = stop_counting();
    assert!(n >= 3, "alloc, realloc and free should count, got {n}");
    drop(v);
    // … and a thread that did not start counting counts nothing.
    let child_seen = std::thread::spawn(|| {
        let _ = std::hint::black_box(vec![0u8; 1000]);
        stop_counting()
    })
    .join()
    .unwrap();
    assert_eq!(
        child_seen, 0,
        "a thread that did not start counting counts nothing"
    );
}
