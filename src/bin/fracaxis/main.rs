//! `fracaxis`: the command line. Each subcommand lives in a file of its own; this file only parses
//! the arguments, dispatches, and turns errors into a message on stderr and a non-zero exit code.

use std::process::ExitCode;

use clap::{CommandFactory, FromArgMatches, Parser, Subcommand};

mod bench;
mod bode;
mod compare;
mod configs;
mod ctl;
mod ctl_autotune;
mod ctl_bode;
mod ctl_scope;
mod design;
mod doctor;
mod figures;
mod identify;
mod output;
mod run;
mod sim;
mod stability;
mod step;
mod tune;
mod watch;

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
  fracaxis identify --record move.csv --friction                 # [plant] from a recorded move

  fracaxis design --config config/pid.toml --crossover 35 --phase-margin 60 --out target/design
  fracaxis compare --config config/pid.toml --limit m_max=+5% --limit e_c=+5% --limit ms=1.6";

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
    Design(design::Args),
    Compare(compare::Args),
    Doctor(doctor::Args),
}

/// The command line as parsed: every subcommand (at every depth) takes negative numbers as values
/// (`--w-min -1`, `ctl move -5`), set here once rather than on each subcommand by hand.
fn command() -> clap::Command {
    fn negative_numbers(c: clap::Command) -> clap::Command {
        c.allow_negative_numbers(true)
            .mut_subcommands(negative_numbers)
    }
    negative_numbers(Cli::command())
}

fn main() -> ExitCode {
    let cli = Cli::from_arg_matches(&command().get_matches()).unwrap_or_else(|e| e.exit());
    // The daemon keeps SIGPIPE ignored (a client that hangs up on its control socket must not end
    // it) and `ctl` restores it only once the daemon has answered; every other subcommand writes
    // to stdout only, and ends quietly, as `head` expects, when its reader goes away.
    if !matches!(cli.command, Command::Run(_) | Command::Ctl(_)) {
        output::quiet_on_closed_stdout();
    }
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
        Command::Design(a) => design::run(a),
        Command::Compare(a) => compare::run(a),
        Command::Doctor(a) => match doctor::run(a) {
            Ok(code) => return code,
            Err(e) => Err(e),
        },
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("fracaxis: error: {e}");
            ExitCode::FAILURE
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Every option of every subcommand that takes a number takes a negative one: the setting
    /// reaches every subcommand, however deep.
    #[test]
    fn every_subcommand_takes_negative_numbers() {
        fn check(c: &clap::Command, path: &str) -> usize {
            assert!(
                c.is_allow_negative_numbers_set(),
                "{path}: negative numbers would be taken as flags"
            );
            1 + c
                .get_subcommands()
                // clap's own `help` subcommand takes subcommand names only.
                .filter(|s| s.get_name() != "help")
                .map(|s| check(s, &format!("{path} {}", s.get_name())))
                .sum::<usize>()
        }
        let mut c = command();
        c.build();
        // The nested subcommands (`ctl move`, `bench cycle`, …) were visited too.
        assert!(check(&c, "fracaxis") > 1 + c.get_subcommands().count());
    }
}
