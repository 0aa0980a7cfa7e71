//! The measured frequency response of a closed loop from a recorded excitation: the plant
//! `P(jω) = Θ/M` by the indirect closed-loop method, the open loop `L = C·P` with the law's exact
//! discrete response, `S`, `T`, and the measured crossover, phase and gain margins and M_s beside
//! the model's (`fracaxis bode --record`).
//!
//! # The estimator
//!
//! The record is a move in the daemon's move-record format ([`crate::daemon::records`]: columns
//! `t`, `theta_ref`, `theta`, `M` found by name), typically that of `fracaxis ctl identify`: a
//! Schroeder multisine position reference ([`crate::axis::excitation`]) whose component
//! frequencies ω_i are known — they are those the plan gives for the configuration's law,
//! `[plant]` and period over a move as long as the record ([`identify_frequencies`]). The
//! reference r is the only exogenous signal, so the plant is taken from how θ and M both answer
//! r: `P(ω_i) = Θ(ω_i)/M(ω_i)`, the ratio of the two responses to r at the same frequency.
//!
//! Over the steady part of the move (after the fade-in, before the fade-out) r, θ and M are each
//! fitted by least squares (Householder QR) with a quadratic trend and a cosine and a sine at
//! every ω_i. The multisine's frequencies are log-spaced, not harmonics of one period, so no
//! window holds an integer number of periods of all of them: a DFT at ω_i (or Welch's cross
//! spectra, whose segments are shorter still) would mix in the neighbouring components, which lie
//! within a resolution width of each other at the bottom of the band; the joint fit separates
//! them exactly when the loop is linear, and the trend absorbs the slow decay of the fade's
//! transient. The fit of r checks the record: a reference the multisine does not explain
//! ([`FrfError::NoExcitation`]) is refused.
//!
//! **A torque excitation** (`fracaxis ctl bode --excite torque`): the multisine is added to the
//! torque command after the law, the reference held ([`crate::servo`]). The commanded M — the
//! torque that reached the drive, after the host limit and the per-mille rounding, the record's
//! `M` — then holds the lines (M = S·d), θ answers M through the plant alone, and the plant is
//! directly `P(ω_i) = Θ(ω_i)/M(ω_i)` from the same joint fit of θ and M. The record is checked
//! the other way round: its reference must not move ([`FrfError::NoExcitation`] otherwise), and
//! M's sines must carry more than what the fit leaves of it.
//!
//! **Coherence** per point is that of a deterministic excitation with noise: γ² = |Y|²/(|Y|² +
//! N), where Y is the fitted amplitude at ω_i and N the power of what the fit leaves (noise,
//! quantisation, nonlinear distortion) in the same resolution width, the mean of the residual's
//! |DFT|² at the four neighbouring frequencies ω_i ± m·2π/W (m = 1, 2; W the window) in the
//! amplitude's own scale. The point's coherence is the smaller of r→Θ's and r→M's. An exact
//! linear loop gives γ² → 1; a loop with friction or noise lowers it where its distortion falls.
//!
//! **The law**: `C(e^{jωT_s})` of the law as it runs, from [`SampledLoop::controller`] (its
//! discretisation and GL memory); the model's plant as the loop sees it, `G(e^{jωT_s})·z^{−d}`
//! (zero-order hold, `[drive].torque_apply`), as [`SampledLoop::open_loop`] / `controller`. The
//! measured P is also the plant as the loop sees it (torque held between cycles, θ sampled at
//! the cycle, every delay of the bus included), so `L = C·P` needs no correction.
//!
//! **Figures** across the measured points, interpolated linearly in ln ω (|L| in dB, ∠L
//! unwrapped): the gain crossover where |L| falls through 1 and its phase margin (the smallest
//! over the crossings), the gain margin at a −180° crossing with |L| < 1, M_s the largest
//! |S| refined by a parabola through its neighbours. A figure whose crossing is not inside the
//! measured band, or an M_s whose largest point is the band's edge, is `None` (not measured): the
//! model's figure beside it is for the whole range up to π/T_s.
//!
//! Pure computation on values: no I/O (the binary reads the record and writes the outputs).

use std::f64::consts::PI;

use num_complex::Complex64;
use serde::Serialize;
use thiserror::Error;

use crate::axis::excitation::{plan_any, Excite, IdentifyLimits, IdentifySpec};
use crate::config::Config;
use crate::control::sampled::SampledError;
use crate::control::SampledLoop;
use crate::daemon::records::{COL_T, COL_THETA, COL_THETA_REF, COL_TORQUE};

