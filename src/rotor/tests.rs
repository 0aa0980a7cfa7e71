//! Unit tests of the rotor node: frames in, frames out, time passed in. Expected values come from
//! `sim/virtual-rotor-od.md` (the EDS table) and from closed forms of the physics, never from
//! the node's own earlier output.

use super::*;
use crate::canopen::cia402::controlword_toward_enabled;
use crate::canopen::pdo::{remap_sequence, PdoDirection, PdoMapping};
use crate::canopen::sdo::SdoBytes;
use crate::canopen::{MapEntry, SdoAbort, SdoClient, SdoOutcome};

const N: u8 = 5;
const MS: fn(u64) -> Duration = Duration::from_millis;

fn node_id() -> NodeId {
    NodeId::new(N).unwrap()
}

fn settings(timing: Timing) -> RotorSettings {
    RotorSettings::paper(node_id(), timing)
}

fn booted(s: RotorSettings) -> RotorNode {
    let mut n = RotorNode::new(s).unwrap();
    let out = n.poll(Duration::ZERO);
    assert_eq!(out.as_slice()[0], CanFrame::new(0x705, &[0]).unwrap());
    n
}

fn frame(id: u16, data: &[u8]) -> CanFrame {
    CanFrame::new(id, data).unwrap()
}

fn nmt(n: &mut RotorNode, cmd: NmtCommand, now: Duration) -> Outbox {
    n.on_frame(&cmd.encode(Some(node_id())), now)
}

fn sync_frame() -> CanFrame {
    frame(0x080, &[])
}

/// One SDO transfer through a real client; returns the outcome.
fn sdo(n: &mut RotorNode, first: CanFrame, client: &mut SdoClient, now: Duration) -> SdoOutcome {
    let mut pending = vec![first];
    for _ in 0..64 {
        let f = pending.pop().expect("the transfer stalled");
        for r in n.on_frame(&f, now).iter() {
            let step = client.on_frame(r, now);
            if let Some(o) = step.outcome {
                return o;
            }
            if let Some(s) = step.send {
                pending.push(s);
            }
        }
    }
    panic!("SDO transfer did not finish");
}

fn read(n: &mut RotorNode, index: u16, sub: u8) -> Result<SdoBytes, SdoAbort> {
    let mut c = SdoClient::new(node_id(), Duration::from_secs(1));
    let f = c.start_upload(index, sub, Duration::ZERO).unwrap();
    match sdo(n, f, &mut c, Duration::ZERO) {
        SdoOutcome::Uploaded { data, .. } => Ok(data),
        SdoOutcome::Aborted { abort, .. } => Err(abort),
        o => panic!("unexpected {o:?}"),
    }
}

fn write(n: &mut RotorNode, index: u16, sub: u8, data: &[u8]) -> Result<(), SdoAbort> {
    let mut c = SdoClient::new(node_id(), Duration::from_secs(1));
    let f = c.start_download(index, sub, data, Duration::ZERO).unwrap();
    match sdo(n, f, &mut c, Duration::ZERO) {
        SdoOutcome::Downloaded { .. } => Ok(()),
        SdoOutcome::Aborted { abort, .. } => Err(abort),
        o => panic!("unexpected {o:?}"),
    }
}

fn rpdo1(cw: u16, torque: i16) -> CanFrame {
    let mut d = [0u8; 4];
    d[..2].copy_from_slice(&cw.to_le_bytes());
    d[2..].copy_from_slice(&torque.to_le_bytes());
    frame(0x200 + u16::from(N), &d)
}

/// TPDO1 in the default mapping: (statusword, position counts).
fn tpdo1(out: &Outbox) -> Option<(u16, i32)> {
    out.iter().find(|f| f.id == 0x180 + u16::from(N)).map(|f| {
        (
            u16::from_le_bytes([f.data[0], f.data[1]]),
            i32::from_le_bytes([f.data[2], f.data[3], f.data[4], f.data[5]]),
        )
    })
}

fn emcys(out: &Outbox) -> Vec<Emcy> {
    out.iter()
        .filter_map(|f| Emcy::decode(f).map(|(_, e)| e))
        .collect()
}

/// Start, then walk the drive to Operation enabled by RPDO1 with `torque` as setpoint, the way
/// a host does (one controlword per SYNC). Returns the SYNC count used.
fn enable(n: &mut RotorNode, torque: i16, now: Duration) {
    nmt(n, NmtCommand::Start, now);
    let mut cw = 0;
    for _ in 0..6 {
        let sw = n.statusword();
        if n.drive_state() == Cia402State::OperationEnabled {
            return;
        }
        cw = controlword_toward_enabled(sw, cw);
        n.on_frame(&rpdo1(cw, torque), now);
    }
    assert_eq!(n.drive_state(), Cia402State::OperationEnabled);
}

