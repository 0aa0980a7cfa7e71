//! `fracaxis tune`: the paper's ρ rule (Section 6) from a PID to PII^½DD^½ gains.

use fracaxis::control::tuning::{tune_detailed, TuningError};
use fracaxis::control::{Criterion, PidGains, TuneSpec};

use crate::figures::outside_note;
use crate::output::CliResult;

/// Derive PII^½DD^½ gains from a PID by the ρ rule (criteria C_H and C_L).
///
/// The PID's zeros give two corner frequencies ω_c1 < ω_c2 (eq. 23); the rule spreads them into
/// four half-order corners ω_c1/ρ, ρ·ω_c1, ω_c2/ρ, ρ·ω_c2 (eq. 24) and solves eqs. (17)–(20) for
/// the gains, keeping the PID's K_i (criterion H). Criterion L then scales all five gains so the
/// controller's minimum magnitude equals the PID's. ρ must lie in (1, ρ_max), ρ_max = (ω_c2/ω_c1)^½;
/// the paper uses ρ = 4.
///
/// With --out DIR: for one ρ, rho-rule.svg/.csv (Fig. 4: |C(jω)| of the PID, C_H and C_L, exact
/// and asymptotic, corners and ω_min marked, the minima min_PID = K_p and min_PIIDD labelled); for
/// a list of ρ, rho-family.svg/.csv (Fig. 8: the Bode diagram of the PID and of the rule's
/// controller for each ρ, with --criterion). A figure also draws a ρ outside (1, ρ_max), as the
/// paper's Fig. 8 draws ρ = 1, 50 and 200, with a note on the figure and on stderr; such a ρ is
/// not tuned (nothing is printed for it), and without --out it is refused.
#[derive(clap::Args, Debug)]
#[command(
    after_help = "Examples (the paper's Table 1, Fig. 4 and Fig. 8):\n  fracaxis tune --kp 0.25 --ki 0.005 --kd 0.035 --rho 4 --criterion L\n  fracaxis tune --kp 0.25 --ki 0.005 --kd 0.035 --rho 4 --out target/fig4\n  fracaxis tune --kp 0.25 --ki 0.005 --kd 0.035 --rho 1,4,10,18 --out target/fig8"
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
    /// ρ, the spread of the half-order corners, 1 < ρ < ρ_max (any ρ > 0 is drawn with --out); a
    /// comma-separated list for a family.
    #[arg(
        long,
        allow_negative_numbers = true,
        value_delimiter = ',',
        required = true
    )]
    rho: Vec<f64>,
    /// C_H (H) keeps the PID's integral gain; C_L (L) matches the PID's minimum magnitude.
    #[arg(long, value_parser = ["H", "L"], default_value = "H")]
    criterion: String,
    /// Print JSON: one object for one ρ, {"runs":[…], "drawn_outside_rule":[…]} (each run with
    /// "rho") for several or when --out draws a ρ outside the rule.
    #[arg(long)]
    json: bool,
    /// Write the figure (Fig. 4 for one ρ, Fig. 8 for several) as SVG and CSV into DIR.
    #[arg(long, value_name = "DIR")]
    out: Option<std::path::PathBuf>,
}

pub fn run(a: Args) -> CliResult {
    let criterion = if a.criterion == "L" {
        Criterion::Low
    } else {
        Criterion::High
    };
    let pid = PidGains {
        kp: a.kp,
        ki: a.ki,
        kd: a.kd,
    };
    let mut runs = Vec::new();
    // With --out a ρ outside the rule's range is drawn (the paper's ρ = 1, 50, 200) but not tuned.
    let mut outside = Vec::new();
    for &rho in &a.rho {
        let spec = TuneSpec {
            pid,
            rho,
            criterion,
        };
        match tune_detailed(&spec) {
            Ok(t) => runs.push((rho, t)),
            Err(TuningError::RhoOutOfRange { rho_max, .. })
                if a.out.is_some() && rho.is_finite() && rho > 0.0 =>
            {
                outside.push((rho, rho_max));
            }
            Err(e) => return Err(e.into()),
        }
    }
    if let Some(dir) = &a.out {
        if let [rho] = a.rho[..] {
            crate::figures::rho_rule(&pid, rho, dir)?;
        } else {
            crate::figures::rho_family(&pid, &a.rho, criterion, dir)?;
        }
        let rhos: Vec<f64> = outside.iter().map(|o| o.0).collect();
        if let Some(note) = outside.first().and_then(|o| outside_note(&rhos, o.1)) {
            eprintln!("fracaxis: note: {note}");
        }
    }
    let object = |rho: f64, t: &fracaxis::control::tuning::Tuned| {
        let g = t.gains;
        serde_json::json!({
            "kp": g.kp, "ki": g.ki, "khi": g.khi, "kd": g.kd, "khd": g.khd,
            "corners": t.corners, "rho_max": t.rho_max, "rho": rho,
        })
    };
    if a.json {
        if let ([_], [(rho, t)]) = (&a.rho[..], &runs[..]) {
            println!("{}", object(*rho, t));
        } else {
            let all: Vec<_> = runs.iter().map(|(rho, t)| object(*rho, t)).collect();
            let drawn: Vec<f64> = outside.iter().map(|o| o.0).collect();
            println!(
                "{}",
                serde_json::json!({ "runs": all, "drawn_outside_rule": drawn })
            );
        }
    } else {
        for (i, (rho, t)) in runs.iter().enumerate() {
            if i > 0 {
                println!();
            }
            let g = t.gains;
            println!(
                "ρ rule, criterion C_{}, ρ = {} (ρ_max = {:.4})",
                a.criterion, rho, t.rho_max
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
        if let Some(dir) = &a.out {
            let name = if a.rho.len() == 1 {
                "rho-rule"
            } else {
                "rho-family"
            };
            println!("wrote {}/{name}.svg and {name}.csv", dir.display());
        }
    }
    Ok(())
}