/// The coherence below which a point is not trusted (drawn faded, left out of the figures).
pub const COHERENCE_MIN: f64 = 0.95;

/// The fewest steady samples per fitted coefficient.
const SAMPLES_PER_COEFFICIENT: usize = 4;

/// The reference's fit must leave less than this share of its sinusoidal part's rms.
const REFERENCE_MISFIT: f64 = 1e-2;

/// A torque excitation's reference may move this much over the steady part, rad (it is held).
const REFERENCE_HELD: f64 = 1e-9;

/// Why a record gives no frequency response.
#[derive(Debug, Error, Clone, PartialEq)]
pub enum FrfError {
    /// The record lacks columns the estimate needs.
    #[error("the record has no column {missing} (its header: {header})")]
    MissingColumns {
        /// The missing names, quoted.
        missing: String,
        /// The header as read.
        header: String,
    },
    /// A cell is not a number, or a line is short.
    #[error("the record: line {line}: {why}")]
    Parse {
        /// 1-based line number.
        line: usize,
        /// What is wrong.
        why: String,
    },
    /// Too few samples in the steady part for the fit.
    #[error(
        "the record is too short: {steady} samples between the fades ({samples} in all), the fit of \
         {components} sines needs at least {needed}"
    )]
    TooShort {
        /// Samples in the record.
        samples: usize,
        /// Samples in the steady part.
        steady: usize,
        /// Sine components.
        components: usize,
        /// Samples needed.
        needed: usize,
    },
    /// The reference is not the multisine expected (a step move, a constant, another plan).
    #[error(
        "no excitation found: the reference is not the multisine `ctl identify` plans for this \
         configuration over {duration:.3} s ({frequencies}); {why}"
    )]
    NoExcitation {
        /// The move's duration, s.
        duration: f64,
        /// The band expected, as text.
        frequencies: String,
        /// What the fit found.
        why: String,
    },
    /// The identification plan for the configuration cannot be made.
    #[error("the configuration gives no identification plan to read the record with: {0}")]
    Plan(String),
    /// The configuration's loop cannot be analysed.
    #[error(transparent)]
    Sampled(#[from] SampledError),
}

/// A recorded closed-loop excitation: the columns the estimate uses.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Excitation {
    /// t, s.
    pub t: Vec<f64>,
    /// θ_ref, rad.
    pub reference: Vec<f64>,
    /// θ, rad.
    pub theta: Vec<f64>,
    /// M as commanded, N·m.
    pub torque: Vec<f64>,
}

impl Excitation {
    /// Parse a move record (CSV with a header line); columns found by name, others ignored.
    pub fn from_csv(text: &str) -> Result<Self, FrfError> {
        let mut lines = text
            .lines()
            .enumerate()
            .filter(|(_, l)| !l.trim().is_empty());
        let header = lines.next().map_or("", |(_, h)| h.trim());
        let names: Vec<&str> = header.split(',').map(str::trim).collect();
        let wanted = [COL_T, COL_THETA_REF, COL_THETA, COL_TORQUE];
        let idx: Vec<Option<usize>> = wanted
            .iter()
            .map(|w| names.iter().position(|n| n == w))
            .collect();
        let missing: Vec<String> = wanted
            .iter()
            .zip(&idx)
            .filter(|(_, i)| i.is_none())
            .map(|(w, _)| format!("`{w}`"))
            .collect();
        if !missing.is_empty() {
            return Err(FrfError::MissingColumns {
                missing: missing.join(", "),
                header: header.to_string(),
            });
        }
        let idx: Vec<usize> = idx.into_iter().flatten().collect();
        let mut r = Self::default();
        for (i, line) in lines {
            let cells: Vec<&str> = line.split(',').map(str::trim).collect();
            let mut v = [0.0; 4];
            for (slot, (&j, name)) in v.iter_mut().zip(idx.iter().zip(wanted)) {
                let cell = cells.get(j).ok_or_else(|| FrfError::Parse {
                    line: i + 1,
                    why: format!("{} cells, no column `{name}`", cells.len()),
                })?;
                *slot = cell
                    .parse::<f64>()
                    .ok()
                    .filter(|x| x.is_finite())
                    .ok_or_else(|| FrfError::Parse {
                        line: i + 1,
                        why: format!("column `{name}` is not a number: {cell:?}"),
                    })?;
            }
            r.t.push(v[0]);
            r.reference.push(v[1]);
            r.theta.push(v[2]);
            r.torque.push(v[3]);
        }
        Ok(r)
    }

