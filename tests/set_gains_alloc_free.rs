//! `Law::set_gains` never allocates or frees, whatever it is asked: a counting global allocator
//! watches every law asked for every other kind (refused, `KindChange`), for new gains of its own
//! kind, for new fractional orders (λ, μ; integer orders too), for invalid gains (refused), two
//! changes before one step, and a reset with a change pending, with steps in between that saturate
//! the torque — at a short, a medium and a split (≥ 1024 taps) memory. A second test checks that
//! an order change at a split memory, whose weights are now rewritten in place, runs the new law.

#[path = "support/counting_alloc.rs"]
mod counting_alloc;

use fracaxis::control::{Gains, Law, LawError, PiLambdaDMuGains, PidGains, PiiddGains};

fn pid(kp: f64) -> Gains {
    Gains::Pid(PidGains {
        kp,
        ki: 0.005,
        kd: 0.035,
    })
}

fn piidd(f: f64) -> Gains {
    Gains::Piidd(PiiddGains {
        kp: 0.33 * f,
        ki: 0.005 * f,
        khi: 0.093 * f,
        kd: 0.035 * f,
        khd: 0.25 * f,
    })
}

fn fo(lambda: f64, mu: f64) -> Gains {
    Gains::PiLambdaDMu(PiLambdaDMuGains {
        kp: 0.3,
        kfi: 0.05,
        kfd: 0.1,
        lambda,
        mu,
    })
}

/// Steps that saturate the limit of 0.4 N·m part of the time (so the anti-windup hold runs, and
/// the fractional integral's history falls behind the derivative's).
fn run(law: &mut Law, n: usize, k0: usize) -> f64 {
    (k0..k0 + n)
        .map(|k| law.step((k as f64 * 0.01).sin() * 3.0))
        .sum()
}

fn kind_change(r: Result<(), LawError>) -> bool {
    matches!(r, Err(LawError::KindChange { .. }))
}

#[test]
fn set_gains_never_allocates_across_every_law_change() {
    // The counter counts on this thread (else every 0 below would pass whatever set_gains did):
    // one box is two events, its allocation and its free.
    let ((), boxed) = counting_alloc::count(|| drop(std::hint::black_box(Box::new(7u64))));
    assert_eq!(boxed, 2);
    for memory in [6, 64, 1029, 4096] {
        let mut laws = [
            Law::new(pid(0.25), 0.006, memory, Some(0.4)).unwrap(),
            Law::new(piidd(1.0), 0.006, memory, Some(0.4)).unwrap(),
            Law::new(fo(0.7, 0.4), 0.006, memory, Some(0.4)).unwrap(),
        ];
        for law in &mut laws {
            // Warm: a full history, the tail of a split memory mid-block.
            run(law, memory + 7, 0);
        }
        let [pid_law, piidd_law, fo_law] = &mut laws;
        let mut sink = 0.0;
        let mut ok = true;
        counting_alloc::start();
        // PID → PII½DD½ → PI^λD^μ → PID: refused kinds, an accepted change between them.
        ok &= kind_change(pid_law.set_gains(piidd(1.0)));
        sink += run(pid_law, 50, 1);
        ok &= kind_change(pid_law.set_gains(fo(0.9, 0.6)));
        ok &= pid_law.set_gains(pid(0.2)).is_ok();
        sink += run(pid_law, 50, 2);
        // PII½DD½ → PI^λD^μ, → PID, → new PII½DD½ gains.
        ok &= kind_change(piidd_law.set_gains(fo(0.5, 0.5)));
        ok &= kind_change(piidd_law.set_gains(pid(0.25)));
        ok &= piidd_law.set_gains(piidd(0.46)).is_ok();
        sink += run(piidd_law, 50, 3);
        // PI^λD^μ: new λ and μ, one at a time, both, integer orders, and back.
        for (lambda, mu) in [(0.9, 0.4), (0.9, 0.6), (0.5, 0.3), (1.0, 1.0), (0.7, 0.4)] {
            ok &= fo_law.set_gains(fo(lambda, mu)).is_ok();
            sink += run(fo_law, 40, 4);
        }
        // Two changes before one step: the last one is installed.
        ok &= fo_law.set_gains(fo(1.3, 0.2)).is_ok();
        ok &= fo_law.set_gains(fo(0.6, 0.8)).is_ok();
        sink += run(fo_law, 40, 5);
        // → PID, → PII½DD½: refused.
        ok &= kind_change(fo_law.set_gains(pid(0.25)));
        ok &= kind_change(fo_law.set_gains(piidd(1.0)));
        // Invalid gains: refused as before.
        ok &= matches!(
            fo_law.set_gains(fo(-0.5, 0.5)),
            Err(LawError::Gain { name: "lambda", .. })
        );
        ok &= matches!(
            piidd_law.set_gains(piidd(f64::NAN)),
            Err(LawError::Gain { .. })
        );
        // A change pending when the law is reset.
        ok &= fo_law.set_gains(fo(0.8, 0.5)).is_ok();
        fo_law.reset();
        sink += run(fo_law, 40, 6);
        let during = counting_alloc::stop();
        assert!(ok, "memory {memory}: a set_gains result changed meaning");
        assert_eq!(during, 0, "memory {memory}: allocation events");
        assert!(sink.is_finite());
        assert_eq!(fo_law.gains(), fo(0.8, 0.5));
        assert_eq!(pid_law.gains(), pid(0.2));
        assert_eq!(piidd_law.gains(), piidd(0.46));
    }
}

/// A change of λ and μ at a split memory: the switch step is what the old law gives, and from then
/// on the law is a freshly built one with the new orders on the same error history plus a
/// constant offset (as `tests/law_discrete.rs` checks at 16 taps).
#[test]
fn order_change_at_a_split_memory_runs_the_new_law() {
    let (ts, m) = (0.006, 1100);
    let e: Vec<f64> = (0..2 * m + 300)
        .map(|k| {
            let t = k as f64 * ts;
            (3.0 * t).sin() + 0.3 * (17.0 * t).cos() - 0.2
        })
        .collect();
    let (old, new) = (fo(0.5, 0.5), fo(0.8, 0.3));
    let k_switch = m + 123;
    let mut law = Law::new(old, ts, m, None).unwrap();
    for &x in &e[..k_switch] {
        law.step(x);
    }
    let mut predicted = law.clone();
    law.set_gains(new).unwrap();
    let (before, after) = (predicted.step(e[k_switch]), law.step(e[k_switch]));
    assert!(
        (after - before).abs() <= 1e-12 * before.abs().max(1.0),
        "{after} vs {before}"
    );
    let mut fresh = Law::new(new, ts, m, None).unwrap();
    let mut f = 0.0;
    for &x in &e[..=k_switch] {
        f = fresh.step(x);
    }
    let offset = after - f;
    for (k, &x) in e.iter().enumerate().skip(k_switch + 1) {
        let (a, b) = (law.step(x), fresh.step(x));
        assert!(
            (a - b - offset).abs() <= 1e-9 * b.abs().max(1.0),
            "k={k}: {a} vs {b} + {offset}"
        );
    }
}
