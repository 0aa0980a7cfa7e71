//! Several virtual rotor nodes on one in-memory bus (`fracaxis::rotor::spawn_many_on_bus`), the
//! host a plain bus endpoint: boot-ups of all, one TPDO1 per node per SYNC, NMT broadcast and
//! addressed NMT, a separate plant per node (lockstep positions against each plant's closed
//! form) and a fault injected on one node only. Expected values come from
//! `sim/virtual-rotor-od.md` and the closed form of `J θ'' + B θ' = M`, never from the rotor's
//! own earlier output.

use std::time::{Duration, Instant};

use fracaxis::bus::memory::{MemoryEndpoint, MemoryHub};
use fracaxis::bus::{BusEvent, CanBus};
use fracaxis::canopen::{CanFrame, Cia402State, Emcy, NmtCommand, NodeId};
use fracaxis::plant::Plant;
use fracaxis::rotor::{
    check_nodes, spawn_many_on_bus, RotorSettings, RotorsHandle, RunError, Timing,
};

const A: u8 = 3;
const B: u8 = 7;
const WAIT: Duration = Duration::from_secs(5);

fn id(n: u8) -> NodeId {
    NodeId::new(n).unwrap()
}

fn settings(node: u8, inertia: f64) -> RotorSettings {
    let mut s = RotorSettings::paper(id(node), Timing::Lockstep);
    s.plant.inertia = inertia;
    s.heartbeat_ms = 20;
    // The tests pause between SYNCs; the SYNC watchdog is not under test here.
    s.sync_timeout = None;
    s
}

fn start(s: Vec<RotorSettings>) -> (MemoryEndpoint, RotorsHandle) {
    let (host, rotors) = MemoryHub::pair(4096);
    (host, spawn_many_on_bus(rotors, s).unwrap())
}

fn frame(id: u16, data: &[u8]) -> CanFrame {
    CanFrame::new(id, data).unwrap()
}

fn send(host: &mut MemoryEndpoint, f: CanFrame) {
    host.send(&f).unwrap();
}

/// Receive until `done` says so (it sees every frame); panics after `WAIT`.
fn until(host: &mut MemoryEndpoint, what: &str, mut done: impl FnMut(&CanFrame) -> bool) {
    let t0 = Instant::now();
    while t0.elapsed() < WAIT {
        if let Some(BusEvent::Frame(f)) = host.recv(Duration::from_millis(10)).unwrap() {
            if done(&f) {
                return;
            }
        }
    }
    panic!("timed out waiting for {what}");
}

/// Every frame received within `d`.
fn gather(host: &mut MemoryEndpoint, d: Duration) -> Vec<CanFrame> {
    let t0 = Instant::now();
    let mut v = Vec::new();
    while let Some(left) = d.checked_sub(t0.elapsed()) {
        if let Some(BusEvent::Frame(f)) = host.recv(left).unwrap() {
            v.push(f);
        }
    }
    v
}

/// A heartbeat of `node` reporting NMT state byte `state` (0x7F pre-op, 0x05 op, 0x04 stopped).
fn wait_heartbeat(host: &mut MemoryEndpoint, node: u8, state: u8) {
    let cob = 0x700 + u16::from(node);
    until(
        host,
        &format!("heartbeat {state:#04x} of node {node}"),
        |f| f.id == cob && f.len == 1 && f.data[0] == state,
    );
}

/// TPDO1 in the default mapping: (statusword, position counts).
fn tpdo1(f: &CanFrame) -> (u16, i32) {
    (
        u16::from_le_bytes([f.data[0], f.data[1]]),
        i32::from_le_bytes([f.data[2], f.data[3], f.data[4], f.data[5]]),
    )
}

/// Send a SYNC and return the TPDO1s of `nodes` answering it, in the order of `nodes`.
fn sync(host: &mut MemoryEndpoint, nodes: &[u8]) -> Vec<(u16, i32)> {
    send(host, frame(0x080, &[]));
    let mut got: Vec<Option<(u16, i32)>> = vec![None; nodes.len()];
    until(host, "the TPDO1s of a SYNC", |f| {
        if let Some(k) = nodes.iter().position(|&n| f.id == 0x180 + u16::from(n)) {
            assert!(
                got[k].is_none(),
                "two TPDO1s of node {} for one SYNC",
                nodes[k]
            );
            got[k] = Some(tpdo1(f));
        }
        got.iter().all(Option::is_some)
    });
    got.into_iter().map(Option::unwrap).collect()
}

/// The COB-IDs of the TPDO1s among `frames`.
fn tpdo1_ids(frames: &[CanFrame]) -> Vec<u16> {
    frames
        .iter()
        .map(|f| f.id)
        .filter(|id| (0x181..=0x1FF).contains(id))
        .collect()
}

fn rpdo1(node: u8, cw: u16, torque: i16) -> CanFrame {
    let mut d = [0u8; 4];
    d[..2].copy_from_slice(&cw.to_le_bytes());
    d[2..].copy_from_slice(&torque.to_le_bytes());
    frame(0x200 + u16::from(node), &d)
}