    /// Samples.
    pub fn len(&self) -> usize {
        self.t.len()
    }

    /// No samples.
    pub fn is_empty(&self) -> bool {
        self.t.is_empty()
    }
}

/// How a record was excited: what `ctl identify` / `ctl bode` asked for (the amplitude does
/// not matter to the estimate).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Reading {
    /// The reference or the torque.
    pub excite: Excite,
    /// The band given with `--band`, rad/s (`None`: the plan's rule).
    pub band: Option<[f64; 2]>,
}

/// The multisine's frequencies (rad/s, ascending) and fade (s) that `ctl identify` plans for
/// `config` (its law, `[plant]`, period) over a move of `duration` s. The amplitude the plan
/// would choose does not matter here.
pub fn identify_frequencies(config: &Config, duration: f64) -> Result<(Vec<f64>, f64), FrfError> {
    excitation_frequencies(config, duration, &Reading::default())
}

/// [`identify_frequencies`] of either excitation, with the band `reading` gives.
pub fn excitation_frequencies(
    config: &Config,
    duration: f64,
    reading: &Reading,
) -> Result<(Vec<f64>, f64), FrfError> {
    let plant = config.plant.ok_or(SampledError::NoPlant)?;
    let limits = IdentifyLimits::of_config(config, plant);
    let spec = IdentifySpec {
        duration: Some(duration),
        excite: Some(reading.excite),
        band: reading.band,
        ..Default::default()
    };
    let (m, _) = plan_any(&config.controller.gains, &limits, &spec).map_err(FrfError::Plan)?;
    let mut w: Vec<f64> = m.components().map(|(_, w, _)| w).collect();
    w.sort_by(f64::total_cmp);
    Ok((w, m.fade()))
}

/// One measured frequency.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FrfPoint {
    /// ω, rad/s.
    pub w: f64,
    /// The input's fitted amplitude R (complex, the fit's time origin): the reference's, or
    /// with a torque excitation the commanded torque's.
    pub r: Complex64,
    /// Θ/R.
    pub theta: Complex64,
    /// M/R (1 with a torque excitation).
    pub torque: Complex64,
    /// γ² of Θ's fit.
    pub coherence_theta: f64,
    /// γ² of M's fit.
    pub coherence_torque: f64,
}

impl FrfPoint {
    /// The plant as the loop sees it, Θ/M.
    pub fn plant(&self) -> Complex64 {
        self.theta / self.torque
    }

    /// The point's coherence: the smaller of r→Θ's and r→M's.
    pub fn coherence(&self) -> f64 {
        self.coherence_theta.min(self.coherence_torque)
    }
}

/// Least squares `A x ≈ b` for several right-hand sides by Householder QR; `a` is row-major
/// `rows × cols`. `None` if A is rank-deficient (to rounding).
fn least_squares(a: &[f64], rows: usize, cols: usize, rhs: &[&[f64]]) -> Option<Vec<Vec<f64>>> {
    let mut q = a.to_vec();
    let mut bs: Vec<Vec<f64>> = rhs.iter().map(|b| b.to_vec()).collect();
    let mut diag = vec![0.0; cols];
    let scale: f64 = q.iter().fold(0.0, |m, v| m.max(v.abs()));
    for k in 0..cols {
        let norm = (k..rows)
            .map(|i| q[i * cols + k].powi(2))
            .sum::<f64>()
            .sqrt();
        if norm <= 1e-12 * scale * (rows as f64).sqrt() {
            return None;
        }
        let alpha = if q[k * cols + k] > 0.0 { -norm } else { norm };
        // v = x − α e₁, stored in place of column k.
        q[k * cols + k] -= alpha;
        let vnorm2: f64 = (k..rows).map(|i| q[i * cols + k].powi(2)).sum();
        for j in k + 1..cols {
            let dot: f64 = (k..rows).map(|i| q[i * cols + k] * q[i * cols + j]).sum();
            let f = 2.0 * dot / vnorm2;
            for i in k..rows {
                q[i * cols + j] -= f * q[i * cols + k];
            }
        }
        for b in &mut bs {
            let dot: f64 = (k..rows).map(|i| q[i * cols + k] * b[i]).sum();
            let f = 2.0 * dot / vnorm2;
            for (i, bi) in b.iter_mut().enumerate().skip(k) {
                *bi -= f * q[i * cols + k];
            }
        }
        diag[k] = alpha;
    }
    Some(
        bs.iter()
            .map(|b| {
                let mut x = vec![0.0; cols];
                for k in (0..cols).rev() {
                    let s: f64 = (k + 1..cols).map(|j| q[k * cols + j] * x[j]).sum();
                    x[k] = (b[k] - s) / diag[k];
                }
                x
            })
            .collect(),
    )
}

