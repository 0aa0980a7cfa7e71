//! What `tests/bench_axis.rs` can hold only on simulated time, made exact on the rig
//! (`fracaxis::bus::sim`): the bench's axis (`config/piidd-h.toml`, drive feedback on, its 4 ms
//! period and 3 ms TPDO window), its SYNC drops (the same seeds and rates) and its moves (the
//! bench's policy: a move as soon as an axis is enabled, the way back as soon as one completes),
//! the rotors in lockstep, one thread, no wall clock.
//!
//! The wall-time bench cannot tell a late answer from a fresh one: a TPDO carries no cycle
//! number, so an answer that comes a period or more after its SYNC (the rotor's thread kept off
//! the CPU) is taken as the answer of a later cycle — of a dropped SYNC's cycle, say, which then
//! looks answered. There it checks only what holds on any timing (an answer comes after its SYNC
//! and stands for one cycle at most). Here no answer is late unless the test makes it so, and:
//! - every cycle's exchange, from the first (enabling included), brings no TPDO1 exactly when its
//!   SYNC was dropped (the drops replayed from the seed with SplitMix64, `support/splitmix.rs`);
//! - answers made late by L whole periods and a part of the window move each drop's unanswered
//!   cycle L cycles on, and leave the first L cycles unanswered: the late reply stands in for the
//!   dropped one's, as the bench's loaded runs showed (a drop at cycle 31 not counted);
//! - eight axes each complete exactly the moves the run leaves room for, at the cycles the
//!   trapezoid's duration d/v + v/a gives.
//!
//! Each case returns its figures and a hash of its frame log; `SIM_RUNS` (default 2) runs each
//! that many times and every run must equal the first (BENCHMARKS.md §9a records 200, alone and
//! beside `stress --cpu 2`:
//! `SIM_RUNS=200 cargo test --release --test axis_sim_bench -- --nocapture --test-threads 1`).

#[path = "support/axis_rig.rs"]
mod rig;
#[path = "support/sim_runs.rs"]
mod sim_runs;
#[path = "support/splitmix.rs"]
mod splitmix;

use std::collections::BTreeSet;
use std::time::Duration;

use fracaxis::axis::{AxisEvent, AxisRequest, FaultPolicy, MoveEnd, Telemetry};
use fracaxis::bus::sim::Sim;
use fracaxis::config::Config;
use fracaxis::drive::Feedback;
use fracaxis::rotor::FaultInjection;
use fracaxis::servo::FaultKind;
use rig::{preset, rig_on, AxisSpec, Requests};
use sim_runs::{fingerprint, repeat};
use splitmix::dropped_syncs;

/// The bench's period and TPDO window (`tests/bench_axis.rs`'s `spec`).
const PERIOD: Duration = Duration::from_millis(4);
const WINDOW: Duration = Duration::from_millis(3);

/// The bench's axis: `config/piidd-h.toml` at the bench's period and window.
fn bench_config() -> Config {
    let mut c = preset("piidd-h.toml");
    c.controller.period = PERIOD.as_secs_f64();
    c.drive.tpdo_timeout = WINDOW;
    assert!(c.drive.feedback, "drive feedback is the default: TPDO2 too");
    c
}

fn sync_drops(seed: u64, rate: f64) -> FaultInjection {
    FaultInjection {
        sync_drop_rate: rate,
        seed,
        ..FaultInjection::default()
    }
}

/// What a run did, per axis (node i + 1 is axis i).
#[derive(Debug, Clone, PartialEq)]
struct Figures {
    /// Cycles whose exchange brought the axis no TPDO1 (what the host's drive core found, from
    /// the first cycle, whatever the axis was doing).
    unanswered: Vec<BTreeSet<u64>>,
    /// Cycles with a `TpdoMissed` event (the missed exchanges the bench counts).
    missed: Vec<BTreeSet<u64>>,
    /// Cycles in which any axis missed.
    cycles_with_miss: usize,
    /// The cycle of each axis' `Enabled`.
    enabled: Vec<Option<u64>>,
    /// The cycles in which each axis completed a move.
    completed: Vec<Vec<u64>>,
    faults: Vec<(u64, u8, FaultKind)>,
    /// Each rotor's SYNCs: handled, and dropped by its fault injection.
    rotor_syncs: Vec<(u64, u64)>,
    /// SYNCs the host sent.
    syncs: u64,
    frames: usize,
    fingerprint: u64,
}

