//! The paper's remaining figures, for `--out DIR` of `stability` and `tune`: the σ-plane map of
//! Fig. 3 (`sigma-map.svg`), the ρ rule's exact and asymptotic magnitudes with their corners of
//! Fig. 4 (`rho-rule.svg`) and the family over ρ of Fig. 8 (`rho-family.svg`), each with a CSV of
//! what is plotted. All continuous time, fractional powers exact (principal branch of s^½).

use std::f64::consts::PI;
use std::path::Path;

use fracaxis::control::freq::{controller_response, log_space};
use fracaxis::control::stability::StabilityReport;
use fracaxis::control::tuning::{
    gains_from_corners, log_minimum, pid_corners, pid_minimum, piidd_magnitude, rho_max,
    spread_corners, symmetric_minimum, tune_detailed, TuningError,
};
use fracaxis::control::{Criterion, Gains, PidGains, PiiddGains, TuneSpec};
use fracaxis::plot::sigma::{RootSet, SigmaMap};
use fracaxis::plot::svg::linear_label;
use fracaxis::plot::{Decor, Figure, Mark, Panel, PointMark, Series, SeriesStyle, Side};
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

/// One PII½DD½ of the ρ figures: the rule's gains and corners for (ρ, criterion), and whether ρ
/// lies in the rule's range 1 < ρ < ρ_max.
struct Ruled {
    gains: PiiddGains,
    corners: [f64; 4],
    inside: bool,
    rho_max: f64,
}

/// The rule's controller for this ρ: by [`tune_detailed`] where the rule applies, else (ρ = 1,
/// ρ ≥ ρ_max, which the paper draws too) from the same corners of eq. (24) and eqs. (17)–(20), with
/// C_L's scale min_PID / min_PIIDD from the closed-form minima.
fn ruled(pid: &PidGains, rho: f64, criterion: Criterion) -> Result<Ruled, TuningError> {
    match tune_detailed(&TuneSpec {
        pid: *pid,
        rho,
        criterion,
    }) {
        Ok(t) => Ok(Ruled {
            gains: t.gains,
            corners: t.corners,
            inside: true,
            rho_max: t.rho_max,
        }),
        Err(TuningError::RhoOutOfRange { rho_max, .. }) => {
            let corners = spread_corners(pid, rho)?;
            let high = gains_from_corners(pid.ki, corners);
            let gains = match criterion {
                Criterion::High => high,
                Criterion::Low => {
                    let (_, min_pid) = pid_minimum(pid)?;
                    let min_high = symmetric_minimum(pid.ki, corners).map_or_else(
                        || {
                            let (lo, hi) = (corners[0].min(corners[1]), corners[3].max(corners[2]));
                            log_minimum(|w| piidd_magnitude(&high, w), lo / 10.0, hi * 10.0).1
                        },
                        |m| m.1,
                    );
                    high.scaled(min_pid / min_high)
                }
            };
            Ok(Ruled {
                gains,
                corners,
                inside: false,
                rho_max,
            })
        }
        Err(e) => Err(e),
    }
}

/// The note a ρ figure carries (and `tune` prints on stderr) for the ρ it draws outside the rule.
pub fn outside_note(outside: &[f64], rho_max: f64) -> Option<String> {
    let list: Vec<String> = outside.iter().map(|r| r.to_string()).collect();
    match list.len() {
        0 => None,
        n => Some(format!(
            "ρ = {} {} outside the ρ rule's 1 < ρ < ρ_max = {rho_max:.2}: drawn for comparison; tuning refuses {}",
            list.join(", "),
            if n == 1 { "lies" } else { "lie" },
            if n == 1 { "it" } else { "them" }
        )),
    }
}