/// The sinusoid's complex amplitude `Y` (y ≈ Re(Y e^{jωτ})) of a residual at `w` over the
/// window: `(2/N) Σ e_k e^{−jωτ_k}`, on the fit's scale.
fn amplitude_at(tau: &[f64], e: &[f64], w: f64) -> Complex64 {
    let n = tau.len() as f64;
    let s: Complex64 = tau
        .iter()
        .zip(e)
        .map(|(&t, &v)| v * Complex64::from_polar(1.0, -w * t))
        .sum();
    2.0 * s / n
}

/// Estimate the response to the reference at `frequencies` (rad/s) over the record's samples
/// with `from ≤ t ≤ to` (the steady part): each point's Θ/R, M/R and coherences (module doc).
pub fn estimate(
    rec: &Excitation,
    frequencies: &[f64],
    from: f64,
    to: f64,
    duration: f64,
) -> Result<Vec<FrfPoint>, FrfError> {
    estimate_excited(rec, frequencies, from, to, duration, Excite::Reference)
}

/// [`estimate`] of a record excited by `excite`: with [`Excite::Torque`] the reference must be
/// held, the commanded torque M is the input (the module doc's torque excitation) and each
/// point's Θ/M is the plant directly.
pub fn estimate_excited(
    rec: &Excitation,
    frequencies: &[f64],
    from: f64,
    to: f64,
    duration: f64,
    excite: Excite,
) -> Result<Vec<FrfPoint>, FrfError> {
    let keep: Vec<usize> = (0..rec.len())
        .filter(|&k| rec.t[k] >= from && rec.t[k] <= to)
        .collect();
    let n = frequencies.len();
    let cols = 3 + 2 * n;
    let needed = SAMPLES_PER_COEFFICIENT * cols;
    if keep.len() < needed || n == 0 {
        return Err(FrfError::TooShort {
            samples: rec.len(),
            steady: keep.len(),
            components: n,
            needed,
        });
    }
    let (t0, t1) = (rec.t[keep[0]], rec.t[*keep.last().unwrap_or(&0)]);
    let mid = 0.5 * (t0 + t1);
    let half = (0.5 * (t1 - t0)).max(f64::MIN_POSITIVE);
    let tau: Vec<f64> = keep.iter().map(|&k| rec.t[k] - mid).collect();
    let rows = keep.len();
    let mut a = Vec::with_capacity(rows * cols);
    for &t in &tau {
        let u = t / half;
        a.extend([1.0, u, u * u]);
        for &w in frequencies {
            a.extend([(w * t).cos(), (w * t).sin()]);
        }
    }
    let pick = |v: &[f64]| -> Vec<f64> { keep.iter().map(|&k| v[k]).collect() };
    let (r, th, m) = (pick(&rec.reference), pick(&rec.theta), pick(&rec.torque));
    let band = || {
        format!(
            "{} sines over {:.4} … {:.4} rad/s",
            n,
            frequencies[0],
            frequencies[n - 1]
        )
    };
    let no_excitation = |why: String| FrfError::NoExcitation {
        duration,
        frequencies: band(),
        why,
    };
    let fits = least_squares(&a, rows, cols, &[&r, &th, &m])
        .ok_or_else(|| no_excitation("the sines cannot be told apart over the record".into()))?;
    let amp = |x: &[f64], i: usize| Complex64::new(x[3 + 2 * i], -x[4 + 2 * i]);
    let residual = |y: &[f64], x: &[f64]| -> Vec<f64> {
        (0..rows)
            .map(|i| {
                let fit: f64 = (0..cols).map(|j| a[i * cols + j] * x[j]).sum();
                y[i] - fit
            })
            .collect()
    };
    let rms = |v: &[f64]| (v.iter().map(|x| x * x).sum::<f64>() / v.len() as f64).sqrt();
    let input = match excite {
        Excite::Reference => 0,
        Excite::Torque => 2,
    };
    let sines_rms = |x: &[f64]| ((0..n).map(|i| amp(x, i).norm_sqr()).sum::<f64>() / 2.0).sqrt();
    match excite {
        Excite::Reference => {
            let res_r = residual(&r, &fits[0]);
            // The sinusoidal part's rms: √(Σ|R_i|²/2).
            let r_amps: Vec<f64> = (0..n).map(|i| amp(&fits[0], i).norm()).collect();
            let sine_rms = sines_rms(&fits[0]);
            let misfit = rms(&res_r);
            if !(sine_rms > 0.0 && misfit <= REFERENCE_MISFIT * sine_rms) {
                return Err(no_excitation(format!(
                    "the sines' rms is {sine_rms:.3e} rad, the fit leaves {misfit:.3e} rad rms"
                )));
            }
            let weakest = r_amps.iter().copied().fold(f64::INFINITY, f64::min);
            let strongest = r_amps.iter().copied().fold(0.0, f64::max);
            if weakest < 1e-3 * strongest {
                return Err(no_excitation(format!(
                    "a component has {:.2e} of the strongest's amplitude",
                    weakest / strongest
                )));
            }
        }
        Excite::Torque => {
            let (lo, hi) = r
                .iter()
                .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), &x| {
                    (a.min(x), b.max(x))
                });
            if hi - lo > REFERENCE_HELD {
                return Err(no_excitation(format!(
                    "a torque excitation holds the reference, but it moves over {:.3e} rad",
                    hi - lo
                )));
            }
            let sine_rms = sines_rms(&fits[2]);
            let misfit = rms(&residual(&m, &fits[2]));
            if sine_rms.partial_cmp(&misfit) != Some(std::cmp::Ordering::Greater) {
                return Err(no_excitation(format!(
                    "the torque's sines have {sine_rms:.3e} N·m rms, less than the {misfit:.3e} N·m \
                     rms the fit leaves"
                )));
            }
        }
    }
    let res_th = residual(&th, &fits[1]);
    let res_m = residual(&m, &fits[2]);
    let width = 2.0 * PI / (t1 - t0);
    let nyquist = PI / ((t1 - t0) / (rows - 1).max(1) as f64);
    let noise = |e: &[f64], w: f64| -> f64 {
        let near: Vec<f64> = [-2.0, -1.0, 1.0, 2.0]
            .iter()
            .map(|m| w + m * width)
            .filter(|&x| x > 0.0 && x < nyquist)
            .collect();
        near.iter()
            .map(|&x| amplitude_at(&tau, e, x).norm_sqr())
            .sum::<f64>()
            / near.len().max(1) as f64
    };
    let gamma = |y: Complex64, e: &[f64], w: f64| {
        let p = y.norm_sqr();
        p / (p + noise(e, w))
    };
    Ok(frequencies
        .iter()
        .enumerate()
        .map(|(i, &w)| {
            let (ri, ti, mi) = (amp(&fits[input], i), amp(&fits[1], i), amp(&fits[2], i));
            FrfPoint {
                w,
                r: ri,
                theta: ti / ri,
                torque: mi / ri,
                coherence_theta: gamma(ti, &res_th, w),
                coherence_torque: gamma(mi, &res_m, w),
            }
        })
        .collect())
}

