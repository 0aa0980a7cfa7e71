//! The ρ rule against the paper: Table 1, the PID corners (eq. 23), ω_min, ρ_max and refusals.
#[path = "support/paper.rs"]
mod common;

use common::{close, two_digits, PID};
use fracaxis::control::tuning::{
    log_minimum, pid_corners, pid_magnitude, piidd_corners, rho_max, tune, TuningError,
};
use fracaxis::control::{Criterion, PidGains, TuneSpec};

#[test]
fn table_1_to_two_significant_digits() {
    // Table 1 of the paper: Kp, Ki, Khi, Kd, Khd.
    let table = [
        (Criterion::High, [3.3e-1, 5.0e-3, 9.3e-2, 3.5e-2, 2.5e-1]),
        (Criterion::Low, [1.5e-1, 2.3e-3, 4.2e-2, 1.6e-2, 1.1e-1]),
    ];
    for (criterion, want) in table {
        let g = common::tuned(criterion);
        let got = [g.kp, g.ki, g.khi, g.kd, g.khd];
        for (i, (g, w)) in got.iter().zip(want).enumerate() {
            if criterion == Criterion::Low && i == 2 {
                // C_L's K_hi: the exact minima (min|C_PID| = K_p = 0.25 at ω_min, min|C_H| =
                // 0.54649, checked by an independent scan) give 0.25/0.54649 × 0.092948 = 0.042520,
                // which rounds to 4.3e-2; the paper prints 4.2e-2, i.e. its scale was ≤ 0.4571
                // instead of 0.45746 (0.08 % lower, presumably a coarser minimum). Every other
                // gain rounds to the table; this one is held to 1.5 % of it.
                assert!(close(*g, w, 0.015), "C_L K_hi = {g}");
                continue;
            }
            assert!(
                (two_digits(*g) - w).abs() < 1e-9 * w,
                "{criterion:?} gain #{i}: {g} rounds to {} not {w}",
                two_digits(*g)
            );
        }
    }
}

#[test]
fn pid_corners_minimum_and_rho_max() {
    let (w1, w2) = pid_corners(&PID).unwrap();
    assert!(close(w1, 2.01e-2, 5e-3), "{w1}");
    assert!(close(w2, 7.12, 5e-3), "{w2}");
    // The PID magnitude is least at √(K_i/K_d) = 0.378 rad/s.
    let (wmin, _) = log_minimum(|w| pid_magnitude(&PID, w), 1e-3, 1e3);
    assert!(close(wmin, 0.378, 2e-3), "{wmin}");
    assert!(close(wmin, (PID.ki / PID.kd).sqrt(), 1e-6));
    let rm = rho_max(&PID).unwrap();
    assert!(close(rm, 18.85, 1e-3), "{rm}");
    // 355.1 (quoted with Fig. 8) is ω_c2/ω_c1, i.e. ρ_max².
    assert!(close(rm * rm, 355.1, 1e-3));
}

#[test]
fn rho_outside_the_range_is_refused_with_rho_max() {
    for rho in [50.0, 200.0, 355.1, 1.0, 0.5, 18.9] {
        let err = piidd_corners(&PID, rho).unwrap_err();
        match err {
            TuningError::RhoOutOfRange { rho: r, rho_max } => {
                assert_eq!(r, rho);
                assert!(close(rho_max, 18.85, 1e-3));
            }
            other => panic!("{other:?}"),
        }
        assert!(err.to_string().contains("18.845"), "{err}");
    }
    assert!(piidd_corners(&PID, 18.8).is_ok());
}

#[test]
fn corners_are_spread_by_rho() {
    let c = piidd_corners(&PID, 4.0).unwrap();
    let (w1, w2) = pid_corners(&PID).unwrap();
    let want = [w1 / 4.0, w1 * 4.0, w2 / 4.0, w2 * 4.0];
    for (a, b) in c.iter().zip(want) {
        assert!(close(*a, b, 1e-12));
    }
}

#[test]
fn complex_pid_zeros_are_refused() {
    // K_p² = 0.01 < 4 K_d K_i = 0.07.
    let pid = PidGains {
        kp: 0.1,
        ki: 0.5,
        kd: 0.035,
    };
    let err = tune(&TuneSpec {
        pid,
        rho: 2.0,
        criterion: Criterion::High,
    })
    .unwrap_err();
    assert!(matches!(err, TuningError::ComplexZeros { .. }), "{err:?}");
    assert!(pid_corners(&pid).is_err());
}
