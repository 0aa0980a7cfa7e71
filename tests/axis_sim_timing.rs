//! Timing cases made exact on the simulated bus and clock (`fracaxis::bus::sim`): the daemon's
//! cycle and bring-up, composed as the daemon composes them with its own default timeouts,
//! against virtual rotors whose every time is set by the test. Each case states the rule its
//! figures come from (the TPDO window of `drive::pump`, CiA 301's heartbeat consumer, the SDO
//! timeout, the rotor's SYNC watchdog) and holds the run to the nanosecond or the cycle; no
//! assertion reads a wall clock.

#[path = "support/axis_rig.rs"]
mod rig;
#[path = "support/splitmix.rs"]
mod splitmix;

use std::time::Duration;

use fracaxis::axis::{AxisEvent, AxisRequest, CycleRequest, FaultPolicy, MoveEnd, Telemetry};
use fracaxis::axis::{MoveSet, SetMove};
use fracaxis::bus::sim::{self, Direction, Sim};
use fracaxis::canopen::{Cia402State, NodeId};
use fracaxis::compose::ComposeError;
use fracaxis::drive::{BringUpCause, BringUpStep};
use fracaxis::rotor::{FaultInjection, Timing};
use fracaxis::servo::FaultKind;
use rig::{preset, rig, rig_on, AxisSpec, Rig};

const MS: u64 = 1_000_000;

/// Step `n` cycles; every event with its cycle and axis.
fn events(r: &mut Rig, n: usize) -> Vec<(u64, u8, AxisEvent)> {
    let mut v = Vec::new();
    for _ in 0..n {
        r.step();
        for t in r.telemetry.drain() {
            if let Telemetry::Event { axis, k, event } = t {
                v.push((k, axis, event));
            }
        }
    }
    v
}

fn faults_of(ev: &[(u64, u8, AxisEvent)]) -> Vec<(u64, u8, FaultKind)> {
    ev.iter()
        .filter_map(|&(k, a, e)| match e {
            AxisEvent::Fault(f) => Some((k, a, f)),
            _ => None,
        })
        .collect()
}

fn misses_of(ev: &[(u64, u8, AxisEvent)]) -> Vec<(u64, u32)> {
    ev.iter()
        .filter_map(|&(k, _, e)| match e {
            AxisEvent::TpdoMissed { consecutive } => Some((k, consecutive)),
            _ => None,
        })
        .collect()
}

/// A TPDO late by a given number of µs after its SYNC, against the default window
/// (`tpdo_timeout` = Ts/3 = 2 ms at the paper's 6 ms): `drive::pump` closes a window only once
/// the queue is empty at or after its deadline, so a TPDO at exactly the deadline is on time
/// and one a microsecond later is missed. On time: the drive enables and holds 300 cycles with
/// no miss. Missed: every exchange is lost from the first cycle on, the drive never enables, and
/// the third miss in a row (`tpdo_missing_limit`) is the TPDO-missing fault, in cycle 2.
#[test]
fn a_tpdo_late_by_a_given_number_of_microseconds_is_on_time_or_missed_at_the_window() {
    let c = preset("pid.toml");
    let window = c.drive.tpdo_timeout;
    assert_eq!(window, Duration::from_millis(2), "Ts/3 of the preset");
    let late = |d: Duration| FaultInjection {
        tpdo_delay: d,
        ..FaultInjection::default()
    };
    for delay in [window - Duration::from_micros(1), window] {
        let mut r = rig(&c, late(delay), f64::INFINITY);
        let ev = events(&mut r, 300);
        assert!(ev.iter().any(|e| e.2 == AxisEvent::Enabled), "{delay:?}");
        assert_eq!(misses_of(&ev), [], "{delay:?}");
        assert_eq!(faults_of(&ev), [], "{delay:?}");
    }
    let mut r = rig(&c, late(window + Duration::from_micros(1)), f64::INFINITY);
    let ev = events(&mut r, 10);
    let limit = c.drive.tpdo_missing_limit;
    assert_eq!(limit, 3);
    // Misses while enabling are not reported one by one (the axis never ran); the limit is.
    assert_eq!(faults_of(&ev), [(2, 0, FaultKind::TpdoMissing)]);
    assert!(!ev.iter().any(|e| e.2 == AxisEvent::Enabled));
}