/// Crossover, margins and M_s (module doc); `None` where not found.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Default)]
pub struct LoopMargins {
    /// Gain crossover, rad/s.
    pub crossover: Option<f64>,
    /// Phase margin at it, degrees.
    pub pm_deg: Option<f64>,
    /// Gain margin, dB.
    pub gm_db: Option<f64>,
    /// Peak sensitivity max |1/(1 + L)|.
    pub ms: Option<f64>,
}

/// One row of the measured response.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct MeasuredPoint {
    /// ω, rad/s.
    pub w: f64,
    /// |P| in dB (N·m → rad).
    pub p_db: f64,
    /// ∠P, degrees, unwrapped along ω.
    pub p_deg: f64,
    /// |L| in dB.
    pub l_db: f64,
    /// ∠L, degrees, unwrapped along ω.
    pub l_deg: f64,
    /// γ², the smaller of r→Θ's and r→M's.
    pub coherence: f64,
    /// |S| = |1/(1 + L)| in dB.
    #[serde(skip)]
    pub s_db: f64,
    /// |T| = |L/(1 + L)| in dB.
    #[serde(skip)]
    pub t_db: f64,
    /// The model's |P| in dB at ω (`[plant]`, as the loop sees it).
    #[serde(skip)]
    pub model_p_db: f64,
    /// The model's ∠P at ω, degrees, on the measured phase's branch.
    #[serde(skip)]
    pub model_p_deg: f64,
}

