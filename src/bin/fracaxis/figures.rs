//! The paper's remaining figures, for `--out DIR` of `stability` and `tune`: the σ-plane map of
//! Fig. 3 (`sigma-map.svg`), the ρ rule's exact and asymptotic magnitudes with their corners of
//! Fig. 4 (`rho-rule.svg`) and the family over ρ of Fig. 8 (`rho-family.svg`), each with a CSV of
//! what is plotted. All continuous time, fractional powers exact (principal branch of s^½).

use std::f64::consts::PI;
use std::path::Path;

use fracaxis::control::freq::{controller_response, log_space};
use fracaxis::control::stability::StabilityReport;
use fracaxis::control::tuning::{pid_corners, tune_detailed, Tuned};
use fracaxis::control::{Criterion, Gains, PidGains, PiiddGains, TuneSpec};
use fracaxis::plot::sigma::{RootSet, SigmaMap};
use fracaxis::plot::{Figure, Mark, Panel, Series};
use num_complex::Complex64;

use crate::output::{ensure_dir, write_csv};

type Res = Result<(), Box<dyn std::error::Error>>;

/// Fig. 3: the regions of σ = s^q and each loop's roots; `sigma-map.svg` and `sigma-map.csv`.
pub fn sigma_map(loops: &[(String, &StabilityReport)], plant: &str, dir: &Path) -> Res {
    ensure_dir(dir)?;
    let q = loops.first().map_or(0.5, |(_, r)| r.q);
    if loops.iter().any(|(_, r)| r.q != q) {
        return Err("one σ-plane map needs one commensurate order q for every loop".into());
    }
    let map = SigmaMap {
        title: format!("Matignon's σ-plane map of the closed loop with the plant {plant}"),
        q,
        sets: loops
            .iter()
            .enumerate()
            .map(|(i, (label, r))| RootSet {
                label: label.clone(),
                color: i,
                roots: r.roots.iter().map(|z| (z.re, z.im)).collect(),
            })
            .collect(),
    };
    map.write_svg(&dir.join("sigma-map.svg"))?;
    let mut csv = String::from("controller,q,re,im,abs,arg_deg,region\n");
    for (label, r) in loops {
        for z in &r.roots {
            csv.push_str(&format!(
                "\"{}\",{},{:.9e},{:.9e},{:.9e},{:.6},{}\n",
                label.replace('"', "\"\""),
                r.q,
                z.re,
                z.im,
                z.re.hypot(z.im),
                z.arg_deg,
                z.region
            ));
        }
    }
    let path = dir.join("sigma-map.csv");
    std::fs::write(&path, csv).map_err(|e| format!("cannot write {}: {e}", path.display()))?;
    Ok(())
}

/// "J = … kg·m², B = … N·m·s/rad" of the configuration's plant, for titles.
pub fn plant_text(c: &fracaxis::config::Config) -> String {
    c.plant
        .map(|p| format!("J = {:e} kg·m², B = {:e} N·m·s/rad", p.inertia, p.damping))
        .unwrap_or_else(|| "(none)".into())
}

fn db(x: f64) -> f64 {
    20.0 * x.log10()
}

/// The straight-line magnitude of K_i/s · Π (1 + (s/ω_i)^order): K_i/ω · Π max(1, (ω/ω_i)^order).
pub fn asymptote(ki: f64, corners: &[f64], order: f64, w: f64) -> f64 {
    corners
        .iter()
        .fold(ki / w, |m, &c| m * (w / c).powf(order).max(1.0))
}

/// The frequency grid of the ρ figures: two decades beyond the outermost corners.
fn grid(corners: &[f64]) -> Vec<f64> {
    let lo = corners.iter().copied().fold(f64::INFINITY, f64::min) / 100.0;
    let hi = corners.iter().copied().fold(0.0, f64::max) * 100.0;
    log_space(lo, hi, 800)
}

fn gain_db(g: &Gains, w: f64) -> f64 {
    db(controller_response(g, w).norm())
}

fn phase_deg(g: &Gains, w: f64) -> f64 {
    let z: Complex64 = controller_response(g, w);
    z.arg() * 180.0 / PI
}

