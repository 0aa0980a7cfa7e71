//! Matignon's stability test for the closed loop of a law with the plant `1/(J s² + B s)`, and
//! the paper's damping regions (Section 5).
//!
//! A loop of commensurate order q has a characteristic polynomial in `σ = s^q`; it is stable iff
//! every root has `|arg σ| > qπ/2`. Multiplying `1 + C(s)/(J s² + B s) = 0` by `J s² + B s`, then
//! by the lowest power that clears negative exponents:
//! - PID and PII^½DD^½ (q = ½, times s): `J σ⁶ + (B + K_d) σ⁴ + K_hd σ³ + K_p σ² + K_hi σ + K_i`
//!   (PID: `K_hd = K_hi = 0`);
//! - PI^λD^μ (times s^λ): `J s^{2+λ} + B s^{1+λ} + K_fd s^{λ+μ} + K_p s^λ + K_fi` with
//!   `q = 1/n`, the smallest `n ≤ 20` for which λ and μ are multiples of q within
//!   [`COMMENSURATE_TOL`]; otherwise the test is refused.
//!
//! Regions by `θ = |arg σ|`, with `=` meaning within [`ANGLE_TOL`] rad: unstable `θ < qπ/2`,
//! marginal `θ = qπ/2` or `σ = 0`, under-damped `qπ/2 < θ < qπ`, over-damped `θ = qπ`
//! (a negative real pole in s), hyper-damped `qπ < θ < π`, ultra-damped `θ = π`. For q = ½ these are
//! the paper's π/4, π/2 and π. A zero constant term (K_i = 0, or K_fi = 0) puts a root at σ = 0:
//! the verdict is marginal, not stable.
//!
//! Roots are found by the Aberth–Ehrlich iteration and polished by Newton's method; no linear
//! algebra dependency. Pure computation, no I/O.

use std::f64::consts::PI;

use num_complex::Complex64;
use serde::Serialize;
use thiserror::Error;

use super::gains::Gains;
use crate::plant::Plant;

/// Tolerance on angles for the "=" regions, rad (≈ 5.7·10⁻⁵ degrees).
pub const ANGLE_TOL: f64 = 1e-6;
/// How close λ and μ must be to multiples of 1/n to count as commensurate.
pub const COMMENSURATE_TOL: f64 = 1e-6;
/// Largest denominator n tried for the commensurate order q = 1/n.
pub const MAX_DENOMINATOR: u32 = 20;

/// Why the test cannot be run.
#[derive(Debug, Error, Clone, PartialEq)]
pub enum StabilityError {
    /// J must be positive and finite, B non-negative and finite.
    #[error("the plant needs inertia > 0 and damping ≥ 0, both finite (got J = {inertia}, B = {damping})")]
    Plant {
        /// J
        inertia: f64,
        /// B
        damping: f64,
    },
    /// A gain is not finite or an order not positive.
    #[error("gain {name} = {value} is not allowed (gains finite, orders positive)")]
    Gain {
        /// the gain's name
        name: &'static str,
        /// its value
        value: f64,
    },
    /// λ, μ have no common order 1/n with n ≤ 20.
    #[error("lambda = {lambda} and mu = {mu} are not multiples of a common order 1/n with n ≤ {MAX_DENOMINATOR} (within {COMMENSURATE_TOL:e}): Matignon's test needs a commensurate order")]
    NotCommensurate {
        /// λ
        lambda: f64,
        /// μ
        mu: f64,
    },
    /// The root finder did not converge (it should not happen for finite coefficients).
    #[error("the root finder did not converge for the characteristic polynomial of degree {0}")]
    NoConvergence(usize),
}

/// Where a root lies (paper, Section 5).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum Region {
    /// `|arg σ| < qπ/2`.
    Unstable,
    /// `|arg σ| = qπ/2`, or `σ = 0`.
    Marginal,
    /// `qπ/2 < |arg σ| < qπ`.
    UnderDamped,
    /// `|arg σ| = qπ`.
    OverDamped,
    /// `qπ < |arg σ| < π`.
    HyperDamped,
    /// `|arg σ| = π`.
    UltraDamped,
}

impl std::fmt::Display for Region {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            Region::Unstable => "unstable",
            Region::Marginal => "marginal",
            Region::UnderDamped => "under-damped",
            Region::OverDamped => "over-damped",
            Region::HyperDamped => "hyper-damped",
            Region::UltraDamped => "ultra-damped",
        })
    }
}

/// One root σ of the characteristic polynomial.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Root {
    /// Re σ.
    pub re: f64,
    /// Im σ.
    pub im: f64,
    /// arg σ, degrees in (−180, 180].
    pub arg_deg: f64,
    /// Its region.
    pub region: Region,
}

