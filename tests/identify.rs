//! `fracaxis identify` against records made by an independent simulation written here: RK4 at a
//! fine substep of `J θ'' + B θ' + c·sign θ' = M` with stiction (not `fracaxis::plant` or `sim`),
//! driven by a PD law tracking a multisine, the torque quantised to per mille of a rated torque and
//! held over each period, θ quantised to encoder counts (2²⁰/rev) after a uniform noise of ±½
//! count — then written in the daemon's CSV format and identified (library and command line).

use fracaxis::config::TorqueApply;
use fracaxis::identify::{identify, IdentifyError, IdentifyOptions, Record};

/// The paper's axis.
const J: f64 = 1.04e-3;
const B: f64 = 1.45e-3;
const RATED: f64 = 3.4;
const COUNTS: f64 = 1048576.0;

/// A small deterministic generator (SplitMix64), uniform in [−½, ½).
struct Noise(u64);
impl Noise {
    fn next(&mut self) -> f64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^= z >> 31;
        (z >> 11) as f64 / (1u64 << 53) as f64 - 0.5
    }
}

/// The true axis, integrated by classical RK4 at `h/SUB` with stiction: at rest it stays while
/// |M| ≤ c; a substep over which the speed would change sign is cut at the crossing (found by
/// linear interpolation of the speed) and the rest of it starts from rest.
struct Truth {
    j: f64,
    b: f64,
    c: f64,
    pos: f64,
    speed: f64,
}

const SUB: usize = 200;

impl Truth {
    fn deriv(&self, w: f64, m: f64, dir: f64) -> f64 {
        (m - self.b * w - self.c * dir) / self.j
    }

    fn rk4(&self, x: f64, w: f64, m: f64, dir: f64, dt: f64) -> (f64, f64) {
        let k1x = w;
        let k1w = self.deriv(w, m, dir);
        let k2x = w + 0.5 * dt * k1w;
        let k2w = self.deriv(w + 0.5 * dt * k1w, m, dir);
        let k3x = w + 0.5 * dt * k2w;
        let k3w = self.deriv(w + 0.5 * dt * k2w, m, dir);
        let k4x = w + dt * k3w;
        let k4w = self.deriv(w + dt * k3w, m, dir);
        (
            x + dt / 6.0 * (k1x + 2.0 * k2x + 2.0 * k3x + k4x),
            w + dt / 6.0 * (k1w + 2.0 * k2w + 2.0 * k3w + k4w),
        )
    }

    fn advance(&mut self, m: f64, h: f64) {
        let dt = h / SUB as f64;
        for _ in 0..SUB {
            let mut left = dt;
            for _ in 0..3 {
                let dir = if self.speed != 0.0 {
                    self.speed.signum()
                } else if m.abs() <= self.c {
                    break;
                } else {
                    m.signum()
                };
                let (x, w) = self.rk4(self.pos, self.speed, m, dir, left);
                if w * dir >= 0.0 || self.c == 0.0 {
                    self.pos = x;
                    self.speed = w;
                    break;
                }
                // Cut at the crossing and go on from rest.
                let f = self.speed / (self.speed - w);
                let (x, _) = self.rk4(self.pos, self.speed, m, dir, f * left);
                self.pos = x;
                self.speed = 0.0;
                left *= 1.0 - f;
            }
        }
    }
}

struct Made {
    csv: String,
    record: Record,
}

/// A move of `secs` s at period `h`: PD (ω_n = 30 rad/s, ζ = 0.7 for the paper's J) on a multisine
/// reference, the torque applied on receipt or one period late, noise seeded by `seed`.
#[derive(Debug, Clone, Copy, PartialEq)]
enum Excitation {
    /// Four sines, 1.3 to 23 rad/s: the axis rarely stops.
    Multisine,
    /// Back and forth 3 rad in 0.6 s (a cosine profile), dwelling 0.4 s at each end: the axis
    /// stops, sticks and breaks away twice per 2 s.
    Dwell,
}