/// θ(t) from rest under constant M: θ = (M/B)(t − (J/B)(1 − e^{−Bt/J})).
fn closed_form(p: Plant, m: f64, t: f64) -> f64 {
    let tau = p.inertia / p.damping;
    (m / p.damping) * (t - tau * (1.0 - (-t / tau).exp()))
}

fn counts_to_rad(c: i32) -> f64 {
    f64::from(c) * std::f64::consts::TAU / f64::from(1u32 << 20)
}

/// |θ − closed form| in counts must not exceed this: the rotor integrates exactly and rounds θ
/// to the nearest count, so half a count (plus the floating-point error of θ in radians). A
/// torque, J or B off by 0.1 % is more than that within the runs below.
fn assert_within_half_a_count(theta: f64, expect: f64, what: &str) {
    let counts = (theta - expect).abs() / counts_to_rad(1);
    assert!(
        counts <= 0.5 + 1e-6,
        "{what}: θ {theta} vs closed form {expect} rad, {counts:.3} counts apart"
    );
}

#[test]
fn boots_then_heartbeats_at_0x1017() {
    let mut n = RotorNode::new(settings(Timing::Lockstep)).unwrap();
    let out = n.poll(Duration::ZERO);
    assert_eq!(
        out.as_slice(),
        &[frame(0x705, &[0x00]), frame(0x705, &[0x7F])]
    );
    assert_eq!(n.nmt_state(), NmtState::PreOperational);
    assert!(n.poll(MS(99)).is_empty());
    assert_eq!(n.poll(MS(100)).as_slice(), &[frame(0x705, &[0x7F])]);
    assert_eq!(n.next_deadline(), Some(MS(200)));
    // 0x1017 = 0 stops the heartbeat.
    write(&mut n, 0x1017, 0, &0u16.to_le_bytes()).unwrap();
    assert!(n.poll(MS(1000)).is_empty());
}

#[test]
fn nmt_states_and_resets() {
    let mut n = booted(settings(Timing::Lockstep));
    nmt(&mut n, NmtCommand::Start, MS(1));
    assert_eq!(n.nmt_state(), NmtState::Operational);
    assert_eq!(n.poll(MS(100)).as_slice(), &[frame(0x705, &[0x05])]);
    nmt(&mut n, NmtCommand::Stop, MS(101));
    assert_eq!(n.nmt_state(), NmtState::Stopped);
    // Stopped: no SDO, no PDO.
    let mut c = SdoClient::new(node_id(), Duration::from_secs(1));
    let req = c.start_upload(0x1000, 0, MS(102)).unwrap();
    assert!(n.on_frame(&req, MS(102)).is_empty());
    assert!(n.on_frame(&sync_frame(), MS(103)).is_empty());
    nmt(&mut n, NmtCommand::EnterPreOperational, MS(104));
    assert_eq!(n.nmt_state(), NmtState::PreOperational);
    // Reset communication: boot-up again, communication objects back to defaults.
    write(&mut n, 0x1017, 0, &500u16.to_le_bytes()).unwrap();
    write(&mut n, 0x6072, 0, &300u16.to_le_bytes()).unwrap();
    let out = nmt(&mut n, NmtCommand::ResetCommunication, MS(105));
    assert_eq!(out.as_slice(), &[frame(0x705, &[0x00])]);
    assert_eq!(n.nmt_state(), NmtState::PreOperational);
    assert_eq!(read(&mut n, 0x1017, 0).unwrap().to_u16(), Ok(100));
    assert_eq!(read(&mut n, 0x6072, 0).unwrap().to_u16(), Ok(300));
    // Reset node: the application objects too.
    let out = nmt(&mut n, NmtCommand::ResetNode, MS(106));
    assert_eq!(out.as_slice(), &[frame(0x705, &[0x00])]);
    assert_eq!(read(&mut n, 0x6072, 0).unwrap().to_u16(), Ok(1000));
    // Commands to another node are ignored.
    n.on_frame(
        &NmtCommand::Start.encode(Some(NodeId::new(6).unwrap())),
        MS(107),
    );
    assert_eq!(n.nmt_state(), NmtState::PreOperational);
}