/// The verdict of Matignon's test.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct StabilityReport {
    /// Every root strictly inside the stable region.
    pub stable: bool,
    /// No root unstable, but at least one on the boundary `|arg σ| = qπ/2` or at σ = 0.
    pub marginal: bool,
    /// The commensurate order q of σ = s^q.
    pub q: f64,
    /// The roots, sorted by |arg σ| then by Im σ descending.
    pub roots: Vec<Root>,
}

/// The characteristic polynomial in σ = s^q: q and its coefficients by ascending power.
#[derive(Debug, Clone, PartialEq)]
pub struct Characteristic {
    /// The commensurate order.
    pub q: f64,
    /// `coefficients[i]` multiplies σ^i.
    pub coefficients: Vec<f64>,
}

/// The closed loop's characteristic polynomial in σ = s^q (module documentation).
pub fn characteristic(g: &Gains, p: &Plant) -> Result<Characteristic, StabilityError> {
    if !(p.inertia.is_finite() && p.inertia > 0.0 && p.damping.is_finite() && p.damping >= 0.0) {
        return Err(StabilityError::Plant {
            inertia: p.inertia,
            damping: p.damping,
        });
    }
    for (name, value) in g.named() {
        if !value.is_finite() {
            return Err(StabilityError::Gain { name, value });
        }
    }
    let (j, b) = (p.inertia, p.damping);
    match *g {
        Gains::Pid(g) => Ok(Characteristic {
            q: 0.5,
            coefficients: vec![g.ki, 0.0, g.kp, 0.0, b + g.kd, 0.0, j],
        }),
        Gains::Piidd(g) => Ok(Characteristic {
            q: 0.5,
            coefficients: vec![g.ki, g.khi, g.kp, g.khd, b + g.kd, 0.0, j],
        }),
        Gains::PiLambdaDMu(g) => {
            for (name, value) in [("lambda", g.lambda), ("mu", g.mu)] {
                if value <= 0.0 {
                    return Err(StabilityError::Gain { name, value });
                }
            }
            let n = (1..=MAX_DENOMINATOR)
                .find(|&n| {
                    let n = f64::from(n);
                    [g.lambda, g.mu]
                        .iter()
                        .all(|&x| (x - (x * n).round() / n).abs() <= COMMENSURATE_TOL)
                })
                .ok_or(StabilityError::NotCommensurate {
                    lambda: g.lambda,
                    mu: g.mu,
                })?;
            let nf = f64::from(n);
            let a = (g.lambda * nf).round() as usize;
            let bb = (g.mu * nf).round() as usize;
            let n = n as usize;
            let mut c = vec![0.0; (2 * n + a).max(a + bb) + 1];
            c[2 * n + a] += j;
            c[n + a] += b;
            c[a + bb] += g.kfd;
            c[a] += g.kp;
            c[0] += g.kfi;
            Ok(Characteristic {
                q: 1.0 / nf,
                coefficients: c,
            })
        }
    }
}

/// Matignon's test of the closed loop of `g` with plant `p`.
pub fn matignon(g: &Gains, p: &Plant) -> Result<StabilityReport, StabilityError> {
    let ch = characteristic(g, p)?;
    let q = ch.q;
    let roots = polynomial_roots(&ch.coefficients)?;
    let mut out: Vec<Root> = roots
        .into_iter()
        .map(|z| {
            let mut z = z;
            if z.im.abs() <= ANGLE_TOL * z.norm() {
                z.im = 0.0;
            }
            let arg = if z == Complex64::new(0.0, 0.0) {
                0.0
            } else {
                z.arg()
            };
            Root {
                re: z.re,
                im: z.im,
                arg_deg: arg.to_degrees(),
                region: region(z, q),
            }
        })
        .collect();
    out.sort_by(|x, y| {
        x.arg_deg
            .abs()
            .total_cmp(&y.arg_deg.abs())
            .then(y.im.total_cmp(&x.im))
    });
    let unstable = out.iter().any(|r| r.region == Region::Unstable);
    let marginal = !unstable && out.iter().any(|r| r.region == Region::Marginal);
    Ok(StabilityReport {
        stable: !unstable && !marginal,
        marginal,
        q,
        roots: out,
    })
}

fn region(z: Complex64, q: f64) -> Region {
    if z.re == 0.0 && z.im == 0.0 {
        return Region::Marginal;
    }
    let t = z.arg().abs();
    let edge = q * PI / 2.0;
    if t < edge - ANGLE_TOL {
        Region::Unstable
    } else if t <= edge + ANGLE_TOL {
        Region::Marginal
    } else if t < q * PI - ANGLE_TOL {
        Region::UnderDamped
    } else if t <= q * PI + ANGLE_TOL {
        Region::OverDamped
    } else if t < PI - ANGLE_TOL {
        Region::HyperDamped
    } else {
        Region::UltraDamped
    }
}

