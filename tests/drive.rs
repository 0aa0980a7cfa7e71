//! The drive driver against a scripted fake CiA 402 slave on the in-memory bus (a thread):
//! bring-up and its failures, 1000 cycles, and every fault path with its `FaultKind`; the
//! feedback TPDO2 (`[drive].feedback`): mapped, read, refused, missed.

#[path = "support/drive_cycle.rs"]
mod cycle_support;
#[path = "support/fake_drive.rs"]
mod fake;

use cycle_support::cycle;

use std::sync::atomic::Ordering;
use std::sync::Arc;
use std::time::Duration;

use fracaxis::bus::memory::{MemoryEndpoint, MemoryHub};
use fracaxis::bus::{BusError, CanBus};
use fracaxis::canopen::{AbortOrigin, Cia402State, ModeOfOperation, NmtState, NodeId};
use fracaxis::drive::{
    Actual, BringUpCause, BringUpStep, Drive, DriveFault, DriveSettings, Feedback, HostMode,
};
use fracaxis::servo::FaultKind;

const NODE: u8 = 5;

fn settings() -> DriveSettings {
    DriveSettings {
        node_id: NodeId::new(NODE).unwrap(),
        host_node_id: NodeId::new(100).unwrap(),
        sdo_timeout: Duration::from_millis(500),
        boot_timeout: Duration::from_secs(2),
        drive_heartbeat_ms: 20,
        host_heartbeat_ms: 20,
        heartbeat_timeout_factor: 10,
        tpdo_timeout: Duration::from_millis(50),
        tpdo_missing_limit: 3,
        enable_timeout: Duration::from_secs(2),
        ..DriveSettings::default()
    }
}

struct Rig {
    drive: Drive<MemoryEndpoint>,
    knobs: Arc<fake::Knobs>,
    injector: MemoryEndpoint,
    slave: Option<std::thread::JoinHandle<()>>,
}

impl Drop for Rig {
    fn drop(&mut self) {
        self.knobs.stop.store(true, Ordering::SeqCst);
        if let Some(t) = self.slave.take() {
            let _ = t.join();
        }
    }
}

fn start(knobs: fake::Knobs) -> Result<Rig, (fracaxis::drive::BringUpError, Arc<fake::Knobs>)> {
    start_with(settings(), knobs)
}

fn start_with(
    settings: DriveSettings,
    knobs: fake::Knobs,
) -> Result<Rig, (fracaxis::drive::BringUpError, Arc<fake::Knobs>)> {
    let knobs = Arc::new(knobs);
    let mut eps = MemoryHub::hub(3, 256);
    let injector = eps.pop().unwrap();
    let slave_ep = eps.pop().unwrap();
    let host = eps.pop().unwrap();
    let slave = fake::spawn(slave_ep, NodeId::new(NODE).unwrap(), knobs.clone());
    match Drive::bring_up(host, settings, fracaxis::rt::monotonic) {
        Ok(drive) => Ok(Rig {
            drive,
            knobs,
            injector,
            slave: Some(slave),
        }),
        Err(e) => {
            knobs.stop.store(true, Ordering::SeqCst);
            let _ = slave.join();
            Err((e, knobs))
        }
    }
}

fn running() -> (Rig, impl FnMut() -> Duration) {
    let mut rig = start(fake::Knobs::default()).unwrap();
    let mut clock = fracaxis::rt::monotonic;
    rig.drive
        .run_until_enabled(&mut clock, Duration::from_millis(2))
        .unwrap();
    (rig, clock)
}

/// Cycle until `pred` holds for a fault (at most `n` cycles); return it.
fn cycle_until_fault(rig: &mut Rig, clock: &mut impl FnMut() -> Duration, n: usize) -> DriveFault {
    for _ in 0..n {
        if let Err(f) = cycle(&mut rig.drive, clock, 50) {
            return f;
        }
        std::thread::sleep(Duration::from_millis(2));
    }
    panic!("no fault in {n} cycles");
}

