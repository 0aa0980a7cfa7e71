//! `fracaxis design`: the PID it writes, checked on a sampled loop computed here from the plant's
//! zero-order-hold closed form (not the project's `SampledLoop`), and the written configurations
//! accepted by `sim` and by `stability --check` (the daemon's gain gate); the same check refuses
//! a written design made unstable and one with too little margin (M_s above the gate's limit).

use std::path::PathBuf;
use std::process::Command;

use num_complex::Complex64;

const J: f64 = 1.04e-3;
const B: f64 = 1.45e-3;
const TS: f64 = 0.006;

/// L(e^{jωT_s}) of the PID as the law discretises it on the ZOH of 1/(s(Js + B)):
/// G(z) = (1/J)[T_s/(a(z − 1)) − 1/a² + (z − 1)/(a²(z − φ))], a = B/J, φ = e^{−aT_s}.
fn open_loop(kp: f64, ki: f64, kd: f64, w: f64) -> Complex64 {
    let z = Complex64::from_polar(1.0, w * TS);
    let a = B / J;
    let phi = (-a * TS).exp();
    let g = (TS / (a * (z - 1.0)) - 1.0 / (a * a) + (z - 1.0) / (a * a * (z - phi))) / J;
    let x = 1.0 / z;
    let c = kp + kd * (1.0 - x) / TS + ki * TS / (1.0 - x);
    c * g
}

/// The 0 dB crossover (the only one on a scan up to π/T_s) and the phase margin, degrees.
fn crossover(kp: f64, ki: f64, kd: f64) -> (f64, f64) {
    let f = |w: f64| open_loop(kp, ki, kd, w).norm().ln();
    let n = 4000;
    let wn = std::f64::consts::PI / TS;
    let grid: Vec<f64> = (0..=n)
        .map(|i| wn * 1e-4 * 1e4f64.powf(i as f64 / n as f64))
        .collect();
    let mut found = Vec::new();
    for p in grid.windows(2) {
        if (f(p[0]) >= 0.0) != (f(p[1]) >= 0.0) {
            let (mut lo, mut hi) = (p[0], p[1]);
            for _ in 0..100 {
                let m = 0.5 * (lo + hi);
                if (f(m) >= 0.0) == (f(lo) >= 0.0) {
                    lo = m;
                } else {
                    hi = m;
                }
            }
            found.push(0.5 * (lo + hi));
        }
    }
    assert_eq!(found.len(), 1, "crossovers {found:?}");
    let wc = found[0];
    let pm = 180.0 + open_loop(kp, ki, kd, wc).arg().to_degrees();
    (wc, pm)
}

fn design(args: &[&str]) -> serde_json::Value {
    design_on("config/pid.toml", args)
}

fn design_on(config: &str, args: &[&str]) -> serde_json::Value {
    let cfg = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join(config);
    let out = Command::new(env!("CARGO_BIN_EXE_fracaxis"))
        .args(["design", "--config", cfg.to_str().unwrap(), "--json"])
        .args(args)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    serde_json::from_slice(&out.stdout).unwrap()
}

fn pid_of(v: &serde_json::Value) -> (f64, f64, f64) {
    let g = &v["runs"][0]["gains"];
    assert_eq!(g["law"], "pid");
    (
        g["kp"].as_f64().unwrap(),
        g["ki"].as_f64().unwrap(),
        g["kd"].as_f64().unwrap(),
    )
}

#[test]
fn the_designed_pid_crosses_where_asked_with_the_margin_asked() {
    for (w, p, r) in [(35.0, 60.0, 30.0), (50.0, 45.0, 10.0), (20.0, 70.0, 100.0)] {
        let v = design(&[
            "--crossover",
            &w.to_string(),
            "--phase-margin",
            &p.to_string(),
            "--corner-ratio",
            &r.to_string(),
        ]);
        let (kp, ki, kd) = pid_of(&v);
        let (wc, pm) = crossover(kp, ki, kd);
        assert!((wc - w).abs() < 1e-6 * w, "crossover {wc} asked {w}");
        assert!((pm - p).abs() < 1e-6, "phase margin {pm} asked {p}");
        assert!((ki / kp - w / r).abs() < 1e-9 * w);
        let sampled = &v["runs"][0]["sampled"];
        assert!((sampled["phase_margin"].as_f64().unwrap() - p).abs() < 1e-3);
        assert_eq!(sampled["stable"], true);
    }
}

