//! `fracaxis`: the command line. Each subcommand lives in a file of its own; this file only parses
//! the arguments, dispatches, and turns errors into a message on stderr and a non-zero exit code.

use std::process::ExitCode;

use clap::{Parser, Subcommand};

mod bench;
mod bode;
mod ctl;
mod figures;
mod identify;
mod output;
mod run;
mod sim;
mod stability;
mod step;
mod tune;

/// Fractional-order position control of a servo axis over CANopen.
///
/// fracaxis closes the position loop of a CiA 402 servo drive from a Linux PC with one of three
/// control laws — PID, Podlubny's PI^λD^μ, or the PII^½DD^½ of Bruzzone, Baggetta & Fanghella
/// (Appl. Sci. 2021) — and gives you the paper's tools to choose and trust the gains first.
///
/// A typical session: derive fractional gains from a PID you trust (`tune`), check the loop
/// (`bode`, `stability`), predict a move (`sim`), then run the daemon on the axis (`run`). A new axis: record a
/// move and get its `[plant]` with `identify`.
/// The paper's three controllers are ready in config/: pid.toml, piidd-h.toml, piidd-l.toml.
#[derive(Parser, Debug)]
#[command(name = "fracaxis", version, about, long_about, after_help = EXAMPLES)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

const EXAMPLES: &str = "Examples:
  fracaxis tune --kp 0.25 --ki 0.005 --kd 0.035 --rho 4          # Table 1, criterion C_H
  fracaxis sim --config config/pid.toml --config config/piidd-h.toml --out target/sim
  fracaxis bode --config config/piidd-h.toml --json
  fracaxis stability --config config/piidd-l.toml
  fracaxis step --config config/pid.toml --config config/piidd-h.toml --out target/step
  fracaxis identify --record move.csv --friction                 # [plant] from a recorded move";

#[derive(Subcommand, Debug)]
enum Command {
    Run(run::Args),
    Sim(sim::Args),
    Bench(bench::Args),
    Tune(tune::Args),
    Bode(bode::Args),
    Stability(stability::Args),
    Step(step::Args),
    Ctl(ctl::Args),
    Identify(identify::Args),
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    let result = match cli.command {
        Command::Run(a) => run::run(a),
        Command::Sim(a) => sim::run(a),
        Command::Bench(a) => bench::run(a),
        Command::Tune(a) => tune::run(a),
        Command::Bode(a) => bode::run(a),
        Command::Stability(a) => stability::run(a),
        Command::Step(a) => step::run(a),
        Command::Ctl(a) => ctl::run(a),
        Command::Identify(a) => identify::run(a),
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("fracaxis: error: {e}");
            ExitCode::FAILURE
        }
    }
}
