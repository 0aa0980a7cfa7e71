//! The measured frequency response (`fracaxis bode --record`, [`fracaxis::frf`]) held to
//! independent figures.
//!
//! **The discrete plant as the loop sees it.** The cycle computes M_k from θ_k; the drive holds it
//! (zero-order hold) for one period once it applies it, d whole periods after the cycle that
//! computed it; θ is sampled at the cycle. With a = B/J and φ = e^{−aT_s}, the exact step of
//! J θ'' + B θ' = M over one period from (θ, ω) with M held is θ⁺ = θ + α ω + γ_θ M,
//! ω⁺ = φ ω + γ_ω M, where α = (1 − φ)/a, γ_ω = (1 − φ)/B, γ_θ = (T_s − α)/B. Hence, with
//! x = e^{−jωT_s},
//!
//! `P(ω) = x^{1+d} (γ_θ + (α γ_ω − φ γ_θ) x) / ((1 − x)(1 − φ x))`
//!
//! — the one period of the hold itself (x¹) and d more. On the rig (the real AxisCycle and drive
//! driver, the virtual rotor in lockstep, the preset's `[drive].torque_apply`), d is measured by
//! `rig_delay_is_whole_periods`: of the forms with d = 0, 1, 2 (each a further ωT_s of phase
//! from the last) the measured phase fits one within 1° at every frequency: **d = 0** — the
//! torque the cycle at k sends acts over (k, k+1] and the θ the cycle at k+1 reads is the
//! rotor's position at k+1: the rig adds no whole period beyond the hold.
//!
//! The expected plant is always the rotor's own `[rotor]` J and B (+20 % and −30 % from the
//! daemon's `[plant]`), computed here from the closed form above, never from the code's output.

#[path = "support/axis_rig.rs"]
mod rig;
#[allow(dead_code)]
#[path = "support/splitmix.rs"]
mod splitmix;

use std::path::PathBuf;
use std::process::{Command, Output};

use fracaxis::axis::excitation::{
    plan, plan_torque, Excite, IdentifyLimits, IdentifyPlan, IdentifySpec,
};
use fracaxis::axis::AxisRequest;
use fracaxis::config::{Config, RotorSection};
use fracaxis::control::Law;
use fracaxis::daemon::records::CSV_COLUMNS;
use fracaxis::frf::{
    estimate, measure, measure_reading, Excitation, MeasuredBode, Reading, COHERENCE_MIN,
};
use fracaxis::plant::real_world::RealWorld;
use fracaxis::plant::{Plant, PlantState};
use fracaxis::rotor::FaultInjection;
use num_complex::Complex64;

/// The rotor's J and B: +20 % and −30 % from pid.toml's `[plant]`.
const ROTOR: (f64, f64) = (1.04e-3 * 1.2, 1.45e-3 * 0.7);

/// The closed form of the module doc: the plant J, B as a loop of period `ts` sees it with `d`
/// whole periods of delay after the hold.
fn discrete_plant(j: f64, b: f64, ts: f64, d: u32, w: f64) -> Complex64 {
    let a = b / j;
    let phi = (-a * ts).exp();
    let alpha = (1.0 - phi) / a;
    let g_w = (1.0 - phi) / b;
    let g_th = (ts - alpha) / b;
    let x = Complex64::from_polar(1.0, -w * ts);
    x.powu(1 + d) * (g_th + (alpha * g_w - phi * g_th) * x) / ((1.0 - x) * (1.0 - phi * x))
}

fn identify_plan(c: &Config) -> fracaxis::trajectory::Multisine {
    let limits = IdentifyLimits::of_config(c, c.plant.unwrap());
    plan(&c.controller.gains, &limits, &IdentifySpec::default())
        .unwrap()
        .0
}

