//! `fracaxis doctor`: is this machine fit to host the configured loop? Each check reads the
//! kernel's own files (`/proc`, `/sys`) and, for the CAN interface, `ip -details -json link show`,
//! and gives one [`Finding`]: pass / warn / fail, the figure seen, and the change to make.
//!
//! Every file is read through a [`Root`], a directory standing for `/` (the system's own `/` by
//! default), so that the tests build fabricated `/proc` and `/sys` trees (isolated CPUs, a real CAN
//! interface with a bit rate, a bus-off interface, a PREEMPT_RT kernel) and assert the verdicts.
//! A file that cannot be read (absent, or hidden by a sandbox such as the unit's `ProcSubset=pid`)
//! is a warning that says so, never a guess.
//!
//! The groups of checks, one file each: `kernel` (PREEMPT_RT, clock source), `privileges`
//! (RLIMIT_RTPRIO / CAP_SYS_NICE, memory locking, RT throttling), `cpu` (isolation, the loop's
//! CPU, governor, idle states, transparent huge pages), `can` (the interface, its IRQ thread, the
//! bus load), `measure` (the loop's own timer at the period, beside `cyclictest`).
//!
//! What this module must not do: change the machine (it only reads, and the measurement only
//! sleeps on a timer), or decide a verdict from an error message's text.

use std::fmt;
use std::path::{Path, PathBuf};
use std::time::Duration;

use serde::Serialize;

use crate::bus::load::BusLoad;
use crate::config::AxesConfig;
use crate::rt::RtConfig;

pub mod can;
pub mod cpu;
pub mod kernel;
pub mod measure;
pub mod privileges;

/// A directory standing for `/`: every check reads `root/proc/…`, `root/sys/…`.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Root(PathBuf);

impl Default for Root {
    fn default() -> Self {
        Self::system()
    }
}

impl Root {
    /// The machine's own `/`.
    pub fn system() -> Self {
        Self(PathBuf::from("/"))
    }

    /// A fabricated tree at `base` (tests).
    pub fn at(base: impl Into<PathBuf>) -> Self {
        Self(base.into())
    }

    /// Is this the machine's own `/` (so that running a program on it means something)?
    pub fn is_system(&self) -> bool {
        self.0 == Path::new("/")
    }

    /// `abs` (an absolute path such as `/proc/cmdline`) under this root.
    pub fn path(&self, abs: &str) -> PathBuf {
        self.0.join(abs.trim_start_matches('/'))
    }

    /// The file's text, trimmed; `None` if it cannot be read.
    pub fn read(&self, abs: &str) -> Option<String> {
        std::fs::read_to_string(self.path(abs))
            .ok()
            .map(|s| s.trim().to_string())
    }

    /// Does `abs` exist under this root?
    pub fn exists(&self, abs: &str) -> bool {
        self.path(abs).exists()
    }

    /// The names in the directory `abs`, sorted; empty if it cannot be read.
    pub fn list(&self, abs: &str) -> Vec<String> {
        let mut names: Vec<String> = std::fs::read_dir(self.path(abs))
            .map(|d| {
                d.filter_map(|e| e.ok())
                    .map(|e| e.file_name().to_string_lossy().into_owned())
                    .collect()
            })
            .unwrap_or_default();
        names.sort();
        names
    }
}

/// A check's verdict.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum Verdict {
    /// Fit for the loop.
    Pass,
    /// The loop runs, but its timing is not what it could be: the advice says what to change.
    Warn,
    /// The loop cannot run as configured (or would run on a broken bus).
    Fail,
}

impl Verdict {
    /// `PASS`, `WARN`, `FAIL`.
    pub fn label(self) -> &'static str {
        match self {
            Verdict::Pass => "PASS",
            Verdict::Warn => "WARN",
            Verdict::Fail => "FAIL",
        }
    }
}

/// One check's result.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Finding {
    /// The check, `group.name` (`kernel.preempt_rt`, `can.bitrate`, …).
    pub check: &'static str,
    /// Its verdict.
    pub verdict: Verdict,
    /// The figure seen, with where it was read.
    pub seen: String,
    /// The change to make (empty when there is none to make).
    pub advice: String,
}

impl Finding {
    /// A finding.
    pub fn new(
        check: &'static str,
        verdict: Verdict,
        seen: impl Into<String>,
        advice: impl Into<String>,
    ) -> Self {
        Self {
            check,
            verdict,
            seen: seen.into(),
            advice: advice.into(),
        }
    }

