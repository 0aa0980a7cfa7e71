//! The commissioning writes of bring-up (issue 10) over a real SocketCAN interface (vcan0; name
//! from `FRACAXIS_CAN_IF`) against the `virtual-rotor` binary: fracaxis' drive driver writes
//! 0x1006 and 0x60C2 from the period and 0x607E, read back by SDO from the rotor process; a
//! rotor whose period the host's 0x60C2 does not match refuses Operation enabled with EMCY 0x6320.
//! Run through `scripts/can-tests`. Each test has its own node ID.

use std::process::{Child, Command, Stdio};
use std::time::Duration;

use fracaxis::bus::socketcan::SocketCanBus;
use fracaxis::canopen::NodeId;
use fracaxis::config::Polarity;
use fracaxis::drive::{BringUpCause, Drive, DriveFault, DriveSettings};

#[path = "../../tests/support/sdo_probe.rs"]
mod probe;

fn iface() -> String {
    std::env::var("FRACAXIS_CAN_IF").unwrap_or_else(|_| "vcan0".into())
}

/// A lockstep rotor process on `node` with config/pid.toml (period 6 ms); killed on drop.
struct Rotor(Child);

impl Rotor {
    fn start(node: u8) -> Self {
        let config = concat!(env!("CARGO_MANIFEST_DIR"), "/../config/pid.toml");
        let child = Command::new(env!("CARGO_BIN_EXE_virtual-rotor"))
            .args(["--interface", &iface(), "--lockstep", "--node-id"])
            .arg(node.to_string())
            .args(["--config", config])
            .stdout(Stdio::null())
            .stderr(Stdio::inherit())
            .spawn()
            .expect("start virtual-rotor");
        Self(child)
    }
}

impl Drop for Rotor {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

/// Generous timeouts: the VM's emulated CPU is slow.
fn settings(node: NodeId, period: f64) -> DriveSettings {
    DriveSettings {
        node_id: node,
        host_node_id: NodeId::new(100).unwrap(),
        sdo_timeout: Duration::from_secs(1),
        boot_timeout: Duration::from_secs(10),
        drive_heartbeat_ms: 50,
        host_heartbeat_ms: 50,
        heartbeat_timeout_factor: 20,
        tpdo_timeout: Duration::from_millis(200),
        enable_timeout: Duration::from_secs(5),
        cycle_period: Some(period),
        polarity: Some(Polarity::Reversed),
        ..DriveSettings::default()
    }
}

fn bring_up(node: NodeId, period: f64) -> Drive<SocketCanBus> {
    let bus = SocketCanBus::open(&iface()).unwrap_or_else(|e| panic!("open {}: {e}", iface()));
    Drive::bring_up(bus, settings(node, period), fracaxis::rt::monotonic)
        .unwrap_or_else(|e| panic!("bring-up: {e}"))
}

#[test]
#[ignore = "needs vcan0: run through scripts/with-vcan"]
fn commissioning_objects_are_written_and_the_rotor_enables() {
    let node = NodeId::new(21).unwrap();
    let _rotor = Rotor::start(21);
    let mut d = bring_up(node, 0.006);
    let bus = d.bus_mut();
    // CiA 301 0x1006 in µs; CiA 402 0x60C2 = 6·10⁻³ s; 0x607E = 0xC0 (reversed).
    assert_eq!(
        probe::read(bus, node, 0x1006, 0).unwrap().to_u32(),
        Ok(6000)
    );
    assert_eq!(probe::read(bus, node, 0x60C2, 1).unwrap().to_u8(), Ok(6));
    assert_eq!(probe::read(bus, node, 0x60C2, 2).unwrap().to_i8(), Ok(-3));
    assert_eq!(probe::read(bus, node, 0x607E, 0).unwrap().to_u8(), Ok(0xC0));
    d.run_until_enabled(fracaxis::rt::monotonic, Duration::from_millis(6))
        .unwrap_or_else(|e| panic!("enable: {e}"));
    d.safe_stop(fracaxis::rt::monotonic, Duration::from_millis(6))
        .unwrap_or_else(|e| panic!("safe stop: {e}"));
}

#[test]
#[ignore = "needs vcan0: run through scripts/with-vcan"]
fn a_rotor_whose_period_differs_from_0x60c2_refuses_with_emcy_6320() {
    let node = NodeId::new(22).unwrap();
    let _rotor = Rotor::start(22);
    // The host writes 2 ms; the rotor's configuration says 6 ms.
    let mut d = bring_up(node, 0.002);
    assert_eq!(
        probe::read(d.bus_mut(), node, 0x60C2, 1).unwrap().to_u8(),
        Ok(2)
    );
    let e = d
        .run_until_enabled(fracaxis::rt::monotonic, Duration::from_millis(2))
        .unwrap_err();
    match e.cause {
        BringUpCause::Fault(DriveFault::Emcy(emcy)) => assert_eq!(emcy.code, 0x6320, "{e}"),
        ref c => panic!("not the EMCY 0x6320: {c}"),
    }
    assert!(e.to_string().contains("0x6320"), "{e}");
}