/// `ctl identify`'s move on the rig against a rotor with `[rotor]` = `rotor`: the record's
/// t, θ_ref, θ, M as the daemon writes them.
fn rig_record(c: &Config, rotor: RotorSection) -> Excitation {
    let mut c = c.clone();
    c.rotor = rotor;
    let mut r = rig::rig(&c, FaultInjection::default(), f64::INFINITY);
    assert!(r.run_until(200, rig::is_enabled).0);
    for _ in 0..20 {
        r.step();
    }
    let reference = identify_plan(&c);
    assert!(r.requests.push(AxisRequest::Identify {
        reference,
        id: 7,
        record_samples: 0,
    }));
    r.excitation_of_move(7, reference.duration())
}

fn rotor(j: f64, b: f64) -> RotorSection {
    RotorSection {
        inertia: Some(j),
        damping: Some(b),
        real_world: RealWorld::default(),
    }
}

/// |ΔdB| and |Δdeg| of a measured P against `want` (the phase difference wrapped).
fn misfit(p_db: f64, p_deg: f64, want: Complex64) -> (f64, f64) {
    let ddb = p_db - 20.0 * want.norm().log10();
    let mut dp = p_deg - want.arg().to_degrees();
    dp -= 360.0 * ((dp + 180.0) / 360.0).floor();
    (ddb, dp)
}

/// The points with coherence ≥ 0.95 (asserting there are enough to mean something).
fn coherent(m: &MeasuredBode) -> Vec<&fracaxis::frf::MeasuredPoint> {
    let good: Vec<_> = m
        .points
        .iter()
        .filter(|p| p.coherence >= COHERENCE_MIN)
        .collect();
    assert!(good.len() >= 8, "only {} coherent points", good.len());
    good
}

#[test]
fn rig_delay_is_whole_periods() {
    // The misfit of the measured phase against each whole delay d: one fits, the others are off
    // by d·ωT_s.
    let c = rig::preset("pid.toml");
    let rec = rig_record(&c, rotor(ROTOR.0, ROTOR.1));
    let m = measure(&c, &rec).unwrap();
    let ts = c.controller.period;
    let good = coherent(&m);
    let worst: Vec<f64> = (0..3)
        .map(|d| {
            good.iter()
                .map(|p| {
                    let want = discrete_plant(ROTOR.0, ROTOR.1, ts, d, p.w);
                    misfit(p.p_db, p.p_deg, want).1.abs()
                })
                .fold(0.0, f64::max)
        })
        .collect();
    eprintln!("worst phase misfit for d = 0, 1, 2: {worst:?} degrees");
    assert!(worst[0] < 1.0, "{worst:?}");
    // The highest coherent point is above 40 rad/s: one period there is over 13°.
    assert!(worst[1] > 10.0 && worst[2] > 20.0, "{worst:?}");
}

#[test]
fn rig_measures_the_rotors_plant_within_half_a_db_and_three_degrees() {
    let c = rig::preset("pid.toml");
    let rec = rig_record(&c, rotor(ROTOR.0, ROTOR.1));
    let m = measure(&c, &rec).unwrap();
    assert_the_rotors_plant(&c, &m, "reference");
}

/// Every coherent point of `m` within 0.5 dB and 3° of the rotor's closed-form ZOH plant, and
/// the estimate not the daemon's own `[plant]` (20 % and 30 % away from the rotor).
fn assert_the_rotors_plant(c: &Config, m: &MeasuredBode, excitation: &str) {
    let ts = c.controller.period;
    let (mut worst_db, mut worst_deg) = (0f64, 0f64);
    for p in coherent(m) {
        let want = discrete_plant(ROTOR.0, ROTOR.1, ts, 0, p.w);
        let (ddb, dp) = misfit(p.p_db, p.p_deg, want);
        eprintln!(
            "{excitation}: ω {:8.3}  γ² {:.6}  ΔdB {ddb:+.2e}  Δdeg {dp:+.2e}",
            p.w, p.coherence
        );
        worst_db = worst_db.max(ddb.abs());
        worst_deg = worst_deg.max(dp.abs());
        assert!(ddb.abs() < 0.5, "{excitation}: {ddb} dB at {}", p.w);
        assert!(dp.abs() < 3.0, "{excitation}: {dp}° at {}", p.w);
    }
    eprintln!("{excitation} excitation: worst {worst_db:.2e} dB, {worst_deg:.2e}°");
    let plant = c.plant.unwrap();
    let off = m.points.iter().any(|p| {
        let want = discrete_plant(plant.inertia, plant.damping, ts, 0, p.w);
        misfit(p.p_db, p.p_deg, want).0.abs() > 0.5
    });
    assert!(
        off,
        "{excitation}: the estimate matches [plant], not the rotor"
    );
}

