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

/// The paper's C_H preset without its `[plant]` table, in a fresh directory.
fn controller_only(tag: &str) -> (PathBuf, PathBuf) {
    let dir = std::env::temp_dir().join(format!("fracaxis-cli-{tag}-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let text = std::fs::read_to_string(preset("piidd-h.toml")).unwrap();
    let start = text.find("[plant]").unwrap();
    let end = start + text[start..].find("[controller]").unwrap();
    let file = dir.join("ctrl.toml");
    std::fs::write(&file, format!("{}{}", &text[..start], &text[end..])).unwrap();
    (dir, file)
}

#[test]
fn bode_without_a_plant_gives_the_controller_only_and_the_loop_commands_refuse() {
    let (dir, file) = controller_only("noplant");
    let out_dir = dir.join("out");
    let out = fracaxis(&[
        "bode",
        "--config",
        file.to_str().unwrap(),
        "--out",
        out_dir.to_str().unwrap(),
    ]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(text.contains("need [plant]"), "{text}");
    assert!(out_dir.join("controller.svg").exists());
    assert!(!out_dir.join("closed-loop.svg").exists());
    let csv = std::fs::read_to_string(out_dir.join("ctrl-bode.csv")).unwrap();
    assert!(
        csv.starts_with("w_rad_s,controller_db,controller_deg\n"),
        "{csv}"
    );
    let v = json(&fracaxis(&[
        "bode",
        "--config",
        file.to_str().unwrap(),
        "--json",
    ]));
    assert!(v["crossover"].is_null() && v["note"].as_str().unwrap().contains("[plant]"));
    for cmd in ["sim", "stability"] {
        let out = fracaxis(&[cmd, "--config", file.to_str().unwrap()]);
        assert!(!out.status.success(), "{cmd} ran without [plant]");
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(err.contains("[plant]"), "{cmd}: {err}");
    }
    std::fs::remove_dir_all(&dir).ok();
}

/// What every figure must be: smooth curves, decades written 10ⁿ on its log axis, no tick label
/// reading minus zero, every legend beside (clear of) every plotting area.
fn check_svg(path: &std::path::Path, log_axis: bool) -> String {
    let svg = std::fs::read_to_string(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    let attr = |tag: &str, name: &str| -> f64 {
        let at = tag.find(&format!(" {name}=\"")).unwrap() + name.len() + 3;
        tag[at..].split('"').next().unwrap().parse().unwrap()
    };
    let rects = |class: &str| -> Vec<(f64, f64, f64, f64)> {
        svg.split("<rect")
            .filter(|t| t.starts_with(&format!(" class=\"{class}\"")))
            .map(|t| {
                let t = t.split('>').next().unwrap();
                (
                    attr(t, "x"),
                    attr(t, "y"),
                    attr(t, "width"),
                    attr(t, "height"),
                )
            })
            .collect()
    };
    let (plots, legends) = (rects("plot-area"), rects("legend"));
    assert!(
        !plots.is_empty() && !legends.is_empty(),
        "{}",
        path.display()
    );
    for l in &legends {
        for p in &plots {
            let apart =
                l.0 >= p.0 + p.2 || l.0 + l.2 <= p.0 || l.1 >= p.1 + p.3 || l.1 + l.3 <= p.1;
            assert!(apart, "{}: legend {l:?} over plot {p:?}", path.display());
        }
    }
    let coords: Vec<&str> = svg
        .split(" points=\"")
        .skip(1)
        .flat_map(|p| p.split('"').next().unwrap().split([' ', ',']))
        .collect();
    let fractional = coords.iter().filter(|c| c.contains('.')).count();
    assert!(
        coords.is_empty() || fractional * 2 > coords.len(),
        "{}: {fractional} of {} coordinates fractional",
        path.display(),
        coords.len()
    );
    let ticks: Vec<&str> = svg
        .split("class=\"tick\"")
        .skip(1)
        .chain(svg.split("class=\"ring\"").skip(1))
        .map(|t| t.split('>').nth(1).unwrap().split('<').next().unwrap())
        .collect();
    for t in &ticks {
        let digits = t.trim_start_matches(['−', '-']);
        let zero = !digits.is_empty() && digits.chars().all(|c| c == '0' || c == '.');
        assert!(
            !(zero && digits.len() < t.len()),
            "{}: tick {t:?}",
            path.display()
        );
    }
    if log_axis {
        assert!(
            ticks.iter().any(|t| t.starts_with("10")
                && t.chars().nth(2).is_some_and(|c| "⁰¹²³⁴⁵⁶⁷⁸⁹⁻".contains(c))),
            "{}: no 10ⁿ tick in {ticks:?}",
            path.display()
        );
        assert!(!ticks.iter().any(|t| t.contains('e')), "{ticks:?}");
    }
    svg
}

fn out_dir(tag: &str) -> PathBuf {
    std::env::temp_dir().join(format!("fracaxis-cli-{tag}-{}", std::process::id()))
}

#[test]
fn stability_out_writes_the_sigma_map_with_the_roots() {
    let dir = out_dir("fig3");
    let out = fracaxis(&[
        "stability",
        "--config",
        &preset("piidd-h.toml"),
        "--out",
        dir.to_str().unwrap(),
    ]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let svg = check_svg(&dir.join("sigma-map.svg"), false);
    assert!(
        svg.contains("PII½DD½ C_H (6 roots)"),
        "legend from the config's label"
    );
    assert_eq!(
        svg.matches("class=\"root\"").count(),
        6 + 1,
        "six roots and the legend's"
    );
    for region in [
        "unstable",
        "under-damped",
        "over-damped",
        "hyper-damped",
        "ultra-damped",
    ] {
        assert!(svg.contains(region), "{region}");
    }
    let csv = std::fs::read_to_string(dir.join("sigma-map.csv")).unwrap();
    let rows: Vec<&str> = csv.lines().skip(1).collect();
    assert_eq!(rows.len(), 6);
    // docs/paper.md (Matignon): one pair at |arg σ| = 70.2°, four roots on the negative real axis.
    assert_eq!(
        rows.iter().filter(|r| r.ends_with(",under-damped")).count(),
        2
    );
    assert_eq!(
        rows.iter().filter(|r| r.ends_with(",ultra-damped")).count(),
        4
    );
    let arg: f64 = rows[0].split(',').nth(5).unwrap().parse().unwrap();
    assert!((arg.abs() - 70.2).abs() < 0.05, "{arg}");
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn tune_out_writes_fig_4_with_the_corners_of_the_reading_notes() {
    let dir = out_dir("fig4");
    let v = json(&fracaxis(&[
        "tune",
        "--kp",
        "0.25",
        "--ki",
        "0.005",
        "--kd",
        "0.035",
        "--rho",
        "4",
        "--json",
        "--out",
        dir.to_str().unwrap(),
    ]));
    assert!(
        v.get("runs").is_none() && v["kp"].is_f64(),
        "one ρ: one object, {v}"
    );
    let svg = check_svg(&dir.join("rho-rule.svg"), true);
    for label in [
        "PID, exact",
        "PID, asymptotic",
        "PII½DD½ C_H, asymptotic",
        "PII½DD½ C_L, exact",
        "ω'_c4",
        "ω_c1",
    ] {
        assert!(svg.contains(label), "{label}");
    }
    let corners = std::fs::read_to_string(dir.join("rho-rule-corners.csv")).unwrap();
    let got: Vec<f64> = corners
        .lines()
        .skip(1)
        .map(|l| l.split(',').nth(1).unwrap().parse().unwrap())
        .collect();
    // docs/paper.md: ω_c1 = 0.02006, ω_c2 = 7.123; the paper: ω'_c = 5·10⁻³, 8.04·10⁻², 1.78, 28.5.
    for (g, want) in got.iter().zip([0.02006, 7.123, 5e-3, 8.04e-2, 1.78, 28.5]) {
        assert!((g - want).abs() <= 0.01 * want, "{g} vs {want}");
    }
    // Between the PID's corners its asymptote is flat at K_i/ω_c1 = K_d·ω_c2 (docs/paper.md's ω_c2).
    let csv = std::fs::read_to_string(dir.join("rho-rule.csv")).unwrap();
    let mid = csv
        .lines()
        .skip(1)
        .map(|l| {
            l.split(',')
                .map(|x| x.parse::<f64>().unwrap())
                .collect::<Vec<_>>()
        })
        .find(|r| r[0] > 0.378)
        .unwrap();
    assert!(
        (mid[2] - 20.0 * (0.035f64 * 7.123).log10()).abs() < 0.01,
        "{mid:?}"
    );
    // The exact PID magnitude lies on or above its asymptote's minimum, within 3 dB of it there.
    assert!(mid[1] >= mid[2] && mid[1] - mid[2] < 3.0, "{mid:?}");
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn tune_with_a_list_of_rho_gives_runs_and_fig_8_and_refuses_a_rho_beyond_rho_max() {
    let dir = out_dir("fig8");
    let v = json(&fracaxis(&[
        "tune",
        "--kp",
        "0.25",
        "--ki",
        "0.005",
        "--kd",
        "0.035",
        "--rho",
        "1.5,4,10,18",
        "--json",
        "--out",
        dir.to_str().unwrap(),
    ]));
    let runs = v["runs"].as_array().unwrap();
    assert_eq!(runs.len(), 4);
    assert_eq!(runs[1]["rho"].as_f64(), Some(4.0));
    assert!((runs[1]["corners"][3].as_f64().unwrap() - 28.5).abs() < 0.3);
    let svg = check_svg(&dir.join("rho-family.svg"), true);
    for rho in ["1.5", "4", "10", "18"] {
        assert!(
            svg.contains(&format!("PII½DD½ C_H, ρ = {rho}<")),
            "ρ = {rho}"
        );
    }
    let csv = std::fs::read_to_string(dir.join("rho-family.csv")).unwrap();
    assert!(
        csv.starts_with("w_rad_s,pid_db,pid_deg,rho_1.5_db,rho_1.5_deg,"),
        "{csv:.80}"
    );
    let out = fracaxis(&[
        "tune", "--kp", "0.25", "--ki", "0.005", "--kd", "0.035", "--rho", "4,50",
    ]);
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("18.84"));
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn bode_and_sim_figures_are_labelled_by_law_and_criterion_and_figs_2_and_9_need_no_plant() {
    let dir = out_dir("labels");
    let all = ["pid.toml", "piidd-h.toml", "piidd-l.toml"].map(preset);
    let mut args = vec!["bode".to_string()];
    for c in &all {
        args.extend(["--config".to_string(), c.clone()]);
    }
    args.extend(["--out".into(), dir.join("bode").display().to_string()]);
    let args: Vec<&str> = args.iter().map(String::as_str).collect();
    assert!(fracaxis(&args).status.success());
    for f in ["controller.svg", "closed-loop.svg"] {
        let svg = check_svg(&dir.join("bode").join(f), true);
        for label in [">PID<", ">PII½DD½ C_H<", ">PII½DD½ C_L<"] {
            assert!(svg.contains(label), "{f}: {label}");
        }
        assert!(!svg.contains(">piidd-h<"), "{f}: a file name as a legend");
    }
    let sim_dir = dir.join("sim");
    let out = fracaxis(&[
        "sim",
        "--config",
        &all[1],
        "--out",
        sim_dir.to_str().unwrap(),
    ]);
    assert!(out.status.success());
    let svg = check_svg(&sim_dir.join("sim.svg"), false);
    assert!(svg.contains(">PII½DD½ C_H<") && svg.contains("Trapezoidal move 80 rad"));
    let figs = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("config/figures");
    for (fig, files) in [
        (
            "fig2",
            ["fig2-pid.toml", "fig2-piidd.toml", "fig2-pilambdadmu.toml"],
        ),
        (
            "fig9",
            [
                "fig9-half-zero.toml",
                "fig9-two-half-zeros.toml",
                "fig9-zero.toml",
            ],
        ),
    ] {
        let mut args = vec!["bode".to_string()];
        for f in files {
            args.extend(["--config".to_string(), figs.join(f).display().to_string()]);
        }
        args.extend(["--out".into(), dir.join(fig).display().to_string()]);
        let args: Vec<&str> = args.iter().map(String::as_str).collect();
        let out = fracaxis(&args);
        assert!(
            out.status.success(),
            "{fig}: {}",
            String::from_utf8_lossy(&out.stderr)
        );
        check_svg(&dir.join(fig).join("controller.svg"), true);
    }
    // Fig. 9, two decades above the 100 rad/s corner: the zero and the two half-zeros rise at
    // +20 dB/dec, the half-zero at +10 dB/dec; the two half-zeros approach +20 dB/dec from above
    // the zero's curve (the paper: "the plot of the zero term is closer to the asymptotic plots").
    let slope = |f: &str| -> f64 {
        let csv = std::fs::read_to_string(dir.join("fig9").join(f)).unwrap();
        let rows: Vec<Vec<f64>> = csv
            .lines()
            .skip(1)
            .map(|l| l.split(',').map(|x| x.parse().unwrap()).collect())
            .collect();
        let at = |w: f64| rows.iter().find(|r| r[0] >= w).unwrap();
        let (a, b) = (at(1e3), at(9.9e3));
        (b[1] - a[1]) / (b[0] / a[0]).log10()
    };
    for (f, want) in [
        ("fig9-zero-bode.csv", 20.0),
        ("fig9-half-zero-bode.csv", 10.0),
    ] {
        let got = slope(f);
        assert!((got - want).abs() < 0.08 * want + 0.5, "{f}: {got} dB/dec");
    }
    let db = |f: &str| -> Vec<f64> {
        let csv = std::fs::read_to_string(dir.join("fig9").join(f)).unwrap();
        csv.lines()
            .skip(1)
            .map(|l| l.split(',').nth(1).unwrap().parse().unwrap())
            .collect()
    };
    let (two, zero) = (db("fig9-two-half-zeros-bode.csv"), db("fig9-zero-bode.csv"));
    assert!(two.iter().zip(&zero).all(|(t, z)| t > z));
    assert!(slope("fig9-two-half-zeros-bode.csv") > 15.0);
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
    assert_eq!(labels, ["PID", "PII½DD½ C_H", "PII½DD½ C_L"]);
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
    assert_eq!(one["label"], "PII½DD½ C_H");
    assert!(one["overshoot_pct"].as_f64().unwrap() > 0.0);
}

/// A file of several `[[axis]]` tables: a one-axis tool needs `--axis`, never takes the first
/// silently; `--axis a` of config/two-axis.toml is the paper's C_H axis, so its simulation is the
/// one of config/piidd-h.toml.
#[test]
fn one_axis_tools_choose_an_axis_of_a_multi_axis_file_by_name() {
    let two = preset("two-axis.toml");
    let out = fracaxis(&["sim", "--config", &two, "--json"]);
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("2 axes (a, b)") && err.contains("--axis"),
        "{err}"
    );

    let out = fracaxis(&["stability", "--config", &two, "--axis", "c", "--json"]);
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("no axis \"c\"; the axes are a, b"), "{err}");

    let metrics = |args: &[&str]| {
        let v = json(&fracaxis(args));
        ["e_max", "e_mean", "m_max", "gains"].map(|k| v[k].clone())
    };
    let a = metrics(&["sim", "--config", &two, "--axis", "a", "--json"]);
    let paper = metrics(&["sim", "--config", &preset("piidd-h.toml"), "--json"]);
    assert!(a[0].is_number(), "{a:?}");
    assert_eq!(a, paper);
    let b = metrics(&["sim", "--config", &two, "--axis", "b", "--json"]);
    // J, B and the gains doubled: the same error peak, another mean error and torque.
    assert_ne!(b, paper, "axis b has its own plant and gains");

    let out = fracaxis(&["sim", "--config", &paper_path(), "--axis", "a", "--json"]);
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("no [[axis]] tables"), "{err}");
}

fn paper_path() -> String {
    preset("piidd-h.toml")
}
