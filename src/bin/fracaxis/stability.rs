//! `fracaxis stability`: Matignon's test of the continuous closed loop with `[plant]` (paper,
//! Section 5) beside the sampled loop as it runs (period, memory, the drive's torque timing).

use std::path::PathBuf;

use fracaxis::config::{Config, TorqueApply};
use fracaxis::control::freq::{log_space, loop_figures, open_loop};
use fracaxis::control::sampled::{torque_delay, SampledReport};
use fracaxis::control::stability::matignon;
use fracaxis::control::SampledLoop;
use fracaxis::plant::Plant;
use serde_json::json;

use crate::output::{AxisChoice, CliResult};

/// Stability of the closed loop with `[plant]`: the continuous ideal and the loop as it runs.
///
/// Continuous ideal (Matignon): for pid and piidd the characteristic equation is a polynomial in
/// σ = s^½, J σ⁶ + (B + K_d) σ⁴ + K_hd σ³ + K_p σ² + K_hi σ + K_i = 0 (divided by σ or σ² when
/// K_i, or K_i and K_hi, are 0). The loop is stable iff every root has |arg σ| > π/4; each root is
/// placed in the paper's regions (under-, over-, hyper-, ultra-damped). For pilambdadmu the orders
/// must be commensurate (multiples of 1/n, n ≤ 20) and the test runs in s^q.
///
/// The loop as it runs: the law as discretised ([controller].period, memory), the exact
/// zero-order-hold plant and [drive].torque_apply (on receipt, or one period later at the next
/// SYNC). Its poles' spectral radius (stable iff < 1, counted by the argument principle, exact
/// for long memories) and its discrete frequency response L(e^{jωTs}) up to π/Ts: phase margin,
/// gain margin, delay margin in periods, peak sensitivity M_s. Both torque timings are shown; the
/// configured one is marked. The daemon runs only gains with both verdicts stable and
/// M_s ≤ [safety].max_sensitivity.
///
/// Exit code 0 whatever the verdict; the verdict is in the output.
#[derive(clap::Args, Debug)]
pub struct Args {
    /// Configuration file.
    #[arg(long, value_name = "FILE")]
    config: PathBuf,
    #[command(flatten)]
    axis: AxisChoice,
    /// Print one JSON object {"stable", "marginal", "q", "roots":[{"re","im","arg_deg","region"}],
    /// "sampled": {"stable", "spectral_radius", "ms", "gain_margin_db", "phase_margin_deg",
    /// "delay_periods", …}, "sampled_by_torque_apply": {"on-receipt": …, "next-sync": …}}.
    #[arg(long)]
    json: bool,
    /// Write the σ-plane map (the paper's Fig. 3) with the roots: sigma-map.svg and .csv in DIR.
    #[arg(long, value_name = "DIR")]
    out: Option<PathBuf>,
}