/// A loop simulated here, outside the project's simulator: the config's law stepped on the exact
/// ZOH plant `plant` with `delay` whole periods of delay after the hold, the identify plan's
/// reference, θ sampled at each cycle.
fn simulated_record(c: &Config, plant: Plant, delay: usize) -> Excitation {
    let ts = c.controller.period;
    let reference = identify_plan(c);
    let mut law = Law::new(c.controller.gains, ts, c.controller.memory, None).unwrap();
    let zoh = plant.zoh(ts);
    let mut state = PlantState::default();
    let mut pending = vec![0.0; delay];
    let mut rec = Excitation::default();
    let n = (reference.duration() / ts).round() as usize;
    for k in 0..n {
        let t = k as f64 * ts;
        let r = reference.sample(t).position;
        let m = law.step(r - state.position);
        rec.t.push(t);
        rec.reference.push(r);
        rec.theta.push(state.position);
        rec.torque.push(m);
        pending.push(m);
        let applied = pending.remove(0);
        state = zoh.apply(state, applied);
    }
    rec
}

/// Measured (this machine, debug build): within 0.025 dB and 0.36° at every point, the largest
/// at the bottom of the band, where what the fade-in's slow transient (the fractional terms'
/// long memory) leaves beside the quadratic trend weighs most; the bounds keep twice that.
#[test]
fn a_simulated_loop_gives_its_closed_form_plant() {
    let c = rig::preset("piidd-h.toml");
    let (j, b) = (2.5e-3, 4.0e-3);
    for delay in [0usize, 1] {
        let rec = simulated_record(
            &c,
            Plant {
                inertia: j,
                damping: b,
            },
            delay,
        );
        let m = measure(&c, &rec).unwrap();
        let ts = c.controller.period;
        for p in coherent(&m) {
            let want = discrete_plant(j, b, ts, delay as u32, p.w);
            let (ddb, dp) = misfit(p.p_db, p.p_deg, want);
            eprintln!(
                "d {delay} ω {:8.3}  γ² {:.8}  ΔdB {ddb:+.2e}  Δdeg {dp:+.2e}",
                p.w, p.coherence
            );
            assert!(ddb.abs() < 0.05, "{ddb} dB at {}", p.w);
            assert!(dp.abs() < 0.5, "{dp}° at {}", p.w);
        }
    }
}

/// With the rotor equal to `[plant]` the measured margins agree with the model's. This matches
/// by construction of the plant (the rotor is the model): it proves the L = C·P, S and margin
/// arithmetic across the measured points, not the plant estimate (the tests above do that).
#[test]
fn rig_margins_match_the_models_when_the_rotor_is_the_plant() {
    let c = rig::preset("pid.toml");
    let plant = c.plant.unwrap();
    let rec = rig_record(&c, rotor(plant.inertia, plant.damping));
    let m = measure(&c, &rec).unwrap();
    eprintln!(
        "band {:?}\nmeasured {:?}\nmodel {:?}",
        m.band, m.measured, m.model
    );
    let (mc, wc) = (m.measured.crossover.unwrap(), m.model.crossover.unwrap());
    assert!((mc / wc - 1.0).abs() < 0.02, "crossover {mc} vs {wc}");
    let (mp, wp) = (m.measured.pm_deg.unwrap(), m.model.pm_deg.unwrap());
    assert!((mp - wp).abs() < 1.0, "PM {mp} vs {wp}");
}

