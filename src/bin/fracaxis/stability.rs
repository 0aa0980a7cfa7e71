//! `fracaxis stability`: the continuous closed loop with `[plant]` (Matignon's test, paper
//! Section 5, and the argument principle for any orders) beside the sampled loop as it runs
//! (period, memory, the drive's torque timing), and the daemon's gate verdict on both (`--check`
//! turns a refusal into exit 1).

use std::path::PathBuf;

use fracaxis::config::{Config, TorqueApply};
use fracaxis::control::freq::{log_space, loop_figures, open_loop};
use fracaxis::control::gate::judge;
use fracaxis::control::sampled::{torque_delay, SampledReport, SPECTRAL_RADIUS_MAX_TAPS};
use fracaxis::control::stability::{ContinuousMethod, ContinuousReport};
use fracaxis::control::SampledLoop;
use fracaxis::plant::Plant;
use serde_json::json;

use crate::output::{AxisChoice, CliResult};

/// Stability of the closed loop with `[plant]`: the continuous ideal and the loop as it runs.
///
/// Continuous ideal, the law's exact transfer function C(s) with P(s) = 1/(J s² + B s). For
/// commensurate orders Matignon's test decides: for pid and piidd the characteristic equation is
/// a polynomial in σ = s^½, J σ⁶ + (B + K_d) σ⁴ + K_hd σ³ + K_p σ² + K_hi σ + K_i = 0 (divided by
/// σ or σ² when K_i, or K_i and K_hi, are 0), stable iff every root has |arg σ| > π/4, each root
/// placed in the paper's regions (under-, over-, hyper-, ultra-damped); for pilambdadmu with λ, μ
/// multiples of 1/n (n ≤ 20) the same test in σ = s^(1/n). For any orders the argument principle
/// counts the closed-loop poles in the right half-plane (the Nyquist criterion for C(jω)P(jω)
/// with the integrators' indentation at s = 0, every step certified); where both apply they agree,
/// and for non-commensurate λ, μ it gives the verdict.
///
/// The loop as it runs: the law as discretised ([controller].period, memory: the
/// Grünwald–Letnikov taps), the exact zero-order-hold plant ([plant].transport_delay and
/// [plant.load]'s compliant shaft included where given; the continuous ideal is J and B only) and
/// [drive].torque_apply (on receipt, or one period later at the next SYNC), for any orders. Its poles counted by the argument
/// principle on the unit circle (stable iff none on or outside it; O(n log n), 65 536 taps in well
/// under a second), the spectral radius (largest pole modulus) up to 1024 taps ("not computed"
/// above), and its discrete frequency response L(e^{jωTs}) up to π/Ts: phase margin, gain margin,
/// delay margin in periods, peak sensitivity M_s. Both torque timings are shown; the configured
/// one is marked.
///
/// The daemon (fracaxis run, SIGHUP) runs only gains whose continuous ideal and configured sampled
/// loop are both stable with M_s ≤ [safety].max_sensitivity; the line after the table says whether
/// it would.
/// Exit code 0 whatever the verdict, unless --check.
#[derive(clap::Args, Debug)]
#[command(
    after_help = "Examples:\n  fracaxis stability --config config/piidd-h.toml\n  fracaxis stability --config config/piidd-h.toml --check   # exit 1 if the daemon would refuse the gains"
)]
pub struct Args {
    /// Configuration file.
    #[arg(long, value_name = "FILE")]
    config: PathBuf,
    #[command(flatten)]
    axis: AxisChoice,
    /// Print one JSON object {"stable", "marginal", "method", "q", "roots":[{"re","im","arg_deg",
    /// "region"}], "right_half_plane_zeros", "sampled": {"stable", "spectral_radius", "ms",
    /// "gain_margin_db", "phase_margin_deg", "delay_periods", …}, "sampled_by_torque_apply":
    /// {"on-receipt": …, "next-sync": …}, "gate": {"admitted", "reason"}}; q and the roots are
    /// null and [] without a common order, spectral_radius null where not computed.
    #[arg(long)]
    json: bool,
    /// Write the σ-plane map (the paper's Fig. 3) with the roots of Matignon's test: sigma-map.svg
    /// and .csv in DIR (commensurate orders only).
    #[arg(long, value_name = "DIR")]
    out: Option<PathBuf>,
    /// Exit 1 when the daemon's gain gate would refuse these gains (continuous ideal or configured
    /// sampled loop not stable, or M_s > [safety].max_sensitivity), the reason on stderr; the
    /// report is printed as without it.
    #[arg(long)]
    check: bool,
}

