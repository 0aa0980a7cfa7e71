//! The commissioning writes of bring-up (issue 10) over a real SocketCAN interface (vcan0; name
//! from `FRACAXIS_CAN_IF`) against the `virtual-rotor` binary: fracaxis' drive driver writes
//! 0x1006 and 0x60C2 from the period and 0x607E, read back by SDO from the rotor process; a
//! rotor whose period the host's 0x60C2 does not match refuses Operation enabled with EMCY 0x6320;
//! CiA 402 homing on the current position, by fracaxis' driver at bring-up and by python-canopen's
//! `BaseNode402.homing()` (a master not written here, `pycanopen_homing.py`), each making 0x6064
//! read the 0x607C written. Run through `scripts/can-tests`. Each test has its own node ID.

use std::path::Path;
use std::process::{Command, Stdio};
use std::time::Duration;

use fracaxis::bus::socketcan::SocketCanBus;
use fracaxis::canopen::commissioning::SdoType;
use fracaxis::canopen::NodeId;
use fracaxis::config::{HomingMethod, Polarity, SdoWrite, SdoWrites};
use fracaxis::drive::{BringUpCause, Drive, DriveFault, DriveSettings, Feedback, Homed};

#[path = "../../tests/support/sdo_probe.rs"]
mod probe;
#[path = "support/procs.rs"]
mod procs;
#[path = "support/rig.rs"]
mod rig;

use procs::{iface, OnDrop, Proc};

/// A lockstep rotor process on `node` with config/pid.toml (period 6 ms), heard on the bus;
/// killed on drop.
fn start_rotor(node: u8) -> Proc {
    let config = concat!(env!("CARGO_MANIFEST_DIR"), "/../config/pid.toml");
    let rotor = Proc::new(
        rig::rotor_command(&[node], Path::new(config))
            .arg("--lockstep")
            .stderr(Stdio::inherit())
            .spawn()
            .expect("start virtual-rotor"),
        OnDrop::Kill,
    );
    procs::await_heard(node);
    rotor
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
    let _rotor = start_rotor(21);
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
    let _rotor = start_rotor(22);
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

#[test]
#[ignore = "needs vcan0: run through scripts/with-vcan"]
fn homing_37_at_bring_up_makes_0x6064_read_the_home_offset() {
    let node = NodeId::new(23).unwrap();
    let _rotor = start_rotor(23);
    let mut sdo = SdoWrites::default();
    assert!(sdo.push(SdoWrite::new(0x607C, 0, SdoType::I32, -123_456, "home offset", 1).unwrap()));
    let s = DriveSettings {
        homing: Some(HomingMethod::CurrentPosition37),
        homing_timeout: Duration::from_secs(10),
        sdo,
        ..settings(node, 0.006)
    };
    let bus = SocketCanBus::open(&iface()).unwrap_or_else(|e| panic!("open {}: {e}", iface()));
    let mut d = Drive::bring_up(bus, s, fracaxis::rt::monotonic)
        .unwrap_or_else(|e| panic!("bring-up: {e}"));
    assert_eq!(
        d.info().homed,
        Some(Homed {
            method: HomingMethod::CurrentPosition37,
            position: -123_456
        })
    );
    assert_eq!(
        probe::read(d.bus_mut(), node, 0x6061, 0).unwrap().to_i8(),
        Ok(10),
        "the torque mode is back after homing"
    );
    let mut clock = fracaxis::rt::monotonic;
    d.run_until_enabled(&mut clock, Duration::from_millis(6))
        .unwrap_or_else(|e| panic!("enable: {e}"));
    // The lockstep rotor is at rest: the cycle's TPDO1 reads the offset (reversed polarity
    // negates the drive's counts, not the home: 0x6064 is what the drive reports).
    let mut seen = None;
    for _ in 0..20 {
        let now = clock();
        let _ = d.begin_cycle(now);
        let fb = d.await_feedback(&mut clock);
        d.send_command(0).unwrap();
        if let Ok(Feedback::Fresh(r)) = fb {
            seen = Some(r.position);
            break;
        }
    }
    assert_eq!(seen, Some(-123_456));
    d.safe_stop(fracaxis::rt::monotonic, Duration::from_millis(6))
        .unwrap_or_else(|e| panic!("safe stop: {e}"));
}

/// python-canopen's own CiA 402 master (`BaseNode402`) homes the rotor with method 35: its
/// `homing()` reads the rotor's statusword by its table of homing states and reports success,
/// and 0x6064 reads the 0x607C it wrote.
#[test]
#[ignore = "needs vcan0: run through scripts/with-vcan"]
fn python_canopen_base_node_402_homes_the_rotor() {
    let _rotor = start_rotor(24);
    let script = concat!(env!("CARGO_MANIFEST_DIR"), "/tests/pycanopen_homing.py");
    let eds = concat!(env!("CARGO_MANIFEST_DIR"), "/virtual-rotor.eds");
    let out = Command::new("python3")
        .arg(script)
        .args(["--interface", &iface(), "--node", "24", "--eds", eds])
        .args(["--method", "35", "--offset", "77777"])
        .stderr(Stdio::inherit())
        .output()
        .expect("run python3 (python-canopen is installed by .ci/run)");
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(out.status.success(), "pycanopen_homing failed: {text}");
    let v: serde_json::Value = serde_json::from_str(text.trim())
        .unwrap_or_else(|e| panic!("not the script's JSON ({e}): {text}"));
    assert_eq!(v["homed"], true, "{v}");
    assert_eq!(v["position"], 77777, "{v}");
    assert_eq!(v["op_mode"], "HOMING", "{v}");
    // CiA 402's homing table: bits 13, 12, 10 = 0 1 1, homing completed.
    let sw = v["statusword"].as_u64().unwrap();
    assert_eq!(sw & 0x3400, 0x1400, "statusword 0x{sw:04X}");
}
