//! The offline path a new user can try without an axis: `fracaxis sim --out` writes its move as a
//! daemon move record, `fracaxis identify --record` reads it and finds the `[plant]` of the
//! configuration that made it; and `fracaxis design` gives every design the gain gate's verdict.

use std::path::PathBuf;
use std::process::{Command, Output};

fn repo(p: &str) -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join(p)
}

fn fracaxis(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_fracaxis"))
        .args(args)
        .output()
        .unwrap()
}

fn ok(out: Output) -> String {
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    String::from_utf8(out.stdout).unwrap()
}

#[test]
fn identify_finds_the_plant_of_the_configuration_sim_ran() {
    let config = repo("config/pid.toml");
    // The [plant] as the file writes it, read here with a TOML parser of its own.
    let table: toml::Table = std::fs::read_to_string(&config).unwrap().parse().unwrap();
    let j = table["plant"]["inertia"].as_float().unwrap();
    let b = table["plant"]["damping"].as_float().unwrap();
    let dir = PathBuf::from(env!("CARGO_TARGET_TMPDIR")).join("sim-identify");
    let _ = std::fs::remove_dir_all(&dir);
    ok(fracaxis(&[
        "sim",
        "--config",
        config.to_str().unwrap(),
        "--out",
        dir.to_str().unwrap(),
    ]));
    let csv = dir.join("pid.csv");
    let text = std::fs::read_to_string(&csv).unwrap();
    assert_eq!(
        text.lines().next().unwrap(),
        "t,theta_ref,theta,e,M,latency_us,saturated,drive_limit,velocity_actual,torque_actual"
    );
    let v: serde_json::Value = serde_json::from_str(&ok(fracaxis(&[
        "identify",
        "--record",
        csv.to_str().unwrap(),
        "--json",
    ])))
    .unwrap();
    let (jf, bf) = (
        v["inertia"].as_f64().unwrap(),
        v["damping"].as_f64().unwrap(),
    );
    // The ideal simulation is exact (no noise, no quantisation) and identify's model is the same
    // ZOH physics: only rounding separates them.
    assert!(((jf - j) / j).abs() < 1e-9, "J {jf} vs the config's {j}");
    assert!(((bf - b) / b).abs() < 1e-9, "B {bf} vs the config's {b}");
    // 2 s at 6 ms: the sim's horizon over the period, plus the sample at t = 0.
    assert_eq!(v["samples"].as_u64().unwrap(), 334);
}

fn design(args: &[&str]) -> (Output, serde_json::Value) {
    let pid = repo("config/pid.toml");
    let out = fracaxis(
        &[
            &["design", "--config", pid.to_str().unwrap(), "--json"][..],
            args,
        ]
        .concat(),
    );
    let v = serde_json::from_slice(&out.stdout).unwrap_or_default();
    (out, v)
}

#[test]
fn every_design_carries_the_gates_verdict() {
    // A 45° margin at 49 rad/s with r = 30 and ρ = 4 (near what `design --phase-margin 45` gave
    // with r = 30): C_H and C_L are stable as sampled but with M_s ≈ 3.4 and 2.5, which
    // [safety].max_sensitivity (2 by default) refuses — they were printed "stable" alone.
    let (out, v) = design(&[
        "--crossover",
        "49",
        "--phase-margin",
        "45",
        "--corner-ratio",
        "30",
        "--rho",
        "4",
    ]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let runs = v["runs"].as_array().unwrap();
    assert_eq!(runs.len(), 3);
    for r in runs {
        let ms = r["sampled"]["ms"].as_f64().unwrap();
        let stable = r["sampled"]["stable"].as_bool().unwrap();
        let admitted = r["gate"]["admitted"].as_bool().unwrap();
        assert_eq!(admitted, stable && ms <= 2.0, "{r}");
    }
    assert!(runs.iter().any(|r| r["gate"]["admitted"] == false), "{v}");
    // Without --crossover, every design it gives is admitted (M_s within 2, stable).
    let (out, v) = design(&["--phase-margin", "45"]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    for r in v["runs"].as_array().unwrap() {
        assert_eq!(r["gate"]["admitted"], true, "{r}");
        assert!(r["sampled"]["ms"].as_f64().unwrap() <= 2.0, "{r}");
    }
}

#[test]
fn design_writes_what_it_says_or_fails() {
    let base = PathBuf::from(env!("CARGO_TARGET_TMPDIR"));
    // The help's and the README's example: three files.
    let dir = base.join("design-example");
    let _ = std::fs::remove_dir_all(&dir);
    let (out, v) = design(&[
        "--crossover",
        "35",
        "--phase-margin",
        "60",
        "--out",
        dir.to_str().unwrap(),
    ]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    for f in ["pid.toml", "piidd-h.toml", "piidd-l.toml"] {
        assert!(dir.join(f).exists(), "{f}");
    }
    assert_eq!(v["written"].as_array().unwrap().len(), 3);
    // ρ = 4 asked where ρ_max ≈ 3.04 (r = 30): only pid.toml, exit 1, saying so.
    let dir = base.join("design-rho");
    let _ = std::fs::remove_dir_all(&dir);
    let (out, _) = design(&[
        "--crossover",
        "35",
        "--phase-margin",
        "60",
        "--corner-ratio",
        "30",
        "--rho",
        "4",
        "--out",
        dir.to_str().unwrap(),
    ]);
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(1), "{err}");
    assert!(
        err.contains("NOT written") && err.contains("piidd-h.toml"),
        "{err}"
    );
    assert!(dir.join("pid.toml").exists() && !dir.join("piidd-h.toml").exists());
}
