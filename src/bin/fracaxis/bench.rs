//! `fracaxis bench`: measurements that go into BENCHMARKS.md. They report times; nothing here
//! asserts one.
//!
//! * `bench loop` — the RT thread's wake-up latency while it runs the daemon's axis cycle on the
//!   in-memory bus (to compare with `cyclictest` at the same period and priority:
//!   `scripts/bench-loop`);
//! * `bench cycle` — the same run read for the exchange: missed TPDOs, overruns, faults, latency
//!   and compute time, at a given period for N cycles;
//! * `bench sim` — simulated steps per second.

use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use fracaxis::axis::MAX_AXES;
use fracaxis::bench::{
    run_axis_bench, run_axis_bench_on, AxisBenchReport, AxisBenchSpec, RotorThreads,
};
use fracaxis::bus::socketcan::SocketCanBus;

use fracaxis::config::Config;
use fracaxis::control::tuning::{rho_max, tune};
use fracaxis::control::{Gains, TuneSpec};
use fracaxis::sim::{simulate, simulate_batch, SimSpec};

use crate::output::{AxisChoice, CliResult};

/// Benchmarks: the real-time loop (against cyclictest), the full CAN cycle, simulation throughput.
#[derive(clap::Args, Debug)]
pub struct Args {
    #[command(subcommand)]
    what: What,
}

#[derive(clap::Subcommand, Debug)]
enum What {
    /// Wake-up latency (p50/p99/p99.9/max) and overruns of the daemon's RT thread running its axis
    /// cycle on the in-memory bus against the virtual rotor (compare: scripts/bench-loop).
    Loop(LoopArgs),
    /// The full cycle SYNC → TPDO1 → law → RPDO1 at a period for N cycles: missed exchanges,
    /// overruns, faults, latency and cycle time.
    Cycle(LoopArgs),
    Sim(SimArgs),
}

/// The daemon's RT thread and axis cycle on the in-memory bus against the virtual rotor (in its
/// own thread): `loop` reports the wake-up latency (p50/p99/p99.9/max) and overruns, `cycle`
/// adds missed exchanges (TPDO1 not in time), faults, moves and compute time.
#[derive(clap::Args, Debug)]
struct LoopArgs {
    /// Cycle period: a number with a unit (500us, 1ms) or a bare number of µs (as cyclictest -i).
    #[arg(long, default_value = "1ms", value_parser = parse_period)]
    period: Duration,
    /// Cycles to run.
    #[arg(long, default_value_t = 10_000)]
    cycles: u64,
    /// Axes on the one bus (`bench cycle`): nodes 1…N, each the configuration's axis, one SYNC
    /// per period for all.
    #[arg(long, default_value_t = 1, value_parser = clap::value_parser!(u64).range(1..=MAX_AXES as u64))]
    axes: u64,
    /// How the virtual rotor serves the nodes: one thread answering them in turn, or a thread
    /// (and bus endpoint or socket) per node, as each drive has its own processor. On a machine
    /// with few CPUs one thread wakes less (BENCHMARKS.md §7).
    #[arg(long, value_enum, default_value_t = RotorThreadsArg::One)]
    rotor_threads: RotorThreadsArg,
    /// SCHED_FIFO priority of the RT thread (1…99).
    #[arg(long, default_value_t = 80)]
    priority: i32,
    /// SCHED_FIFO priority of the virtual rotor's thread (0: normal scheduling). Default: one
    /// below --priority.
    #[arg(long)]
    rotor_priority: Option<i32>,
    /// Pin the RT thread to this CPU.
    #[arg(long)]
    cpu: Option<usize>,
    /// How long to wait for TPDO1 after SYNC (same units as --period); default a third of the
    /// period.
    #[arg(long, value_parser = parse_period)]
    tpdo_timeout: Option<Duration>,
    /// The virtual drive's SYNC watchdog (same units as --period; 0 turns it off). A real drive's
    /// would be about three periods; the default is long so that one stall of a loaded,
    /// non-PREEMPT_RT machine shows as missed exchanges instead of ending the run with the drive
    /// in NMT pre-operational.
    #[arg(long, default_value = "50ms", value_parser = parse_watchdog)]
    drive_sync_timeout: Duration,
    /// Hold position instead of moving back and forth.
    #[arg(long)]
    hold: bool,
    /// `loop` only: run the RT thread with an empty cycle (no bus, no rotor) — the thread's own
    /// timing, as cyclictest measures its own.
    #[arg(long)]
    idle: bool,
    /// Run over this SocketCAN interface (e.g. vcan0: one socket for the host, one for the
    /// virtual rotor) instead of the in-memory bus.
    #[arg(long, value_name = "IFACE")]
    iface: Option<String>,
    /// The axis (default: the paper's PII½DD½ C_H, config/piidd-h.toml, built in).
    #[arg(long, value_name = "FILE")]
    config: Option<PathBuf>,
    #[command(flatten)]
    axis: AxisChoice,
    /// Print one JSON object.
    #[arg(long)]
    json: bool,
}

