//! What `ctl watch` knows of each axis: the samples of the last window, the daemon's latest
//! status and gains, and the figures the side panel shows, computed from the window here.
//!
//! Pure data: the loop fills it from the daemon's replies, the view only reads it. No I/O.

use std::collections::VecDeque;

use fracaxis::axis::service::AxisStatus;
use fracaxis::control::Gains;
use serde::Deserialize;

use super::sample::{SamplesReply, WireSample};

/// Where the margins shown come from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum MarginsFrom {
    /// The daemon's `gains` reply (its reload gate).
    #[default]
    Daemon,
    /// Computed here: the sampled loop of the gains in force with `[plant]` and the timing of
    /// the file given with `--config`.
    Config,
}

/// The running gains' sampled margins (the `gains` reply's optional `"margins"` object, or the
/// same figures computed from `--config`).
#[derive(Debug, Clone, Copy, PartialEq, Deserialize)]
pub struct Margins {
    /// Phase margin, degrees (none without a gain crossover).
    pub pm_deg: Option<f64>,
    /// Gain margin, dB (none without a phase crossover).
    pub gm_db: Option<f64>,
    /// Peak sensitivity M_s.
    pub ms: f64,
    /// Gain crossover, rad/s.
    pub crossover: Option<f64>,
    /// Where they come from.
    #[serde(skip)]
    pub from: MarginsFrom,
}

/// Latency over the window, µs.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Latency {
    /// Median.
    pub p50: f64,
    /// 99th percentile.
    pub p99: f64,
    /// Largest.
    pub max: f64,
}

/// The `q`-quantile of `sorted` (ascending, not empty) by nearest rank: the smallest value with at
/// least q·n values at or below it.
fn nearest_rank(sorted: &[f64], q: f64) -> f64 {
    let n = sorted.len();
    let rank = ((q * n as f64).ceil() as usize).clamp(1, n);
    sorted[rank - 1]
}

/// One axis in the view.
#[derive(Debug, Clone, Default)]
pub struct AxisView {
    /// Its name ("axis" when the daemon drives one without naming it).
    pub name: String,
    /// Send the name with requests (false for a daemon of one unnamed axis).
    pub named: bool,
    /// The samples of the window, oldest first.
    pub samples: VecDeque<WireSample>,
    /// The `since` of the next `samples` request.
    pub next: u64,
    /// Samples the daemon lost since it started.
    pub dropped: u64,
    /// The latest status.
    pub status: Option<AxisStatus>,
    /// The margins of the gains in force, if the daemon reports them.
    pub margins: Option<Margins>,
    /// The gains the margins belong to.
    pub margins_of: Option<Gains>,
}

impl AxisView {
    /// An axis with nothing received yet.
    pub fn new(name: &str, named: bool) -> Self {
        Self {
            name: name.to_string(),
            named,
            ..Self::default()
        }
    }

    /// Take a `samples` reply in and keep only the last `window` seconds.
    pub fn absorb(&mut self, reply: SamplesReply, window: f64) {
        self.next = reply.next;
        self.dropped = reply.dropped;
        self.push(reply.samples, window);
    }

    /// Append samples (in order) and keep only the last `window` seconds.
    pub fn push(&mut self, samples: impl IntoIterator<Item = WireSample>, window: f64) {
        self.samples.extend(samples);
        if let Some(last) = self.samples.back().map(|s| s.t) {
            while self.samples.front().is_some_and(|s| s.t < last - window) {
                self.samples.pop_front();
            }
        }
    }

    /// Wake latency over the window; None without samples.
    pub fn latency(&self) -> Option<Latency> {
        let mut v: Vec<f64> = self.samples.iter().map(|s| s.latency_us).collect();
        if v.is_empty() {
            return None;
        }
        v.sort_by(f64::total_cmp);
        Some(Latency {
            p50: nearest_rank(&v, 0.50),
            p99: nearest_rank(&v, 0.99),
            max: v[v.len() - 1],
        })
    }

    /// Cycles of the window with a missed exchange.
    pub fn missed(&self) -> usize {
        self.samples.iter().filter(|s| s.missed).count()
    }

    /// Cycles of the window at the host torque limit.
    pub fn saturated(&self) -> usize {
        self.samples.iter().filter(|s| s.saturated).count()
    }

    /// Cycles of the window with the drive's internal limit active.
    pub fn drive_limited(&self) -> usize {
        self.samples.iter().filter(|s| s.drive_limit).count()
    }
}

/// What the user is typing, if anything.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Prompt {
    /// A move target, rad, being typed.
    MoveTarget(String),
}

/// The whole view.
#[derive(Debug, Clone)]
pub struct WatchState {
    /// The axes, in the order of the daemon's status reply.
    pub axes: Vec<AxisView>,
    /// The axis the keys act on.
    pub selected: usize,
    /// Seconds of history shown.
    pub window: f64,
    /// The prompt open, if any.
    pub prompt: Option<Prompt>,
    /// The last answer to a key (or the last error), for the bottom line.
    pub message: Option<String>,
}

impl WatchState {
    /// A view of `axes` over `window` seconds.
    pub fn new(axes: Vec<AxisView>, window: f64) -> Self {
        Self {
            axes,
            selected: 0,
            window,
            prompt: None,
            message: None,
        }
    }

    /// Select the next axis (wrapping).
    pub fn next_axis(&mut self) {
        if !self.axes.is_empty() {
            self.selected = (self.selected + 1) % self.axes.len();
        }
    }

    /// Select the previous axis (wrapping).
    pub fn previous_axis(&mut self) {
        if !self.axes.is_empty() {
            self.selected = (self.selected + self.axes.len() - 1) % self.axes.len();
        }
    }
}