/// TPDO1 lost on the wire for N cycles in a row while the axis holds: N = limit − 1 misses are
/// counted 1, 2 and ride through (the servo steps on its prediction), N = limit is the fault in
/// the cycle of the last one. The lost cycles are exactly those the rule names (SYNC count
/// k + 1 is cycle k).
#[test]
fn a_tpdo_missing_for_n_cycles_faults_at_the_limit_and_not_before() {
    let c = preset("pid.toml");
    let limit = u64::from(c.drive.tpdo_missing_limit);
    let tpdo1 = NodeId::new(1).unwrap().tpdo(1).unwrap();
    for n in [limit - 1, limit] {
        let sim = Sim::new();
        let from = 100;
        sim.drop_where(
            Direction::ToHost,
            sim::during_syncs(tpdo1, from + 1..from + 1 + n),
        );
        let mut r = rig_on(
            sim,
            &[AxisSpec::new(&c, FaultInjection::default())],
            FaultPolicy::default(),
        )
        .unwrap();
        let ev = events(&mut r, 200);
        let want: Vec<(u64, u32)> = (0..n).map(|i| (from + i, i as u32 + 1)).collect();
        assert_eq!(
            misses_of(&ev)[..n.min(limit - 1) as usize],
            want[..n.min(limit - 1) as usize]
        );
        if n < limit {
            assert_eq!(misses_of(&ev), want, "N = {n}");
            assert_eq!(faults_of(&ev), [], "N = {n}");
            assert_eq!(r.host_view().1, 0x000F, "still Enable operation");
        } else {
            assert_eq!(
                faults_of(&ev),
                [(from + limit - 1, 0, FaultKind::TpdoMissing)],
                "N = {n}"
            );
        }
    }
}

/// The drive's heartbeat stops; the host's consumer (CiA 301: lost when `now` passes the last
/// heartbeat seen + factor × period = 300 ms) is checked once per cycle, and a heartbeat is seen
/// at the first cycle at or after it was sent. From the frame log: the last heartbeat's time
/// t_h, the cycle grid; the fault comes in the first cycle whose deadline is strictly after
/// (first deadline ≥ t_h) + 300 ms — here 300 ms is 50 whole periods, so the cycle at exactly
/// the consumer's time passes and the next one faults.
#[test]
fn heartbeat_loss_faults_in_the_first_cycle_past_the_consumer_time() {
    let c = preset("pid.toml");
    let sim = Sim::new();
    sim.log_frames(200_000);
    let stop_at = Duration::from_millis(1500);
    let faults = FaultInjection {
        stop_heartbeat_at: Some(stop_at.into()),
        ..FaultInjection::default()
    };
    let mut r = rig_on(
        sim.clone(),
        &[AxisSpec::new(&c, faults)],
        FaultPolicy::default(),
    )
    .unwrap();
    let start = r.now_ns();
    assert!(
        start < 1000 * MS,
        "bring-up took {start} ns of simulated time"
    );
    let mut deadlines = Vec::new();
    let mut fault = None;
    for _ in 0..400 {
        deadlines.push(r.next_deadline_ns());
        r.step();
        for t in r.telemetry.drain() {
            if let Telemetry::Event {
                k,
                event: AxisEvent::Fault(f),
                ..
            } = t
            {
                fault.get_or_insert((k, f));
            }
        }
    }
    let hb = 0x700 + 1;
    let last_hb = sim
        .logged()
        .iter()
        .filter(|l| l.direction == Direction::ToHost && l.frame.id == hb)
        .map(|l| l.at_ns)
        .max()
        .unwrap();
    assert!(last_hb < stop_at.as_nanos() as u64 && last_hb + 100 * MS >= stop_at.as_nanos() as u64);
    let timeout =
        u64::from(c.drive.heartbeat_ms) * u64::from(c.drive.heartbeat_timeout_factor) * MS;
    assert_eq!(timeout, 300 * MS);
    let seen = *deadlines.iter().find(|&&d| d >= last_hb).unwrap();
    let k_fault = deadlines.iter().position(|&d| d > seen + timeout).unwrap() as u64;
    assert!(
        deadlines.contains(&(seen + timeout)),
        "the consumer's time is a cycle's deadline"
    );
    assert_eq!(fault, Some((k_fault, FaultKind::HeartbeatLost)));
}

/// Stalls of the loop against the drive's SYNC watchdog (3 periods, 18 ms; lost when a SYNC is
/// later than that): a cycle that computes 2.5 periods skips 2 deadlines, so the SYNCs are
/// 3 periods apart — exactly the watchdog, which holds; 3.5 periods make a 24 ms gap and the
/// drive faults (EMCY 0x8130) at 18 ms + its 1 µs resolution, answered in the next cycle.
#[test]
fn a_stall_past_the_drives_sync_watchdog_faults_it_and_one_at_it_does_not() {
    let c = preset("pid.toml");
    let sim = Sim::new();
    sim.log_frames(200_000);
    let mut r = rig_on(
        sim.clone(),
        &[AxisSpec::new(&c, FaultInjection::default())],
        FaultPolicy::ThisAxis,
    )
    .unwrap();
    assert!(r.run_until(200, rig::is_enabled).0);
    for _ in 0..10 {
        r.step();
    }
    r.step_late(2);
    let ev = events(&mut r, 5);
    assert_eq!(faults_of(&ev), []);
    assert_eq!(r.rotor_state(0), Cia402State::OperationEnabled);
    let before = r.now_ns();
    let k = r.k;
    r.step_late(3);
    let ev = events(&mut r, 2);
    let emcy = sim
        .logged()
        .iter()
        .find(|l| l.frame.id == 0x081 && l.at_ns > before)
        .map(|l| (l.at_ns, l.frame.data))
        .unwrap();
    assert_eq!(emcy.0, before + 18 * MS + 1_000, "at the watchdog + 1 µs");
    assert_eq!(
        (emcy.1[0], emcy.1[1], emcy.1[3]),
        (0x30, 0x81, 2),
        "0x8130, SYNC loss"
    );
    assert_eq!(
        faults_of(&ev).first().map(|f| (f.0, f.2)),
        Some((k, FaultKind::Emcy { code: 0x8130 }))
    );
}