fn reference(x: Excitation, t: f64) -> f64 {
    match x {
        Excitation::Multisine => {
            let sines = [
                (2.0, 1.3, 0.0),
                (0.8, 4.7, 1.0),
                (0.3, 11.0, 2.0),
                (0.12, 23.0, 3.0),
            ];
            sines
                .iter()
                .map(|(a, w, ph): &(f64, f64, f64)| a * ((w * t + ph).sin() - ph.sin()))
                .sum()
        }
        Excitation::Dwell => {
            let u = t % 2.0;
            let half = |u: f64| 1.5 * (1.0 - (std::f64::consts::PI * (u / 0.6).min(1.0)).cos());
            if u < 1.0 {
                half(u)
            } else {
                3.0 - half(u - 1.0)
            }
        }
    }
}

fn make(c: f64, h: f64, secs: f64, apply: TorqueApply, seed: u64) -> Made {
    make_with(Excitation::Multisine, c, h, secs, apply, seed)
}

fn make_with(x: Excitation, c: f64, h: f64, secs: f64, apply: TorqueApply, seed: u64) -> Made {
    let mut truth = Truth {
        j: J,
        b: B,
        c,
        pos: 0.0,
        speed: 0.0,
    };
    let mut noise = Noise(seed);
    let rad_per_count = std::f64::consts::TAU / COUNTS;
    let (kp, kd) = (J * 900.0, 2.0 * 0.7 * 30.0 * J);
    let n = (secs / h).round() as usize;
    let mut csv = String::from("t,theta_ref,theta,e,M,latency_us\n");
    let mut rec = Record::default();
    let mut e_prev = 0.0;
    let mut pending = 0.0;
    for k in 0..n {
        let t = k as f64 * h;
        let counts = (truth.pos / rad_per_count + noise.next()).round();
        let theta = counts * rad_per_count;
        let theta_ref = reference(x, t);
        let e = theta_ref - theta;
        let m = kp * e + kd * (e - e_prev) / h;
        e_prev = e;
        let pm = (m / RATED * 1000.0).round().clamp(-3000.0, 3000.0);
        let m = pm * RATED / 1000.0;
        csv.push_str(&format!("{t},{theta_ref},{theta},{e},{m},17\n"));
        rec.t.push(t);
        rec.theta.push(theta);
        rec.torque.push(m);
        let applied = match apply {
            TorqueApply::OnReceipt => m,
            TorqueApply::NextSync => std::mem::replace(&mut pending, m),
        };
        truth.advance(applied, h);
    }
    Made { csv, record: rec }
}

fn opts(friction: bool, apply: TorqueApply) -> IdentifyOptions {
    IdentifyOptions {
        friction,
        torque_apply: apply,
        ..IdentifyOptions::default()
    }
}

fn rel(got: f64, want: f64) -> f64 {
    (got - want) / want
}

/// One identification, printed (for the record of what the method achieves) and returned as
/// relative errors: (J, B, c) and their standard errors, and the rms in counts.
struct Outcome {
    err: [f64; 3],
    se: [f64; 3],
    rms_counts: f64,
    start_err: [f64; 3],
}

fn run(x: Excitation, c: f64, h: f64, apply: TorqueApply, seed: u64, friction: bool) -> Outcome {
    let made = make_with(x, c, h, 8.0, apply, seed);
    let r = identify(&made.record, &opts(friction, apply)).expect("identifies");
    let cc = r.coulomb.unwrap_or(0.0);
    let o = Outcome {
        err: [
            rel(r.plant.inertia, J),
            rel(r.plant.damping, B),
            if c > 0.0 { rel(cc, c) } else { cc },
        ],
        se: [
            r.stderr.inertia / J,
            r.stderr.damping / B,
            r.stderr
                .coulomb
                .map_or(0.0, |s| if c > 0.0 { s / c } else { s }),
        ],
        rms_counts: r.rms_rad * COUNTS / std::f64::consts::TAU,
        start_err: [
            rel(r.start.0.inertia, J),
            rel(r.start.0.damping, B),
            r.start
                .1
                .map_or(0.0, |s| if c > 0.0 { rel(s, c) } else { s }),
        ],
    };
    eprintln!(
        "{x:?} c={c} h={h} {apply:?} seed {seed}: output error J {:+.2e} B {:+.2e} c {:+.2e} \
         (σ {:.1e} {:.1e} {:.1e}), rms {:.3} counts; equation error J {:+.2e} B {:+.2e} c {:+.2e}",
        o.err[0],
        o.err[1],
        o.err[2],
        o.se[0],
        o.se[1],
        o.se[2],
        o.rms_counts,
        o.start_err[0],
        o.start_err[1],
        o.start_err[2],
    );
    o
}

