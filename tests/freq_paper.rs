//! Loop figures against docs/paper.md (computed independently of this code): crossover,
//! phase margin, closed-loop −3 dB bandwidth for the PID and both PII½DD½ criteria.
#[path = "support/paper.rs"]
mod common;

use common::{close, PLANT};
use fracaxis::control::freq::{closed_loop, controller_response, open_loop, plant_response};
use fracaxis::control::{log_space, loop_figures, Criterion, FreqError, Gains, PidGains};

#[test]
fn pid_crossover_and_phase_margin() {
    let f = loop_figures(&common::pid(), &PLANT).unwrap();
    assert!(close(f.crossover, 34.34, 1e-3), "{f:?}");
    assert!((f.phase_margin - 80.57).abs() < 0.01, "{f:?}");
    assert!(close(f.bandwidth, 39.4, 2e-3), "{f:?}");
    // The figures are where they say: |L| = 1, |T| = 1/√2.
    let l = open_loop(&common::pid(), &PLANT, f.crossover);
    assert!((l.norm() - 1.0).abs() < 1e-9);
    let t = closed_loop(&common::pid(), &PLANT, f.bandwidth);
    assert!((t.norm() - 0.5f64.sqrt()).abs() < 1e-9);
}

#[test]
fn fractional_loop_figures() {
    for (criterion, (wc, pm, bw)) in [
        (Criterion::High, (61.1, 65.3, 82.1)),
        (Criterion::Low, (33.5, 60.5, 46.7)),
    ] {
        let g = Gains::Piidd(common::tuned(criterion));
        let f = loop_figures(&g, &PLANT).unwrap();
        assert!(close(f.crossover, wc, 2e-3), "{criterion:?} {f:?}");
        assert!((f.phase_margin - pm).abs() < 0.06, "{criterion:?} {f:?}");
        assert!(close(f.bandwidth, bw, 2e-3), "{criterion:?} {f:?}");
    }
}

#[test]
fn phase_margin_by_hand_for_the_pid() {
    // ∠L = atan((K_d ω² − K_i)/(K_p ω)) − 90° − atan(Jω/B) − 90°… written out independently:
    let f = loop_figures(&common::pid(), &PLANT).unwrap();
    let w = f.crossover;
    let (kp, ki, kd) = (0.25, 0.005, 0.035);
    let phase_c = ((kd * w * w - ki) / (kp * w)).atan();
    let phase_p = -90f64.to_radians() - (PLANT.inertia * w / PLANT.damping).atan();
    let pm = 180.0 + (phase_c + phase_p).to_degrees();
    assert!((pm - f.phase_margin).abs() < 1e-9);
    // And the plant response is 1/(Js² + Bs).
    let p = plant_response(&PLANT, 2.0);
    let want = 1.0 / (-PLANT.inertia * 4.0 + PLANT.damping * 2.0 * num_complex::Complex64::i());
    assert!((p - want).norm() < 1e-12 * want.norm());
    let c = controller_response(&common::pid(), 2.0);
    assert!((c.re - kp).abs() < 1e-15 && (c.im - (kd * 2.0 - ki / 2.0)).abs() < 1e-15);
}

#[test]
fn a_loop_without_gain_has_no_crossover() {
    let g = Gains::Pid(PidGains {
        kp: 0.0,
        ki: 0.0,
        kd: 0.0,
    });
    assert_eq!(loop_figures(&g, &PLANT), Err(FreqError::NoCrossover));
    let bad = fracaxis::plant::Plant {
        inertia: 0.0,
        damping: 1.0,
    };
    assert!(matches!(
        loop_figures(&common::pid(), &bad),
        Err(FreqError::Input(
            fracaxis::control::loop_input::LoopInputError::Plant { .. }
        ))
    ));
    assert!((log_space(1.0, 100.0, 3)[1] - 10.0).abs() < 1e-12);
}
