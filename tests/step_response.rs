//! The continuous-time step response (`control::step_response`, fixed Talbot) against independent
//! figures: closed forms of rational loops (PD, PID, a pure second order), and a converged
//! fine-step, full-memory Grünwald–Letnikov simulation of the paper's three loops.

use std::path::PathBuf;

use fracaxis::config::Config;
use fracaxis::control::law::Law;
use fracaxis::control::{Gains, PidGains, StepResponse};
use fracaxis::plant::{Plant, PlantState};
use num_complex::Complex64;

const PAPER: Plant = Plant {
    inertia: 1.04e-3,
    damping: 1.45e-3,
};

fn preset(name: &str) -> Config {
    let path = PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("config")
        .join(name);
    Config::load(&path).expect("the paper's preset loads")
}

fn pid(kp: f64, ki: f64, kd: f64) -> Gains {
    Gains::Pid(PidGains { kp, ki, kd })
}

/// Times from 1 ms to `horizon`, `n` of them.
fn times(horizon: f64, n: usize) -> impl Iterator<Item = f64> {
    (1..=n).map(move |i| 1e-3 + (horizon - 1e-3) * i as f64 / n as f64)
}

/// PD, `T = (kd s + kp)/(J s² + (B + kd) s + kp)`, by the second-order formulas.
fn pd_closed_form(kp: f64, kd: f64, p: Plant, t: f64) -> f64 {
    let wn2 = kp / p.inertia;
    let sigma = 0.5 * (p.damping + kd) / p.inertia; // ζ ω_n
    let disc = sigma * sigma - wn2;
    if disc < 0.0 {
        // ω_n²/(s² + 2ζω_n s + ω_n²)·1/s plus (kd/J)·1/(s² + 2ζω_n s + ω_n²).
        let wd = (-disc).sqrt();
        let decay = (-sigma * t).exp();
        1.0 - decay * ((wd * t).cos() + sigma / wd * (wd * t).sin())
            + kd / p.inertia * decay * (wd * t).sin() / wd
    } else {
        let (p1, p2) = (-sigma + disc.sqrt(), -sigma - disc.sqrt());
        let res = |a: f64, b: f64| (kd * a + kp) / (p.inertia * a * (a - b));
        1.0 + res(p1, p2) * (p1 * t).exp() + res(p2, p1) * (p2 * t).exp()
    }
}

/// PID, `T = (kd s² + kp s + ki)/(J s³ + (B + kd) s² + kp s + ki)`, by partial fractions: the
/// cubic's real root by bisection, the other two from the deflated quadratic.
fn pid_closed_form(kp: f64, ki: f64, kd: f64, p: Plant, t: f64) -> f64 {
    let (a3, a2, a1, a0) = (p.inertia, p.damping + kd, kp, ki);
    let d = |s: f64| ((a3 * s + a2) * s + a1) * s + a0;
    // All coefficients positive: the real root is negative; d(0) = ki > 0, d(−big) < 0.
    let (mut lo, mut hi) = (-1e6, 0.0);
    for _ in 0..200 {
        let m = 0.5 * (lo + hi);
        if d(m) > 0.0 {
            hi = m;
        } else {
            lo = m;
        }
    }
    let r = 0.5 * (lo + hi);
    // d(s) = (s − r)(a3 s² + b1 s + b0)
    let b1 = a2 + a3 * r;
    let b0 = a1 + b1 * r;
    let q = Complex64::new(b1 * b1 - 4.0 * a3 * b0, 0.0).sqrt();
    let roots = [
        Complex64::new(r, 0.0),
        (-b1 + q) / (2.0 * a3),
        (-b1 - q) / (2.0 * a3),
    ];
    let mut y = Complex64::new(1.0, 0.0);
    for &s in &roots {
        let dc = ((a3 * s + a2) * s + a1) * s + a0;
        assert!(dc.norm() < 1e-9, "root {s} leaves {dc}");
        let n = (kd * s + kp) * s + ki;
        let dd = (3.0 * a3 * s + 2.0 * a2) * s + a1;
        y += n / (s * dd) * (s * t).exp();
    }
    y.re
}

#[test]
fn talbot_matches_the_pd_closed_forms_to_1e_6() {
    // The paper's PD part (over-damped, a zero) and a light-derivative PD (under-damped).
    for (kp, kd) in [(0.25, 0.035), (0.25, 0.005)] {
        let resp = StepResponse::new(&pid(kp, 0.0, kd), &PAPER).unwrap();
        assert!((resp.final_value() - 1.0).abs() < 1e-9);
        let mut worst: f64 = 0.0;
        for t in times(2.0, 400) {
            worst = worst.max((resp.at(t) - pd_closed_form(kp, kd, PAPER, t)).abs());
        }
        eprintln!("PD kp={kp} kd={kd}: max |Talbot − closed form| = {worst:.2e}");
        assert!(worst < 1e-6, "PD kp={kp} kd={kd}: {worst:e}");
    }
}

