//! The paper's figures as drawn: what each SVG shows, read back from the SVG and held to figures
//! computed here by a second method — C(jω) evaluated from its factored form, a numerical minimum
//! search — and to the paper's text (ω_min = 3.78·10⁻¹ rad/s; Table 1's C_L/C_H gain ratio; "the
//! PII½DD½ with ρ = 1 is higher than the PID"; "the two PII½DD½ controllers have the same phase").

use std::collections::HashMap;
use std::path::{Path, PathBuf};
use std::process::{Command, Output};

use fracaxis::control::tuning::{
    log_minimum, pid_corners, pid_minimum, piidd_magnitude, rho_max, symmetric_minimum,
    tune_detailed,
};
use fracaxis::control::{Criterion, PidGains, TuneSpec};
use num_complex::Complex64;

const PID: PidGains = PidGains {
    kp: 0.25,
    ki: 0.005,
    kd: 0.035,
};

fn fracaxis(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_fracaxis"))
        .args(args)
        .output()
        .expect("runs")
}

fn ok(out: &Output) -> String {
    assert!(
        out.status.success(),
        "stderr: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    String::from_utf8_lossy(&out.stderr).into_owned()
}

fn out_dir(tag: &str) -> PathBuf {
    std::env::temp_dir().join(format!("fracaxis-figures-{tag}-{}", std::process::id()))
}

/// One SVG element: its name, attributes and the text up to the next tag.
struct El {
    name: String,
    attrs: HashMap<String, String>,
    text: String,
}

impl El {
    fn num(&self, key: &str) -> f64 {
        self.attrs[key].parse().unwrap()
    }
    fn class(&self) -> &str {
        self.attrs.get("class").map_or("", String::as_str)
    }
}

fn elements(svg: &str) -> Vec<El> {
    svg.split('<')
        .skip(1)
        .filter(|t| !t.starts_with('/'))
        .map(|t| {
            let (tag, text) = t.split_once('>').unwrap_or((t, ""));
            let name = tag.split([' ', '/']).next().unwrap().to_string();
            let mut attrs = HashMap::new();
            let mut rest = &tag[name.len()..];
            while let Some(eq) = rest.find("=\"") {
                let key = rest[..eq].trim().to_string();
                let after = &rest[eq + 2..];
                let end = after.find('"').unwrap();
                attrs.insert(key, after[..end].to_string());
                rest = &after[end + 1..];
            }
            El {
                name,
                attrs,
                text: text.to_string(),
            }
        })
        .collect()
}

fn read(path: &Path) -> String {
    std::fs::read_to_string(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()))
}

/// The exponent of a decade label "10ⁿ".
fn decade(label: &str) -> Option<i32> {
    let sup = label.strip_prefix("10")?;
    let mut s = String::new();
    for c in sup.chars() {
        s.push(match c {
            '⁻' => '-',
            '⁰'..='⁹' => {
                char::from_digit("⁰¹²³⁴⁵⁶⁷⁸⁹".chars().position(|d| d == c)? as u32, 10)?
            }
            _ => return None,
        });
    }
    s.parse().ok()
}

/// The first panel's axes read from its tick labels: ω of a pixel x (log axis) and the value of a
/// pixel y (linear axis, tick text drawn 4.5 px under its line).
fn axes(els: &[El]) -> (impl Fn(f64) -> f64, impl Fn(f64) -> f64) {
    let ticks: Vec<&El> = els
        .iter()
        .filter(|e| e.name == "text" && e.class() == "tick")
        .collect();
    let xs: Vec<(f64, i32)> = ticks
        .iter()
        .filter(|e| e.attrs["text-anchor"] == "middle")
        .filter_map(|e| decade(&e.text).map(|d| (e.num("x"), d)))
        .collect();
    let ys: Vec<(f64, f64)> = ticks
        .iter()
        .filter(|e| e.attrs["text-anchor"] == "end")
        .map(|e| (e.num("y") - 4.5, e.text.replace('−', "-").parse().unwrap()))
        .collect();
    let (x0, x1) = (xs[0], xs[1]);
    let (y0, y1) = (ys[0], ys[1]);
    let per_decade = (x1.0 - x0.0) / f64::from(x1.1 - x0.1);
    let x = move |px: f64| 10f64.powf(f64::from(x0.1) + (px - x0.0) / per_decade);
    let y = move |py: f64| y0.1 + (py - y0.0) * (y1.1 - y0.1) / (y1.0 - y0.0);
    (x, y)
}

