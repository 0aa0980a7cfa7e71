//! The drive driver on a real SocketCAN interface (vcan0) against the virtual rotor running on
//! its own socket in a thread: bring-up, 1000 cycles, and θ(t) under constant torque within half
//! an encoder count of the closed form. Run with `scripts/can-tests` (the interface name comes from
//! FRACAXIS_CAN_IF, default vcan0). The rotor runs in lockstep timing, so the check holds
//! however slow the machine (an emulated VM) is.

#[path = "support/rotor_rig.rs"]
mod rig;

use std::time::Duration;

use fracaxis::bus::socketcan::SocketCanBus;
use fracaxis::canopen::{ModeOfOperation, NodeId};
use fracaxis::drive::{Drive, DriveSettings, HostMode};
use fracaxis::rotor::{spawn_on_bus, RotorSettings, Timing};

fn iface() -> String {
    std::env::var("FRACAXIS_CAN_IF").unwrap_or_else(|_| "vcan0".into())
}

#[test]
#[ignore = "needs vcan0: run through scripts/with-vcan"]
fn bring_up_and_constant_torque_on_vcan() {
    let node = NodeId::new(1).unwrap();
    let rotor = RotorSettings::paper(node, Timing::Lockstep);
    let _h = spawn_on_bus(SocketCanBus::open(&iface()).unwrap(), rotor.clone()).unwrap();
    let mut clock = fracaxis::rt::monotonic;
    let host = SocketCanBus::open(&iface()).unwrap();
    // The TPDO window is wall time: the emulated VM can stall the rotor's thread for tens of
    // milliseconds (seen: one TPDO past 50 ms on the PREEMPT_RT guest beside a build). In lockstep
    // θ does not depend on when the answer comes, so the window only guards against a hang.
    let settings = DriveSettings {
        tpdo_timeout: Duration::from_millis(500),
        ..rig::settings(node)
    };
    let mut d = Drive::bring_up(host, settings, &mut clock).unwrap();
    assert!((d.info().rated_torque - 3.4).abs() < 1e-12);
    assert_eq!(d.info().counts_per_rev, 1 << 20);
    assert_eq!(d.info().mode, ModeOfOperation::CyclicSyncTorque);
    d.run_until_enabled(&mut clock, Duration::from_millis(1))
        .unwrap();
    assert_eq!(d.mode(), HostMode::Running);
    // Held to the closed form θ(t) within half a count inside.
    let worst = rig::constant_torque_run(&mut d, &mut clock, &rotor, 100, 1000);
    println!("largest error of θ over 1000 cycles: {worst:.3} counts");
    d.safe_stop(&mut clock, Duration::from_millis(1)).unwrap();
}