#[test]
fn the_papers_pid_is_found_again_from_its_own_crossover_and_margin() {
    // The paper's PID (0.25, 0.005, 0.035): its sampled crossover, margin and K_p/K_i ratio from
    // the closed form here; designing for them must give those gains back.
    let (wc, pm) = crossover(0.25, 0.005, 0.035);
    let r = wc / (0.005 / 0.25);
    let v = design(&[
        "--crossover",
        &wc.to_string(),
        "--phase-margin",
        &pm.to_string(),
        "--corner-ratio",
        &r.to_string(),
    ]);
    let (kp, ki, kd) = pid_of(&v);
    for (got, want) in [(kp, 0.25), (ki, 0.005), (kd, 0.035)] {
        assert!((got - want).abs() < 1e-6 * want, "{got} vs {want}");
    }
}

/// The automatic crossover judges a crossover as the explicit path does: where ρ = 4 is refused
/// it falls back to the largest admitted ρ. On config/pid-notch.toml (notch and low-pass lag)
/// ρ = 4 is refused at every useful crossover; the explicit path at 20 rad/s designs three
/// admitted controllers (with a smaller ρ), so "the fastest admissible" must lie at 20 rad/s or
/// above — the scan that kept ρ = 4 fixed landed at 1.35 rad/s, 15 times below the fallback's.
#[test]
fn the_automatic_crossover_falls_back_to_a_smaller_rho_as_the_explicit_path_does() {
    let admitted = |v: &serde_json::Value| {
        let runs = v["runs"].as_array().unwrap();
        runs.len() == 3 && runs.iter().all(|r| r["gate"]["admitted"] == true)
    };
    let explicit = design_on("config/pid-notch.toml", &["--crossover", "20"]);
    assert!(admitted(&explicit), "{explicit}");
    assert!(explicit["rho"].as_f64().unwrap() < 4.0, "{explicit}");
    let auto = design_on("config/pid-notch.toml", &[]);
    let wc = auto["crossover"].as_f64().unwrap();
    assert!(
        wc >= 20.0,
        "automatic crossover {wc} rad/s below an admissible 20 rad/s: {auto}"
    );
    assert!(admitted(&auto), "{auto}");
    // The explicit path at the automatic crossover gives the same PID and ρ.
    let again = design_on("config/pid-notch.toml", &["--crossover", &wc.to_string()]);
    assert!(admitted(&again), "{again}");
    assert_eq!(again["rho"], auto["rho"]);
    let (kp, _, kd) = pid_of(&auto);
    let (kp2, _, kd2) = pid_of(&again);
    assert!((kp - kp2).abs() < 1e-9 * kp && (kd - kd2).abs() < 1e-9 * kd.max(1e-12));
    // Where ρ = 4 costs less than a factor 2 of crossover it is kept: the paper's plant without
    // a filter (docs/tuning.md's example) keeps ρ = 4 though ρ = 1.15 would cross faster.
    let paper = design(&["--phase-margin", "60"]);
    assert_eq!(paper["rho"].as_f64(), Some(4.0), "{paper}");
    assert!(paper["rho_choice"].is_null(), "{paper}");
}

/// `stability --check --json` on `path`: the exit status and the gate's verdict in the JSON.
fn check(path: &std::path::Path) -> (bool, serde_json::Value, String) {
    let out = Command::new(env!("CARGO_BIN_EXE_fracaxis"))
        .args(["stability", "--check", "--json", "--config"])
        .arg(path)
        .output()
        .unwrap();
    let v: serde_json::Value = serde_json::from_slice(&out.stdout)
        .unwrap_or_else(|e| panic!("{e}: {}", String::from_utf8_lossy(&out.stderr)));
    (
        out.status.success(),
        v,
        String::from_utf8_lossy(&out.stderr).into_owned(),
    )
}