/// After a fault: the very next command had torque 0 and Disable voltage, and within two more
/// cycles the drive reports a state without torque.
fn assert_safe_within_two_cycles(rig: &mut Rig, clock: &mut impl FnMut() -> Duration) {
    assert_eq!(rig.drive.last_controlword(), 0x0000);
    assert_eq!(rig.drive.last_torque(), 0);
    assert_eq!(rig.drive.mode(), HostMode::Disabled);
    let mut states = Vec::new();
    for _ in 0..2 {
        if let Ok(Feedback::Fresh(r)) = cycle(&mut rig.drive, clock, 300) {
            states.push(r.state);
        }
        assert_eq!(rig.drive.last_controlword(), 0x0000);
        assert_eq!(rig.drive.last_torque(), 0);
    }
    // The drive answered a SYNC after the RPDOs, so it has processed them.
    assert_eq!(rig.knobs.torque.load(Ordering::SeqCst), 0);
    assert!(
        states.iter().any(|s| *s != Cia402State::OperationEnabled),
        "drive still enabled: {states:?}"
    );
}

#[test]
fn bring_up_reports_the_drives_scales_and_selects_cst() {
    let rig = start(fake::Knobs::default()).unwrap();
    let info = *rig.drive.info();
    // The fake's 0x6076 = 2500 mN·m and 0x608F = 4·2^20 increments / 4 revolutions.
    assert_eq!(info.rated_torque, 2.5);
    assert_eq!(info.counts_per_rev, 1 << 20);
    assert_eq!(info.mode, ModeOfOperation::CyclicSyncTorque);
    assert_eq!(info.mode.code(), 10);
    assert_eq!(
        Cia402State::from_statusword(info.statusword),
        Some(Cia402State::SwitchOnDisabled)
    );
    assert_eq!(rig.drive.mode(), HostMode::Disabled);
}

#[test]
fn bring_up_falls_back_to_profile_torque() {
    let knobs = fake::Knobs::default();
    knobs.no_cst.store(true, Ordering::SeqCst);
    let rig = start(knobs).unwrap();
    assert_eq!(rig.drive.info().mode, ModeOfOperation::ProfileTorque);
    assert_eq!(rig.drive.info().mode.code(), 4);
}

/// `[drive].homing_method` on a drive whose 0x6502 has no homing mode (bit 5): bring-up stops
/// at the homing step, naming 0x6502 and saying what to do instead.
#[test]
fn homing_on_a_drive_without_homing_mode_is_refused_naming_0x6502() {
    let s = DriveSettings {
        homing: Some(fracaxis::config::HomingMethod::CurrentPosition37),
        ..settings()
    };
    let (e, _) = start_with(s, fake::Knobs::default())
        .err()
        .expect("no homing mode: bring-up must fail");
    assert_eq!((e.step, e.object), (BringUpStep::Homing, Some((0x6502, 0))));
    let text = e.to_string();
    assert!(
        text.contains("no homing mode") && text.contains("ctl home"),
        "{text}"
    );
}

/// Nothing is written to a node before it has shown it is the device meant: a CiA 401 module at
/// the drive's node ID, or a drive of another product than `[drive].product_code`, is refused at
/// the identity step, naming the object, with not one SDO write sent; the right identity passes.
#[test]
fn bring_up_checks_identity_before_writing_anything() {
    let knobs = fake::Knobs::default();
    knobs.not_a_drive.store(true, Ordering::SeqCst);
    let (e, knobs) = start(knobs)
        .err()
        .expect("a CiA 401 device must be refused");
    assert_eq!(
        (e.step, e.object),
        (BringUpStep::Identity, Some((0x1000, 0)))
    );
    assert!(e.to_string().contains("not CiA 402"), "{e}");
    assert_eq!(knobs.writes.load(Ordering::SeqCst), 0);

    let wrong = DriveSettings {
        vendor_id: Some(0xAB),
        product_code: Some(8),
        ..settings()
    };
    let (e, knobs) = start_with(wrong, fake::Knobs::default())
        .err()
        .expect("another product must be refused");
    assert_eq!(
        (e.step, e.object),
        (BringUpStep::Identity, Some((0x1018, 2)))
    );
    assert!(e.to_string().contains("0x00000007"), "{e}");
    assert_eq!(knobs.writes.load(Ordering::SeqCst), 0);

    let right = DriveSettings {
        vendor_id: Some(0xAB),
        product_code: Some(7),
        ..settings()
    };
    assert!(start_with(right, fake::Knobs::default()).is_ok());
}

