//! The daemon's fault classes on simulated time: the cases sim/tests/can_daemon.rs ran in the VM
//! that need neither the kernel nor a process boundary, each checking the same facts — the fault
//! reason `ctl status` gives, the move record's outcome and contents, the fault reaction on the
//! wire, the recovery by fault reset — with the cycle and SYNC counts exact where the VM could
//! only bound them. The daemon's services (its axis handle and move recorder) run in process
//! behind the rig (tests/support/axis_daemon.rs); the wire is the simulation's frame log.
//!
//! The rules the figures come from: the daemon's cycle k sends SYNC k + 1 at its deadline (the
//! simulation wakes exactly on it), a rotor fault injected at SYNC N is answered to that SYNC,
//! so the host sees it in cycle N − 1; a cycle that detects a fault sends its RPDO1 as Disable
//! voltage with torque 0 (no active RPDO1 after the condition is known: the VM allowed two).
//!
//! Each case returns its figures and a fingerprint of its frame log; `SIM_RUNS` (default 2) runs
//! each case that many times and all runs must agree (BENCHMARKS.md records 200 in a row, alone
//! and beside `stress --cpu 2`:
//! `SIM_RUNS=200 cargo test --release --test axis_sim_faults -- --nocapture`).

#[path = "support/axis_daemon.rs"]
mod daemon;
#[path = "support/axis_rig.rs"]
mod rig;
#[path = "support/sim_runs.rs"]
mod sim_runs;

use daemon::{assert_fault, reaction_after, sent, sync_index, syncs_before, Daemon};
use fracaxis::axis::service::{AxisCommand, AxisError};
use fracaxis::axis::{AxisEvent, Telemetry};
use fracaxis::bus::sim::{Direction, Logged, Sim};
use fracaxis::canopen::cia402::SW_TARGET_USED;
use fracaxis::canopen::Cia402State;
use fracaxis::limits::TorqueLimitSource;
use fracaxis::rotor::{FaultInjection, Trigger};
use fracaxis::servo::FaultKind;
use rig::preset;
use sim_runs::{fingerprint, repeat};

const MS: u64 = 1_000_000;
/// The SYNC at which the rotor's injections fire: cycle 299, well into the long move begun as
/// soon as the axis holds (it enables within 100 cycles).
const N: u64 = 300;
/// Counts per revolution of the presets.
const CPR: f64 = 1_048_576.0;
/// Ts of the presets, s.
const TS: f64 = 0.006;
const TPDO1: u16 = 0x181;
const EMCY: u16 = 0x081;

fn u16_at(l: &Logged, i: usize) -> u16 {
    u16::from_le_bytes([l.frame.data[i], l.frame.data[i + 1]])
}

fn i32_at(l: &Logged, i: usize) -> i32 {
    i32::from_le_bytes(l.frame.data[i..i + 4].try_into().unwrap())
}

/// The frames node 1 sent toward the host with identifier `id`.
fn from_node(log: &[Logged], id: u16) -> impl Iterator<Item = (usize, &Logged)> {
    log.iter()
        .enumerate()
        .filter(move |(_, l)| l.direction == Direction::ToHost && l.frame.id == id)
}

/// Every row of a record carries the drive's velocity and torque actual (`[drive].feedback`, on
/// in the presets: on simulated time no TPDO2 misses) and the move's prediction.
fn assert_full_rows(d: &Daemon, rec: &serde_json::Value) {
    for col in ["velocity_actual", "torque_actual", "theta_pred", "M_pred"] {
        let v = d.column(rec, col);
        assert!(
            !v.is_empty() && v.iter().all(|x| x.is_finite()),
            "{col}: {v:?}"
        );
    }
}

/// The first fault event: its cycle and kind.
fn first_fault(d: &Daemon) -> (u64, FaultKind) {
    d.seen
        .iter()
        .find_map(|t| match *t {
            Telemetry::Event {
                k,
                event: AxisEvent::Fault(f),
                ..
            } => Some((k, f)),
            _ => None,
        })
        .expect("a fault")
}

