//! Continuous-time unit-step responses of the closed loop `T(s) = C P/(1 + C P)` with the plant
//! `P(s) = 1/(J s² + B s)` — the paper's Fig. 7 (Section 7.1, its "CTS") — and their figures:
//! overshoot, 10–90 % rise time, 2 % settling time, peak time.
//!
//! # Method
//!
//! The response `y(t)` is the inverse Laplace transform of `F(s) = T(s)/s`, computed at each `t` by
//! the **fixed Talbot** method of Abate & Whitt (*INFORMS J. Computing* 18, 2006): the Bromwich
//! integral is taken along the deformed contour `s(θ) = rθ(cot θ + i)`, `−π < θ < π`, with
//! `r = 2M/(5t)`, by the trapezoidal rule on `M` nodes,
//!
//! `y(t) ≈ (r/M)·[½ F(r) e^{rt} + Σ_{k=1}^{M−1} Re(e^{t s_k} F(s_k)(1 + iσ_k))]`,
//! `θ_k = kπ/M`, `s_k = s(θ_k)`, `σ_k = θ_k + (θ_k cot θ_k − 1) cot θ_k`.
//!
//! The contour runs to `Re s → −∞` on both sides of the negative real axis, so it encloses the
//! branch cut of the principal `s^{±½}` (`s^λ`, `s^μ`) and the real poles; but it reaches only
//! `|Im s| < rπ`, so a complex pole `p` falls outside it once `t·|Im p| > 0.4Mπ` — for a lightly
//! damped loop while its contribution `e^{Re p·t}` still matters. So the complex poles are taken
//! out first: the closed loop's poles on the principal sheet are the roots of its characteristic
//! polynomial in `σ = s^q` ([`super::stability::characteristic`]) with `|arg σ| < qπ`, mapped by
//! `s = σ^{1/q}` and polished by Newton's method on `C(s) + J s² + B s`; each complex one's residue
//! `ρ = C(p)/(p·D'(p))` gives `ρ e^{pt}` exactly, and Talbot inverts the rest,
//! `F(s) − Σ ρ/(s − p)`, which has only the cut and real poles left. (A non-commensurate PI^λD^μ,
//! whose poles are not found, or a repeated pole, gets plain Talbot.)
//!
//! `C(s)` is evaluated exactly ([`super::freq::controller_at`]): no Grünwald–Letnikov filter, no
//! finite memory, no sampling. With [`TALBOT_NODES`] nodes in double precision the result is good
//! to about 1e−9 of the final value (tests/step_response.rs checks it against closed forms and
//! against a converged fine-step Grünwald–Letnikov simulation of the same loop).
//!
//! # What it must never do
//!
//! Pure computation, offline: no I/O, no clock, no logging. It allocates its time grids, so it is
//! never called from the real-time loop; and it never stands in for the discretised law the daemon
//! runs (that is [`crate::sim`]): this is the continuous ideal of the paper's Section 7.

use num_complex::Complex64;
use serde::Serialize;
use thiserror::Error;

use super::loop_input::LoopInputError;
use super::numeric::{bisect, golden_argmax};

use super::freq::{closed_loop_at, controller_at, pow_principal};
use super::gains::Gains;
use super::stability::{characteristic, polynomial_roots};
use crate::plant::Plant;

/// Talbot nodes `M`: in double precision the roundoff of the `e^{rt} = e^{0.4M}` factor and the
/// truncation error (`≈ 10^{−0.6M}`) balance near here.
pub const TALBOT_NODES: usize = 24;

/// Points of the time grid on which the figures are located before they are refined.
pub const GRID_POINTS: usize = 2000;

/// The settling band: ±2 % of the final value.
pub const SETTLING_BAND: f64 = 0.02;

/// Horizons tried by [`StepResponse::auto_horizon`], s: 0.25·2^k up to this.
pub const MAX_AUTO_HORIZON: f64 = 64.0;