#[test]
fn aborted_6502_read_names_step_object_and_code() {
    let knobs = fake::Knobs::default();
    knobs.abort_6502.store(true, Ordering::SeqCst);
    let (e, _) = start(knobs).err().expect("bring-up must fail");
    assert_eq!(e.step, BringUpStep::SupportedModes);
    assert_eq!(e.object, Some((0x6502, 0)));
    assert_eq!(e.abort_code(), Some(0x0602_0000));
    assert!(matches!(
        e.cause,
        BringUpCause::Sdo {
            origin: AbortOrigin::Server,
            ..
        }
    ));
    let shown = e.to_string();
    assert!(shown.contains("6502:00"), "{shown}");
    assert!(shown.contains("0x06020000"), "{shown}");
    assert!(shown.contains("supported drive modes"), "{shown}");
}

#[test]
fn silent_drive_times_out_naming_the_step() {
    let knobs = fake::Knobs::default();
    knobs.silent.store(true, Ordering::SeqCst);
    let (e, _) = start(knobs).err().expect("bring-up must fail");
    assert_eq!(e.step, BringUpStep::WaitBoot);
    assert!(
        matches!(e.cause, BringUpCause::Timeout { waited, .. } if waited == Duration::from_secs(2))
    );
    assert!(e.to_string().contains("wait for boot-up"), "{e}");
}

#[test]
fn thousand_cycles_none_lost() {
    let (mut rig, mut clock) = running();
    assert_eq!(rig.drive.mode(), HostMode::Running);
    let mut last: Option<i32> = None;
    for k in 0..1000 {
        let torque = (k % 200) as i16 - 100;
        match cycle(&mut rig.drive, &mut clock, torque).unwrap() {
            Feedback::Fresh(r) => {
                assert_eq!(r.state, Cia402State::OperationEnabled);
                // The fake's position counts the SYNCs it answered: consecutive, none lost.
                if let Some(p) = last {
                    assert_eq!(r.position, p.wrapping_add(1), "cycle {k}");
                }
                last = Some(r.position);
            }
            Feedback::Missed { consecutive } => panic!("cycle {k}: TPDO missed ({consecutive})"),
        }
        assert_eq!(rig.drive.last_controlword(), 0x000F);
    }
    assert_eq!(rig.drive.fault(), None);
}

#[test]
fn drive_heartbeat_loss_is_heartbeat_lost() {
    let (mut rig, mut clock) = running();
    rig.knobs.mute_heartbeat.store(true, Ordering::SeqCst);
    let f = cycle_until_fault(&mut rig, &mut clock, 500);
    assert_eq!(f, DriveFault::HeartbeatLost);
    assert_eq!(f.kind(), FaultKind::HeartbeatLost);
    assert_safe_within_two_cycles(&mut rig, &mut clock);
}

#[test]
fn host_heartbeat_loss_makes_the_drive_send_emcy_8130() {
    let (mut rig, mut clock) = running();
    for _ in 0..10 {
        cycle(&mut rig.drive, &mut clock, 10).unwrap();
    }
    // The host stalls: no SYNC, no heartbeat for 2.5 × the drive's 200 ms consumer time.
    std::thread::sleep(Duration::from_millis(500));
    let f = cycle_until_fault(&mut rig, &mut clock, 50);
    assert_eq!(f.kind(), FaultKind::Emcy { code: 0x8130 });
    assert_safe_within_two_cycles(&mut rig, &mut clock);
}

#[test]
fn emcy_is_a_fault_with_its_code() {
    let (mut rig, mut clock) = running();
    rig.knobs.emcy_on_fault.store(true, Ordering::SeqCst);
    rig.knobs.fault.store(true, Ordering::SeqCst);
    let f = cycle_until_fault(&mut rig, &mut clock, 100);
    assert_eq!(f.kind(), FaultKind::Emcy { code: 0x2310 });
    assert_safe_within_two_cycles(&mut rig, &mut clock);
}

#[test]
fn statusword_fault_then_fault_reset_and_enable_again() {
    let (mut rig, mut clock) = running();
    rig.knobs.fault.store(true, Ordering::SeqCst);
    let f = cycle_until_fault(&mut rig, &mut clock, 100);
    assert!(matches!(f, DriveFault::StatusFault { statusword } if statusword & 0x4F == 0x08));
    assert_eq!(f.kind(), FaultKind::DriveFault);
    assert!(rig.drive.enable().is_err(), "enable refused while latched");
    rig.drive.fault_reset();
    let mut saw_reset_edge = false;
    for _ in 0..20 {
        cycle(&mut rig.drive, &mut clock, 0).unwrap();
        saw_reset_edge |= rig.drive.last_controlword() == 0x0080;
        if rig.drive.mode() == HostMode::Disabled {
            break;
        }
    }
    assert!(saw_reset_edge);
    assert_eq!(rig.drive.mode(), HostMode::Disabled);
    assert_eq!(rig.drive.state(), Some(Cia402State::SwitchOnDisabled));
    rig.drive
        .run_until_enabled(&mut clock, Duration::from_millis(2))
        .unwrap();
    assert_eq!(rig.drive.state(), Some(Cia402State::OperationEnabled));
}