/// Every object of sim/virtual-rotor-od.md with its default (node 5, the paper's drive).
#[test]
fn sdo_reads_of_every_object_give_the_eds_defaults() {
    let mut n = booted(settings(Timing::Lockstep));
    let u8_ = |v: u8| v.to_le_bytes().to_vec();
    let u16_ = |v: u16| v.to_le_bytes().to_vec();
    let u32_ = |v: u32| v.to_le_bytes().to_vec();
    let mut expect: Vec<(u16, u8, Vec<u8>)> = vec![
        (0x1000, 0, u32_(0x0002_0192)),
        (0x1001, 0, u8_(0)),
        (0x1005, 0, u32_(0x80)),
        (0x1008, 0, b"fracaxis virtual rotor".to_vec()),
        (0x1014, 0, u32_(0x85)),
        (0x1016, 0, u8_(1)),
        (0x1016, 1, u32_(0)),
        (0x1017, 0, u16_(100)),
        (0x1018, 0, u8_(4)),
        (0x1018, 1, u32_(0)),
        (0x1018, 2, u32_(1)),
        (0x1018, 3, u32_(0x0001_0000)),
        (0x1018, 4, u32_(1)),
        (0x603F, 0, u16_(0)),
        (0x6040, 0, u16_(0)),
        (0x6041, 0, u16_(0x0240)),
        (0x6060, 0, u8_(10)),
        (0x6061, 0, u8_(10)),
        (0x6064, 0, u32_(0)),
        (0x606C, 0, u32_(0)),
        (0x6071, 0, u16_(0)),
        (0x6072, 0, u16_(1000)),
        (0x6076, 0, u32_(3400)),
        (0x6077, 0, u16_(0)),
        (0x608F, 0, u8_(2)),
        (0x608F, 1, u32_(1_048_576)),
        (0x608F, 2, u32_(1)),
        (0x607C, 0, u32_(0)),
        (0x6098, 0, u8_(0)),
        (0x6502, 0, u32_(0x0000_0228)),
    ];
    let pdo = |comm: u16, cob: u32, ty: u8, map: &[u32]| {
        let mut v = vec![
            (comm, 0, u8_(5)),
            (comm, 1, u32_(cob)),
            (comm, 2, u8_(ty)),
            (comm, 5, u16_(0)),
            (comm + 0x200, 0, u8_(map.len() as u8)),
        ];
        for s in 1..=8u8 {
            let e = map.get(usize::from(s) - 1).copied().unwrap_or(0);
            v.push((comm + 0x200, s, u32_(e)));
        }
        v
    };
    expect.extend(pdo(0x1400, 0x205, 0xFF, &[0x6040_0010, 0x6071_0010]));
    expect.extend(pdo(0x1401, 0x305, 0xFF, &[0x6040_0010, 0x6060_0008]));
    expect.extend(pdo(0x1800, 0x185, 0x01, &[0x6041_0010, 0x6064_0020]));
    expect.extend(pdo(
        0x1801,
        0x285,
        0x01,
        &[0x606C_0020, 0x6077_0010, 0x6061_0008],
    ));
    expect.push((0x1800, 3, u16_(0)));
    expect.push((0x1801, 3, u16_(0)));
    for (i, s, v) in expect {
        let got = read(&mut n, i, s).unwrap_or_else(|e| panic!("{i:#06x}:{s}: {e:?}"));
        assert_eq!(got.as_slice(), &v[..], "{i:#06x}:{s}");
    }
}

#[test]
fn sdo_write_and_abort_paths() {
    let mut n = booted(settings(Timing::Lockstep));
    // Write and read back.
    write(&mut n, 0x6071, 0, &(-250i16).to_le_bytes()).unwrap();
    assert_eq!(read(&mut n, 0x6071, 0).unwrap().to_i16(), Ok(-250));
    write(&mut n, 0x1016, 1, &0x0001_01F4u32.to_le_bytes()).unwrap();
    assert_eq!(read(&mut n, 0x1016, 1).unwrap().to_u32(), Ok(0x0001_01F4));
    // Read-only, const.
    assert_eq!(write(&mut n, 0x1000, 0, &[0; 4]), Err(SdoAbort::ReadOnly));
    assert_eq!(write(&mut n, 0x1008, 0, b"x"), Err(SdoAbort::ReadOnly));
    assert_eq!(write(&mut n, 0x6041, 0, &[0; 2]), Err(SdoAbort::ReadOnly));
    assert_eq!(write(&mut n, 0x6064, 0, &[0; 4]), Err(SdoAbort::ReadOnly));
    assert_eq!(write(&mut n, 0x6076, 0, &[0; 4]), Err(SdoAbort::ReadOnly));
    // Wrong length.
    assert_eq!(
        write(&mut n, 0x6071, 0, &[1]),
        Err(SdoAbort::LengthMismatch)
    );
    assert_eq!(
        write(&mut n, 0x6040, 0, &[1, 0, 0, 0]),
        Err(SdoAbort::LengthMismatch)
    );
    // Out of range.
    assert_eq!(
        write(&mut n, 0x6072, 0, &40000u16.to_le_bytes()),
        Err(SdoAbort::ValueRange)
    );
    assert_eq!(write(&mut n, 0x6060, 0, &[1]), Err(SdoAbort::ValueRange));
    assert_eq!(read(&mut n, 0x6060, 0).unwrap().to_i8(), Ok(10));
    write(&mut n, 0x6060, 0, &[4]).unwrap();
    assert_eq!(read(&mut n, 0x6061, 0).unwrap().to_i8(), Ok(4));
    assert_eq!(
        write(&mut n, 0x1016, 1, &0x0101_0064u32.to_le_bytes()),
        Err(SdoAbort::ValueRange)
    );
    assert_eq!(
        write(&mut n, 0x1005, 0, &0x4000_0080u32.to_le_bytes()),
        Err(SdoAbort::ValueRange)
    );
    assert_eq!(write(&mut n, 0x1800, 2, &[0]), Err(SdoAbort::ValueRange));
    assert_eq!(write(&mut n, 0x1400, 2, &[252]), Err(SdoAbort::ValueRange));
    // No object, no sub-index; the dummies are no readable objects.
    assert_eq!(read(&mut n, 0x2000, 0), Err(SdoAbort::ObjectDoesNotExist));
    assert_eq!(read(&mut n, 0x0005, 0), Err(SdoAbort::ObjectDoesNotExist));
    assert_eq!(read(&mut n, 0x1018, 5), Err(SdoAbort::SubindexDoesNotExist));
    assert_eq!(read(&mut n, 0x6040, 1), Err(SdoAbort::SubindexDoesNotExist));
    assert_eq!(read(&mut n, 0x1400, 3), Err(SdoAbort::SubindexDoesNotExist));
    assert_eq!(
        write(&mut n, 0x2000, 0, &[0]),
        Err(SdoAbort::ObjectDoesNotExist)
    );
    // Mapping rules: not while valid; not a non-mappable object.
    assert_eq!(
        write(&mut n, 0x1A00, 0, &[0]),
        Err(SdoAbort::UnsupportedAccess)
    );
    write(&mut n, 0x1800, 1, &(0x8000_0185u32).to_le_bytes()).unwrap();
    write(&mut n, 0x1A00, 0, &[0]).unwrap();
    assert_eq!(
        write(&mut n, 0x1A00, 1, &0x1000_0020u32.to_le_bytes()),
        Err(SdoAbort::NotMappable)
    );
    assert_eq!(
        write(&mut n, 0x1A00, 1, &0x6064_0010u32.to_le_bytes()),
        Err(SdoAbort::NotMappable)
    );
    // Dummies only in RPDOs.
    assert_eq!(
        write(&mut n, 0x1A00, 1, &0x0006_0010u32.to_le_bytes()),
        Err(SdoAbort::NotMappable)
    );
    assert_eq!(
        write(&mut n, 0x1A00, 0, &[9]),
        Err(SdoAbort::PdoLengthExceeded)
    );
}