/// The cycle of the first `MoveStarted`.
fn move_started(d: &Daemon) -> u64 {
    d.seen
        .iter()
        .find_map(|t| match *t {
            Telemetry::Event {
                k,
                event: AxisEvent::MoveStarted { .. },
                ..
            } => Some(k),
            _ => None,
        })
        .expect("a move started")
}

/// The reaction to a fault detected in cycle `k`: no active RPDO1 after its SYNC (k + 1), and
/// the first disabling one in that same cycle, before SYNC k + 2.
fn assert_disabled_in_cycle(log: &[Logged], k: u64, what: &str) {
    let (active, i) = reaction_after(log, sync_index(log, k + 1));
    assert_eq!(active, 0, "{what}: active RPDO1s after the fault's SYNC");
    assert_eq!(syncs_before(log, i), k + 1, "{what}: disabled in cycle {k}");
}

/// Holding, then a long move (6000 rad: a minute at the presets' 100 rad/s, past SYNC `N`).
fn holding_then_long_move(d: &mut Daemon) {
    d.until_state("holding", 200);
    d.move_to(6000.0);
    d.until_state("moving", 2);
}

/// [`holding_then_long_move`], then the fault within 1000 cycles: the status names `reason`;
/// the first fault's cycle and kind.
fn fault_in_a_long_move(d: &mut Daemon, reason: &str) -> (u64, FaultKind) {
    holding_then_long_move(d);
    let st = d.until_state("fault", 1000);
    assert_fault(&st, reason);
    first_fault(d)
}

/// Was can_daemon's `drive_heartbeat_lost`. The rotor's heartbeat stops at SYNC N: its last one
/// comes before SYNC N and less than one heartbeat period (100 ms) before it; the host's consumer
/// (100 ms × 3) is checked once per cycle, a heartbeat seen at the first cycle at or after it was
/// sent, so the fault is the first cycle whose deadline (its SYNC's time) is past that + 300 ms.
/// The status names it, the move's record ends in it with every cycle of the move before the
/// fault's, and the loop lives on.
#[test]
fn drive_heartbeat_lost_faults_at_the_consumer_time_and_is_recorded() {
    repeat("heartbeat lost", || {
        let c = preset("pid.toml");
        let faults = FaultInjection {
            stop_heartbeat_at: Some(Trigger::Sync(N)),
            ..FaultInjection::default()
        };
        let mut d = Daemon::on(Sim::new(), &c, faults, "heartbeat");
        let (k, f) = fault_in_a_long_move(&mut d, "drive heartbeat lost");
        assert_eq!(f, FaultKind::HeartbeatLost);
        let log = d.frames();
        let (last_hb, hb) = from_node(&log, 0x701).last().unwrap();
        let sync_n = sync_index(&log, N);
        assert!(last_hb < sync_n && hb.at_ns + 100 * MS > log[sync_n].at_ns);
        let syncs: Vec<u64> = sent(&log, 0x080).map(|(_, l)| l.at_ns).collect();
        let timeout = u64::from(c.drive.heartbeat_ms * c.drive.heartbeat_timeout_factor) * MS;
        let seen = *syncs.iter().find(|&&t| t >= hb.at_ns).unwrap();
        let want = syncs.iter().position(|&t| t > seen + timeout).unwrap() as u64;
        assert_eq!(k, want, "the first cycle past the consumer's time");
        assert_disabled_in_cycle(&log, k, "heartbeat lost");
        let rec = d.record("fault: drive heartbeat lost");
        // Every cycle of the move from its start, up to the fault's: a fault the host finds in
        // the drive's answers ends the move before that cycle's sample (axis::cycle).
        let cycles = k - move_started(&d);
        assert_eq!(rec["samples"].as_u64(), Some(cycles), "{rec}");
        assert_eq!(rec["missing"].as_u64(), Some(0), "{rec}");
        // The loop lives: it goes on cycling, the axis faulted.
        for _ in 0..50 {
            assert_eq!(d.step(), fracaxis::rt::CycleControl::Continue);
        }
        assert_eq!(d.status().state.word(), "fault");
        (k, cycles, hb.at_ns, fingerprint(&log))
    });
}

