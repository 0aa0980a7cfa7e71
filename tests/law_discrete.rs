//! The control laws against the discretisation of DESIGN.md written out by hand, plus the
//! torque limit, anti-windup and bumpless gain changes.
#[path = "support/paper.rs"]
mod common;

use fracaxis::control::{Criterion, Gains, Law, LawError, PiLambdaDMuGains, PidGains, PiiddGains};

fn errors(n: usize) -> Vec<f64> {
    (0..n)
        .map(|k| {
            let t = k as f64 * 0.006;
            (3.0 * t).sin() + 0.3 * (17.0 * t).cos() - 0.2
        })
        .collect()
}

/// (−1)^j C(α, j) by the product form.
fn binom_weight(alpha: f64, j: usize) -> f64 {
    let c: f64 = (0..j)
        .map(|i| (alpha - i as f64) / (i as f64 + 1.0))
        .product();
    if j % 2 == 0 {
        c
    } else {
        -c
    }
}

fn gl(alpha: f64, ts: f64, memory: usize, e: &[f64], k: usize) -> f64 {
    (0..memory.min(k + 1))
        .map(|j| binom_weight(alpha, j) * e[k - j])
        .sum::<f64>()
        * ts.powf(-alpha)
}

#[test]
fn pid_is_the_textbook_sum() {
    let ts = 0.006;
    let g = PidGains {
        kp: 0.25,
        ki: 0.005,
        kd: 0.035,
    };
    let mut law = Law::new(Gains::Pid(g), ts, 6, None).unwrap();
    let e = errors(500);
    let mut sum = 0.0;
    for k in 0..e.len() {
        sum += e[k];
        let prev = if k == 0 { 0.0 } else { e[k - 1] };
        let want = g.kp * e[k] + g.ki * ts * sum + g.kd * (e[k] - prev) / ts;
        let got = law.step(e[k]);
        assert!((got - want).abs() < 1e-12, "k={k}: {got} vs {want}");
        assert!(!law.saturated());
    }
}

#[test]
fn piidd_is_the_papers_sum_with_six_taps() {
    let ts = 0.006;
    let g = common::tuned(Criterion::High);
    let mut law = Law::new(Gains::Piidd(g), ts, 6, None).unwrap();
    let e = errors(400);
    let mut sum = 0.0;
    for k in 0..e.len() {
        sum += e[k];
        let prev = if k == 0 { 0.0 } else { e[k - 1] };
        let want = g.kp * e[k]
            + g.ki * ts * sum
            + g.kd * (e[k] - prev) / ts
            + g.khi * gl(-0.5, ts, 6, &e, k)
            + g.khd * gl(0.5, ts, 6, &e, k);
        let got = law.step(e[k]);
        assert!((got - want).abs() < 1e-11, "k={k}: {got} vs {want}");
    }
}

#[test]
fn pilambdadmu_with_integer_orders_and_full_memory_is_the_pid() {
    let ts = 0.006;
    let e = errors(300);
    let mut fo = Law::new(
        Gains::PiLambdaDMu(PiLambdaDMuGains {
            kp: 0.25,
            kfi: 0.005,
            kfd: 0.035,
            lambda: 1.0,
            mu: 1.0,
        }),
        ts,
        512,
        None,
    )
    .unwrap();
    let mut pid = Law::new(
        Gains::Pid(PidGains {
            kp: 0.25,
            ki: 0.005,
            kd: 0.035,
        }),
        ts,
        512,
        None,
    )
    .unwrap();
    for &x in &e {
        let (a, b) = (fo.step(x), pid.step(x));
        assert!((a - b).abs() < 1e-12, "{a} vs {b}");
    }
    // And with fractional orders it is the GL sum.
    let (lambda, mu) = (0.7, 0.4);
    let g = PiLambdaDMuGains {
        kp: 0.3,
        kfi: 0.02,
        kfd: 0.1,
        lambda,
        mu,
    };
    let mut law = Law::new(Gains::PiLambdaDMu(g), ts, 8, None).unwrap();
    for k in 0..e.len() {
        let want = g.kp * e[k] + g.kfi * gl(-lambda, ts, 8, &e, k) + g.kfd * gl(mu, ts, 8, &e, k);
        assert!((law.step(e[k]) - want).abs() < 1e-11);
    }
}