/// Bring up one axis per entry of `faults` (the bench's axis, rotors in lockstep, the bench's
/// fault policy: stop all) and run `cycles` cycles as the bench does, moving when `moves`.
fn bench_run(faults: &[FaultInjection], cycles: u64, moves: bool) -> Figures {
    let c = bench_config();
    let sim = Sim::new();
    sim.log_frames(400_000);
    let specs: Vec<AxisSpec> = faults
        .iter()
        .map(|f| AxisSpec::new(&c, f.clone()))
        .collect();
    let mut r = rig_on(sim.clone(), &specs, FaultPolicy::default()).expect("bring-up");
    let n = faults.len();
    let distance = c.trajectory.unwrap().distance;
    let mut f = Figures {
        unanswered: vec![BTreeSet::new(); n],
        missed: vec![BTreeSet::new(); n],
        cycles_with_miss: 0,
        enabled: vec![None; n],
        completed: vec![Vec::new(); n],
        faults: Vec::new(),
        rotor_syncs: Vec::new(),
        syncs: 0,
        frames: 0,
        fingerprint: 0,
    };
    let mut targets = vec![distance; n];
    let mut next_id = 1;
    let mut any_missed = BTreeSet::new();
    for _ in 0..cycles {
        let k = r.k;
        r.step();
        for i in 0..n {
            if !matches!(r.cycle.drive(i).feedback(), Some(Feedback::Fresh(_))) {
                f.unanswered[i].insert(k);
            }
        }
        for t in r.telemetry.drain() {
            let Telemetry::Event { axis, k, event } = t else {
                continue;
            };
            let a = usize::from(axis);
            match event {
                AxisEvent::TpdoMissed { .. } => {
                    f.missed[a].insert(k);
                    any_missed.insert(k);
                }
                AxisEvent::Fault(x) => f.faults.push((k, axis, x)),
                AxisEvent::Enabled => {
                    f.enabled[a].get_or_insert(k);
                    if moves {
                        push_move(&mut r.requests, axis, distance, &mut next_id);
                    }
                }
                AxisEvent::MoveEnded {
                    end: MoveEnd::Completed,
                    ..
                } => {
                    f.completed[a].push(k);
                    targets[a] = if targets[a] == 0.0 { distance } else { 0.0 };
                    push_move(&mut r.requests, axis, targets[a], &mut next_id);
                }
                _ => {}
            }
        }
    }
    f.cycles_with_miss = any_missed.len();
    f.rotor_syncs = (0..n)
        .map(|i| {
            sim.node(i, |node| {
                let s = node.stats();
                (s.syncs, s.dropped)
            })
        })
        .collect();
    f.syncs = sim.syncs();
    let log = sim.logged();
    f.frames = log.len();
    f.fingerprint = fingerprint(&log);
    f
}

fn push_move(requests: &mut Requests, axis: u8, target: f64, next_id: &mut u64) {
    assert!(requests.push_to(
        axis,
        AxisRequest::Move {
            target,
            id: *next_id,
            record_samples: 0,
        },
    ));
    *next_id += 1;
}