/// Was can_daemon's `tpdo_missing_then_fault_reset` (there the rotor process was frozen by
/// SIGSTOP for 2.5 s). Here node 1 is cut off the bus for 2.5 s from SYNC N on, both ways: the
/// TPDO1 answering SYNC N is the first missing, so the third cycle without one
/// (`tpdo_missing_limit`), cycle N + 1, is the TPDO-missing fault, reported and recorded, the
/// drive disabled in that cycle. Cut off, the rotor loses SYNC and the host's heartbeat: EMCY
/// 0x8130, Fault and Pre-operational, as a drive does. So the fault reset must restart it (NMT
/// start to node 1) and then clear its Fault (controlword bit 7) before the axis holds again.
#[test]
fn tpdo_missing_then_fault_reset_restarts_and_resets_the_drive() {
    tpdo_missing_then_fault_reset(ResetAt::HeartbeatBack);
}

/// The same cut, the fault reset sent in the first cycle after the cut ends, before the rotor's
/// next heartbeat: the host's consumer timed out while it was cut off, so it knows no NMT state
/// of the drive, and the reset must send NMT start all the same (it leaves an Operational node
/// as it is) — waiting for a heartbeat that says Pre-operational would let the missing TPDOs
/// fault the reset first. One reset brings the axis back to holding.
#[test]
fn a_fault_reset_before_the_drives_heartbeat_is_back_restarts_it_too() {
    tpdo_missing_then_fault_reset(ResetAt::CutEnd);
}

/// When [`tpdo_missing_then_fault_reset`] sends its fault reset.
#[derive(Clone, Copy, PartialEq)]
enum ResetAt {
    /// Once the rotor's first heartbeat after the cut is on the wire.
    HeartbeatBack,
    /// In the first cycle after the cut, before that heartbeat.
    CutEnd,
}

fn tpdo_missing_then_fault_reset(reset_at: ResetAt) {
    repeat("TPDO missing", || {
        let c = preset("pid.toml");
        let sim = Sim::new();
        let cut = N..N + 417;
        for dir in [Direction::ToHost, Direction::ToNodes] {
            let cut = cut.clone();
            sim.drop_where(dir, move |_, w| cut.contains(&w.syncs));
        }
        let mut d = Daemon::on(sim, &c, FaultInjection::default(), "tpdo-missing");
        let (k, f) = fault_in_a_long_move(&mut d, "TPDO missing");
        let limit = u64::from(c.drive.tpdo_missing_limit);
        assert_eq!((k, f), (N - 1 + limit - 1, FaultKind::TpdoMissing));
        d.record("fault: TPDO missing");
        let back = |d: &Daemon| {
            let log = d.frames();
            let end = sync_index(&log, cut.end);
            let b = from_node(&log, 0x701).any(|(i, l)| i > end && !l.dropped);
            b
        };
        match reset_at {
            // The rotor's first heartbeat after the cut says Pre-operational.
            ResetAt::HeartbeatBack => {
                while d.rig.sim.syncs() < cut.end + 5 {
                    d.step();
                }
                while !back(&d) {
                    d.step();
                }
            }
            ResetAt::CutEnd => {
                while d.rig.sim.syncs() <= cut.end {
                    d.step();
                }
                assert!(!back(&d), "the reset goes out before the rotor's heartbeat");
            }
        }
        let st = d.fault_reset_to_holding(500);
        assert_eq!(st.state.word(), "holding");
        assert_eq!(d.rig.rotor_state(0), Cia402State::OperationEnabled);
        let log = d.frames();
        assert_disabled_in_cycle(&log, k, "TPDO missing");
        let (emcy, _) = from_node(&log, EMCY)
            .find(|(_, l)| u16_at(l, 0) == 0x8130)
            .expect("the rotor's EMCY 0x8130");
        assert!(log[emcy].dropped, "sent while cut off");
        let (start, _) = sent(&log, 0x000)
            .find(|(i, l)| *i > emcy && l.frame.data[..2] == [0x01, 0x01])
            .expect("NMT start to node 1 after the rotor's EMCY");
        assert!(log[start].at_ns > log[sync_index(&log, cut.end)].at_ns);
        let (edge, _) = sent(&log, 0x201)
            .find(|(i, l)| *i > start && u16_at(l, 0) & 0x0080 != 0)
            .expect("a fault-reset edge after the NMT start");
        (k, start, edge, fingerprint(&log))
    });
}

