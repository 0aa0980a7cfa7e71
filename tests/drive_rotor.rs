//! The drive driver against the virtual rotor (`fracaxis::rotor`) on the in-memory bus, the
//! rotor in its own thread: bring-up reports the rotor's scales, 1000 cycles of constant torque
//! follow the closed form, and the heartbeat/EMCY fault paths in both directions, with the
//! fault reset of a rotor that went Pre-operational.

#[path = "support/sdo_probe.rs"]
mod probe;
#[path = "support/rotor_rig.rs"]
mod rig;

use std::time::Duration;

use fracaxis::bus::memory::{MemoryEndpoint, MemoryHub};
use fracaxis::canopen::{Cia402State, ModeOfOperation, NodeId};
use fracaxis::drive::{Drive, DriveFault, HostMode};
use fracaxis::rotor::{spawn_on_bus, RotorHandle, RotorSettings, Timing, HEARTBEAT_LOSS};
use fracaxis::servo::FaultKind;

fn node() -> NodeId {
    NodeId::new(1).unwrap()
}

fn start(rotor: RotorSettings) -> (Drive<MemoryEndpoint>, RotorHandle, impl FnMut() -> Duration) {
    let (host, slave) = MemoryHub::pair(512);
    let handle = spawn_on_bus(slave, rotor).unwrap();
    let mut clock = fracaxis::rt::monotonic;
    let mut d = Drive::bring_up(host, rig::settings(node()), &mut clock).unwrap();
    d.run_until_enabled(&mut clock, Duration::from_millis(1))
        .unwrap();
    (d, handle, clock)
}

fn until_fault(d: &mut Drive<MemoryEndpoint>, clock: &mut impl FnMut() -> Duration) -> DriveFault {
    for _ in 0..2000 {
        if let Err(f) = rig::cycle(d, clock, 10) {
            return f;
        }
        std::thread::sleep(Duration::from_millis(1));
    }
    panic!("no fault");
}

#[test]
fn bring_up_reports_the_rotors_scales() {
    let mut rotor = RotorSettings::paper(node(), Timing::Lockstep);
    rotor.rated_torque = 2.2;
    rotor.counts_per_rev = 1 << 17;
    let (d, _h, _) = start(rotor);
    assert!((d.info().rated_torque - 2.2).abs() < 1e-12);
    assert_eq!(d.info().counts_per_rev, 1 << 17);
    assert_eq!(d.info().mode, ModeOfOperation::CyclicSyncTorque);
    assert_eq!(d.mode(), HostMode::Running);
}

#[test]
fn thousand_cycles_of_constant_torque_follow_the_closed_form() {
    let rotor = RotorSettings::paper(node(), Timing::Lockstep);
    let (mut d, _h, mut clock) = start(rotor.clone());
    // Held to the closed form θ(t) within half a count inside.
    rig::constant_torque_run(&mut d, &mut clock, &rotor, 100, 1000);
    assert_eq!(d.fault(), None);
}

#[test]
fn rotor_heartbeat_stop_is_heartbeat_lost() {
    let mut rotor = RotorSettings::paper(node(), Timing::Lockstep);
    rotor.faults.stop_heartbeat_at = Some(Duration::from_millis(600).into());
    let (mut d, _h, mut clock) = start(rotor);
    let f = until_fault(&mut d, &mut clock);
    assert_eq!(f.kind(), FaultKind::HeartbeatLost);
    assert_eq!((d.last_controlword(), d.last_torque()), (0, 0));
}