fn line(label: String, points: Vec<(f64, f64)>, color: usize, dashed: bool) -> Series {
    Series {
        label,
        points,
        color,
        dashed,
    }
}

fn pid_text(pid: &PidGains) -> String {
    format!("K_p = {}, K_i = {}, K_d = {}", pid.kp, pid.ki, pid.kd)
}

/// Fig. 4: |C(jω)| of the PID and of the PII½DD½ by the ρ rule (C_H and C_L), exact and
/// asymptotic, with the PID's corners ω_c1, ω_c2 and the rule's ω'_c1…ω'_c4 marked;
/// `rho-rule.svg`, `rho-rule.csv` (the curves) and `rho-rule-corners.csv` (the marks).
pub fn rho_rule(pid: &PidGains, rho: f64, dir: &Path) -> Res {
    ensure_dir(dir)?;
    let tuned = |criterion| {
        tune_detailed(&TuneSpec {
            pid: *pid,
            rho,
            criterion,
        })
    };
    let (high, low): (Tuned, Tuned) = (tuned(Criterion::High)?, tuned(Criterion::Low)?);
    let (wc1, wc2) = pid_corners(pid)?;
    let w = grid(&[high.corners[0], high.corners[3], wc1, wc2]);
    let g_pid = Gains::Pid(*pid);
    let (g_h, g_l) = (Gains::Piidd(high.gains), Gains::Piidd(low.gains));
    let pid_asym = |w: f64| db(asymptote(pid.ki, &[wc1, wc2], 1.0, w));
    let h_asym = |w: f64| db(asymptote(high.gains.ki, &high.corners, 0.5, w));
    let l_asym = |w: f64| db(asymptote(low.gains.ki, &low.corners, 0.5, w));
    let curve = |f: &dyn Fn(f64) -> f64| w.iter().map(|&w| (w, f(w))).collect::<Vec<_>>();
    let series = vec![
        line(
            "PID, exact".into(),
            curve(&|w| gain_db(&g_pid, w)),
            0,
            false,
        ),
        line("PID, asymptotic".into(), curve(&pid_asym), 0, true),
        line(
            "PII½DD½ C_H, exact".into(),
            curve(&|w| gain_db(&g_h, w)),
            1,
            false,
        ),
        line("PII½DD½ C_H, asymptotic".into(), curve(&h_asym), 1, true),
        line(
            "PII½DD½ C_L, exact".into(),
            curve(&|w| gain_db(&g_l, w)),
            2,
            false,
        ),
        line("PII½DD½ C_L, asymptotic".into(), curve(&l_asym), 2, true),
    ];
    write_csv(
        &dir.join("rho-rule.csv"),
        &[
            "w_rad_s",
            "pid_db",
            "pid_asymptote_db",
            "ch_db",
            "ch_asymptote_db",
            "cl_db",
            "cl_asymptote_db",
        ],
        (0..w.len()).map(|k| {
            let mut row = vec![w[k]];
            row.extend(series.iter().map(|s| s.points[k].1));
            row
        }),
    )?;
    let mut corners = String::from("corner,w_rad_s\n");
    corners.push_str(&format!("w_c1,{wc1:.9e}\nw_c2,{wc2:.9e}\n"));
    for (i, c) in high.corners.iter().enumerate() {
        corners.push_str(&format!("w'_c{},{c:.9e}\n", i + 1));
    }
    let path = dir.join("rho-rule-corners.csv");
    std::fs::write(&path, corners).map_err(|e| format!("cannot write {}: {e}", path.display()))?;
    let mut marks = vec![
        Mark {
            panel: 0,
            x: wc1,
            label: "ω_c1".into(),
            color: 0,
        },
        Mark {
            panel: 0,
            x: wc2,
            label: "ω_c2".into(),
            color: 0,
        },
    ];
    for (i, &c) in high.corners.iter().enumerate() {
        marks.push(Mark {
            panel: 0,
            x: c,
            label: format!("ω'_c{}", i + 1),
            color: 1,
        });
    }
    let fig = Figure {
        title: format!(
            "ρ rule, ρ = {rho}: |C(jω)| exact and asymptotic, PID ({}) and PII½DD½ C_H, C_L; continuous time, exact s^±½",
            pid_text(pid)
        ),
        x_label: "ω (rad/s)".into(),
        log_x: true,
        panels: vec![Panel { y_label: "magnitude (dB)".into(), series }],
    };
    fig.write_svg_marked(&dir.join("rho-rule.svg"), &marks)?;
    Ok(())
}

