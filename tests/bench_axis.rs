//! `fracaxis::bench::run_axis_bench`: the daemon's cycle under the RT thread on the memory bus
//! against the virtual rotor. Checks what the run must do whatever the machine's timing — the
//! cycle count, the bring-up and enabling, the moves a run's length leaves room for, the missed
//! exchanges the virtual drive is told to cause — and never a time or a count that depends on
//! timing alone (a late TPDO on a loaded machine adds misses; the checks allow for that).
//!
//! The independent figures: the cycles asked for; the trapezoid's duration d/v + v/a from the
//! configuration; the SYNCs the virtual drive drops, replayed here from its seed with SplitMix64
//! (the generator `FaultInjection` names, written out again below from its published constants).

use std::collections::BTreeSet;
use std::path::Path;
use std::time::Duration;

use fracaxis::bench::{run_axis_bench, AxisBenchSpec, RotorThreads};
use fracaxis::config::Config;
use fracaxis::rotor::FaultInjection;

#[path = "support/splitmix.rs"]
mod splitmix;
use splitmix::dropped_syncs;

fn spec(cycles: u64, moves: bool) -> AxisBenchSpec {
    let mut config =
        Config::load(&Path::new(env!("CARGO_MANIFEST_DIR")).join("config/piidd-h.toml")).unwrap();
    // This runs on wall time beside the whole test suite: a loaded machine's late wake-ups are
    // not a fault of the cycle under test. The overrun fault itself is held exactly, on
    // simulated time, by tests/axis_sim_timing.rs (`overruns_fault_at_the_limit_in_a_row_and_not_before`);
    // here a fault of eight axes at cycle 544, all "overruns", failed a clean-clone CI run.
    config.safety.overrun_limit = u32::MAX;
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
        rotor_faults: Vec::new(),
    }
}

/// The dropped SYNCs not counted as missed, leaving out those the wall clock explains: a TPDO
/// of cycle j that came too late for its own window (j missed) is taken in cycle j + 1 (a TPDO
/// carries no cycle number), whose own TPDO is then taken in j + 2, and so on: the lag lasts
/// until a cycle has no TPDO of its own — a dropped SYNC — which takes the one before and so goes
/// uncounted. So each miss may hide the first drop after it, no more (a drop in between took
/// the lag). On the simulated bus, where no TPDO is late, every drop is counted in its own cycle
/// (tests/axis_sim_timing.rs).
fn not_counted(dropped: &BTreeSet<u64>, missed: &BTreeSet<u64>) -> Vec<u64> {
    dropped
        .iter()
        .copied()
        .filter(|&k| {
            if missed.contains(&k) {
                return false;
            }
            // The last late TPDO before k (a miss with no drop in its cycle), and whether a
            // drop between took its lag.
            let lag_hides_it = missed
                .range(..k)
                .rev()
                .find(|j| !dropped.contains(j))
                .is_some_and(|&j| dropped.range(j + 1..k).next().is_none());
            !lag_hides_it
        })
        .collect()
}

fn sync_drops(seed: u64, rate: f64) -> FaultInjection {
    FaultInjection {
        sync_drop_rate: rate,
        seed,
        ..FaultInjection::default()
    }
}

/// The cycles in which `axis` missed its exchange, from the report's list (which must hold
/// every miss: the runs here are short); each (cycle, axis) at most once.
fn missed_of(r: &fracaxis::bench::AxisBenchReport, axis: u8) -> BTreeSet<u64> {
    assert_eq!(
        r.missed_cycles.len() as u64,
        r.missed_exchanges,
        "every miss is kept"
    );
    let all: BTreeSet<(u64, u8)> = r.missed_cycles.iter().copied().collect();
    assert_eq!(all.len(), r.missed_cycles.len(), "a miss counted twice");
    all.iter()
        .filter(|(_, a)| *a == axis)
        .map(|(k, _)| *k)
        .collect()
}

#[test]
fn runs_the_asked_cycles_and_counts_the_exchanges_the_drive_drops() {
    // The drive drops about one SYNC in ten; each is an exchange the cycle must count as
    // missed, at that cycle.
    let cycles = 200;
    let (seed, rate) = (7, 0.1);
    let mut s = spec(cycles, false);
    s.rotor_faults = vec![sync_drops(seed, rate)];
    let r = run_axis_bench(&s).unwrap();
    assert_eq!(r.rt.cycles, cycles);
    assert_eq!(r.rt.latency.count(), cycles);
    // CiA 402: Shutdown → Switch on → Enable operation takes a few cycles, well under 150
    // (a dropped SYNC delays it by a cycle).
    let at = r.enabled_at.expect("the drive reached Operation enabled");
    assert!(at < 50, "enabled at cycle {at}");
    assert_eq!(r.moves_completed, 0, "holding: no move");

    let dropped = dropped_syncs(seed, rate, cycles, at + 1);
    assert!(
        (8..=30).contains(&dropped.len()),
        "the seed drops {} of {cycles}",
        dropped.len()
    );
    let missed = missed_of(&r, 0);
    let not_counted = not_counted(&dropped, &missed);
    assert!(
        not_counted.is_empty(),
        "SYNCs dropped by the drive at cycles {not_counted:?} were not counted as missed \
         (missed: {missed:?})"
    );
    // A miss beyond the drops is a late TPDO (timing); a cycle with a miss is one of these.
    assert_eq!(r.missed_per_axis, vec![missed.len() as u64]);
    assert_eq!(r.cycles_with_miss, missed.len() as u64);
    let rotor = r.rotor.first().expect("the rotor thread ended cleanly");
    assert!(rotor.syncs + rotor.dropped >= cycles, "{rotor:?}");
}