    /// A pass with nothing to change.
    pub fn pass(check: &'static str, seen: impl Into<String>) -> Self {
        Self::new(check, Verdict::Pass, seen, "")
    }

    /// `abs` could not be read: a warning, since the check could not be made.
    pub fn unreadable(check: &'static str, abs: &str) -> Self {
        Self::new(
            check,
            Verdict::Warn,
            format!("{abs} cannot be read"),
            "run `fracaxis doctor` where it is visible (outside a sandbox such as the unit's \
             ProcSubset=pid / ProtectProc=invisible) to make this check",
        )
    }
}

/// What the configured loop needs of the machine.
#[derive(Debug, Clone, PartialEq)]
pub struct Needs {
    /// The configuration file, if one was given.
    pub config: Option<PathBuf>,
    /// `[rt].priority`.
    pub priority: i32,
    /// `[rt].cpu`.
    pub cpu: Option<usize>,
    /// `[rt].require_realtime`.
    pub require_realtime: bool,
    /// The loop's wall-clock period, s (`[controller].period` × `[rt].slowdown`).
    pub period: f64,
    /// The CAN interfaces the axes use (one, normally), in the order of the file.
    pub interfaces: Vec<String>,
    /// `[bus].bitrate`, bit/s.
    pub bitrate: Option<u32>,
    /// The number of axes.
    pub axes: usize,
    /// The bus load of the configured axes at the period.
    pub bus_load: Option<BusLoad>,
}

impl Needs {
    /// What the loop of `config` needs.
    pub fn of(config: &AxesConfig) -> Self {
        let first = config.axes.first().map(|a| &a.config);
        let mut interfaces: Vec<String> = Vec::new();
        for a in &config.axes {
            let name = a.config.drive.interface.as_str().to_string();
            if !interfaces.contains(&name) {
                interfaces.push(name);
            }
        }
        let defaults = RtConfig::default();
        Self {
            config: Some(config.path.clone()),
            priority: first.map_or(defaults.priority, |c| c.rt.priority),
            cpu: first.and_then(|c| c.rt.cpu),
            require_realtime: first.is_some_and(|c| c.rt.require_realtime),
            period: first.map_or(defaults.period.as_secs_f64(), |c| {
                c.controller.period * f64::from(c.rt.slowdown)
            }),
            interfaces,
            bitrate: Some(config.bus.bitrate),
            axes: config.axes.len(),
            bus_load: Some(config.bus_load()),
        }
    }

    /// Without a configuration: the real-time thread's defaults, no CAN interface, no bus.
    pub fn defaults() -> Self {
        let d = RtConfig::default();
        Self {
            config: None,
            priority: d.priority,
            cpu: d.cpu,
            require_realtime: d.require_realtime,
            period: d.period.as_secs_f64(),
            interfaces: Vec::new(),
            bitrate: None,
            axes: 0,
            bus_load: None,
        }
    }
}

/// Where the CAN interface's link details (bit rate, restart-ms, state) come from.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum LinkDetails {
    /// Run `ip -details -json link show IF` (iproute2), when it is installed.
    Ip,
    /// The output of `ip -details -json link show` as given (tests; `None`: not available).
    Given(Option<String>),
}

/// How to run the checks.
#[derive(Debug, Clone, PartialEq)]
pub struct Options {
    /// The tree read as `/`.
    pub root: Root,
    /// Where the CAN link details come from.
    pub link: LinkDetails,
    /// How long to measure the loop's timer (`None`: no measurement, `--quick`).
    pub measure: Option<Duration>,
}

impl Default for Options {
    fn default() -> Self {
        Self {
            root: Root::system(),
            link: LinkDetails::Ip,
            measure: Some(measure::DEFAULT_DURATION),
        }
    }
}

/// Every finding, in the order the checks ran, and the measurement if one was made.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Report {
    /// The findings.
    pub findings: Vec<Finding>,
    /// The timer measurement (`None` with `--quick`).
    pub measurement: Option<measure::Measurement>,
    /// What the checks were made against.
    pub needs: NeedsSummary,
}

/// [`Needs`] as the report shows it.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct NeedsSummary {
    /// The configuration file, if any.
    pub config: Option<String>,
    /// `[rt].priority`.
    pub priority: i32,
    /// `[rt].cpu`.
    pub cpu: Option<usize>,
    /// The loop's period, s.
    pub period_s: f64,
    /// The CAN interfaces.
    pub interfaces: Vec<String>,
}