/// The coherence against its closed form for a deterministic excitation with white noise: θ the
/// sum of known responses H_i to the sines of r plus uniform noise of variance σ² = h²/3, M
/// without noise. Over N samples the noise's power at one frequency, on the amplitudes' scale
/// (2/N) Σ e_k e^{−jωt_k}, is 4σ²/N, so γ²(r→Θ) = |Θ_i|²/(|Θ_i|² + 4σ²/N) and γ²(r→M) = 1.
/// The estimate reads the noise off four neighbouring frequencies (8 degrees of freedom): each
/// point's 1 − γ² is within a factor [0.15, 4] of the closed form's (χ²₈/8 outside that with
/// probability < 10⁻³), their mean within [0.6, 1.5] (96 degrees of freedom); Θ/R is within
/// 4 standard deviations of H_i.
#[test]
fn coherence_follows_the_noise_closed_form() {
    let ts = 0.006;
    let n = 1667;
    let freqs: Vec<f64> = (0..12).map(|i| 2.0 * 25f64.powf(i as f64 / 11.0)).collect();
    let h = |w: f64| 1.0 / Complex64::new(1.0, w / 10.0);
    let g = Complex64::from_polar(2.0, -0.3);
    let half = 0.14;
    let sigma2 = half * half / 3.0;
    let mut noise = splitmix::SplitMix64(20261221);
    let mut rec = Excitation::default();
    for k in 0..n {
        let t = k as f64 * ts;
        let (mut r, mut th, mut m) = (0.0, 0.0, 0.0);
        for (i, &w) in freqs.iter().enumerate() {
            let a = 1.0 / w;
            let phase = -std::f64::consts::PI * (i * (i + 1)) as f64 / 12.0;
            let unit = Complex64::from_polar(a, w * t + phase);
            r += unit.im;
            th += (unit * h(w)).im;
            m += (unit * g).im;
        }
        rec.t.push(t);
        rec.reference.push(r);
        rec.theta.push(th + half * (2.0 * noise.unit() - 1.0));
        rec.torque.push(m);
    }
    let pts = estimate(&rec, &freqs, 0.0, 10.0, 10.0).unwrap();
    let noise_power = 4.0 * sigma2 / n as f64;
    let mut ratios = Vec::new();
    for p in &pts {
        let a = 1.0 / p.w;
        let want = (a * h(p.w).norm()).powi(2);
        let gamma = want / (want + noise_power);
        let ratio = (1.0 - p.coherence_theta) / (1.0 - gamma);
        eprintln!(
            "ω {:7.3}  γ² {:.5} (closed form {gamma:.5}), ratio of 1 − γ² {ratio:.3}",
            p.w, p.coherence_theta
        );
        assert!((0.15..4.0).contains(&ratio), "{ratio} at {}", p.w);
        ratios.push(ratio);
        let dtheta = (p.theta - h(p.w)).norm() * a;
        assert!(dtheta < 4.0 * noise_power.sqrt(), "{dtheta} at {}", p.w);
        assert!((p.torque - g).norm() < 1e-9, "{} at {}", p.torque, p.w);
        assert!(p.coherence_torque > 1.0 - 1e-12, "{}", p.coherence_torque);
    }
    let mean = ratios.iter().sum::<f64>() / ratios.len() as f64;
    assert!((0.6..1.5).contains(&mean), "mean ratio {mean}");
    // The noise is large enough that the top of the band falls below the threshold.
    assert!(pts.iter().any(|p| p.coherence() < COHERENCE_MIN));
}

fn fracaxis(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_fracaxis"))
        .args(args)
        .output()
        .unwrap()
}

fn repo(p: &str) -> String {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join(p)
        .display()
        .to_string()
}