pub fn run(a: Args) -> CliResult {
    let c = a.axis.load(&a.config)?;
    let plant = c.plant_for("fracaxis stability")?;
    let in_file = |e: &dyn std::fmt::Display| format!("{}: {e}", c.path.display());
    // The gate's own judgement of the configured loop (the daemon's call), and the other timing.
    let verdict =
        judge(&c.controller.gains, &plant, SampledLoop::timing_of(&c)).map_err(|e| in_file(&e))?;
    let gate = verdict.admit(c.safety.max_sensitivity);
    let cont: &ContinuousReport = &verdict.continuous;
    if let Some(dir) = &a.out {
        let Some(m) = &cont.matignon else {
            return Err(in_file(
                &"--out draws the roots of Matignon's test in σ = s^q, and these orders have no common q (the verdict is given without --out)",
            )
            .into());
        };
        crate::figures::sigma_map(&[(c.label(), m)], &crate::figures::plant_text(&c), dir)?;
    }
    let sampled_with = |t: TorqueApply| -> Result<SampledReport, String> {
        if t == c.drive.torque_apply {
            return Ok(verdict.sampled.clone());
        }
        let cc = &c.controller;
        SampledLoop::new(&cc.gains, &plant, cc.period, cc.memory, torque_delay(t))
            .and_then(|l| l.with_filter(&cc.filter))
            .and_then(|l| l.with_dynamics(&c.plant_dynamics))
            .map(|l| l.report())
            .map_err(|e| in_file(&e))
    };
    let on_receipt = sampled_with(TorqueApply::OnReceipt)?;
    let next_sync = sampled_with(TorqueApply::NextSync)?;
    let configured = &verdict.sampled;
    let refusal = gate.as_ref().err().map(|e| e.to_string());
    if a.json {
        let mut v = json!({
            "stable": cont.stable,
            "marginal": cont.marginal,
            "method": cont.method,
            "q": cont.matignon.as_ref().map(|m| m.q),
            "roots": cont.matignon.as_ref().map(|m| m.roots.clone()).unwrap_or_default(),
            "right_half_plane_zeros": cont.count.right_half_plane_zeros,
            "zero_at_origin": cont.count.zero_at_origin,
        });
        v["sampled"] = serde_json::to_value(configured)?;
        v["sampled_by_torque_apply"] = json!({
            "on-receipt": on_receipt,
            "next-sync": next_sync,
        });
        v["gate"] = json!({ "admitted": refusal.is_none(), "reason": refusal });
        println!("{v}");
        return checked(&a, &c, refusal);
    }
    let text = if cont.stable {
        "stable".to_string()
    } else if cont.marginal {
        "marginally stable (a pole on the stability boundary: not stable)".to_string()
    } else {
        match cont.count.right_half_plane_zeros {
            Some(n) => format!("UNSTABLE ({n} pole(s) in the right half-plane)"),
            None => "UNSTABLE".to_string(),
        }
    };
    let sampled_verdict = |s: &SampledReport| if s.stable { "stable" } else { "UNSTABLE" };
    let method = match (&cont.method, &cont.matignon) {
        (ContinuousMethod::Matignon, Some(m)) if m.q == 0.5 => "Matignon, exact s^½".to_string(),
        (ContinuousMethod::Matignon, Some(m)) => format!("Matignon, exact s^q, q = {}", m.q),
        _ => "argument principle, orders without a common q".to_string(),
    };
    println!("continuous ideal ({method}): {text}");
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
    let cont_verdict = if cont.stable {
        "stable"
    } else if cont.marginal {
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
        radius(&on_receipt),
        radius(&next_sync),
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
    if on_receipt.spectral_radius.is_none() {
        println!(
            "(spectral radius not computed above {SPECTRAL_RADIUS_MAX_TAPS} taps: the verdict counts the poles outside the unit circle)"
        );
    }
    match &refusal {
        None => println!(
            "the daemon accepts these gains (fracaxis run, SIGHUP): both loops stable, M_s {:.3} ≤ [safety].max_sensitivity = {}",
            configured.ms, c.safety.max_sensitivity
        ),
        Some(why) => println!("the daemon refuses these gains (fracaxis run, SIGHUP): {why}"),
    }
    let Some(m) = &cont.matignon else {
        return checked(&a, &c, refusal);
    };
    println!();
    println!(
        "roots of the continuous characteristic polynomial in σ = s^{}:",
        m.q
    );
    println!("{:>14} {:>14} {:>10}  region", "re", "im", "|arg| deg");
    for r in &m.roots {
        println!(
            "{:>14.6e} {:>14.6e} {:>10.2}  {}",
            r.re,
            r.im,
            r.arg_deg.abs(),
            r.region
        );
    }
    checked(&a, &c, refusal)
}

/// With --check, the gate's refusal as the command's error (exit 1, stderr).
fn checked(a: &Args, c: &Config, refusal: Option<String>) -> CliResult {
    match (a.check, refusal) {
        (true, Some(why)) => Err(format!(
            "{}: the gain gate refuses these gains: {why}",
            c.path.display()
        )
        .into()),
        _ => Ok(()),
    }
}

fn radius(s: &SampledReport) -> String {
    s.spectral_radius
        .map_or_else(|| "not computed".to_string(), |r| format!("{r:.6}"))
}

/// `max |1/(1 + L(jω))|` of the continuous ideal on a fine logarithmic grid (display only).
fn continuous_ms(c: &Config, plant: &Plant) -> Option<f64> {
    let m = log_space(1e-3, 1e6, 6000)
        .into_iter()
        .map(|w| 1.0 / (1.0 + open_loop(&c.controller.gains, plant, w)).norm())
        .fold(0.0, f64::max);
    m.is_finite().then_some(m)
}
