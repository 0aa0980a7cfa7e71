//! The command-line contracts of DESIGN.md, exercised through the real binary.

use std::path::PathBuf;
use std::process::{Command, Output};

fn fracaxis(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_fracaxis"))
        .args(args)
        .output()
        .expect("runs")
}

fn preset(name: &str) -> String {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("config")
        .join(name)
        .display()
        .to_string()
}

fn json(out: &Output) -> serde_json::Value {
    assert!(
        out.status.success(),
        "stderr: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    serde_json::from_slice(&out.stdout).expect("one JSON object on stdout")
}

#[test]
fn tune_json_gives_table_1_and_the_corners() {
    let v = json(&fracaxis(&[
        "tune", "--kp", "0.25", "--ki", "0.005", "--kd", "0.035", "--rho", "4", "--json",
    ]));
    let two_digits = |x: f64, want: f64| (x - want).abs() <= 0.05 * want.abs();
    assert!(two_digits(v["kp"].as_f64().unwrap(), 0.33));
    assert!(two_digits(v["khi"].as_f64().unwrap(), 0.093));
    assert!(two_digits(v["khd"].as_f64().unwrap(), 0.25));
    let corners: Vec<f64> = v["corners"]
        .as_array()
        .unwrap()
        .iter()
        .map(|c| c.as_f64().unwrap())
        .collect();
    // The paper: ω'_c = 5·10⁻³, 8.04·10⁻², 1.78, 28.5 rad/s.
    for (got, want) in corners.iter().zip([5e-3, 8.04e-2, 1.78, 28.5]) {
        assert!((got - want).abs() <= 0.01 * want, "{got} vs {want}");
    }
    assert!((v["rho_max"].as_f64().unwrap() - 18.85).abs() < 0.01);
}

#[test]
fn tune_refuses_rho_outside_the_range_and_states_the_bound() {
    for rho in ["50", "200", "355.1", "1", "0.5"] {
        let out = fracaxis(&[
            "tune", "--kp", "0.25", "--ki", "0.005", "--kd", "0.035", "--rho", rho,
        ]);
        assert!(!out.status.success(), "rho {rho} accepted");
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(err.contains("18.84"), "rho {rho}: {err}");
    }
}

#[test]
fn tune_refuses_complex_pid_zeros() {
    let out = fracaxis(&[
        "tune", "--kp", "0.01", "--ki", "0.5", "--kd", "0.5", "--rho", "2",
    ]);
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("complex"));
}

#[test]
fn sim_json_has_the_contract_keys_and_writes_plots() {
    let dir = std::env::temp_dir().join(format!("fracaxis-cli-sim-{}", std::process::id()));
    let v = json(&fracaxis(&[
        "sim",
        "--config",
        &preset("pid.toml"),
        "--json",
        "--out",
        dir.to_str().unwrap(),
    ]));
    for key in ["e_max", "e_mean", "m_max", "e_c"] {
        assert!(v[key].as_f64().unwrap() > 0.0, "{key}");
    }
    assert_eq!(v["gains"]["kp"].as_f64(), Some(0.25));
    assert!(dir.join("sim.svg").exists() && dir.join("pid.csv").exists());
    let csv = std::fs::read_to_string(dir.join("pid.csv")).unwrap();
    assert_eq!(csv.lines().count(), 1 + 334, "header and k = 0 … 333");
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn bode_json_gives_the_pid_crossover_and_margin() {
    let v = json(&fracaxis(&[
        "bode",
        "--config",
        &preset("pid.toml"),
        "--json",
    ]));
    assert!((v["crossover"].as_f64().unwrap() - 34.3).abs() < 0.1);
    assert!((v["phase_margin"].as_f64().unwrap() - 80.6).abs() < 0.1);
    assert!((v["bandwidth"].as_f64().unwrap() - 39.4).abs() < 0.2);
}

#[test]
fn stability_json_of_the_paper_ch_loop() {
    let v = json(&fracaxis(&[
        "stability",
        "--config",
        &preset("piidd-h.toml"),
        "--json",
    ]));
    assert_eq!(v["stable"], true);
    let roots = v["roots"].as_array().unwrap();
    assert_eq!(roots.len(), 6);
    let regions: Vec<&str> = roots
        .iter()
        .map(|r| r["region"].as_str().unwrap())
        .collect();
    assert_eq!(regions.iter().filter(|r| **r == "under-damped").count(), 2);
    assert_eq!(regions.iter().filter(|r| **r == "ultra-damped").count(), 4);
}

#[test]
fn a_config_error_names_file_line_and_key_with_a_nonzero_exit() {
    let dir = std::env::temp_dir().join(format!("fracaxis-cli-bad-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let bad = dir.join("bad.toml");
    let text = std::fs::read_to_string(preset("pid.toml"))
        .unwrap()
        .replace("kd = 0.035", "kd = 0.035\nkx = 1.0");
    std::fs::write(&bad, text).unwrap();
    let out = fracaxis(&["sim", "--config", bad.to_str().unwrap(), "--json"]);
    assert!(!out.status.success());
    assert!(out.stdout.is_empty(), "nothing on stdout on error");
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("bad.toml:14") && err.contains("kx"), "{err}");
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn step_json_on_the_paper_configs_shows_the_fractional_loops_readier() {
    let dir = std::env::temp_dir().join(format!("fracaxis-cli-step-{}", std::process::id()));
    let (pid, h, l) = (
        preset("pid.toml"),
        preset("piidd-h.toml"),
        preset("piidd-l.toml"),
    );
    let v = json(&fracaxis(&[
        "step",
        "--config",
        &pid,
        "--config",
        &h,
        "--config",
        &l,
        "--json",
        "--out",
        dir.to_str().unwrap(),
    ]));
    let runs = v["runs"]
        .as_array()
        .expect("{\"runs\":[…]} for several configs");
    assert_eq!(runs.len(), 3);
    let labels: Vec<&str> = runs.iter().map(|r| r["label"].as_str().unwrap()).collect();
    assert_eq!(labels, ["pid", "piidd-h", "piidd-l"]);
    for r in runs {
        for key in ["overshoot_pct", "rise_s", "settling_s", "peak_s"] {
            assert!(r[key].as_f64().unwrap() > 0.0, "{key} in {r}");
        }
        let (rise, peak, settle) = (
            r["rise_s"].as_f64().unwrap(),
            r["peak_s"].as_f64().unwrap(),
            r["settling_s"].as_f64().unwrap(),
        );
        assert!(rise < peak && peak < settle, "{r}");
    }
    // The paper (Section 7.1, Fig. 7): both PII½DD½ loops are readier than the PID.
    let rise = |i: usize| runs[i]["rise_s"].as_f64().unwrap();
    assert!(rise(1) < rise(0) && rise(2) < rise(0));
    assert!(dir.join("step.svg").exists());
    let csv = std::fs::read_to_string(dir.join("step.csv")).unwrap();
    assert!(csv.starts_with("t_s,y_pid,y_piidd-h,y_piidd-l\n"));
    assert_eq!(csv.lines().count(), 1 + 1001);
    std::fs::remove_dir_all(&dir).ok();

    let one = json(&fracaxis(&["step", "--config", &h, "--json"]));
    assert_eq!(one["label"], "piidd-h");
    assert!(one["overshoot_pct"].as_f64().unwrap() > 0.0);
}