/// Why a step response or its figures cannot be given.
#[derive(Debug, Error, Clone, PartialEq)]
pub enum StepError {
    /// The plant or a gain is not usable.
    #[error(transparent)]
    Input(#[from] LoopInputError),
    /// The horizon is not positive and finite.
    #[error("the horizon must be positive and finite, got {0} s")]
    Horizon(f64),
    /// The loop has no finite, non-zero final value (it is unstable or does not follow a step).
    #[error("the closed loop has no usable final value (T(0) = {0}): it does not follow a step")]
    FinalValue(f64),
    /// A closed-loop pole lies in the closed right half-plane.
    #[error("the closed loop is unstable (a pole at {re} {im:+}i rad/s): it has no step response to measure")]
    Unstable {
        /// Re p, rad/s
        re: f64,
        /// Im p, rad/s
        im: f64,
    },
    /// The response did not settle within [`MAX_AUTO_HORIZON`].
    #[error("the step response is not within ±2 % of its final value for the last half of {MAX_AUTO_HORIZON} s: is the loop stable?")]
    NotSettled,
}

/// The inverse Laplace transform of `f` at `t > 0` by the fixed Talbot method with `m` nodes.
pub fn talbot(f: impl Fn(Complex64) -> Complex64, t: f64, m: usize) -> f64 {
    let r = 2.0 * m as f64 / (5.0 * t);
    let mut sum = 0.5 * (f(Complex64::new(r, 0.0)) * (r * t).exp()).re;
    for k in 1..m {
        let theta = k as f64 * std::f64::consts::PI / m as f64;
        let cot = theta.cos() / theta.sin();
        let s = Complex64::new(r * theta * cot, r * theta);
        let sigma = theta + (theta * cot - 1.0) * cot;
        sum += ((s * t).exp() * f(s) * Complex64::new(1.0, sigma)).re;
    }
    r / m as f64 * sum
}

/// The unit-step response of one closed loop.
#[derive(Debug, Clone, PartialEq)]
pub struct StepResponse {
    gains: Gains,
    plant: Plant,
    final_value: f64,
    /// The complex poles taken out of `F` and their residues (conjugates included).
    poles: Vec<(Complex64, Complex64)>,
}

/// The figures of a step response, from [`StepResponse::figures`].
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct StepFigures {
    /// Overshoot `100·(y_peak − y_∞)/y_∞`, %, 0 if the response never exceeds `y_∞`.
    pub overshoot_pct: f64,
    /// 10–90 % rise time: from the first time `y = 0.1 y_∞` to the first time `y = 0.9 y_∞`, s.
    pub rise_s: Option<f64>,
    /// 2 % settling time: the last time `|y − y_∞| = 0.02 y_∞` within the horizon, s; `None` if the
    /// response is still outside the band at the end of the horizon.
    pub settling_s: Option<f64>,
    /// Time of the peak (the highest value above `y_∞`), s; `None` without overshoot.
    pub peak_s: Option<f64>,
    /// `y_∞ = T(0)` (1 for any loop whose controller does not vanish at s = 0).
    pub final_value: f64,
    /// The horizon the figures were found over, s.
    pub horizon_s: f64,
}

impl StepResponse {
    /// The closed loop of `gains` with `plant`; checks that it has a final value to measure against.
    pub fn new(gains: &Gains, plant: &Plant) -> Result<Self, StepError> {
        super::loop_input::check(gains, plant)?;
        // Final value theorem: y(∞) = T(0), taken just right of the origin.
        let final_value = closed_loop_at(gains, plant, Complex64::new(1e-12, 0.0)).re;
        if !(final_value.is_finite() && final_value.abs() > 1e-9) {
            return Err(StepError::FinalValue(final_value));
        }
        let poles = complex_poles(gains, plant)?;
        Ok(StepResponse {
            gains: *gains,
            plant: *plant,
            final_value,
            poles,
        })
    }

    /// The complex closed-loop poles whose residues are added exactly, each with its residue in
    /// `T(s)/s` (both of a conjugate pair).
    pub fn complex_poles(&self) -> &[(Complex64, Complex64)] {
        &self.poles
    }

    /// `y_∞ = T(0)`.
    pub fn final_value(&self) -> f64 {
        self.final_value
    }

    /// `y(t)`, the response to a unit step at t = 0; `y(t) = 0` for `t ≤ 0` (the loop starts at
    /// rest and `T(s)` is strictly proper for the laws here, so there is no jump at 0).
    pub fn at(&self, t: f64) -> f64 {
        if t <= 0.0 {
            return 0.0;
        }
        let (g, p) = (self.gains, self.plant);
        let rest = |s: Complex64| {
            let mut f = closed_loop_at(&g, &p, s) / s;
            for &(pole, res) in &self.poles {
                f -= res / (s - pole);
            }
            f
        };
        let exact: Complex64 = self.poles.iter().map(|&(q, r)| r * (q * t).exp()).sum();
        talbot(rest, t, TALBOT_NODES) + exact.re
    }