#[test]
fn three_axes_share_one_sync_and_count_each_axis_misses() {
    let cycles = 200;
    let mut s = spec(cycles, false);
    s.axes = 3;
    // One rotor thread sees every frame for all three nodes: their SYNC counts must be equal.
    s.rotor_threads = RotorThreads::One;
    // Axis 0 drops nothing; axes 1 and 2 drop SYNCs of their own (different seeds), so that
    // some cycles miss one exchange and a few both.
    let (r1, r2) = ((11, 0.15), (12, 0.15));
    s.rotor_faults = vec![
        FaultInjection::default(),
        sync_drops(r1.0, r1.1),
        sync_drops(r2.0, r2.1),
    ];
    let r = run_axis_bench(&s).unwrap();
    assert_eq!(r.rt.cycles, cycles);
    assert_eq!(r.rotor.len(), 3, "one rotor node per axis");
    // One SYNC per period for all: every node received the same SYNCs — the 200 cycles' and
    // those of the three safe stops after the loop (a few dozen) — not one SYNC per axis per
    // period (which would be ≥ 600). A dropped SYNC was received too.
    let syncs: Vec<u64> = r.rotor.iter().map(|n| n.syncs + n.dropped).collect();
    assert!(
        syncs.iter().all(|&n| n == syncs[0]) && (200..400).contains(&syncs[0]),
        "SYNCs seen by the nodes: {syncs:?}"
    );
    assert_eq!(r.missed_per_axis.len(), 3);
    // The first axis's enabling, and a few cycles more for the others (a drop delays one).
    let at = r.enabled_at.expect("enabled");
    let d1 = dropped_syncs(r1.0, r1.1, cycles, at + 5);
    let d2 = dropped_syncs(r2.0, r2.1, cycles, at + 5);
    assert!(!d1.is_empty() && !d2.is_empty() && d1 != d2);
    let per_axis: Vec<BTreeSet<u64>> = (0..3).map(|a| missed_of(&r, a)).collect();
    for (a, d) in [(1, &d1), (2, &d2)] {
        let not_counted = not_counted(d, &per_axis[a]);
        assert!(
            not_counted.is_empty(),
            "axis {a}: dropped SYNCs at {not_counted:?} not counted"
        );
    }
    for (a, (&n, set)) in r.missed_per_axis.iter().zip(&per_axis).enumerate() {
        assert_eq!(n, set.len() as u64, "axis {a}");
    }
    // An incomplete cycle is one in which any axis missed: the union of the axes' sets, at
    // least the union of the injected drops.
    let union: BTreeSet<u64> = per_axis.iter().flatten().copied().collect();
    assert_eq!(r.cycles_with_miss, union.len() as u64);
    let counted = |d: &BTreeSet<u64>, a: usize| -> BTreeSet<u64> {
        d.intersection(&per_axis[a]).copied().collect()
    };
    assert!(union.len() >= counted(&d1, 1).union(&counted(&d2, 2)).count());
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

/// The trapezoid's duration: d/v + v/a when it reaches its speed (the paper's move: 80 rad at
/// 100 rad/s and 500 rad/s², 1 s).
fn move_seconds(c: &Config) -> f64 {
    let t = c.trajectory.expect("a [trajectory]");
    assert!(
        t.speed * t.speed / t.accel <= t.distance,
        "the move reaches its speed"
    );
    t.distance / t.speed + t.speed / t.accel
}

/// Eight axes with the default configuration (drive feedback on: five receive identifiers a
/// node, 40 in all) on the memory bus, every one moving: all are brought up, all enable, and
/// each completes as many moves as the run leaves time for.
#[test]
fn eight_axes_with_the_defaults_move_on_the_memory_bus() {
    let mut s = spec(0, true);
    s.axes = 8;
    s.rotor_threads = RotorThreads::One;
    assert!(s.config.drive.feedback, "feedback is the default");
    // One ordinary thread serves the 8 virtual drives beside the whole test suite: a stall of it
    // for a few periods is a loaded machine, not a fault of the axes under test (the counting of
    // missed exchanges and its fault are held exactly in tests/axis_sim_timing.rs).
    s.config.drive.tpdo_missing_limit = 100;
    let t_move = move_seconds(&s.config);
    assert!((t_move - 1.0).abs() < 1e-12);
    // 2.6 moves' time after enabling: every axis completes 2 of them, the bench's thread
    // starting each next move within 0.3 s of the last one's end (a loaded machine included:
    // 2.6 / 1.3 = 2), and cannot complete 3.
    let period = s.period.as_secs_f64();
    let enable_room = 60;
    s.cycles = enable_room + (2.6 * t_move / period).round() as u64;
    let r = run_axis_bench(&s).unwrap();
    assert_eq!(r.rt.cycles, s.cycles);
    assert_eq!(r.rotor.len(), 8);
    let at = r.enabled_at.expect("the drives reached Operation enabled");
    assert!(at < enable_room, "enabled at cycle {at}");
    assert_eq!(r.fault_count, 0, "faults: {:?}", r.faults);
    let room = (s.cycles - at) as f64 * period;
    let most = (room / t_move).floor() as u64;
    let least = (room / (t_move + 0.3)).floor() as u64;
    assert!(
        (8 * least..=8 * most).contains(&r.moves_completed),
        "{} moves completed by 8 axes in {room:.2} s of {t_move} s moves: {least}…{most} each",
        r.moves_completed
    );
}

#[test]
fn zero_cycles_is_refused() {
    assert!(run_axis_bench(&spec(0, true)).is_err());
}