/// The noise floor: ±½ count uniform plus rounding to counts, σ = √(2/12) ≈ 0.41 count.
fn at_noise_floor(o: &Outcome) {
    assert!(
        (0.3..0.55).contains(&o.rms_counts),
        "rms {} counts: the model does not fit down to the encoder noise",
        o.rms_counts
    );
}

#[test]
fn frictionless_records_give_j_and_b_to_better_than_a_hundredth_of_a_percent() {
    // Measured: |ΔJ|/J ≤ 1e−6, |ΔB|/B ≤ 2e−6 (the issue: output error < 0.05 %); equation error
    // from the same records: J −0.9 % (multisine) to −6 % (dwell) at 1 ms.
    for (x, h, apply, seed) in [
        (Excitation::Multisine, 1e-3, TorqueApply::OnReceipt, 1),
        (Excitation::Multisine, 6e-3, TorqueApply::OnReceipt, 2),
        (Excitation::Multisine, 1e-3, TorqueApply::NextSync, 3),
        (Excitation::Dwell, 1e-3, TorqueApply::OnReceipt, 4),
        (Excitation::Dwell, 6e-3, TorqueApply::NextSync, 5),
    ] {
        let o = run(x, 0.0, h, apply, seed, false);
        for i in 0..2 {
            assert!(o.err[i].abs() < 1e-4, "{x:?} {h} {apply:?}: {:?}", o.err);
            // The standard errors cover the true error (4 σ: a handful of cases, all must pass).
            assert!(
                o.err[i].abs() <= 4.0 * o.se[i],
                "{:?} vs σ {:?}",
                o.err,
                o.se
            );
        }
        at_noise_floor(&o);
    }
}

#[test]
fn with_coulomb_friction_and_stiction_j_b_and_c_are_found() {
    // c = 0.02 N·m, the axis sticking for 300 to 2 700 of the samples (dwell). Measured:
    // |ΔJ|/J ≤ 1e−6, |ΔB|/B ≤ 2e−5, |Δc|/c ≤ 1e−5 (the issue: ≤ 1 % with friction), the
    // errors up to 3.4 σ (stick–slip makes θ_sim only piecewise smooth in c, so the Jacobian's
    // σ is a little optimistic); equation error from the same records: J up to −3.8 %, B up to
    // +3.4 %, c up to −1.6 %.
    for (x, h, apply, seed) in [
        (Excitation::Dwell, 1e-3, TorqueApply::OnReceipt, 1),
        (Excitation::Dwell, 6e-3, TorqueApply::OnReceipt, 2),
        (Excitation::Dwell, 1e-3, TorqueApply::NextSync, 3),
        (Excitation::Dwell, 6e-3, TorqueApply::NextSync, 4),
        (Excitation::Multisine, 1e-3, TorqueApply::OnReceipt, 5),
    ] {
        let o = run(x, 0.02, h, apply, seed, true);
        assert!(o.err[0].abs() < 1e-4, "J {:?}", o.err);
        assert!(o.err[1].abs() < 1e-4, "B {:?}", o.err);
        assert!(o.err[2].abs() < 1e-3, "c {:?}", o.err);
        for i in 0..3 {
            assert!(
                o.err[i].abs() <= 5.0 * o.se[i],
                "{:?} vs σ {:?}",
                o.err,
                o.se
            );
        }
        at_noise_floor(&o);
    }
}

