//! Continuous-time frequency responses of the controllers, the plant and the loop, and the loop's
//! figures of merit: gain crossover, phase margin, closed-loop −3 dB bandwidth.
//!
//! Fractional powers use the principal branch, `(jω)^a = ω^a·e^{j aπ/2}`. The figures are found
//! by bracketing a sign change on a log grid over [`GRID_LO`, `GRID_HI`] and refining it by
//! bisection in `ln ω` to machine precision, so they neither depend on a starting guess nor miss
//! a crossing between grid points wider than the grid spacing. Pure computation, no I/O.

use std::f64::consts::{FRAC_1_SQRT_2, PI};

use num_complex::Complex64;
use serde::Serialize;
use thiserror::Error;

use super::loop_input::LoopInputError;

use super::gains::Gains;
use crate::plant::Plant;

/// Lowest frequency searched for crossings, rad/s.
pub const GRID_LO: f64 = 1e-6;
/// Highest frequency searched for crossings, rad/s.
pub const GRID_HI: f64 = 1e8;
const GRID_POINTS: usize = 1401; // 100 per decade

/// Why the loop figures cannot be given.
#[derive(Debug, Error, Clone, PartialEq)]
pub enum FreqError {
    /// The plant or a gain is not usable.
    #[error(transparent)]
    Input(#[from] LoopInputError),
    /// |L(jω)| never falls through 1 between GRID_LO and GRID_HI.
    #[error("the open-loop gain does not cross 1 between {GRID_LO:e} and {GRID_HI:e} rad/s")]
    NoCrossover,
    /// |T(jω)| does not start above and fall through 1/√2 between GRID_LO and GRID_HI.
    #[error("the closed-loop gain does not fall through −3 dB between {GRID_LO:e} and {GRID_HI:e} rad/s")]
    NoBandwidth,
}

/// The loop's figures of merit.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct LoopFigures {
    /// Gain crossover: the lowest ω where |L(jω)| falls through 1, rad/s.
    pub crossover: f64,
    /// Phase margin at the crossover, `180° + ∠L(jω_c)`, degrees in (−180, 180].
    pub phase_margin: f64,
    /// Closed-loop bandwidth: the lowest ω where |L/(1+L)| falls through 1/√2 (−3 dB), rad/s.
    pub bandwidth: f64,
}

/// `(jω)^a` on the principal branch.
fn jw_pow(w: f64, a: f64) -> Complex64 {
    Complex64::from_polar(w.powf(a), a * PI / 2.0)
}

/// `C(jω)` of the law in `g`.
pub fn controller_response(g: &Gains, w: f64) -> Complex64 {
    let s = Complex64::new(0.0, w);
    match *g {
        Gains::Pid(g) => g.kp + g.ki / s + g.kd * s,
        Gains::PiLambdaDMu(g) => g.kp + g.kfi * jw_pow(w, -g.lambda) + g.kfd * jw_pow(w, g.mu),
        Gains::Piidd(g) => {
            let r = jw_pow(w, 0.5);
            g.kp + g.ki / s + g.khi / r + g.kd * s + g.khd * r
        }
    }
}

/// `s^a` on the principal branch, `|s|^a·e^{j a·arg s}` with `arg s ∈ (−π, π]` (the branch cut on
/// the negative real axis); `s^0 = 1`.
pub fn pow_principal(s: Complex64, a: f64) -> Complex64 {
    if a == 0.0 {
        return Complex64::new(1.0, 0.0);
    }
    Complex64::from_polar(s.norm().powf(a), a * s.arg())
}

/// `C(s)` of the law in `g` at a complex `s ≠ 0`: the exact transfer function, fractional powers
/// `s^{±½}` (`s^{−λ}`, `s^{μ}`) on the principal branch. On `s = jω` it is
/// [`controller_response`]`(g, ω)`.
pub fn controller_at(g: &Gains, s: Complex64) -> Complex64 {
    match *g {
        Gains::Pid(g) => g.kp + g.ki / s + g.kd * s,
        Gains::PiLambdaDMu(g) => {
            g.kp + g.kfi * pow_principal(s, -g.lambda) + g.kfd * pow_principal(s, g.mu)
        }
        Gains::Piidd(g) => {
            let r = pow_principal(s, 0.5);
            g.kp + g.ki / s + g.khi / r + g.kd * s + g.khd * r
        }
    }
}

/// The closed loop `T(s) = C P/(1 + C P)` at a complex `s ≠ 0`, computed as `C/(C + J s² + B s)`
/// (no cancellation where |C P| is large, near s = 0).
pub fn closed_loop_at(g: &Gains, p: &Plant, s: Complex64) -> Complex64 {
    let c = controller_at(g, s);
    c / (c + p.inertia * s * s + p.damping * s)
}

/// `P(jω) = 1/(J s² + B s)` at `s = jω`.
pub fn plant_response(p: &Plant, w: f64) -> Complex64 {
    let s = Complex64::new(0.0, w);
    1.0 / (p.inertia * s * s + p.damping * s)
}

/// `L(jω) = C(jω)·P(jω)`.
pub fn open_loop(g: &Gains, p: &Plant, w: f64) -> Complex64 {
    controller_response(g, w) * plant_response(p, w)
}

/// `T(jω) = L/(1 + L)`.
pub fn closed_loop(g: &Gains, p: &Plant, w: f64) -> Complex64 {
    let l = open_loop(g, p, w);
    l / (1.0 + l)
}