/// Was can_daemon's `emcy_then_fault_reset`. The rotor faults at SYNC N (EMCY 0x2310): its EMCY
/// is its first answer to that SYNC, the host faults in cycle N − 1 naming the code, the drive is
/// disabled in that cycle and the record ends in the fault; a fault reset brings the axis back
/// to holding, the rotor acknowledging with EMCY 0x0000.
#[test]
fn emcy_then_fault_reset() {
    repeat("EMCY", || {
        let c = preset("piidd-h.toml");
        let faults = FaultInjection {
            fault_at: Some(Trigger::Sync(N)),
            ..FaultInjection::default()
        };
        let mut d = Daemon::on(Sim::new(), &c, faults, "emcy");
        let (k, f) = fault_in_a_long_move(&mut d, "EMCY 0x2310");
        assert_eq!((k, f), (N - 1, FaultKind::Emcy { code: 0x2310 }));
        d.record("fault: EMCY from the drive");
        d.fault_reset_to_holding(500);
        let log = d.frames();
        let (e, _) = from_node(&log, EMCY)
            .find(|(_, l)| u16_at(l, 0) == 0x2310)
            .expect("EMCY 0x2310");
        assert_eq!(syncs_before(&log, e), N, "answering SYNC {N}");
        assert_disabled_in_cycle(&log, k, "EMCY");
        let reset = from_node(&log, EMCY).find(|(i, l)| *i > e && u16_at(l, 0) == 0x0000);
        assert!(reset.is_some(), "the rotor's EMCY 0x0000 after the reset");
        (k, e, fingerprint(&log))
    });
}

/// Was can_daemon's `statusword_fault_without_emcy` (there a raw socket forged TPDO1s, racing
/// the rotor). Here the wire rewrites the rotor's TPDO1 answering SYNC N to statusword Fault
/// (0x0008) at the position it reported: no EMCY anywhere, the host faults "drive reports Fault"
/// in cycle N − 1, disables the drive in that cycle, records it; a fault reset brings it back.
#[test]
fn statusword_fault_without_emcy() {
    repeat("statusword fault", || {
        let c = preset("pid.toml");
        let sim = Sim::new();
        sim.rewrite_where(Direction::ToHost, |f, w| {
            if f.id == TPDO1 && w.syncs == N {
                f.data[..2].copy_from_slice(&0x0008u16.to_le_bytes());
            }
        });
        let mut d = Daemon::on(sim, &c, FaultInjection::default(), "statusword");
        let (k, f) = fault_in_a_long_move(&mut d, "drive reports Fault");
        assert_eq!((k, f), (N - 1, FaultKind::DriveFault));
        d.record("fault: drive reports Fault");
        d.fault_reset_to_holding(500);
        let log = d.frames();
        let forged: Vec<usize> = from_node(&log, TPDO1)
            .filter(|(_, l)| u16_at(l, 0) & 0x004F == 0x0008)
            .map(|(i, _)| i)
            .collect();
        assert_eq!(forged.len(), 1, "one forged TPDO1");
        assert_eq!(syncs_before(&log, forged[0]), N);
        assert!(
            from_node(&log, EMCY).next().is_none(),
            "an EMCY was sent: the fault is not the statusword's alone"
        );
        assert_disabled_in_cycle(&log, k, "statusword fault");
        (k, fingerprint(&log))
    });
}

