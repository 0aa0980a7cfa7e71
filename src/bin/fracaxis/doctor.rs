//! `fracaxis doctor`: is this machine fit to host the configured loop?

use std::path::PathBuf;
use std::process::ExitCode;

use fracaxis::config::AxesConfig;
use fracaxis::doctor::{self, measure, Needs, Options, Verdict};

/// Check this machine against what the configured loop needs.
#[derive(clap::Args, Debug)]
#[command(
    long_about = "Check this machine against what the configured loop needs, before the first \
overrun tells you. Each finding is PASS, WARN or FAIL, with the figure seen and the change to make.

  kernel       PREEMPT_RT (/sys/kernel/realtime, uname -v); the clock source (tsc; acpi_pm and \
hpet warn)
  privileges   SCHED_FIFO at [rt].priority (RLIMIT_RTPRIO or CAP_SYS_NICE), mlockall \
(RLIMIT_MEMLOCK unlimited or CAP_IPC_LOCK), RT throttling (sched_rt_runtime_us) - as this \
process holds them: run it as the daemon's user
  cpu          isolcpus / nohz_full / rcu_nocbs and [rt].cpu, the unit's CPUAffinity=, the \
cpufreq governor, the deepest idle state, transparent huge pages
  can          each [drive].interface: present, up, ARPHRD_CAN, for real CAN the bit rate against \
[bus].bitrate, restart-ms and the bus state (from `ip -details -json link show`), txqueuelen, on \
PREEMPT_RT the interrupt thread's priority against [rt].priority; the bus load of the axes at \
the period
  measure      (not with --quick) the loop's own timer alone at the period for 3 s: wake-up \
p50 / p99 / max, beside cyclictest's for as long when it is installed

WARN: the loop runs, but its timing is not what this machine could give. FAIL: the loop cannot \
run as configured (no such interface, wrong bit rate, bus-off, bus overloaded, [rt].cpu offline, \
privileges missing with [rt].require_realtime, a wake-up a whole period late).

Exit status: 0 if nothing failed (warnings included), 1 if any check failed or the \
configuration could not be read.",
    after_help = "Examples:
  fracaxis doctor --config config/piidd-h.toml
  fracaxis doctor --config config/piidd-h.toml --json
  fracaxis doctor --config config/piidd-h.toml --quick    # no measurement, well under a second"
)]
pub struct Args {
    /// The daemon's configuration file: its [rt], [controller].period, [drive].interface and
    /// [bus] are what is checked (without it: the real-time thread's defaults, no CAN checks).
    #[arg(long, value_name = "FILE")]
    config: Option<PathBuf>,
    /// Print the report as JSON: {"findings":[{"check","verdict","seen","advice"}],
    /// "measurement", "needs"}.
    #[arg(long)]
    json: bool,
    /// Skip the measurement (the checks take well under a second).
    #[arg(long)]
    quick: bool,
}

pub fn run(a: Args) -> Result<ExitCode, Box<dyn std::error::Error>> {
    let needs = match &a.config {
        Some(path) => Needs::of(&AxesConfig::load(path)?),
        None => Needs::defaults(),
    };
    let options = Options {
        measure: (!a.quick).then_some(measure::DEFAULT_DURATION),
        ..Options::default()
    };
    let report = doctor::run(&needs, &options);
    if a.json {
        println!("{}", serde_json::to_string_pretty(&report)?);
    } else {
        print!("{report}");
    }
    Ok(if report.worst() == Verdict::Fail {
        ExitCode::from(1)
    } else {
        ExitCode::SUCCESS
    })
}
