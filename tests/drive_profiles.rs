//! The drive profiles of config/drives/ (issue 10, part 5): every file loads and validates as a
//! daemon configuration; the AKD profile brings the AKD-like virtual rotor up and enables it on
//! the in-memory bus; and its 0x60C2 commissioning is what keeps a stale interpolation period in
//! the drive from refusing Operation enabled (EMCY 0x6320).

#[path = "support/sdo_probe.rs"]
mod probe;
#[path = "support/rotor_rig.rs"]
mod rig;

use std::path::{Path, PathBuf};
use std::time::Duration;

use fracaxis::bus::memory::{MemoryEndpoint, MemoryHub};
use fracaxis::config::Config;
use fracaxis::drive::{BringUpCause, BringUpStep, Drive, DriveFault, DriveSettings};
use fracaxis::rotor::{spawn_on_bus, RotorHandle, RotorSettings, Timing};

fn profiles_dir() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("config/drives")
}

fn profile(name: &str) -> Config {
    let path = profiles_dir().join(name);
    Config::load(&path).unwrap_or_else(|e| panic!("{}: {e}", path.display()))
}

#[test]
fn every_profile_loads_and_validates() {
    let mut names: Vec<PathBuf> = std::fs::read_dir(profiles_dir())
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| p.extension().is_some_and(|x| x == "toml"))
        .collect();
    names.sort();
    let stems: Vec<_> = names
        .iter()
        .map(|p| p.file_stem().unwrap().to_string_lossy().into_owned())
        .collect();
    for want in ["akd", "epos4", "nanotec"] {
        assert!(
            stems.iter().any(|s| s == want),
            "no {want}.toml in {stems:?}"
        );
    }
    for path in &names {
        let c = Config::load(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
        // Each runs as-is against the virtual rotor: it needs the plant, and its period is a
        // whole number of milliseconds (0x60C2 with index −3: the AKD allows only multiples of
        // 1 ms, Nanotec only index −3).
        assert!(c.plant.is_some(), "{}: no [plant]", path.display());
        let ms = c.controller.period * 1e3;
        assert!(
            (ms - ms.round()).abs() < 1e-9,
            "{}: period {} s is not whole ms",
            path.display(),
            c.controller.period
        );
        // The virtual rotor reports vendor ID 0: a profile that checked a real vendor's ID could
        // not be brought up against it (the profiles keep it commented out, with its source).
        assert_eq!(c.drive.vendor_id, None, "{}", path.display());
    }
}

fn node(c: &Config) -> fracaxis::canopen::NodeId {
    fracaxis::canopen::NodeId::new(c.drive.node_id).unwrap()
}

/// The profile's drive settings, with the test rig's timeouts (the rotor runs in lockstep on a
/// loaded machine).
fn settings(c: &Config) -> DriveSettings {
    let s = DriveSettings::from_config(&c.drive, c.controller.period);
    let r = rig::settings(node(c));
    DriveSettings {
        sdo_timeout: r.sdo_timeout,
        boot_timeout: r.boot_timeout,
        enable_timeout: r.enable_timeout,
        tpdo_timeout: r.tpdo_timeout,
        ..s
    }
}

fn rotor_settings(c: &Config) -> RotorSettings {
    RotorSettings::from_config(c, node(c), Timing::Lockstep).unwrap()
}

fn rotor(c: &Config) -> (MemoryEndpoint, RotorHandle) {
    let (host, slave) = MemoryHub::pair(512);
    (host, spawn_on_bus(slave, rotor_settings(c)).unwrap())
}

