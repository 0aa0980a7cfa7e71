//! The continuous ideal by the argument principle (`control::stability::argument_principle`, any
//! orders) against Matignon's test where both apply — the count of right-half-plane poles equals
//! the number of σ-roots in Matignon's unstable sector, over stable and unstable commensurate
//! cases, and the verdict flips at the same gain both ways — and, for orders without a common
//! q ≤ 1/20 (λ = 0.25, μ = 0.98, the case), against roots of the polynomial in
//! σ = s^(1/100) built and solved here. Then the gate accepts and refuses such gains on their
//! merits.

use fracaxis::control::gate::{gate, GateRefusal, LoopTiming};
use fracaxis::control::stability::{
    argument_principle, continuous, polynomial_roots, ContinuousMethod, Region,
};
use fracaxis::control::{matignon, Gains, PiLambdaDMuGains, PidGains, PiiddGains};
use fracaxis::plant::Plant;

const PLANT: Plant = Plant {
    inertia: 1.04e-3,
    damping: 1.45e-3,
};

struct Rng(u64);
impl Rng {
    fn next(&mut self) -> f64 {
        self.0 ^= self.0 << 13;
        self.0 ^= self.0 >> 7;
        self.0 ^= self.0 << 17;
        (self.0 >> 11) as f64 / (1u64 << 53) as f64
    }
    fn log_uniform(&mut self, lo: f64, hi: f64) -> f64 {
        (lo.ln() + (hi.ln() - lo.ln()) * self.next()).exp()
    }
}

fn fo(kp: f64, kfi: f64, kfd: f64, lambda: f64, mu: f64) -> Gains {
    Gains::PiLambdaDMu(PiLambdaDMuGains {
        kp,
        kfi,
        kfd,
        lambda,
        mu,
    })
}

/// Matignon's unstable roots and the argument principle's count, which must be equal.
fn both(g: &Gains) -> (usize, usize) {
    let m = matignon(g, &PLANT).unwrap();
    let unstable = m
        .roots
        .iter()
        .filter(|r| r.region == Region::Unstable)
        .count();
    let c = argument_principle(g, &PLANT).unwrap();
    (
        unstable,
        c.right_half_plane_zeros.expect("no pole on the axis"),
    )
}

#[test]
fn the_count_equals_matignons_unstable_roots_on_commensurate_loops() {
    let mut rng = Rng(0x1234_5678_9abc_def1);
    let (mut stable, mut unstable) = (0, 0);
    for i in 0..300 {
        let g = match i % 3 {
            0 => Gains::Pid(PidGains {
                kp: rng.log_uniform(1e-3, 50.0),
                ki: rng.log_uniform(1e-4, 50.0),
                kd: rng.log_uniform(1e-5, 1.0),
            }),
            1 => Gains::Piidd(PiiddGains {
                kp: rng.log_uniform(1e-3, 50.0),
                ki: rng.log_uniform(1e-4, 50.0),
                khi: rng.log_uniform(1e-4, 50.0),
                kd: rng.log_uniform(1e-5, 1.0),
                khd: rng.log_uniform(1e-4, 5.0),
            }),
            _ => {
                let (lambda, mu) =
                    [(0.5, 0.5), (0.3, 0.7), (1.0, 1.0), (0.25, 0.75), (0.5, 1.5)][(i / 3) % 5];
                fo(
                    rng.log_uniform(1e-3, 50.0),
                    rng.log_uniform(1e-4, 50.0),
                    rng.log_uniform(1e-5, 1.0),
                    lambda,
                    mu,
                )
            }
        };
        let (by_roots, by_count) = both(&g);
        assert_eq!(by_roots, by_count, "case {i}: {g:?}");
        let c = continuous(&g, &PLANT).unwrap();
        assert_eq!(c.method, ContinuousMethod::Matignon);
        assert_eq!(c.stable, c.count.stable(), "case {i}: {g:?}");
        if by_roots == 0 {
            stable += 1;
        } else {
            unstable += 1;
        }
    }
    assert!(
        stable >= 50 && unstable >= 50,
        "{stable} stable, {unstable} unstable"
    );
}