#[test]
fn segmented_read_of_the_device_name() {
    let mut n = booted(settings(Timing::Lockstep));
    let v = read(&mut n, 0x1008, 0).unwrap();
    assert_eq!(v.to_string_lossy(), "fracaxis virtual rotor");
}

#[test]
fn pdo_remap_in_the_standard_order_changes_what_tpdo1_carries() {
    let mut n = booted(settings(Timing::Lockstep));
    let map = PdoMapping::new(&[
        MapEntry::new(0x6041, 0, 16),
        MapEntry::new(0x606C, 0, 32),
        MapEntry::new(0x6077, 0, 16),
    ])
    .unwrap();
    let seq = remap_sequence(
        PdoDirection::Tpdo,
        1,
        0x185,
        TransmissionType::SyncEvery(2),
        &map,
    )
    .unwrap();
    for w in seq.as_slice() {
        write(&mut n, w.index, w.sub, w.data()).unwrap();
    }
    assert_eq!(read(&mut n, 0x1A00, 3).unwrap().to_u32(), Ok(0x6077_0010));
    // 1000 ‰ = 3.4 N·m from rest: speed after the k-th advance is (M/B)(1 − e^{−B t/J}).
    enable(&mut n, 1000, MS(1));
    let p = n.settings().plant;
    let mut seen = 0;
    for k in 0..=6u32 {
        let out = n.on_frame(&sync_frame(), MS(2 + u64::from(k)));
        let f = out.iter().find(|f| f.id == 0x185);
        // Type 2: every second SYNC (the 2nd, 4th, 6th since start).
        if (k + 1) % 2 == 0 {
            let f = f.expect("TPDO1 due");
            assert_eq!(f.len, 8);
            let vel = i32::from_le_bytes([f.data[2], f.data[3], f.data[4], f.data[5]]);
            let tq = i16::from_le_bytes([f.data[6], f.data[7]]);
            assert_eq!(tq, 1000);
            let t = f64::from(k) * 0.006;
            let w = 3.4 / p.damping * (1.0 - (-p.damping * t / p.inertia).exp());
            let expect = w / (std::f64::consts::TAU / f64::from(1u32 << 20));
            assert!((f64::from(vel) - expect).abs() <= 1.0, "{vel} vs {expect}");
            seen += 1;
        } else {
            assert!(f.is_none(), "TPDO1 on SYNC {k}");
        }
    }
    assert_eq!(seen, 3);
}