/// One lost SDO answer at first contact does not end the bring-up: the upload of 0x1000 is
/// asked again after each 200 ms SDO timeout (the abort is the host's), so with the first k
/// answers lost the k + 1-th request, exactly k × 200 ms after the first, is answered and the
/// axis comes up. With every answer lost the bring-up ends after boot_timeout (5 s): 25 tries
/// over exactly 5000 ms, the figures in the error.
#[test]
fn lost_first_answers_are_asked_again_within_the_boot_timeout() {
    let c = preset("pid.toml");
    let sdo_tx = NodeId::new(1).unwrap().sdo_tx();
    let sdo_rx = NodeId::new(1).unwrap().sdo_rx();
    let asks_1000 = |sim: &Sim| -> Vec<u64> {
        sim.logged()
            .iter()
            .filter(|l| {
                l.direction == Direction::ToNodes
                    && l.frame.id == sdo_rx
                    && l.frame.data[..4] == [0x40, 0x00, 0x10, 0x00]
            })
            .map(|l| l.at_ns)
            .collect()
    };
    for k in [1u64, 3] {
        let sim = Sim::new();
        sim.log_frames(100_000);
        sim.drop_where(Direction::ToHost, sim::first(sdo_tx, k));
        let mut r = rig_on(
            sim.clone(),
            &[AxisSpec::new(&c, FaultInjection::default())],
            FaultPolicy::default(),
        )
        .unwrap();
        let asks = asks_1000(&sim);
        assert_eq!(asks.len() as u64, k + 1, "k = {k}");
        for (i, t) in asks.iter().enumerate() {
            assert_eq!(*t, asks[0] + i as u64 * 200 * MS, "k = {k}, try {i}");
        }
        assert!(r.run_until(200, rig::is_enabled).0, "k = {k}");
    }
    let sim = Sim::new();
    sim.log_frames(100_000);
    sim.drop_where(Direction::ToHost, sim::first(sdo_tx, u64::MAX));
    let e = rig_on(
        sim.clone(),
        &[AxisSpec::new(&c, FaultInjection::default())],
        FaultPolicy::default(),
    )
    .err()
    .expect("no answer, no bring-up");
    let ComposeError::BringUp { source, .. } = e else {
        panic!("{e}")
    };
    assert_eq!(source.step, BringUpStep::Identity);
    assert_eq!(source.object, Some((0x1000, 0)));
    match source.cause {
        BringUpCause::Unanswered { tries, waited } => {
            assert_eq!((tries, waited), (25, Duration::from_millis(5000)))
        }
        other => panic!("{other}"),
    }
    assert_eq!(asks_1000(&sim).len(), 25);
}

/// One move set: axis 0 to `t0` (move id 1), axis 1 to `t1` (id 2), begun in the same cycle.
fn move_both(r: &mut Rig, t0: f64, t1: f64) {
    let mut moves = MoveSet {
        moves: [None; fracaxis::axis::MAX_AXES],
        together: false,
    };
    for (i, target) in [t0, t1].into_iter().enumerate() {
        let id = i as u64 + 1;
        moves.moves[i] = Some(SetMove {
            target,
            id,
            record_samples: 0,
        });
    }
    assert!(r.requests.push_cycle(CycleRequest::Moves(moves)));
}