#[test]
fn the_limit_clips_and_reports() {
    let mut law = Law::new(common::pid(), 0.006, 6, Some(0.5)).unwrap();
    assert_eq!(law.step(10.0), 0.5);
    assert!(law.saturated());
    assert_eq!(law.step(-10.0), -0.5);
    assert!(law.saturated());
    let mut law = Law::new(common::pid(), 0.006, 6, Some(0.5)).unwrap();
    let m = law.step(1e-3);
    assert!(m.abs() < 0.5 && !law.saturated());
}

#[test]
fn integral_holds_while_pushing_into_the_limit() {
    // Pure integrator K_i = 1, T_s = 0.1, limit 1: e = 1 raises Q by 0.1 per step until the next
    // step would pass the limit; then Q holds at 1.0, and e = −1 brings it down at once.
    let g = Gains::Pid(PidGains {
        kp: 0.0,
        ki: 1.0,
        kd: 0.0,
    });
    let mut law = Law::new(g, 0.1, 6, Some(1.0)).unwrap();
    let mut out = Vec::new();
    for _ in 0..30 {
        out.push(law.step(1.0));
    }
    for (k, m) in out.iter().enumerate() {
        let want = (0.1 * (k + 1) as f64).min(1.0);
        assert!((m - want).abs() < 1e-12, "k={k}: {m}");
    }
    // Without anti-windup Q would be 3.0 and the torque would stay at the limit for 20 steps.
    let m = law.step(-1.0);
    assert!((m - 0.9).abs() < 1e-12, "{m}");
}

#[test]
fn integration_continues_when_it_pulls_out_of_the_limit() {
    // A derivative kick drives u beyond +L while the error is negative: integrating e < 0 moves
    // u back towards the limit, so Q must take the sample.
    let g = PidGains {
        kp: 0.0,
        ki: 1.0,
        kd: 1.0,
    };
    let ts = 0.1;
    let mut law = Law::new(Gains::Pid(g), ts, 6, Some(1.0)).unwrap();
    law.step(-0.5); // Q = −0.05, u = −5.05 → clipped; Δ = −0.05 pushes further: holds, Q = 0
    assert!(law.saturated());
    law.step(-0.2); // d = +3 → u = 3 − 0.02: beyond +L, Δ < 0 pulls back: Q = −0.02
    assert!(law.saturated());
    let m = law.step(-0.2); // d = 0: u = Q − 0.02 = −0.04
    assert!((m + 0.04).abs() < 1e-12, "{m}");
}

#[test]
fn half_integral_freezes_in_saturation() {
    // PII½DD½ saturated by a long positive error: after the error returns to 0 and the half-
    // derivative's 6-tap memory has passed, the torque is exactly 0 — neither integral wound up.
    let g = common::tuned(Criterion::High);
    let mut law = Law::new(Gains::Piidd(g), 0.006, 6, Some(0.2)).unwrap();
    for _ in 0..500 {
        assert_eq!(law.step(2.0), 0.2);
    }
    let mut m = f64::NAN;
    for _ in 0..7 {
        m = law.step(0.0);
    }
    assert!(m.abs() < 1e-15, "{m}");
    // The same law with no limit keeps K_i T_s Σe + K_hi D^{−½}e: far from 0.
    let mut free = Law::new(Gains::Piidd(g), 0.006, 6, None).unwrap();
    for _ in 0..500 {
        free.step(2.0);
    }
    let mut m = 0.0;
    for _ in 0..7 {
        m = free.step(0.0);
    }
    assert!((m - g.ki * 0.006 * 1000.0).abs() < 1e-12, "{m}");
}

fn drive(law: &mut Law, e: &[f64]) -> Vec<f64> {
    e.iter().map(|&x| law.step(x)).collect()
}

