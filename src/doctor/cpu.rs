//! The CPUs: isolation of the loop's CPU (`isolcpus`, `nohz_full`, `rcu_nocbs` on the kernel
//! command line, `[rt].cpu`, the unit's `CPUAffinity=`), the cpufreq governor, the deepest idle
//! state's exit latency, and transparent huge pages. Reads only.

use super::{format_cpu_list, parse_cpu_list, Finding, Needs, Root, Verdict};

const CMDLINE: &str = "/proc/cmdline";
const ONLINE: &str = "/sys/devices/system/cpu/online";
const THP: &str = "/sys/kernel/mm/transparent_hugepage/enabled";
/// An idle state that takes longer than this to leave delays a wake-up noticeably, µs (C1 and
/// polling take 0–2 µs; C3 and deeper take tens to hundreds).
pub const IDLE_LATENCY_WARN_US: u64 = 10;

/// The CPU list given to `name=` on the kernel command line `cmdline` (flags such as
/// `isolcpus=managed_irq,domain,` skipped); `None` if the parameter is absent.
pub fn cmdline_cpus(cmdline: &str, name: &str) -> Option<Vec<usize>> {
    cmdline
        .split_whitespace()
        .take_while(|w| *w != "--")
        .filter_map(|w| w.strip_prefix(name)?.strip_prefix('='))
        .last()
        .map(|v| parse_cpu_list(v).unwrap_or_default())
}

/// `cpu.isolation`, `cpu.governor`, `cpu.idle_states`, `cpu.thp`.
pub fn check(root: &Root, needs: &Needs) -> Vec<Finding> {
    let online = root.read(ONLINE).and_then(|t| parse_cpu_list(&t));
    // The CPUs the loop may run on: its own, or every online one.
    let loop_cpus: Vec<usize> = match (needs.cpu, &online) {
        (Some(c), _) => vec![c],
        (None, Some(all)) => all.clone(),
        (None, None) => vec![0],
    };
    vec![
        isolation(root, needs, online.as_deref()),
        governor(root, &loop_cpus),
        idle_states(root, &loop_cpus),
        thp(root),
    ]
}

fn isolation(root: &Root, needs: &Needs, online: Option<&[usize]>) -> Finding {
    const CHECK: &str = "cpu.isolation";
    let Some(cmdline) = root.read(CMDLINE) else {
        return Finding::unreadable(CHECK, CMDLINE);
    };
    let isol = cmdline_cpus(&cmdline, "isolcpus").unwrap_or_default();
    let nohz = cmdline_cpus(&cmdline, "nohz_full").unwrap_or_default();
    let rcu = cmdline_cpus(&cmdline, "rcu_nocbs").unwrap_or_default();
    let list = |c: &[usize]| {
        if c.is_empty() {
            "none".to_string()
        } else {
            format_cpu_list(c)
        }
    };
    let seen = format!(
        "isolcpus {}, nohz_full {}, rcu_nocbs {}; online {}; [rt].cpu {}",
        list(&isol),
        list(&nohz),
        list(&rcu),
        online.map_or("unknown".into(), list),
        needs.cpu.map_or("not set".to_string(), |c| c.to_string())
    );
    let housekeeping = |loop_cpu: usize| -> String {
        let others: Vec<usize> = online
            .unwrap_or(&[])
            .iter()
            .copied()
            .filter(|c| *c != loop_cpu && !isol.contains(c))
            .collect();
        format!(
            "in the unit, CPUAffinity={} keeps the daemon's other threads off it (the loop \
             thread pins itself to [rt].cpu)",
            if others.is_empty() {
                "<the other CPUs>".to_string()
            } else {
                format_cpu_list(&others)
            }
        )
    };
    if let (Some(c), Some(on)) = (needs.cpu, online) {
        if !on.contains(&c) {
            return Finding::new(
                CHECK,
                Verdict::Fail,
                seen,
                format!(
                    "[rt].cpu = {c} is not an online CPU: the loop cannot be pinned there; \
                     choose one of {}",
                    list(on)
                ),
            );
        }
    }
    if online.is_some_and(|on| on.len() < 2) {
        return Finding::new(
            CHECK,
            Verdict::Warn,
            seen,
            "one CPU: nothing can be isolated for the loop; a control PC needs at least two",
        );
    }
    match needs.cpu {
        Some(c) if isol.contains(&c) && nohz.contains(&c) && rcu.contains(&c) => {
            Finding::new(CHECK, Verdict::Pass, seen, housekeeping(c))
        }
        Some(c) => {
            let missing: Vec<String> = [
                ("isolcpus", &isol),
                ("nohz_full", &nohz),
                ("rcu_nocbs", &rcu),
            ]
            .iter()
            .filter(|(_, l)| !l.contains(&c))
            .map(|(n, _)| format!("{n}={c}"))
            .collect();
            Finding::new(
                CHECK,
                Verdict::Warn,
                seen,
                format!(
                    "the loop's CPU {c} is shared with the scheduler's other work: add {} to the \
                     kernel command line (GRUB_CMDLINE_LINUX, then update-grub and reboot); {}",
                    missing.join(" "),
                    housekeeping(c)
                ),
            )
        }
        None => {
            let suggest = isol
                .last()
                .copied()
                .or_else(|| online.and_then(|o| o.last().copied()))
                .unwrap_or(1);
            let boot = if isol.contains(&suggest) {
                String::new()
            } else {
                format!(
                    " and isolcpus={suggest} nohz_full={suggest} rcu_nocbs={suggest} to the \
                     kernel command line"
                )
            };
            Finding::new(
                CHECK,
                Verdict::Warn,
                seen,
                format!(
                    "the loop is not pinned: add `cpu = {suggest}` to [rt]{boot}; {}",
                    housekeeping(suggest)
                ),
            )
        }
    }
}