    /// `(t, y(t))` at `n + 1` evenly spaced times from 0 to `horizon`.
    pub fn sample(&self, horizon: f64, n: usize) -> Vec<(f64, f64)> {
        let n = n.max(1);
        (0..=n)
            .map(|i| {
                let t = horizon * i as f64 / n as f64;
                (t, self.at(t))
            })
            .collect()
    }

    /// Overshoot, rise, settling and peak times over `[0, horizon]`: located on a grid of
    /// [`GRID_POINTS`] intervals, then refined on `y(t)` itself (bisection for the crossings,
    /// golden section for the peak) to about 1e−9 of the horizon.
    pub fn figures(&self, horizon: f64) -> Result<StepFigures, StepError> {
        if !(horizon.is_finite() && horizon > 0.0) {
            return Err(StepError::Horizon(horizon));
        }
        let grid = self.sample(horizon, GRID_POINTS);
        Ok(self.figures_on(&grid, horizon))
    }

    fn figures_on(&self, grid: &[(f64, f64)], horizon: f64) -> StepFigures {
        let yf = self.final_value;
        // Work on the normalised response z = y/y_∞ so a negative final value needs no care.
        let z = |t: f64| self.at(t) / yf;
        let zs: Vec<f64> = grid.iter().map(|p| p.1 / yf).collect();
        let first_up = |level: f64| -> Option<f64> {
            let i = zs.iter().position(|&v| v >= level)?;
            if i == 0 {
                return Some(grid[0].0);
            }
            Some(bisect(|t| z(t) - level, grid[i - 1].0, grid[i].0))
        };
        let rise_s = match (first_up(0.1), first_up(0.9)) {
            (Some(a), Some(b)) => Some(b - a),
            _ => None,
        };
        let outside = |v: f64| (v - 1.0).abs() > SETTLING_BAND;
        let settling_s = match zs.iter().rposition(|&v| outside(v)) {
            None => Some(0.0),
            Some(i) if i + 1 == zs.len() => None,
            Some(i) => {
                // The band edge crossed last: above it if the sample was above, else below.
                let edge = if zs[i] > 1.0 {
                    1.0 + SETTLING_BAND
                } else {
                    1.0 - SETTLING_BAND
                };
                Some(bisect(|t| z(t) - edge, grid[i].0, grid[i + 1].0))
            }
        };
        let (imax, &zmax) = zs
            .iter()
            .enumerate()
            .max_by(|a, b| a.1.total_cmp(b.1))
            .expect("the grid is not empty");
        let (peak_s, overshoot_pct) = if zmax > 1.0 && imax + 1 < zs.len() {
            let lo = grid[imax.saturating_sub(1)].0;
            let hi = grid[imax + 1].0;
            let tp = golden_argmax(z, lo, hi);
            (Some(tp), 100.0 * (z(tp).max(zmax) - 1.0))
        } else if zmax > 1.0 {
            (Some(grid[imax].0), 100.0 * (zmax - 1.0))
        } else {
            (None, 0.0)
        };
        StepFigures {
            overshoot_pct,
            rise_s,
            settling_s,
            peak_s,
            final_value: yf,
            horizon_s: horizon,
        }
    }

