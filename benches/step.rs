//! Cost of one `Law::step` for the three laws at 6, 64, 4096 and 65536 taps per fractional term.
//! Issue 5 targets ≤ 20 ns at 6 taps and ≤ 1 µs at 4096 taps for PII½DD½.
use std::hint::black_box;

use criterion::{criterion_group, criterion_main, BenchmarkId, Criterion};
use fracaxis::control::{Gains, Law, PiLambdaDMuGains, PidGains, PiiddGains};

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

criterion_group!(benches, step);
criterion_main!(benches);
