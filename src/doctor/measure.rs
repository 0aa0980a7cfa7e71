//! The short measurement: the loop's own timer alone (an empty cycle on the real-time thread,
//! set up as `fracaxis run` sets it up: `[rt].priority`, `[rt].cpu`, memory locked, no
//! `/dev/cpu_dma_latency` request) at the loop's period for a few seconds, and `cyclictest`
//! (rt-tests) for as long at the same period and priority when it is installed, with
//! `--laptop` so that it too leaves the idle states alone.
//!
//! The verdict is on the worst wake-up against the period: a wake-up later than a whole period
//! is a missed cycle. This runs a real-time thread and, with `cyclictest`, a child process; it
//! changes no setting of the machine.

use std::time::Duration;

use serde::Serialize;

use super::{Finding, Needs, Verdict};
use crate::rt::{self, IdleCycle, RtConfig, SchedPolicy};

/// How long `fracaxis doctor` measures without `--quick`.
pub const DEFAULT_DURATION: Duration = Duration::from_secs(3);
/// A worst wake-up above this share of the period leaves little of it to the cycle: a warning.
pub const WARN_SHARE: f64 = 0.10;

/// Wake-up latency figures, µs.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Latency {
    /// Wake-ups measured.
    pub samples: u64,
    /// Median, µs.
    pub p50_us: f64,
    /// 99th percentile, µs.
    pub p99_us: f64,
    /// Largest, µs.
    pub max_us: f64,
}

/// What the measurement found.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Measurement {
    /// The period measured at, µs.
    pub period_us: f64,
    /// How long each run lasted, s.
    pub duration_s: f64,
    /// The loop's timer (`None` if the real-time thread could not be started: `error` says why).
    pub fracaxis: Option<Latency>,
    /// The scheduling the thread got (`SCHED_FIFO 80`, or the fallback).
    pub scheduling: String,
    /// The thread's warnings (SCHED_FIFO or mlockall refused).
    pub warnings: Vec<String>,
    /// Deadlines skipped whole.
    pub missed_phases: u64,
    /// `cyclictest` at the same period and priority, when installed.
    pub cyclictest: Option<Latency>,
    /// Why a run could not be made.
    pub error: Option<String>,
}

/// Runs the loop's timer for `duration` at the period of `needs`, then `cyclictest` if found.
pub fn measure(needs: &Needs, duration: Duration) -> Measurement {
    let period = Duration::from_secs_f64(needs.period);
    let cycles = (duration.as_secs_f64() / needs.period).ceil().max(1.0) as u64;
    let config = RtConfig {
        priority: needs.priority,
        cpu: needs.cpu,
        period,
        ..RtConfig::default()
    };
    let mut m = Measurement {
        period_us: needs.period * 1e6,
        duration_s: duration.as_secs_f64(),
        fracaxis: None,
        scheduling: String::new(),
        warnings: Vec::new(),
        missed_phases: 0,
        cyclictest: None,
        error: None,
    };
    match rt::spawn(config, IdleCycle { cycles }).and_then(|h| h.join()) {
        Ok((report, _)) => {
            let s = report.latency.summary();
            let us = |ns: Option<u64>| ns.map_or(f64::NAN, |v| v as f64 / 1e3);
            m.fracaxis = Some(Latency {
                samples: s.count,
                p50_us: us(s.p50_ns),
                p99_us: us(s.p99_ns),
                max_us: us(s.max_ns),
            });
            m.scheduling = match report.startup.policy {
                SchedPolicy::Fifo => format!("SCHED_FIFO {}", report.startup.priority),
                other => format!("{other:?} (not SCHED_FIFO)"),
            };
            m.warnings = report
                .startup
                .warnings
                .iter()
                .map(|w| w.to_string())
                .collect();
            m.missed_phases = report.missed_phases;
        }
        Err(e) => m.error = Some(e.to_string()),
    }
    m.cyclictest = cyclictest(needs, duration);
    m
}

