//! The sampled loop's analysis (`control::sampled`) against independent figures: roots found
//! directly, direct simulations of the loop's impulse response with the project's own `Law` and
//! plant, and the figures measured for the paper's C_H by an independent z-domain computation.

use fracaxis::config::Config;
use fracaxis::control::stability::polynomial_roots;
use fracaxis::control::{Gains, Law, PiLambdaDMuGains, PidGains, PiiddGains, SampledLoop};
use fracaxis::plant::{Plant, PlantState};

const PAPER: Plant = Plant {
    inertia: 1.04e-3,
    damping: 1.45e-3,
};

fn config(name: &str) -> Config {
    Config::load(
        &std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
            .join("config")
            .join(name),
    )
    .unwrap()
}

/// The paper's C_H at 6 ms: an independent z-domain computation (filed with the issue) gave
/// M_s = 1.49 with the torque applied on receipt and 2.67 at the next SYNC; its continuous ideal
/// has M_s ≈ 1.27. The PID (K_p = 25, K_i = 0.5, K_d = 3.5), stable in the continuous
/// ideal, is unstable as sampled at 6 ms.
#[test]
fn paper_c_h_sensitivity_with_both_torque_timings() {
    let c = config("piidd-h.toml");
    let at = |delay| {
        SampledLoop::new(&c.controller.gains, &PAPER, 0.006, 6, delay)
            .unwrap()
            .report()
    };
    let (now, next) = (at(0), at(1));
    assert!(now.stable && next.stable);
    assert!((now.ms - 1.49).abs() < 0.01, "{now:?}");
    assert!((next.ms - 2.67).abs() < 0.01, "{next:?}");
    // One more period of delay costs ω_c·T_s of phase at the same crossover: 60.8 rad/s · 6 ms.
    let (pm0, pm1) = (
        now.phase_margin_deg.unwrap(),
        next.phase_margin_deg.unwrap(),
    );
    let wc = now.crossover.unwrap();
    assert!((next.crossover.unwrap() - wc).abs() < 1e-6 * wc);
    assert!(
        ((pm0 - pm1) - (wc * 0.006).to_degrees()).abs() < 1e-6,
        "{pm0} {pm1}"
    );
    assert!((now.delay_periods.unwrap() - next.delay_periods.unwrap() - 1.0).abs() < 1e-9);

    let hot = Gains::Pid(PidGains {
        kp: 25.0,
        ki: 0.5,
        kd: 3.5,
    });
    assert!(fracaxis::control::matignon(&hot, &PAPER).unwrap().stable);
    let r = SampledLoop::new(&hot, &PAPER, 0.006, 6, 0)
        .unwrap()
        .report();
    assert!(!r.stable && r.spectral_radius.unwrap() > 1.0, "{r:?}");
}

/// For short memories the poles can be computed directly: the spectral radius by the argument
/// principle agrees with the largest root modulus of P(z) found by Aberth's iteration.
#[test]
fn spectral_radius_agrees_with_directly_computed_roots() {
    let mut rng = Rng(0x2545_f491_4f6c_dd1d);
    for i in 0..120 {
        let mut c = random_case(&mut rng);
        c.memory = c.memory.min(12);
        let l = SampledLoop::new(&c.gains, &c.plant, c.period, c.memory, c.delay).unwrap();
        // P(z) = Σ q_{n−i} z^i: the reversed Q(x).
        let p: Vec<f64> = l.characteristic().iter().rev().copied().collect();
        let roots = polynomial_roots(&p)
            .unwrap_or_else(|e| panic!("case {i}: {e}: {p:?} {:?} {:?}", c.gains, c.plant));
        assert_eq!(roots.len(), l.poles());
        let direct = roots.iter().map(|z| z.norm()).fold(0.0, f64::max);
        let counted = l.spectral_radius();
        assert!(
            (direct - counted).abs() < 1e-6 * direct,
            "case {i}: {:?} memory {}: roots give {direct}, counting gives {counted}",
            c.gains,
            c.memory
        );
        let (outside, _) = l.unstable_poles();
        assert_eq!(
            outside,
            roots.iter().filter(|z| z.norm() >= 1.0).count(),
            "case {i}"
        );
    }
}

/// A small deterministic generator (xorshift64*), so every run tests the same loops.
struct Rng(u64);

impl Rng {
    fn next(&mut self) -> f64 {
        self.0 ^= self.0 >> 12;
        self.0 ^= self.0 << 25;
        self.0 ^= self.0 >> 27;
        (self.0.wrapping_mul(0x2545_f491_4f6c_dd1d) >> 11) as f64 / (1u64 << 53) as f64
    }
    fn uniform(&mut self, lo: f64, hi: f64) -> f64 {
        lo + (hi - lo) * self.next()
    }
    fn log_uniform(&mut self, lo: f64, hi: f64) -> f64 {
        (self.uniform(lo.ln(), hi.ln())).exp()
    }
}

/// One random loop: law, plant, period, memory, delay.
struct Case {
    gains: Gains,
    plant: Plant,
    period: f64,
    memory: usize,
    delay: usize,
}