#[test]
fn talbot_matches_the_paper_pid_closed_form_to_1e_6() {
    let c = preset("pid.toml");
    let Gains::Pid(g) = c.controller.gains else {
        panic!("pid.toml is a PID")
    };
    let resp = StepResponse::new(&c.controller.gains, &c.plant.unwrap()).unwrap();
    let mut worst: f64 = 0.0;
    // Out to 20 s: the slow pole of the integral (≈ −0.02 rad/s) is still in play.
    for t in times(0.5, 300).chain(times(20.0, 200)) {
        let want = pid_closed_form(g.kp, g.ki, g.kd, c.plant.unwrap(), t);
        worst = worst.max((resp.at(t) - want).abs());
    }
    eprintln!("paper PID: max |Talbot − closed form| = {worst:.2e}");
    assert!(worst < 1e-6, "{worst:e}");
}

#[test]
fn the_figures_of_a_pure_second_order_loop() {
    // C = kp: T = ω_n²/(s² + 2ζω_n s + ω_n²) with ω_n² = kp/J, 2ζω_n = B/J.
    let p = Plant {
        inertia: 1e-3,
        damping: 0.01,
    };
    let kp = 0.25;
    let resp = StepResponse::new(&pid(kp, 0.0, 0.0), &p).unwrap();
    let horizon = resp.auto_horizon().unwrap();
    let f = resp.figures(horizon).unwrap();
    let wn = (kp / p.inertia).sqrt();
    let zeta = p.damping / p.inertia / (2.0 * wn);
    let wd = wn * (1.0 - zeta * zeta).sqrt();
    let y = |t: f64| pd_closed_form(kp, 0.0, p, t);
    let overshoot = 100.0 * (-zeta * std::f64::consts::PI / (1.0 - zeta * zeta).sqrt()).exp();
    assert!(
        (f.overshoot_pct - overshoot).abs() < 1e-6,
        "{f:?} vs {overshoot}"
    );
    assert!((f.peak_s.unwrap() - std::f64::consts::PI / wd).abs() < 1e-5);
    // Rise and settling from the closed form on a 1 µs grid.
    let grid: Vec<(f64, f64)> = (0..=(horizon * 1e6) as usize)
        .map(|i| (i as f64 * 1e-6, y(i as f64 * 1e-6)))
        .collect();
    let first = |lvl: f64| grid.iter().find(|q| q.1 >= lvl).unwrap().0;
    let rise = first(0.9) - first(0.1);
    let settle = grid
        .iter()
        .rev()
        .find(|q| (q.1 - 1.0).abs() > 0.02)
        .unwrap()
        .0;
    assert!((f.rise_s.unwrap() - rise).abs() < 2e-6, "{f:?} vs {rise}");
    assert!(
        (f.settling_s.unwrap() - settle).abs() < 2e-6,
        "{f:?} vs {settle}"
    );
    assert!(settle < 0.5 * horizon);
}

/// The loop sampled every `h` with the law's Grünwald–Letnikov terms over the *whole* past
/// (memory = horizon/h + 1 taps), the torque held over each step on the plant's exact ZOH.
fn gl_step(g: &Gains, p: &Plant, h: f64, horizon: f64) -> Vec<f64> {
    let n = (horizon / h).round() as usize;
    let mut law = Law::new(*g, h, n + 1, None).expect("the law builds");
    let zoh = p.zoh(h);
    let mut state = PlantState::default();
    let mut y = Vec::with_capacity(n + 1);
    y.push(0.0);
    for _ in 0..n {
        let m = law.step(1.0 - state.position);
        state = zoh.apply(state, m);
        y.push(state.position);
    }
    y
}

