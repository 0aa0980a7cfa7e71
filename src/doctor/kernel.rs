//! The kernel: PREEMPT_RT, and the clock source the loop's timer reads.
//!
//! `/sys/kernel/realtime` reads `1` on a PREEMPT_RT kernel (mainline since 6.12, and Debian's
//! `-rt` kernels); older RT kernels say `PREEMPT_RT` in `uname -v`, which the kernel also gives
//! as `/proc/sys/kernel/version`. Reads only.

use super::{Finding, Root, Verdict};

const REALTIME: &str = "/sys/kernel/realtime";
const VERSION: &str = "/proc/sys/kernel/version";
const CLOCKSOURCE: &str = "/sys/devices/system/clocksource/clocksource0/current_clocksource";
const AVAILABLE: &str = "/sys/devices/system/clocksource/clocksource0/available_clocksource";

/// Is the kernel PREEMPT_RT (`/sys/kernel/realtime` is 1, or `uname -v` says PREEMPT_RT)?
pub fn is_realtime(root: &Root) -> bool {
    root.read(REALTIME).as_deref() == Some("1")
        || root
            .read(VERSION)
            .is_some_and(|v| v.split_whitespace().any(|w| w == "PREEMPT_RT"))
}

/// `kernel.preempt_rt` and `kernel.clocksource`.
pub fn check(root: &Root) -> Vec<Finding> {
    vec![preempt_rt(root), clocksource(root)]
}

fn preempt_rt(root: &Root) -> Finding {
    const CHECK: &str = "kernel.preempt_rt";
    let flag = root.read(REALTIME);
    let version = root.read(VERSION);
    if flag.is_none() && version.is_none() {
        return Finding::unreadable(CHECK, VERSION);
    }
    let seen = format!(
        "{REALTIME}: {}; uname -v: {}",
        flag.as_deref().unwrap_or("absent"),
        version.as_deref().unwrap_or("unknown")
    );
    if is_realtime(root) {
        Finding::pass(CHECK, seen)
    } else {
        Finding::new(
            CHECK,
            Verdict::Warn,
            seen,
            "not a PREEMPT_RT kernel: interrupt handlers and softirqs cannot be preempted by the \
             loop, so wake-ups can be late by milliseconds under load; install one (Debian: \
             apt-get install linux-image-rt-amd64) and boot it",
        )
    }
}

fn clocksource(root: &Root) -> Finding {
    const CHECK: &str = "kernel.clocksource";
    let Some(current) = root.read(CLOCKSOURCE) else {
        return Finding::unreadable(CHECK, CLOCKSOURCE);
    };
    let available = root.read(AVAILABLE).unwrap_or_default();
    let seen = format!("{current} (available: {available})");
    match current.as_str() {
        "acpi_pm" | "hpet" | "jiffies" => Finding::new(
            CHECK,
            Verdict::Warn,
            seen,
            format!(
                "{current} is slow to read (an I/O access per clock read, no vDSO): the kernel \
                 fell back from tsc, which it found unstable; check the firmware's power and \
                 C-state settings, and if the TSC is known good boot with tsc=reliable"
            ),
        ),
        _ => Finding::pass(CHECK, seen),
    }
}