#[test]
fn ignoring_friction_or_the_torque_timing_shows_in_the_residual() {
    // The same friction record fitted without c: the rms is far above the noise floor.
    let made = make_with(
        Excitation::Dwell,
        0.02,
        1e-3,
        8.0,
        TorqueApply::OnReceipt,
        7,
    );
    let r = identify(&made.record, &opts(false, TorqueApply::OnReceipt)).unwrap();
    let counts = r.rms_rad * COUNTS / std::f64::consts::TAU;
    eprintln!(
        "friction ignored: rms {counts:.1} counts, J {:+.2e}",
        rel(r.plant.inertia, J)
    );
    assert!(counts > 5.0, "{counts}");
    // A next-SYNC record fitted as applied on receipt: likewise.
    let made = make(0.0, 1e-3, 8.0, TorqueApply::NextSync, 8);
    let r = identify(&made.record, &opts(false, TorqueApply::OnReceipt)).unwrap();
    let counts = r.rms_rad * COUNTS / std::f64::consts::TAU;
    eprintln!(
        "timing ignored: rms {counts:.1} counts, J {:+.2e}",
        rel(r.plant.inertia, J)
    );
    assert!(counts > 5.0, "{counts}");
}

fn refusal(record: &Record) -> String {
    let e = identify(record, &IdentifyOptions::default()).expect_err("refused");
    assert!(matches!(e, IdentifyError::NotExciting(_)), "{e:?}");
    let text = e.to_string();
    assert!(text.contains("fracaxis ctl identify"), "no advice: {text}");
    text
}

#[test]
fn a_record_at_rest_is_refused_with_the_move_to_make() {
    // Holding: θ within a count of 0, the torque a few per mille.
    let mut noise = Noise(11);
    let rad = std::f64::consts::TAU / COUNTS;
    let n = 2000;
    let rec = Record::new(
        (0..n).map(|k| k as f64 * 1e-3).collect(),
        (0..n).map(|_| (noise.next()).round() * rad).collect(),
        (0..n).map(|k| (k % 3) as f64 * 3.4e-3).collect(),
    );
    let text = refusal(&rec);
    assert!(text.contains("at rest"), "{text}");
}

#[test]
fn a_too_short_record_is_refused() {
    let mut made = make(0.0, 1e-3, 8.0, TorqueApply::OnReceipt, 12);
    // 30 samples: under the minimum; 50 samples (0.05 s): B's standard error is 6 % (measured:
    // from 60 samples on, J and B come within their standard errors, B to 2 %).
    for len in [30, 50] {
        let rec = Record::new(
            made.record.t[..len].to_vec(),
            made.record.theta[..len].to_vec(),
            made.record.torque[..len].to_vec(),
        );
        let text = refusal(&rec);
        eprintln!("{len} samples: {text}");
        assert!(
            text.contains("too short") || text.contains("does not determine"),
            "{text}"
        );
    }
    // A constant torque does not separate J from B.
    made.record.torque.iter_mut().for_each(|m| *m = 0.1);
    assert!(refusal(&made.record).contains("never changes"));
}

#[test]
fn the_csv_is_read_by_name_and_a_gap_or_a_missing_column_is_refused() {
    let made = make(0.0, 1e-3, 2.0, TorqueApply::OnReceipt, 13);
    let rec = Record::from_csv(&made.csv).unwrap();
    assert_eq!(rec, made.record);
    let r = identify(&rec, &IdentifyOptions::default()).unwrap();
    assert_eq!(r.period, 1e-3);
    assert_eq!(r.samples, 2000);
    // A missing sample (the daemon's queue was full) breaks the torque's chain: refused.
    let mut lines: Vec<&str> = made.csv.lines().collect();
    lines.remove(500);
    let gap = Record::from_csv(&lines.join("\n")).unwrap();
    let e = identify(&gap, &IdentifyOptions::default()).unwrap_err();
    assert!(matches!(e, IdentifyError::NonUniform(_)), "{e}");
    assert!(e.to_string().contains("missing samples"), "{e}");
    let e = Record::from_csv("t,theta_ref,e,latency_us\n0,0,0,1\n").unwrap_err();
    assert!(e.to_string().contains("`theta`, `M`"), "{e}");
}