#[test]
fn the_akd_profile_brings_the_akd_like_rotor_up_and_enables_it() {
    let c = profile("akd.toml");
    let (host, _rotor) = rotor(&c);
    let mut d = Drive::bring_up(host, settings(&c), fracaxis::rt::monotonic).unwrap();
    let n = node(&c);
    // What the profile commissions, read back from the rotor: 0x1006 = 6000 µs, 0x60C2 =
    // 6 · 10⁻³ s (a whole ms), 0x607E = 0, and CST.
    let bus = d.bus_mut();
    assert_eq!(probe::read(bus, n, 0x1006, 0).unwrap().to_u32(), Ok(6000));
    assert_eq!(probe::read(bus, n, 0x60C2, 1).unwrap().to_u8(), Ok(6));
    assert_eq!(probe::read(bus, n, 0x60C2, 2).unwrap().to_i8(), Ok(-3));
    assert_eq!(probe::read(bus, n, 0x607E, 0).unwrap().to_u8(), Ok(0));
    assert_eq!(probe::read(bus, n, 0x6061, 0).unwrap().to_i8(), Ok(10));
    let mut clock = fracaxis::rt::monotonic;
    d.run_until_enabled(&mut clock, Duration::from_millis(1))
        .unwrap();
    // Enabled, the profile's scales hold: +100 ‰ of its rated torque moves the rotor as the
    // closed form θ(t) of J θ'' + B θ' = M says, in the counts the drive reports.
    // (Within half a count, checked inside.)
    rig::constant_torque_run(&mut d, &mut clock, &rotor_settings(&c), 100, 400);
}

/// A drive left with another interpolation period by an earlier commissioning (2 ms, written by
/// a bring-up at that period, kept over reset communication: 0x60C2 is no communication object).
fn rotor_with_stale_60c2(c: &Config) -> (MemoryEndpoint, RotorHandle) {
    let (host, handle) = rotor(c);
    let earlier = DriveSettings {
        cycle_period: Some(0.002),
        ..settings(c)
    };
    let mut d = Drive::bring_up(host, earlier, fracaxis::rt::monotonic).unwrap();
    assert_eq!(
        probe::read(d.bus_mut(), node(c), 0x60C2, 1)
            .unwrap()
            .to_u8(),
        Ok(2)
    );
    // Disarm the rotor's watch of the host heartbeat before this host goes away.
    d.safe_stop(fracaxis::rt::monotonic, Duration::from_millis(1))
        .unwrap();
    (d.into_bus(), handle)
}

#[test]
fn without_its_0x60c2_write_the_akd_profile_is_refused_with_emcy_6320() {
    let mut c = profile("akd.toml");
    c.drive.write_cycle_period = false;
    let (host, _rotor) = rotor_with_stale_60c2(&c);
    let mut d = Drive::bring_up(host, settings(&c), fracaxis::rt::monotonic).unwrap();
    assert_eq!(
        probe::read(d.bus_mut(), node(&c), 0x60C2, 1)
            .unwrap()
            .to_u8(),
        Ok(2),
        "the stale 2 ms stays: nothing was written"
    );
    let e = d
        .run_until_enabled(fracaxis::rt::monotonic, Duration::from_millis(1))
        .unwrap_err();
    assert_eq!(e.step, BringUpStep::Enable);
    match e.cause {
        BringUpCause::Fault(DriveFault::Emcy(emcy)) => {
            assert_eq!(emcy.code, 0x6320);
            assert_eq!(
                emcy.manufacturer[0],
                fracaxis::rotor::INTERPOLATION_MISMATCH
            );
        }
        ref other => panic!("not the EMCY 0x6320: {other}"),
    }
    assert!(e.to_string().contains("EMCY 0x6320"), "{e}");
}

#[test]
fn with_its_0x60c2_write_the_akd_profile_overwrites_the_stale_period_and_enables() {
    let c = profile("akd.toml");
    assert!(c.drive.write_cycle_period);
    let (host, _rotor) = rotor_with_stale_60c2(&c);
    let mut d = Drive::bring_up(host, settings(&c), fracaxis::rt::monotonic).unwrap();
    assert_eq!(
        probe::read(d.bus_mut(), node(&c), 0x60C2, 1)
            .unwrap()
            .to_u8(),
        Ok(6)
    );
    d.run_until_enabled(fracaxis::rt::monotonic, Duration::from_millis(1))
        .unwrap();
}