/// Two axes on one bus: a move set begins both moves in one cycle (both MoveStarted in the same
/// cycle); then, while axis 0 still cruises, axis 1's drive faults (EMCY 0x2310 at SYNC 251):
/// axis 1 faults in cycle 250, the one that sent that SYNC (cycle k sends SYNC k + 1), and by the
/// default policy axis 0 is braked and then faulted with the peer fault naming axis 1.
#[test]
fn two_axes_move_in_the_same_cycle_and_a_peer_fault_stops_the_other() {
    let c = preset("pid.toml");
    let sim = Sim::new();
    let fault_sync = 251u64;
    let specs = [
        AxisSpec::new(&c, FaultInjection::default()),
        AxisSpec::new(
            &c,
            FaultInjection {
                fault_at: Some(fracaxis::rotor::Trigger::Sync(fault_sync)),
                ..FaultInjection::default()
            },
        ),
    ];
    let mut r = rig_on(sim, &specs, FaultPolicy::StopAll).unwrap();
    let ev = events(&mut r, 100);
    assert_eq!(
        ev.iter().filter(|e| e.2 == AxisEvent::Enabled).count(),
        2,
        "{ev:?}"
    );
    move_both(&mut r, 300.0, -20.0);
    let ev = events(&mut r, 400);
    let started: Vec<(u64, u8)> = ev
        .iter()
        .filter(|e| matches!(e.2, AxisEvent::MoveStarted { .. }))
        .map(|e| (e.0, e.1))
        .collect();
    assert_eq!(started.len(), 2);
    assert_eq!(started[0].0, started[1].0, "one cycle: {started:?}");
    let k_fault = fault_sync - 1;
    let f = faults_of(&ev);
    assert_eq!(f[0], (k_fault, 1, FaultKind::Emcy { code: 0x2310 }));
    assert_eq!(f[1].1, 0);
    assert_eq!(f[1].2, FaultKind::PeerFault { axis: 1 });
    // Braked from cruise (100 rad/s) on the 500 rad/s² ramp: 0.2 s, 33⅓ periods, before the fault.
    assert!(f[1].0 >= k_fault + 33, "braked first: {f:?}");
    assert!(ev.iter().any(|e| e.1 == 0
        && e.2
            == AxisEvent::MoveEnded {
                id: 1,
                end: MoveEnd::Fault(FaultKind::PeerFault { axis: 1 })
            }));
    assert_eq!(r.host_view_of(0).1, 0x0000);
    assert_eq!(r.host_view_of(1).1 & 0x000F, 0x0000);
}

/// A graceful shutdown (what SIGTERM asks) while the axis cruises: the cycle that takes it
/// starts braking, and the loop ends only when the host ramp (500 rad/s² from the cruise speed
/// of the move) has run: at least v/a seconds of cycles, and no fewer whatever the run.
#[test]
fn shutdown_brakes_for_the_ramp_time_of_the_cruise_speed() {
    let c = preset("pid.toml");
    let tr = c.trajectory.unwrap();
    let mut r = rig(&c, FaultInjection::default(), f64::INFINITY);
    assert!(r.run_until(200, rig::is_enabled).0);
    assert!(r.requests.push(AxisRequest::Move {
        target: 300.0,
        id: 1,
        record_samples: 0,
    }));
    for _ in 0..200 {
        r.step();
    }
    r.telemetry.drain().for_each(drop);
    assert!(r.requests.push_cycle(CycleRequest::Shutdown));
    let mut cycles = 0u64;
    let mut speed = None;
    while r.step() == fracaxis::rt::CycleControl::Continue {
        cycles += 1;
        for t in r.telemetry.drain() {
            if let Telemetry::Event {
                event: AxisEvent::ShutdownBraking { speed: v },
                ..
            } = t
            {
                speed = Some(v);
            }
        }
        assert!(cycles < 5000);
    }
    let v = speed.expect("braked");
    assert!(
        (v - tr.speed).abs() < 0.05 * tr.speed,
        "braking from {v} rad/s"
    );
    let ramp = tr.speed / tr.accel;
    assert!(
        cycles as f64 * c.controller.period >= ramp,
        "{cycles} cycles for a {ramp} s ramp"
    );
    assert_eq!(r.host_view().1, 0x0000);
}

/// The one teardown (`compose::Stopped::shut_down`, as the daemon and the benchmark end): after
/// the loop's shutdown, every drive is taken back and stopped: out of Operation enabled, its consumer of
/// the host heartbeat disarmed (0x1016:1 = 0, so that the host's silence does not fault it), in
/// NMT pre-operational. Then the host is silent for 10 s of simulated time — 33 heartbeat
/// timeouts of the disarmed consumer — and no drive faults.
#[test]
fn shut_down_leaves_every_drive_stopped_and_unwatched() {
    let c = preset("pid.toml");
    let specs = [
        AxisSpec::new(&c, FaultInjection::default()),
        AxisSpec::new(&c, FaultInjection::default()),
    ];
    let mut r = rig_on(Sim::new(), &specs, FaultPolicy::default()).unwrap();
    let ev = events(&mut r, 100);
    assert_eq!(ev.iter().filter(|e| e.2 == AxisEvent::Enabled).count(), 2);
    assert!(
        r.sim.node(0, |n| n.od().consumer_1016()) != 0,
        "armed while running"
    );
    assert!(r.requests.push_cycle(CycleRequest::Shutdown));
    let mut cycles = 0;
    while r.step() == fracaxis::rt::CycleControl::Continue {
        cycles += 1;
        assert!(cycles < 1000);
    }
    let rig::Rig { cycle, sim, .. } = r;
    let period = Duration::from_secs_f64(c.controller.period);
    let stopped = fracaxis::compose::Stopped::stepped(cycle).shut_down(period);
    assert_eq!(stopped.len(), 2);
    for (i, s) in stopped.iter().enumerate() {
        assert!(s.is_ok(), "axis {i}: {s:?}");
    }
    sim.advance(Duration::from_secs(10));
    for i in 0..2 {
        sim.node(i, |n| {
            assert_eq!(
                n.nmt_state(),
                fracaxis::canopen::NmtState::PreOperational,
                "{i}"
            );
            assert_eq!(n.od().consumer_1016(), 0, "{i}");
            assert!(
                !matches!(
                    n.drive_state(),
                    Cia402State::OperationEnabled | Cia402State::Fault
                ),
                "{i}: {:?}",
                n.drive_state()
            );
        });
    }
}