/// Write `rec` as the daemon's move record (all its columns, the extra ones constant).
fn write_record(rec: &Excitation, name: &str) -> PathBuf {
    let dir = PathBuf::from(env!("CARGO_TARGET_TMPDIR")).join("bode-measured");
    std::fs::create_dir_all(&dir).unwrap();
    let mut text = CSV_COLUMNS.join(",");
    text.push('\n');
    for k in 0..rec.len() {
        text.push_str(&format!(
            "{},{},{},{},{},0,0,0,,\n",
            rec.t[k],
            rec.reference[k],
            rec.theta[k],
            rec.reference[k] - rec.theta[k],
            rec.torque[k]
        ));
    }
    let path = dir.join(name);
    std::fs::write(&path, text).unwrap();
    path
}

#[test]
fn cli_text_json_and_no_excitation() {
    let c = rig::preset("pid.toml");
    let rec = simulated_record(&c, c.plant.unwrap(), 0);
    let path = write_record(&rec, "identify.csv");
    let (record, config) = (path.display().to_string(), repo("config/pid.toml"));

    let out = fracaxis(&["bode", "--record", &record, "--config", &config]);
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(text.contains("coherence"), "{text}");
    assert!(text.contains("crossover"), "{text}");
    // One row per sine of the plan.
    let rows = text
        .lines()
        .filter(|l| l.trim_start().starts_with(|ch: char| ch.is_ascii_digit()))
        .count();
    assert_eq!(rows, fracaxis::axis::excitation::COMPONENTS, "{text}");

    let out = fracaxis(&["bode", "--record", &record, "--config", &config, "--json"]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    let keys = |v: &serde_json::Value| {
        let mut k: Vec<String> = v.as_object().unwrap().keys().cloned().collect();
        k.sort();
        k
    };
    assert_eq!(keys(&v), ["band", "measured", "model", "points"]);
    assert_eq!(v["band"].as_array().unwrap().len(), 2);
    let points = v["points"].as_array().unwrap();
    assert_eq!(points.len(), fracaxis::axis::excitation::COMPONENTS);
    assert_eq!(
        keys(&points[0]),
        ["coherence", "l_db", "l_deg", "p_db", "p_deg", "w"]
    );
    for part in ["measured", "model"] {
        assert_eq!(keys(&v[part]), ["crossover", "gm_db", "ms", "pm_deg"]);
    }
    // The rotor is the plant here: the measured crossover is the model's (see the test above).
    let (mc, wc) = (
        v["measured"]["crossover"].as_f64().unwrap(),
        v["model"]["crossover"].as_f64().unwrap(),
    );
    assert!((mc / wc - 1.0).abs() < 0.02, "{mc} vs {wc}");

    // --out: the points' CSV and the figure.
    let dir = PathBuf::from(env!("CARGO_TARGET_TMPDIR")).join("bode-measured-out");
    let _ = std::fs::remove_dir_all(&dir);
    let out = fracaxis(&[
        "bode",
        "--record",
        &record,
        "--config",
        &config,
        "--out",
        &dir.display().to_string(),
    ]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let csv = std::fs::read_to_string(dir.join("measured.csv")).unwrap();
    assert_eq!(
        csv.lines().count(),
        1 + fracaxis::axis::excitation::COMPONENTS
    );
    let svg = std::fs::read_to_string(dir.join("measured.svg")).unwrap();
    assert!(svg.starts_with("<svg") || svg.starts_with("<?xml"));

    // A record whose reference holds still: no excitation, a clear error, no panic.
    let mut still = rec.clone();
    still.reference.iter_mut().for_each(|r| *r = 0.0);
    let path = write_record(&still, "still.csv");
    let out = fracaxis(&[
        "bode",
        "--record",
        &path.display().to_string(),
        "--config",
        &config,
    ]);
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(1), "{err}");
    assert!(!err.contains("panicked"), "{err}");
    assert!(err.contains("no excitation found"), "{err}");

    // Columns missing.
    let dir = PathBuf::from(env!("CARGO_TARGET_TMPDIR")).join("bode-measured");
    let bad = dir.join("bad.csv");
    std::fs::write(&bad, "t,theta,M\n0,0,0\n").unwrap();
    let out = fracaxis(&[
        "bode",
        "--record",
        &bad.display().to_string(),
        "--config",
        &config,
    ]);
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(1), "{err}");
    assert!(err.contains("`theta_ref`"), "{err}");
}