#[test]
fn the_written_configs_run_in_sim_and_the_gate_judges_them_by_their_figures() {
    let dir = PathBuf::from(env!("CARGO_TARGET_TMPDIR")).join("design-out");
    let _ = std::fs::remove_dir_all(&dir);
    let v = design(&["--out", dir.to_str().unwrap()]);
    for (i, f) in ["pid.toml", "piidd-h.toml", "piidd-l.toml"]
        .iter()
        .enumerate()
    {
        let path = dir.join(f);
        let out = Command::new(env!("CARGO_BIN_EXE_fracaxis"))
            .args(["sim", "--config", path.to_str().unwrap(), "--json"])
            .output()
            .unwrap();
        assert!(
            out.status.success(),
            "sim {f}: {}",
            String::from_utf8_lossy(&out.stderr)
        );
        let s: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
        assert_eq!(s["gains"], v["runs"][i]["gains"], "{f}");
        assert!(s["e_max"].as_f64().unwrap().is_finite());
        // The gate's verdict, held to the figures it is made of: admitted exactly when both
        // loops are stable and M_s ≤ [safety].max_sensitivity (2), with the M_s that design
        // itself reported for the file. Which of the three the gate admits follows from those
        // figures alone; the designed PID (50°, M_s ≈ 1.26) must be admitted.
        let (ok, g, stderr) = check(&path);
        let ms = g["sampled"]["ms"].as_f64().unwrap();
        let designed_ms = v["runs"][i]["sampled"]["ms"].as_f64().unwrap();
        assert!(
            (ms - designed_ms).abs() < 1e-9 * ms,
            "{f}: {ms} against {designed_ms}"
        );
        let admissible = g["stable"] == true && g["sampled"]["stable"] == true && ms <= 2.0;
        assert_eq!(ok, admissible, "stability --check {f}: {stderr}");
        assert_eq!(g["gate"]["admitted"], admissible, "{f}");
        assert_eq!(stderr.is_empty(), admissible, "{f}: {stderr}");
        if *f == "pid.toml" {
            assert!(ok && ms < 1.3, "{f}: M_s {ms}: {stderr}");
        }
        let text = std::fs::read_to_string(&path).unwrap();
        assert!(
            text.contains("[plant]") && text.contains("[trajectory]") && text.contains("[drive]")
        );
    }
}

#[test]
fn the_check_refuses_an_unstable_design_and_one_with_too_little_margin() {
    let dir = PathBuf::from(env!("CARGO_TARGET_TMPDIR")).join("design-refused");
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    // 20° of phase margin: stable, but M_s ≥ 1/(2 sin(PM/2)) = 2.88 > the gate's 2.
    let low = dir.join("low-margin");
    design(&[
        "--crossover",
        "35",
        "--phase-margin",
        "20",
        "--out",
        low.to_str().unwrap(),
    ]);
    let (ok, g, stderr) = check(&low.join("pid.toml"));
    assert!(!ok, "a 20° design passed --check: {g}");
    assert_eq!(g["sampled"]["stable"], true);
    let ms = g["sampled"]["ms"].as_f64().unwrap();
    assert!(
        ms > 1.0 / (2.0 * 10f64.to_radians().sin()) - 1e-6,
        "M_s {ms}"
    );
    assert_eq!(g["gate"]["admitted"], false);
    assert!(!stderr.is_empty());
    // The default design with its gains 200 times higher: stable in the continuous ideal (a PID
    // on this plant is, for any positive gains with K_p(B + K_d) > J K_i), unstable as sampled at
    // 6 ms.
    let base = dir.join("base");
    design(&["--out", base.to_str().unwrap()]);
    let text = std::fs::read_to_string(base.join("pid.toml")).unwrap();
    let hot: String = text
        .lines()
        .map(|l| {
            for key in ["kp", "ki", "kd"] {
                if let Some(rest) = l.strip_prefix(&format!("{key} = ")) {
                    // The value, before the unit comment the preset's line carries on.
                    let x: f64 = rest.split('#').next().unwrap().trim().parse().unwrap();
                    return format!("{key} = {}\n", 200.0 * x);
                }
            }
            format!("{l}\n")
        })
        .collect();
    assert_ne!(hot, text);
    let bad = dir.join("hot.toml");
    std::fs::write(&bad, hot).unwrap();
    let (ok, g, stderr) = check(&bad);
    assert!(!ok, "{g}");
    assert_eq!(g["stable"], true);
    assert_eq!(g["sampled"]["stable"], false);
    assert!(g["sampled"]["unstable_poles"].as_u64().unwrap() >= 1);
    assert_eq!(g["gate"]["admitted"], false);
    assert!(!stderr.is_empty());
}