/// Was can_daemon's `following_error_over_the_limit_then_fault_reset`. With a 0.1 rad limit the
/// PID's lag on the trapezoid's 500 rad/s² ramp (up to 1.9 rad) faults the move while it moves
/// (the VM's 1 mrad faulted it in its second cycle, θ still 0): the record's first sample over the limit
/// is its last (the fault acts in its cycle), the TPDO1 that carried that θ answers the fault
/// cycle's SYNC, the drive is disabled in that cycle; a fault reset brings the axis back.
#[test]
fn following_error_over_the_limit_then_fault_reset() {
    repeat("following error", || {
        let mut c = preset("pid.toml");
        let limit = 0.1;
        c.safety.following_error_limit = limit;
        let mut d = Daemon::on(Sim::new(), &c, FaultInjection::default(), "following");
        d.until_state("holding", 200);
        d.move_to(80.0);
        let st = d.until_state("fault", 1000);
        assert_fault(&st, "following error");
        let (k, f) = first_fault(&d);
        assert_eq!(f, FaultKind::FollowingError);
        let rec = d.record("fault: following error over the limit");
        let e = d.column(&rec, "e");
        let over = e.iter().position(|x| x.abs() > limit).expect("|e| > limit");
        assert_eq!(
            over,
            e.len() - 1,
            "samples after |e| first exceeded the limit"
        );
        let theta = d.column(&rec, "theta")[over];
        assert_full_rows(&d, &rec);
        d.fault_reset_to_holding(500);
        let log = d.frames();
        let counts = (theta * CPR / std::f64::consts::TAU).round() as i32;
        let (t, _) = from_node(&log, TPDO1)
            .find(|(i, _)| syncs_before(&log, *i) == k + 1)
            .unwrap();
        assert!(counts > 1000, "moving: θ = {theta} rad");
        assert_eq!(
            i32_at(&log[t], 2),
            counts,
            "the TPDO1 of the faulting cycle"
        );
        assert_disabled_in_cycle(&log, k, "following error");
        (k, over, counts, fingerprint(&log))
    });
}

/// Was can_daemon's `encoder_jump`. ±400000 counts of uniform noise (±2.4 rad) on every sample
/// against `[safety].max_speed` = 100 rad/s (0.6 rad per period): the fault comes as the loop
/// closes, in the cycle of the first TPDO1 in Operation enabled whose step from the one before
/// exceeds what max_speed allows, and the drive is disabled in that cycle.
#[test]
fn encoder_jump() {
    repeat("encoder jump", || {
        let mut c = preset("pid.toml");
        c.safety.max_speed = 100.0;
        let faults = FaultInjection {
            encoder_noise: 400_000,
            ..FaultInjection::default()
        };
        let mut d = Daemon::on(Sim::new(), &c, faults, "encoder-jump");
        let st = d.until_state("fault", 300);
        assert_fault(&st, "encoder jump");
        let (k, f) = first_fault(&d);
        assert_eq!(f, FaultKind::EncoderJump);
        let log = d.frames();
        let allowed = c.safety.max_speed * TS * CPR / std::f64::consts::TAU;
        let enabled = |l: &Logged| {
            Cia402State::from_statusword(u16_at(l, 0)) == Some(Cia402State::OperationEnabled)
        };
        let tp: Vec<usize> = from_node(&log, TPDO1)
            .filter(|(_, l)| enabled(l))
            .map(|(i, _)| i)
            .collect();
        let jump = tp
            .windows(2)
            .find(|w| f64::from(i32_at(&log[w[1]], 2) - i32_at(&log[w[0]], 2)).abs() > allowed)
            .map(|w| w[1])
            .expect("a jump on the wire");
        assert_eq!(syncs_before(&log, jump), k + 1, "the jump's cycle faults");
        assert_disabled_in_cycle(&log, k, "encoder jump");
        for _ in 0..20 {
            d.step();
        }
        assert_eq!(d.status().state.word(), "fault", "the loop lives, faulted");
        (k, fingerprint(&log))
    });
}