#[test]
fn gain_change_is_bumpless_and_then_runs_the_new_law() {
    let ts = 0.006;
    let e = errors(600);
    let (k_switch, mem) = (250, 6);
    let old = Gains::Piidd(common::tuned(Criterion::High));
    let new = Gains::Piidd(common::tuned(Criterion::Low));
    let mut law = Law::new(old, ts, mem, None).unwrap();
    drive(&mut law, &e[..k_switch]);
    let mut predicted = law.clone();
    law.set_gains(new).unwrap();
    assert_eq!(law.gains(), new);
    let before = predicted.step(e[k_switch]);
    let after = law.step(e[k_switch]);
    assert!(
        (after - before).abs() < 1e-12 * before.abs().max(1.0),
        "{after} vs {before}"
    );
    // From then on: the new law on the same error history, plus a constant transfer offset.
    let mut fresh = Law::new(new, ts, mem, None).unwrap();
    let f = drive(&mut fresh, &e[..=k_switch]);
    let offset = after - f[k_switch];
    for (k, &x) in e.iter().enumerate().skip(k_switch + 1) {
        let d = law.step(x) - fresh.step(x);
        assert!((d - offset).abs() < 1e-12, "k={k}: {d} vs {offset}");
    }
}

#[test]
fn order_change_is_bumpless_and_keeps_the_history() {
    let ts = 0.006;
    let e = errors(300);
    let g = |lambda, mu, kp| {
        Gains::PiLambdaDMu(PiLambdaDMuGains {
            kp,
            kfi: 0.05,
            kfd: 0.2,
            lambda,
            mu,
        })
    };
    let (old, new) = (g(0.5, 0.5, 0.3), g(0.8, 0.3, 0.4));
    let mut law = Law::new(old, ts, 16, None).unwrap();
    drive(&mut law, &e[..120]);
    let mut predicted = law.clone();
    law.set_gains(new).unwrap();
    let (before, after) = (predicted.step(e[120]), law.step(e[120]));
    assert!((after - before).abs() < 1e-12);
    let mut fresh = Law::new(new, ts, 16, None).unwrap();
    let f = drive(&mut fresh, &e[..=120]);
    let offset = after - f[120];
    for &x in &e[121..] {
        assert!((law.step(x) - fresh.step(x) - offset).abs() < 1e-12);
    }
}

#[test]
fn bumpless_through_saturation() {
    let g = common::tuned(Criterion::High);
    let mut law = Law::new(Gains::Piidd(g), 0.006, 6, Some(0.3)).unwrap();
    let e = errors(200);
    drive(&mut law, &e[..100]);
    let big: Vec<f64> = e.iter().map(|x| 5.0 * x).collect();
    drive(&mut law, &big[100..150]);
    let mut predicted = law.clone();
    law.set_gains(Gains::Piidd(g.scaled(0.5))).unwrap();
    let (a, b) = (law.step(big[150]), predicted.step(big[150]));
    assert!((a - b).abs() < 1e-12, "{a} {b}");
    assert_eq!(law.saturated(), predicted.saturated());
}

#[test]
fn refusals() {
    let pid = common::pid();
    assert!(matches!(
        Law::new(pid, 0.0, 6, None),
        Err(LawError::Period(_))
    ));
    assert!(matches!(
        Law::new(pid, 0.006, 0, None),
        Err(LawError::Gl(_))
    ));
    assert!(Law::new(pid, 0.006, 65537, None).is_err());
    assert!(Law::new(pid, 0.006, 65536, None).is_ok());
    assert!(matches!(
        Law::new(pid, 0.006, 6, Some(-1.0)),
        Err(LawError::TorqueLimit(_))
    ));
    let nan = Gains::Pid(PidGains {
        kp: f64::NAN,
        ki: 0.0,
        kd: 0.0,
    });
    assert!(matches!(
        Law::new(nan, 0.006, 6, None),
        Err(LawError::Gain { name: "kp", .. })
    ));
    let mut law = Law::new(pid, 0.006, 6, None).unwrap();
    let err = law
        .set_gains(Gains::Piidd(PiiddGains {
            kp: 1.0,
            ki: 0.0,
            khi: 0.0,
            kd: 0.0,
            khd: 0.0,
        }))
        .unwrap_err();
    assert_eq!(
        err,
        LawError::KindChange {
            from: "pid",
            to: "piidd"
        }
    );
    assert_eq!(law.gains(), pid);
}