/// A stall of the loop while the axis cruises, against a rotor in real time (it moves on while
/// the host sleeps): with max_speed 150 rad/s and the 100 rad/s cruise, one period allows
/// 0.9 rad and the cruise makes 0.6 rad a period; a cycle late by 2.5 periods skips 2
/// deadlines, and its reading lies 1.8 rad on — over one period's limit, within the 3 periods'
/// 2.7 rad that have passed. No encoder jump is reported, and the cycles run on (the reference
/// advances one period per cycle run: what a drive stepped by SYNCs did).
#[test]
fn a_stall_while_cruising_is_no_encoder_jump() {
    let mut c = preset("pid.toml");
    c.safety.max_speed = 150.0;
    c.safety.following_error_limit = f64::INFINITY;
    let mut spec = AxisSpec::new(&c, FaultInjection::default());
    spec.timing = Timing::RealTime;
    let mut r = rig_on(Sim::new(), &[spec], FaultPolicy::ThisAxis).unwrap();
    assert!(r.run_until(200, rig::is_enabled).0);
    assert!(r.requests.push(AxisRequest::Move {
        target: 80.0,
        id: 1,
        record_samples: 0,
    }));
    // 0.2 s accelerating, then cruising: stall in the cruise.
    let ev = events(&mut r, 60);
    assert_eq!(faults_of(&ev), []);
    r.telemetry.drain().for_each(drop);
    let before = r.cycle.servo(0).position().unwrap();
    r.step();
    let s0 = last_sample(&mut r);
    r.step_late(2);
    let s1 = last_sample(&mut r);
    let after = r.cycle.servo(0).position().unwrap();
    let moved = after - before;
    assert!(
        moved > 1.5 * 0.9 && moved < 2.7,
        "moved {moved} rad over the stall"
    );
    let period = c.controller.period;
    let cruise = c.trajectory.unwrap().speed;
    assert_eq!(s1.k, s0.k + 1);
    let advanced = s1.reference - s0.reference;
    assert!(
        (advanced - period * cruise).abs() < 1e-9,
        "the reference advanced {advanced} rad"
    );
    let ev = events(&mut r, 20);
    assert_eq!(faults_of(&ev), []);
}

/// The last sample of the last cycle's telemetry.
fn last_sample(r: &mut Rig) -> fracaxis::axis::CycleSample {
    r.telemetry
        .drain()
        .filter_map(|t| match t {
            Telemetry::Sample(s) => Some(s),
            _ => None,
        })
        .last()
        .expect("a sample")
}

/// SYNCs the drive drops at a rate (CiA 301 gives no answer to a SYNC not received): each is an
/// exchange the cycle misses in that very cycle, and no other cycle misses. The drops are
/// replayed from the rotor's seed (`splitmix`), the axis enabled and held; 3 drops in a row
/// would be the TPDO-missing fault, so the limit is raised to see every drop counted.
#[test]
fn syncs_dropped_at_a_rate_are_missed_in_exactly_their_cycles() {
    let mut c = preset("pid.toml");
    c.drive.tpdo_missing_limit = 1000;
    let (seed, rate, cycles) = (7, 0.1, 600u64);
    let faults = FaultInjection {
        sync_drop_rate: rate,
        seed,
        ..FaultInjection::default()
    };
    let mut r = rig_on(
        Sim::new(),
        &[AxisSpec::new(&c, faults)],
        FaultPolicy::ThisAxis,
    )
    .unwrap();
    let mut enabled_at = None;
    let mut missed = std::collections::BTreeSet::new();
    for _ in 0..cycles {
        r.step();
        for t in r.telemetry.drain() {
            if let Telemetry::Event { k, event, .. } = t {
                match event {
                    AxisEvent::Enabled => enabled_at = enabled_at.or(Some(k)),
                    AxisEvent::TpdoMissed { .. } => {
                        missed.insert(k);
                    }
                    AxisEvent::Fault(f) => panic!("fault {f:?} at cycle {k}"),
                    _ => {}
                }
            }
        }
    }
    let at = enabled_at.expect("enabled");
    let want = splitmix::dropped_syncs(seed, rate, cycles, at + 1);
    assert!(want.len() > 40, "{} drops", want.len());
    assert_eq!(missed, want, "enabled at cycle {at}");
}