/// Shutdown, switch on, enable operation (CiA 402) with `torque` ‰ as setpoint; RPDO1 is of
/// type 255, so each controlword is taken on receipt.
fn enable(host: &mut MemoryEndpoint, node: u8, torque: i16) {
    for cw in [0x0006, 0x0007, 0x000F] {
        send(host, rpdo1(node, cw, torque));
    }
}

/// θ(t) from rest under constant M: θ = (M/B)(t − (J/B)(1 − e^{−Bt/J})).
fn closed_form(p: Plant, m: f64, t: f64) -> f64 {
    let tau = p.inertia / p.damping;
    (m / p.damping) * (t - tau * (1.0 - (-t / tau).exp()))
}

fn counts_to_rad(c: i32) -> f64 {
    f64::from(c) * std::f64::consts::TAU / f64::from(1u32 << 20)
}

/// The state a statusword reports, by the library's CiA 402 decoder.
fn state(sw: u16) -> Option<Cia402State> {
    Cia402State::from_statusword(sw)
}

#[test]
fn both_boot_and_an_nmt_broadcast_starts_both_then_each_answers_a_sync_once() {
    let (mut host, h) = start(vec![settings(A, 1.04e-3), settings(B, 2.5e-3)]);
    let mut boot = [false; 2];
    until(&mut host, "both boot-ups", |f| {
        for (k, n) in [A, B].into_iter().enumerate() {
            if *f == frame(0x700 + u16::from(n), &[0]) {
                assert!(!boot[k], "node {n} booted twice");
                boot[k] = true;
            }
        }
        boot == [true, true]
    });
    // Pre-operational: a SYNC is answered by nobody.
    send(&mut host, frame(0x080, &[]));
    assert_eq!(
        tpdo1_ids(&gather(&mut host, Duration::from_millis(60))),
        Vec::<u16>::new()
    );
    // NMT start to all (node 0): both Operational, both answer the next SYNC once.
    send(&mut host, NmtCommand::Start.encode(None));
    wait_heartbeat(&mut host, A, 0x05);
    wait_heartbeat(&mut host, B, 0x05);
    let answers = sync(&mut host, &[A, B]);
    assert_eq!(answers, [(0x0240, 0), (0x0240, 0)]);
    let late = gather(&mut host, Duration::from_millis(60));
    assert_eq!(
        tpdo1_ids(&late),
        Vec::<u16>::new(),
        "more than one TPDO1 per node"
    );
    let stats = h.stop().unwrap();
    assert_eq!(stats.len(), 2);
    for s in &stats {
        // TPDO1 and TPDO2 (both type 1 by default) for the one SYNC in Operational.
        assert_eq!(s.tpdos, 2, "{stats:?}");
        assert_eq!(s.syncs, 2, "{stats:?}");
    }
}

#[test]
fn nmt_addressed_to_one_node_affects_only_that_node() {
    let (mut host, _h) = start(vec![settings(A, 1.04e-3), settings(B, 2.5e-3)]);
    wait_heartbeat(&mut host, A, 0x7F);
    wait_heartbeat(&mut host, B, 0x7F);
    send(&mut host, NmtCommand::Start.encode(Some(id(B))));
    wait_heartbeat(&mut host, B, 0x05);
    // A is still pre-operational: only B answers a SYNC.
    wait_heartbeat(&mut host, A, 0x7F);
    send(&mut host, frame(0x080, &[]));
    let ids = tpdo1_ids(&gather(&mut host, Duration::from_millis(60)));
    assert_eq!(ids, [0x180 + u16::from(B)]);
    // Start both, then stop A: B goes on answering, A is silent.
    send(&mut host, NmtCommand::Start.encode(None));
    wait_heartbeat(&mut host, A, 0x05);
    send(&mut host, NmtCommand::Stop.encode(Some(id(A))));
    wait_heartbeat(&mut host, A, 0x04);
    wait_heartbeat(&mut host, B, 0x05);
    send(&mut host, frame(0x080, &[]));
    let ids = tpdo1_ids(&gather(&mut host, Duration::from_millis(60)));
    assert_eq!(ids, [0x180 + u16::from(B)]);
    // A reset of B alone: B boots again, A does not.
    send(&mut host, NmtCommand::ResetNode.encode(Some(id(B))));
    let frames = gather(&mut host, Duration::from_millis(100));
    let boots: Vec<u16> = frames
        .iter()
        .filter(|f| f.len == 1 && f.data[0] == 0)
        .map(|f| f.id)
        .collect();
    assert_eq!(boots, [0x700 + u16::from(B)]);
}