#[test]
fn reset_forgets_everything() {
    let g = Gains::Piidd(common::tuned(Criterion::High));
    let mut a = Law::new(g, 0.006, 6, None).unwrap();
    let e = errors(50);
    drive(&mut a, &e);
    a.reset();
    let mut b = Law::new(g, 0.006, 6, None).unwrap();
    for &x in &e {
        assert_eq!(a.step(x).to_bits(), b.step(x).to_bits());
    }
}

/// The drive's internal limit (statusword bit 11) holds the integrators as the law's own limit
/// does: for the k cycles it is reported, Q and the half-integral stay where they were while
/// the derivative terms advance — checked against the discretisation written out with the
/// integrated samples frozen — and integration resumes when it clears.
#[test]
fn drive_internal_limit_holds_the_integrators() {
    let ts = 0.006;
    let g = common::tuned(Criterion::High);
    let mut law = Law::new(Gains::Piidd(g), ts, 6, None).unwrap();
    // A positive error that grows: the torque is positive and integrating pushes it further.
    let e: Vec<f64> = (0..60).map(|k| 0.1 + 0.002 * k as f64).collect();
    let limited = |k: usize| (20..35).contains(&k);
    // The integral's samples: e_j for the cycles that integrated, none for the held ones.
    let mut taken: Vec<f64> = Vec::new();
    let mut sum = 0.0;
    for k in 0..e.len() {
        let prev = if k == 0 { 0.0 } else { e[k - 1] };
        let (q, fi) = if limited(k) {
            (sum, taken.clone())
        } else {
            let mut t = taken.clone();
            t.push(e[k]);
            (sum + e[k], t)
        };
        let half_int = gl(-0.5, ts, 6, &fi, fi.len() - 1);
        let want = g.kp * e[k]
            + g.ki * ts * q
            + g.kd * (e[k] - prev) / ts
            + g.khi * half_int
            + g.khd * gl(0.5, ts, 6, &e, k);
        let got = law.step_limited(e[k], limited(k));
        assert!((got - want).abs() < 1e-11, "k={k}: {got} vs {want}");
        assert!(!law.saturated(), "the law's own limit is not set");
        if !limited(k) {
            taken.push(e[k]);
            sum += e[k];
        }
    }
    // While held the torque moved only by the P, D and D^½ terms: over the held stretch the
    // integral part of the torque is constant, where without the bit it would have grown.
    let mut free = Law::new(Gains::Piidd(g), ts, 6, None).unwrap();
    let mut held = Law::new(Gains::Piidd(g), ts, 6, None).unwrap();
    let (mut a, mut b) = (0.0, 0.0);
    for (k, &ek) in e.iter().enumerate().take(35) {
        a = free.step(ek);
        b = held.step_limited(ek, limited(k));
    }
    assert!(a > b + 1e-4, "integrating freely {a} must exceed held {b}");
}

/// Bit 11 does not hold an integration that pulls the torque back (Δ·u < 0).
#[test]
fn drive_internal_limit_lets_integration_pull_back() {
    let ts = 0.006;
    let g = PidGains {
        kp: 1.0,
        ki: 10.0,
        kd: 0.0,
    };
    let mut law = Law::new(Gains::Pid(g), ts, 6, None).unwrap();
    for _ in 0..50 {
        law.step_limited(1.0, false);
    }
    // Q = 50 · 10 · 0.006 · 1 = 3; now e = −0.5: u = −0.5 + 3 − 0.03 > 0 and Δ < 0.
    let got = law.step_limited(-0.5, true);
    let want = 1.0 * -0.5 + 10.0 * ts * (50.0 - 0.5);
    assert!((got - want).abs() < 1e-12, "{got} vs {want}");
}