fn db(x: f64) -> f64 {
    20.0 * x.log10()
}

/// |C(jω)| of K_i/s · Π (1 + (s/ω_k)^½), from the factored form (not from gains).
fn factored(ki: f64, corners: &[f64], w: f64) -> f64 {
    let s = Complex64::new(0.0, w);
    corners
        .iter()
        .fold(ki / s, |c, &wk| c * (1.0 + (s / wk).sqrt()))
        .norm()
}

#[test]
fn closed_form_minima_agree_with_a_numerical_search_and_the_paper() {
    // ω_min: the paper's 3.78·10⁻¹ rad/s; min_PID = K_p, found by a golden-section search too.
    let (w_min, min_pid) = pid_minimum(&PID).unwrap();
    assert!((w_min - 0.378).abs() < 5e-4, "{w_min}");
    let (wc1, wc2) = pid_corners(&PID).unwrap();
    assert!((w_min - (wc1 * wc2).sqrt()).abs() < 1e-12);
    let pid_mag = |w: f64| {
        let s = Complex64::new(0.0, w);
        (PID.kp + PID.ki / s + PID.kd * s).norm()
    };
    let (w_num, m_num) = log_minimum(pid_mag, 1e-4, 1e3);
    assert!((m_num - min_pid).abs() < 1e-12 && (w_num / w_min - 1.0).abs() < 1e-4);
    let rm = rho_max(&PID).unwrap();
    for rho in [1.0, 1.5, 4.0, 10.0, 18.0, 50.0, 200.0] {
        let corners = [wc1 / rho, rho * wc1, wc2 / rho, rho * wc2];
        let (wm, m) = symmetric_minimum(PID.ki, corners).unwrap();
        let (w_num, m_num) = log_minimum(|w| factored(PID.ki, &corners, w), 1e-6, 1e5);
        assert!((wm / w_min - 1.0).abs() < 1e-12, "ρ = {rho}: {wm}");
        assert!((m_num / m - 1.0).abs() < 1e-10, "ρ = {rho}: {m} vs {m_num}");
        assert!((w_num / wm - 1.0).abs() < 1e-3, "ρ = {rho}: {w_num}");
        // The paper (Section 7.2): even at ρ = 1 the PII½DD½'s gain is higher than the PID's.
        assert!(m > min_pid, "ρ = {rho}");
        if rho > 1.0 && rho < rm {
            let t = tune_detailed(&TuneSpec {
                pid: PID,
                rho,
                criterion: Criterion::High,
            })
            .unwrap();
            let (_, m_gains) = log_minimum(|w| piidd_magnitude(&t.gains, w), 1e-6, 1e5);
            assert!((m_gains / m - 1.0).abs() < 1e-9, "ρ = {rho}");
            assert!((t.low_scale - min_pid / m).abs() < 1e-9, "ρ = {rho}");
        }
    }
    // Table 1 (ρ = 4): C_L's gains are C_H's times min_PID / min_PIIDD; its rounded gains give
    // ratios from 0.44 (K_hd 0.11/0.25) to 0.46 (K_i 2.3/5.0).
    let c4 = [wc1 / 4.0, 4.0 * wc1, wc2 / 4.0, 4.0 * wc2];
    let scale = min_pid / symmetric_minimum(PID.ki, c4).unwrap().1;
    assert!((0.44..=0.465).contains(&scale), "{scale}");
    // Not symmetric about one frequency: no closed form.
    assert!(symmetric_minimum(PID.ki, [1.0, 2.0, 3.0, 5.0]).is_none());
}