/// Was can_daemon's `max_torque_limits_every_rpdo_and_saturation_is_reported`. `[drive].
/// max_torque` = 0.34 N·m is written to the rotor's 0x6072 as 100 ‰ of its 3.4 N·m; no RPDO1
/// of the paper's PID move (which asks up to 0.69 N·m) carries more than 100 ‰; the record's
/// `saturated` column marks the clipped cycles and `saturated_cycles` counts them, M_max is the
/// limit, and the status names the limit and its source.
#[test]
fn max_torque_limits_every_rpdo_and_saturation_is_reported() {
    repeat("max torque", || {
        let mut c = preset("pid.toml");
        c.drive.max_torque = Some(0.34);
        c.safety.following_error_limit = 1000.0;
        let mut d = Daemon::on(Sim::new(), &c, FaultInjection::default(), "max-torque");
        d.until_state("holding", 200);
        d.command(AxisCommand::Move {
            target: 80.0,
            record: Some(2.0),
        })
        .unwrap();
        d.until_state("moving", 2);
        let rec = d.until_record("completed", 3000);
        let saturated = d
            .column(&rec, "saturated")
            .iter()
            .filter(|&&x| x == 1.0)
            .count() as u64;
        assert!(saturated > 10, "saturated cycles {saturated}");
        assert_full_rows(&d, &rec);
        assert_eq!(rec["saturated_cycles"].as_u64(), Some(saturated));
        let m_max = rec["m_max"].as_f64().unwrap();
        assert!((m_max - 0.34).abs() < 1e-9, "M_max {m_max}");
        let st = d.status();
        let limit = st.torque_limit.expect("the status names the limit");
        assert!((limit.value - 0.34).abs() < 1e-12, "{limit:?}");
        assert_eq!(limit.source, TorqueLimitSource::DriveMaxTorque);
        assert_eq!(st.saturated_cycles, saturated, "only the move saturates");
        let log = d.frames();
        let over = sent(&log, 0x201)
            .filter(|(_, l)| i16::from_le_bytes([l.frame.data[2], l.frame.data[3]]).abs() > 100)
            .count();
        assert_eq!(over, 0, "RPDO1s beyond 100 ‰");
        let wrote = sent(&log, 0x601).any(|(_, l)| {
            let f = l.frame;
            f.len == 8 && f.data[1] == 0x72 && f.data[2] == 0x60 && u16_at(l, 4) == 100
        });
        assert!(wrote, "no SDO write of 0x6072 = 100");
        (saturated, m_max.to_bits(), fingerprint(&log))
    });
}

/// Was can_daemon's `crossing_a_soft_limit_brakes_then_faults`. A move beyond
/// `[safety].max_position` is refused with the daemon's text; a move to 10 rad whose overshoot
/// (from the as-driven simulation of the same lockstep move) crosses a limit halfway into it is
/// braked (the event the daemon logs as "braking to a stop on the host-side ramp, then fault"),
/// then faulted naming the limit; the record ends in that fault and the drive is left disabled.
#[test]
fn crossing_a_soft_limit_brakes_then_faults() {
    use fracaxis::sim::{simulate, SimSpec};
    repeat("soft limit", || {
        let mut c = preset("pid.toml");
        let target = 10.0;
        c.trajectory.as_mut().unwrap().distance = target;
        let trace = simulate(&SimSpec::as_driven(&c).unwrap(), true)
            .unwrap()
            .trace;
        let peak = trace.iter().map(|s| s.theta).fold(f64::MIN, f64::max);
        assert!(peak > target + 0.05, "the PID overshoots: {peak}");
        let limit = target + 0.5 * (peak - target);
        c.safety.min_position = Some(-1.0);
        c.safety.max_position = Some(limit);
        let mut d = Daemon::on(Sim::new(), &c, FaultInjection::default(), "soft-limit");
        d.until_state("holding", 200);
        let refused = d.command(AxisCommand::Move {
            target: limit + 1.0,
            record: None,
        });
        match refused {
            Err(AxisError::Invalid(m)) => {
                assert!(m.contains("outside the soft travel limits"), "{m}")
            }
            other => panic!("{other:?}"),
        }
        d.move_to(target);
        let st = d.until_state("fault", 1000);
        assert_fault(&st, &format!("soft travel limit {limit} rad crossed"));
        let (k, f) = first_fault(&d);
        assert!(matches!(f, FaultKind::SoftLimit { .. }), "{f:?}");
        let braked = d.seen.iter().find_map(|t| match *t {
            Telemetry::Event {
                k,
                event: AxisEvent::TravelStopping { limit: l, position },
                ..
            } => Some((k, l, position)),
            _ => None,
        });
        let (kb, l, position) = braked.expect("braking before the fault");
        assert!(
            kb < k && l == limit && position > limit,
            "{braked:?}, fault at {k}"
        );
        d.record("fault: soft travel limit crossed");
        for _ in 0..5 {
            d.step();
        }
        let log = d.frames();
        let (_, last) = sent(&log, 0x201).last().unwrap();
        assert!(!daemon::active_rpdo(last), "the drive is left disabled");
        (kb, k, fingerprint(&log))
    });
}