/// `tests/bench_axis.rs`'s first case on simulated time: the drive drops the SYNCs seed 7 picks
/// at 10 % (19 of the 200 cycles). Every cycle's exchange, from the first, is unanswered exactly
/// when its SYNC was dropped; the missed exchanges counted are the drops after enabling, each in
/// its own cycle; the rotor handled every other SYNC of the 200.
#[test]
fn every_dropped_sync_of_the_bench_is_unanswered_in_its_own_cycle_and_no_other() {
    let (seed, rate, cycles) = (7, 0.1, 200);
    let f = repeat("one axis, SYNCs dropped", || {
        bench_run(&[sync_drops(seed, rate)], cycles, false)
    });
    let all = dropped_syncs(seed, rate, cycles, 0);
    assert_eq!(all.len(), 19, "the seed drops 19 of 200");
    assert!(all.contains(&31), "the SYNC of cycle 31 is one of them");
    assert_eq!(f.unanswered[0], all);
    // Enabling takes cycles 0, 1, 2 and is seen in 3 (`eight_axes_…`); the drop at cycle 1
    // holds back the Shutdown of cycle 0 until the next SYNC handled: one cycle later.
    let at = f.enabled[0].expect("enabled");
    assert_eq!(at, 3 + all.range(..at).count() as u64);
    assert_eq!(at, 4);
    assert_eq!(f.missed[0], dropped_syncs(seed, rate, cycles, at + 1));
    assert_eq!(f.cycles_with_miss, f.missed[0].len());
    assert_eq!(f.faults, []);
    assert_eq!(f.syncs, cycles);
    assert_eq!(f.rotor_syncs, [(cycles - 19, 19)]);
}

/// The drive's answers made late by `periods` whole periods and 1 ms (the TPDO1 and TPDO2 of
/// SYNC k come 1 ms after SYNC k + L, inside that cycle's 3 ms window): cycle k takes the answer
/// of SYNC k − L, so the first L cycles go unanswered, and a SYNC dropped at d leaves cycle
/// d + L unanswered instead of d. The bench on a loaded machine sees this for a while when its
/// rotor's thread is kept off the CPU: a dropped SYNC's cycle taken as answered. What holds
/// even so, and is all the bench can check: in every prefix of the run the unanswered cycles
/// are at least the drops (an answer comes after its SYNC and stands for one cycle at most).
#[test]
fn a_late_answer_stands_in_for_the_one_a_dropped_sync_did_not_get() {
    let (seed, rate, cycles) = (7, 0.1, 200);
    let all = dropped_syncs(seed, rate, cycles, 0);
    for periods in [1u32, 2] {
        let delay = PERIOD * periods + Duration::from_millis(1);
        let f = repeat(&format!("answers late by {delay:?}"), || {
            let mut faults = sync_drops(seed, rate);
            faults.tpdo_delay = delay;
            bench_run(&[faults], cycles, false)
        });
        let l = u64::from(periods);
        let want: BTreeSet<u64> = (0..l)
            .chain(all.iter().map(|d| d + l))
            .filter(|&k| k < cycles)
            .collect();
        assert_eq!(f.unanswered[0], want, "late by {delay:?}");
        assert!(f.enabled[0].is_some(), "enabled on answers a cycle old");
        // A drop is unanswered in its own cycle only when that is the shifted cycle of an
        // earlier drop (d − L dropped too) or one of the first L: most go uncounted there.
        let own: BTreeSet<u64> = all.intersection(&f.unanswered[0]).copied().collect();
        let explained: BTreeSet<u64> = all
            .iter()
            .copied()
            .filter(|&d| d < l || all.contains(&(d - l)))
            .collect();
        assert_eq!(own, explained, "late by {delay:?}");
        assert!(own.len() < all.len() / 2, "{own:?}");
        // …and still every prefix has at least as many unanswered cycles as drops.
        for k in 0..cycles {
            let u = f.unanswered[0].range(..=k).count();
            let d = all.range(..=k).count();
            assert!(u >= d, "cycle {k}: {u} unanswered, {d} dropped");
        }
    }
}