/// The measured response and figures beside the model's.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct MeasuredBode {
    /// Lowest and highest measured frequency, rad/s.
    pub band: [f64; 2],
    /// The points, ascending in ω.
    pub points: Vec<MeasuredPoint>,
    /// Figures across the coherent measured points.
    pub measured: LoopMargins,
    /// The model's figures (`[plant]`, the loop as it runs, up to π/T_s).
    pub model: LoopMargins,
}

fn db(z: Complex64) -> f64 {
    20.0 * z.norm().log10()
}

/// Which branch [`unwrap_deg`] puts the first phase on; the others follow it.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum FirstPhase {
    /// In (−180°, 180°], the principal value: for a response that may lead or sit near 0° at
    /// its first point (a controller, a closed loop).
    Principal,
    /// In (−360°, 0]: for a response that lags from its first point on (a plant with an
    /// integrator, an open loop), whose −180° must not come out as +180°.
    Lagging,
}

/// Phases (degrees) of `values` unwrapped along the sequence: no step between neighbours is
/// over 180°, the first on the branch `first` says. A sequence fine enough that the true phase
/// moves less than 180° from one value to the next comes out continuous, over any number of
/// turns.
pub fn unwrap_deg(values: impl IntoIterator<Item = Complex64>, first: FirstPhase) -> Vec<f64> {
    let mut out: Vec<f64> = Vec::new();
    for z in values {
        let mut p = z.arg().to_degrees();
        match out.last() {
            None => {
                if first == FirstPhase::Lagging && p > 0.0 {
                    p -= 360.0;
                }
            }
            Some(&prev) => {
                while p - prev > 180.0 {
                    p -= 360.0;
                }
                while p - prev < -180.0 {
                    p += 360.0;
                }
            }
        }
        out.push(p);
    }
    out
}

/// Crossover, PM, GM and M_s across points (ω ascending, |L| dB, ∠L unwrapped degrees, |S|),
/// linear in ln ω between neighbours; `None` where the crossing is not inside.
pub fn margins_across(w: &[f64], l_db: &[f64], l_deg: &[f64], s_abs: &[f64]) -> LoopMargins {
    let mut out = LoopMargins::default();
    let n = w.len();
    for i in 0..n.saturating_sub(1) {
        let lerp = |t: f64, a: f64, b: f64| a + t * (b - a);
        let (x0, x1) = (w[i].ln(), w[i + 1].ln());
        if l_db[i] >= 0.0 && l_db[i + 1] < 0.0 {
            let t = l_db[i] / (l_db[i] - l_db[i + 1]);
            let pm = 180.0 + lerp(t, l_deg[i], l_deg[i + 1]);
            let pm = pm - 360.0 * ((pm + 180.0) / 360.0).floor();
            if out.pm_deg.is_none_or(|p| pm < p) {
                out.pm_deg = Some(pm);
                out.crossover = Some(lerp(t, x0, x1).exp());
            }
        }
        // A crossing of −180° + k·360°.
        let k = ((l_deg[i] + 180.0) / 360.0).floor();
        let level = -180.0 + 360.0 * k;
        let crosses =
            |lv: f64| (l_deg[i] - lv) * (l_deg[i + 1] - lv) <= 0.0 && l_deg[i] != l_deg[i + 1];
        for lv in [level, level + 360.0] {
            if crosses(lv) {
                let t = (l_deg[i] - lv) / (l_deg[i] - l_deg[i + 1]);
                let g = -lerp(t, l_db[i], l_db[i + 1]);
                if g > 0.0 && out.gm_db.is_none_or(|x| g < x) {
                    out.gm_db = Some(g);
                }
            }
        }
    }
    if let Some((imax, _)) = s_abs.iter().enumerate().max_by(|a, b| a.1.total_cmp(b.1)) {
        if imax > 0 && imax + 1 < n {
            // A parabola through the three points in ln ω.
            let (xa, xb, xc) = (w[imax - 1].ln(), w[imax].ln(), w[imax + 1].ln());
            let (ya, yb, yc) = (s_abs[imax - 1], s_abs[imax], s_abs[imax + 1]);
            let d1 = (yb - ya) / (xb - xa);
            let d2 = (yc - yb) / (xc - xb);
            let c2 = (d2 - d1) / (xc - xa);
            let peak = if c2 < 0.0 {
                let xv = 0.5 * (xa + xb) - d1 / (2.0 * c2);
                let xv = xv.clamp(xa, xc);
                yb + d1 * (xv - xb) + c2 * (xv - xa) * (xv - xb)
            } else {
                yb
            };
            out.ms = Some(peak.max(yb));
        }
    }
    out
}