/// p(z) and p'(z) by Horner, coefficients ascending.
fn eval(c: &[Complex64], z: Complex64) -> (Complex64, Complex64) {
    let mut p = Complex64::new(0.0, 0.0);
    let mut d = Complex64::new(0.0, 0.0);
    for &a in c.iter().rev() {
        d = d * z + p;
        p = p * z + a;
    }
    (p, d)
}

/// All roots of `Σ c_i z^i` (ascending coefficients, real), with multiplicity. Exact zero
/// coefficients at either end are stripped first (σ = 0 roots are returned exactly).
pub fn polynomial_roots(c: &[f64]) -> Result<Vec<Complex64>, StabilityError> {
    let hi = match c.iter().rposition(|&a| a != 0.0) {
        Some(h) => h,
        None => return Ok(Vec::new()),
    };
    let lo = c.iter().position(|&a| a != 0.0).unwrap_or(0);
    let mut roots = vec![Complex64::new(0.0, 0.0); lo];
    let poly: Vec<Complex64> = c[lo..=hi].iter().map(|&a| Complex64::new(a, 0.0)).collect();
    let deg = poly.len() - 1;
    if deg == 0 {
        return Ok(roots);
    }
    // Start on a circle of the roots' geometric-mean modulus, rotated off the real axis.
    let r = (poly[0].norm() / poly[deg].norm()).powf(1.0 / deg as f64);
    let mut z: Vec<Complex64> = (0..deg)
        .map(|k| Complex64::from_polar(r, 2.0 * PI * k as f64 / deg as f64 + 0.4))
        .collect();
    let mut converged = false;
    for _ in 0..2000 {
        let mut worst: f64 = 0.0;
        for i in 0..deg {
            let (p, d) = eval(&poly, z[i]);
            if p.norm() == 0.0 {
                continue;
            }
            let ratio = p / d;
            let sum: Complex64 = (0..deg)
                .filter(|&k| k != i)
                .map(|k| 1.0 / (z[i] - z[k]))
                .sum();
            let w = ratio / (1.0 - ratio * sum);
            if w.is_finite() {
                z[i] -= w;
                worst = worst.max(w.norm() / z[i].norm().max(f64::MIN_POSITIVE));
            }
        }
        if worst < 1e-15 {
            converged = true;
            break;
        }
    }
    if !converged || z.iter().any(|v| !v.is_finite()) {
        return Err(StabilityError::NoConvergence(deg));
    }
    // Newton polishing, kept only where it lowers |p|.
    for v in &mut z {
        for _ in 0..3 {
            let (p, d) = eval(&poly, *v);
            let next = *v - p / d;
            if next.is_finite() && eval(&poly, next).0.norm() < p.norm() {
                *v = next;
            } else {
                break;
            }
        }
    }
    roots.extend(z);
    Ok(roots)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn roots_of_known_polynomials() {
        // (z − 1)(z + 2)(z² + 1) = z⁴ + z³ − z² + z − 2
        let r = polynomial_roots(&[-2.0, 1.0, -1.0, 1.0, 1.0]).unwrap();
        assert_eq!(r.len(), 4);
        let want = [
            Complex64::new(-2.0, 0.0),
            Complex64::new(0.0, -1.0),
            Complex64::new(0.0, 1.0),
            Complex64::new(1.0, 0.0),
        ];
        for b in want {
            assert!(r.iter().any(|a| (a - b).norm() < 1e-12), "{b} not in {r:?}");
        }
        // z²(z − 3): two exact zeros.
        let r = polynomial_roots(&[0.0, 0.0, -3.0, 1.0]).unwrap();
        assert_eq!(r.iter().filter(|z| z.norm() == 0.0).count(), 2);
        assert!(r.iter().any(|z| (z - 3.0).norm() < 1e-13));
    }

    #[test]
    fn regions_for_half_order() {
        let at = |deg: f64| Complex64::from_polar(1.0, deg.to_radians());
        assert_eq!(region(at(30.0), 0.5), Region::Unstable);
        assert_eq!(region(at(45.0), 0.5), Region::Marginal);
        assert_eq!(region(at(70.2), 0.5), Region::UnderDamped);
        assert_eq!(region(Complex64::new(0.0, -2.0), 0.5), Region::OverDamped);
        assert_eq!(region(at(-135.0), 0.5), Region::HyperDamped);
        assert_eq!(region(Complex64::new(-1.0, 0.0), 0.5), Region::UltraDamped);
        assert_eq!(region(Complex64::new(0.0, 0.0), 0.5), Region::Marginal);
        assert_eq!(Region::HyperDamped.to_string(), "hyper-damped");
    }
}