pub fn run(a: Args) -> CliResult {
    let c = a.axis.load(&a.config)?;
    let plant = c.plant_for("fracaxis stability")?;
    let report = matignon(&c.controller.gains, &plant)?;
    if let Some(dir) = &a.out {
        crate::figures::sigma_map(
            &[(c.label(), &report)],
            &crate::figures::plant_text(&c),
            dir,
        )?;
    }
    let sampled_with = |t: TorqueApply| -> Result<SampledReport, String> {
        let cc = &c.controller;
        SampledLoop::new(&cc.gains, &plant, cc.period, cc.memory, torque_delay(t))
            .map(|l| l.report())
            .map_err(|e| format!("{}: {e}", c.path.display()))
    };
    let on_receipt = sampled_with(TorqueApply::OnReceipt)?;
    let next_sync = sampled_with(TorqueApply::NextSync)?;
    let configured = match c.drive.torque_apply {
        TorqueApply::OnReceipt => &on_receipt,
        TorqueApply::NextSync => &next_sync,
    };
    if a.json {
        let mut v = serde_json::to_value(&report)?;
        v["sampled"] = serde_json::to_value(configured)?;
        v["sampled_by_torque_apply"] = json!({
            "on-receipt": on_receipt,
            "next-sync": next_sync,
        });
        println!("{v}");
        return Ok(());
    }
    let verdict = if report.stable {
        "stable"
    } else if report.marginal {
        "marginally stable (a root on the stability boundary: not stable)"
    } else {
        "UNSTABLE"
    };
    let sampled_verdict = |s: &SampledReport| if s.stable { "stable" } else { "UNSTABLE" };
    println!(
        "continuous ideal (Matignon, exact s^{}): {verdict}",
        if report.q == 0.5 {
            "½".to_string()
        } else {
            format!("q, q = {}", report.q)
        }
    );
    println!(
        "loop as it runs (T_s = {} ms, memory {}, torque {}): {}",
        c.controller.period * 1e3,
        c.controller.memory,
        match c.drive.torque_apply {
            TorqueApply::OnReceipt => "applied on receipt",
            TorqueApply::NextSync => "applied at the next SYNC",
        },
        sampled_verdict(configured)
    );
    println!();
    let (cont_wc, cont_pm) = match loop_figures(&c.controller.gains, &plant) {
        Ok(f) => (Some(f.crossover), Some(f.phase_margin)),
        Err(_) => (None, None),
    };
    let cont_ms = continuous_ms(&c, &plant);
    let mark = |t: TorqueApply| if t == c.drive.torque_apply { " *" } else { "" };
    println!(
        "{:<24} {:>18} {:>20} {:>20}",
        "",
        "continuous ideal",
        format!("sampled, on receipt{}", mark(TorqueApply::OnReceipt)),
        format!("sampled, next SYNC{}", mark(TorqueApply::NextSync))
    );
    let f = |x: Option<f64>, digits: usize| match x {
        Some(v) if v.is_finite() => format!("{v:.digits$}"),
        _ => "—".to_string(),
    };
    let row = |name: &str, cont: String, a: String, b: String| {
        println!("{name:<24} {cont:>18} {a:>20} {b:>20}");
    };
    let cont_verdict = if report.stable {
        "stable"
    } else if report.marginal {
        "marginal"
    } else {
        "UNSTABLE"
    };
    row(
        "verdict",
        cont_verdict.into(),
        sampled_verdict(&on_receipt).into(),
        sampled_verdict(&next_sync).into(),
    );
    row(
        "spectral radius",
        "—".into(),
        format!("{:.6}", on_receipt.spectral_radius),
        format!("{:.6}", next_sync.spectral_radius),
    );
    row(
        "M_s (peak sensitivity)",
        f(cont_ms, 3),
        f(Some(on_receipt.ms), 3),
        f(Some(next_sync.ms), 3),
    );
    row(
        "gain crossover rad/s",
        f(cont_wc, 2),
        f(on_receipt.crossover, 2),
        f(next_sync.crossover, 2),
    );
    row(
        "phase margin °",
        f(cont_pm, 1),
        f(on_receipt.phase_margin_deg, 1),
        f(next_sync.phase_margin_deg, 1),
    );
    row(
        "gain margin dB",
        "∞".into(),
        f(on_receipt.gain_margin_db, 1).replace('—', "∞"),
        f(next_sync.gain_margin_db, 1).replace('—', "∞"),
    );
    row(
        "delay margin periods",
        "—".into(),
        f(on_receipt.delay_periods, 2),
        f(next_sync.delay_periods, 2),
    );
    println!(
        "(* = [drive].torque_apply; Nyquist π/T_s = {:.1} rad/s; margins of an unstable loop mean nothing)",
        configured.nyquist
    );
    if !configured.stable || !report.stable {
        println!("the daemon refuses these gains (fracaxis run, SIGHUP)");
    } else if configured.ms > c.safety.max_sensitivity {
        println!(
            "the daemon refuses these gains: M_s {:.3} > [safety].max_sensitivity = {}",
            configured.ms, c.safety.max_sensitivity
        );
    }
    println!();
    println!(
        "roots of the continuous characteristic polynomial in σ = s^{}:",
        report.q
    );
    println!("{:>14} {:>14} {:>10}  region", "re", "im", "|arg| deg");
    for r in &report.roots {
        println!(
            "{:>14.6e} {:>14.6e} {:>10.2}  {}",
            r.re,
            r.im,
            r.arg_deg.abs(),
            r.region
        );
    }
    Ok(())
}

/// `max |1/(1 + L(jω))|` of the continuous ideal on a fine logarithmic grid (display only).
fn continuous_ms(c: &Config, plant: &Plant) -> Option<f64> {
    let m = log_space(1e-3, 1e6, 6000)
        .into_iter()
        .map(|w| 1.0 / (1.0 + open_loop(&c.controller.gains, plant, w)).norm())
        .fold(0.0, f64::max);
    m.is_finite().then_some(m)
}
