//! Matignon's test against independent methods: Routh–Hurwitz for the PID, the argument
//! principle (winding number of the characteristic polynomial around the unstable sector) and
//! sign changes on the negative real axis, and the paper's C_H root angles.
#[path = "support/paper.rs"]
mod common;

use std::f64::consts::PI;

use common::PLANT;
use fracaxis::control::stability::characteristic;
use fracaxis::control::{
    matignon, Criterion, Gains, PiLambdaDMuGains, PidGains, PiiddGains, Region, StabilityError,
};
use num_complex::Complex64;

/// The polynomial written out here from the paper's formula, ascending powers of σ = s^½.
fn sigma_poly(g: &PiiddGains) -> Vec<f64> {
    let (j, b) = (PLANT.inertia, PLANT.damping);
    vec![g.ki, g.khi, g.kp, g.khd, b + g.kd, 0.0, j]
}

fn eval(c: &[f64], z: Complex64) -> Complex64 {
    c.iter()
        .rev()
        .fold(Complex64::new(0.0, 0.0), |acc, &a| acc * z + a)
}

/// Number of zeros of the polynomial in `{0 < |σ| < R, a < arg σ < b}` by the argument principle.
fn zeros_in_sector(c: &[f64], a: f64, b: f64) -> i64 {
    let n = *c.last().unwrap();
    let r = 2.0 * (1.0 + c.iter().map(|x| (x / n).abs()).fold(0.0, f64::max));
    let steps = 40_000;
    let mut path = Vec::with_capacity(3 * steps + 3);
    for k in 0..=steps {
        path.push(Complex64::from_polar(
            r * (k as f64 / steps as f64).powi(3),
            a,
        ));
    }
    for k in 0..=steps {
        path.push(Complex64::from_polar(
            r,
            a + (b - a) * k as f64 / steps as f64,
        ));
    }
    for k in (0..=steps).rev() {
        path.push(Complex64::from_polar(
            r * (k as f64 / steps as f64).powi(3),
            b,
        ));
    }
    let mut total = 0.0;
    let mut prev = eval(c, path[0]);
    for z in &path[1..] {
        let p = eval(c, *z);
        total += (p / prev).arg();
        prev = p;
    }
    (total / (2.0 * PI)).round() as i64
}

/// Sign changes of P(−x) over x ∈ (0, R): a lower bound on the negative real roots (exact when
/// they are simple and separated by more than the grid).
fn negative_real_roots(c: &[f64]) -> usize {
    let f = |x: f64| eval(c, Complex64::new(-x, 0.0)).re;
    let pts: Vec<f64> = (0..=200_000)
        .map(|k| 10f64.powf(-6.0 + 10.0 * k as f64 / 200_000.0))
        .collect();
    pts.windows(2)
        .filter(|w| f(w[0]).signum() != f(w[1]).signum())
        .count()
}

/// Unstable per the argument principle: zeros with |arg σ| < π/4 (both halves).
fn unstable_count(c: &[f64]) -> i64 {
    zeros_in_sector(c, -PI / 4.0, PI / 4.0)
}

