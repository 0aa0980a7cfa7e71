//! The flight recorder: on every fault of an axis, the samples of the `[daemon].flight_pre`
//! seconds before it and the `flight_post` seconds after it, from the services' ring of the
//! axis' last cycles ([`crate::axis::handle::SampleRing`]), written beside the move records as
//! `fault-<unix ms>-<axis>.csv` (the move records' columns, [`crate::daemon::records`]) and an
//! SVG of the same name (θ_ref and θ, e, M over t; the fault's instant marked).
//!
//! A fault is armed when its event is drained ([`FlightRecorder::arm`] names the file at once,
//! so the fault's log line and the record of the move it ended can name it), and written once
//! the ring holds its `flight_post` seconds of samples (or at shutdown, with what came). The files
//! are a few hundred rows and one small SVG: they are written with `std::fs` on the services'
//! thread, as the move records are. Nothing here reaches the RT side.

use std::io::{self, BufWriter, Write};
use std::path::{Path, PathBuf};
use std::time::{SystemTime, UNIX_EPOCH};

use crate::axis::CycleSample;
use crate::daemon::records::{write_csv_header, write_csv_row, TraceSample};
use crate::plot::{Decor, Figure, Mark, Series};

/// How many samples `seconds` are at `period`: the samples whose time lies within `seconds`
/// of a given one (the count never reaches past the span; exact multiples count in full).
pub fn samples_in(seconds: f64, period: f64) -> u64 {
    (seconds / period + 1e-9).floor().max(0.0) as u64
}

/// A fault waiting for its samples after it.
#[derive(Debug, Clone, PartialEq)]
pub struct Pending {
    /// The cycle of the fault.
    pub k: u64,
    /// The CSV's file name in the records directory.
    pub csv: String,
    /// What the fault was, for the figure's title.
    pub fault: String,
}

/// What [`FlightRecorder::poll`] wrote.
#[derive(Debug, Clone, PartialEq)]
pub struct Written {
    /// The CSV.
    pub csv: PathBuf,
    /// The SVG beside it.
    pub svg: PathBuf,
    /// Samples in it.
    pub samples: usize,
    /// The fault's cycle.
    pub k: u64,
}

/// One axis' flight recorder.
#[derive(Debug)]
pub struct FlightRecorder {
    dir: PathBuf,
    axis: String,
    pre: u64,
    post: u64,
    period: f64,
    pending: Vec<Pending>,
}

impl FlightRecorder {
    /// Records of axis `axis` into `dir` (its records directory): `pre` s before each fault and
    /// `post` s after, at the loop's `period` s.
    pub fn new(dir: &Path, axis: &str, pre: f64, post: f64, period: f64) -> Self {
        Self {
            dir: dir.to_owned(),
            axis: axis.to_string(),
            pre: samples_in(pre, period),
            post: samples_in(post, period),
            period,
            pending: Vec::new(),
        }
    }

    /// Samples kept before the fault's own, and after it.
    pub fn counts(&self) -> (u64, u64) {
        (self.pre, self.post)
    }

    /// A fault at cycle `k`: the name of its record (`fault-<unix ms>-<axis>.csv`), the same for
    /// every call with the same `k` (the move it ended asks before the fault's event comes).
    pub fn arm(&mut self, k: u64, fault: &str) -> String {
        if let Some(p) = self.pending.iter().find(|p| p.k == k) {
            return p.csv.clone();
        }
        let ms = SystemTime::now()
            .duration_since(UNIX_EPOCH)
            .map_or(0, |d| d.as_millis());
        let csv = format!("fault-{ms}-{}.csv", self.axis);
        self.pending.push(Pending {
            k,
            csv: csv.clone(),
            fault: fault.to_string(),
        });
        csv
    }

    /// Faults armed and not written yet.
    pub fn pending(&self) -> &[Pending] {
        &self.pending
    }

    /// Write every armed fault whose samples after it have come (the ring's newest `k` is
    /// `newest`), or every one with `finish` (at shutdown); `range(from, to)` gives the ring's
    /// samples with `from <= k <= to`.
    pub fn poll(
        &mut self,
        newest: Option<u64>,
        finish: bool,
        range: impl Fn(u64, u64) -> Vec<CycleSample>,
    ) -> Vec<io::Result<Written>> {
        let (pre, post) = (self.pre, self.post);
        let (due, wait): (Vec<Pending>, Vec<Pending>) = std::mem::take(&mut self.pending)
            .into_iter()
            .partition(|p| finish || newest.is_some_and(|n| n >= p.k + post));
        self.pending = wait;
        due.into_iter()
            .map(|p| {
                let samples = range(p.k.saturating_sub(pre), p.k + post);
                self.write(&p, &samples)
            })
            .collect()
    }

    fn write(&self, p: &Pending, samples: &[CycleSample]) -> io::Result<Written> {
        let csv = self.dir.join(&p.csv);
        let file = std::fs::File::create(&csv).map_err(|e| {
            io::Error::new(e.kind(), format!("cannot create {}: {e}", csv.display()))
        })?;
        let mut w = BufWriter::new(file);
        write_csv_header(&mut w)?;
        for s in samples {
            write_csv_row(&mut w, &TraceSample::of_cycle(s))?;
        }
        w.into_inner().map_err(|e| e.into_error())?.flush()?;
        let svg = csv.with_extension("svg");
        let t_fault = samples.iter().find(|s| s.k == p.k).map(|s| s.t);
        let title = format!("{}: {} at cycle {}", self.axis, p.fault, p.k);
        figure(&title, samples, t_fault)
            .write_svg_decorated(&svg, &decor(t_fault))
            .map_err(|e| io::Error::other(e.to_string()))?;
        Ok(Written {
            csv,
            svg,
            samples: samples.len(),
            k: p.k,
        })
    }

    /// The loop's period, s.
    pub fn period(&self) -> f64 {
        self.period
    }
}

/// θ_ref and θ, e and M over t.
fn figure(title: &str, samples: &[CycleSample], t_fault: Option<f64>) -> Figure {
    let series = |label: &str, color: usize, dashed: bool, y: fn(&CycleSample) -> f64| Series {
        label: label.into(),
        points: samples.iter().map(|s| (s.t, y(s))).collect(),
        color,
        dashed,
    };
    let mut f = Figure::time_history(
        title,
        vec![
            series("θ_ref", 1, true, |s| s.reference),
            series("θ", 0, false, |s| s.position),
        ],
        vec![series("e", 0, false, |s| s.error)],
        vec![series("M", 0, false, |s| s.torque)],
    );
    if t_fault.is_none() {
        f.title
            .push_str(" (the fault's own sample is not in the ring)");
    }
    f
}

fn decor(t_fault: Option<f64>) -> Decor {
    Decor {
        marks: t_fault
            .map(|x| {
                (0..3)
                    .map(|panel| Mark {
                        panel,
                        x,
                        label: if panel == 0 {
                            "fault".into()
                        } else {
                            String::new()
                        },
                        color: 3,
                    })
                    .collect()
            })
            .unwrap_or_default(),
        ..Decor::default()
    }
}