fn random_case(rng: &mut Rng) -> Case {
    let plant = Plant {
        inertia: rng.log_uniform(1e-4, 1e-1),
        damping: if rng.next() < 0.2 {
            0.0
        } else {
            rng.log_uniform(1e-4, 1e-1)
        },
    };
    let period = rng.log_uniform(5e-4, 2e-2);
    let memory = rng.log_uniform(1.0, 4096.5).floor() as usize;
    let delay = usize::from(rng.next() < 0.5);
    // A design bandwidth that straddles what the period allows (ω_b T_s from 0.03 to 3).
    let wb = rng.log_uniform(0.03, 3.0) / period;
    let j = plant.inertia;
    let kp = j * wb * wb * rng.uniform(0.3, 1.5);
    let kd = j * wb * rng.uniform(0.3, 2.0);
    let ki = kp * wb * rng.uniform(0.02, 0.3);
    let kind = rng.next();
    let gains = if kind < 0.3 {
        Gains::Pid(PidGains { kp, ki, kd })
    } else if kind < 0.7 {
        Gains::Piidd(PiiddGains {
            kp,
            ki,
            khi: kp * wb.sqrt() * rng.uniform(0.0, 0.5),
            kd,
            khd: j * wb.powf(1.5) * rng.uniform(0.0, 1.0),
        })
    } else {
        let lambda = rng.uniform(0.3, 1.4);
        let mu = rng.uniform(0.3, 1.4);
        Gains::PiLambdaDMu(PiLambdaDMuGains {
            kp,
            kfi: kp * wb.powf(lambda) * rng.uniform(0.02, 0.3),
            kfd: j * wb.powf(2.0 - mu) * rng.uniform(0.3, 2.0),
            lambda,
            mu,
        })
    };
    Case {
        gains,
        plant,
        period,
        memory,
        delay,
    }
}

/// The growth rate per period of the loop's response to an initial position offset, simulated
/// with `Law` and the ZOH plant exactly as `sim` runs them (no torque limit): the ratio of the
/// response's envelope over the last two quarters of the run.
fn simulated_rate(c: &Case, steps: usize) -> (f64, usize) {
    let mut law = Law::new(c.gains, c.period, c.memory, None).unwrap();
    let zoh = c.plant.zoh(c.period);
    let mut s = PlantState {
        position: 1.0,
        speed: 0.0,
    };
    let mut pending = 0.0;
    let mut env = Vec::with_capacity(steps);
    for _ in 0..steps {
        let m = law.step(-s.position);
        let applied = if c.delay == 1 {
            std::mem::replace(&mut pending, m)
        } else {
            m
        };
        s = zoh.apply(s, applied);
        let v = s.position.abs() + c.period * s.speed.abs();
        env.push(v);
        // Stop before the response overflows or sinks into rounding noise.
        if !(1e-120..1e120).contains(&v) {
            break;
        }
    }
    let n = env.len();
    let w = n / 4;
    let peak = |r: std::ops::Range<usize>| env[r].iter().cloned().fold(0.0, f64::max);
    let (a, b) = (peak(n - 2 * w..n - w), peak(n - w..n));
    ((b / a).powf(1.0 / w as f64), w)
}

/// ≥ 200 random loops (three laws, plants, periods 0.5–20 ms, memories 1–4096, both delays):
/// the argument principle's verdict and spectral radius agree with the growth of a direct
/// simulation wherever the simulation can tell (|ρ − 1| beyond what its length resolves).
#[test]
fn pole_verdict_agrees_with_the_simulated_impulse_response() {
    let mut rng = Rng(0x9e37_79b9_7f4a_7c15);
    let (mut decided, mut stable, mut unstable, mut long) = (0, 0, 0, 0);
    for i in 0..240 {
        let c = random_case(&mut rng);
        let l = SampledLoop::new(&c.gains, &c.plant, c.period, c.memory, c.delay).unwrap();
        let r = l.report();
        // Reported up to SPECTRAL_RADIUS_MAX_TAPS (every memory drawn here), else bisected.
        let rho = r.spectral_radius.unwrap_or_else(|| l.spectral_radius());
        let steps = if c.memory > 1024 { 6000 } else { 20_000 };
        let (rate, window) = simulated_rate(&c, steps);
        // Resolution of the envelope estimate over a window of the run (a factor e^{±3} of
        // beat between modes of nearly equal modulus).
        let resolution = 3.0 / window as f64;
        if (rho - 1.0).abs() > 2.0 * resolution {
            decided += 1;
            assert_eq!(
                rate < 1.0,
                r.stable,
                "case {i}: {:?} T_s {} memory {} delay {}: ρ = {} but simulated rate {rate}",
                c.gains,
                c.period,
                c.memory,
                c.delay,
                rho
            );
            if r.stable {
                stable += 1;
            } else {
                unstable += 1;
            }
            if c.memory > 1024 {
                long += 1;
            }
        }
        // The rate itself, where the dominant mode is well resolved; a run too short for the
        // dominant mode to outgrow the others is run again 8 times longer.
        let mut rate_window = (rate, window);
        for attempt in 0..2 {
            let (rate, window) = rate_window;
            let tol = 3.0 / window as f64 * rho;
            let close = (rate - rho).abs() < tol || (r.stable && rate < 1.0 && rho > 1.0 - tol);
            if close {
                break;
            }
            assert!(
                attempt == 0,
                "case {i}: {:?} {:?} T_s {} memory {} delay {}: ρ = {} against simulated rate {rate}",
                c.gains,
                c.plant,
                c.period,
                c.memory,
                c.delay,
                rho
            );
            rate_window = simulated_rate(&c, 8 * steps);
        }
    }
    eprintln!("decided {decided}: {stable} stable, {unstable} unstable, {long} with > 1024 taps");
    assert!(decided >= 200, "only {decided} loops decided");
    assert!(
        stable >= 40 && unstable >= 40,
        "{stable} stable, {unstable} unstable"
    );
    assert!(long >= 10, "{long} long memories");
}
