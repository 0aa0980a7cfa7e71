//! The torque filters of `[controller.filter]` against closed forms: a notch's discrete response
//! at its centre, DC, Nyquist and its half-depth width; the low-pass against `1/(1 + jΩ/ω_c)`
//! through the bilinear map; the running filter's steady sine response against its frequency
//! response (a second method); the law with a filter against the law and the filter stepped
//! apart; the sampled loop's phase margin with a low-pass against the unfiltered loop and the
//! low-pass's closed-form phase lag; the configuration's errors by key.

use std::f64::consts::PI;
use std::path::Path;

use fracaxis::config::Config;
use fracaxis::control::filter::{Filter, FilterSpec, Notch, Width, MAX_NOTCHES};
use fracaxis::control::{Gains, Law, PidGains, SampledLoop};
use fracaxis::plant::Plant;

const TS: f64 = 0.001;

fn notch(f: f64, depth_db: f64, width: Width) -> FilterSpec {
    FilterSpec::new(
        &[Notch {
            frequency: f,
            depth_db,
            width,
        }],
        None,
    )
    .unwrap()
}

fn gain(f: &Filter, hz: f64) -> f64 {
    f.response(2.0 * PI * hz, TS).norm()
}

/// The frequency in (lo, hi) where `|H|² − level` changes sign, by bisection.
fn crossing(f: &Filter, level: f64, mut lo: f64, mut hi: f64) -> f64 {
    let g = |hz: f64| gain(f, hz).powi(2) - level;
    assert!(g(lo) * g(hi) < 0.0, "no crossing in ({lo}, {hi})");
    for _ in 0..200 {
        let mid = 0.5 * (lo + hi);
        if g(lo) * g(mid) <= 0.0 {
            hi = mid;
        } else {
            lo = mid;
        }
    }
    0.5 * (lo + hi)
}

#[test]
fn a_notch_has_its_depth_at_the_centre_unit_gain_at_dc_and_nyquist_and_its_width() {
    for (f0, depth_db, width) in [
        (150.0, -20.0, Width::Hz(30.0)),
        (150.0, -40.0, Width::Q(2.0)),
        (400.0, -6.0, Width::Hz(50.0)),
        (30.0, -12.0, Width::Hz(8.0)),
        (150.0, f64::NEG_INFINITY, Width::Hz(20.0)),
    ] {
        let spec = notch(f0, depth_db, width);
        let f = Filter::new(&spec, TS).unwrap();
        let g_depth = 10f64.powf(depth_db / 20.0);
        let at = f.response(2.0 * PI * f0, TS);
        assert!((at.norm() - g_depth).abs() < 1e-12, "{f0} Hz: {at}");
        assert!(at.im.abs() < 1e-12, "the centre's phase is 0: {at}");
        let dc = f.response(0.0, TS);
        let nyq = f.response(PI / TS, TS);
        assert!((dc - 1.0).norm() < 1e-12, "DC {dc}");
        assert!((nyq - 1.0).norm() < 1e-12, "Nyquist {nyq}");
        // The half-depth points, |H|² = (1 + G²)/2: −3 dB for a full notch.
        let level = (1.0 + g_depth * g_depth) / 2.0;
        let lo = crossing(&f, level, 1e-6, f0);
        let hi = crossing(&f, level, f0, 0.5 / TS - 1e-6);
        let want = match width {
            Width::Hz(w) => w,
            Width::Q(q) => f0 / q,
        };
        assert!(
            ((hi - lo) - want).abs() < 1e-9 * want,
            "{f0} Hz: width {} Hz, want {want} Hz",
            hi - lo
        );
    }
}

#[test]
fn the_lowpass_is_the_first_order_lag_through_the_bilinear_map() {
    for fc in [5.0, 50.0, 200.0, 450.0] {
        let f = Filter::new(&FilterSpec::new(&[], Some(fc)).unwrap(), TS).unwrap();
        let wc = 2.0 * PI * fc;
        let k = wc / (wc * TS / 2.0).tan();
        for hz in [0.1, 1.0, 10.0, fc, 100.0, 300.0, 499.0] {
            let w = 2.0 * PI * hz;
            let omega = k * (w * TS / 2.0).tan();
            let want = 1.0 / num_complex::Complex64::new(1.0, omega / wc);
            let got = f.response(w, TS);
            assert!(
                (got - want).norm() < 1e-12,
                "fc {fc}, {hz} Hz: {got} vs {want}"
            );
        }
        // −3 dB exactly at the corner (prewarped there).
        assert!((gain(&f, fc) - 0.5f64.sqrt()).abs() < 1e-12);
        assert!(f.response(PI / TS, TS).norm() < 1e-12, "0 at Nyquist");
    }
}