/// The measured response of `rec` under `config`'s law (module doc): the record is taken as one
/// move from its first sample to the last whose reference differs from the record's final
/// value (samples kept after the move, `ctl identify --record`, hold it still), the move's
/// duration that many samples × the period.
pub fn measure(config: &Config, rec: &Excitation) -> Result<MeasuredBode, FrfError> {
    measure_reading(config, rec, &Reading::default())
}

/// [`measure`] of a record excited as `reading` says. A torque excitation's record holds its
/// reference still, so it is taken as one excitation from its first sample to its last (the
/// record of that move alone: `ctl bode` writes it so).
pub fn measure_reading(
    config: &Config,
    rec: &Excitation,
    reading: &Reading,
) -> Result<MeasuredBode, FrfError> {
    let ts = config.controller.period;
    let sampled = SampledLoop::of_config(config)?;
    if rec.len() < 2 {
        return Err(FrfError::TooShort {
            samples: rec.len(),
            steady: 0,
            components: 0,
            needed: 2,
        });
    }
    let last = rec.reference[rec.len() - 1];
    let moving = match reading.excite {
        Excite::Reference => rec
            .reference
            .iter()
            .rposition(|&r| r != last)
            .map_or(rec.len(), |k| k + 1),
        Excite::Torque => rec.len(),
    };
    let duration = moving as f64 * ts;
    let (freqs, fade) = excitation_frequencies(config, duration, reading)?;
    let start = rec.t[0];
    let from = start + fade + 2.0 * ts;
    let to = start + duration - fade - 2.0 * ts;
    let est = estimate_excited(rec, &freqs, from, to, duration, reading.excite)?;
    Ok(assemble(&sampled, &est))
}

