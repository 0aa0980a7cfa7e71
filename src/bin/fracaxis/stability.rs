//! `fracaxis stability`: Matignon's test of the closed loop with `[plant]` (paper, Section 5).

use std::path::PathBuf;

use fracaxis::config::Config;
use fracaxis::control::stability::matignon;

use crate::output::CliResult;

/// Matignon's stability test of the closed loop with the integer-order plant of `[plant]`.
///
/// For pid and piidd the characteristic equation is a polynomial in σ = s^½:
/// J σ⁶ + (B + K_d) σ⁴ + K_hd σ³ + K_p σ² + K_hi σ + K_i = 0. The loop is stable iff every root has
/// |arg σ| > π/4; each root is placed in the paper's regions (under-, over-, hyper-, ultra-damped).
/// For pilambdadmu the orders must be commensurate (multiples of 1/n, n ≤ 20) and the test runs in
/// s^q. Exit code 0 whatever the verdict; the verdict is in the output.
#[derive(clap::Args, Debug)]
pub struct Args {
    /// Configuration file.
    #[arg(long, value_name = "FILE")]
    config: PathBuf,
    /// Print one JSON object {"stable", "marginal", "q", "roots":[{"re","im","arg_deg","region"}]}.
    #[arg(long)]
    json: bool,
    /// Write the σ-plane map (the paper's Fig. 3) with the roots: sigma-map.svg and .csv in DIR.
    #[arg(long, value_name = "DIR")]
    out: Option<PathBuf>,
}

pub fn run(a: Args) -> CliResult {
    let c = Config::load(&a.config)?;
    let report = matignon(&c.controller.gains, &c.plant_for("fracaxis stability")?)?;
    if let Some(dir) = &a.out {
        crate::figures::sigma_map(
            &[(c.label(), &report)],
            &crate::figures::plant_text(&c),
            dir,
        )?;
    }
    if a.json {
        println!("{}", serde_json::to_value(&report)?);
    } else {
        let verdict = if report.stable {
            "stable"
        } else if report.marginal {
            "marginally stable (a root on the stability boundary: not stable)"
        } else {
            "UNSTABLE"
        };
        println!(
            "closed loop: {verdict}  (commensurate order q = {}; stable iff |arg| > {:.1}°)",
            report.q,
            report.q * 90.0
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
    }
    Ok(())
}