/// Was can_daemon's `drive_internal_limit_bit_11_is_recorded`. A rotor whose internal limit
/// (40 ‰ = 0.136 N·m, below its 0x6072) clamps what the PID asks reports statusword bit 11; the
/// record's `drive_limit` column marks exactly the move's cycles whose TPDO1 had it, its
/// `drive_limit_cycles` and the status count them.
#[test]
fn drive_internal_limit_bit_11_is_recorded() {
    repeat("bit 11", || {
        let mut c = preset("pid.toml");
        c.safety.following_error_limit = 1000.0;
        let faults = FaultInjection {
            internal_limit: Some(40),
            ..FaultInjection::default()
        };
        let mut d = Daemon::on(Sim::new(), &c, faults, "bit-11");
        d.until_state("holding", 200);
        d.command(AxisCommand::Move {
            target: 80.0,
            record: Some(2.0),
        })
        .unwrap();
        d.until_state("moving", 2);
        let rec = d.until_record("completed", 3000);
        let flags = d.column(&rec, "drive_limit");
        let limited = flags.iter().filter(|&&x| x == 1.0).count() as u64;
        assert!(limited > 10, "cycles with bit 11: {limited}");
        assert_eq!(rec["drive_limit_cycles"].as_u64(), Some(limited));
        assert_eq!(d.status().drive_limit_cycles, limited);
        // The wire: the TPDO1s answering the move's SYNCs with bit 11, one per flagged row.
        let log = d.frames();
        let k0 = move_started(&d);
        let rows = flags.len() as u64;
        let on_wire = from_node(&log, TPDO1)
            .filter(|(i, l)| {
                let s = syncs_before(&log, *i);
                s > k0 && s <= k0 + rows && u16_at(l, 0) & 0x0800 != 0
            })
            .count() as u64;
        assert_eq!(on_wire, limited);
        (limited, fingerprint(&log))
    });
}

/// Was can_daemon's `target_ignored_bit_12_faults`. From SYNC N on the rotor ignores the target
/// torque and clears bit 12: the TPDO1 answering SYNC N is the first without it, the
/// `tpdo_missing_limit`-th such TPDO1 in a row (cycle N − 1 + limit − 1) is the fault, named in
/// the status and the record, and the drive is disabled in that cycle.
#[test]
fn target_ignored_bit_12_faults() {
    repeat("bit 12", || {
        let c = preset("pid.toml");
        let faults = FaultInjection {
            ignore_target_at: Some(Trigger::Sync(N)),
            ..FaultInjection::default()
        };
        let mut d = Daemon::on(Sim::new(), &c, faults, "bit-12");
        let (k, f) = fault_in_a_long_move(&mut d, "drive ignores the target torque");
        let limit = u64::from(c.drive.tpdo_missing_limit);
        assert!(matches!(f, FaultKind::TargetIgnored { .. }), "{f:?}");
        assert_eq!(k, N - 1 + limit - 1);
        d.record("fault: drive ignores the target torque");
        let log = d.frames();
        let enabled = |l: &Logged| {
            Cia402State::from_statusword(u16_at(l, 0)) == Some(Cia402State::OperationEnabled)
        };
        let (first, _) = from_node(&log, TPDO1)
            .find(|(_, l)| enabled(l) && u16_at(l, 0) & SW_TARGET_USED == 0)
            .expect("a TPDO1 in Operation enabled with bit 12 clear");
        assert_eq!(syncs_before(&log, first), N);
        assert_disabled_in_cycle(&log, k, "target ignored");
        (k, fingerprint(&log))
    });
}
