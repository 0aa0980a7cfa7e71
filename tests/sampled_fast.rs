//! The sampled loop's O(n log n) verdict (`control::sampled`: poles counted by the certified
//! argument principle, M_s from the FFT grid) against independent figures: the poles found
//! directly as roots of the characteristic polynomial (Aberth's iteration, short memories) on the
//! paper's three configurations with their gains scaled until the loop is unstable — the verdict
//! flips at the same gain both ways — and the closed form of a P-only loop on the ZOH plant
//! (Jury's conditions for its second-order characteristic polynomial, and M_s from the plant's
//! own ZOH transfer function written out here).

use fracaxis::config::Config;
use fracaxis::control::stability::polynomial_roots;
use fracaxis::control::{Gains, PidGains, SampledLoop};
use fracaxis::plant::Plant;
use num_complex::Complex64;

fn config(name: &str) -> Config {
    Config::load(
        &std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
            .join("config")
            .join(name),
    )
    .unwrap()
}

/// Every gain of `g` times `k`.
fn scaled(g: &Gains, k: f64) -> Gains {
    let mut g = *g;
    match &mut g {
        Gains::Pid(p) => {
            p.kp *= k;
            p.ki *= k;
            p.kd *= k;
        }
        Gains::Piidd(p) => {
            p.kp *= k;
            p.ki *= k;
            p.kd *= k;
            p.khi *= k;
            p.khd *= k;
        }
        Gains::PiLambdaDMu(p) => {
            p.kp *= k;
            p.kfi *= k;
            p.kfd *= k;
        }
    }
    g
}

/// Stable by the roots of P(z) found directly: every modulus < 1.
fn stable_by_roots(l: &SampledLoop) -> bool {
    let p: Vec<f64> = l.characteristic().iter().rev().copied().collect();
    let roots = polynomial_roots(&p).unwrap();
    assert_eq!(roots.len(), l.poles());
    roots.iter().all(|z| z.norm() < 1.0)
}

/// The smallest scale k in [lo, hi] at which `unstable(k)` holds, by bisection to 1e-9 relative.
fn flip(lo: f64, hi: f64, unstable: impl Fn(f64) -> bool) -> f64 {
    assert!(!unstable(lo) && unstable(hi), "no flip in [{lo}, {hi}]");
    let (mut a, mut b) = (lo, hi);
    while b - a > 1e-9 * b {
        let m = 0.5 * (a + b);
        if unstable(m) {
            b = m;
        } else {
            a = m;
        }
    }
    b
}

#[test]
fn the_count_and_the_roots_flip_at_the_same_gain_on_the_papers_configs() {
    for name in ["pid.toml", "piidd-h.toml", "piidd-l.toml"] {
        let c = config(name);
        let plant = c.plant.unwrap();
        for memory in [c.controller.memory, 24] {
            for delay in [0, 1] {
                let lp = |k: f64| {
                    SampledLoop::new(
                        &scaled(&c.controller.gains, k),
                        &plant,
                        c.controller.period,
                        memory,
                        delay,
                    )
                    .unwrap()
                };
                // The scan: both ways agree at every scale, stable at the paper's gains,
                // unstable somewhere above.
                let mut first_unstable = None;
                for i in 0..=60 {
                    let k = 10f64.powf(-1.0 + 4.0 * i as f64 / 60.0);
                    let l = lp(k);
                    let fast = l.report();
                    assert_eq!(
                        fast.stable,
                        stable_by_roots(&l),
                        "{name} memory {memory} delay {delay} scale {k}"
                    );
                    assert_eq!(fast.stable, fast.unstable_poles == 0);
                    if !fast.stable && first_unstable.is_none() {
                        first_unstable = Some(k);
                    }
                }
                assert!(lp(1.0).report().stable, "{name}");
                let hi = first_unstable.unwrap_or_else(|| panic!("{name}: never unstable"));
                let by_count = flip(hi / 10f64.powf(4.0 / 60.0), hi, |k| {
                    !lp(k).stable_and_ms().0
                });
                let by_roots = flip(hi / 10f64.powf(4.0 / 60.0), hi, |k| {
                    !stable_by_roots(&lp(k))
                });
                assert!(
                    (by_count - by_roots).abs() < 1e-8 * by_roots,
                    "{name} memory {memory} delay {delay}: flips at {by_count} (count) and {by_roots} (roots)"
                );
                // Just past the flip at least one pole is outside, and the radius says so.
                let past = lp(by_count * (1.0 + 1e-6)).report();
                assert!(!past.stable && past.unstable_poles >= 1);
                assert!(past.spectral_radius.unwrap() >= 1.0);
            }
        }
    }
}