/// Fig. 8: the Bode diagram of the PID and of the PII½DD½ by the ρ rule for each ρ (criterion
/// as given); `rho-family.svg` and `rho-family.csv` (one column pair per ρ).
pub fn rho_family(pid: &PidGains, rhos: &[f64], criterion: Criterion, dir: &Path) -> Res {
    ensure_dir(dir)?;
    let mut tuned: Vec<PiiddGains> = Vec::new();
    let mut corners = Vec::new();
    for &rho in rhos {
        let t = tune_detailed(&TuneSpec {
            pid: *pid,
            rho,
            criterion,
        })?;
        tuned.push(t.gains);
        corners.extend(t.corners);
    }
    let w = grid(&corners);
    let crit = if criterion == Criterion::Low {
        "C_L"
    } else {
        "C_H"
    };
    let mut gains = vec![("PID".to_string(), Gains::Pid(*pid))];
    for (rho, g) in rhos.iter().zip(&tuned) {
        gains.push((format!("PII½DD½ {crit}, ρ = {rho}"), Gains::Piidd(*g)));
    }
    // PID blue; the family red, orange, purple, teal, green, black.
    let colors = [0usize, 1, 4, 5, 6, 2, 3];
    let color = |i: usize| colors[i % colors.len()];
    let mag: Vec<Series> = gains
        .iter()
        .enumerate()
        .map(|(i, (l, g))| {
            line(
                l.clone(),
                w.iter().map(|&w| (w, gain_db(g, w))).collect(),
                color(i),
                false,
            )
        })
        .collect();
    let ph: Vec<Series> = gains
        .iter()
        .enumerate()
        .map(|(i, (l, g))| {
            line(
                l.clone(),
                w.iter().map(|&w| (w, phase_deg(g, w))).collect(),
                color(i),
                false,
            )
        })
        .collect();
    let mut header = vec!["w_rad_s".to_string(), "pid_db".into(), "pid_deg".into()];
    for rho in rhos {
        header.push(format!("rho_{rho}_db"));
        header.push(format!("rho_{rho}_deg"));
    }
    let header: Vec<&str> = header.iter().map(String::as_str).collect();
    write_csv(
        &dir.join("rho-family.csv"),
        &header,
        (0..w.len()).map(|k| {
            let mut row = vec![w[k]];
            for (m, p) in mag.iter().zip(&ph) {
                row.push(m.points[k].1);
                row.push(p.points[k].1);
            }
            row
        }),
    )?;
    let fig = Figure::bode(format!(
            "Influence of ρ: Bode diagram of the PID ({}) and of PII½DD½ {crit} by the ρ rule; continuous time, exact s^±½",
            pid_text(pid)
        ), mag, ph);
    fig.write_svg(&dir.join("rho-family.svg"))?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn asymptote_has_the_slopes_and_corners_of_the_rule() {
        // Below every corner −20 dB/dec through K_i/ω; above all four half-order corners +20 dB/dec.
        let c = [1.0, 10.0, 1e3, 1e4];
        assert!((asymptote(1.6, &c, 0.5, 0.1) - 16.0).abs() < 1e-12);
        let (a, b) = (asymptote(1.6, &c, 0.5, 1e5), asymptote(1.6, &c, 0.5, 1e6));
        assert!((db(b) - db(a) - 20.0).abs() < 1e-9);
        // Between ω_2 and ω_3 flat: K_i/ω · (ω/1)^½ (ω/10)^½ = K_i/√10.
        assert!((asymptote(1.6, &c, 0.5, 100.0) - 1.6 / 10f64.sqrt()).abs() < 1e-12);
    }
}
