//! Torque filters after the law: biquad notches and a first-order low-pass
//! (`[controller.filter]`), discretised at the loop period.
//!
//! # Where they act
//!
//! Between the law's terms and its torque limit: `u` (the sum of the terms) → the filter → the
//! limit → the drive. Before the limit, because the limit is what the drive must never exceed: a
//! filter after it could ring past it (a notch's step response overshoots), and the anti-windup
//! must judge the torque the limit actually sees. The law's conditional integration therefore
//! looks at the filtered torque: the filter's output is affine in its input for one step,
//! `v = g·u + c` ([`Filter::peek`]), so the law finds the filtered torque of either candidate
//! (integrators updated or held) without committing the filter, holds when the filtered torque is
//! beyond the limit and integrating pushes it further (`g·Δ·v > 0`), and only then steps the
//! filter with the `u` it chose ([`super::Law`], module documentation).
//!
//! # Discretisation
//!
//! A notch of centre `f₀`, depth `G` (the gain at `f₀`, `0 ≤ G < 1`) and width `Δf` is the
//! bilinear transform of the analog notch `(s² + 2Gζω₀s + ω₀²)/(s² + 2ζω₀s + ω₀²)` prewarped at
//! its centre and at its band edges (Orfanidis's parametric section): with `θ₀ = 2πf₀T_s` and
//! `β = tan(πΔf T_s)`, in `x = z⁻¹`,
//! `N(x) = (1 + Gβ) − 2cos θ₀ x + (1 − Gβ) x²`, `D(x) = (1 + β) − 2cos θ₀ x + (1 − β) x²`.
//! Its discrete response is exactly `G` at `f₀`, exactly 1 at DC and at Nyquist, and `Δf` is
//! exactly the distance between the two frequencies where `|H|² = (1 + G²)/2` — the −3 dB
//! points of a full notch (`G = 0`), the gain halfway (in power) between 1 and the depth for a
//! partial one. The width may be given as a quality factor instead: `Δf = f₀/Q`.
//!
//! The low-pass `1/(1 + s/ω_c)` is the bilinear transform prewarped at `ω_c`: with
//! `α = tan(ω_c T_s/2)`, `H(x) = α(1 + x)/((1 + α) + (α − 1)x)`, exactly `1/(1 + jΩ/ω_c)` at
//! `Ω = (ω_c/α)·tan(ωT_s/2)`, so −3 dB at `ω_c` itself and 0 at Nyquist.
//!
//! # What the running filter must not do
//!
//! Allocate, lock, log or panic: a [`Filter`] holds at most [`MAX_SECTIONS`] second-order
//! sections in fixed arrays ([`MAX_NOTCHES`] notches and the low-pass), made by
//! [`Filter::new`] (arithmetic only, so the loop itself may build one when it is retuned);
//! [`Filter::step`], [`Filter::peek`], [`Filter::settle`] and [`Filter::reset`] only read and
//! write them. [`Filter::response`] and [`Filter::polynomials`] are for the offline analyses.

use std::f64::consts::PI;

use num_complex::Complex64;
use serde::{Deserialize, Serialize};
use thiserror::Error;

/// The most notches a filter takes.
pub const MAX_NOTCHES: usize = 4;

/// The most second-order sections a running filter holds: the notches and the low-pass.
pub const MAX_SECTIONS: usize = MAX_NOTCHES + 1;

/// How a notch's width is given.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Width {
    /// The band between the half-depth points (module documentation), Hz.
    Hz(f64),
    /// The quality factor `f₀/Δf`.
    Q(f64),
}

/// One notch as configured.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Notch {
    /// The centre frequency, Hz.
    pub frequency: f64,
    /// The gain at the centre, dB (< 0; `-inf` is a full notch).
    pub depth_db: f64,
    /// The width.
    pub width: Width,
}

impl Notch {
    /// The width in Hz.
    pub fn width_hz(&self) -> f64 {
        match self.width {
            Width::Hz(w) => w,
            Width::Q(q) => self.frequency / q,
        }
    }

    /// The gain at the centre as a ratio, `10^(depth/20)`.
    pub fn depth_ratio(&self) -> f64 {
        10f64.powf(self.depth_db / 20.0)
    }
}