fn fracaxis(args: &[&str]) -> std::process::Output {
    std::process::Command::new(env!("CARGO_BIN_EXE_fracaxis"))
        .args(args)
        .output()
        .expect("runs")
}

fn temp_csv(name: &str, text: &str) -> std::path::PathBuf {
    let dir = std::env::temp_dir().join(format!("fracaxis-identify-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let path = dir.join(name);
    std::fs::write(&path, text).unwrap();
    path
}

#[test]
fn the_command_line_prints_json_and_a_plant_table() {
    let made = make_with(
        Excitation::Dwell,
        0.02,
        6e-3,
        8.0,
        TorqueApply::NextSync,
        21,
    );
    let path = temp_csv("friction.csv", &made.csv);
    let p = path.to_str().unwrap();
    let out = fracaxis(&[
        "identify",
        "--record",
        p,
        "--friction",
        "--torque-apply",
        "next-sync",
        "--json",
    ]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).expect("one JSON object");
    let f = |k: &str| v[k].as_f64().unwrap_or(f64::NAN);
    assert!(rel(f("inertia"), J).abs() < 1e-4, "{v}");
    assert!(rel(f("damping"), B).abs() < 1e-4, "{v}");
    assert!(rel(f("coulomb"), 0.02).abs() < 1e-3, "{v}");
    for k in ["inertia", "damping", "coulomb"] {
        assert!(v["stderr"][k].as_f64().unwrap() > 0.0, "{v}");
    }
    assert!(f("rms_rad") < 4e-6, "{v}");
    assert_eq!(v["samples"].as_u64(), Some(made.record.len() as u64 - 1));

    // Without --friction: coulomb null; text output ends with the [plant] table.
    let made = make(0.0, 1e-3, 4.0, TorqueApply::OnReceipt, 22);
    let path = temp_csv("plain.csv", &made.csv);
    let p = path.to_str().unwrap();
    let v: serde_json::Value =
        serde_json::from_slice(&fracaxis(&["identify", "--record", p, "--json"]).stdout).unwrap();
    assert!(
        v["coulomb"].is_null() && v["stderr"]["coulomb"].is_null(),
        "{v}"
    );
    let out = fracaxis(&["identify", "--record", p]);
    assert!(out.status.success());
    let text = String::from_utf8_lossy(&out.stdout);
    let table = &text[text.find("[plant]").expect("a [plant] table")..];
    let value = |key: &str| -> f64 {
        let line = table.lines().find(|l| l.starts_with(key)).expect(key);
        line.split('=')
            .nth(1)
            .unwrap()
            .split('#')
            .next()
            .unwrap()
            .trim()
            .parse()
            .unwrap()
    };
    assert!(rel(value("inertia"), J).abs() < 1e-4, "{text}");
    assert!(rel(value("damping"), B).abs() < 1e-4, "{text}");
    assert!(text.contains("rms residual"), "{text}");
    // --period overrides the t column's spacing (here: wrongly, so J comes out 36× off).
    let v: serde_json::Value = serde_json::from_slice(
        &fracaxis(&["identify", "--record", p, "--period", "0.006", "--json"]).stdout,
    )
    .unwrap();
    assert!(v["inertia"].as_f64().unwrap() > 10.0 * J, "{v}");
}

#[test]
fn the_command_line_refuses_with_the_reason_on_stderr() {
    let missing = temp_csv("missing.csv", "t,theta_ref,theta,e\n0,0,0,0\n");
    let out = fracaxis(&["identify", "--record", missing.to_str().unwrap()]);
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("no column `M`"), "{err}");
    let made = make(0.0, 1e-3, 0.03, TorqueApply::OnReceipt, 23);
    let short = temp_csv("short.csv", &made.csv);
    let out = fracaxis(&["identify", "--record", short.to_str().unwrap(), "--json"]);
    assert!(!out.status.success() && out.stdout.is_empty());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("too short") && err.contains("fracaxis ctl identify"),
        "{err}"
    );
}
