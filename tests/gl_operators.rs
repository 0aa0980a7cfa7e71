//! Grünwald–Letnikov weights and operators against closed forms.
use std::f64::consts::PI;

use fracaxis::control::{gl_weights, Differintegrator};

/// Γ(x) by the Lanczos approximation (g = 7, 9 terms) with the reflection formula — written
/// here, independently of the recursion under test.
fn gamma(x: f64) -> f64 {
    const G: f64 = 7.0;
    const C: [f64; 9] = [
        0.999_999_999_999_809_9,
        676.520_368_121_885_1,
        -1_259.139_216_722_402_8,
        771.323_428_777_653_1,
        -176.615_029_162_140_6,
        12.507_343_278_686_905,
        -0.138_571_095_265_720_12,
        9.984_369_578_019_572e-6,
        1.505_632_735_149_311_6e-7,
    ];
    if x < 0.5 {
        PI / ((PI * x).sin() * gamma(1.0 - x))
    } else {
        let x = x - 1.0;
        let mut a = C[0];
        let t = x + G + 0.5;
        for (i, c) in C.iter().enumerate().skip(1) {
            a += c / (x + i as f64);
        }
        (2.0 * PI).sqrt() * t.powf(x + 0.5) * (-t).exp() * a
    }
}

#[test]
fn weights_are_signed_binomials() {
    // (−1)^j C(α, j) = Γ(j − α) / (Γ(−α) Γ(j + 1)) for non-integer α.
    for alpha in [0.5, -0.5, 0.3, -1.7, 1.25] {
        let w = gl_weights(alpha, 60);
        for (j, wj) in w.iter().enumerate() {
            let closed = gamma(j as f64 - alpha) / (gamma(-alpha) * gamma(j as f64 + 1.0));
            assert!(
                (wj - closed).abs() <= 1e-11 * closed.abs().max(1e-300),
                "α={alpha} j={j}: {wj} vs {closed}"
            );
        }
    }
    // The paper's six half-order taps, by the product form C(α, j) = Π_{i<j} (α − i)/(i + 1).
    for alpha in [0.5, -0.5] {
        let w = gl_weights(alpha, 6);
        for (j, wj) in w.iter().enumerate() {
            let c: f64 = (0..j)
                .map(|i| (alpha - i as f64) / (i as f64 + 1.0))
                .product();
            let sign = if j % 2 == 0 { 1.0 } else { -1.0 };
            assert!((wj - sign * c).abs() < 1e-15);
        }
    }
    assert_eq!(gl_weights(0.5, 3), vec![1.0, -0.5, -0.125]);
    assert_eq!(gl_weights(-0.5, 3), vec![1.0, 0.5, 0.375]);
}

/// 2√(t/π) = t^{½}/Γ(3/2): D^{½} t and D^{−½} 1.
fn two_sqrt_t_over_pi(t: f64) -> f64 {
    2.0 * (t / PI).sqrt()
}

#[test]
fn half_derivative_of_a_ramp() {
    let ts = 1e-3;
    let n = 2000;
    let mut d = Differintegrator::new(0.5, ts, 4096).unwrap();
    for k in 0..=n {
        let t = k as f64 * ts;
        let y = d.step(t);
        if t >= 0.1 {
            let want = two_sqrt_t_over_pi(t);
            assert!((y - want).abs() < 2e-3 * want, "t={t}: {y} vs {want}");
        }
    }
}

#[test]
fn half_integral_of_a_constant() {
    let ts = 1e-3;
    let mut d = Differintegrator::new(-0.5, ts, 4096).unwrap();
    for k in 0..=3000 {
        let t = k as f64 * ts;
        let y = d.step(1.0);
        if t >= 0.1 {
            let want = two_sqrt_t_over_pi(t);
            // The GL sum samples the constant from t = 0, a left-endpoint rule: error O(√Ts).
            assert!((y - want).abs() < 2e-2 * want, "t={t}: {y} vs {want}");
        }
    }
    // And the sum converges: a quarter of the period gives a clearly smaller error at t = 1 s.
    let err = |ts: f64| {
        let steps = (1.0 / ts).round() as usize;
        let mut d = Differintegrator::new(-0.5, ts, steps + 1).unwrap();
        let mut y = 0.0;
        for _ in 0..=steps {
            y = d.step(1.0);
        }
        (y - two_sqrt_t_over_pi(1.0)).abs()
    };
    let (e1, e2) = (err(1e-3), err(2.5e-4));
    assert!(e2 < 0.6 * e1, "{e1} {e2}");
}

#[test]
fn two_half_derivatives_make_the_first_derivative() {
    // With full memory the weights convolve exactly: (1 − z)^{½}(1 − z)^{½} = 1 − z.
    let ts = 2e-3;
    let mut d1 = Differintegrator::new(0.5, ts, 2048).unwrap();
    let mut d2 = Differintegrator::new(0.5, ts, 2048).unwrap();
    let mut prev = 0.0;
    for k in 0..1500 {
        let t = k as f64 * ts;
        let x = t * t;
        let y = d2.step(d1.step(x));
        let backward = (x - prev) / ts;
        prev = x;
        assert!(
            (y - backward).abs() < 1e-9 * backward.abs().max(1.0),
            "k={k}"
        );
        // and the backward difference of t² is 2t − Ts.
        assert!((y - 2.0 * t).abs() <= 1.0001 * ts + 1e-9, "k={k}");
    }
}

#[test]
fn fill_is_a_long_constant_history() {
    let (ts, m) = (0.01, 6);
    let mut a = Differintegrator::new(-0.5, ts, m).unwrap();
    let mut b = Differintegrator::new(-0.5, ts, m).unwrap();
    a.fill(2.0);
    for _ in 0..m {
        b.step(2.0);
    }
    for x in [1.0, -3.0, 0.5] {
        assert!((a.step(x) - b.step(x)).abs() < 1e-12);
    }
    a.reset();
    assert_eq!(a.output(), 0.0);
}
