//! `fracaxis identify`: J, B (and a Coulomb torque c) of the axis from a recorded move, by output
//! error ([`fracaxis::identify`]), printed with standard errors and as a `[plant]` table.

use std::path::PathBuf;

use fracaxis::config::TorqueApply;
use fracaxis::daemon::records::CSV_COLUMNS;
use fracaxis::identify::{identify, IdentifyOptions, Record};

use crate::output::CliResult;

/// Identify the plant — inertia J, viscous damping B and, with --friction, a Coulomb torque c —
/// from a move the daemon recorded.
///
/// Model: J θ'' + B θ' + c·sign θ' = M, with stiction at θ' = 0 (at rest the axis stays while
/// |M| ≤ c). The recorded torque M_k is held over one period (zero-order hold), from instant k
/// (--torque-apply on-receipt) or k+1 (next-sync), as the drive was configured
/// ([drive].torque_apply).
///
/// Method: output error. The model's θ is simulated from the recorded M, exactly (closed-form ZOH,
/// the stops found in closed form), and Σ(θ_sim − θ_rec)² is minimised over J, B (and c) by
/// Levenberg–Marquardt, from an equation-error starting guess. The record is cut into segments of
/// --segment seconds, each simulated from its own fitted initial position and speed (multiple
/// shooting), so that no drift of the free integrator over a long record dominates the fit.
/// Equation error alone (least squares on differences of θ) is biased by the encoder's noise:
/// a few % on J; output error is not (on simulated records with ±½ count noise, J and B within
/// 10⁻⁵ relative, with friction too).
///
/// Standard errors are σ²(AᵀA)⁻¹ at the optimum (A the Jacobian of the residuals); the rms
/// residual should be near the encoder's noise (≈ 0.4 count): much more means the model does not
/// fit (friction not fitted, wrong --torque-apply, a load that changes).
///
/// The record: a CSV with a header naming at least the columns t (s), theta (rad) and M (N·m),
/// found by name; other columns are ignored and may be empty. The daemon's move records and
/// `fracaxis sim --out`'s CSVs are such records (columns listed below). The t column must be
/// uniformly spaced (a record with missing samples is refused). A record that does not excite
/// the plant (axis at rest, too short, torque constant, parameters not determined) is refused
/// with what move to make: `fracaxis ctl identify`, or a move with acceleration, a cruise of
/// about the mechanical time constant J/B, and deceleration.
#[derive(clap::Args, Debug)]
#[command(after_help = AFTER_HELP.as_str())]
pub struct Args {
    /// The move record (a CSV with at least the columns t, theta, M).
    #[arg(long, value_name = "FILE.csv")]
    record: PathBuf,
    /// Sample period, s (default: the t column's spacing).
    #[arg(long, value_name = "S")]
    period: Option<f64>,
    /// When the drive applied each torque: on receipt (from instant k) or at the next SYNC
    /// (from k+1); as [drive].torque_apply was when the move was recorded.
    #[arg(long, value_name = "WHEN", default_value = "on-receipt", value_parser = ["on-receipt", "next-sync"])]
    torque_apply: String,
    /// Fit a Coulomb friction torque c (with stiction) as well.
    #[arg(long)]
    friction: bool,
    /// Length of the multiple-shooting segments, s.
    #[arg(long, value_name = "S", default_value_t = 1.0)]
    segment: f64,
    /// Print one JSON object: {"inertia","damping","coulomb","stderr":{…},"rms_rad","samples"}.
    #[arg(long)]
    json: bool,
}

/// The examples, and the record's columns from the one list that writes them.
static AFTER_HELP: std::sync::LazyLock<String> = std::sync::LazyLock::new(|| {
    format!(
        "Examples:
  fracaxis sim --config config/pid.toml --out target/sim    # offline: a simulated move
  fracaxis identify --record target/sim/pid.csv             # J, B of config/pid.toml's [plant]
  fracaxis ctl move 80 --record 2                           # on the axis (or: fracaxis ctl identify)
  fracaxis identify --record move.csv --friction --torque-apply next-sync --json

A move record's columns (the daemon's, and sim --out's): {}.
The text output ends with a [plant] table to paste into the configuration.",
        CSV_COLUMNS.join(",")
    )
});

pub fn run(a: Args) -> CliResult {
    let torque_apply = match a.torque_apply.as_str() {
        "next-sync" => TorqueApply::NextSync,
        _ => TorqueApply::OnReceipt,
    };
    let record = Record::read(&a.record)?;
    let opts = IdentifyOptions {
        period: a.period,
        torque_apply,
        friction: a.friction,
        segment: a.segment,
    };
    let r = identify(&record, &opts).map_err(|e| format!("{}: {e}", a.record.display()))?;
    let j = r.plant.inertia;
    let b = r.plant.damping;
    if a.json {
        println!(
            "{}",
            serde_json::json!({
                "inertia": j,
                "damping": b,
                "coulomb": r.coulomb,
                "stderr": {
                    "inertia": r.stderr.inertia,
                    "damping": r.stderr.damping,
                    "coulomb": r.stderr.coulomb,
                },
                "rms_rad": r.rms_rad,
                "samples": r.samples,
            })
        );
        return Ok(());
    }
    let pct = |se: f64, v: f64| {
        if v != 0.0 {
            format!("{:.2e} %", 100.0 * se / v.abs())
        } else {
            "—".into()
        }
    };
    println!(
        "{}: {} samples at {} s ({:.3} s), torque applied {}, {} segment(s), {} iterations",
        a.record.display(),
        r.samples,
        r.period,
        r.samples as f64 * r.period,
        match torque_apply {
            TorqueApply::OnReceipt => "on receipt",
            TorqueApply::NextSync => "at the next SYNC",
        },
        r.segments,
        r.iterations
    );
    println!(
        "J = {j:.6e} kg·m²      ± {:.2e} ({})",
        r.stderr.inertia,
        pct(r.stderr.inertia, j)
    );
    println!(
        "B = {b:.6e} N·m·s/rad  ± {:.2e} ({})",
        r.stderr.damping,
        pct(r.stderr.damping, b)
    );
    if let (Some(c), Some(se)) = (r.coulomb, r.stderr.coulomb) {
        println!("c = {c:.6e} N·m        ± {se:.2e} ({})", pct(se, c));
    }
    if b > 0.0 {
        println!("J/B = {:.4} s (mechanical time constant)", j / b);
    }
    println!(
        "rms residual {:.3e} rad ({:.2} counts at 2^20/rev)",
        r.rms_rad,
        r.rms_rad * 1048576.0 / std::f64::consts::TAU
    );
    println!(
        "equation-error start: J = {:.4e}, B = {:.4e}{}",
        r.start.0.inertia,
        r.start.0.damping,
        r.start
            .1
            .map(|c| format!(", c = {c:.4e}"))
            .unwrap_or_default()
    );
    println!();
    println!("[plant]");
    println!(
        "inertia = {j:.6e}   # J, kg·m² (± {:.1e})",
        r.stderr.inertia
    );
    println!(
        "damping = {b:.6e}   # B, N·m·s/rad (± {:.1e})",
        r.stderr.damping
    );
    if let Some(c) = r.coulomb {
        println!("# coulomb = {c:.6e}   # c, N·m: fitted; the control tools' plant model has no Coulomb term");
    }
    Ok(())
}