/// L, S, T and the figures from estimated points and the loop the law runs (module doc).
pub fn assemble(sampled: &SampledLoop, est: &[FrfPoint]) -> MeasuredBode {
    let p: Vec<Complex64> = est.iter().map(FrfPoint::plant).collect();
    let l: Vec<Complex64> = est
        .iter()
        .zip(&p)
        .map(|(e, p)| sampled.controller(e.w) * p)
        .collect();
    let model_p: Vec<Complex64> = est
        .iter()
        .map(|e| sampled.open_loop(e.w) / sampled.controller(e.w))
        .collect();
    let lagging = |zs: &[Complex64]| unwrap_deg(zs.iter().copied(), FirstPhase::Lagging);
    let (p_deg, l_deg) = (lagging(&p), lagging(&l));
    let mp_deg = lagging(&model_p);
    let points: Vec<MeasuredPoint> = (0..est.len())
        .map(|i| {
            // The model's phase on the measured phase's branch.
            let mut mp = mp_deg[i];
            while mp - p_deg[i] > 180.0 {
                mp -= 360.0;
            }
            while mp - p_deg[i] < -180.0 {
                mp += 360.0;
            }
            MeasuredPoint {
                w: est[i].w,
                p_db: db(p[i]),
                p_deg: p_deg[i],
                l_db: db(l[i]),
                l_deg: l_deg[i],
                coherence: est[i].coherence(),
                s_db: db(1.0 / (1.0 + l[i])),
                t_db: db(l[i] / (1.0 + l[i])),
                model_p_db: db(model_p[i]),
                model_p_deg: mp,
            }
        })
        .collect();
    let good: Vec<&MeasuredPoint> = points
        .iter()
        .filter(|p| p.coherence >= COHERENCE_MIN)
        .collect();
    let col = |f: fn(&MeasuredPoint) -> f64| -> Vec<f64> { good.iter().map(|p| f(p)).collect() };
    let s_abs: Vec<f64> = col(|p| 10f64.powf(p.s_db / 20.0));
    let measured = margins_across(&col(|p| p.w), &col(|p| p.l_db), &col(|p| p.l_deg), &s_abs);
    let r = sampled.report();
    let model = LoopMargins {
        crossover: r.crossover,
        pm_deg: r.phase_margin_deg,
        gm_db: r.gain_margin_db,
        ms: Some(r.ms),
    };
    let band = match (points.first(), points.last()) {
        (Some(a), Some(b)) => [a.w, b.w],
        _ => [0.0, 0.0],
    };
    MeasuredBode {
        band,
        points,
        measured,
        model,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn least_squares_recovers_an_exact_fit() {
        // y = 2 − 3u + 0.5 cos(3t) − 0.25 sin(3t), exactly.
        let t: Vec<f64> = (0..50).map(|k| k as f64 * 0.1).collect();
        let a: Vec<f64> = t
            .iter()
            .flat_map(|&t| [1.0, t, (3.0 * t).cos(), (3.0 * t).sin()])
            .collect();
        let y: Vec<f64> = t
            .iter()
            .map(|&t| 2.0 - 3.0 * t + 0.5 * (3.0 * t).cos() - 0.25 * (3.0 * t).sin())
            .collect();
        let x = least_squares(&a, 50, 4, &[&y]).unwrap();
        for (got, want) in x[0].iter().zip([2.0, -3.0, 0.5, -0.25]) {
            assert!((got - want).abs() < 1e-12, "{got} vs {want}");
        }
    }

    /// ∠ e^{−jωT}/(jω(Jjω + B)) = −90° − atan(ωJ/B) − ωT over about four turns, and the
    /// lead (1 + jω/a)·e^{−jωT}, ∠ = atan(ω/a) − ωT, which starts above 0°: their closed forms.
    #[test]
    fn unwrapped_phases_follow_closed_forms_over_several_turns() {
        let (j, b, t, a) = (0.01, 0.1, 0.5, 0.5);
        let w: Vec<f64> = (1..=5000).map(|k| f64::from(k) * 0.01).collect();
        let i = Complex64::i();
        let lag: Vec<Complex64> = w
            .iter()
            .map(|&w| (-i * w * t).exp() / (i * w * (i * w * j + b)))
            .collect();
        let got = unwrap_deg(lag.iter().copied(), FirstPhase::Lagging);
        for (k, &w) in w.iter().enumerate() {
            let want = -90.0 - (w * j / b).atan().to_degrees() - (w * t).to_degrees();
            assert!((got[k] - want).abs() < 1e-9, "ω {w}: {} vs {want}", got[k]);
        }
        assert!(
            got[w.len() - 1] < -4.0 * 360.0,
            "{} turns",
            got[w.len() - 1] / 360.0
        );
        let lead: Vec<Complex64> = w
            .iter()
            .map(|&w| (1.0 + i * w / a) * (-i * w * t).exp())
            .collect();
        let got = unwrap_deg(lead.iter().copied(), FirstPhase::Principal);
        for (k, &w) in w.iter().enumerate() {
            let want = (w / a).atan().to_degrees() - (w * t).to_degrees();
            assert!((got[k] - want).abs() < 1e-9, "ω {w}: {} vs {want}", got[k]);
        }
        // The same lead taken as lagging starts a turn down: its first phase is above 0°.
        assert!(got[0] > 0.0, "{}", got[0]);
        let shifted = unwrap_deg(lead.iter().copied(), FirstPhase::Lagging);
        assert!((shifted[0] - (got[0] - 360.0)).abs() < 1e-9);
    }

    #[test]
    fn margins_of_a_known_line() {
        // |L| falls 20 dB/decade through 0 dB at ω = 10; phase −120° flat: PM 60°, no GM.
        let w = [1.0, 10f64.sqrt(), 10.0 * 10f64.sqrt(), 100.0];
        let l_db: Vec<f64> = w.iter().map(|w: &f64| -20.0 * (w / 10.0).log10()).collect();
        let m = margins_across(&w, &l_db, &[-120.0; 4], &[1.0, 2.0, 1.5, 1.0]);
        assert!((m.crossover.unwrap() - 10.0).abs() < 1e-9);
        assert!((m.pm_deg.unwrap() - 60.0).abs() < 1e-9);
        assert_eq!(m.gm_db, None);
        assert!(m.ms.unwrap() >= 2.0);
        // The largest |S| at the edge: not measured.
        let m = margins_across(&w, &l_db, &[-120.0; 4], &[1.0, 1.5, 2.0, 3.0]);
        assert_eq!(m.ms, None);
    }
}