/// Overruns (a cycle that finds deadlines skipped): `[safety].overrun_limit` (5) such cycles in a
/// row fault the axis in the 5th, and 4 in a row followed by a cycle on time do not. Each late
/// cycle skips one deadline (a SYNC gap of 2 periods, inside the drive's 3-period watchdog).
#[test]
fn overruns_fault_at_the_limit_in_a_row_and_not_before() {
    let c = preset("pid.toml");
    let limit = c.safety.overrun_limit;
    assert_eq!(limit, 5);
    let mut r = rig(&c, FaultInjection::default(), f64::INFINITY);
    assert!(r.run_until(200, rig::is_enabled).0);
    r.telemetry.drain().for_each(drop);
    for _ in 0..limit - 1 {
        r.step_late(1);
    }
    let ev = events(&mut r, 3);
    assert_eq!(faults_of(&ev), []);
    let mut late = Vec::new();
    for _ in 0..limit {
        late.push(r.k);
        r.step_late(1);
    }
    let ev: Vec<_> = r
        .telemetry
        .drain()
        .filter_map(|t| match t {
            Telemetry::Event {
                k,
                event: AxisEvent::Fault(f),
                ..
            } => Some((k, f)),
            _ => None,
        })
        .collect();
    assert_eq!(ev, [(late[limit as usize - 1], FaultKind::Overruns)]);
}

/// The frames the rotor answered SYNC `n` (1 = the first) with, from the frame log: those sent
/// toward the host after it and before SYNC n + 1; and the index of SYNC n in the log.
fn answers_to_sync(log: &[sim::Logged], n: u64) -> (usize, Vec<sim::Logged>) {
    let syncs: Vec<usize> = (0..log.len())
        .filter(|&i| log[i].direction == Direction::ToNodes && log[i].frame.id == 0x080)
        .collect();
    let at = syncs[n as usize - 1];
    let end = syncs.get(n as usize).copied().unwrap_or(log.len());
    let answers = log[at + 1..end]
        .iter()
        .filter(|l| l.direction == Direction::ToHost)
        .copied()
        .collect();
    (at, answers)
}