#[test]
fn paper_c_h_roots() {
    let g = common::tuned(Criterion::High);
    let rep = matignon(&Gains::Piidd(g), &PLANT).unwrap();
    assert!(rep.stable && !rep.marginal);
    assert_eq!(rep.q, 0.5);
    assert_eq!(rep.roots.len(), 6);
    let pair: Vec<_> = rep
        .roots
        .iter()
        .filter(|r| r.region == Region::UnderDamped)
        .collect();
    assert_eq!(pair.len(), 2, "{:?}", rep.roots);
    for r in &pair {
        assert!((r.arg_deg.abs() - 70.2).abs() < 0.05, "{r:?}");
    }
    assert!((pair[0].im + pair[1].im).abs() < 1e-9 * pair[0].im.abs());
    let ultra = rep
        .roots
        .iter()
        .filter(|r| r.region == Region::UltraDamped)
        .count();
    assert_eq!(ultra, 4, "{:?}", rep.roots);
    // Independently: no zero in the unstable sector, one in (π/4, π/2) above the axis, four on the
    // negative real axis, and each reported root is a root.
    let c = sigma_poly(&g);
    assert_eq!(unstable_count(&c), 0);
    assert_eq!(zeros_in_sector(&c, PI / 4.0 + 1e-3, PI / 2.0 - 1e-3), 1);
    assert_eq!(negative_real_roots(&c), 4);
    let scale: f64 = c.iter().map(|x| x.abs()).sum();
    for r in &rep.roots {
        let z = Complex64::new(r.re, r.im);
        let mag: f64 = c
            .iter()
            .enumerate()
            .map(|(i, a)| a.abs() * z.norm().powi(i as i32))
            .sum();
        assert!(eval(&c, z).norm() < 1e-10 * mag.max(scale), "{r:?}");
    }
    // The characteristic polynomial is the one written above.
    assert_eq!(
        characteristic(&Gains::Piidd(g), &PLANT)
            .unwrap()
            .coefficients,
        c
    );
}

#[test]
fn pid_verdicts_agree_with_routh_hurwitz() {
    // J s³ + (B + K_d) s² + K_p s + K_i: stable iff all coefficients > 0 and (B + K_d) K_p > J K_i.
    let mut seen = [0usize; 2];
    for &kp in &[0.01, 0.05, 0.25, 1.0, 4.0] {
        for &ki in &[1e-3, 0.005, 0.1, 1.0, 10.0, 100.0] {
            for &kd in &[1e-4, 1e-3, 0.035, 0.3] {
                let a2 = PLANT.damping + kd;
                let routh = a2 * kp > PLANT.inertia * ki;
                let margin = (a2 * kp - PLANT.inertia * ki).abs() / (a2 * kp);
                if margin < 1e-3 {
                    continue;
                }
                let rep = matignon(&Gains::Pid(PidGains { kp, ki, kd }), &PLANT).unwrap();
                assert_eq!(rep.stable, routh, "kp={kp} ki={ki} kd={kd}: {rep:?}");
                seen[routh as usize] += 1;
            }
        }
    }
    assert!(seen[0] > 10 && seen[1] > 10, "{seen:?}");
}

#[test]
fn piidd_verdicts_agree_with_the_argument_principle() {
    let base = common::tuned(Criterion::High);
    let mut unstable = 0;
    for &khd in &[-0.5, -0.2, 0.0, 0.25, 1.0] {
        for &khi in &[-0.5, 0.093, 2.0, 20.0] {
            for &ki in &[0.005, 1.0, 20.0] {
                let g = PiiddGains {
                    khd,
                    khi,
                    ki,
                    ..base
                };
                let rep = matignon(&Gains::Piidd(g), &PLANT).unwrap();
                let count = unstable_count(&sigma_poly(&g));
                let reported = rep
                    .roots
                    .iter()
                    .filter(|r| r.region == Region::Unstable)
                    .count() as i64;
                assert_eq!(reported, count, "{g:?}: {rep:?}");
                assert_eq!(rep.stable, count == 0, "{g:?}");
                unstable += (count > 0) as usize;
            }
        }
    }
    assert!(unstable >= 10, "{unstable}");
    // A large negative half-derivative gain is unstable.
    let g = PiiddGains { khd: -0.5, ..base };
    assert!(!matignon(&Gains::Piidd(g), &PLANT).unwrap().stable);
}

