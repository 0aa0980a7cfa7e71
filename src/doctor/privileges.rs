//! The privileges the real-time thread needs, as this process holds them: `SCHED_FIFO` at
//! `[rt].priority` (RLIMIT_RTPRIO ≥ it, or CAP_SYS_NICE), `mlockall` (RLIMIT_MEMLOCK unlimited,
//! or CAP_IPC_LOCK), and the kernel's RT throttling.
//!
//! The limits and capabilities are this process's (`/proc/self/limits`, `/proc/self/status`):
//! run as the daemon's user they are the daemon's, but for what its unit adds (`LimitRTPRIO=`,
//! `AmbientCapabilities=`). Reads only.

use super::{Finding, Needs, Root, Verdict};

const LIMITS: &str = "/proc/self/limits";
const STATUS: &str = "/proc/self/status";
const RT_RUNTIME: &str = "/proc/sys/kernel/sched_rt_runtime_us";
const RT_PERIOD: &str = "/proc/sys/kernel/sched_rt_period_us";

/// CAP_IPC_LOCK's bit in a capability mask.
pub const CAP_IPC_LOCK: u32 = 14;
/// CAP_SYS_NICE's bit in a capability mask.
pub const CAP_SYS_NICE: u32 = 23;

/// A resource limit: a number, or unlimited.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Limit {
    /// No limit.
    Unlimited,
    /// This many (bytes, or the priority).
    Value(u64),
}

impl std::fmt::Display for Limit {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Limit::Unlimited => f.write_str("unlimited"),
            Limit::Value(v) => write!(f, "{v}"),
        }
    }
}

/// The soft limit named `name` ("Max realtime priority") in the text of `/proc/PID/limits`.
pub fn soft_limit(limits: &str, name: &str) -> Option<Limit> {
    let line = limits.lines().find(|l| l.starts_with(name))?;
    let soft = line[name.len()..].split_whitespace().next()?;
    if soft == "unlimited" {
        Some(Limit::Unlimited)
    } else {
        soft.parse().ok().map(Limit::Value)
    }
}

/// The effective capability mask (`CapEff:`) in the text of `/proc/PID/status`.
pub fn effective_caps(status: &str) -> Option<u64> {
    let hex = status
        .lines()
        .find_map(|l| l.strip_prefix("CapEff:"))?
        .trim();
    u64::from_str_radix(hex, 16).ok()
}

fn uid(status: &str) -> Option<String> {
    status
        .lines()
        .find_map(|l| l.strip_prefix("Uid:"))
        .and_then(|l| l.split_whitespace().nth(1))
        .map(str::to_string)
}

/// `privileges.rtprio`, `privileges.memlock`, `privileges.rt_throttling`.
pub fn check(root: &Root, needs: &Needs) -> Vec<Finding> {
    let limits = root.read(LIMITS);
    let status = root.read(STATUS);
    let caps = status.as_deref().and_then(effective_caps);
    let who = status
        .as_deref()
        .and_then(uid)
        .map(|u| format!(" (this process, uid {u})"))
        .unwrap_or_default();
    let has = |bit: u32| caps.is_some_and(|c| c & (1 << bit) != 0);
    // Without the privilege the daemon runs on with a warning, unless [rt].require_realtime.
    let missing = if needs.require_realtime {
        Verdict::Fail
    } else {
        Verdict::Warn
    };
    let mut out = Vec::new();

    const RTPRIO: &str = "privileges.rtprio";
    match limits
        .as_deref()
        .and_then(|l| soft_limit(l, "Max realtime priority"))
    {
        None => out.push(Finding::unreadable(RTPRIO, LIMITS)),
        Some(limit) => {
            let enough = match limit {
                Limit::Unlimited => true,
                Limit::Value(v) => v >= needs.priority as u64,
            };
            let seen = format!(
                "RLIMIT_RTPRIO {limit}, CAP_SYS_NICE {}{who}; [rt].priority {}",
                if has(CAP_SYS_NICE) {
                    "held"
                } else {
                    "not held"
                },
                needs.priority
            );
            out.push(if enough || has(CAP_SYS_NICE) {
                Finding::pass(RTPRIO, seen)
            } else {
                Finding::new(
                    RTPRIO,
                    missing,
                    seen,
                    format!(
                        "SCHED_FIFO {} is refused: the loop runs as an ordinary thread. The unit \
                         gives it (LimitRTPRIO=99, AmbientCapabilities=CAP_SYS_NICE); started by \
                         hand, add `USER - rtprio 99` to /etc/security/limits.d/fracaxis.conf and \
                         log in again",
                        needs.priority
                    ),
                )
            });
        }
    }

    const MEMLOCK: &str = "privileges.memlock";
    match limits
        .as_deref()
        .and_then(|l| soft_limit(l, "Max locked memory"))
    {
        None => out.push(Finding::unreadable(MEMLOCK, LIMITS)),
        Some(limit) => {
            let seen = format!(
                "RLIMIT_MEMLOCK {limit}{}, CAP_IPC_LOCK {}{who}",
                if limit == Limit::Unlimited {
                    ""
                } else {
                    " bytes"
                },
                if has(CAP_IPC_LOCK) {
                    "held"
                } else {
                    "not held"
                }
            );
            out.push(if limit == Limit::Unlimited || has(CAP_IPC_LOCK) {
                Finding::pass(MEMLOCK, seen)
            } else {
                Finding::new(
                    MEMLOCK,
                    missing,
                    seen,
                    "mlockall(MCL_CURRENT | MCL_FUTURE) needs an unlimited RLIMIT_MEMLOCK or \
                     CAP_IPC_LOCK, else a page fault can stall the loop: the unit gives it \
                     (LimitMEMLOCK=infinity); by hand, `USER - memlock unlimited` in \
                     /etc/security/limits.d/fracaxis.conf",
                )
            });
        }
    }

    const THROTTLE: &str = "privileges.rt_throttling";
    let period = root
        .read(RT_PERIOD)
        .and_then(|p| p.parse::<i64>().ok())
        .unwrap_or(1_000_000);
    match root.read(RT_RUNTIME).map(|r| r.parse::<i64>()) {
        None => out.push(Finding::unreadable(THROTTLE, RT_RUNTIME)),
        Some(Err(_)) => out.push(Finding::new(
            THROTTLE,
            Verdict::Warn,
            format!("{RT_RUNTIME} is not a number"),
            "",
        )),
        Some(Ok(-1)) => out.push(Finding::pass(
            THROTTLE,
            "sched_rt_runtime_us -1: real-time threads are never throttled (a runaway \
             SCHED_FIFO thread can starve its CPU)",
        )),
        Some(Ok(runtime)) => {
            let share = runtime as f64 / period as f64 * 100.0;
            out.push(Finding::new(
                THROTTLE,
                Verdict::Warn,
                format!(
                    "sched_rt_runtime_us {runtime} of sched_rt_period_us {period}: real-time \
                     threads are stopped for the rest of each period once they have run \
                     {share:.0} % of it"
                ),
                format!(
                    "the loop itself runs far less than {share:.0} % of its CPU, but when other \
                     real-time threads share it the throttle stops them all, the loop included, \
                     for {} ms; on a control PC whose RT threads are known, \
                     `sysctl kernel.sched_rt_runtime_us=-1` (in /etc/sysctl.d/) removes it",
                    (period - runtime).max(0) / 1000
                ),
            ));
        }
    }
    out
}