/// Faults injected at a SYNC count (`Trigger::Sync`) come as that SYNC is handled and not a
/// cycle before, with the rotor in lockstep and in real time. The daemon's cycle k sends SYNC
/// k + 1, so a fault at SYNC N is the host's in cycle N − 1. From the frame log:
/// - `fault_at`: the rotor's first answer to SYNC N is its EMCY 0x2310, and the TPDO1 after it
///   already reports Fault; no EMCY before; the axis faults (EMCY 0x2310) in cycle N − 1;
/// - `ignore_target_at`: the TPDO1 answering SYNC N − 1 has statusword bit 12 (target used),
///   the one answering SYNC N has not; the axis faults `TargetIgnored` in cycle
///   N − 1 + tpdo_missing_limit − 1 (that many such TPDO1s in a row);
/// - `stop_heartbeat_at`: the rotor's last heartbeat comes before SYNC N and less than one
///   heartbeat period (100 ms) before its time — none was left out before it — and none after.
#[test]
fn faults_at_a_sync_count_come_with_that_sync_and_not_before() {
    use fracaxis::canopen::cia402::SW_TARGET_USED;
    use fracaxis::rotor::Trigger;
    let c = preset("pid.toml");
    let n = 200u64;
    let tpdo1 = NodeId::new(1).unwrap().tpdo(1).unwrap();
    let limit = u64::from(c.drive.tpdo_missing_limit);
    for timing in [Timing::Lockstep, Timing::RealTime] {
        let run = |faults: FaultInjection| {
            let sim = Sim::new();
            sim.log_frames(100_000);
            let mut spec = AxisSpec::new(&c, faults);
            spec.timing = timing;
            let mut r = rig_on(sim.clone(), &[spec], FaultPolicy::default()).unwrap();
            let ev = events(&mut r, n as usize + 50);
            let enabled = ev.iter().find(|e| e.2 == AxisEvent::Enabled).unwrap().0;
            assert!(enabled + 10 < n, "{timing:?}: enabled in cycle {enabled}");
            (faults_of(&ev), sim.logged())
        };
        // The drive's fault.
        let (f, log) = run(FaultInjection {
            fault_at: Some(Trigger::Sync(n)),
            ..FaultInjection::default()
        });
        let (at, answers) = answers_to_sync(&log, n);
        assert!(
            !log[..at].iter().any(|l| l.frame.id == 0x081),
            "{timing:?}: an EMCY before SYNC {n}"
        );
        assert_eq!(answers[0].frame.id, 0x081, "{timing:?}: {answers:?}");
        assert_eq!(
            u16::from_le_bytes([answers[0].frame.data[0], answers[0].frame.data[1]]),
            0x2310
        );
        let sw = |l: &sim::Logged| u16::from_le_bytes([l.frame.data[0], l.frame.data[1]]);
        let t1 = answers.iter().find(|l| l.frame.id == tpdo1).unwrap();
        assert_eq!(
            Cia402State::from_statusword(sw(t1)),
            Some(Cia402State::Fault),
            "{timing:?}"
        );
        let (_, before) = answers_to_sync(&log, n - 1);
        let t0 = before.iter().find(|l| l.frame.id == tpdo1).unwrap();
        assert_eq!(
            Cia402State::from_statusword(sw(t0)),
            Some(Cia402State::OperationEnabled),
            "{timing:?}"
        );
        assert_eq!(
            f.first(),
            Some(&(n - 1, 0, FaultKind::Emcy { code: 0x2310 })),
            "{timing:?}"
        );
        // The target ignored.
        let (f, log) = run(FaultInjection {
            ignore_target_at: Some(Trigger::Sync(n)),
            ..FaultInjection::default()
        });
        let used = |k: u64| {
            let (_, a) = answers_to_sync(&log, k);
            sw(a.iter().find(|l| l.frame.id == tpdo1).unwrap()) & SW_TARGET_USED != 0
        };
        assert!(used(n - 1) && !used(n), "{timing:?}");
        assert!(
            matches!(
                f.first(),
                Some(&(k, 0, FaultKind::TargetIgnored { .. })) if k == n - 1 + limit - 1
            ),
            "{timing:?}: {f:?}"
        );
        // The heartbeat.
        let (_, log) = run(FaultInjection {
            stop_heartbeat_at: Some(Trigger::Sync(n)),
            ..FaultInjection::default()
        });
        let (at, _) = answers_to_sync(&log, n);
        let hb = 0x701;
        let last = log.iter().rposition(|l| l.frame.id == hb).unwrap();
        assert!(last < at, "{timing:?}: a heartbeat after SYNC {n}");
        assert!(
            log[last].at_ns + 100 * MS > log[at].at_ns,
            "{timing:?}: the last heartbeat {} ns before SYNC {n}",
            log[at].at_ns - log[last].at_ns
        );
    }
}

/// Homing at bring-up (`[drive].homing_method = 35`) against a drive whose homing completes late
/// by a set amount (`FaultInjection::homing`). The host starts it (controlword 0x001F, bit 4
/// rising) and reads the statusword at once, then every 1 ms, until homing attained (bits 12
/// and 10) or `[drive].homing_timeout` (2 s by default) since the start; a read comes before
/// the time is looked at. So a completion at exactly the timeout is seen by the read at the
/// timeout and the axis comes up and enables; one 1 µs later, or never, is the timeout, at
/// exactly start + 2 s (2001 reads, the last at the timeout, none after): the bring-up fails
/// naming the homing step, 0x6041 and the 2000 ms waited.
#[test]
fn homing_that_does_not_complete_times_out_at_exactly_the_homing_timeout() {
    use fracaxis::config::HomingMethod;
    use fracaxis::rotor::HomingCompletion;
    let mut c = preset("pid.toml");
    c.drive.homing_method = Some(HomingMethod::CurrentPosition35);
    let timeout = c.drive.homing_timeout;
    assert_eq!(timeout, Duration::from_secs(2), "the default");
    let sdo_rx = NodeId::new(1).unwrap().sdo_rx();
    let run = |homing: HomingCompletion| {
        let sim = Sim::new();
        sim.log_frames(100_000);
        let faults = FaultInjection {
            homing,
            ..FaultInjection::default()
        };
        let r = rig_on(
            sim.clone(),
            &[AxisSpec::new(&c, faults)],
            FaultPolicy::default(),
        );
        let log = sim.logged();
        let asks = |l: &&sim::Logged| l.direction == Direction::ToNodes && l.frame.id == sdo_rx;
        let i = log
            .iter()
            .position(|l| asks(&l) && l.frame.data[..6] == [0x2B, 0x40, 0x60, 0x00, 0x1F, 0x00])
            .expect("homing operation start");
        let start = log[i].at_ns;
        // The statusword reads after the start, before the bit 4 low that ends the procedure.
        let reads: Vec<u64> = log[i + 1..]
            .iter()
            .filter(asks)
            .take_while(|l| l.frame.data[..4] != [0x2B, 0x40, 0x60, 0x00])
            .filter(|l| l.frame.data[..4] == [0x40, 0x41, 0x60, 0x00])
            .map(|l| l.at_ns)
            .collect();
        (r, start, reads)
    };
    let t = timeout.as_nanos() as u64;
    // On time: the last read, at the timeout, sees it; the axis comes up and enables.
    let (r, start, reads) = run(HomingCompletion::After(timeout));
    let mut r = r.expect("homed at the timeout");
    assert!(reads.contains(&(start + t)), "a read at the timeout");
    assert!(r.run_until(200, rig::is_enabled).0);
    // Late by 1 µs, and never: the timeout, at exactly start + timeout.
    for homing in [
        HomingCompletion::After(timeout + Duration::from_micros(1)),
        HomingCompletion::Never,
    ] {
        let (r, start, reads) = run(homing);
        let e = r.err().expect("no homing, no bring-up");
        let text = e.to_string();
        let ComposeError::BringUp { source, .. } = e else {
            panic!("{text}")
        };
        assert_eq!(source.step, BringUpStep::Homing, "{homing:?}");
        assert_eq!(source.object, Some((0x6041, 0)), "{homing:?}");
        match source.cause {
            BringUpCause::Timeout { awaited, waited } => {
                assert_eq!(waited, timeout, "{homing:?}");
                assert!(awaited.contains("homing attained"), "{awaited}");
            }
            other => panic!("{homing:?}: {other}"),
        }
        assert!(text.contains("within 2000 ms"), "{text}");
        assert_eq!(reads.len() as u64, t / MS + 1, "{homing:?}");
        for (i, at) in reads.iter().enumerate() {
            assert_eq!(*at, start + i as u64 * MS, "{homing:?}: read {i}");
        }
    }
}

