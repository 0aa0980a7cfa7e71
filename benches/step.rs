//! Cost of one `Law::step` for the three laws at 6, 64, 4096 and 65536 taps per fractional term.
//! Issue 5 targets ≤ 20 ns at 6 taps and ≤ 1 µs at 4096 taps for PII½DD½.
//!
//! `floor/piidd/6` is not the law: it is the same 6-tap PII½DD½ arithmetic written for that one
//! case (fixed arrays, no options, no gain changes), the least such a step costs on the machine at
//! hand, to read `step/piidd/6` against.
use std::hint::black_box;

use criterion::{criterion_group, criterion_main, BenchmarkId, Criterion};
use fracaxis::control::{gl_weights, Gains, Law, PiLambdaDMuGains, PidGains, PiiddGains};

fn laws() -> [Gains; 3] {
    [
        Gains::Pid(PidGains {
            kp: 0.25,
            ki: 0.005,
            kd: 0.035,
        }),
        Gains::PiLambdaDMu(PiLambdaDMuGains {
            kp: 0.3,
            kfi: 0.05,
            kfd: 0.1,
            lambda: 0.7,
            mu: 0.4,
        }),
        Gains::Piidd(PiiddGains {
            kp: 0.33,
            ki: 0.005,
            khi: 0.093,
            kd: 0.035,
            khd: 0.25,
        }),
    ]
}

fn step(c: &mut Criterion) {
    for gains in laws() {
        let mut group = c.benchmark_group(format!("step/{}", gains.law_name()));
        for memory in [6usize, 64, 4096, 65536] {
            let mut law = Law::new(gains, 0.006, memory, Some(3.4)).expect("valid law");
            // Warm the history so every tap holds a sample.
            for k in 0..memory.min(70_000) {
                law.step((k as f64 * 0.01).sin());
            }
            let mut k = 0u64;
            group.bench_with_input(BenchmarkId::from_parameter(memory), &memory, |b, _| {
                b.iter(|| {
                    k = k.wrapping_add(1);
                    let e = ((k & 1023) as f64) * 1e-3 - 0.5;
                    black_box(law.step(black_box(e)))
                })
            });
        }
        group.finish();
    }
}

/// A 6-tap PII½DD½ with the law's rules (torque limit, conditional integration that freezes the
/// half-integral) and nothing else: doubled rings of 6 samples in fixed arrays, weights padded
/// to 8 lanes as the law pads them.
struct Floor {
    wi: [f64; 8],
    wd: [f64; 8],
    hi: [f64; 14],
    hd: [f64; 14],
    pi: usize,
    pd: usize,
    /// Steps until the half-integral's history agrees with the derivative's again.
    lag: usize,
    g: PiiddGains,
    ts: f64,
    q: f64,
    fi_out: f64,
    e_prev: f64,
    limit: f64,
}

impl Floor {
    fn new(g: PiiddGains, ts: f64, limit: f64) -> Self {
        let rev = |alpha: f64| {
            let w = gl_weights(alpha, 6);
            let mut r = [0.0; 8];
            for j in 0..6 {
                r[7 - j] = w[j] * ts.powf(-alpha);
            }
            r
        };
        Floor {
            wi: rev(-0.5),
            wd: rev(0.5),
            hi: [0.0; 14],
            hd: [0.0; 14],
            pi: 0,
            pd: 0,
            lag: 0,
            g,
            ts,
            q: 0.0,
            fi_out: 0.0,
            e_prev: 0.0,
            limit,
        }
    }

    /// The window of 8 (2 padding + 6 samples) after taking `x` into ring `h` at `p`.
    fn dot8(w: &[f64; 8], h: &[f64; 14], p: usize) -> f64 {
        let v = &h[p..p + 8];
        let mut a = [0.0; 4];
        for c in 0..2 {
            for l in 0..4 {
                a[l] += w[4 * c + l] * v[4 * c + l];
            }
        }
        (a[0] + a[2]) + (a[1] + a[3])
    }

    fn push(h: &mut [f64; 14], p: &mut usize, x: f64) {
        h[2 + *p] = x;
        h[8 + *p] = x;
        *p = if *p == 5 { 0 } else { *p + 1 };
    }

    #[inline]
    fn step(&mut self, e: f64) -> f64 {
        let g = self.g;
        let d1 = (e - self.e_prev) / self.ts;
        Self::push(&mut self.hd, &mut self.pd, e);
        let fd = Self::dot8(&self.wd, &self.hd, self.pd);
        // The half-integral's output if it takes e: from the derivative's window while their
        // histories agree (as the law does), else from its own ring with e put in.
        self.lag = self.lag.saturating_sub(1);
        let fi = if self.lag == 0 {
            Self::dot8(&self.wi, &self.hd, self.pd)
        } else {
            let mut h = self.hi;
            let mut p = self.pi;
            Self::push(&mut h, &mut p, e);
            Self::dot8(&self.wi, &h, p)
        };
        let held = g.kp * e + g.kd * d1 + g.khd * fd + self.q + g.khi * self.fi_out;
        let delta = g.ki * self.ts * e + g.khi * (fi - self.fi_out);
        let tentative = held + delta;
        let hold = tentative.abs() > self.limit && delta * tentative > 0.0;
        let u = if hold { held } else { tentative };
        if hold {
            self.lag = 6;
        } else {
            self.q += g.ki * self.ts * e;
            Self::push(&mut self.hi, &mut self.pi, e);
            self.fi_out = fi;
        }
        self.e_prev = e;
        u.clamp(-self.limit, self.limit)
    }
}

fn floor(c: &mut Criterion) {
    let Gains::Piidd(g) = laws()[2] else {
        unreachable!("laws()[2] is the PII½DD½")
    };
    let mut f = Floor::new(g, 0.006, 3.4);
    // The floor must compute what the law computes (holds included), or it is no floor.
    let mut law = Law::new(Gains::Piidd(g), 0.006, 6, Some(3.4)).expect("valid law");
    for k in 0..5000u64 {
        let e = ((k & 1023) as f64) * 1e-3 - 0.5;
        let (a, b) = (law.step(e), f.step(e));
        assert!(
            (a - b).abs() <= 1e-12 * a.abs().max(1.0),
            "k={k}: law {a}, floor {b}"
        );
    }
    let mut k = 0u64;
    c.bench_function("floor/piidd/6", |b| {
        b.iter(|| {
            k = k.wrapping_add(1);
            let e = ((k & 1023) as f64) * 1e-3 - 0.5;
            black_box(f.step(black_box(e)))
        })
    });
}

criterion_group!(benches, step, floor);
criterion_main!(benches);