#[test]
fn cia402_enable_sequence_and_torque_gating() {
    let mut n = booted(settings(Timing::RealTime));
    nmt(&mut n, NmtCommand::Start, MS(1));
    let steps = [
        (0x0006u16, Cia402State::ReadyToSwitchOn),
        (0x0007, Cia402State::SwitchedOn),
        (0x000F, Cia402State::OperationEnabled),
    ];
    for (cw, st) in steps {
        // Torque is commanded all along but acts only in Operation enabled.
        n.on_frame(&rpdo1(cw, 500), MS(2));
        assert_eq!(n.drive_state(), st);
        let expect = if st == Cia402State::OperationEnabled {
            1.7
        } else {
            0.0
        };
        assert!(
            (n.torque() - expect).abs() < 1e-12,
            "{st:?}: {}",
            n.torque()
        );
    }
    // 0x6072 limits: 1500 ‰ asked, 1000 ‰ applied, internal limit bit 11 set.
    n.on_frame(&rpdo1(0x000F, 1500), MS(3));
    assert!((n.torque() - 3.4).abs() < 1e-12);
    assert_ne!(n.statusword() & (1 << 11), 0);
    let out = n.on_frame(&sync_frame(), MS(4));
    let (sw, _) = tpdo1(&out).unwrap();
    assert_eq!(
        Cia402State::from_statusword(sw),
        Some(Cia402State::OperationEnabled)
    );
    // Disable operation: torque off at once.
    n.on_frame(&rpdo1(0x0007, 1500), MS(5));
    assert_eq!(n.torque(), 0.0);
    // Leaving Operational disables the drive.
    n.on_frame(&rpdo1(0x000F, 100), MS(6));
    nmt(&mut n, NmtCommand::EnterPreOperational, MS(7));
    assert_eq!(n.drive_state(), Cia402State::SwitchOnDisabled);
}

#[test]
fn lockstep_constant_torque_follows_the_closed_form() {
    let mut n = booted(settings(Timing::Lockstep));
    let pm = 100i16; // 0.34 N·m
    enable(&mut n, pm, MS(1));
    let p = n.settings().plant;
    let m = 0.34;
    for k in 0..=300u32 {
        // Wall time is irrelevant in lockstep: feed SYNCs at odd instants.
        let out = n.on_frame(
            &sync_frame(),
            MS(2) + Duration::from_micros(u64::from(k) * 37),
        );
        let (_, c) = tpdo1(&out).unwrap();
        let t = f64::from(k) * 0.006;
        let theta = counts_to_rad(c);
        let expect = closed_form(p, m, t);
        if k == 0 {
            assert_eq!(c, 0);
        } else {
            assert_within_half_a_count(theta, expect, &format!("k={k}"));
        }
    }
}

#[test]
fn torque_on_receipt_vs_next_sync() {
    let pm = 200i16; // 0.68 N·m
    let m = 0.68;
    for apply in [TorqueApply::OnReceipt, TorqueApply::NextSync] {
        let mut s = settings(Timing::Lockstep);
        s.torque_apply = apply;
        let mut n = booted(s);
        enable(&mut n, 0, MS(1));
        let p = n.settings().plant;
        let out = n.on_frame(&sync_frame(), MS(2)); // SYNC 0: θ = 0
        assert_eq!(tpdo1(&out).unwrap().1, 0);
        n.on_frame(&rpdo1(0x000F, pm), MS(3));
        let acting = n.torque();
        let th1 = counts_to_rad(tpdo1(&n.on_frame(&sync_frame(), MS(8))).unwrap().1);
        let th2 = counts_to_rad(tpdo1(&n.on_frame(&sync_frame(), MS(14))).unwrap().1);
        match apply {
            TorqueApply::OnReceipt => {
                assert!((acting - m).abs() < 1e-12);
                let e1 = closed_form(p, m, 0.006);
                let e2 = closed_form(p, m, 0.012);
                assert_within_half_a_count(th1, e1, "SYNC 1, on receipt");
                assert_within_half_a_count(th2, e2, "SYNC 2, on receipt");
            }
            TorqueApply::NextSync => {
                assert_eq!(acting, 0.0);
                assert_eq!(th1, 0.0);
                let e2 = closed_form(p, m, 0.006);
                assert_within_half_a_count(th2, e2, "SYNC 2, next SYNC");
            }
        }
    }
}

#[test]
fn real_time_integrates_piecewise_between_events() {
    let mut n = booted(settings(Timing::RealTime));
    enable(&mut n, 0, Duration::ZERO);
    // Torque steps on at t = 0.1 s (RPDO), sampled by a SYNC at 0.5 s: θ = θ_cf(0.4 s).
    n.on_frame(&rpdo1(0x000F, 300), MS(100));
    let out = n.on_frame(&sync_frame(), MS(500));
    let p = n.settings().plant;
    let theta = counts_to_rad(tpdo1(&out).unwrap().1);
    let expect = closed_form(p, 1.02, 0.4);
    assert_within_half_a_count(theta, expect, "SYNC at 0.5 s");
    // Torque off at 0.5 s: from then on the speed decays, ω(t) = ω0 e^{−B t/J}.
    let w0 = n.plant_state().speed;
    n.on_frame(&rpdo1(0x0007, 300), MS(500));
    n.poll(MS(1500));
    let w = n.plant_state().speed;
    let expect = w0 * (-p.damping / p.inertia).exp();
    assert!((w - expect).abs() <= 1e-9 * w0.abs(), "{w} vs {expect}");
}

