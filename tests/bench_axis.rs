//! `fracaxis::bench::run_axis_bench`: the daemon's cycle under the RT thread on the memory bus
//! against the virtual rotor. Checks what the run must do whatever the machine's timing — the
//! cycle count, the bring-up and enabling, the move bookkeeping — and never a time or a count
//! that depends on timing (missed exchanges, overruns).

use std::path::Path;
use std::time::Duration;

use fracaxis::bench::{run_axis_bench, AxisBenchSpec, RotorThreads};
use fracaxis::config::Config;

fn spec(cycles: u64, moves: bool) -> AxisBenchSpec {
    let config =
        Config::load(&Path::new(env!("CARGO_MANIFEST_DIR")).join("config/piidd-h.toml")).unwrap();
    AxisBenchSpec {
        config,
        // Long periods and a generous TPDO wait: this runs beside the whole test suite.
        period: Duration::from_millis(4),
        axes: 1,
        rotor_threads: RotorThreads::PerNode,
        cycles,
        priority: 50,
        rotor_priority: Some(49),
        cpu: None,
        tpdo_timeout: Some(Duration::from_millis(3)),
        moves,
        drive_sync_timeout: None,
    }
}

#[test]
fn runs_the_asked_cycles_and_enables_the_drive() {
    let r = run_axis_bench(&spec(150, false)).unwrap();
    assert_eq!(r.rt.cycles, 150);
    assert_eq!(r.rt.latency.count(), 150);
    // CiA 402: Shutdown → Switch on → Enable operation takes a few cycles, well under 150.
    let at = r.enabled_at.expect("the drive reached Operation enabled");
    assert!(at < 50, "enabled at cycle {at}");
    assert_eq!(r.moves_completed, 0, "holding: no move");
    assert_eq!(
        r.cycles_with_miss, r.missed_exchanges,
        "one axis: a miss is a cycle's miss"
    );
    let rotor = r.rotor.first().expect("the rotor thread ended cleanly");
    assert!(rotor.syncs >= 150, "the rotor saw {} SYNCs", rotor.syncs);
}

#[test]
fn three_axes_share_one_sync_and_all_enable() {
    let mut s = spec(200, false);
    s.axes = 3;
    // One rotor thread sees every frame for all three nodes: their SYNC counts must be equal.
    s.rotor_threads = RotorThreads::One;
    let r = run_axis_bench(&s).unwrap();
    assert_eq!(r.rt.cycles, 200);
    assert_eq!(r.rotor.len(), 3, "one rotor node per axis");
    // One SYNC per period for all: every node saw the same SYNCs — the 200 cycles' and those of
    // the three safe stops after the loop (a few dozen) — not one SYNC per axis per period
    // (which would be ≥ 600).
    let syncs: Vec<u64> = r.rotor.iter().map(|n| n.syncs).collect();
    assert!(
        syncs.iter().all(|&n| n == syncs[0]) && (200..400).contains(&syncs[0]),
        "SYNCs seen by the nodes: {syncs:?}"
    );
    assert_eq!(r.missed_per_axis.len(), 3);
    // An incomplete cycle has at least one miss and at most one per axis.
    assert!(r.cycles_with_miss <= r.missed_exchanges);
    assert!(r.missed_exchanges <= 3 * r.cycles_with_miss);
    assert!(r.enabled_at.is_some_and(|k| k < 60), "{:?}", r.enabled_at);
}

#[test]
fn three_axes_with_a_rotor_thread_each() {
    let mut s = spec(200, false);
    s.axes = 3;
    s.rotor_threads = RotorThreads::PerNode;
    let r = run_axis_bench(&s).unwrap();
    assert_eq!(r.rt.cycles, 200);
    assert_eq!(r.rotor.len(), 3, "one rotor node per axis");
    // Each thread stops on its own, so a SYNC in flight at the stop may be counted by one node
    // and not another; still one SYNC per period for all, not one per axis.
    for n in &r.rotor {
        assert!((200..400).contains(&n.syncs), "SYNCs seen: {:?}", r.rotor);
    }
    assert!(r.enabled_at.is_some_and(|k| k < 60), "{:?}", r.enabled_at);
}

#[test]
fn zero_cycles_is_refused() {
    assert!(run_axis_bench(&spec(0, true)).is_err());
}