/// config/two-mass.toml's resonance from its own numbers, by hand: √(k(1/J_m + 1/J_l))/2π with
/// J_m = J − J_l (the file's values, not the code's).
fn two_mass_resonance_hz() -> f64 {
    let (j, jl, k): (f64, f64, f64) = (1.04e-3, 0.74e-3, 190.0);
    (k * (1.0 / (j - jl) + 1.0 / jl)).sqrt() / (2.0 * std::f64::consts::PI)
}

#[test]
fn design_adds_a_notch_at_the_two_mass_resonance_that_lowers_ms_and_the_gate_admits() {
    let dir = PathBuf::from(env!("CARGO_TARGET_TMPDIR")).join("design-notch");
    let _ = std::fs::remove_dir_all(&dir);
    let v = design_on(
        "config/two-mass.toml",
        &["--crossover", "35", "--out", dir.to_str().unwrap()],
    );
    let n = &v["notch"];
    assert_eq!(n["added"], true, "{v}");
    let fr = two_mass_resonance_hz();
    let f = n["frequency"].as_f64().unwrap();
    assert!(
        (f - fr).abs() < 0.01 * fr,
        "notch {f} Hz, resonance {fr} Hz"
    );
    let depth = n["depth"].as_f64().unwrap();
    assert!((-40.0..=-3.0).contains(&depth), "depth {depth} dB");
    // The PID designed with the notch: its M_s lower with the notch than without, on the same gains.
    let pid = &v["runs"][0];
    assert_eq!(pid["config"], "pid");
    let with = pid["sampled"]["ms"].as_f64().unwrap();
    let without = pid["sampled_without_notch"]["ms"].as_f64().unwrap();
    assert!(
        with < without,
        "M_s {with} with the notch, {without} without"
    );
    // The written config carries the notch, and the daemon's gate admits it.
    let written = dir.join("pid.toml");
    let text = std::fs::read_to_string(&written).unwrap();
    let table: toml::Table = toml::from_str(&text).unwrap();
    let notch = &table["controller"]["filter"]["notch"][0];
    assert!(
        (notch["frequency"].as_float().unwrap() - fr).abs() < 0.01 * fr,
        "{text}"
    );
    let (ok, report, err) = check(&written);
    assert!(ok, "gate refused {}: {err} {report}", written.display());
    // Without the notch written, the same gains give the gate a larger M_s (the gate's own figure).
    let mut bare = table.clone();
    bare["controller"]
        .as_table_mut()
        .unwrap()
        .remove("filter")
        .unwrap();
    let bare_path = dir.join("pid-without-notch.toml");
    std::fs::write(&bare_path, toml::to_string(&bare).unwrap()).unwrap();
    let (_, bare_report, _) = check(&bare_path);
    let ms = |r: &serde_json::Value| -> f64 {
        r.pointer("/sampled/ms")
            .and_then(|x| x.as_f64())
            .unwrap_or_else(|| panic!("no sampled M_s in {r}"))
    };
    assert!(ms(&report) < ms(&bare_report), "{report} vs {bare_report}");
}

#[test]
fn design_adds_no_notch_on_a_rigid_plant() {
    let v = design(&["--crossover", "35"]);
    assert_eq!(v["notch"]["added"], false, "{v}");
    assert!(v["notch"]["why"].as_str().unwrap().contains("rigid"), "{v}");
    assert!(v["runs"][0]["sampled_without_notch"].is_null(), "{v}");
}