#[test]
fn a_rebooted_drive_stays_faulted_through_a_fault_reset() {
    let (mut rig, mut clock) = running();
    cycle(&mut rig.drive, &mut clock, 10).unwrap();
    // A boot-up message: the drive reset itself and lost the PDO mapping of the bring-up.
    rig.injector
        .send(&fracaxis::canopen::nmt::boot_up_frame(
            NodeId::new(NODE).unwrap(),
        ))
        .unwrap();
    let f = cycle_until_fault(&mut rig, &mut clock, 10);
    assert_eq!(
        f,
        DriveFault::NmtLeftOperational {
            state: NmtState::Initialising
        }
    );
    rig.drive.fault_reset();
    let again = cycle(&mut rig.drive, &mut clock, 0).unwrap_err();
    assert_eq!(again, f, "a reset cannot bring back a lost mapping");
    assert_eq!(rig.drive.fault(), Some(f));
    assert_eq!(rig.drive.last_controlword(), 0x0000);
}

#[test]
fn bus_off_is_a_bus_error_fault_and_warnings_are_counted() {
    let (mut rig, mut clock) = running();
    rig.injector.inject_error(BusError {
        error_passive: true,
        ..BusError::default()
    });
    cycle(&mut rig.drive, &mut clock, 10).unwrap();
    assert_eq!(rig.drive.bus_warnings(), 1);
    assert_eq!(rig.drive.fault(), None);
    rig.injector.inject_error(BusError {
        bus_off: true,
        ..BusError::default()
    });
    let f = cycle_until_fault(&mut rig, &mut clock, 10);
    assert!(matches!(f, DriveFault::Bus(e) if e.bus_off));
    assert_eq!(f.kind(), FaultKind::BusError);
    assert_safe_within_two_cycles(&mut rig, &mut clock);
}

#[test]
fn tpdo_misses_count_to_the_limit() {
    let (mut rig, mut clock) = running();
    rig.knobs.drop_tpdos.store(1, Ordering::SeqCst);
    assert_eq!(
        cycle(&mut rig.drive, &mut clock, 10).unwrap(),
        Feedback::Missed { consecutive: 1 }
    );
    assert!(matches!(
        cycle(&mut rig.drive, &mut clock, 10).unwrap(),
        Feedback::Fresh(_)
    ));
    rig.knobs.drop_tpdos.store(3, Ordering::SeqCst);
    assert_eq!(
        cycle(&mut rig.drive, &mut clock, 10).unwrap(),
        Feedback::Missed { consecutive: 1 }
    );
    assert_eq!(
        cycle(&mut rig.drive, &mut clock, 10).unwrap(),
        Feedback::Missed { consecutive: 2 }
    );
    let f = cycle(&mut rig.drive, &mut clock, 10).unwrap_err();
    assert_eq!(f, DriveFault::TpdoMissing { cycles: 3 });
    assert_eq!(f.kind(), FaultKind::TpdoMissing);
    assert_safe_within_two_cycles(&mut rig, &mut clock);
}

#[test]
fn drive_leaving_operation_enabled_is_drive_disabled() {
    let (mut rig, mut clock) = running();
    // Another node on the bus disables the drive behind the host's back.
    let rpdo = NodeId::new(NODE).unwrap().rpdo(1).unwrap();
    rig.injector
        .send(&fake::frame(rpdo, &[0, 0, 0, 0]))
        .unwrap();
    let f = cycle_until_fault(&mut rig, &mut clock, 100);
    assert_eq!(
        f,
        DriveFault::Disabled {
            state: Cia402State::SwitchOnDisabled
        }
    );
    assert_eq!(f.kind(), FaultKind::DriveDisabled);
}