#[test]
fn equal_torque_moves_each_node_as_its_own_plant() {
    // One torque, two plants (J differs by 2.4×, B too): after N lockstep SYNCs each position
    // is its own plant's closed form, and the two differ by far more than the tolerance.
    let mut sa = settings(A, 1.04e-3);
    let mut sb = settings(B, 2.5e-3);
    sb.plant.damping = 3.0e-3;
    for s in [&mut sa, &mut sb] {
        s.heartbeat_ms = 0;
    }
    let plants = [sa.plant, sb.plant];
    let period = sa.period.as_secs_f64();
    let (mut host, h) = start(vec![sa, sb]);
    send(&mut host, NmtCommand::Start.encode(None));
    let pm: i16 = 100;
    let m = f64::from(pm) * 3.4 / 1000.0;
    enable(&mut host, A, pm);
    enable(&mut host, B, pm);
    let n: u32 = 250;
    let mut worst = 0.0f64;
    let mut last = [0.0; 2];
    for k in 0..=n {
        let answers = sync(&mut host, &[A, B]);
        let t = f64::from(k) * period;
        for (j, (sw, c)) in answers.into_iter().enumerate() {
            assert_eq!(
                state(sw),
                Some(Cia402State::OperationEnabled),
                "node {j} SYNC {k}: statusword {sw:#06x}"
            );
            let theta = counts_to_rad(c);
            let expect = closed_form(plants[j], m, t);
            let err = (theta - expect).abs();
            worst = worst.max(err);
            assert!(
                err <= 1e-5 + 1e-7 * expect.abs(),
                "node {j} SYNC {k}: θ = {theta} rad, closed form {expect} rad"
            );
            last[j] = theta;
        }
    }
    assert!(last[0] > 10.0 && last[1] > 10.0, "{last:?}");
    assert!((last[0] - last[1]).abs() > 1.0, "{last:?}");
    let stats = h.stop().unwrap();
    for s in stats {
        assert_eq!(s.syncs, u64::from(n) + 1);
        assert_eq!(s.tpdos, 2 * (u64::from(n) + 1), "TPDO1 and TPDO2");
    }
    eprintln!("worst deviation from the closed forms: {worst:e} rad");
}

#[test]
fn a_fault_injected_on_one_node_faults_only_that_node() {
    let mut sa = settings(A, 1.04e-3);
    let sb = settings(B, 2.5e-3);
    sa.faults.fault_at = Some(Duration::from_secs(1).into());
    let (mut host, h) = start(vec![sa, sb]);
    send(&mut host, NmtCommand::Start.encode(None));
    enable(&mut host, A, 50);
    enable(&mut host, B, 50);
    let first = sync(&mut host, &[A, B]);
    assert!(
        [state(first[0].0), state(first[1].0)] == [Some(Cia402State::OperationEnabled); 2],
        "{first:?}"
    );
    let mut emcy_from_b = 0;
    until(&mut host, "the EMCY of node A", |f| {
        match Emcy::decode(f) {
            Some((n, e)) if n == id(A) => {
                assert_eq!(e.code, 0x2310);
                return true;
            }
            Some(_) => emcy_from_b += 1,
            None => {}
        }
        false
    });
    let [(sw_a, _), (sw_b, _)] = sync(&mut host, &[A, B])[..] else {
        unreachable!()
    };
    assert_eq!(state(sw_a), Some(Cia402State::Fault), "A: {sw_a:#06x}");
    assert_eq!(
        state(sw_b),
        Some(Cia402State::OperationEnabled),
        "B: {sw_b:#06x}"
    );
    let later = gather(&mut host, Duration::from_millis(100));
    emcy_from_b += later.iter().filter(|f| f.id == 0x80 + u16::from(B)).count();
    assert_eq!(emcy_from_b, 0);
    let stats = h.stop().unwrap();
    assert_eq!((stats[0].emcys, stats[1].emcys), (1, 0));
}

#[test]
fn sets_that_cannot_share_a_bus_are_refused() {
    assert!(matches!(check_nodes(&[]), Err(RunError::NoNodes)));
    let twice = vec![settings(A, 1e-3), settings(B, 1e-3), settings(A, 2e-3)];
    let e = check_nodes(&twice).unwrap_err();
    assert!(matches!(e, RunError::DuplicateNode(A)), "{e}");
    assert!(e.to_string().contains("node ID 3"), "{e}");
    let mut other = settings(B, 1e-3);
    other.period = Duration::from_millis(4);
    let e = check_nodes(&[settings(A, 1e-3), other]).unwrap_err();
    assert!(matches!(e, RunError::PeriodMismatch { node: B, .. }), "{e}");
    assert!(
        e.to_string().contains("6ms") && e.to_string().contains("4ms"),
        "{e}"
    );
    let e = check_nodes(&[settings(A, 1e-3), settings(B, -1.0)]).unwrap_err();
    assert!(matches!(e, RunError::NodeSettings { node: B, .. }), "{e}");
    let (_host, rotors) = MemoryHub::pair(16);
    assert!(spawn_many_on_bus(rotors, twice).is_err());
    assert!(check_nodes(&[settings(A, 1e-3), settings(B, 2e-3)]).is_ok());
}
