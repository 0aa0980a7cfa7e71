//! `Law::step` never allocates: a counting global allocator watches many steps of all three laws
//! at 6 and 4096 taps, a bumpless gain change and saturation included.

#[path = "support/counting_alloc.rs"]
mod counting_alloc;

use fracaxis::control::{Gains, Law, PiLambdaDMuGains, PidGains, PiiddGains};

fn laws() -> Vec<(Gains, Gains)> {
    let piidd = PiiddGains {
        kp: 0.33,
        ki: 0.005,
        khi: 0.093,
        kd: 0.035,
        khd: 0.25,
    };
    let fo = PiLambdaDMuGains {
        kp: 0.3,
        kfi: 0.05,
        kfd: 0.1,
        lambda: 0.7,
        mu: 0.4,
    };
    vec![
        (
            Gains::Pid(PidGains {
                kp: 0.25,
                ki: 0.005,
                kd: 0.035,
            }),
            Gains::Pid(PidGains {
                kp: 0.2,
                ki: 0.01,
                kd: 0.03,
            }),
        ),
        (Gains::Piidd(piidd), Gains::Piidd(piidd.scaled(0.46))),
        (
            Gains::PiLambdaDMu(fo),
            Gains::PiLambdaDMu(PiLambdaDMuGains {
                lambda: 0.9,
                mu: 0.6,
                ..fo
            }),
        ),
    ]
}

// One test function so no other test thread allocates while counting.
#[test]
fn step_never_allocates() {
    // The counter counts on this thread (else every 0 below would pass whatever the law did):
    // one box is two events, its allocation and its free.
    let ((), boxed) = counting_alloc::count(|| drop(std::hint::black_box(Box::new(7u64))));
    assert_eq!(boxed, 2);
    for memory in [6, 4096] {
        for (g, g2) in laws() {
            let mut law = Law::new(g, 0.006, memory, Some(0.4)).unwrap();
            let mut sink = 0.0;
            counting_alloc::start();
            for k in 0..20_000 {
                sink += law.step((k as f64 * 0.01).sin() * 3.0);
            }
            let during = counting_alloc::stop();
            assert_eq!(during, 0, "{} memory {memory}", g.law_name());
            // set_gains cannot allocate either (tests/set_gains_alloc_free.rs counts it); here the
            // switch step and the steps after it are counted.
            law.set_gains(g2).unwrap();
            counting_alloc::start();
            for k in 0..5_000 {
                sink += law.step((k as f64 * 0.013).cos());
            }
            law.reset();
            for k in 0..100 {
                sink += law.step(k as f64 * 1e-3);
            }
            let during = counting_alloc::stop();
            assert_eq!(
                during,
                0,
                "{} memory {memory} after set_gains",
                g.law_name()
            );
            assert!(sink.is_finite());
        }
    }
}