/// `n` frequencies spaced evenly in `ln ω` from `lo` to `hi` inclusive (`[lo]` for n = 1).
pub fn log_space(lo: f64, hi: f64, n: usize) -> Vec<f64> {
    match n {
        0 => Vec::new(),
        1 => vec![lo],
        _ => {
            let (a, b) = (lo.ln(), hi.ln());
            (0..n)
                .map(|i| {
                    if i == 0 {
                        lo
                    } else if i + 1 == n {
                        hi
                    } else {
                        (a + (b - a) * i as f64 / (n - 1) as f64).exp()
                    }
                })
                .collect()
        }
    }
}

/// The lowest ω on the grid where `f` goes from ≥ 0 to < 0, refined by bisection in ln ω.
fn first_fall(f: impl Fn(f64) -> f64) -> Option<f64> {
    let grid = log_space(GRID_LO, GRID_HI, GRID_POINTS);
    let i = grid
        .windows(2)
        .position(|p| f(p[0]) >= 0.0 && f(p[1]) < 0.0)?;
    let (mut a, mut b) = (grid[i].ln(), grid[i + 1].ln());
    for _ in 0..200 {
        let m = 0.5 * (a + b);
        if m <= a || m >= b {
            break;
        }
        if f(m.exp()) >= 0.0 {
            a = m;
        } else {
            b = m;
        }
    }
    Some((0.5 * (a + b)).exp())
}

/// Crossover, phase margin and bandwidth of the loop `g` with plant `p`.
pub fn loop_figures(g: &Gains, p: &Plant) -> Result<LoopFigures, FreqError> {
    super::loop_input::check(g, p)?;
    let crossover = first_fall(|w| open_loop(g, p, w).norm().ln()).ok_or(FreqError::NoCrossover)?;
    // ∠P = −90° − atan(Jω/B) ∈ (−180°, −90°], added to the principal ∠C so the sum is unwrapped.
    let phase_c = controller_response(g, crossover).arg();
    let phase_p = -PI / 2.0 - (p.inertia * crossover).atan2(p.damping);
    let mut phase_margin = 180.0 + (phase_c + phase_p).to_degrees();
    if phase_margin > 180.0 {
        phase_margin -= 360.0;
    }
    if closed_loop(g, p, GRID_LO).norm() <= FRAC_1_SQRT_2 {
        return Err(FreqError::NoBandwidth);
    }
    let bandwidth = first_fall(|w| closed_loop(g, p, w).norm() - FRAC_1_SQRT_2)
        .ok_or(FreqError::NoBandwidth)?;
    Ok(LoopFigures {
        crossover,
        phase_margin,
        bandwidth,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn log_space_ends_and_ratio() {
        let v = log_space(0.1, 1000.0, 5);
        assert_eq!(v.len(), 5);
        assert_eq!(v[0], 0.1);
        assert_eq!(v[4], 1000.0);
        assert!((v[2] - 10.0).abs() < 1e-12);
        assert!(log_space(1.0, 2.0, 0).is_empty());
        assert_eq!(log_space(3.0, 9.0, 1), vec![3.0]);
    }

    #[test]
    fn complex_s_on_the_imaginary_axis_is_the_frequency_response() {
        use super::super::gains::{PiLambdaDMuGains, PiiddGains};
        let plant = Plant {
            inertia: 1.04e-3,
            damping: 1.45e-3,
        };
        let laws = [
            Gains::Piidd(PiiddGains {
                kp: 0.33,
                ki: 0.005,
                khi: 0.093,
                kd: 0.035,
                khd: 0.25,
            }),
            Gains::PiLambdaDMu(PiLambdaDMuGains {
                kp: 0.3,
                kfi: 0.02,
                kfd: 0.05,
                lambda: 0.7,
                mu: 1.3,
            }),
        ];
        for g in &laws {
            for w in [1e-3, 0.37, 34.0, 1e5] {
                let s = Complex64::new(0.0, w);
                let (a, b) = (controller_at(g, s), controller_response(g, w));
                assert!((a - b).norm() <= 1e-12 * b.norm(), "{g:?} at {w}");
                let (a, b) = (closed_loop_at(g, &plant, s), closed_loop(g, &plant, w));
                assert!(
                    (a - b).norm() <= 1e-12 * b.norm().max(1e-300),
                    "{g:?} at {w}"
                );
            }
        }
        // The principal branch: (−4 ± 0i)^½ approached from above and below.
        let up = pow_principal(Complex64::new(-4.0, 1e-300), 0.5);
        let down = pow_principal(Complex64::new(-4.0, -1e-300), 0.5);
        assert!((up - Complex64::new(0.0, 2.0)).norm() < 1e-12);
        assert!((down - Complex64::new(0.0, -2.0)).norm() < 1e-12);
    }

    #[test]
    fn integer_orders_agree_across_laws() {
        // PI^λD^μ with λ = μ = 1 is the PID.
        use super::super::gains::{PiLambdaDMuGains, PidGains};
        let pid = Gains::Pid(PidGains {
            kp: 0.25,
            ki: 0.005,
            kd: 0.035,
        });
        let fo = Gains::PiLambdaDMu(PiLambdaDMuGains {
            kp: 0.25,
            kfi: 0.005,
            kfd: 0.035,
            lambda: 1.0,
            mu: 1.0,
        });
        for w in [0.01, 1.0, 34.0, 1e4] {
            let d = controller_response(&pid, w) - controller_response(&fo, w);
            assert!(d.norm() < 1e-12 * controller_response(&pid, w).norm());
        }
    }
}
