//! `fracaxis bench`: measurements that go into BENCHMARKS.md. They report times; nothing here
//! asserts one.

use std::path::PathBuf;
use std::time::Instant;

use fracaxis::config::Config;
use fracaxis::control::tuning::{rho_max, tune};
use fracaxis::control::{Gains, TuneSpec};
use fracaxis::sim::{simulate, SimSpec};

use crate::output::CliResult;

/// Benchmarks: simulation throughput (and, with the daemon, the real-time loop).
#[derive(clap::Args, Debug)]
pub struct Args {
    #[command(subcommand)]
    what: What,
}

#[derive(clap::Subcommand, Debug)]
enum What {
    Sim(SimArgs),
}

/// Simulated steps per second for one configuration's move, and for a sweep of ρ over
/// (1, ρ_max) run as one batch (the configuration must have a `[controller.tune]` table for the
/// sweep; without one only the single move is timed).
#[derive(clap::Args, Debug)]
struct SimArgs {
    /// Configuration file (the paper's C_H case: config/piidd-h.toml).
    #[arg(long, value_name = "FILE")]
    config: PathBuf,
    /// Repetitions of the move to time.
    #[arg(long, default_value_t = 2000)]
    repeat: usize,
    /// Values of ρ in the sweep, spread evenly in log ρ over (1, ρ_max).
    #[arg(long, default_value_t = 256)]
    sweep: usize,
    /// Print one JSON object.
    #[arg(long)]
    json: bool,
}

pub fn run(a: Args) -> CliResult {
    match a.what {
        What::Sim(s) => bench_sim(s),
    }
}

fn bench_sim(a: SimArgs) -> CliResult {
    if a.repeat == 0 {
        return Err("--repeat must be at least 1".into());
    }
    let c = Config::load(&a.config)?;
    let spec = SimSpec::ideal(&c)?;
    let steps = spec.samples();
    simulate(&spec, false)?; // warm-up
    let t0 = Instant::now();
    let mut check = 0.0;
    for _ in 0..a.repeat {
        check += simulate(&spec, false)?.metrics.e_mean;
    }
    let single = t0.elapsed().as_secs_f64();
    let single_rate = (steps * a.repeat) as f64 / single;

    let mut sweep = None;
    if let (Some(t), true) = (c.controller.tune, a.sweep > 0) {
        let hi = rho_max(&t.pid)?;
        let rhos: Vec<f64> = (1..=a.sweep)
            .map(|i| (hi.ln() * i as f64 / (a.sweep + 1) as f64).exp())
            .collect();
        // The ρ rule first (its C_L minimum search dominates a short move), then the batch of
        // simulations, timed alone.
        let specs: Vec<SimSpec> = rhos
            .iter()
            .map(|&rho| {
                let mut s = spec.clone();
                s.controller.gains = Gains::Piidd(tune(&TuneSpec { rho, ..t })?);
                Ok(s)
            })
            .collect::<Result<_, fracaxis::control::tuning::TuningError>>()?;
        let t0 = Instant::now();
        let mut best = (f64::INFINITY, 0.0);
        for (s, &rho) in specs.iter().zip(&rhos) {
            let m = simulate(s, false)?.metrics;
            if m.e_mean < best.0 {
                best = (m.e_mean, rho);
            }
        }
        let dt = t0.elapsed().as_secs_f64();
        sweep = Some((rhos.len(), dt, (steps * rhos.len()) as f64 / dt, best, hi));
    }

    if a.json {
        let mut v = serde_json::json!({
            "steps_per_move": steps, "moves": a.repeat, "seconds": single,
            "steps_per_second": single_rate, "checksum": check,
        });
        if let Some((n, dt, rate, best, hi)) = sweep {
            v["sweep"] = serde_json::json!({
                "values": n, "seconds": dt, "steps_per_second": rate,
                "rho_max": hi, "best_rho_for_e_mean": best.1, "best_e_mean": best.0,
            });
        }
        println!("{v}");
    } else {
        println!(
            "{} moves of {steps} steps in {single:.3} s: {:.1} M steps/s",
            a.repeat,
            single_rate / 1e6
        );
        if let Some((n, dt, rate, best, hi)) = sweep {
            println!(
                "ρ sweep, {n} values in (1, {hi:.2}): {dt:.3} s of simulation, {:.1} M steps/s",
                rate / 1e6
            );
            println!("  lowest e_mean {:.4} rad at ρ = {:.3}", best.0, best.1);
        }
    }
    Ok(())
}
