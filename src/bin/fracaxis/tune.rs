//! `fracaxis tune`: the paper's ρ rule (Section 6) from a PID to PII^½DD^½ gains.

use fracaxis::control::tuning::tune_detailed;
use fracaxis::control::{Criterion, PidGains, TuneSpec};

use crate::output::CliResult;

/// Derive PII^½DD^½ gains from a PID by the ρ rule (criteria C_H and C_L).
///
/// The PID's zeros give two corner frequencies ω_c1 < ω_c2 (eq. 23); the rule spreads them into
/// four half-order corners ω_c1/ρ, ρ·ω_c1, ω_c2/ρ, ρ·ω_c2 (eq. 24) and solves eqs. (17)–(20) for
/// the gains, keeping the PID's K_i (criterion H). Criterion L then scales all five gains so the
/// controller's minimum magnitude equals the PID's. ρ must lie in (1, ρ_max), ρ_max = (ω_c2/ω_c1)^½;
/// the paper uses ρ = 4.
#[derive(clap::Args, Debug)]
#[command(
    after_help = "Example (the paper's Table 1):\n  fracaxis tune --kp 0.25 --ki 0.005 --kd 0.035 --rho 4 --criterion L"
)]
pub struct Args {
    /// PID proportional gain K_p, N·m/rad.
    #[arg(long, allow_negative_numbers = true)]
    kp: f64,
    /// PID integral gain K_i, N·m/(rad·s).
    #[arg(long, allow_negative_numbers = true)]
    ki: f64,
    /// PID derivative gain K_d, N·m·s/rad.
    #[arg(long, allow_negative_numbers = true)]
    kd: f64,
    /// ρ, the spread of the half-order corners, 1 < ρ < ρ_max.
    #[arg(long, allow_negative_numbers = true)]
    rho: f64,
    /// C_H (H) keeps the PID's integral gain; C_L (L) matches the PID's minimum magnitude.
    #[arg(long, value_parser = ["H", "L"], default_value = "H")]
    criterion: String,
    /// Print one JSON object instead of a table.
    #[arg(long)]
    json: bool,
}

pub fn run(a: Args) -> CliResult {
    let criterion = if a.criterion == "L" {
        Criterion::Low
    } else {
        Criterion::High
    };
    let spec = TuneSpec {
        pid: PidGains {
            kp: a.kp,
            ki: a.ki,
            kd: a.kd,
        },
        rho: a.rho,
        criterion,
    };
    let t = tune_detailed(&spec)?;
    let g = t.gains;
    if a.json {
        let v = serde_json::json!({
            "kp": g.kp, "ki": g.ki, "khi": g.khi, "kd": g.kd, "khd": g.khd,
            "corners": t.corners, "rho_max": t.rho_max,
        });
        println!("{v}");
    } else {
        println!(
            "ρ rule, criterion C_{}, ρ = {} (ρ_max = {:.4})",
            a.criterion, a.rho, t.rho_max
        );
        println!(
            "corners ω'_c1…4 (rad/s): {:.4e} {:.4e} {:.4e} {:.4e}",
            t.corners[0], t.corners[1], t.corners[2], t.corners[3]
        );
        println!("  kp  = {:.4e} N·m/rad", g.kp);
        println!("  ki  = {:.4e} N·m/(rad·s)", g.ki);
        println!("  khi = {:.4e} N·m/(rad·s^½)", g.khi);
        println!("  kd  = {:.4e} N·m·s/rad", g.kd);
        println!("  khd = {:.4e} N·m·s^½/rad", g.khd);
    }
    Ok(())
}
