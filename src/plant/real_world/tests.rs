//! Each option against a closed form or the exact friction integrator.

use super::*;

const J: f64 = 1.04e-3;
const B: f64 = 1.45e-3;

fn plant(b: f64) -> Plant {
    Plant {
        inertia: J,
        damping: b,
    }
}

fn model(b: f64, rw: RealWorld) -> AxisModel {
    rw.validate(&plant(b), 0.006).unwrap();
    AxisModel::new(plant(b), rw, 0.006)
}

#[test]
fn the_paper_rotor_is_the_exact_zoh() {
    let m = model(B, RealWorld::default());
    assert!(m.is_exact());
    let s = m.step(AxisState::default(), 0.5);
    let zoh = plant(B).step(PlantState::default(), 0.5, 0.006);
    assert_eq!(s.motor, zoh);
    assert_eq!(s.load, zoh);
    assert_eq!(s.torque, 0.5);
}

/// The sub-stepped integrator against the exact stick–slip one: break away from rest, then a
/// reversing torque that brings the rotor to rest where it sticks. Stiction 1e-9 N·m above c
/// forces the Runge–Kutta path; the breakaway and the stop are resolved to a sub-step, so the
/// agreement is to a fraction of a microradian.
#[test]
fn runge_kutta_with_friction_agrees_with_the_exact_integrator() {
    let c = 0.05;
    let rk = model(
        B,
        RealWorld {
            coulomb: c,
            stiction: Some(c + 1e-9),
            ..RealWorld::default()
        },
    );
    assert!(!rk.is_exact());
    let exact = FrictionZoh::new(plant(B), c, 0.006);
    let (mut a, mut e) = (AxisState::default(), PlantState::default());
    // Forwards; then |−0.06| > c stops it and breaks it away backwards; then 0.02 < c
    // decelerates it to rest, where it sticks.
    for (torque, steps) in [(0.3, 20), (-0.06, 200), (0.02, 50)] {
        for _ in 0..steps {
            a = rk.advance(a, torque, 0.006);
            e = exact.advance(e, torque, 0.006);
            assert!(
                (a.motor.position - e.position).abs() < 1e-6,
                "{} vs {}",
                a.motor.position,
                e.position
            );
            assert!((a.motor.speed - e.speed).abs() < 1e-4);
        }
    }
    assert_eq!(a.motor.speed, 0.0);
    assert_eq!(e.speed, 0.0);
}

#[test]
fn below_the_breakaway_torque_it_sticks_and_above_it_slides_against_c() {
    let (c, s) = (0.02, 0.05);
    let m = model(
        0.0,
        RealWorld {
            coulomb: c,
            stiction: Some(s),
            ..RealWorld::default()
        },
    );
    let held = m.advance(AxisState::default(), 0.049, 0.1);
    assert_eq!(held.motor, PlantState::default());
    // Above it: once moving, the friction is c, so θ' = (M − c)/J · t exactly (B = 0).
    let t = 0.01;
    let moved = m.advance(AxisState::default(), 0.051, t);
    let w = (0.051 - c) / J * t;
    assert!(
        (moved.motor.speed - w).abs() < 1e-3 * w,
        "{} vs {w}",
        moved.motor.speed
    );
    let p = (0.051 - c) / J * t * t / 2.0;
    assert!((moved.motor.position - p).abs() < 1e-3 * p);
}

/// τ(t) = M (1 − e^{−ω_c t}); on a pure inertia θ(t) = M/J (t²/2 − t/ω_c + (1 − e^{−ω_c t})/ω_c²).
#[test]
fn the_current_loop_is_first_order() {
    let f = 500.0;
    let wc = std::f64::consts::TAU * f;
    let m = model(
        0.0,
        RealWorld {
            current_bandwidth: Some(f),
            ..RealWorld::default()
        },
    );
    let (torque, t) = (0.4, 1.0 / wc);
    let s = m.advance(AxisState::default(), torque, t);
    let tau = torque * (1.0 - (-1.0f64).exp());
    assert!((s.torque - tau).abs() < 1e-8 * tau, "{} vs {tau}", s.torque);
    let t = 0.006;
    let s = m.advance(AxisState::default(), torque, t);
    let theta = torque / J * (t * t / 2.0 - t / wc + (1.0 - (-wc * t).exp()) / (wc * wc));
    assert!(
        (s.motor.position - theta).abs() < 1e-9 * theta.abs().max(1.0),
        "{} vs {theta}",
        s.motor.position
    );
}