#[derive(clap::ValueEnum, Clone, Copy, Debug)]
enum RotorThreadsArg {
    /// One thread for every node.
    One,
    /// One thread per node.
    PerNode,
}

/// The paper's C_H axis, so `bench loop` runs without a file.
const PAPER_CH: &str = include_str!("../../../config/piidd-h.toml");

fn parse_watchdog(s: &str) -> Result<Duration, String> {
    if s.trim() == "0" {
        return Ok(Duration::ZERO);
    }
    parse_period(s)
}

fn parse_period(s: &str) -> Result<Duration, String> {
    let s = s.trim();
    let split = s
        .find(|c: char| !(c.is_ascii_digit() || c == '.'))
        .unwrap_or(s.len());
    let (num, unit) = s.split_at(split);
    let v: f64 = num
        .parse()
        .map_err(|_| format!("{s:?} is not a duration (try 500us or 1ms)"))?;
    let scale = match unit.trim() {
        "" | "us" | "µs" => 1e-6,
        "ns" => 1e-9,
        "ms" => 1e-3,
        "s" => 1.0,
        u => return Err(format!("unknown unit {u:?} (ns, us, ms, s)")),
    };
    let secs = v * scale;
    if !(secs.is_finite() && secs > 0.0 && secs <= 1.0) {
        return Err(format!("{s:?} must be more than 0 and at most 1 s"));
    }
    Ok(Duration::from_secs_f64(secs))
}

/// Simulated steps per second for one configuration's move, and for a sweep of ρ over
/// (1, ρ_max) run as one batch (the configuration must have a `[controller.tune]` table for the
/// sweep; without one only the single move is timed).
#[derive(clap::Args, Debug)]
struct SimArgs {
    /// Configuration file (the paper's C_H case: config/piidd-h.toml).
    #[arg(long, value_name = "FILE")]
    config: PathBuf,
    #[command(flatten)]
    axis: AxisChoice,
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
        What::Loop(l) => bench_axis(l, false),
        What::Cycle(l) => bench_axis(l, true),
        What::Sim(s) => bench_sim(s),
    }
}

fn bench_axis(a: LoopArgs, full: bool) -> CliResult {
    if a.idle {
        if full {
            return Err("--idle is for `bench loop`: `bench cycle` measures the exchange".into());
        }
        return bench_idle(&a);
    }
    let config = match &a.config {
        Some(p) => a.axis.load(p)?,
        None => Config::parse(PAPER_CH, Path::new("config/piidd-h.toml"))?,
    };
    let rotor_priority = match a.rotor_priority {
        Some(0) => None,
        Some(p) => Some(p),
        None => Some((a.priority - 1).max(1)),
    };
    let spec = AxisBenchSpec {
        config,
        period: a.period,
        axes: a.axes as usize,
        rotor_threads: match a.rotor_threads {
            RotorThreadsArg::PerNode => RotorThreads::PerNode,
            RotorThreadsArg::One => RotorThreads::One,
        },
        cycles: a.cycles,
        priority: a.priority,
        rotor_priority,
        cpu: a.cpu,
        tpdo_timeout: a.tpdo_timeout,
        moves: !a.hold,
        drive_sync_timeout: Some(a.drive_sync_timeout).filter(|d| !d.is_zero()),
        rotor_faults: Vec::new(),
    };
    let r = match &a.iface {
        None => run_axis_bench(&spec)?,
        Some(i) => {
            let open = || SocketCanBus::open(i).map_err(|e| format!("CAN interface {i}: {e}"));
            let rotor_buses = match spec.rotor_threads {
                RotorThreads::One => 1,
                RotorThreads::PerNode => spec.axes,
            };
            let buses = (0..rotor_buses)
                .map(|_| open())
                .collect::<Result<Vec<_>, _>>()?;
            run_axis_bench_on(&spec, open()?, buses)?
        }
    };
    for w in &r.rt.startup.warnings {
        eprintln!("fracaxis: warning: REAL-TIME NOT GUARANTEED: {w}");
    }
    if rotor_priority.is_some() && !r.rotor_realtime {
        eprintln!("fracaxis: warning: the virtual rotor runs without SCHED_FIFO (not permitted)");
    }
    let v = report_json(&spec, &r, a.iface.as_deref().unwrap_or("memory"));
    if a.json {
        println!("{v}");
        return Ok(());
    }
    print!("{}", report_text(&v, full));
    if full {
        for (k, f) in &r.faults {
            println!("  fault at cycle {k}: {}", f.label());
        }
    }
    Ok(())
}