/// A filter as configured: up to [`MAX_NOTCHES`] notches and an optional low-pass. `Copy`, no
/// heap: it travels inside the configuration, the gate's timing and the loop's tuning mailbox.
/// In JSON (`ctl status`, a trial's request) it reads and writes as `[controller.filter]` is
/// written: `{"notch": [{"frequency", "depth", "width" | "q"}], "lowpass"}`, Hz and dB, a full
/// notch's depth (−∞, which JSON cannot hold) as `null`.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
#[serde(into = "FilterJson", try_from = "FilterJson")]
pub struct FilterSpec {
    notches: [Option<Notch>; MAX_NOTCHES],
    /// The low-pass's corner, Hz.
    lowpass: Option<f64>,
}

/// Why a filter cannot be built.
#[derive(Debug, Error, Clone, PartialEq)]
pub enum FilterError {
    /// More notches than [`MAX_NOTCHES`].
    #[error("at most {max} notches, got {given}")]
    TooManyNotches {
        /// How many were given.
        given: usize,
        /// [`MAX_NOTCHES`].
        max: usize,
    },
    /// A frequency (a notch's centre, the low-pass's corner) not in (0, Nyquist).
    #[error("{what} = {value} Hz must be above 0 and below the Nyquist frequency {nyquist} Hz (half of 1/period)")]
    Frequency {
        /// "notch frequency", "lowpass"
        what: &'static str,
        /// Hz
        value: f64,
        /// Hz
        nyquist: f64,
    },
    /// A notch's width not in (0, Nyquist).
    #[error(
        "notch width = {value} Hz must be above 0 and below the Nyquist frequency {nyquist} Hz"
    )]
    Width {
        /// Hz
        value: f64,
        /// Hz
        nyquist: f64,
    },
    /// A notch's depth not below 0 dB.
    #[error(
        "notch depth = {0} dB must be below 0 dB (a gain < 1 at the centre; -inf for a full notch)"
    )]
    Depth(f64),
    /// The sampling period is not positive and finite.
    #[error("the filter's period must be positive and finite, got {0} s")]
    Period(f64),
}

impl FilterSpec {
    /// No filter.
    pub const NONE: FilterSpec = FilterSpec {
        notches: [None; MAX_NOTCHES],
        lowpass: None,
    };

    /// `notches` and `lowpass` (Hz), checked for their own sake (counts, signs); the frequencies
    /// against a period by [`FilterSpec::check`].
    pub fn new(notches: &[Notch], lowpass: Option<f64>) -> Result<Self, FilterError> {
        if notches.len() > MAX_NOTCHES {
            return Err(FilterError::TooManyNotches {
                given: notches.len(),
                max: MAX_NOTCHES,
            });
        }
        let mut spec = FilterSpec {
            notches: [None; MAX_NOTCHES],
            lowpass,
        };
        for (slot, n) in spec.notches.iter_mut().zip(notches) {
            *slot = Some(*n);
        }
        Ok(spec)
    }

    /// The notches, in order.
    pub fn notches(&self) -> impl Iterator<Item = &Notch> {
        self.notches.iter().flatten()
    }

    /// The low-pass's corner, Hz.
    pub fn lowpass(&self) -> Option<f64> {
        self.lowpass
    }

    /// No notch and no low-pass.
    pub fn is_none(&self) -> bool {
        self.lowpass.is_none() && self.notches.iter().all(Option::is_none)
    }

    /// Whether every frequency and width is usable at sampling period `period` (s).
    pub fn check(&self, period: f64) -> Result<(), FilterError> {
        Filter::new(self, period).map(|_| ())
    }
}

/// [`FilterSpec`] as JSON carries it (its documentation).
#[derive(Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct FilterJson {
    #[serde(default)]
    notch: Vec<NotchJson>,
    #[serde(default)]
    lowpass: Option<f64>,
}

#[derive(Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct NotchJson {
    frequency: f64,
    /// dB; `None` (JSON `null`) for −∞.
    depth: Option<f64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    width: Option<f64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    q: Option<f64>,
}