/// Amplitude and phase of the steady response of the running filter to `sin(ωkT)`, by
/// projection on sin and cos over whole periods after the transient.
fn steady(f: &mut Filter, w: f64) -> num_complex::Complex64 {
    let theta = w * TS;
    // Long enough for the slowest pole (a narrow notch) to die out.
    let settle = 40_000;
    for k in 0..settle {
        f.step((theta * k as f64).sin());
    }
    // A whole number of periods: N samples with θN a multiple of 2π (θ chosen so).
    let n = (2.0 * PI / theta).round() as usize * 50;
    let (mut s, mut c) = (0.0, 0.0);
    for k in settle..settle + n {
        let y = f.step((theta * k as f64).sin());
        s += y * (theta * k as f64).sin();
        c += y * (theta * k as f64).cos();
    }
    // y = |H| sin(θk + φ) = Re(H) sin + Im(H) cos.
    num_complex::Complex64::new(2.0 * s / n as f64, 2.0 * c / n as f64)
}

#[test]
fn the_running_filter_steady_sine_response_is_its_frequency_response() {
    let spec = two_notches_and_a_lowpass(-10.0);
    // Frequencies with a whole number of samples per period: 1000/p Hz.
    for p in [100usize, 20, 8, 5, 4, 3] {
        let hz = 1.0 / (p as f64 * TS);
        let w = 2.0 * PI * hz;
        let mut f = Filter::new(&spec, TS).unwrap();
        let got = steady(&mut f, w);
        let want = f.response(w, TS);
        assert!(
            (got - want).norm() < 1e-9,
            "{hz} Hz: simulated {got}, response {want}"
        );
    }
}

#[test]
fn a_filtered_law_is_the_law_then_the_filter() {
    let g = Gains::Pid(PidGains {
        kp: 0.25,
        ki: 0.005,
        kd: 0.035,
    });
    let spec = FilterSpec::new(
        &[Notch {
            frequency: 60.0,
            depth_db: -20.0,
            width: Width::Hz(15.0),
        }],
        Some(70.0),
    )
    .unwrap();
    let mut filtered = Law::new(g, 0.006, 6, None)
        .unwrap()
        .with_filter(&spec)
        .unwrap();
    let mut plain = Law::new(g, 0.006, 6, None).unwrap();
    let mut f = Filter::new(&spec, 0.006).unwrap();
    for k in 0..500 {
        let e = (0.05 * k as f64).sin() + if k % 7 == 0 { 0.3 } else { 0.0 };
        let want = f.step(plain.step(e));
        let got = filtered.step(e);
        assert!((got - want).abs() < 1e-12, "step {k}: {got} vs {want}");
        assert_eq!(filtered.demand(), got);
    }
    // With a limit the filtered torque is what is clipped.
    let mut limited = Law::new(g, 0.006, 6, Some(0.01))
        .unwrap()
        .with_filter(&spec)
        .unwrap();
    for k in 0..200 {
        let m = limited.step(if k < 100 { 1.0 } else { -1.0 });
        assert!(m.abs() <= 0.01);
        assert_eq!(limited.saturated(), limited.demand().abs() > 0.01);
    }
}

/// A filter changed while the law runs (`Law::set_filter`): the step after the change still
/// gives the old filter's torque; from the next one the new filter runs, started at rest at the
/// last torque `v`, so its first output is exactly `v + g·(u − v)` (g = the product of its
/// sections' b₀, the `g` of `Filter::peek`), and from there it is the new filter stepped on the
/// law's unfiltered torque from that state. Checked against the law and the filters stepped
/// apart (a second method), for a change of the filter and for one from none.
#[test]
fn a_filter_changed_live_takes_over_at_the_last_torque() {
    let g = Gains::Pid(PidGains {
        kp: 0.25,
        ki: 0.005,
        kd: 0.035,
    });
    let old = notch(60.0, -20.0, Width::Hz(15.0));
    let new = FilterSpec::new(
        &[Notch {
            frequency: 40.0,
            depth_db: -30.0,
            width: Width::Q(3.0),
        }],
        Some(70.0),
    )
    .unwrap();
    let error = |k: usize| (0.05 * k as f64).sin() + if k % 7 == 0 { 0.3 } else { 0.0 };
    for from in [old, FilterSpec::NONE] {
        let mut law = Law::new(g, 0.006, 6, None)
            .unwrap()
            .with_filter(&from)
            .unwrap();
        let mut plain = Law::new(g, 0.006, 6, None).unwrap();
        let mut f_old = Filter::new(&from, 0.006).unwrap();
        let mut f_new = Filter::new(&new, 0.006).unwrap();
        let mut v = 0.0;
        for k in 0..300 {
            if k == 150 {
                law.set_filter(&new).unwrap();
            }
            let u = plain.step(error(k));
            let want = if k <= 150 {
                f_old.step(u)
            } else {
                if k == 151 {
                    f_new.settle(v);
                    let (gain, offset) = f_new.peek();
                    // At rest at v: the affine map is v + g(u − v) exactly.
                    assert!((offset - (1.0 - gain) * v).abs() < 1e-15 * v.abs().max(1.0));
                }
                f_new.step(u)
            };
            let got = law.step(error(k));
            assert!((got - want).abs() < 1e-12, "step {k}: {got} vs {want}");
            if k == 151 {
                let first = v + Filter::new(&new, 0.006).unwrap().peek().0 * (u - v);
                assert!((got - first).abs() < 1e-12, "first output {got} vs {first}");
            }
            v = got;
        }
    }
}

