//! CiA 402 homing on the current position at bring-up (`[drive].homing_method`, issue 10)
//! against the virtual rotor on the in-memory bus. Expected values: the home offset written
//! (0x607C) is what 0x6064 reads where the axis stood (the rotor's documented rule,
//! `sim/virtual-rotor-od.md`), and the motion after it is the closed form's, shifted.

#[path = "support/sdo_probe.rs"]
mod probe;
#[allow(dead_code)] // the closed-form run assumes θ(0) = 0 counts, not a home offset
#[path = "support/rotor_rig.rs"]
mod rig;

use std::time::Duration;

use fracaxis::bus::memory::MemoryHub;
use fracaxis::canopen::commissioning::SdoType;
use fracaxis::canopen::{Cia402State, NodeId};
use fracaxis::config::{HomingMethod, SdoWrite, SdoWrites};
use fracaxis::drive::{Drive, DriveSettings, Feedback, Homed};
use fracaxis::rotor::{spawn_on_bus, RotorSettings, Timing};

fn node() -> NodeId {
    NodeId::new(1).unwrap()
}

fn home_offset(counts: i64) -> SdoWrites {
    let mut w = SdoWrites::default();
    assert!(w.push(SdoWrite::new(0x607C, 0, SdoType::I32, counts, "home offset", 1).unwrap()));
    w
}

fn position<B: fracaxis::bus::CanBus>(
    d: &mut Drive<B>,
    clock: &mut impl FnMut() -> Duration,
) -> i32 {
    for _ in 0..10 {
        if let Feedback::Fresh(r) = rig::cycle(d, clock, 0).unwrap() {
            return r.position;
        }
    }
    panic!("no TPDO1 in 10 cycles");
}

/// Moved first, stopped (Coulomb friction holds it), then brought up again with homing: 0x6064
/// reads the home offset where the rotor stands, the torque mode is back, the power stage off.
#[test]
fn homing_at_bring_up_makes_where_the_axis_stands_read_the_home_offset() {
    let mut rotor = RotorSettings::paper(node(), Timing::RealTime);
    rotor.real_world.coulomb = 0.3;
    let (host, slave) = MemoryHub::pair(512);
    let _h = spawn_on_bus(slave, rotor).unwrap();
    let mut clock = fracaxis::rt::monotonic;
    let mut d = Drive::bring_up(host, rig::settings(node()), clock).unwrap();
    assert_eq!(d.info().homed, None, "no homing unless configured");
    d.run_until_enabled(&mut clock, Duration::from_millis(2))
        .unwrap();
    for _ in 0..60 {
        rig::cycle(&mut d, &mut clock, 300).unwrap();
        std::thread::sleep(Duration::from_millis(2));
    }
    let moved = position(&mut d, &mut clock);
    assert!(moved > 10_000, "the rotor turned: {moved} counts");
    d.safe_stop(&mut clock, Duration::from_millis(2)).unwrap();
    // At rest: friction (0.3 N·m) against the paper's J and B stops it within 0.8 s even from
    // the speed of a full second at 300 ‰ (τ ln(1 + B·v/c), τ = J/B = 0.72 s, v < 380 rad/s).
    std::thread::sleep(Duration::from_millis(1500));
    let bus = d.into_bus();
    let s = DriveSettings {
        homing: Some(HomingMethod::CurrentPosition37),
        sdo: home_offset(-250_000),
        ..rig::settings(node())
    };
    let mut d = Drive::bring_up(bus, s, clock).unwrap();
    assert_eq!(
        d.info().homed,
        Some(Homed {
            method: HomingMethod::CurrentPosition37,
            position: -250_000
        })
    );
    let bus = d.bus_mut();
    assert_eq!(probe::read(bus, node(), 0x6098, 0).unwrap().to_i8(), Ok(37));
    assert_eq!(probe::read(bus, node(), 0x6061, 0).unwrap().to_i8(), Ok(10));
    let sw = probe::read(bus, node(), 0x6041, 0)
        .unwrap()
        .to_u16()
        .unwrap();
    assert_eq!(
        Cia402State::from_statusword(sw),
        Some(Cia402State::ReadyToSwitchOn),
        "homing leaves the power stage off (statusword 0x{sw:04X})"
    );
    // In the cycle: the rest position reads the offset, and torque moves it from there.
    d.run_until_enabled(&mut clock, Duration::from_millis(2))
        .unwrap();
    assert_eq!(position(&mut d, &mut clock), -250_000);
    for _ in 0..60 {
        rig::cycle(&mut d, &mut clock, 300).unwrap();
        std::thread::sleep(Duration::from_millis(2));
    }
    let p = position(&mut d, &mut clock);
    assert!(p > -250_000 + 10_000, "moved on from the home: {p}");
}

#[test]
fn homing_method_35_is_run_as_written() {
    let (host, slave) = MemoryHub::pair(512);
    let _h = spawn_on_bus(slave, RotorSettings::paper(node(), Timing::Lockstep)).unwrap();
    let s = DriveSettings {
        homing: Some(HomingMethod::CurrentPosition35),
        sdo: home_offset(4096),
        ..rig::settings(node())
    };
    let mut d = Drive::bring_up(host, s, fracaxis::rt::monotonic).unwrap();
    assert_eq!(d.info().homed.map(|h| h.position), Some(4096));
    assert_eq!(
        probe::read(d.bus_mut(), node(), 0x6098, 0).unwrap().to_i8(),
        Ok(35)
    );
    let mut clock = fracaxis::rt::monotonic;
    d.run_until_enabled(&mut clock, Duration::from_millis(1))
        .unwrap();
    assert_eq!(position(&mut d, &mut clock), 4096);
}