/// `tests/bench_axis.rs`'s second case on simulated time: three axes on one SYNC, axis 0
/// dropping nothing, axes 1 and 2 dropping the SYNCs seeds 11 and 12 pick at 15 % (16 and 25 of
/// 200, none three in a row: no TPDO-missing fault). Each axis is unanswered exactly in its own
/// drops' cycles; the cycles with a miss are the union of the axes' misses; every rotor was
/// handed the same 200 SYNCs (one SYNC a period for all, not one per axis).
#[test]
fn three_axes_on_one_sync_each_miss_exactly_their_own_drops() {
    let cycles = 200;
    let drops = [(11, 0.15), (12, 0.15)];
    let f = repeat("three axes, two dropping", || {
        bench_run(
            &[
                FaultInjection::default(),
                sync_drops(drops[0].0, drops[0].1),
                sync_drops(drops[1].0, drops[1].1),
            ],
            cycles,
            false,
        )
    });
    let all: Vec<BTreeSet<u64>> = std::iter::once(BTreeSet::new())
        .chain(drops.iter().map(|&(s, r)| dropped_syncs(s, r, cycles, 0)))
        .collect();
    assert_eq!((all[1].len(), all[2].len()), (16, 25));
    assert_eq!(f.unanswered, all);
    // The first drops (cycle 6) come after enabling: all three in cycle 3.
    assert_eq!(f.enabled, [Some(3); 3]);
    let mut union = BTreeSet::new();
    for (a, drops) in all.iter().enumerate() {
        let want: BTreeSet<u64> = drops.range(3 + 1..).copied().collect();
        assert_eq!(f.missed[a], want, "axis {a}");
        union.extend(want);
    }
    assert_eq!(f.cycles_with_miss, union.len());
    assert_eq!(f.faults, []);
    assert_eq!(f.syncs, cycles);
    let handed: Vec<u64> = f.rotor_syncs.iter().map(|(s, d)| s + d).collect();
    assert_eq!(handed, [cycles; 3]);
    assert_eq!(f.rotor_syncs[1].1, 16);
    assert_eq!(f.rotor_syncs[2].1, 25);
}

/// The trapezoid's duration: d/v + v/a when it reaches its speed (the paper's move: 80 rad at
/// 100 rad/s and 500 rad/s², 1 s).
fn move_seconds(c: &Config) -> f64 {
    let t = c.trajectory.expect("a [trajectory]");
    assert!(
        t.speed * t.speed / t.accel <= t.distance,
        "reaches its speed"
    );
    t.distance / t.speed + t.speed / t.accel
}

/// `tests/bench_axis.rs`'s eight axes on simulated time: the defaults (drive feedback on, 40
/// receive identifiers), every axis moving back and forth from the cycle it is enabled, for
/// 60 + 2.6 moves' cycles. All enable in cycle 3 (Shutdown, Switch on and Enable operation
/// commanded in cycles 0, 1, 2, each applied at the next SYNC and reported by its TPDO1); a
/// move asked after cycle k begins in cycle k + 1 and its reference reaches the target
/// d/v + v/a = 1 s = 250 periods later, the cycle the axis holds and the move completes: the
/// first at 4 + 250 = 254, the way back, begun in 255, at 505; a third would end at 756, past
/// the run. Exactly two each, none missed, no fault, one SYNC a cycle for all.
#[test]
fn eight_axes_each_complete_the_moves_their_cycles_leave_room_for() {
    let c = bench_config();
    let t_move = move_seconds(&c);
    assert!((t_move - 1.0).abs() < 1e-12);
    let per_move = (t_move / PERIOD.as_secs_f64()).round() as u64;
    assert_eq!(per_move, 250);
    let cycles = 60 + (2.6 * per_move as f64).round() as u64;
    let f = repeat("eight axes moving", || {
        bench_run(&vec![FaultInjection::default(); 8], cycles, true)
    });
    assert_eq!(f.enabled, [Some(3); 8]);
    let first = 3 + 1 + per_move;
    let second = first + 1 + per_move;
    assert!(second + 1 + per_move >= cycles, "no room for a third");
    assert_eq!(f.completed, vec![vec![first, second]; 8]);
    assert_eq!(f.faults, []);
    assert_eq!(f.unanswered, vec![BTreeSet::new(); 8]);
    assert_eq!(f.syncs, cycles);
    assert_eq!(f.rotor_syncs, [(cycles, 0); 8]);
}