/// A notch of −20 dB by its width at 150 Hz, one of `second_depth_db` by its Q at 320 Hz, and a
/// 100 Hz low-pass.
fn two_notches_and_a_lowpass(second_depth_db: f64) -> FilterSpec {
    FilterSpec::new(
        &[
            Notch {
                frequency: 150.0,
                depth_db: -20.0,
                width: Width::Hz(30.0),
            },
            Notch {
                frequency: 320.0,
                depth_db: second_depth_db,
                width: Width::Q(4.0),
            },
        ],
        Some(100.0),
    )
    .unwrap()
}

/// `Filter::settle(x)` leaves every section at rest at `x`: a constant input `x` then gives `x`
/// at once and for ever (notches and the low-pass pass DC unchanged), as a filter that had run
/// on `x` for a long time does.
#[test]
fn a_settled_filter_is_a_filter_long_at_rest() {
    let spec = two_notches_and_a_lowpass(f64::NEG_INFINITY);
    let mut settled = Filter::new(&spec, TS).unwrap();
    settled.settle(0.37);
    let mut long = Filter::new(&spec, TS).unwrap();
    for _ in 0..100_000 {
        long.step(0.37);
    }
    for k in 0..50 {
        let (a, b) = (settled.step(0.37), long.step(0.37));
        assert!((a - 0.37).abs() < 1e-14, "step {k}: {a}");
        assert!((a - b).abs() < 1e-12, "step {k}: {a} vs {b}");
    }
}