/// Fig. 4: |C(jω)| of the PID and of the PII½DD½ by the ρ rule (C_H and C_L), exact (thin,
/// underneath) and asymptotic (on top, dashed), with the PID's corners ω_c1, ω_c2, the rule's
/// ω'_c1…ω'_c4 and ω_min marked and the two minima min_PID and min_PIIDD labelled;
/// `rho-rule.svg`, `rho-rule.csv` (the curves), `rho-rule-corners.csv` (the marks) and
/// `rho-rule-minima.csv` (the minima, closed form). A ρ outside the rule is drawn with a note.
pub fn rho_rule(pid: &PidGains, rho: f64, dir: &Path) -> Res {
    ensure_dir(dir)?;
    let (high, low) = (
        ruled(pid, rho, Criterion::High)?,
        ruled(pid, rho, Criterion::Low)?,
    );
    let (wc1, wc2) = pid_corners(pid)?;
    let (w_min, min_pid) = pid_minimum(pid)?;
    let minimum = |r: &Ruled| {
        symmetric_minimum(r.gains.ki, r.corners)
            .ok_or("the rule's corners are not symmetric about ω_min")
    };
    let ((wm_h, min_h), (wm_l, min_l)) = (minimum(&high)?, minimum(&low)?);
    let w = grid(&[high.corners[0], high.corners[3], wc1, wc2]);
    let g_pid = Gains::Pid(*pid);
    let (g_h, g_l) = (Gains::Piidd(high.gains), Gains::Piidd(low.gains));
    let pid_asym = |w: f64| db(asymptote(pid.ki, &[wc1, wc2], 1.0, w));
    let h_asym = |w: f64| db(asymptote(high.gains.ki, &high.corners, 0.5, w));
    let l_asym = |w: f64| db(asymptote(low.gains.ki, &low.corners, 0.5, w));
    let curve = |f: &dyn Fn(f64) -> f64| w.iter().map(|&w| (w, f(w))).collect::<Vec<_>>();
    // The exact curves first, thin, so the asymptotes the figure is about are drawn over them;
    // the PID's asymptote wide, so C_H's, dashed over it where the two coincide, leaves it seen.
    let series = vec![
        line(
            "PID, exact".into(),
            curve(&|w| gain_db(&g_pid, w)),
            0,
            false,
        ),
        line(
            "PII½DD½ C_H, exact".into(),
            curve(&|w| gain_db(&g_h, w)),
            1,
            false,
        ),
        line(
            "PII½DD½ C_L, exact".into(),
            curve(&|w| gain_db(&g_l, w)),
            2,
            false,
        ),
        line("PID, asymptotic".into(), curve(&pid_asym), 0, true),
        line("PII½DD½ C_H, asymptotic".into(), curve(&h_asym), 1, true),
        line("PII½DD½ C_L, asymptotic".into(), curve(&l_asym), 2, true),
    ];
    let style = |series: usize, width: f64, dash: Option<&str>, opacity: f64| SeriesStyle {
        panel: 0,
        series,
        width,
        dash: dash.map(str::to_string),
        opacity,
    };
    let styles = vec![
        style(0, 1.4, None, 1.0),
        style(1, 1.4, None, 1.0),
        style(2, 1.4, None, 1.0),
        style(3, 5.0, Some("14 5"), 0.5),
        style(4, 2.2, Some("5 4"), 1.0),
        style(5, 2.2, Some("5 4"), 1.0),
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
        // Each controller's exact curve beside its asymptote (the series draw all exact first).
        (0..w.len()).map(|k| {
            let mut row = vec![w[k]];
            row.extend([0, 3, 1, 4, 2, 5].map(|i| series[i].points[k].1));
            row
        }),
    )?;
    let mut corners = String::from("corner,w_rad_s\n");
    corners.push_str(&format!("w_c1,{wc1:.9e}\nw_c2,{wc2:.9e}\n"));
    for (i, c) in high.corners.iter().enumerate() {
        corners.push_str(&format!("w'_c{},{c:.9e}\n", i + 1));
    }
    corners.push_str(&format!("w_min,{w_min:.9e}\n"));
    let path = dir.join("rho-rule-corners.csv");
    std::fs::write(&path, corners).map_err(|e| format!("cannot write {}: {e}", path.display()))?;
    let mut minima = String::from("controller,w_min_rad_s,min_magnitude,min_db\n");
    for (name, wm, m) in [
        ("pid", w_min, min_pid),
        ("ch", wm_h, min_h),
        ("cl", wm_l, min_l),
    ] {
        minima.push_str(&format!("{name},{wm:.9e},{m:.9e},{:.6}\n", db(m)));
    }
    let path = dir.join("rho-rule-minima.csv");
    std::fs::write(&path, minima).map_err(|e| format!("cannot write {}: {e}", path.display()))?;
    let mark = |x: f64, label: String, color: usize| Mark {
        panel: 0,
        x,
        label,
        color,
    };
    let mut marks = vec![
        mark(wc1, "ω_c1".into(), 0),
        mark(wc2, "ω_c2".into(), 0),
        mark(w_min, "ω_min".into(), 3),
    ];
    for (i, &c) in high.corners.iter().enumerate() {
        marks.push(mark(c, format!("ω'_c{}", i + 1), 1));
    }
    let point = |y: f64, label: String, color: usize, side: Side| PointMark {
        panel: 0,
        x: w_min,
        y: db(y),
        label,
        color,
        side,
    };
    let points = vec![
        point(
            min_h,
            format!("min_PIIDD = {} dB", linear_label(db(min_h), 2)),
            1,
            Side::Above,
        ),
        point(
            min_pid,
            format!("min_PID = K_p = {} dB", linear_label(db(min_pid), 2)),
            0,
            Side::Below,
        ),
    ];
    let outside: Vec<f64> = if high.inside { vec![] } else { vec![rho] };
    let fig = Figure {
        title: format!(
            "ρ rule, ρ = {rho}: |C(jω)| exact and asymptotic, PID ({}) and PII½DD½ C_H, C_L; continuous time, exact s^±½",
            pid_text(pid)
        ),
        x_label: "ω (rad/s)".into(),
        log_x: true,
        panels: vec![Panel {
            y_label: "magnitude (dB)".into(),
            series,
        }],
    };
    let decor = Decor {
        marks,
        points,
        notes: outside_note(&outside, high.rho_max).into_iter().collect(),
        styles,
    };
    fig.write_svg_decorated(&dir.join("rho-rule.svg"), &decor)?;
    Ok(())
}