    /// The first horizon `0.25·2^k` s (k = 0, 1, …, up to [`MAX_AUTO_HORIZON`]) over which the
    /// response has settled (within ±2 % of `y_∞`) before half the horizon: long enough to
    /// settle, with the settled part at least as long as the transient.
    pub fn auto_horizon(&self) -> Result<f64, StepError> {
        let mut horizon = 0.25;
        while horizon <= MAX_AUTO_HORIZON {
            // A coarse grid suffices to decide; the figures are found on the fine one.
            let grid = self.sample(horizon, GRID_POINTS / 4);
            let last_out = grid
                .iter()
                .rposition(|p| (p.1 / self.final_value - 1.0).abs() > SETTLING_BAND);
            match last_out {
                Some(i) if grid[i].0 > 0.5 * horizon => horizon *= 2.0,
                _ => return Ok(horizon),
            }
        }
        Err(StepError::NotSettled)
    }
}

/// `D(s) = C(s) + J s² + B s` and `D'(s)`: the closed loop's poles are the zeros of `D`.
fn characteristic_at(g: &Gains, p: &Plant, s: Complex64) -> (Complex64, Complex64) {
    let dc = match *g {
        Gains::Pid(g) => g.kd - g.ki / (s * s),
        Gains::Piidd(g) => {
            g.kd - g.ki / (s * s) - 0.5 * g.khi * pow_principal(s, -1.5)
                + 0.5 * g.khd * pow_principal(s, -0.5)
        }
        Gains::PiLambdaDMu(g) => {
            -g.lambda * g.kfi * pow_principal(s, -g.lambda - 1.0)
                + g.mu * g.kfd * pow_principal(s, g.mu - 1.0)
        }
    };
    (
        controller_at(g, s) + p.inertia * s * s + p.damping * s,
        dc + 2.0 * p.inertia * s + p.damping,
    )
}

/// The closed loop's complex poles on the principal sheet with their residues in `T(s)/s`
/// (module documentation); empty where the poles cannot be found or a residue is not finite.
fn complex_poles(g: &Gains, p: &Plant) -> Result<Vec<(Complex64, Complex64)>, StepError> {
    let Ok(ch) = characteristic(g, p) else {
        return Ok(Vec::new());
    };
    let Ok(roots) = polynomial_roots(&ch.coefficients) else {
        return Ok(Vec::new());
    };
    let q = ch.q;
    let mut out = Vec::new();
    for w in roots {
        // σ = 0 comes from clearing negative powers, not from the loop.
        if w.norm() < 1e-12 || w.arg().abs() >= q * std::f64::consts::PI * (1.0 - 1e-9) {
            continue;
        }
        let mut pole = Complex64::from_polar(w.norm().powf(1.0 / q), w.arg() / q);
        for _ in 0..8 {
            let (d, dd) = characteristic_at(g, p, pole);
            let next = pole - d / dd;
            if !(next.re.is_finite() && next.im.is_finite()) {
                break;
            }
            pole = next;
        }
        if pole.re >= 0.0 {
            return Err(StepError::Unstable {
                re: pole.re,
                im: pole.im,
            });
        }
        if pole.im.abs() <= 1e-9 * pole.norm() {
            continue; // on the negative real axis: inside Talbot's contour
        }
        let (_, dd) = characteristic_at(g, p, pole);
        let res = controller_at(g, pole) / (pole * dd);
        if !(res.re.is_finite() && res.im.is_finite()) || dd.norm() < 1e-12 * pole.norm() {
            return Ok(Vec::new()); // a repeated pole: leave it to Talbot
        }
        out.push((pole, res));
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn talbot_inverts_textbook_transforms() {
        // 1/(s+1) → e^{−t}; 1/(s²+1) → sin t; s^{−3/2} → 2√(t/π) (a branch cut at 0).
        for t in [0.01, 0.3, 1.0, 5.0] {
            let e = talbot(|s| 1.0 / (s + 1.0), t, TALBOT_NODES);
            assert!((e - (-t).exp()).abs() < 1e-9, "exp at {t}: {e}");
            let sn = talbot(|s| 1.0 / (s * s + 1.0), t, TALBOT_NODES);
            assert!((sn - t.sin()).abs() < 1e-9, "sin at {t}: {sn}");
            let h = talbot(|s| 1.0 / (s * s.sqrt()), t, TALBOT_NODES);
            let want = 2.0 * (t / std::f64::consts::PI).sqrt();
            assert!((h - want).abs() < 1e-9 * want.max(1.0), "t^½ at {t}: {h}");
        }
    }

    #[test]
    fn an_unstable_loop_is_refused() {
        // J s³ + (B + kd) s² + kp s + ki is Hurwitz iff ki < (B + kd)·kp/J (≈ 0.35 here).
        use super::super::gains::PidGains;
        let plant = Plant {
            inertia: 1.04e-3,
            damping: 1.45e-3,
        };
        let pid = |ki| {
            Gains::Pid(PidGains {
                kp: 0.25,
                ki,
                kd: 0.0,
            })
        };
        assert!(matches!(
            StepResponse::new(&pid(1.0), &plant),
            Err(StepError::Unstable { .. })
        ));
        assert!(StepResponse::new(&pid(0.2), &plant).is_ok());
    }
}