#[test]
fn host_heartbeat_timeout_faults_with_emcy_0x8130() {
    let mut s = settings(Timing::RealTime);
    s.consumer = Some((NodeId::new(1).unwrap(), 100));
    let mut n = booted(s);
    enable(&mut n, 100, MS(1));
    // Not armed before the host's first heartbeat.
    assert!(emcys(&n.poll(MS(500))).is_empty());
    n.on_frame(&frame(0x701, &[0x05]), MS(600));
    assert!(emcys(&n.poll(MS(700))).is_empty());
    let out = n.poll(MS(701));
    let e = emcys(&out);
    assert_eq!(e.len(), 1, "{out:?}");
    assert_eq!(e[0].code, 0x8130);
    assert_eq!(e[0].register, 0x11);
    assert_eq!(e[0].manufacturer[0], HEARTBEAT_LOSS);
    assert_eq!(n.drive_state(), Cia402State::Fault);
    assert_eq!(n.torque(), 0.0);
    assert_eq!(n.nmt_state(), NmtState::PreOperational);
    assert_eq!(read(&mut n, 0x603F, 0).unwrap().to_u16(), Ok(0x8130));
    assert_eq!(read(&mut n, 0x1001, 0).unwrap().to_u8(), Ok(0x11));
    // Fault reset: EMCY 0x0000, error objects cleared, Switch on disabled.
    write(&mut n, 0x6040, 0, &0x0080u16.to_le_bytes()).unwrap();
    assert_eq!(n.drive_state(), Cia402State::SwitchOnDisabled);
    assert_eq!(read(&mut n, 0x603F, 0).unwrap().to_u16(), Ok(0));
    assert_eq!(read(&mut n, 0x1001, 0).unwrap().to_u8(), Ok(0));
}

#[test]
fn fault_reset_sends_the_error_reset_emcy() {
    let mut s = settings(Timing::Lockstep);
    s.faults.fault_at = Some(MS(50).into());
    let mut n = booted(s);
    enable(&mut n, 100, MS(1));
    assert!(emcys(&n.poll(MS(49))).is_empty());
    let e = emcys(&n.poll(MS(50)));
    assert_eq!(e.len(), 1);
    assert_eq!((e[0].code, e[0].register), (0x2310, 0x03));
    assert_eq!(n.drive_state(), Cia402State::Fault);
    assert_eq!(n.nmt_state(), NmtState::Operational);
    assert!(emcys(&n.poll(MS(60))).is_empty(), "a fault is raised once");
    let out = n.on_frame(&rpdo1(0x0080, 0), MS(61));
    let e = emcys(&out);
    assert_eq!(e.len(), 1);
    assert!(e[0].is_reset());
}

/// A fault at a SYNC count (`Trigger::Sync`) counts every SYNC the node is handed: those the
/// injected drops lose and those it gets while NMT Stopped too (the host's cycles, not the
/// node's answers). With every SYNC dropped, the fault at SYNC 3 comes with the third and not
/// the second; with the node Stopped, likewise; time alone never raises it. SYNC 0 is refused.
#[test]
fn a_fault_at_a_sync_count_counts_dropped_syncs_and_those_while_stopped() {
    for stopped in [false, true] {
        let mut s = settings(Timing::Lockstep);
        s.faults.fault_at = Some(Trigger::Sync(3));
        if !stopped {
            s.faults.sync_drop_rate = 1.0;
        }
        let mut n = booted(s);
        enable(&mut n, 100, MS(1));
        if stopped {
            n.on_frame(&NmtCommand::Stop.encode(None), MS(2));
            assert_eq!(n.nmt_state(), NmtState::Stopped);
        }
        assert!(emcys(&n.poll(Duration::from_secs(3600))).is_empty());
        for k in 1..=2u64 {
            let out = n.on_frame(&sync_frame(), MS(10 * k));
            assert!(emcys(&out).is_empty(), "SYNC {k}");
            assert!(tpdo1(&out).is_none(), "SYNC {k}: no answer");
        }
        n.on_frame(&sync_frame(), MS(30));
        assert_eq!(n.drive_state(), Cia402State::Fault, "stopped: {stopped}");
    }
    let mut s = settings(Timing::Lockstep);
    s.faults.stop_heartbeat_at = Some(Trigger::Sync(0));
    assert_eq!(RotorNode::new(s).err(), Some(SettingsError::SyncCount));
}