#[test]
fn the_verdict_flips_at_the_same_gain_both_ways() {
    // A negative derivative gain destabilises the loop at some |K_d|: bisect the flip with each test.
    let cases: [fn(f64) -> Gains; 3] = [
        |k| {
            Gains::Pid(PidGains {
                kp: 0.25,
                ki: 0.005,
                kd: k,
            })
        },
        |k| {
            Gains::Piidd(PiiddGains {
                kp: 0.33,
                ki: 0.005,
                khi: 0.093,
                kd: k,
                khd: 0.25,
            })
        },
        |k| fo(0.3, 0.02, k, 0.3, 0.7),
    ];
    for (n, make) in cases.into_iter().enumerate() {
        let flip = |unstable: &dyn Fn(f64) -> bool| {
            let (mut a, mut b) = (0.05, -0.05);
            assert!(!unstable(a) && unstable(b), "{:?}", make(b));
            for _ in 0..50 {
                let m = 0.5 * (a + b);
                if unstable(m) {
                    b = m;
                } else {
                    a = m;
                }
            }
            0.5 * (a + b)
        };
        let not_stable = flip(&|k| !matignon(&make(k), &PLANT).unwrap().stable);
        let unstable = flip(&|k| {
            let m = matignon(&make(k), &PLANT).unwrap();
            !m.stable && !m.marginal
        });
        let by_count = flip(&|k| !argument_principle(&make(k), &PLANT).unwrap().stable());
        // Matignon calls a root within ANGLE_TOL (10⁻⁶ rad in σ) of its boundary marginal: the
        // boundary itself lies between its "not stable" and its "unstable" flip, and so must the
        // count's.
        let (lo, hi) = (not_stable.min(unstable), not_stable.max(unstable));
        assert!(
            lo - 1e-12 <= by_count && by_count <= hi + 1e-12 && hi - lo < 1e-3 * hi.abs(),
            "{:?}: count flips at {by_count}, Matignon between {not_stable} and {unstable}",
            make(by_count)
        );
        if n == 0 {
            // Routh–Hurwitz on J s³ + (B + K_d) s² + K_p s + K_i: (B + K_d) K_p = J K_i.
            let want = PLANT.inertia * 0.005 / 0.25 - PLANT.damping;
            assert!((by_count - want).abs() < 1e-12, "{by_count} against {want}");
        }
    }
}

#[test]
fn non_commensurate_orders_agree_with_roots_in_s_to_the_hundredth() {
    // λ = 0.25 = 25/100, μ = 0.98 = 98/100: Δ(σ) with σ = s^(1/100), built here from
    // s^λ(J s² + B s + K_p + K_fi s^{−λ} + K_fd s^μ); unstable iff a root has |arg σ| < π/200.
    let (lambda, mu) = (0.25, 0.98);
    let mut seen = (0, 0);
    for (kp, kfi, kfd) in [
        (0.25, 0.02, 0.035),
        (0.25, 0.02, -0.002),
        (3.0, 1.0, 0.01),
        (0.25, 0.5, 0.0005),
        (1e-3, 5.0, 1e-4),
    ] {
        let g = fo(kp, kfi, kfd, lambda, mu);
        assert!(matches!(
            matignon(&g, &PLANT),
            Err(fracaxis::control::StabilityError::NotCommensurate { .. })
        ));
        let mut c = vec![0.0; 226];
        c[225] += PLANT.inertia;
        c[125] += PLANT.damping;
        c[25 + 98] += kfd;
        c[25] += kp;
        c[0] += kfi;
        let roots = polynomial_roots(&c).unwrap();
        let edge = std::f64::consts::PI / 200.0;
        let want = roots.iter().filter(|z| z.arg().abs() < edge).count();
        let got = argument_principle(&g, &PLANT).unwrap();
        assert_eq!(got.right_half_plane_zeros, Some(want), "{g:?}");
        let report = continuous(&g, &PLANT).unwrap();
        assert_eq!(report.method, ContinuousMethod::ArgumentPrinciple);
        assert_eq!(report.stable, want == 0);
        if want == 0 {
            seen.0 += 1;
        } else {
            seen.1 += 1;
        }
    }
    assert!(seen.0 >= 2 && seen.1 >= 1, "{seen:?}");
}

#[test]
fn the_gate_judges_non_commensurate_gains_on_their_merits() {
    let timing = LoopTiming {
        period: 0.006,
        memory: 64,
        torque_delay: 0,
        filter: fracaxis::control::FilterSpec::NONE,
        dynamics: fracaxis::plant::dynamics::PlantDynamics::RIGID,
    };
    let ok = fo(0.25, 0.02, 0.035, 0.25, 0.98);
    let v = gate(&ok, &PLANT, timing, 2.0).unwrap();
    assert!(v.continuous.stable && v.sampled.stable);
    // The same orders with a negative derivative: the continuous ideal is unstable.
    let e = gate(&fo(0.25, 0.02, -0.002, 0.25, 0.98), &PLANT, timing, 2.0).unwrap_err();
    assert!(
        matches!(e, GateRefusal::ContinuousUnstableCount { zeros } if zeros >= 1),
        "{e}"
    );
    // Gains far too high for 6 ms: continuous-stable, sampled-unstable.
    let hot = fo(25.0, 2.0, 3.5, 0.25, 0.98);
    assert!(continuous(&hot, &PLANT).unwrap().stable);
    let e = gate(&hot, &PLANT, timing, 2.0).unwrap_err();
    assert!(matches!(e, GateRefusal::SampledUnstable { .. }), "{e}");
    // No position feedback (K_p = K_fi = 0): a pole at s = 0, marginal.
    let c = argument_principle(&fo(0.0, 0.0, 0.035, 0.25, 0.98), &PLANT).unwrap();
    assert!(c.zero_at_origin && c.marginal() && !c.stable());
}