impl From<FilterSpec> for FilterJson {
    fn from(f: FilterSpec) -> Self {
        let notch = f
            .notches()
            .map(|n| {
                let (width, q) = match n.width {
                    Width::Hz(w) => (Some(w), None),
                    Width::Q(q) => (None, Some(q)),
                };
                NotchJson {
                    frequency: n.frequency,
                    depth: Some(n.depth_db).filter(|d| d.is_finite()),
                    width,
                    q,
                }
            })
            .collect();
        FilterJson {
            notch,
            lowpass: f.lowpass,
        }
    }
}

impl TryFrom<FilterJson> for FilterSpec {
    type Error = String;
    fn try_from(f: FilterJson) -> Result<Self, String> {
        let notches = f
            .notch
            .iter()
            .map(|n| {
                let width = match (n.width, n.q) {
                    (Some(w), None) => Width::Hz(w),
                    (None, Some(q)) => Width::Q(q),
                    _ => return Err("a notch needs exactly one of width (Hz) and q".to_string()),
                };
                Ok(Notch {
                    frequency: n.frequency,
                    depth_db: n.depth.unwrap_or(f64::NEG_INFINITY),
                    width,
                })
            })
            .collect::<Result<Vec<_>, _>>()?;
        FilterSpec::new(&notches, f.lowpass).map_err(|e| e.to_string())
    }
}

/// One second-order section in `x = z⁻¹`, `a₀ = 1`: `(b₀ + b₁x + b₂x²)/(1 + a₁x + a₂x²)`.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
struct Section {
    b: [f64; 3],
    a: [f64; 2],
}

impl Section {
    const IDENTITY: Section = Section {
        b: [1.0, 0.0, 0.0],
        a: [0.0, 0.0],
    };

    /// The gain at DC, `H(1)`.
    fn dc(&self) -> f64 {
        (self.b[0] + self.b[1] + self.b[2]) / (1.0 + self.a[0] + self.a[1])
    }

    fn at(&self, x: Complex64) -> Complex64 {
        let n = self.b[0] + x * (self.b[1] + x * self.b[2]);
        let d = 1.0 + x * (self.a[0] + x * self.a[1]);
        n / d
    }
}

fn notch_section(n: &Notch, period: f64, nyquist: f64) -> Result<Section, FilterError> {
    let f0 = n.frequency;
    if !(f0 > 0.0 && f0 < nyquist) {
        return Err(FilterError::Frequency {
            what: "notch frequency",
            value: f0,
            nyquist,
        });
    }
    if n.depth_db.is_nan() || n.depth_db >= 0.0 {
        return Err(FilterError::Depth(n.depth_db));
    }
    let width = n.width_hz();
    if !(width > 0.0 && width < nyquist) {
        return Err(FilterError::Width {
            value: width,
            nyquist,
        });
    }
    let g = n.depth_ratio();
    let beta = (PI * width * period).tan();
    let c = (2.0 * PI * f0 * period).cos();
    let a0 = 1.0 + beta;
    Ok(Section {
        b: [(1.0 + g * beta) / a0, -2.0 * c / a0, (1.0 - g * beta) / a0],
        a: [-2.0 * c / a0, (1.0 - beta) / a0],
    })
}

fn lowpass_section(fc: f64, period: f64, nyquist: f64) -> Result<Section, FilterError> {
    if !(fc > 0.0 && fc < nyquist) {
        return Err(FilterError::Frequency {
            what: "lowpass",
            value: fc,
            nyquist,
        });
    }
    let alpha = (PI * fc * period).tan();
    let a0 = 1.0 + alpha;
    Ok(Section {
        b: [alpha / a0, alpha / a0, 0.0],
        a: [(alpha - 1.0) / a0, 0.0],
    })
}

/// A running filter: its sections (direct form II transposed) and their states.
#[derive(Debug, Clone, PartialEq)]
pub struct Filter {
    sections: [Section; MAX_SECTIONS],
    state: [[f64; 2]; MAX_SECTIONS],
    count: usize,
}

impl Default for Filter {
    fn default() -> Self {
        Self::identity()
    }
}

impl Filter {
    /// The filter that passes its input unchanged (no section).
    pub const fn identity() -> Self {
        Filter {
            sections: [Section::IDENTITY; MAX_SECTIONS],
            state: [[0.0; 2]; MAX_SECTIONS],
            count: 0,
        }
    }