/// The ZOH of 1/(s(Js + B)) written out: G(x) = x(g₁ + g₂x)/((1 − x)(1 − φx)), x = z⁻¹, with
/// g₁ = (T − (1 − φ)/a)/B, g₂ = ((1 − φ)/a − Tφ)/B, a = B/J, φ = e^{−aT}.
fn zoh(p: &Plant, t: f64) -> (f64, f64, f64) {
    let a = p.damping / p.inertia;
    let phi = (-a * t).exp();
    (
        (t - (1.0 - phi) / a) / p.damping,
        ((1.0 - phi) / a - t * phi) / p.damping,
        phi,
    )
}

#[test]
fn a_p_only_loop_loses_stability_at_the_closed_form_gain() {
    // Characteristic polynomial z² + a₁z + a₀, a₁ = g₁K − (1 + φ), a₀ = φ + g₂K; Jury: stable iff
    // a₀ < 1 and 1 ± a₁ + a₀ > 0, i.e. 0 < K < min((1 − φ)/g₂, 2(1 + φ)/(g₁ − g₂)).
    for (plant, t) in [
        (
            Plant {
                inertia: 1.04e-3,
                damping: 1.45e-3,
            },
            0.006,
        ),
        (
            Plant {
                inertia: 2e-4,
                damping: 0.05,
            },
            0.002,
        ),
        (
            Plant {
                inertia: 0.03,
                damping: 0.4,
            },
            0.01,
        ),
    ] {
        let (g1, g2, phi) = zoh(&plant, t);
        let k_max = ((1.0 - phi) / g2).min(2.0 * (1.0 + phi) / (g1 - g2));
        let at = |k: f64| {
            SampledLoop::new(
                &Gains::Pid(PidGains {
                    kp: k,
                    ki: 0.0,
                    kd: 0.0,
                }),
                &plant,
                t,
                1,
                0,
            )
            .unwrap()
        };
        assert!(at(k_max * (1.0 - 1e-7)).report().stable, "{plant:?}");
        let r = at(k_max * (1.0 + 1e-7)).report();
        assert!(!r.stable && r.unstable_poles == 2, "{plant:?}: {r:?}");
        // M_s at half the limit against 1/|1 + L| on a fine grid of the closed form.
        let k = 0.5 * k_max;
        let l = |w: f64| {
            let x = Complex64::from_polar(1.0, -w * t);
            k * x * (g1 + g2 * x) / ((1.0 - x) * (1.0 - phi * x))
        };
        let wn = std::f64::consts::PI / t;
        let n = 400_000;
        let want = (1..=n)
            .map(|i| 1.0 / (1.0 + l(wn * i as f64 / n as f64)).norm())
            .fold(0.0, f64::max);
        let got = at(k).report().ms;
        assert!(
            (got - want).abs() < 1e-6 * want,
            "{plant:?}: M_s {got} against {want}"
        );
    }
}

#[test]
fn the_spectral_radius_is_given_where_affordable_and_never_made_up() {
    let c = config("piidd-h.toml");
    let plant = c.plant.unwrap();
    let at = |memory| {
        SampledLoop::new(&c.controller.gains, &plant, 0.006, memory, 0)
            .unwrap()
            .report()
    };
    let short = at(64);
    let radius = short.spectral_radius.unwrap();
    assert!(short.stable && radius < 1.0 && radius > 0.9, "{short:?}");
    let long = at(fracaxis::control::sampled::SPECTRAL_RADIUS_MAX_TAPS + 1);
    assert!(long.stable, "{long:?}");
    assert_eq!(long.spectral_radius, None);
    assert!(long.spectral_radius_text().contains("not computed"));
}
