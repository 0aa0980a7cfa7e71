//! `fracaxis::bench::run_axis_bench`: the daemon's cycle under the RT thread on the memory bus
//! against the virtual rotor, on wall time. Checks only what the run must do whatever the
//! machine's timing: the cycle count, the bring-up and enabling, no more moves than a run's
//! length leaves room for, the accounting of the report, and the missed exchanges the virtual
//! drive is told to cause as far as any timing allows — never a time, nor a count that depends
//! on timing. The exact figures (which cycles miss, when the axes enable, how many moves
//! complete) are held on simulated time by tests/axis_sim_bench.rs, with the same axis, seeds
//! and moves.
//!
//! Why the drops cannot be held cycle by cycle here: a TPDO carries no cycle number. When the
//! rotor's thread is kept off the CPU for a period or more, its answer to SYNC m arrives in a
//! later cycle's window and is taken as that cycle's answer — of a dropped SYNC's cycle, say,
//! which then looks answered (a loaded run saw the drop of cycle 31 so taken; the rig makes
//! answers late by whole periods and shows each drop's miss moved on by as many cycles). What
//! holds on any timing: an answer is sent after its SYNC, the bus keeps the order, and the host
//! takes a received answer for one cycle at most; so the cycles in which an axis got no TPDO1
//! ([`AxisBenchReport::unanswered`], counted from the first cycle) are, in every prefix of the
//! run, at least the SYNCs its drive dropped.
//!
//! The independent figures: the cycles asked for; the trapezoid's duration d/v + v/a from the
//! configuration; the SYNCs the virtual drive drops, replayed here from its seed with SplitMix64
//! (the generator `FaultInjection` names, written out again in support/splitmix.rs from its
//! published constants).

use std::collections::BTreeSet;
use std::path::Path;
use std::time::Duration;

use fracaxis::bench::{
    run_axis_bench, AxisBenchReport, AxisBenchSpec, RotorThreads, MAX_FAULTS_KEPT,
};
use fracaxis::config::Config;
use fracaxis::rotor::FaultInjection;
use fracaxis::servo::FaultKind;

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

/// The report's accounting, whatever the timing: every event came through (the telemetry ring
/// holds 2^15 items, more than these runs push), every miss is kept (the runs are short) and
/// none twice, each a cycle in which the host got no TPDO1 from that axis; the per-axis counts
/// and the incomplete cycles are those of the list.
fn check_accounting(r: &AxisBenchReport, axes: usize) {
    assert_eq!(r.telemetry_dropped, 0, "telemetry dropped");
    assert_eq!(
        r.missed_cycles.len() as u64,
        r.missed_exchanges,
        "every miss is kept"
    );
    let all: BTreeSet<(u64, u8)> = r.missed_cycles.iter().copied().collect();
    assert_eq!(all.len(), r.missed_cycles.len(), "a miss counted twice");
    assert_eq!(r.unanswered.len(), axes);
    assert_eq!(r.missed_per_axis.len(), axes);
    for a in 0..axes {
        let missed = missed_of(r, a as u8);
        let unanswered: BTreeSet<u64> = r.unanswered[a].iter().copied().collect();
        assert!(
            missed.is_subset(&unanswered),
            "axis {a}: missed {:?} not among its cycles without TPDO1",
            missed.difference(&unanswered).collect::<Vec<_>>()
        );
        assert_eq!(r.missed_per_axis[a], missed.len() as u64, "axis {a}");
    }
    let cycles: BTreeSet<u64> = all.iter().map(|&(k, _)| k).collect();
    assert_eq!(r.cycles_with_miss, cycles.len() as u64);
}