/// The torque excitation's plan for `c` (`ctl bode --excite torque`'s default amplitude).
fn torque_plan(c: &Config) -> (fracaxis::trajectory::Multisine, IdentifyPlan) {
    let limits = IdentifyLimits::of_config(c, c.plant.unwrap());
    let spec = IdentifySpec {
        excite: Some(Excite::Torque),
        ..Default::default()
    };
    plan_torque(&c.controller.gains, &limits, &spec).unwrap()
}

const TORQUE: Reading = Reading {
    excite: Excite::Torque,
    band: None,
};

/// `ctl bode --excite torque` on the rig (the real AxisCycle, the servo's injection after the
/// law, the virtual rotor in lockstep) against a rotor with `[rotor]` = `rotor`.
fn rig_torque_record(c: &Config, rotor: RotorSection) -> Excitation {
    let mut c = c.clone();
    c.rotor = rotor;
    let mut r = rig::rig(&c, FaultInjection::default(), f64::INFINITY);
    assert!(r.run_until(200, rig::is_enabled).0);
    for _ in 0..20 {
        r.step();
    }
    let (torque, plan) = torque_plan(&c);
    assert!(r.requests.push(AxisRequest::ExciteTorque {
        torque,
        id: 9,
        record_samples: 0,
    }));
    let rec = r.excitation_of_move(9, torque.duration());
    // One sample per cycle of the excitation and the holding one that ends the move, as the
    // daemon's record has them; the reference held throughout.
    let n = (torque.duration() / c.controller.period).round() as usize;
    assert_eq!(rec.len(), n + 1);
    assert!(rec.reference.iter().all(|&x| x == rec.reference[0]));
    // The plan's bounds of the speed and the excursion (by [plant]; the rotor differs by tens
    // of percent, so with a margin of 1.5) hold on the axis.
    let ts = c.controller.period;
    let speed = rec
        .theta
        .windows(2)
        .map(|p| ((p[1] - p[0]) / ts).abs())
        .fold(0.0, f64::max);
    let excursion = rec
        .theta
        .iter()
        .map(|&x| (x - rec.reference[0]).abs())
        .fold(0.0, f64::max);
    eprintln!(
        "torque excitation: peak speed {speed:.4} rad/s (bound {:.4}), excursion {excursion:.4} rad (bound {:.4})",
        plan.peak_speed, plan.excursion
    );
    assert!(speed <= 1.5 * plan.peak_speed && excursion <= 1.5 * plan.excursion);
    rec
}