/// Two axes, axis 1 with a soft travel limit its move overshoots (the PID's overshoot of a 10 rad
/// move, from the sampled simulation of the same axis: the limit halfway into it). Axis 1 brakes
/// at the crossing and then faults with `SoftLimit`; a soft-limit fault is a fault like any
/// other, so by the default policy axis 0, still cruising to 300 rad, is braked and faulted with
/// the peer fault naming axis 1 — and with `this-axis` it runs on and completes its move.
#[test]
fn a_soft_limit_fault_on_one_axis_stops_the_other_by_default() {
    use fracaxis::sim::{simulate, SimSpec};
    let c = preset("pid.toml");
    let target = 10.0;
    let mut limited = c.clone();
    limited.trajectory.as_mut().unwrap().distance = target;
    let trace = simulate(&SimSpec::as_driven(&limited).unwrap(), true)
        .unwrap()
        .trace;
    let peak = trace.iter().map(|s| s.theta).fold(f64::MIN, f64::max);
    assert!(
        peak > target + 0.05,
        "the PID overshoots {target} rad: {peak}"
    );
    limited.safety.max_position = Some(target + 0.5 * (peak - target));
    limited.safety.min_position = Some(-1.0);
    for policy in [FaultPolicy::StopAll, FaultPolicy::ThisAxis] {
        let specs = [
            AxisSpec::new(&c, FaultInjection::default()),
            AxisSpec::new(&limited, FaultInjection::default()),
        ];
        let mut r = rig_on(Sim::new(), &specs, policy).unwrap();
        let ev = events(&mut r, 100);
        assert_eq!(ev.iter().filter(|e| e.2 == AxisEvent::Enabled).count(), 2);
        move_both(&mut r, 300.0, target);
        let ev = events(&mut r, 600);
        let f = faults_of(&ev);
        let crossing = ev
            .iter()
            .find(|e| e.1 == 1 && matches!(e.2, AxisEvent::TravelStopping { .. }))
            .unwrap_or_else(|| panic!("axis 1 crosses its limit: {ev:?}"));
        assert!(
            matches!(f[0], (k, 1, FaultKind::SoftLimit { .. }) if k >= crossing.0),
            "{policy:?}: {f:?}"
        );
        let end_0 = ev.iter().find_map(|e| match e.2 {
            AxisEvent::MoveEnded { id: 1, end } if e.1 == 0 => Some(end),
            _ => None,
        });
        match policy {
            FaultPolicy::StopAll => {
                assert!(
                    ev.iter()
                        .any(|e| e.1 == 0 && e.2 == AxisEvent::PeerStopping { axis: 1 }),
                    "axis 0 brakes: {ev:?}"
                );
                assert_eq!(f.len(), 2, "{f:?}");
                assert_eq!((f[1].1, f[1].2), (0, FaultKind::PeerFault { axis: 1 }));
                assert!(f[1].0 > f[0].0, "braked first: {f:?}");
                let peer = FaultKind::PeerFault { axis: 1 };
                assert_eq!(end_0, Some(MoveEnd::Fault(peer)));
            }
            FaultPolicy::ThisAxis => {
                assert_eq!(f.len(), 1, "{f:?}");
                assert_eq!(end_0, Some(MoveEnd::Completed), "axis 0 runs on: {ev:?}");
            }
        }
    }
}