/// The SYNCs axis `axis`'s drive dropped (`seed`, `rate`), against the report, on any timing:
/// - the drive dropped exactly the SYNCs the seed picks among those it was handed (its draws do
///   not depend on time), at least the run's `cycles`;
/// - in every prefix 0 ..= K of the run, the cycles without TPDO1 are at least the drops (each
///   cycle with a TPDO1 took the answer of a SYNC of its own or an earlier cycle, each answer
///   taken once).
///
/// Which cycles those are is timing's (see the module docs); the rig holds them exact.
fn check_drops(r: &AxisBenchReport, axis: usize, seed: u64, rate: f64, cycles: u64) {
    let rotor = &r.rotor[axis];
    let handed = rotor.syncs + rotor.dropped;
    assert!(handed >= cycles, "axis {axis}: {rotor:?}");
    assert_eq!(
        rotor.dropped,
        dropped_syncs(seed, rate, handed, 0).len() as u64,
        "axis {axis}: the drive's drops are the seed's"
    );
    let dropped = dropped_syncs(seed, rate, cycles, 0);
    let unanswered = &r.unanswered[axis];
    let set: BTreeSet<u64> = unanswered.iter().copied().collect();
    // What timing did to this run (printed, not asserted): drops whose cycle took a late
    // answer, and cycles without TPDO1 whose SYNC was not dropped.
    println!(
        "axis {axis}: {} drops; answered late in their cycle: {:?}; cycles without TPDO1 beyond \
         the drops: {:?}",
        dropped.len(),
        dropped.difference(&set).collect::<Vec<_>>(),
        set.difference(&dropped).collect::<Vec<_>>()
    );
    for k in 0..cycles {
        let u = unanswered.iter().take_while(|&&c| c <= k).count();
        let d = dropped.range(..=k).count();
        assert!(
            u >= d,
            "axis {axis}: {d} SYNCs dropped by cycle {k} and only {u} cycles without TPDO1 \
             (dropped {dropped:?}, without TPDO1 {unanswered:?})"
        );
    }
}

fn sync_drops(seed: u64, rate: f64) -> FaultInjection {
    FaultInjection {
        sync_drop_rate: rate,
        seed,
        ..FaultInjection::default()
    }
}

/// The cycles in which `axis` missed its exchange, from the report's list.
fn missed_of(r: &AxisBenchReport, axis: u8) -> BTreeSet<u64> {
    r.missed_cycles
        .iter()
        .filter(|(_, a)| *a == axis)
        .map(|(k, _)| *k)
        .collect()
}

#[test]
fn runs_the_asked_cycles_and_counts_the_exchanges_the_drive_drops() {
    // The drive drops about one SYNC in ten (19 of the 200 with this seed); each is an
    // exchange without TPDO1.
    let cycles = 200;
    let (seed, rate) = (7, 0.1);
    assert_eq!(dropped_syncs(seed, rate, cycles, 0).len(), 19);
    let mut s = spec(cycles, false);
    s.rotor_faults = vec![sync_drops(seed, rate)];
    let r = run_axis_bench(&s).unwrap();
    assert_eq!(r.rt.cycles, cycles);
    assert_eq!(r.rt.latency.count(), cycles);
    // CiA 402: Shutdown → Switch on → Enable operation (cycle 4 on simulated time, where the
    // drop at cycle 1 delays it by one).
    assert!(
        r.enabled_at.is_some(),
        "the drive reached Operation enabled"
    );
    assert_eq!(r.moves_completed, 0, "holding: no move");
    assert_eq!(r.rotor.len(), 1);
    check_accounting(&r, 1);
    check_drops(&r, 0, seed, rate, cycles);
}

/// The first case with the drive's answers forced late by two periods and 1 ms (each TPDO 9 ms
/// after its SYNC, in the window of the SYNC two cycles on, as a rotor kept off the CPU for a
/// while answers): a dropped SYNC's cycle takes the answer of two cycles before, and the cycle
/// two on goes without (tests/axis_sim_bench.rs holds those cycles exactly). The checks of the
/// first case hold here too. The rule they replace (each miss may hide the first drop after
/// it, no more) reported the drops of cycles 26 and 44 here as not counted, as a loaded run
/// reported cycle 31's.
#[test]
fn answers_two_periods_late_still_leave_at_least_the_drops_unanswered() {
    let cycles = 200;
    let (seed, rate) = (7, 0.1);
    let mut s = spec(cycles, false);
    let mut faults = sync_drops(seed, rate);
    faults.tpdo_delay = 2 * s.period + Duration::from_millis(1);
    s.rotor_faults = vec![faults];
    let r = run_axis_bench(&s).unwrap();
    assert_eq!(r.rt.cycles, cycles);
    assert!(r.enabled_at.is_some(), "enabled on answers two cycles old");
    check_accounting(&r, 1);
    check_drops(&r, 0, seed, rate, cycles);
}