#[test]
fn talbot_agrees_with_a_converged_full_memory_gl_simulation_on_the_paper_loops() {
    let horizon = 0.5;
    let (h, tol, t0) = (1e-4, 0.01, 0.01);
    for name in ["pid.toml", "piidd-h.toml", "piidd-l.toml"] {
        let c = preset(name);
        let g = &c.controller.gains;
        let resp = StepResponse::new(g, &c.plant.unwrap()).unwrap();
        let coarse = gl_step(g, &c.plant.unwrap(), h, horizon);
        let fine = gl_step(g, &c.plant.unwrap(), h / 2.0, horizon);
        let (mut vs_talbot, mut halving, mut richardson): (f64, f64, f64) = (0.0, 0.0, 0.0);
        for (k, &yc) in coarse.iter().enumerate() {
            let t = k as f64 * h;
            if t < t0 {
                continue;
            }
            let (yf, yt) = (fine[2 * k], resp.at(t));
            halving = halving.max((yc - yf).abs());
            vs_talbot = vs_talbot.max((yf - yt).abs());
            // The scheme is first order in h: its extrapolation 2·GL(h/2) − GL(h) is closer still.
            richardson = richardson.max((2.0 * yf - yc - yt).abs());
        }
        eprintln!(
            "{name}: max |GL(h/2) − Talbot| = {vs_talbot:.2e}, max |GL(h) − GL(h/2)| = {halving:.2e}, \
             Richardson {richardson:.2e} (h = {h:e} s, t ≥ {t0} s)"
        );
        assert!(richardson < 1e-4, "{name}: not first order, {richardson:e}");
        assert!(halving < tol, "{name}: not converged, {halving:e}");
        assert!(vs_talbot < tol, "{name}: {vs_talbot:e}");

        // The figures, read off the GL trace (linear interpolation) against Talbot's.
        let f = resp.figures(horizon).unwrap();
        let hf = h / 2.0;
        let cross = |lvl: f64, from_end: bool| -> f64 {
            let idx: Vec<usize> = (1..fine.len()).collect();
            let hit = |&k: &usize| (fine[k - 1] - lvl) * (fine[k] - lvl) <= 0.0;
            let k = if from_end {
                *idx.iter().rev().find(|k| hit(k)).unwrap()
            } else {
                *idx.iter().find(|k| hit(k)).unwrap()
            };
            hf * ((k - 1) as f64 + (lvl - fine[k - 1]) / (fine[k] - fine[k - 1]))
        };
        let peak = fine.iter().copied().fold(f64::MIN, f64::max);
        let gl_overshoot = 100.0 * (peak - 1.0);
        let gl_rise = cross(0.9, false) - cross(0.1, false);
        let band = if fine
            .iter()
            .rposition(|y| (y - 1.0).abs() > 0.02)
            .map(|k| fine[k] > 1.0)
            == Some(true)
        {
            1.02
        } else {
            0.98
        };
        let gl_settle = cross(band, true);
        eprintln!(
            "{name}: overshoot {:.3} / {gl_overshoot:.3} %, rise {:.2} / {:.2} ms, settling {:.2} / {:.2} ms (Talbot / GL)",
            f.overshoot_pct,
            1e3 * f.rise_s.unwrap(),
            1e3 * gl_rise,
            1e3 * f.settling_s.unwrap(),
            1e3 * gl_settle
        );
        assert!((f.overshoot_pct - gl_overshoot).abs() < 0.1, "{name}");
        assert!((f.rise_s.unwrap() - gl_rise).abs() < 0.5e-3, "{name}");
        assert!((f.settling_s.unwrap() - gl_settle).abs() < 2e-3, "{name}");
    }
}

#[test]
fn pi_lambda_d_mu_of_integer_orders_is_the_pid_closed_form() {
    use fracaxis::control::PiLambdaDMuGains;
    // A lightly damped PID (complex poles near the imaginary axis): the poles found through the
    // commensurate-order polynomial (q = 1 here) must carry the response far out.
    let (kp, ki, kd) = (0.25, 0.05, 0.004);
    let g = Gains::PiLambdaDMu(PiLambdaDMuGains {
        kp,
        kfi: ki,
        kfd: kd,
        lambda: 1.0,
        mu: 1.0,
    });
    let resp = StepResponse::new(&g, &PAPER).unwrap();
    assert!(!resp.complex_poles().is_empty());
    let mut worst: f64 = 0.0;
    for t in times(3.0, 300) {
        worst = worst.max((resp.at(t) - pid_closed_form(kp, ki, kd, PAPER, t)).abs());
    }
    eprintln!("PI^1D^1, lightly damped: max |Talbot − closed form| = {worst:.2e}");
    assert!(worst < 1e-6, "{worst:e}");
}

#[test]
fn a_lightly_damped_half_order_loop_agrees_with_the_gl_simulation() {
    use fracaxis::control::PiiddGains;
    // Small derivative gains: complex principal-sheet poles that the response takes out by their
    // residues (the path the paper's loops use too, but here they dominate the response).
    let g = Gains::Piidd(PiiddGains {
        kp: 0.25,
        ki: 0.005,
        khi: 0.02,
        kd: 0.002,
        khd: 0.005,
    });
    let resp = StepResponse::new(&g, &PAPER).unwrap();
    assert!(!resp.complex_poles().is_empty());
    let (h, horizon) = (1e-4, 0.5);
    let coarse = gl_step(&g, &PAPER, h, horizon);
    let fine = gl_step(&g, &PAPER, h / 2.0, horizon);
    let (mut vs_talbot, mut halving, mut richardson): (f64, f64, f64) = (0.0, 0.0, 0.0);
    for (k, &yc) in coarse.iter().enumerate().skip(100) {
        let t = k as f64 * h;
        let (yf, yt) = (fine[2 * k], resp.at(t));
        halving = halving.max((yc - yf).abs());
        vs_talbot = vs_talbot.max((yf - yt).abs());
        richardson = richardson.max((2.0 * yf - yc - yt).abs());
    }
    eprintln!(
        "light piidd: |GL(h/2) − Talbot| = {vs_talbot:.2e}, |GL(h) − GL(h/2)| = {halving:.2e}, \
         Richardson {richardson:.2e}"
    );
    // The GL scheme is first order in h: its error at h/2 is the halving difference (measured
    // 6.8e-4 each; 2e-3 allowed), and the extrapolation 2·GL(h/2) − GL(h) removes it, leaving
    // Talbot's inverse within 1e-4 (was: 0.01 on both, fifteen times what is achieved, and no
    // extrapolation: an error in the complex poles' residues of that size would have passed).
    assert!(richardson < 1e-4, "not first order: {richardson:e}");
    assert!(halving < 2e-3 && vs_talbot < 2e-3);
}
