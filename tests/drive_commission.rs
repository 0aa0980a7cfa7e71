//! The commissioning writes of bring-up (issue 10) against the virtual rotor on the in-memory
//! bus: 0x1006, 0x60C2 and 0x607E read back from the rotor; the AKD-like rotor refusing
//! Operation enabled with EMCY 0x6320 when 0x60C2 is not its period (the daemon's own write of
//! another period, or a `[[drive.sdo]]` write after it); extra writes; aborts that name the object
//! and the CiA 301 meaning; the position scale from the gear ratio and the feed constant.

#[path = "support/sdo_probe.rs"]
mod probe;
#[path = "support/rotor_rig.rs"]
mod rig;

use std::f64::consts::TAU;
use std::time::Duration;

use fracaxis::bus::memory::{MemoryEndpoint, MemoryHub};
use fracaxis::canopen::commissioning::SdoType;
use fracaxis::canopen::{NodeId, SdoAbort};
use fracaxis::config::{Polarity, SdoWrite, SdoWrites};
use fracaxis::drive::{
    BringUpCause, BringUpError, BringUpStep, Drive, DriveFault, DriveSettings, Feedback,
};
use fracaxis::rotor::{spawn_on_bus, Ratio, RotorHandle, RotorSettings, Timing};

fn node() -> NodeId {
    NodeId::new(1).unwrap()
}

fn up(
    rotor: RotorSettings,
    settings: DriveSettings,
) -> (Result<Drive<MemoryEndpoint>, BringUpError>, RotorHandle) {
    let (host, slave) = MemoryHub::pair(512);
    let handle = spawn_on_bus(slave, rotor).unwrap();
    (
        Drive::bring_up(host, settings, fracaxis::rt::monotonic),
        handle,
    )
}

fn writes(list: &[(u16, u8, SdoType, i64)]) -> SdoWrites {
    let mut w = SdoWrites::default();
    for (i, &(index, sub, kind, value)) in list.iter().enumerate() {
        assert!(w.push(SdoWrite::new(index, sub, kind, value, "test", i + 1).unwrap()));
    }
    w
}

fn paper() -> RotorSettings {
    RotorSettings::paper(node(), Timing::Lockstep)
}

#[test]
fn the_commissioning_writes_reach_the_rotor_and_it_enables() {
    let s = DriveSettings {
        cycle_period: Some(0.006),
        polarity: Some(Polarity::Normal),
        ..rig::settings(node())
    };
    let (d, _h) = up(paper(), s);
    let mut d = d.unwrap();
    let bus = d.bus_mut();
    // CiA 301: 0x1006 in µs; CiA 402: 0x60C2 = 6·10⁻³ s; 0x607E = 0.
    assert_eq!(
        probe::read(bus, node(), 0x1006, 0).unwrap().to_u32(),
        Ok(6000)
    );
    assert_eq!(probe::read(bus, node(), 0x60C2, 1).unwrap().to_u8(), Ok(6));
    assert_eq!(probe::read(bus, node(), 0x60C2, 2).unwrap().to_i8(), Ok(-3));
    assert_eq!(probe::read(bus, node(), 0x607E, 0).unwrap().to_u8(), Ok(0));
    d.run_until_enabled(fracaxis::rt::monotonic, Duration::from_millis(1))
        .unwrap();
}

fn refused_with_6320(mut d: Drive<MemoryEndpoint>) {
    let e = d
        .run_until_enabled(fracaxis::rt::monotonic, Duration::from_millis(1))
        .unwrap_err();
    assert_eq!(e.step, BringUpStep::Enable);
    match e.cause {
        BringUpCause::Fault(DriveFault::Emcy(emcy)) => assert_eq!(emcy.code, 0x6320),
        ref c => panic!("not the EMCY: {c}"),
    }
    assert!(e.to_string().contains("EMCY 0x6320"), "{e}");
}

#[test]
fn a_rotor_whose_period_differs_refuses_operation_enabled_with_emcy_6320() {
    // The daemon runs 2 ms, the rotor expects its 6 ms.
    let s = DriveSettings {
        cycle_period: Some(0.002),
        ..rig::settings(node())
    };
    let (d, _h) = up(paper(), s);
    let mut d = d.unwrap();
    assert_eq!(
        probe::read(d.bus_mut(), node(), 0x60C2, 1).unwrap().to_u8(),
        Ok(2)
    );
    refused_with_6320(d);
}

#[test]
fn a_drive_sdo_write_comes_after_the_daemons_own() {
    // The right period from the daemon, then a [[drive.sdo]] 0x60C2:1 = 7 (7 ms): the extra write
    // is the one that stands, and the rotor refuses.
    let s = DriveSettings {
        cycle_period: Some(0.006),
        sdo: writes(&[(0x60C2, 1, SdoType::U8, 7), (0x6072, 0, SdoType::U16, 800)]),
        ..rig::settings(node())
    };
    let (d, _h) = up(paper(), s);
    let mut d = d.unwrap();
    assert_eq!(
        probe::read(d.bus_mut(), node(), 0x60C2, 1).unwrap().to_u8(),
        Ok(7)
    );
    assert_eq!(
        probe::read(d.bus_mut(), node(), 0x6072, 0)
            .unwrap()
            .to_u16(),
        Ok(800)
    );
    refused_with_6320(d);
}