#[test]
fn three_axes_share_one_sync_and_count_each_axis_misses() {
    let cycles = 200;
    let mut s = spec(cycles, false);
    s.axes = 3;
    // One rotor thread sees every frame for all three nodes: their SYNC counts must be equal.
    s.rotor_threads = RotorThreads::One;
    // Axis 0 drops nothing; axes 1 and 2 drop SYNCs of their own (different seeds: 16 and 25 of
    // the 200), so that some cycles miss one exchange and a few both.
    let (r1, r2) = ((11, 0.15), (12, 0.15));
    s.rotor_faults = vec![
        FaultInjection::default(),
        sync_drops(r1.0, r1.1),
        sync_drops(r2.0, r2.1),
    ];
    let r = run_axis_bench(&s).unwrap();
    assert_eq!(r.rt.cycles, cycles);
    assert_eq!(r.rotor.len(), 3, "one rotor node per axis");
    // One thread handed every node the same SYNCs: the 200 cycles' and those of the three safe
    // stops after the loop (a dropped SYNC was handed too). That it is one SYNC a period for
    // all and not one per axis is held exactly on the rig (200 each).
    let syncs: Vec<u64> = r.rotor.iter().map(|n| n.syncs + n.dropped).collect();
    assert!(
        syncs.iter().all(|&n| n == syncs[0]) && syncs[0] >= cycles,
        "SYNCs seen by the nodes: {syncs:?}"
    );
    assert_eq!(r.rotor[0].dropped, 0);
    assert!(r.enabled_at.is_some(), "{:?}", r.enabled_at);
    check_accounting(&r, 3);
    check_drops(&r, 0, 0, 0.0, cycles);
    check_drops(&r, 1, r1.0, r1.1, cycles);
    check_drops(&r, 2, r2.0, r2.1, cycles);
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
    // and not another; each saw at least the 200 cycles' SYNCs.
    for n in &r.rotor {
        assert!(
            n.syncs >= 200 && n.dropped == 0,
            "SYNCs seen: {:?}",
            r.rotor
        );
    }
    assert!(r.enabled_at.is_some(), "{:?}", r.enabled_at);
    check_accounting(&r, 3);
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
/// node, 40 in all) on the memory bus, every one moving: all are brought up and enable, and
/// none completes more moves than its cycles leave room for — a move takes d/v + v/a of the
/// cycle's own time (one period a cycle run), whatever the wall clock. How many complete also
/// depends on how soon the bench's thread asks for the next one, timing's again: the rig holds
/// the exact count (two each, at cycles 254 and 505) in tests/axis_sim_bench.rs.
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
    // Room for 2.6 moves after enabling.
    let period = s.period.as_secs_f64();
    let enable_room = 60;
    s.cycles = enable_room + (2.6 * t_move / period).round() as u64;
    let r = run_axis_bench(&s).unwrap();
    assert_eq!(r.rt.cycles, s.cycles);
    assert_eq!(r.rotor.len(), 8);
    let at = r.enabled_at.expect("the drives reached Operation enabled");
    // The first move is asked for after the cycle that enabled and begins in the next.
    let room = (s.cycles - at - 1) as f64 * period;
    let most = (room / t_move + 1e-9).floor() as u64;
    assert!(
        r.moves_completed <= 8 * most,
        "{} moves completed by 8 axes in {room:.3} s of {t_move} s moves: at most {most} each",
        r.moves_completed
    );
    // With no overrun limit no fault is an overrun, however late the loop woke.
    assert!(
        r.faults.iter().all(|(_, f)| *f != FaultKind::Overruns),
        "faults: {:?}",
        r.faults
    );
    assert_eq!(
        r.faults.len() as u64,
        r.fault_count.min(MAX_FAULTS_KEPT as u64)
    );
    check_accounting(&r, 8);
}

#[test]
fn zero_cycles_is_refused() {
    assert!(run_axis_bench(&spec(0, true)).is_err());
}