#[test]
fn host_stall_makes_the_rotor_send_emcy_8130() {
    let (mut d, _h, mut clock) = start(RotorSettings::paper(node(), Timing::Lockstep));
    for _ in 0..20 {
        rig::cycle(&mut d, &mut clock, 10).unwrap();
    }
    // Host heartbeat 20 ms × 10 = 200 ms at the rotor; stall 350 ms (the rotor's lockstep
    // SYNC watchdog is 500 ms, so it is the heartbeat consumer that fires).
    std::thread::sleep(Duration::from_millis(350));
    let f = until_fault(&mut d, &mut clock);
    match f {
        DriveFault::Emcy(e) => {
            assert_eq!(e.code, 0x8130);
            assert_eq!(e.manufacturer[0], HEARTBEAT_LOSS);
        }
        other => panic!("expected EMCY 0x8130, got {other}"),
    }
    assert_eq!(f.kind(), FaultKind::Emcy { code: 0x8130 });
    // The next two cycles command torque, and the host sends none: Disable voltage and 0 ‰.
    for _ in 0..2 {
        let _ = rig::cycle(&mut d, &mut clock, 300);
        assert_eq!((d.last_controlword(), d.last_torque()), (0, 0));
    }
    // The rotor went Pre-operational with its Fault (as a drive does on heartbeat loss, 0x1029):
    // its TPDOs stopped, so its state is read over SDO (which Pre-operational still serves):
    // the drive's own statusword says Fault and its 0x6077 says no torque.
    assert!(!matches!(
        rig::cycle(&mut d, &mut clock, 0),
        Ok(fracaxis::drive::Feedback::Fresh(_))
    ));
    let sw = probe::read(d.bus_mut(), node(), 0x6041, 0)
        .unwrap()
        .to_u16()
        .unwrap();
    assert_eq!(
        Cia402State::from_statusword(sw),
        Some(Cia402State::Fault),
        "statusword {sw:#06x}"
    );
    let tq = probe::read(d.bus_mut(), node(), 0x6077, 0)
        .unwrap()
        .to_i16()
        .unwrap();
    assert_eq!(tq, 0, "0x6077 = {tq} ‰ in Fault");
    // A fault reset starts it again (NMT start) and clears its Fault.
    d.fault_reset();
    for _ in 0..20 {
        rig::cycle(&mut d, &mut clock, 0).unwrap();
        if d.mode() == HostMode::Disabled {
            break;
        }
        std::thread::sleep(Duration::from_millis(1));
    }
    assert_eq!(d.mode(), HostMode::Disabled, "the reset did not end");
    assert_eq!(d.fault(), None);
    d.run_until_enabled(&mut clock, Duration::from_millis(1))
        .unwrap();
    assert_eq!(d.state(), Some(Cia402State::OperationEnabled));
}

#[test]
fn rotor_fault_is_emcy_2310() {
    let mut rotor = RotorSettings::paper(node(), Timing::Lockstep);
    rotor.faults.fault_at = Some(Duration::from_millis(700).into());
    let (mut d, _h, mut clock) = start(rotor);
    let f = until_fault(&mut d, &mut clock);
    assert_eq!(f.kind(), FaultKind::Emcy { code: 0x2310 });
}

#[test]
fn safe_stop_on_the_rotor() {
    let (mut d, _h, mut clock) = start(RotorSettings::paper(node(), Timing::Lockstep));
    for _ in 0..50 {
        rig::cycle(&mut d, &mut clock, 200).unwrap();
    }
    d.safe_stop(&mut clock, Duration::from_millis(1)).unwrap();
    // The rotor holds Quick stop active (it has no ramp end); safe_stop then disables voltage.
    assert_eq!((d.last_controlword(), d.last_torque()), (0, 0));
    assert_eq!(d.mode(), HostMode::Disabled);
    let now = clock();
    d.begin_cycle(now).unwrap();
    // Pre-operational: no more TPDOs.
    assert!(!matches!(
        d.await_feedback(&mut clock),
        Ok(fracaxis::drive::Feedback::Fresh(_))
    ));
}

#[test]
fn after_a_safe_stop_the_host_may_go_silent_without_faulting_the_rotor() {
    use fracaxis::bus::{BusEvent, CanBus};
    use fracaxis::canopen::emcy::Emcy;
    let (mut d, _h, mut clock) = start(RotorSettings::paper(node(), Timing::Lockstep));
    for _ in 0..20 {
        rig::cycle(&mut d, &mut clock, 100).unwrap();
    }
    d.safe_stop(&mut clock, Duration::from_millis(1)).unwrap();
    // The host exits: no more heartbeats. The rotor's consumer of them (20 ms × 10 = 200 ms)
    // must have been disarmed, or it faults with EMCY 0x8130 (heartbeat loss).
    let clock2 = fracaxis::rt::monotonic;
    let mut emcys = Vec::new();
    while clock2() < Duration::from_millis(700) {
        if let Ok(Some(BusEvent::Frame(f))) = d.bus_mut().recv(Duration::from_millis(50)) {
            if let Some((n, e)) = Emcy::decode(&f) {
                if n == node() && e.code != 0 {
                    emcys.push(e.code);
                }
            }
        }
    }
    assert_eq!(
        emcys,
        Vec::<u16>::new(),
        "EMCY from the rotor after a clean stop"
    );
}