#[test]
fn sync_loss_faults_in_real_time() {
    let mut n = booted(settings(Timing::RealTime));
    enable(&mut n, 100, MS(1));
    // No watchdog before the first SYNC in Operation enabled.
    assert!(emcys(&n.poll(MS(100))).is_empty());
    n.on_frame(&sync_frame(), MS(100));
    // 3 × 6 ms = 18 ms.
    assert!(emcys(&n.poll(MS(118))).is_empty());
    let e = emcys(&n.poll(MS(119)));
    assert_eq!(e.len(), 1);
    assert_eq!((e[0].code, e[0].manufacturer[0]), (0x8130, SYNC_LOSS));
    assert_eq!(n.drive_state(), Cia402State::Fault);
}

#[test]
fn rpdo_deadline_and_short_rpdo() {
    let mut n = booted(settings(Timing::RealTime));
    write(&mut n, 0x1400, 5, &50u16.to_le_bytes()).unwrap();
    enable(&mut n, 0, MS(1));
    let e = emcys(&n.on_frame(&frame(0x205, &[0x0F]), MS(10)));
    assert_eq!(e.len(), 1);
    assert_eq!(e[0].code, 0x8210);
    assert_eq!(n.drive_state(), Cia402State::OperationEnabled);
    assert!(emcys(&n.poll(MS(51))).is_empty());
    let e = emcys(&n.poll(MS(52)));
    assert_eq!(e.len(), 1);
    assert_eq!(e[0].code, 0x8250);
    assert_eq!(n.drive_state(), Cia402State::Fault);
    assert_eq!(n.nmt_state(), NmtState::PreOperational);
}

#[test]
fn synchronous_rpdo_is_held_until_the_next_sync() {
    let mut n = booted(settings(Timing::RealTime));
    write(&mut n, 0x1400, 2, &[1]).unwrap();
    nmt(&mut n, NmtCommand::Start, MS(1));
    n.on_frame(&rpdo1(0x0006, 0), MS(2));
    assert_eq!(n.drive_state(), Cia402State::SwitchOnDisabled);
    n.on_frame(&sync_frame(), MS(3));
    assert_eq!(n.drive_state(), Cia402State::ReadyToSwitchOn);
}

#[test]
fn fault_injection_drops_delays_noise_and_silence() {
    // Drops: a seeded share of received frames.
    let mut s = settings(Timing::Lockstep);
    s.faults.drop_rate = 0.25;
    s.faults.seed = 7;
    let mut n = booted(s);
    for k in 0..10_000u64 {
        n.on_frame(&frame(0x123, &[]), Duration::from_micros(k));
    }
    let d = n.stats().dropped as f64;
    // Binomial(10 000, 0.25): σ ≈ 43.
    assert!((d - 2500.0).abs() < 5.0 * 43.3, "{d}");

    // TPDO delay: the TPDO leaves from poll, D after its SYNC.
    let mut s = settings(Timing::Lockstep);
    s.faults.tpdo_delay = Duration::from_micros(700);
    let mut n = booted(s);
    nmt(&mut n, NmtCommand::Start, MS(1));
    assert!(tpdo1(&n.on_frame(&sync_frame(), MS(10))).is_none());
    assert_eq!(n.next_deadline(), Some(MS(10) + Duration::from_micros(700)));
    assert!(tpdo1(&n.poll(MS(10) + Duration::from_micros(699))).is_none());
    assert!(tpdo1(&n.poll(MS(10) + Duration::from_micros(700))).is_some());

    // Encoder noise: within ±N counts of the true (zero) position, and not constant.
    let mut s = settings(Timing::Lockstep);
    s.faults.encoder_noise = 3;
    let mut n = booted(s);
    nmt(&mut n, NmtCommand::Start, MS(1));
    let mut seen = std::collections::BTreeSet::new();
    for k in 0..200 {
        let (_, c) = tpdo1(&n.on_frame(&sync_frame(), MS(2 + k))).unwrap();
        assert!((-3..=3).contains(&c), "{c}");
        seen.insert(c);
    }
    assert_eq!(seen.len(), 7);

    // Heartbeat silence from T on.
    let mut s = settings(Timing::Lockstep);
    s.faults.stop_heartbeat_at = Some(MS(250).into());
    let mut n = booted(s);
    assert_eq!(n.poll(MS(200)).len(), 1);
    assert!(n.poll(MS(300)).is_empty());
    assert!(n.poll(MS(400)).is_empty());
}

#[test]
fn bad_settings_are_refused() {
    let mut s = settings(Timing::RealTime);
    s.plant.inertia = 0.0;
    assert!(matches!(RotorNode::new(s), Err(SettingsError::Plant(..))));
    let mut s = settings(Timing::RealTime);
    s.faults.drop_rate = 1.5;
    assert!(matches!(RotorNode::new(s), Err(SettingsError::DropRate(_))));
    let mut s = settings(Timing::RealTime);
    s.period = Duration::ZERO;
    assert!(matches!(RotorNode::new(s), Err(SettingsError::Period)));
}