/// The text report, read from the JSON one by name (so that the two say the same).
fn report_text(v: &serde_json::Value, full: bool) -> String {
    let f = |path: &[&str]| {
        path.iter()
            .fold(v, |v, k| &v[*k])
            .as_f64()
            .unwrap_or(f64::NAN)
    };
    let n = |key: &str| v[key].as_u64().unwrap_or(0);
    let mut out = format!(
        "{} cycles of {} µs at SCHED_FIFO {} ({}): wake-up latency p50 {:.1} µs, p99 {:.1} µs, p99.9 {:.1} µs, max {:.1} µs; {} overruns, {} missed phases\n",
        n("cycles"),
        f(&["period_us"]),
        n("priority"),
        if v["realtime"].as_bool() == Some(true) { "real-time" } else { "NOT real-time" },
        f(&["latency_us", "p50"]),
        f(&["latency_us", "p99"]),
        f(&["latency_us", "p999"]),
        f(&["latency_us", "max"]),
        n("overruns"),
        n("missed_phases"),
    );
    if full {
        out += &format!(
            "exchanges: {} missed (TPDO1 not within {:.0} µs of SYNC) in {} of {} cycles",
            n("missed_exchanges"),
            f(&["tpdo_timeout_us"]),
            n("cycles_with_miss"),
            n("cycles"),
        );
        if n("axes") > 1 {
            out += &format!(", per axis {}", v["missed_per_axis"]);
        }
        let enabled = match v["enabled_at_cycle"].as_u64() {
            Some(k) => format!("enabled at cycle {k}"),
            None => "never enabled".to_string(),
        };
        out += &format!(
            "; {} faults, {} moves completed, {enabled}, {} telemetry items dropped\n",
            n("faults"),
            n("moves_completed"),
            n("telemetry_dropped"),
        );
        out += &format!(
            "cycle time (SYNC → TPDO1 → law → RPDO1): p50 {:.1} µs, p99 {:.1} µs, p99.9 {:.1} µs, max {:.1} µs\n",
            f(&["compute_us", "p50"]),
            f(&["compute_us", "p99"]),
            f(&["compute_us", "p999"]),
            f(&["compute_us", "max"]),
        );
    }
    out
}

fn bench_idle(a: &LoopArgs) -> CliResult {
    let r = fracaxis::rt::run_idle_loop(a.period, a.cycles, a.priority)?;
    for w in &r.startup.warnings {
        eprintln!("fracaxis: warning: REAL-TIME NOT GUARANTEED: {w}");
    }
    let us = |ns: Option<u64>| ns.map(|n| n as f64 / 1e3);
    let l = &r.latency;
    let v = serde_json::json!({
        "idle": true,
        "period_us": a.period.as_secs_f64() * 1e6,
        "priority": r.startup.priority,
        "realtime": r.startup.realtime,
        "cycles": r.cycles,
        "overruns": r.overruns,
        "missed_phases": r.missed_phases,
        "latency_us": {
            "p50": us(l.percentile(50.0)),
            "p99": us(l.percentile(99.0)),
            "p999": us(l.percentile(99.9)),
            "max": us(l.max()),
        },
    });
    if a.json {
        println!("{v}");
    } else {
        let f = |p: &str| v["latency_us"][p].as_f64().unwrap_or(f64::NAN);
        println!(
            "{} empty cycles of {:?} at SCHED_FIFO {}: wake-up latency p50 {:.1} µs, p99 {:.1} µs, p99.9 {:.1} µs, max {:.1} µs; {} overruns",
            r.cycles, a.period, r.startup.priority, f("p50"), f("p99"), f("p999"), f("max"), r.overruns
        );
    }
    Ok(())
}