    /// `spec` discretised at sampling period `period` (s): the notches in order, then the
    /// low-pass. Every frequency must lie strictly between 0 and Nyquist.
    pub fn new(spec: &FilterSpec, period: f64) -> Result<Self, FilterError> {
        if !(period.is_finite() && period > 0.0) {
            return Err(FilterError::Period(period));
        }
        let nyquist = 0.5 / period;
        let mut f = Self::identity();
        for n in spec.notches() {
            f.sections[f.count] = notch_section(n, period, nyquist)?;
            f.count += 1;
        }
        if let Some(fc) = spec.lowpass {
            f.sections[f.count] = lowpass_section(fc, period, nyquist)?;
            f.count += 1;
        }
        Ok(f)
    }

    /// No section: the input passes unchanged.
    pub fn is_identity(&self) -> bool {
        self.count == 0
    }

    /// The output this step would give as an affine function of its input, `(g, c)` with
    /// `y = g·x + c`, without changing the state. The identity gives exactly `(1, 0)`.
    #[inline]
    pub fn peek(&self) -> (f64, f64) {
        let (mut g, mut c) = (1.0, 0.0);
        for (s, st) in self.sections[..self.count].iter().zip(&self.state) {
            g *= s.b[0];
            c = s.b[0] * c + st[0];
        }
        (g, c)
    }

    /// Take input `x` and return the output (direct form II transposed, section by section).
    #[inline]
    pub fn step(&mut self, x: f64) -> f64 {
        let mut v = x;
        for (s, st) in self.sections[..self.count]
            .iter()
            .zip(self.state.iter_mut())
        {
            let y = s.b[0] * v + st[0];
            st[0] = s.b[1] * v - s.a[0] * y + st[1];
            st[1] = s.b[2] * v - s.a[1] * y;
            v = y;
        }
        v
    }

    /// Put the state where a constant input `x` held for ever would have left it: each section
    /// at rest, its output its DC gain times its input. The next output for input `x` is then
    /// `H(1)·x` — `x` itself for notches and the low-pass, whose DC gain is exactly 1. This is
    /// how a new filter takes over from a running one without a jump ([`super::Law`]: it is
    /// settled at the torque the old filter last gave). Only reads and writes the state.
    pub fn settle(&mut self, x: f64) {
        let mut v = x;
        for (s, st) in self.sections[..self.count]
            .iter()
            .zip(self.state.iter_mut())
        {
            let y = s.dc() * v;
            st[1] = s.b[2] * v - s.a[1] * y;
            st[0] = s.b[1] * v - s.a[0] * y + st[1];
            v = y;
        }
    }

    /// Forget the state, as newly built.
    pub fn reset(&mut self) {
        self.state = [[0.0; 2]; MAX_SECTIONS];
    }

    /// The discrete response `H(e^{jωT_s})` at `w` rad/s for sampling period `period`.
    pub fn response(&self, w: f64, period: f64) -> Complex64 {
        self.at(Complex64::from_polar(1.0, -w * period))
    }

    /// `H` at `x = z⁻¹`.
    pub fn at(&self, x: Complex64) -> Complex64 {
        self.sections[..self.count]
            .iter()
            .fold(Complex64::new(1.0, 0.0), |h, s| h * s.at(x))
    }

    /// Numerator and denominator of `H(x)`, ascending powers of `x = z⁻¹` (`[1]`, `[1]` for the
    /// identity; the denominator's constant term is 1). Allocates: offline only.
    pub fn polynomials(&self) -> (Vec<f64>, Vec<f64>) {
        let (mut n, mut d) = (vec![1.0], vec![1.0]);
        for s in &self.sections[..self.count] {
            n = mul(&n, &s.b);
            d = mul(&d, &[1.0, s.a[0], s.a[1]]);
        }
        (n, d)
    }
}

fn mul(a: &[f64], b: &[f64]) -> Vec<f64> {
    let mut out = vec![0.0; a.len() + b.len() - 1];
    for (i, &x) in a.iter().enumerate() {
        for (j, &y) in b.iter().enumerate() {
            out[i + j] += x * y;
        }
    }
    out
}