/// Torque excitation, in-process: P within 0.5 dB and 3° of the rotor's own J, B (the closed
/// form of the module doc, d = 0 as `rig_delay_is_whole_periods` measured) wherever γ² ≥ 0.95,
/// and not the daemon's `[plant]`. Measured: within 0.15 dB and 1.1° (the encoder's count and the
/// per-mille torque rounding at the lowest lines, where M = S·d is smallest).
#[test]
fn rig_torque_excitation_measures_the_rotors_plant() {
    let c = rig::preset("pid.toml");
    let rec = rig_torque_record(&c, rotor(ROTOR.0, ROTOR.1));
    let m = measure_reading(&c, &rec, &TORQUE).unwrap();
    assert_the_rotors_plant(&c, &m, "torque");
    // Read as a reference excitation, the held reference is refused: no multisine in it.
    assert!(matches!(
        measure(&c, &rec),
        Err(fracaxis::frf::FrfError::NoExcitation { .. }) | Err(fracaxis::frf::FrfError::Plan(_))
    ));
    // The command line reads the same record the same way (`ctl bode` writes DIR/record.csv
    // and takes this path): its points are the library's, and its files are written.
    let csv = write_record(&rec, "torque.csv");
    let out_dir = PathBuf::from(env!("CARGO_TARGET_TMPDIR")).join("bode-measured-torque");
    let config = repo("config/pid.toml");
    let args = |excite: &str| {
        let mut v = vec![
            "bode",
            "--record",
            csv.to_str().unwrap(),
            "--config",
            &config,
        ];
        v.extend([
            "--excite",
            excite,
            "--json",
            "--out",
            out_dir.to_str().unwrap(),
        ]);
        v.into_iter().map(String::from).collect::<Vec<_>>()
    };
    let run = |excite: &str| fracaxis(&args(excite).iter().map(String::as_str).collect::<Vec<_>>());
    let o = run("torque");
    assert!(o.status.success(), "{o:?}");
    let j: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    let pts = j["points"].as_array().unwrap();
    assert_eq!(pts.len(), m.points.len());
    for (a, b) in pts.iter().zip(&m.points) {
        assert!(
            (a["p_db"].as_f64().unwrap() - b.p_db).abs() < 1e-9,
            "{a} vs {b:?}"
        );
    }
    for f in ["measured.csv", "measured.svg"] {
        assert!(out_dir.join(f).is_file(), "{f}");
    }
    let o = run("reference");
    assert!(!o.status.success());
    assert!(
        String::from_utf8_lossy(&o.stderr).contains("no excitation found"),
        "{o:?}"
    );
}

/// A torque-excited loop simulated here, outside the project's simulator and servo: the law on
/// the exact ZOH plant, d(t) of the torque plan added to its output (no limit), `delay` whole
/// periods after the hold, the reference held at 0. The estimate gives the closed-form plant.
/// Measured (2026-12-24, debug build): within 0.082 dB and 0.61°, the largest at the lowest
/// line, where M = S·d is smallest beside the fade's transient; the bounds keep twice that.
#[test]
fn a_simulated_torque_excited_loop_gives_its_closed_form_plant() {
    let c = rig::preset("piidd-h.toml");
    let (j, b) = (2.5e-3, 4.0e-3);
    let ts = c.controller.period;
    let (torque, _) = torque_plan(&c);
    for delay in [0usize, 1] {
        let mut law = Law::new(c.controller.gains, ts, c.controller.memory, None).unwrap();
        let zoh = Plant {
            inertia: j,
            damping: b,
        }
        .zoh(ts);
        let mut state = PlantState::default();
        let mut pending = vec![0.0; delay];
        let mut rec = Excitation::default();
        let n = (torque.duration() / ts).round() as usize;
        for k in 0..n {
            let t = k as f64 * ts;
            let m = law.step(-state.position) + torque.sample(t).position;
            rec.t.push(t);
            rec.reference.push(0.0);
            rec.theta.push(state.position);
            rec.torque.push(m);
            pending.push(m);
            let applied = pending.remove(0);
            state = zoh.apply(state, applied);
        }
        let m = measure_reading(&c, &rec, &TORQUE).unwrap();
        for p in coherent(&m) {
            let want = discrete_plant(j, b, ts, delay as u32, p.w);
            let (ddb, dp) = misfit(p.p_db, p.p_deg, want);
            eprintln!(
                "torque d {delay} ω {:8.3}  γ² {:.8}  ΔdB {ddb:+.2e}  Δdeg {dp:+.2e}",
                p.w, p.coherence
            );
            assert!(ddb.abs() < 0.2, "{ddb} dB at {}", p.w);
            assert!(dp.abs() < 1.5, "{dp}° at {}", p.w);
        }
    }
}