impl Report {
    /// The worst verdict (`Pass` for no finding).
    pub fn worst(&self) -> Verdict {
        self.findings
            .iter()
            .map(|f| f.verdict)
            .max()
            .unwrap_or(Verdict::Pass)
    }

    /// The finding of `check`, if it was made.
    pub fn get(&self, check: &str) -> Option<&Finding> {
        self.findings.iter().find(|f| f.check == check)
    }

    /// How many findings have `verdict`.
    pub fn count(&self, verdict: Verdict) -> usize {
        self.findings
            .iter()
            .filter(|f| f.verdict == verdict)
            .count()
    }
}

impl fmt::Display for Report {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let width = self
            .findings
            .iter()
            .map(|x| x.check.len())
            .max()
            .unwrap_or(0);
        for x in &self.findings {
            writeln!(f, "{}  {:width$}  {}", x.verdict.label(), x.check, x.seen)?;
            if !x.advice.is_empty() {
                writeln!(f, "      {:width$}  → {}", "", x.advice)?;
            }
        }
        writeln!(
            f,
            "{} pass, {} warn, {} fail",
            self.count(Verdict::Pass),
            self.count(Verdict::Warn),
            self.count(Verdict::Fail)
        )
    }
}

/// Runs every check against `needs` (and the measurement unless `options.measure` is `None`).
pub fn run(needs: &Needs, options: &Options) -> Report {
    let root = &options.root;
    let mut findings = Vec::new();
    let realtime = kernel::is_realtime(root);
    findings.extend(kernel::check(root));
    findings.extend(privileges::check(root, needs));
    findings.extend(cpu::check(root, needs));
    findings.extend(can::check(root, needs, &options.link, realtime));
    let measurement = options.measure.map(|d| measure::measure(needs, d));
    if let Some(m) = &measurement {
        findings.push(measure::finding(m));
    }
    Report {
        findings,
        measurement,
        needs: NeedsSummary {
            config: needs.config.as_ref().map(|p| p.display().to_string()),
            priority: needs.priority,
            cpu: needs.cpu,
            period_s: needs.period,
            interfaces: needs.interfaces.clone(),
        },
    }
}

/// A CPU list as the kernel writes it (`0-3,8,10-11`), sorted and deduplicated; `None` if it is
/// not one. Flags before the list (`isolcpus=managed_irq,domain,2-3`) are skipped.
pub fn parse_cpu_list(text: &str) -> Option<Vec<usize>> {
    let mut cpus = Vec::new();
    for part in text.trim().split(',').filter(|p| !p.is_empty()) {
        if part.starts_with(|c: char| c.is_ascii_alphabetic()) {
            continue;
        }
        match part.split_once('-') {
            Some((a, b)) => {
                let (a, b): (usize, usize) = (a.parse().ok()?, b.parse().ok()?);
                if b < a {
                    return None;
                }
                cpus.extend(a..=b);
            }
            None => cpus.push(part.parse().ok()?),
        }
    }
    cpus.sort_unstable();
    cpus.dedup();
    Some(cpus)
}

/// `cpus` written as the kernel writes a CPU list: `0-3,8`.
pub fn format_cpu_list(cpus: &[usize]) -> String {
    let mut out: Vec<String> = Vec::new();
    let mut i = 0;
    while i < cpus.len() {
        let mut j = i;
        while j + 1 < cpus.len() && cpus[j + 1] == cpus[j] + 1 {
            j += 1;
        }
        out.push(if j == i {
            cpus[i].to_string()
        } else {
            format!("{}-{}", cpus[i], cpus[j])
        });
        i = j + 1;
    }
    out.join(",")
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn cpu_lists_round_trip() {
        assert_eq!(
            parse_cpu_list("0-3,8,10-11"),
            Some(vec![0, 1, 2, 3, 8, 10, 11])
        );
        assert_eq!(parse_cpu_list("managed_irq,domain,2-3"), Some(vec![2, 3]));
        assert_eq!(parse_cpu_list(""), Some(vec![]));
        assert_eq!(parse_cpu_list("3-1"), None);
        assert_eq!(parse_cpu_list("x1"), Some(vec![]));
        assert_eq!(format_cpu_list(&[0, 1, 2, 3, 8, 10, 11]), "0-3,8,10-11");
        assert_eq!(format_cpu_list(&[5]), "5");
    }
}