#[test]
fn runs_in_a_thread_on_the_memory_bus() {
    use crate::bus::memory::MemoryHub;
    use crate::bus::{BusEvent, CanBus};
    let (rotor_end, mut host) = MemoryHub::pair(256);
    let h = spawn_on_bus(rotor_end, settings(Timing::RealTime)).unwrap();
    let first = host.recv(Duration::from_secs(5)).unwrap();
    assert_eq!(first, Some(BusEvent::Frame(frame(0x705, &[0]))));
    // An SDO upload of 0x1000 across threads.
    host.send(&frame(0x605, &[0x40, 0x00, 0x10, 0, 0, 0, 0, 0]))
        .unwrap();
    let mut answer = None;
    for _ in 0..10 {
        if let Some(BusEvent::Frame(f)) = host.recv(Duration::from_secs(5)).unwrap() {
            if f.id == 0x585 {
                answer = Some(f);
                break;
            }
        }
    }
    assert_eq!(
        answer.unwrap().data,
        [0x43, 0x00, 0x10, 0x00, 0x92, 0x01, 0x02, 0x00]
    );
    let stats = h.stop().unwrap();
    assert_eq!(stats.dropped, 0);
}

#[test]
fn event_timer_tpdo_only_in_operational() {
    let mut s = settings(Timing::Lockstep);
    s.heartbeat_ms = 0;
    let mut n = booted(s);
    write(&mut n, 0x1801, 2, &[255]).unwrap();
    write(&mut n, 0x1801, 5, &10u16.to_le_bytes()).unwrap();
    // Pre-operational: nothing pending, no deadline.
    assert_eq!(n.next_deadline(), None);
    nmt(&mut n, NmtCommand::Start, MS(100));
    assert_eq!(n.next_deadline(), Some(MS(110)));
    assert!(n.poll(MS(109)).is_empty());
    let out = n.poll(MS(110));
    assert_eq!(out.len(), 1);
    assert_eq!(out.as_slice()[0].id, 0x285);
    assert_eq!(out.as_slice()[0].len, 7);
    assert_eq!(n.next_deadline(), Some(MS(120)));
    // SYNCs do not fire an event-driven TPDO.
    assert!(n
        .on_frame(&sync_frame(), MS(111))
        .iter()
        .all(|f| f.id != 0x285));
}

#[test]
fn lockstep_coulomb_friction_sticks_below_c_and_slips_above_with_m_minus_c() {
    // c = 0.1 N·m: 0.068 N·m (20 ‰ of 3.4) never moves it; 0.34 N·m moves it as the frictionless
    // closed form under M − c = 0.24 N·m.
    for (pm, m_eff) in [(20i16, 0.0), (100, 0.34 - 0.1)] {
        let mut s = settings(Timing::Lockstep);
        s.real_world.coulomb = 0.1;
        let mut n = booted(s);
        enable(&mut n, pm, MS(1));
        let p = n.settings().plant;
        for k in 0..=200u32 {
            let out = n.on_frame(&sync_frame(), MS(2) + MS(u64::from(k)));
            let (_, c) = tpdo1(&out).unwrap();
            let t = f64::from(k) * 0.006;
            let theta = counts_to_rad(c);
            let expect = if m_eff == 0.0 {
                0.0
            } else {
                closed_form(p, m_eff, t)
            };
            assert!(
                (theta - expect).abs() <= 1e-5 + 1e-6 * expect,
                "pm={pm} k={k}: {theta} vs {expect}"
            );
        }
    }
}

#[test]
fn rotor_table_overrides_the_plant_for_the_rotor_only() {
    let text = "[plant]\ninertia = 1.0e-3\ndamping = 2.0e-3\n\n[controller]\nlaw = \"pid\"\n\
                period = 0.006\nkp = 0.25\nki = 0.005\nkd = 0.035\n\n\
                [rotor]\ninertia = 1.2e-3\ncoulomb = 0.02\n";
    let cfg = Config::parse(text, std::path::Path::new("t.toml")).unwrap();
    let s = RotorSettings::from_config(&cfg, node_id(), Timing::Lockstep).unwrap();
    assert_eq!(s.plant.inertia, 1.2e-3);
    assert_eq!(s.plant.damping, 2.0e-3);
    assert_eq!(s.real_world.coulomb, 0.02);
    // The model the daemon and the tools use is still [plant].
    assert_eq!(cfg.plant.unwrap().inertia, 1.0e-3);
    let bad = text.replace("coulomb = 0.02", "coulomb = -1.0");
    let e = Config::parse(&bad, std::path::Path::new("t.toml")).unwrap_err();
    assert!(e.to_string().contains("[rotor].coulomb"), "{e}");
    assert_eq!(e.line, Some(14));
    let unknown = text.replace("coulomb = 0.02", "coulomb_friction = 0.02");
    assert!(Config::parse(&unknown, std::path::Path::new("t.toml")).is_err());
}

#[path = "tests_commission.rs"]
mod commission;

#[path = "tests_real_world.rs"]
mod real_world;

#[path = "tests_homing.rs"]
mod homing;