/// Without K_i (or K_hi) the equation is not multiplied by s. A PD is J s² + (B + K_d) s + K_p:
/// stable, its two roots (σ² = s) where the quadratic formula puts them. A PDD½ (the C_H gains
/// without either integral) and a PI½DD½ without K_i agree with the argument principle on the
/// polynomial written out here. A pure D leaves the plant's free integrator: marginal, one σ = 0.
#[test]
fn pd_and_pdd_half_are_stable_pure_d_is_marginal() {
    let (j, b) = (PLANT.inertia, PLANT.damping);
    let (kp, kd) = (1.0, 0.01);
    let pd = matignon(&Gains::Pid(PidGains { kp, ki: 0.0, kd }), &PLANT).unwrap();
    assert!(pd.stable && !pd.marginal, "{pd:?}");
    assert_eq!(pd.roots.len(), 4, "{pd:?}");
    let disc = Complex64::new((b + kd).powi(2) - 4.0 * j * kp, 0.0).sqrt();
    let s_roots = [
        (-(b + kd) + disc) / (2.0 * j),
        (-(b + kd) - disc) / (2.0 * j),
    ];
    for r in &pd.roots {
        let s = Complex64::new(r.re, r.im).powi(2);
        assert!(
            s_roots.iter().any(|x| (x - s).norm() < 1e-9 * x.norm()),
            "σ² = {s} not in {s_roots:?}"
        );
    }

    let base = common::tuned(Criterion::High);
    let pdd = PiiddGains {
        ki: 0.0,
        khi: 0.0,
        ..base
    };
    let rep = matignon(&Gains::Piidd(pdd), &PLANT).unwrap();
    assert!(rep.stable, "{rep:?}");
    assert_eq!(unstable_count(&[pdd.kp, pdd.khd, b + pdd.kd, 0.0, j]), 0);
    assert_eq!(rep.roots.len(), 4);

    let no_ki = PiiddGains { ki: 0.0, ..base };
    let rep = matignon(&Gains::Piidd(no_ki), &PLANT).unwrap();
    let poly = [no_ki.khi, no_ki.kp, no_ki.khd, b + no_ki.kd, 0.0, j];
    assert_eq!(rep.stable, unstable_count(&poly) == 0, "{rep:?}");
    assert!(rep.stable, "{rep:?}");
    assert_eq!(rep.roots.len(), 5);

    // PI^½D^½ without the integral: J s² + B s + K_fd s^½ + K_p.
    let pldm = matignon(
        &Gains::PiLambdaDMu(PiLambdaDMuGains {
            kp: 0.33,
            kfi: 0.0,
            kfd: 0.25,
            lambda: 0.5,
            mu: 0.5,
        }),
        &PLANT,
    )
    .unwrap();
    assert!(pldm.stable, "{pldm:?}");
    assert_eq!(pldm.roots.len(), 4);

    for g in [
        Gains::Pid(PidGains {
            kp: 0.0,
            ki: 0.0,
            kd: 0.035,
        }),
        Gains::Piidd(PiiddGains {
            kp: 0.0,
            ki: 0.0,
            khi: 0.0,
            ..base
        }),
    ] {
        let rep = matignon(&g, &PLANT).unwrap();
        assert!(!rep.stable && rep.marginal, "{rep:?}");
        let zero: Vec<_> = rep
            .roots
            .iter()
            .filter(|r| r.re == 0.0 && r.im == 0.0)
            .collect();
        // s = 0 is σ = 0 twice when nothing else has a σ term (the PID), once with K_hd σ.
        let want = if matches!(g, Gains::Pid(_)) { 2 } else { 1 };
        assert_eq!(zero.len(), want, "{rep:?}");
        assert!(zero.iter().all(|r| r.region == Region::Marginal));
    }
}