/// Fig. 8: the Bode diagram of the PID and of the PII½DD½ by the ρ rule for each ρ (criterion
/// as given); `rho-family.svg` and `rho-family.csv` (one column pair per ρ). A ρ outside the
/// rule's range (the paper's ρ = 1, 50, 200) is drawn, named so in the legend and in a note.
pub fn rho_family(pid: &PidGains, rhos: &[f64], criterion: Criterion, dir: &Path) -> Res {
    ensure_dir(dir)?;
    let mut tuned: Vec<Ruled> = Vec::new();
    let mut corners = Vec::new();
    for &rho in rhos {
        let t = ruled(pid, rho, criterion)?;
        corners.extend(t.corners);
        tuned.push(t);
    }
    let rho_max = rho_max(pid)?;
    let w = grid(&corners);
    let crit = if criterion == Criterion::Low {
        "C_L"
    } else {
        "C_H"
    };
    let mut gains = vec![("PID".to_string(), Gains::Pid(*pid))];
    for (rho, t) in rhos.iter().zip(&tuned) {
        let outside = if t.inside { "" } else { " (outside the rule)" };
        gains.push((
            format!("PII½DD½ {crit}, ρ = {rho}{outside}"),
            Gains::Piidd(t.gains),
        ));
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
    let outside: Vec<f64> = rhos
        .iter()
        .zip(&tuned)
        .filter(|(_, t)| !t.inside)
        .map(|(r, _)| *r)
        .collect();
    let fig = Figure::bode(format!(
            "Influence of ρ: Bode diagram of the PID ({}) and of PII½DD½ {crit} by the ρ rule; continuous time, exact s^±½",
            pid_text(pid)
        ), mag, ph);
    let decor = Decor {
        notes: outside_note(&outside, rho_max).into_iter().collect(),
        ..Decor::default()
    };
    fig.write_svg_decorated(&dir.join("rho-family.svg"), &decor)?;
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