fn report_json(spec: &AxisBenchSpec, r: &AxisBenchReport, bus: &str) -> serde_json::Value {
    let us = |ns: Option<u64>| ns.map(|n| n as f64 / 1e3);
    let lat = &r.rt.latency;
    let cmp = &r.rt.compute;
    let tpdo_timeout = spec
        .tpdo_timeout
        .unwrap_or_else(|| spec.period / 3)
        .as_secs_f64()
        * 1e6;
    serde_json::json!({
        "period_us": spec.period.as_secs_f64() * 1e6,
        "axes": spec.axes,
        "rotor_threads": spec.rotor_threads.label(),
        "missed_per_axis": r.missed_per_axis,
        "cycles_with_miss": r.cycles_with_miss,
        "bus": bus,
        "priority": r.rt.startup.priority,
        "realtime": r.rt.startup.realtime,
        "cycles": r.rt.cycles,
        "overruns": r.rt.overruns,
        "missed_phases": r.rt.missed_phases,
        "latency_us": {
            "p50": us(lat.percentile(50.0)),
            "p99": us(lat.percentile(99.0)),
            "p999": us(lat.percentile(99.9)),
            "max": us(lat.max()),
        },
        "compute_us": {
            "p50": us(cmp.percentile(50.0)),
            "p99": us(cmp.percentile(99.0)),
            "p999": us(cmp.percentile(99.9)),
            "max": us(cmp.max()),
        },
        "tpdo_timeout_us": tpdo_timeout,
        "drive_sync_timeout_us": spec.drive_sync_timeout.map(|d| d.as_secs_f64() * 1e6),
        "missed_exchanges": r.missed_exchanges,
        "faults": r.fault_count,
        "fault_kinds": r.faults.iter().map(|(k, f)| serde_json::json!({"cycle": k, "fault": f.label()})).collect::<Vec<_>>(),
        "moves_completed": r.moves_completed,
        "enabled_at_cycle": r.enabled_at,
        "telemetry_dropped": r.telemetry_dropped,
        "rotor_realtime": r.rotor_realtime,
    })
}

fn bench_sim(a: SimArgs) -> CliResult {
    if a.repeat == 0 {
        return Err("--repeat must be at least 1".into());
    }
    let c = a.axis.load(&a.config)?;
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
        simulate_batch(&specs)?; // warm-up
        let t0 = Instant::now();
        let metrics = simulate_batch(&specs)?;
        let mut best = (f64::INFINITY, 0.0);
        for (m, &rho) in metrics.iter().zip(&rhos) {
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

#[cfg(test)]
mod tests {
    use super::*;

    /// Every figure of the text comes from the JSON key of its name: distinct values in each
    /// key, read back in their places (the text once printed cycles_with_miss as the TPDO
    /// timeout and the timeout as the cycle count).
    #[test]
    fn the_text_says_what_the_json_says() {
        let v = serde_json::json!({
            "period_us": 2000.0, "axes": 3, "priority": 80, "realtime": true,
            "cycles": 1000, "overruns": 11, "missed_phases": 12,
            "latency_us": {"p50": 1.5, "p99": 2.5, "p999": 3.5, "max": 4.5},
            "compute_us": {"p50": 5.5, "p99": 6.5, "p999": 7.5, "max": 8.5},
            "tpdo_timeout_us": 666.666, "missed_exchanges": 9, "cycles_with_miss": 4,
            "missed_per_axis": [1, 3, 5], "faults": 2, "moves_completed": 13,
            "enabled_at_cycle": 6, "telemetry_dropped": 14,
        });
        let text = report_text(&v, true);
        for part in [
            "1000 cycles of 2000 µs at SCHED_FIFO 80 (real-time)",
            "p50 1.5 µs, p99 2.5 µs, p99.9 3.5 µs, max 4.5 µs; 11 overruns, 12 missed phases",
            "exchanges: 9 missed (TPDO1 not within 667 µs of SYNC) in 4 of 1000 cycles, per axis [1,3,5]",
            "2 faults, 13 moves completed, enabled at cycle 6, 14 telemetry items dropped",
            "p50 5.5 µs, p99 6.5 µs, p99.9 7.5 µs, max 8.5 µs",
        ] {
            assert!(text.contains(part), "{part:?} not in:\n{text}");
        }
        // `bench loop` prints the first line only.
        assert_eq!(report_text(&v, false).lines().count(), 1);
    }
}