/// The continuous ideal of a PID is stable for any K_p large enough (Routh–Hurwitz:
/// (B + K_d) K_p > J K_i), however large: the root finder must neither overflow nor invent a root.
/// Past K_p ≈ 10²⁰ the roots' angle from the boundary, ≈ (B + K_d)/(2 √(J K_p)) rad, is below
/// what a double resolves, and the honest verdict is marginal; never unstable, never an error.
/// (The loop as it runs is another matter: tests/sampled_loop.rs.)
#[test]
fn huge_gains_are_judged_by_routh_hurwitz_not_by_overflow() {
    for kp in [25.0, 1e6, 1e10, 1e100, 1e300] {
        let g = Gains::Pid(PidGains {
            kp,
            ki: 0.5,
            kd: 3.5,
        });
        let rep = matignon(&g, &PLANT).unwrap_or_else(|e| panic!("kp = {kp}: {e}"));
        assert!(
            rep.roots.iter().all(|r| r.region != Region::Unstable),
            "kp = {kp}: {rep:?}"
        );
        assert_eq!(rep.stable, kp <= 1e10, "kp = {kp}: {rep:?}");
        assert_eq!(rep.roots.len(), 6, "kp = {kp}");
        if kp < 1e6 {
            continue;
        }
        // Once the pair is complex, four roots with |s| = |σ|² ≈ √(K_p/J).
        let wn = (kp / PLANT.inertia).sqrt();
        let big = rep
            .roots
            .iter()
            .filter(|r| ((r.re * r.re + r.im * r.im) / wn - 1.0).abs() < 1e-3)
            .count();
        assert_eq!(big, 4, "kp = {kp}: {rep:?}");
    }
}

#[test]
fn pilambdadmu_commensurate_orders() {
    let g = |lambda: f64, mu: f64| {
        Gains::PiLambdaDMu(PiLambdaDMuGains {
            kp: 0.33,
            kfi: 0.093,
            kfd: 0.25,
            lambda,
            mu,
        })
    };
    // λ = μ = ½: J σ⁵ + B σ³ + K_fd σ² + K_p σ + K_fi (ascending below).
    let fo = matignon(&g(0.5, 0.5), &PLANT).unwrap();
    assert_eq!(fo.q, 0.5);
    let hand = [0.093, 0.33, 0.25, PLANT.damping, 0.0, PLANT.inertia];
    assert_eq!(fo.roots.len(), 5);
    assert_eq!(fo.stable, unstable_count(&hand) == 0);
    for r in &fo.roots {
        assert!(eval(&hand, Complex64::new(r.re, r.im)).norm() < 1e-9);
    }
    // λ = μ = 1 is a PID: q = 1 and Routh–Hurwitz.
    let one = matignon(&g(1.0, 1.0), &PLANT).unwrap();
    assert_eq!(one.q, 1.0);
    assert_eq!(one.roots.len(), 3);
    let routh = (PLANT.damping + 0.25) * 0.33 > PLANT.inertia * 0.093;
    assert_eq!(one.stable, routh);
    // λ = 0.3, μ = 0.7: q = 1/10, degree 2·10 + 3 = 23.
    let tenth = matignon(&g(0.3, 0.7), &PLANT).unwrap();
    assert!((tenth.q - 0.1).abs() < 1e-15);
    assert_eq!(tenth.roots.len(), 23);
    // 0.3333333 is 1/3 within the tolerance.
    assert!((matignon(&g(0.3333333, 1.0), &PLANT).unwrap().q - 1.0 / 3.0).abs() < 1e-15);
    // Not commensurate within 1/20.
    assert!(matches!(
        matignon(&g(0.123456, 0.5), &PLANT),
        Err(StabilityError::NotCommensurate { .. })
    ));
}

#[test]
fn region_names_serialise_as_the_contract_says() {
    let names: Vec<String> = [
        Region::Unstable,
        Region::Marginal,
        Region::UnderDamped,
        Region::OverDamped,
        Region::HyperDamped,
        Region::UltraDamped,
    ]
    .iter()
    .map(|r| {
        let j = serde_json::to_string(r).unwrap();
        assert_eq!(j, format!("\"{r}\""));
        r.to_string()
    })
    .collect();
    assert_eq!(
        names,
        [
            "unstable",
            "marginal",
            "under-damped",
            "over-damped",
            "hyper-damped",
            "ultra-damped"
        ]
    );
}