#[test]
fn without_write_cycle_period_neither_object_is_written() {
    let s = DriveSettings {
        cycle_period: None,
        ..rig::settings(node())
    };
    let (d, _h) = up(paper(), s);
    let mut d = d.unwrap();
    assert_eq!(
        probe::read(d.bus_mut(), node(), 0x1006, 0)
            .unwrap()
            .to_u32(),
        Ok(0)
    );
    assert_eq!(
        probe::read(d.bus_mut(), node(), 0x60C2, 1).unwrap().to_u8(),
        Ok(0)
    );
    // 0x60C2 unset: the rule does not apply.
    d.run_until_enabled(fracaxis::rt::monotonic, Duration::from_millis(1))
        .unwrap();
}

#[test]
fn aborts_of_extra_writes_name_the_object_and_the_cia301_meaning() {
    for (w, object, code, meaning) in [
        (
            (0x2000, 0, SdoType::U8, 1),
            (0x2000, 0),
            0x0602_0000,
            "object does not exist",
        ),
        (
            (0x607E, 0, SdoType::U16, 0),
            (0x607E, 0),
            0x0607_0010,
            "data type or length does not match",
        ),
        (
            (0x6041, 0, SdoType::U16, 0),
            (0x6041, 0),
            0x0601_0002,
            "attempt to write a read-only object",
        ),
    ] {
        let s = DriveSettings {
            sdo: writes(&[w]),
            ..rig::settings(node())
        };
        let e = up(paper(), s).0.unwrap_err();
        assert_eq!(e.step, BringUpStep::ExtraSdo);
        assert_eq!(e.object, Some(object));
        assert_eq!(e.abort_code(), Some(code));
        let text = e.to_string();
        assert!(
            text.contains(&format!("{:04X}:{:02X}", object.0, object.1)) && text.contains(meaning),
            "{text}"
        );
    }
    assert_eq!(
        SdoAbort::from_code(0x0602_0000),
        SdoAbort::ObjectDoesNotExist
    );
}

#[test]
fn reversed_polarity_is_written_and_the_host_sees_the_same_axis() {
    let s = DriveSettings {
        polarity: Some(Polarity::Reversed),
        ..rig::settings(node())
    };
    let rotor = paper();
    let (d, _h) = up(rotor.clone(), s);
    let mut d = d.unwrap();
    assert_eq!(
        probe::read(d.bus_mut(), node(), 0x607E, 0).unwrap().to_u8(),
        Ok(0xC0)
    );
    let mut clock = fracaxis::rt::monotonic;
    d.run_until_enabled(&mut clock, Duration::from_millis(1))
        .unwrap();
    // +100 ‰ gives the closed form's positive θ in the host's units, as with normal polarity.
    // (Held to the closed form within half a count inside.)
    rig::constant_torque_run(&mut d, &mut clock, &rotor, 100, 400);
}

fn scale_run(rotor: RotorSettings, counts_per_rev: f64) {
    let (d, _h) = up(rotor.clone(), rig::settings(node()));
    let mut d = d.unwrap();
    let want = counts_per_rev / TAU;
    assert!(
        (d.info().counts_per_rad - want).abs() < 1e-9 * want,
        "{} counts/rad, want {want}",
        d.info().counts_per_rad
    );
    let mut clock = fracaxis::rt::monotonic;
    d.run_until_enabled(&mut clock, Duration::from_millis(1))
        .unwrap();
    // θ of the load from 0x6064 with the derived scale follows the closed form.
    let (j, b) = (rotor.plant.inertia, rotor.plant.damping);
    let m = 0.34;
    let mut unwrap = fracaxis::units::Unwrapper::new();
    for k in 0..300 {
        let Feedback::Fresh(r) = rig::cycle(&mut d, &mut clock, 100).unwrap() else {
            panic!("cycle {k}: TPDO missed");
        };
        let theta = unwrap.update(r.position) as f64 / d.info().counts_per_rad;
        let t = k as f64 * 0.006;
        let exact = (m / b) * (t - (j / b) * (1.0 - (-b * t / j).exp()));
        // The rotor is exact and rounds θ to the nearest count of its own scale: within half a
        // count of the closed form (a scale off by one part in 10⁴ is many counts off by the end).
        let counts = (theta - exact).abs() * want;
        assert!(
            counts <= 0.5 + 1e-6,
            "cycle {k}: {theta} vs {exact} rad, {counts:.3} counts apart"
        );
    }
}

#[test]
fn the_position_scale_follows_the_gear_ratio() {
    // 4096 increments per motor revolution, 3 motor revolutions per load revolution, no 0x6092.
    let mut rotor = paper();
    rotor.counts_per_rev = 4096;
    rotor.gear = Ratio::new(3, 1);
    scale_run(rotor, 3.0 * 4096.0);
}

#[test]
fn the_position_scale_follows_the_feed_constant() {
    // CiA 402: with 0x6092 = 100000 per shaft revolution, 0x6064 counts 100000 per revolution
    // whatever 0x608F and 0x6091 say.
    let mut rotor = paper();
    rotor.counts_per_rev = 4096;
    rotor.gear = Ratio::new(3, 1);
    rotor.feed = Some(Ratio::new(100_000, 1));
    scale_run(rotor, 100_000.0);
}