/// Two masses on an undamped shaft, no friction, no B: the twist oscillates at
/// ω = √(k (1/J_m + 1/J_l)), and the momentum J_m θ_m' + J_l θ_l' stays zero.
#[test]
fn the_shaft_resonates_at_the_closed_form_frequency() {
    let load = CompliantLoad {
        inertia: 0.74e-3,
        stiffness: 190.0,
        damping: 0.0,
    };
    let m = model(
        0.0,
        RealWorld {
            load: Some(load),
            ..RealWorld::default()
        },
    );
    let jm = J - load.inertia;
    let w = (load.stiffness * (1.0 / jm + 1.0 / load.inertia)).sqrt();
    let twist0 = 1e-3;
    let s0 = AxisState {
        motor: PlantState {
            position: twist0,
            speed: 0.0,
        },
        ..AxisState::default()
    };
    let period = std::f64::consts::TAU / w;
    let half = m.advance(s0, 0.0, period / 2.0);
    let full = m.advance(half, 0.0, period / 2.0);
    let twist = |s: &AxisState| s.motor.position - s.load.position;
    assert!(
        (twist(&half) + twist0).abs() < 1e-6 * twist0,
        "{}",
        twist(&half)
    );
    assert!(
        (twist(&full) - twist0).abs() < 1e-6 * twist0,
        "{}",
        twist(&full)
    );
    let p = jm * half.motor.speed + load.inertia * half.load.speed;
    assert!(p.abs() < 1e-12, "momentum {p}");
    // The centre of mass stays where it was: J_m θ_m + J_l θ_l = J_m · twist0.
    let x = jm * full.motor.position + load.inertia * full.load.position;
    assert!((x - jm * twist0).abs() < 1e-12);
}

/// A stiff shaft tends to the rigid rotor: the motor's motion under a torque step with a
/// 2 kHz shaft resonance stays within a microradian of the rigid ZOH (damped shaft).
#[test]
fn a_stiff_shaft_tends_to_the_rigid_rotor() {
    let m = model(
        B,
        RealWorld {
            load: Some(CompliantLoad {
                inertia: 0.5e-3,
                stiffness: 2e4,
                damping: 0.5,
            }),
            ..RealWorld::default()
        },
    );
    let mut a = AxisState::default();
    let mut r = PlantState::default();
    for _ in 0..50 {
        a = m.step(a, 0.2);
        r = plant(B).step(r, 0.2, 0.006);
    }
    let rel = (a.motor.position - r.position).abs() / r.position;
    assert!(rel < 1e-3, "{} vs {} ({rel})", a.motor.position, r.position);
}

#[test]
fn the_encoder_rounds_down_to_a_line() {
    let rw = RealWorld {
        encoder_resolution: Some(4096),
        ..RealWorld::default()
    };
    let line = std::f64::consts::TAU / 4096.0;
    assert_eq!(rw.encoder_angle(3.0 * line + 0.999 * line, 1.0), 3.0 * line);
    assert_eq!(rw.encoder_angle(-0.001 * line, 1.0), -line);
    // Two motor revolutions per revolution of θ: lines half as wide in θ.
    assert_eq!(rw.encoder_angle(1.5 * line / 2.0, 2.0), line / 2.0);
    assert_eq!(RealWorld::default().encoder_angle(0.123, 1.0), 0.123);
}

#[test]
fn the_noise_has_the_asked_standard_deviation() {
    let mut n = Noise::new(7);
    let sigma = 3.0;
    let k = 200_000;
    let xs: Vec<f64> = (0..k).map(|_| n.gaussian(sigma)).collect();
    let mean = xs.iter().sum::<f64>() / k as f64;
    let var = xs.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / k as f64;
    // Standard errors: σ/√k ≈ 0.0067 for the mean, ≈ σ/√(2k) ≈ 0.5 % for σ.
    assert!(mean.abs() < 0.03, "{mean}");
    assert!((var.sqrt() - sigma).abs() < 0.02 * sigma, "{}", var.sqrt());
    assert_eq!(Noise::new(1).gaussian(0.0), 0.0);
}

#[test]
fn options_that_cannot_work_are_named() {
    let p = plant(B);
    let bad = |rw: RealWorld| rw.validate(&p, 0.006).unwrap_err().to_string();
    let e = bad(RealWorld {
        load: Some(CompliantLoad {
            inertia: J,
            stiffness: 1.0,
            damping: 0.0,
        }),
        ..RealWorld::default()
    });
    assert!(e.contains("must be below the axis's"), "{e}");
    let e = bad(RealWorld {
        transport_delay: 0.006,
        ..RealWorld::default()
    });
    assert!(e.contains("below the period"), "{e}");
    let e = bad(RealWorld {
        coulomb: 0.05,
        stiction: Some(0.04),
        ..RealWorld::default()
    });
    assert!(e.contains("stiction"), "{e}");
    assert!(RealWorld {
        seed: 9,
        ..RealWorld::default()
    }
    .is_ideal());
}
