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
use fracaxis::axis::{AxisEvent, AxisRequest, MoveEnd, Telemetry};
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
    let enabled = |t: &Telemetry| {
        matches!(
            t,
            Telemetry::Event {
                event: AxisEvent::Enabled,
                ..
            }
        )
    };
    assert!(r.run_until(200, enabled).0);
    for _ in 0..20 {
        r.step();
    }
    let limits = IdentifyLimits {
        plant,
        period: c.controller.period,
        torque_limit: c.drive.rated_torque,
        max_speed: c.safety.max_speed,
    };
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
    let (mut t, mut theta, mut m) = (vec![], vec![], vec![]);
    let mut done = false;
    for _ in 0..((p.duration / c.controller.period) as usize + 100) {
        r.step();
        for tel in r.telemetry.drain() {
            match tel {
                Telemetry::Sample(s) if s.move_id == 7 => {
                    t.push(s.t);
                    theta.push(s.position);
                    m.push(s.torque);
                }
                Telemetry::Event {
                    event:
                        AxisEvent::MoveEnded {
                            id: 7,
                            end: MoveEnd::Completed,
                        },
                    ..
                } => done = true,
                _ => {}
            }
        }
        if done {
            break;
        }
    }
    assert!(done, "the identification move did not complete");
    Record::new(t, theta, m)
}

#[test]
fn identification_move_finds_the_rotors_j_and_b_within_1_percent() {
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
    assert!(ej.abs() < 0.01 && eb.abs() < 0.01);
}

#[test]
fn identification_move_with_coulomb_friction_finds_j_within_3_percent() {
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
    assert!(ej.abs() < 0.03, "J off by {:.3} %", ej * 100.0);
}