#[test]
fn safe_stop_disables_and_stops_pdos() {
    let (mut rig, mut clock) = running();
    for _ in 0..5 {
        cycle(&mut rig.drive, &mut clock, 200).unwrap();
    }
    rig.drive
        .safe_stop(&mut clock, Duration::from_millis(2))
        .unwrap();
    assert_eq!(rig.drive.last_controlword(), 0x0000);
    assert_eq!(rig.knobs.torque.load(Ordering::SeqCst), 0);
    assert_eq!(rig.drive.state(), Some(Cia402State::SwitchOnDisabled));
    // Pre-operational: SYNCs are no longer answered.
    let answered = rig.knobs.answered.load(Ordering::SeqCst);
    let now = clock();
    rig.drive.begin_cycle(now).unwrap();
    assert!(matches!(
        rig.drive.await_feedback(&mut clock),
        Ok(Feedback::Missed { .. }) | Err(DriveFault::NmtLeftOperational { .. })
    ));
    assert_eq!(rig.knobs.answered.load(Ordering::SeqCst), answered);
}

/// A drive without 0x6072 is limited by its rated torque (`max_torque` None); asked to write
/// [drive].max_torque into it, bring-up fails at that step naming the object and the abort.
#[test]
fn max_torque_absent_is_none_and_writing_it_fails_naming_the_object() {
    let rig = start(fake::Knobs::default()).unwrap();
    assert_eq!(rig.drive.info().max_torque, None);
    drop(rig);
    let s = DriveSettings {
        max_torque: Some(1.0),
        ..settings()
    };
    let (e, _) = start_with(s, fake::Knobs::default())
        .err()
        .expect("no 0x6072 to write");
    assert_eq!(e.step, BringUpStep::MaxTorque);
    assert_eq!(e.object, Some((0x6072, 0)));
    assert_eq!(e.abort_code(), Some(0x0602_0000));
    assert!(e.to_string().contains("6072:00"), "{e}");
    // Beyond what UNSIGNED16 per mille of the rated torque (2.5 N·m) holds: refused before any
    // write, with the figures.
    let s = DriveSettings {
        max_torque: Some(2.5 * 65.536),
        ..settings()
    };
    let (e, _) = start_with(s, fake::Knobs::default())
        .err()
        .expect("too large");
    assert_eq!(e.step, BringUpStep::MaxTorque);
    assert!(e.to_string().contains("65535"), "{e}");
}

/// CiA 402 CST: statusword bit 12 clear in Operation enabled means the target torque is
/// ignored. The fake sets it normally (the 1000 cycles above run without a fault); cleared, the
/// third TPDO1 in a row (tpdo_missing_limit = 3) faults with "drive ignores the target torque",
/// and the drive is made safe as for any fault.
#[test]
fn target_ignored_in_cst_faults_after_the_limit() {
    let (mut rig, mut clock) = running();
    for _ in 0..20 {
        cycle(&mut rig.drive, &mut clock, 50).unwrap();
        std::thread::sleep(Duration::from_millis(2));
    }
    assert_ne!(rig.drive.statusword() & (1 << 12), 0, "bit 12 set in CST");
    rig.knobs.ignore_target.store(true, Ordering::SeqCst);
    let mut fresh_before_fault = 0;
    let f = loop {
        match cycle(&mut rig.drive, &mut clock, 50) {
            Ok(Feedback::Fresh(r)) if r.statusword & (1 << 12) == 0 => fresh_before_fault += 1,
            Ok(_) => {}
            Err(f) => break f,
        }
        assert!(fresh_before_fault < 10, "no fault");
        std::thread::sleep(Duration::from_millis(2));
    };
    assert_eq!(f, DriveFault::TargetIgnored { cycles: 3 });
    assert_eq!(f.kind(), FaultKind::TargetIgnored { cycles: 3 });
    assert_eq!(fresh_before_fault, 2, "the third ignoring TPDO1 faults");
    assert_eq!(f.kind().label(), "drive ignores the target torque");
    assert_safe_within_two_cycles(&mut rig, &mut clock);
}

