//! The identification move end to end without hardware: `ctl identify`'s plan
//! ([`fracaxis::axis::excitation::plan`], with the daemon's `[plant]`) run by the real
//! AxisCycle and drive driver over the simulated bus against the virtual rotor, whose own J and B
//! (`[rotor]`) differ from `[plant]` by +20 % and −30 %; then `fracaxis identify`'s fit
//! ([`fracaxis::identify::identify`]) on the samples the record would hold. The expected values
//! are the rotor's settings, never the daemon's output. (The same over vcan with the binaries:
//! sim/tests/can_daemon.rs.)

#[path = "support/axis_rig.rs"]
mod rig;

use fracaxis::axis::excitation::{plan, IdentifyLimits, IdentifySpec};
use fracaxis::axis::AxisRequest;
use fracaxis::config::RotorSection;
use fracaxis::identify::{identify, IdentifyOptions, Record};
use fracaxis::plant::real_world::RealWorld;
use fracaxis::rotor::FaultInjection;

/// Run `ctl identify`'s move on a rotor with `[rotor]` = `rotor`; the record's t, θ, M.
fn identification_record(rotor: RotorSection, amplitude: Option<f64>) -> Record {
    let mut c = rig::preset("pid.toml");
    c.rotor = rotor;
    let plant = c.plant.unwrap();
    let mut r = rig::rig(&c, FaultInjection::default(), f64::INFINITY);
    assert!(r.run_until(200, rig::is_enabled).0);
    for _ in 0..20 {
        r.step();
    }
    let limits = IdentifyLimits::of_config(&c, plant);
    let spec = IdentifySpec {
        amplitude,
        ..Default::default()
    };
    let (reference, p) = plan(&c.controller.gains, &limits, &spec).unwrap();
    eprintln!("plan: {p:?}");
    assert!(r.requests.push(AxisRequest::Identify {
        reference,
        id: 7,
        record_samples: 0,
    }));
    let samples = r.samples_of_move(7, (p.duration / c.controller.period) as usize + 100);
    let t = samples.iter().map(|s| s.t).collect();
    let theta = samples.iter().map(|s| s.position).collect();
    let m = samples.iter().map(|s| s.torque).collect();
    Record::new(t, theta, m)
}

/// The rms the fit leaves when the model is exact: the encoder's rounding to a count, uniform
/// over one count q = 2π/counts_per_rev, has rms q/√12 (1.73e-6 rad at 2²⁰ counts per turn).
/// The rotor is exact and noise-free, so any other misfit (a wrong J, B, c or delay) adds to it.
fn quantisation_rms() -> f64 {
    let counts = f64::from(rig::preset("pid.toml").drive.counts_per_rev);
    std::f64::consts::TAU / counts / 12f64.sqrt()
}

/// Relative error allowed on each identified figure. Measured (this machine, debug build):
/// |ΔJ|/J ≤ 1e-6, |ΔB|/B ≤ 3e-6, |Δc|/c ≤ 1e-5 — what the count rounding of 2000 samples
/// leaves. The bound keeps a few times that for floating-point differences between platforms;
/// a 0.01 % error in any figure fails it.
const REL: f64 = 3e-5;

#[test]
fn identification_move_finds_the_rotors_j_and_b() {
    let (j, b) = (1.04e-3 * 1.2, 1.45e-3 * 0.7);
    let rec = identification_record(
        RotorSection {
            inertia: Some(j),
            damping: Some(b),
            real_world: RealWorld::default(),
        },
        None,
    );
    let id = identify(&rec, &IdentifyOptions::default()).unwrap();
    let (ej, eb) = (id.plant.inertia / j - 1.0, id.plant.damping / b - 1.0);
    eprintln!(
        "J {:.6e} ({:+.4} %), B {:.6e} ({:+.4} %), rms {:.3e} rad, {} samples",
        id.plant.inertia,
        ej * 100.0,
        id.plant.damping,
        eb * 100.0,
        id.rms_rad,
        id.samples
    );
    eprintln!(
        "ΔJ/J {ej:+.2e}, ΔB/B {eb:+.2e}, rms/(q/√12) {:.4}",
        id.rms_rad / quantisation_rms()
    );
    // Held to the rotor's own [rotor] J and B (not the daemon's [plant], 20 % and 30 % away).
    assert!(ej.abs() < REL, "J off by {:+.2e}", ej);
    assert!(eb.abs() < REL, "B off by {:+.2e}", eb);
    // And the residual is the encoder's rounding alone.
    let q = quantisation_rms();
    assert!(
        (id.rms_rad / q - 1.0).abs() < 0.1,
        "rms {:.3e} rad, the count rounding alone gives {q:.3e} rad",
        id.rms_rad
    );
}

#[test]
fn identification_move_with_coulomb_friction_finds_j_b_and_c() {
    let (j, b, c) = (1.04e-3 * 1.2, 1.45e-3 * 0.7, 0.02);
    let rec = identification_record(
        RotorSection {
            inertia: Some(j),
            damping: Some(b),
            real_world: RealWorld {
                coulomb: c,
                ..RealWorld::default()
            },
        },
        None,
    );
    let id = identify(
        &rec,
        &IdentifyOptions {
            friction: true,
            ..Default::default()
        },
    )
    .unwrap();
    let (ej, eb) = (id.plant.inertia / j - 1.0, id.plant.damping / b - 1.0);
    let ic = id.coulomb.unwrap();
    eprintln!(
        "J {:.6e} ({:+.4} %), B {:.6e} ({:+.4} %), c {ic:.5} N·m ({:+.3} %), rms {:.3e} rad",
        id.plant.inertia,
        ej * 100.0,
        id.plant.damping,
        eb * 100.0,
        (ic / c - 1.0) * 100.0,
        id.rms_rad
    );
    let ec = ic / c - 1.0;
    eprintln!(
        "ΔJ/J {ej:+.2e}, ΔB/B {eb:+.2e}, Δc/c {ec:+.2e}, rms/(q/√12) {:.4}",
        id.rms_rad / quantisation_rms()
    );
    // Held to the rotor's [rotor] J, B and Coulomb friction c = 0.02 N·m: the friction model
    // of `identify --friction` is the rotor's (sign(θ') c), so all three come back exactly.
    assert!(ej.abs() < REL, "J off by {:+.2e}", ej);
    assert!(eb.abs() < REL, "B off by {:+.2e}", eb);
    assert!(ec.abs() < REL, "c off by {:+.2e}", ec);
    let q = quantisation_rms();
    assert!(
        (id.rms_rad / q - 1.0).abs() < 0.1,
        "rms {:.3e} rad, the count rounding alone gives {q:.3e} rad",
        id.rms_rad
    );
}