#[test]
fn fig_4_marks_w_min_and_both_minima_where_the_closed_forms_put_them_with_asymptotes_on_top() {
    let dir = out_dir("fig4");
    ok(&fracaxis(&[
        "tune",
        "--kp",
        "0.25",
        "--ki",
        "0.005",
        "--kd",
        "0.035",
        "--rho",
        "4",
        "--out",
        dir.to_str().unwrap(),
    ]));
    let svg = read(&dir.join("rho-rule.svg"));
    let els = elements(&svg);
    let (omega, value) = axes(&els);
    let mark = els
        .iter()
        .find(|e| e.class() == "mark" && e.text == "ω_min")
        .expect("ω_min marked");
    let w_min = (PID.ki / PID.kd).sqrt();
    assert!((omega(mark.num("x")) / w_min - 1.0).abs() < 1e-3);
    // The two minima: min_PID = K_p and min_PIIDD, found here by searching |C_H(jω)| of the gains
    // `tune` prints.
    let t = tune_detailed(&TuneSpec {
        pid: PID,
        rho: 4.0,
        criterion: Criterion::High,
    })
    .unwrap();
    let (_, min_h) = log_minimum(|w| piidd_magnitude(&t.gains, w), 1e-5, 1e4);
    let points: Vec<&El> = els.iter().filter(|e| e.class() == "point").collect();
    assert_eq!(points.len(), 2);
    let mut got: Vec<f64> = points.iter().map(|p| value(p.num("cy"))).collect();
    got.sort_by(f64::total_cmp);
    for (g, want) in got.iter().zip([db(PID.kp), db(min_h)]) {
        assert!((g - want).abs() < 0.05, "{g} dB vs {want} dB");
    }
    for p in &points {
        assert!((omega(p.num("cx")) / w_min - 1.0).abs() < 1e-3);
    }
    let labels: Vec<&str> = els
        .iter()
        .filter(|e| e.class() == "point-label")
        .map(|e| e.text.as_str())
        .collect();
    assert!(labels.contains(&"min_PID = K_p = −12.04 dB"), "{labels:?}");
    assert!(
        labels.contains(
            &format!("min_PIIDD = {:.2} dB", db(min_h))
                .replace('-', "−")
                .as_str()
        ),
        "{labels:?}"
    );
    // The asymptotes are drawn after (over) every exact curve, dashed.
    let lines: Vec<&El> = els
        .iter()
        .filter(|e| e.name == "polyline" && e.num("stroke-width") > 0.0)
        .collect();
    let curves = &lines[..6];
    assert!(curves[..3]
        .iter()
        .all(|l| !l.attrs.contains_key("stroke-dasharray")));
    assert!(curves[3..]
        .iter()
        .all(|l| l.attrs.contains_key("stroke-dasharray")));
    let minima = read(&dir.join("rho-rule-minima.csv"));
    let cl: Vec<&str> = minima
        .lines()
        .find(|l| l.starts_with("cl,"))
        .unwrap()
        .split(',')
        .collect();
    // C_L's minimum is the PID's by construction.
    assert!(
        (cl[2].parse::<f64>().unwrap() - PID.kp).abs() < 1e-9,
        "{minima}"
    );
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn fig_8_draws_the_papers_rho_1_with_its_note_and_tunes_only_inside_the_rule() {
    let dir = out_dir("fig8");
    let out = fracaxis(&[
        "tune",
        "--kp",
        "0.25",
        "--ki",
        "0.005",
        "--kd",
        "0.035",
        "--rho",
        "1,4,10,50",
        "--json",
        "--out",
        dir.to_str().unwrap(),
    ]);
    let err = ok(&out);
    assert!(
        err.contains("ρ = 1, 50 lie outside the ρ rule's 1 < ρ < ρ_max = 18.85"),
        "{err}"
    );
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    let rhos: Vec<f64> = v["runs"]
        .as_array()
        .unwrap()
        .iter()
        .map(|r| r["rho"].as_f64().unwrap())
        .collect();
    assert_eq!(rhos, [4.0, 10.0]);
    assert_eq!(v["drawn_outside_rule"], serde_json::json!([1.0, 50.0]));
    let svg = read(&dir.join("rho-family.svg"));
    let els = elements(&svg);
    assert!(els
        .iter()
        .any(|e| e.class() == "note" && e.text.contains("ρ = 1, 50 lie outside")));
    for label in [
        "PII½DD½ C_H, ρ = 1 (outside the rule)",
        "PII½DD½ C_H, ρ = 4",
        "PII½DD½ C_H, ρ = 50 (outside the rule)",
    ] {
        assert!(
            els.iter()
                .any(|e| e.class() == "legend-label" && e.text == label),
            "{label}"
        );
    }
    // ρ = 1: corners paired on the PID's, |C| from the factored form
    // K_i/s (1 + (s/ω_c1)^½)² (1 + (s/ω_c2)^½)², above the PID's at every ω (the paper's Fig. 9
    // point: two half-zeros lie above one zero).
    let (wc1, wc2) = pid_corners(&PID).unwrap();
    let csv = read(&dir.join("rho-family.csv"));
    let header: Vec<&str> = csv.lines().next().unwrap().split(',').collect();
    let col = header.iter().position(|h| *h == "rho_1_db").unwrap();
    let rows: Vec<Vec<f64>> = csv
        .lines()
        .skip(1)
        .map(|l| l.split(',').map(|x| x.parse().unwrap()).collect())
        .collect();
    for r in rows.iter().step_by(37) {
        let want = db(factored(PID.ki, &[wc1, wc1, wc2, wc2], r[0]));
        assert!(
            (r[col] - want).abs() < 1e-6,
            "ω = {}: {} vs {want}",
            r[0],
            r[col]
        );
        assert!(r[col] > r[1], "ω = {}", r[0]);
    }
    // Without --out the same list is refused: tuning still holds to the rule.
    let out = fracaxis(&[
        "tune", "--kp", "0.25", "--ki", "0.005", "--kd", "0.035", "--rho", "1,4",
    ]);
    assert!(!out.status.success());
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn fig_5_draws_c_l_phase_dashed_over_c_h_and_says_they_coincide() {
    let dir = out_dir("fig5");
    let cfg = |n: &str| {
        PathBuf::from(env!("CARGO_MANIFEST_DIR"))
            .join("config")
            .join(n)
            .display()
            .to_string()
    };
    let (a, b, c) = (cfg("pid.toml"), cfg("piidd-h.toml"), cfg("piidd-l.toml"));
    ok(&fracaxis(&[
        "bode",
        "--config",
        &a,
        "--config",
        &b,
        "--config",
        &c,
        "--out",
        dir.to_str().unwrap(),
    ]));
    let svg = read(&dir.join("controller.svg"));
    let els = elements(&svg);
    let same: Vec<&str> = els
        .iter()
        .filter(|e| e.class() == "legend-label" && e.text.contains("same curve"))
        .map(|e| e.text.as_str())
        .collect();
    // Only the phase: the magnitudes differ by 20·log10(min_PID/min_PIIDD) = −6.8 dB.
    assert_eq!(same, ["PII½DD½ C_L (same curve as PII½DD½ C_H)"]);
    let polylines: Vec<&El> = els.iter().filter(|e| e.name == "polyline").collect();
    // Magnitude PID, C_H, C_L and their legend samples, then phase PID, C_H (widened), C_L
    // (dashed on top).
    let (h, l) = (polylines[7], polylines[8]);
    assert!(h.num("stroke-width") > l.num("stroke-width"));
    assert!(l.attrs.contains_key("stroke-dasharray") && !h.attrs.contains_key("stroke-dasharray"));
    assert!(polylines[..6]
        .iter()
        .all(|p| !p.attrs.contains_key("stroke-dasharray")));
    let closed = read(&dir.join("closed-loop.svg"));
    assert!(!closed.contains("same curve"));
    std::fs::remove_dir_all(&dir).ok();
}
