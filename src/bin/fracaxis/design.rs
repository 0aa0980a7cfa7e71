//! `fracaxis design`: a PID from the plant, placed on the sampled loop, then the ρ rule.

use std::path::PathBuf;

use fracaxis::control::design::{design_pid, DesignSpec};
use fracaxis::control::sampled::torque_delay;
use fracaxis::control::tuning::tune;
use fracaxis::control::{Criterion, Gains, SampledLoop, SampledReport, TuneSpec};

use crate::configs::write_with_gains;
use crate::output::{ensure_dir, gains_json, gains_line, AxisChoice, CliResult};

/// Design a PID for the configuration's `[plant]` on the loop as it runs, then PII½DD½ C_H and
/// C_L from it by the ρ rule.
///
/// The rule: the sampled loop L(e^{jωT_s}) — the PID as discretised (integral T_s·Σe, derivative
/// (e_k − e_{k−1})/T_s), the exact zero-order-hold plant, `[controller].period` and
/// `[drive].torque_apply` — crosses 0 dB at --crossover with --phase-margin, with the integral
/// corner K_i/K_p = ω_c/--corner-ratio. K_p and K_d follow exactly from that one complex equation.
/// Without --crossover: the fastest crossover whose sampled loop is stable with
/// M_s ≤ `[safety].max_sensitivity` and whose PID the ρ rule accepts (real zeros, ρ < ρ_max). The design is verified by the sampled loop's own margins.
///
/// With --out DIR: pid.toml, piidd-h.toml, piidd-l.toml (the input's other tables kept), ready
/// for `fracaxis sim`, `bode`, `stability`.
#[derive(clap::Args, Debug)]
#[command(
    after_help = "Examples:\n  fracaxis design --config config/pid.toml --crossover 60 --phase-margin 50 --out target/design\n  fracaxis design --config config/pid.toml --phase-margin 45"
)]
pub struct Args {
    /// Configuration with `[plant]` (its controller gains are ignored).
    #[arg(long, value_name = "FILE")]
    config: PathBuf,
    #[command(flatten)]
    axis: AxisChoice,
    /// The sampled loop's gain crossover, rad/s (default: the fastest admissible).
    #[arg(long, value_name = "W")]
    crossover: Option<f64>,
    /// Phase margin at the crossover, degrees.
    #[arg(long, value_name = "P", default_value_t = 50.0)]
    phase_margin: f64,
    /// r in K_i = K_p·ω_c/r: the integral corner a factor r below the crossover (30: with r = 10
    /// the PID's zeros lie less than ρ² = 16 apart at usual margins and the ρ rule cannot follow).
    #[arg(long, value_name = "R", default_value_t = 30.0)]
    corner_ratio: f64,
    /// ρ of the ρ rule for C_H and C_L.
    #[arg(long, default_value_t = 4.0)]
    rho: f64,
    /// Print one JSON object.
    #[arg(long)]
    json: bool,
    /// Write pid.toml, piidd-h.toml and piidd-l.toml into DIR.
    #[arg(long, value_name = "DIR")]
    out: Option<PathBuf>,
}

fn report_json(r: &SampledReport) -> serde_json::Value {
    serde_json::json!({
        "stable": r.stable, "ms": r.ms, "phase_margin": r.phase_margin_deg,
        "crossover": r.crossover, "gain_margin_db": r.gain_margin_db,
        "spectral_radius": r.spectral_radius,
    })
}

pub fn run(a: Args) -> CliResult {
    let config = a.axis.load(&a.config)?;
    let plant = config.plant_for("design")?;
    let c = &config.controller;
    let delay = torque_delay(config.drive.torque_apply);
    let spec = DesignSpec {
        crossover: a.crossover,
        phase_margin_deg: a.phase_margin,
        corner_ratio: a.corner_ratio,
        max_sensitivity: config.safety.max_sensitivity,
        rho: Some(a.rho),
    };
    let d = design_pid(&plant, c.period, delay, &spec)?;
    let mut designs = vec![("pid", "PID (designed)".to_string(), Gains::Pid(d.gains))];
    // The ρ rule may not apply to the PID designed (complex zeros, ρ ≥ ρ_max): say why, keep the PID.
    let mut rho_note = None;
    for (file, crit, tag) in [
        ("piidd-h", Criterion::High, "C_H"),
        ("piidd-l", Criterion::Low, "C_L"),
    ] {
        match tune(&TuneSpec {
            pid: d.gains,
            rho: a.rho,
            criterion: crit,
        }) {
            Ok(g) => designs.push((file, format!("PII½DD½ {tag} (designed)"), Gains::Piidd(g))),
            Err(e) => rho_note = Some(format!("the ρ rule does not apply to this PID: {e}")),
        }
    }
    let reports: Vec<SampledReport> = designs
        .iter()
        .map(|(_, _, g)| SampledLoop::new(g, &plant, c.period, c.memory, delay).map(|l| l.report()))
        .collect::<Result<_, _>>()?;
    let rule = format!(
        "sampled loop (T_s = {} s, torque delay {} period(s)) crosses 0 dB at {:.6} rad/s with \
         {}° phase margin, K_i = K_p·ω_c/{}; ρ rule ρ = {}",
        c.period, delay, d.crossover, d.phase_margin_deg, a.corner_ratio, a.rho
    );
    if let Some(dir) = &a.out {
        ensure_dir(dir)?;
        for (file, name, g) in &designs {
            let header = vec![
                format!(
                    "{name}: written by `fracaxis design` from {}",
                    a.config
                        .file_name()
                        .map(|f| f.to_string_lossy().into_owned())
                        .unwrap_or_default()
                ),
                format!("rule: {rule}"),
            ];
            write_with_gains(&config, g, name, &header, &dir.join(format!("{file}.toml")))?;
        }
    }
    if a.json {
        let runs: Vec<_> = designs
            .iter()
            .zip(&reports)
            .map(|((file, name, g), r)| {
                serde_json::json!({"config": file, "label": name, "gains": gains_json(g), "sampled": report_json(r)})
            })
            .collect();
        println!(
            "{}",
            serde_json::json!({
                "crossover": d.crossover, "phase_margin": d.phase_margin_deg,
                "corner_ratio": a.corner_ratio, "rho": a.rho, "runs": runs,
                "rho_rule_error": rho_note,
            })
        );
        return Ok(());
    }
    println!("rule: {rule}");
    println!(
        "{:<22} {:>10} {:>8} {:>7} {:>7} {:>7}  gains",
        "controller", "crossover", "PM deg", "GM dB", "M_s", "stable"
    );
    let opt = |x: Option<f64>, p: usize| x.map_or("-".into(), |v| format!("{v:.p$}"));
    for ((_, name, g), r) in designs.iter().zip(&reports) {
        println!(
            "{:<22} {:>10} {:>8} {:>7} {:>7.3} {:>7}  {}",
            name,
            opt(r.crossover, 3),
            opt(r.phase_margin_deg, 2),
            opt(r.gain_margin_db, 1),
            r.ms,
            if r.stable { "yes" } else { "NO" },
            gains_line(g)
        );
    }
    println!("(the loop as it runs: crossover rad/s, margins and M_s of L(e^{{jωT_s}}))");
    if let Some(note) = &rho_note {
        println!("{note}");
    }
    if let Some(dir) = &a.out {
        let files: Vec<String> = designs
            .iter()
            .map(|(f, _, _)| format!("{}/{f}.toml", dir.display()))
            .collect();
        println!("wrote {}", files.join(", "));
    }
    Ok(())
}