/// Runs `cyclictest` (if it is on PATH) for `duration` at the period and priority of `needs`.
fn cyclictest(needs: &Needs, duration: Duration) -> Option<Latency> {
    let period_us = (needs.period * 1e6).round().max(1.0) as u64;
    let mut cmd = std::process::Command::new("cyclictest");
    cmd.args([
        "-q",
        "-m",
        "--laptop",
        "-t",
        "1",
        &format!("-D{}", duration.as_secs().max(1)),
        &format!("-i{period_us}"),
        &format!("-p{}", needs.priority),
        &format!("-h{period_us}"),
    ]);
    if let Some(cpu) = needs.cpu {
        cmd.arg(format!("-a{cpu}"));
    }
    let out = cmd.stderr(std::process::Stdio::null()).output().ok()?;
    if !out.status.success() {
        return None;
    }
    parse_cyclictest_histogram(&String::from_utf8_lossy(&out.stdout))
}

/// The figures of `cyclictest -q -h N -t 1`'s output: histogram rows `BUCKET_US COUNT` give p50
/// and p99 (overflows count as beyond the last bucket), `# Max Latencies:` the largest.
pub fn parse_cyclictest_histogram(text: &str) -> Option<Latency> {
    let mut rows: Vec<(u64, u64)> = Vec::new();
    let mut max = None;
    let mut overflows = 0u64;
    for line in text.lines() {
        if let Some(v) = line.strip_prefix("# Max Latencies:") {
            max = v
                .split_whitespace()
                .next()
                .and_then(|x| x.parse::<u64>().ok());
        } else if let Some(v) = line.strip_prefix("# Histogram Overflows:") {
            overflows = v
                .split_whitespace()
                .next()
                .and_then(|x| x.parse().ok())
                .unwrap_or(0);
        } else if !line.starts_with('#') {
            let mut f = line.split_whitespace().map(|x| x.parse::<u64>());
            if let (Some(Ok(b)), Some(Ok(c))) = (f.next(), f.next()) {
                rows.push((b, c));
            }
        }
    }
    let max = max?;
    let total: u64 = rows.iter().map(|r| r.1).sum::<u64>() + overflows;
    if total == 0 {
        return None;
    }
    let pct = |p: f64| -> f64 {
        let rank = (p * total as f64).ceil() as u64;
        let mut seen = 0;
        for (b, c) in &rows {
            seen += c;
            if seen >= rank {
                return *b as f64;
            }
        }
        max as f64
    };
    Some(Latency {
        samples: total,
        p50_us: pct(0.50),
        p99_us: pct(0.99),
        max_us: max as f64,
    })
}

/// `measure.timer`: the verdict on the loop's worst wake-up against the period.
pub fn finding(m: &Measurement) -> Finding {
    const CHECK: &str = "measure.timer";
    let Some(f) = &m.fracaxis else {
        return Finding::new(
            CHECK,
            Verdict::Warn,
            format!(
                "the real-time thread did not start: {}",
                m.error.as_deref().unwrap_or("unknown")
            ),
            "",
        );
    };
    let mut seen = format!(
        "{:.0} s at {} µs, {}: wake-up p50 {:.0} µs, p99 {:.0} µs, max {:.0} µs ({:.1} % of the \
         period), {} phases missed",
        m.duration_s,
        m.period_us,
        m.scheduling,
        f.p50_us,
        f.p99_us,
        f.max_us,
        f.max_us / m.period_us * 100.0,
        m.missed_phases
    );
    match &m.cyclictest {
        Some(c) => seen.push_str(&format!(
            "; cyclictest: p50 {:.0} µs, p99 {:.0} µs, max {:.0} µs",
            c.p50_us, c.p99_us, c.max_us
        )),
        None => seen.push_str("; cyclictest not run (not installed, or it failed)"),
    }
    let share = f.max_us / m.period_us;
    if f.max_us >= m.period_us || m.missed_phases > 0 {
        Finding::new(
            CHECK,
            Verdict::Fail,
            seen,
            "a wake-up a whole period late is a missed cycle even with nothing to compute: this \
             machine cannot hold the period now; act on the warnings above (PREEMPT_RT, \
             isolation, idle states) or lengthen [controller].period",
        )
    } else if share > WARN_SHARE || !m.warnings.is_empty() {
        Finding::new(
            CHECK,
            Verdict::Warn,
            seen,
            format!(
                "the worst wake-up takes more than {:.0} % of the period from the cycle (CAN \
                 exchange and law){}; act on the warnings above",
                WARN_SHARE * 100.0,
                if m.warnings.is_empty() {
                    String::new()
                } else {
                    format!(" and the thread ran degraded: {}", m.warnings.join("; "))
                }
            ),
        )
    } else {
        Finding::pass(CHECK, seen)
    }
}