/// With feedback (the default) every cycle's reading carries the fake's TPDO2: velocity 10 ×
/// the position it reports in TPDO1, and as torque actual the target torque of the RPDO1 before
/// that SYNC (the command of the previous cycle).
#[test]
fn feedback_reads_tpdo2_with_each_tpdo1() {
    let (mut rig, mut clock) = running();
    assert!(rig.drive.settings().feedback);
    let mut previous: Option<i16> = None;
    for k in 0..200 {
        let torque = (k % 50) as i16 * 7 - 150;
        match cycle(&mut rig.drive, &mut clock, torque).unwrap() {
            Feedback::Fresh(r) => {
                let a = r.actual.unwrap_or_else(|| panic!("cycle {k}: no TPDO2"));
                assert_eq!(a.velocity, r.position.wrapping_mul(10), "cycle {k}");
                if let Some(p) = previous {
                    assert_eq!(a.torque, p, "cycle {k}");
                }
            }
            Feedback::Missed { consecutive } => panic!("cycle {k}: TPDO missed ({consecutive})"),
        }
        previous = Some(torque);
    }
    assert_eq!(rig.drive.feedback_misses(), 0);
    // In SI: 0x606C over the position's counts per radian, 0x6077 per mille of 0x6076.
    let info = *rig.drive.info();
    let (v, m) = Actual {
        velocity: 1000,
        torque: -250,
    }
    .si(info.counts_per_rad, info.rated_torque);
    assert!((v - 1000.0 / info.counts_per_rad).abs() < 1e-15, "{v}");
    // The fake's 0x6076 is 2500 mN·m: −250 ‰ is −0.625 N·m.
    assert!((m + 0.625).abs() < 1e-15, "{m}");
}

/// A drive without TPDO2 fails bring-up at the TPDO2 step, naming the object and the abort
/// code; with `feedback = false` the same drive comes up, and readings carry no TPDO2.
#[test]
fn a_drive_that_refuses_tpdo2_fails_bring_up_unless_feedback_is_off() {
    let knobs = fake::Knobs::default();
    knobs.no_tpdo2.store(true, Ordering::SeqCst);
    let (e, _) = start(knobs).err().expect("bring-up must fail");
    assert_eq!(e.step, BringUpStep::RemapTpdo2);
    assert_eq!(e.object.map(|(i, _)| i), Some(0x1801), "{e}");
    assert_eq!(e.abort_code(), Some(0x0602_0000));
    let shown = e.to_string();
    for part in [
        "1801:",
        "0x06020000",
        "TPDO2",
        "0x606C",
        "0x6077",
        "feedback = false",
    ] {
        assert!(shown.contains(part), "{part:?} not in {shown}");
    }

    let knobs = fake::Knobs::default();
    knobs.no_tpdo2.store(true, Ordering::SeqCst);
    let off = DriveSettings {
        feedback: false,
        ..settings()
    };
    let mut rig = start_with(off, knobs).expect("feedback off: TPDO2 is not needed");
    let mut clock = fracaxis::rt::monotonic;
    rig.drive
        .run_until_enabled(&mut clock, Duration::from_millis(2))
        .unwrap();
    for _ in 0..20 {
        match cycle(&mut rig.drive, &mut clock, 5).unwrap() {
            Feedback::Fresh(r) => assert_eq!(r.actual, None),
            other => panic!("{other:?}"),
        }
    }
    assert_eq!(rig.drive.feedback_misses(), 0);
}

/// A missing TPDO2 is counted but is not a missed exchange (TPDO1 came: the reading is fresh,
/// without `actual`); `tpdo_missing_limit` (3) in a row latch `FeedbackMissing`, a TPDO fault.
#[test]
fn tpdo2_misses_are_counted_and_fault_at_the_limit() {
    let (mut rig, mut clock) = running();
    rig.knobs.drop_tpdo2.store(2, Ordering::SeqCst);
    for _ in 0..2 {
        match cycle(&mut rig.drive, &mut clock, 10).unwrap() {
            Feedback::Fresh(r) => assert_eq!(r.actual, None),
            other => panic!("{other:?}"),
        }
    }
    match cycle(&mut rig.drive, &mut clock, 10).unwrap() {
        Feedback::Fresh(r) => assert!(r.actual.is_some()),
        other => panic!("{other:?}"),
    }
    assert_eq!(rig.drive.feedback_misses(), 2);
    assert_eq!(rig.drive.fault(), None);
    rig.knobs.drop_tpdo2.store(3, Ordering::SeqCst);
    for _ in 0..2 {
        assert!(matches!(
            cycle(&mut rig.drive, &mut clock, 10).unwrap(),
            Feedback::Fresh(_)
        ));
    }
    let f = cycle(&mut rig.drive, &mut clock, 10).unwrap_err();
    assert_eq!(f, DriveFault::FeedbackMissing { cycles: 3 });
    assert_eq!(f.kind(), FaultKind::TpdoMissing);
    assert!(f.to_string().contains("TPDO2"), "{f}");
    assert_eq!(rig.drive.feedback_misses(), 5);
    assert_safe_within_two_cycles(&mut rig, &mut clock);
}