fn governor(root: &Root, cpus: &[usize]) -> Finding {
    const CHECK: &str = "cpu.governor";
    let seen: Vec<(usize, String)> = cpus
        .iter()
        .filter_map(|c| {
            root.read(&format!(
                "/sys/devices/system/cpu/cpu{c}/cpufreq/scaling_governor"
            ))
            .map(|g| (*c, g))
        })
        .collect();
    if seen.is_empty() {
        return Finding::pass(
            CHECK,
            format!(
                "no cpufreq on CPU {}: the frequency is the firmware's (or the hypervisor's)",
                format_cpu_list(cpus)
            ),
        );
    }
    let text = seen
        .iter()
        .map(|(c, g)| format!("cpu{c} {g}"))
        .collect::<Vec<_>>()
        .join(", ");
    let slow: Vec<usize> = seen
        .iter()
        .filter(|(_, g)| g != "performance")
        .map(|(c, _)| *c)
        .collect();
    if slow.is_empty() {
        Finding::pass(CHECK, text)
    } else {
        Finding::new(
            CHECK,
            Verdict::Warn,
            text,
            format!(
                "a governor other than performance changes the clock under the loop (a wake-up \
                 at a low frequency is slower, and the change itself stalls the CPU): \
                 `cpupower -c {} frequency-set -g performance`",
                format_cpu_list(&slow)
            ),
        )
    }
}

/// One idle state of one CPU.
#[derive(Debug, Clone, PartialEq, Eq)]
struct IdleState {
    cpu: usize,
    state: String,
    name: String,
    latency_us: u64,
}

fn idle_states(root: &Root, cpus: &[usize]) -> Finding {
    const CHECK: &str = "cpu.idle_states";
    let mut deepest: Option<IdleState> = None;
    for &cpu in cpus {
        let dir = format!("/sys/devices/system/cpu/cpu{cpu}/cpuidle");
        for state in root
            .list(&dir)
            .into_iter()
            .filter(|s| s.starts_with("state"))
        {
            let base = format!("{dir}/{state}");
            if root.read(&format!("{base}/disable")).as_deref() == Some("1") {
                continue;
            }
            let Some(latency_us) = root
                .read(&format!("{base}/latency"))
                .and_then(|l| l.parse().ok())
            else {
                continue;
            };
            if deepest.as_ref().is_none_or(|d| latency_us > d.latency_us) {
                deepest = Some(IdleState {
                    cpu,
                    name: root.read(&format!("{base}/name")).unwrap_or_default(),
                    state,
                    latency_us,
                });
            }
        }
    }
    let Some(d) = deepest else {
        return Finding::pass(
            CHECK,
            "no cpuidle states enabled: the CPUs idle in one state",
        );
    };
    let seen = format!(
        "deepest enabled idle state: cpu{} {} ({}), exit latency {} µs",
        d.cpu, d.state, d.name, d.latency_us
    );
    if d.latency_us <= IDLE_LATENCY_WARN_US {
        return Finding::pass(CHECK, seen);
    }
    Finding::new(
        CHECK,
        Verdict::Warn,
        seen,
        format!(
            "a loop that wakes from {name} is late by up to {l} µs. Keep the CPUs out of it while \
             the loop runs: [rt].cpu_dma_latency_us = 0 makes `fracaxis run` hold \
             /dev/cpu_dma_latency open with 0 written while the loop runs, as cyclictest does; \
             or disable the state \
             (`echo 1 > /sys/devices/system/cpu/cpu{cpu}/cpuidle/{state}/disable`, every deep \
             state of the loop's CPU), or boot with processor.max_cstate=1 intel_idle.max_cstate=0. \
             Under the unit, PrivateDevices=yes hides /dev/cpu_dma_latency: its holder needs \
             BindPaths=/dev/cpu_dma_latency and DeviceAllow=/dev/cpu_dma_latency rw",
            name = d.name,
            l = d.latency_us,
            cpu = d.cpu,
            state = d.state
        ),
    )
}

fn thp(root: &Root) -> Finding {
    const CHECK: &str = "cpu.thp";
    let Some(text) = root.read(THP) else {
        return Finding::pass(CHECK, format!("{THP} absent: no transparent huge pages"));
    };
    // The mode in force is the one in brackets: "always [madvise] never".
    let mode = text
        .split_whitespace()
        .find_map(|w| w.strip_prefix('[')?.strip_suffix(']'))
        .unwrap_or(text.as_str())
        .to_string();
    let seen = format!("transparent_hugepage/enabled: {mode}");
    if mode == "always" {
        Finding::new(
            CHECK,
            Verdict::Warn,
            seen,
            "with THP always, khugepaged compacts and collapses pages behind the loop's back \
             (latency spikes of tens of µs to ms): \
             `echo madvise > /sys/kernel/mm/transparent_hugepage/enabled`, or boot with \
             transparent_hugepage=madvise",
        )
    } else {
        Finding::pass(CHECK, seen)
    }
}