/// The filter as JSON (`ctl status`, a trial's request) reads back as it was, a full notch's
/// −∞ depth as `null`; a notch with both width and q, or more than 4 notches, is refused.
#[test]
fn the_filter_as_json_reads_back_as_it_was() {
    let spec = two_notches_and_a_lowpass(f64::NEG_INFINITY);
    let text = serde_json::to_string(&spec).unwrap();
    assert_eq!(
        text,
        r#"{"notch":[{"frequency":150.0,"depth":-20.0,"width":30.0},{"frequency":320.0,"depth":null,"q":4.0}],"lowpass":100.0}"#
    );
    assert_eq!(serde_json::from_str::<FilterSpec>(&text).unwrap(), spec);
    assert_eq!(
        serde_json::from_str::<FilterSpec>("{}").unwrap(),
        FilterSpec::NONE
    );
    let both = r#"{"notch":[{"frequency":150.0,"depth":-20.0,"width":30.0,"q":5.0}]}"#;
    assert!(serde_json::from_str::<FilterSpec>(both).is_err());
    let n = r#"{"frequency":50.0,"depth":-6.0,"width":5.0}"#;
    let five = format!(r#"{{"notch":[{n},{n},{n},{n},{n}]}}"#);
    let e = serde_json::from_str::<FilterSpec>(&five).unwrap_err();
    assert!(e.to_string().contains("at most 4 notches"), "{e}");
}

const PAPER: Plant = Plant {
    inertia: 1.04e-3,
    damping: 1.45e-3,
};

#[test]
fn a_lowpass_lowers_the_phase_margin_by_its_phase_lag_at_crossover() {
    let g = Gains::Pid(PidGains {
        kp: 0.25,
        ki: 0.005,
        kd: 0.035,
    });
    let ts = 0.006;
    let bare = SampledLoop::new(&g, &PAPER, ts, 6, 0).unwrap();
    let r0 = bare.report();
    for fc in [20.0, 40.0, 70.0] {
        let spec = FilterSpec::new(&[], Some(fc)).unwrap();
        let l = SampledLoop::new(&g, &PAPER, ts, 6, 0)
            .unwrap()
            .with_filter(&spec)
            .unwrap();
        let r = l.report();
        let wc = r.crossover.unwrap();
        // The low-pass in closed form at the filtered crossover, through the bilinear map.
        let w_c = 2.0 * PI * fc;
        let omega = w_c / (w_c * ts / 2.0).tan() * (wc * ts / 2.0).tan();
        let lag = (omega / w_c).atan();
        // |L₀ F| = 1 there, and PM = 180° + ∠L₀ − lag.
        let l0 = bare.open_loop(wc);
        assert!(
            (l0.norm() / (1.0 + (omega / w_c).powi(2)).sqrt() - 1.0).abs() < 1e-9,
            "fc {fc}: |L0| {}",
            l0.norm()
        );
        let pm = (180.0 + (l0.arg() - lag).to_degrees()).rem_euclid(360.0);
        assert!(
            (r.phase_margin_deg.unwrap() - pm).abs() < 1e-6,
            "fc {fc}: PM {:?} vs {pm}",
            r.phase_margin_deg
        );
        assert!(r.phase_margin_deg.unwrap() < r0.phase_margin_deg.unwrap());
        // A first-order section adds one closed-loop pole.
        assert_eq!(r.poles, r0.poles + 1);
    }
    // Two notches and a low-pass: five more poles.
    let spec = FilterSpec::new(
        &[
            Notch {
                frequency: 40.0,
                depth_db: -20.0,
                width: Width::Hz(10.0),
            },
            Notch {
                frequency: 60.0,
                depth_db: -20.0,
                width: Width::Hz(10.0),
            },
        ],
        Some(70.0),
    )
    .unwrap();
    let l = SampledLoop::new(&g, &PAPER, ts, 6, 0)
        .unwrap()
        .with_filter(&spec)
        .unwrap();
    assert_eq!(l.report().poles, r0.poles + 5);
    // The loop's controller is the law's times the filter's, at any frequency.
    let f = Filter::new(&spec, ts).unwrap();
    for w in [1.0, 30.0, 250.0, 500.0] {
        let want = bare.controller(w) * f.response(w, ts);
        assert!((l.controller(w) - want).norm() < 1e-12 * want.norm());
    }
}

const BASE: &str = "[plant]\ninertia = 1.04e-3\ndamping = 1.45e-3\n[controller]\nlaw = \"pid\"\nperiod = 0.006\nkp = 0.25\nki = 0.005\nkd = 0.035\n";

fn parse(filter: &str) -> Result<Config, fracaxis::config::ConfigError> {
    Config::parse(
        &format!("{BASE}[controller.filter]\n{filter}\n"),
        Path::new("filter.toml"),
    )
}

#[test]
fn the_configuration_takes_notches_and_a_lowpass_and_names_the_key_it_refuses() {
    let c = parse("notch = [{ frequency = 40.0, depth = -20.0, width = 10.0 }, { frequency = 60.0, depth = -6.0, q = 3.0 }]\nlowpass = 70.0").unwrap();
    let f = c.controller.filter;
    let n: Vec<_> = f.notches().collect();
    assert_eq!(n.len(), 2);
    assert_eq!(n[1].width, Width::Q(3.0));
    assert_eq!(f.lowpass(), Some(70.0));
    // The gate's timing carries it.
    assert_eq!(SampledLoop::timing_of(&c).filter, f);
    assert!(parse("").unwrap().controller.filter.is_none());

    // Nyquist at 6 ms is 83.3 Hz.
    for (text, key) in [
        (
            "notch = [{ frequency = 90.0, depth = -20.0, width = 10.0 }]",
            "notch",
        ),
        (
            "notch = [{ frequency = 40.0, depth = -20.0, width = 0.0 }]",
            "notch",
        ),
        (
            "notch = [{ frequency = 40.0, depth = 3.0, width = 10.0 }]",
            "notch",
        ),
        (
            "notch = [{ frequency = 40.0, depth = -20.0, width = 10.0, q = 4.0 }]",
            "notch",
        ),
        ("notch = [{ frequency = 40.0, depth = -20.0 }]", "notch"),
        ("lowpass = 100.0", "lowpass"),
        ("lowpass = -1.0", "lowpass"),
    ] {
        let e = parse(text).unwrap_err();
        assert!(
            e.key
                .as_ref()
                .is_some_and(|k| k.is("controller.filter", key)),
            "{text}: {e}"
        );
        assert!(e.line.is_some(), "{text}: {e}");
    }
    let many = ["{ frequency = 40.0, depth = -20.0, width = 10.0 }"; MAX_NOTCHES + 1].join(", ");
    let e = parse(&format!("notch = [{many}]")).unwrap_err();
    assert!(
        e.key
            .as_ref()
            .is_some_and(|k| k.is("controller.filter", "notch")),
        "{e}"
    );
    // An unknown key is refused.
    assert!(parse("lowpas = 10.0").is_err());
}
