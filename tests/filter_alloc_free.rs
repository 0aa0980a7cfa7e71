//! A law with two notches and a low-pass (`[controller.filter]`) steps, changes its gains, its
//! filter (built in place: to one notch, to none, back to all three sections) and resets without
//! allocating: a counting global allocator watches it at 6 and 4096 taps,
//! saturation included.

#[path = "support/counting_alloc.rs"]
mod counting_alloc;

use fracaxis::control::filter::{FilterSpec, Notch, Width};
use fracaxis::control::{Gains, Law, PiiddGains};

#[test]
fn a_filtered_law_never_allocates() {
    // The counter counts on this thread (else every 0 below would pass whatever the law did).
    let ((), boxed) = counting_alloc::count(|| drop(std::hint::black_box(Box::new(7u64))));
    assert_eq!(boxed, 2);
    let spec = FilterSpec::new(
        &[
            Notch {
                frequency: 40.0,
                depth_db: -20.0,
                width: Width::Hz(10.0),
            },
            Notch {
                frequency: 60.0,
                depth_db: -12.0,
                width: Width::Q(3.0),
            },
        ],
        Some(70.0),
    )
    .unwrap();
    let one = FilterSpec::new(&spec.notches().copied().take(1).collect::<Vec<_>>(), None).unwrap();
    let too_high = FilterSpec::new(&[], Some(90.0)).unwrap();
    let g = PiiddGains {
        kp: 0.33,
        ki: 0.005,
        khi: 0.093,
        kd: 0.035,
        khd: 0.25,
    };
    for memory in [6, 4096] {
        let mut law = Law::new(Gains::Piidd(g), 0.006, memory, Some(0.4))
            .unwrap()
            .with_filter(&spec)
            .unwrap();
        let mut sink = 0.0;
        let ((), events) = counting_alloc::count(|| {
            for k in 0..20_000 {
                let e = if k < 5_000 {
                    2.0
                } else {
                    (k as f64 * 0.01).sin()
                };
                sink += law.step(e);
                if k == 10_000 {
                    law.set_gains(Gains::Piidd(g.scaled(0.46))).unwrap();
                }
                if k == 11_000 {
                    law.set_filter(&one).unwrap();
                }
                if k == 12_000 {
                    law.retune(Gains::Piidd(g), &FilterSpec::NONE).unwrap();
                }
                if k == 13_000 {
                    law.set_filter(&spec).unwrap();
                    // Refused (beyond Nyquist), nothing changed, nothing allocated.
                    assert!(law.set_filter(&too_high).is_err());
                }
                if k == 15_000 {
                    law.reset();
                }
            }
        });
        std::hint::black_box(sink);
        assert_eq!(events, 0, "memory {memory}: {events} allocation events");
        assert!(sink.is_finite());
    }
}
