//! Matignon's stability test for the closed loop of a law with the plant `1/(J s² + B s)`, and
//! the paper's damping regions (Section 5).
//!
//! A loop of commensurate order q has a characteristic polynomial in `σ = s^q`; it is stable iff
//! every root has `|arg σ| > qπ/2`.
//!
//! Multiplying `1 + C(s)/(J s² + B s) = 0` by `J s² + B s` gives `J s² + B s + C(s) = 0`, whose
//! lowest power is that of the integrating term actually present; it is multiplied by that
//! power's inverse and no more (multiplying by s when K_i = 0 would add a σ = 0 root that the loop
//! does not have):
//! - PID and PII^½DD^½ (q = ½): `J σ⁶ + (B + K_d) σ⁴ + K_hd σ³ + K_p σ² + K_hi σ + K_i` when
//!   K_i ≠ 0 (times s); divided by σ when K_i = 0 but K_hi ≠ 0, by σ² when both are 0
//!   (PID: `K_hd = K_hi = 0`);
//! - PI^λD^μ: `J s^{2+λ} + B s^{1+λ} + K_fd s^{λ+μ} + K_p s^λ + K_fi` (times s^λ) when K_fi ≠ 0,
//!   else `J s² + B s + K_fd s^μ + K_p`; `q = 1/n`, the smallest `n ≤ 20` for which λ and μ
//!   are multiples of q within [`COMMENSURATE_TOL`]; otherwise the test is refused.
//!
//! A genuine σ = 0 root then remains only when no term gives position feedback (K_p = K_i =
//! K_hi = 0, or K_p = K_fi = 0: a pure derivative leaves the plant's free integrator), and the
//! verdict is marginal. This is the *continuous* ideal; the loop as it runs (period, memory, the
//! drive's delay) is judged by [`super::sampled`].
//!
//! Regions by `θ = |arg σ|`, with `=` meaning within [`ANGLE_TOL`] rad: unstable `θ < qπ/2`,
//! marginal `θ = qπ/2` or `σ = 0`, under-damped `qπ/2 < θ < qπ`, over-damped `θ = qπ`
//! (a negative real pole in s), hyper-damped `qπ < θ < π`, ultra-damped `θ = π`. For q = ½ these are
//! the paper's π/4, π/2 and π.
//!
//! Roots are found by the Aberth–Ehrlich iteration on the polynomial scaled so that its extreme
//! coefficients are equal (gains from 10⁻³⁰⁰ to 10³⁰⁰ neither overflow nor mislead it), and
//! polished by Newton's method; no linear algebra dependency. Pure computation, no I/O.

use std::f64::consts::PI;

use num_complex::Complex64;
use serde::Serialize;
use thiserror::Error;

use super::loop_input::LoopInputError;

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
    /// The plant or a gain is not usable.
    #[error(transparent)]
    Input(#[from] LoopInputError),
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
    super::loop_input::check(g, p)?;
    let (j, b) = (p.inertia, p.damping);
    // Times s (σ²) only as far as the integrating terms present need it.
    let half_order = |ki: f64, khi: f64, kp: f64, khd: f64, kd: f64| {
        let full = [ki, khi, kp, khd, b + kd, 0.0, j];
        let shift = if ki != 0.0 {
            0
        } else if khi != 0.0 {
            1
        } else {
            2
        };
        Characteristic {
            q: 0.5,
            coefficients: full[shift..].to_vec(),
        }
    };
    match *g {
        Gains::Pid(g) => Ok(half_order(g.ki, 0.0, g.kp, 0.0, g.kd)),
        Gains::Piidd(g) => Ok(half_order(g.ki, g.khi, g.kp, g.khd, g.kd)),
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
            // Without K_fi nothing needed the factor s^λ: divide it out again.
            let shift = if g.kfi != 0.0 { 0 } else { a };
            Ok(Characteristic {
                q: 1.0 / nf,
                coefficients: c.split_off(shift),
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

/// Which test gave the continuous verdict.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum ContinuousMethod {
    /// Matignon's test on the polynomial in σ = s^q (commensurate orders).
    Matignon,
    /// The argument principle on the imaginary axis (any orders).
    ArgumentPrinciple,
}

/// The argument principle's count for the characteristic function `Δ(s)` ([`characteristic_terms`]).
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct ArgumentCount {
    /// Zeros of Δ with Re s > 0 (principal sheet); `None` when a zero lies on the imaginary
    /// axis (s ≠ 0) to within rounding, where the count is not defined.
    pub right_half_plane_zeros: Option<usize>,
    /// Δ(0) = 0: no position feedback (the σ = 0 root of Matignon's test).
    pub zero_at_origin: bool,
}

impl ArgumentCount {
    /// No zero in the closed right half-plane.
    pub fn stable(&self) -> bool {
        self.right_half_plane_zeros == Some(0) && !self.zero_at_origin
    }

    /// No zero in the open right half-plane, but one on the imaginary axis or at s = 0.
    pub fn marginal(&self) -> bool {
        match self.right_half_plane_zeros {
            None => true,
            Some(0) => self.zero_at_origin,
            Some(_) => false,
        }
    }
}

/// The continuous ideal's verdict, for any orders: Matignon's test where the orders are
/// commensurate (it decides), the argument principle always (the two agree where both apply;
/// `tests/stability_nyquist.rs`).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ContinuousReport {
    /// Stable.
    pub stable: bool,
    /// Not unstable, but a zero on the stability boundary (not stable).
    pub marginal: bool,
    /// Which test decided.
    pub method: ContinuousMethod,
    /// The argument principle's count.
    pub count: ArgumentCount,
    /// Matignon's test, when the orders are commensurate.
    pub matignon: Option<StabilityReport>,
}

/// The continuous ideal's verdict for any orders (see [`ContinuousReport`]).
pub fn continuous(g: &Gains, p: &Plant) -> Result<ContinuousReport, StabilityError> {
    let count = argument_principle(g, p)?;
    match matignon(g, p) {
        Ok(m) => Ok(ContinuousReport {
            stable: m.stable,
            marginal: m.marginal,
            method: ContinuousMethod::Matignon,
            count,
            matignon: Some(m),
        }),
        Err(StabilityError::NotCommensurate { .. }) => Ok(ContinuousReport {
            stable: count.stable(),
            marginal: count.marginal(),
            method: ContinuousMethod::ArgumentPrinciple,
            count,
            matignon: None,
        }),
        Err(e) => Err(e),
    }
}

/// The characteristic function `Δ(s) = s^α (J s² + B s + C(s))` as terms `(coefficient, power
/// of s)`, ascending powers, equal powers merged and zero coefficients dropped: `α` is the highest
/// integrating order present (1 with K_i, else ½ with K_hi, λ with K_fi, else 0), so Δ is finite
/// at s = 0. Its zeros are the closed loop's poles: `Δ = s^{α+1}(J s + B)(1 + C P)`, and the
/// factor before `1 + C P` has no zero with Re s > 0. For commensurate orders it is Matignon's
/// polynomial ([`characteristic`]) in σ = s^q.
pub fn characteristic_terms(g: &Gains, p: &Plant) -> Result<Vec<(f64, f64)>, StabilityError> {
    super::loop_input::check(g, p)?;
    // (coefficient, power of s) of J s² + B s + C(s).
    let mut t: Vec<(f64, f64)> = vec![(p.inertia, 2.0), (p.damping, 1.0)];
    let alpha = match *g {
        Gains::Pid(g) => {
            t.extend([(g.kp, 0.0), (g.ki, -1.0), (g.kd, 1.0)]);
            if g.ki != 0.0 {
                1.0
            } else {
                0.0
            }
        }
        Gains::Piidd(g) => {
            t.extend([
                (g.kp, 0.0),
                (g.ki, -1.0),
                (g.khi, -0.5),
                (g.kd, 1.0),
                (g.khd, 0.5),
            ]);
            if g.ki != 0.0 {
                1.0
            } else if g.khi != 0.0 {
                0.5
            } else {
                0.0
            }
        }
        Gains::PiLambdaDMu(g) => {
            for (name, value) in [("lambda", g.lambda), ("mu", g.mu)] {
                if value <= 0.0 {
                    return Err(StabilityError::Gain { name, value });
                }
            }
            t.extend([(g.kp, 0.0), (g.kfi, -g.lambda), (g.kfd, g.mu)]);
            if g.kfi != 0.0 {
                g.lambda
            } else {
                0.0
            }
        }
    };
    let mut out: Vec<(f64, f64)> = Vec::new();
    t.sort_by(|a, b| a.1.total_cmp(&b.1));
    for (a, e) in t {
        if a == 0.0 {
            continue;
        }
        let e = e + alpha;
        match out.last_mut() {
            Some(last) if (last.1 - e).abs() <= 1e-12 => last.0 += a,
            _ => out.push((a, e)),
        }
    }
    out.retain(|&(a, _)| a != 0.0);
    Ok(out)
}

/// The number of zeros of the characteristic function in the right half-plane, for any orders,
/// by the argument principle: Δ's phase along the boundary of `{Re s ≥ 0, ε ≤ |s| ≤ R}`. This is
/// the Nyquist criterion for `C(s)P(s)` with the integrators' indentation at s = 0: `1 + C P`
/// and Δ differ by `s^{α+1}(J s + B)`, which has no zero inside that contour.
///
/// Every step of the count is certified, none is a guess: ε is small enough that Δ stays within
/// half of |Δ(0)| of Δ(0) on `|s| ≤ ε` (no zero there, and the small arc turns by the principal
/// angle); R large enough that the top term is more than twice all the others on `|s| ≥ R`
/// (no zero beyond, and the large arc turns by `p_top·π` plus a principal angle); on the
/// imaginary axis `s = j e^u`, between two samples `|Δ(u) − Δ(u_a)| ≤ Σ |a_k| e^{p_k u_a}
/// (e^{p_k |u − u_a|} − 1)`, and a step whose two half-discs (one around each end) miss the origin
/// turns by the principal angle between its ends; others are halved. The conjugate symmetry
/// `Δ(s̄) = conj Δ(s)` gives the lower half of the axis from the upper. A zero at s = 0 (Δ(0) = 0,
/// no position feedback) is divided out and reported; one on the axis elsewhere (|Δ| within
/// rounding of 0) makes the count undefined (`None`, marginal).
pub fn argument_principle(g: &Gains, p: &Plant) -> Result<ArgumentCount, StabilityError> {
    let mut terms = characteristic_terms(g, p)?;
    let zero_at_origin = terms.first().is_some_and(|&(_, e)| e > 0.0);
    if let Some(&(_, e0)) = terms.first() {
        for t in &mut terms {
            t.1 -= e0;
        }
    }
    if terms.len() <= 1 {
        return Ok(ArgumentCount {
            right_half_plane_zeros: Some(0),
            zero_at_origin,
        });
    }
    Ok(ArgumentCount {
        right_half_plane_zeros: count_right_half_plane(&terms),
        zero_at_origin,
    })
}

/// `Σ a_k s^{p_k}` at `s = j e^u`, divided by a positive factor (the largest term's modulus) so
/// that nothing overflows; the bound `Σ |a_k| e^{p_k u}(e^{p_k |h|} − 1)` on how far it moves
/// within |h| of u (either way: below u the exact bound `1 − e^{−p_k |h|}` is smaller), divided
/// by the same factor; and `Σ |a_k| e^{p_k u}`, the size rounding is measured against.
fn on_axis(terms: &[(f64, f64)], u: f64, h: f64) -> (Complex64, f64, f64) {
    let top = terms
        .iter()
        .map(|&(a, e)| a.abs().ln() + e * u)
        .fold(f64::NEG_INFINITY, f64::max);
    let mut v = Complex64::new(0.0, 0.0);
    let mut reach = 0.0;
    let mut size = 0.0;
    for &(a, e) in terms {
        let m = (a.abs().ln() + e * u - top).exp();
        v += a.signum() * Complex64::from_polar(m, e * PI / 2.0);
        reach += m * (e * h.abs()).exp_m1();
        size += m;
    }
    (v, reach, size)
}

fn count_right_half_plane(terms: &[(f64, f64)]) -> Option<usize> {
    let k = terms.len() as f64;
    let (a0, top) = (terms[0], terms[terms.len() - 1]);
    // ε: each other term below |a_0|/(2k) on |s| ≤ ε; R: each other term below |a_top| R^p/(2k).
    let ln_eps = terms[1..]
        .iter()
        .map(|&(a, e)| (a0.0.abs().ln() - (2.0 * k * a.abs()).ln()) / e)
        .fold(f64::INFINITY, f64::min)
        .min(0.0);
    let ln_r = terms[..terms.len() - 1]
        .iter()
        .map(|&(a, e)| ((2.0 * k * a.abs()).ln() - top.0.abs().ln()) / (top.1 - e))
        .fold(f64::NEG_INFINITY, f64::max)
        .max(ln_eps + 1.0);
    // Small arc, from jε through ε to −jε: Δ stays near Δ(0) = a_0 (principal angle).
    let (at_eps, _, _) = on_axis(terms, ln_eps, 0.0);
    let small = (at_eps.conj() / at_eps).arg();
    // Large arc, from −jR through R to jR: Δ = a_top s^p (1 + δ), |δ| < ½.
    let (at_r, _, _) = on_axis(terms, ln_r, 0.0);
    let rel = at_r / (top.0.signum() * Complex64::from_polar(1.0, top.1 * PI / 2.0));
    let large = top.1 * PI + 2.0 * rel.arg();
    // The axis from jε up to jR (it is traversed downwards, and its mirror image too).
    let steps = ((ln_r - ln_eps) * 40.0).ceil().max(200.0) as usize;
    let du = (ln_r - ln_eps) / steps as f64;
    let mut up = 0.0;
    for i in 0..steps {
        let ua = ln_eps + du * i as f64;
        up += axis_turn(terms, ua, ua + du, 60)?;
    }
    let total = large - 2.0 * up + small;
    let w = total / (2.0 * PI);
    let n = w.round();
    ((w - n).abs() < 1e-6 && n >= 0.0).then_some(n as usize)
}

/// The phase change of Δ(j e^u) from `ua` to `ub`, certified (halved until it is); `None` where
/// Δ is within rounding of 0.
fn axis_turn(terms: &[(f64, f64)], ua: f64, ub: f64, depth: u32) -> Option<f64> {
    let h = 0.5 * (ub - ua);
    let (fa, ra, sa) = on_axis(terms, ua, h);
    let (fb, rb, sb) = on_axis(terms, ub, -h);
    let (na, nb) = (fa.norm(), fb.norm());
    if na <= 1e-12 * sa || nb <= 1e-12 * sb {
        return None;
    }
    if ra + 1e-13 * sa < na && rb + 1e-13 * sb < nb {
        return Some((fb / fa).arg());
    }
    if depth == 0 {
        return None;
    }
    let um = ua + h;
    Some(axis_turn(terms, ua, um, depth - 1)? + axis_turn(terms, um, ub, depth - 1)?)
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

/// The Newton ratio `p(z)/p'(z)` and `ln |p(z)|`, coefficients ascending. Outside the unit circle
/// both come from the reversed polynomial in `u = 1/z` (`p(z) = z^n R(u)`,
/// `p/p' = z R / (n R − u R')`), so a root of modulus 10⁷⁵ overflows nothing.
fn newton(c: &[Complex64], z: Complex64) -> (Complex64, f64) {
    let zero = Complex64::new(0.0, 0.0);
    if z.norm() <= 1.0 {
        let (mut p, mut d) = (zero, zero);
        for &a in c.iter().rev() {
            d = d * z + p;
            p = p * z + a;
        }
        (if p == zero { zero } else { p / d }, p.norm().ln())
    } else {
        let u = 1.0 / z;
        let n = (c.len() - 1) as f64;
        let (mut r, mut dr) = (zero, zero);
        for &a in c {
            dr = dr * u + r;
            r = r * u + a;
        }
        let ratio = if r == zero {
            zero
        } else {
            z * r / (n * r - u * dr)
        };
        (ratio, r.norm().ln() + n * z.norm().ln())
    }
}

/// One starting modulus per root: along each edge of the upper convex hull of the points
/// `(i, ln |c_i|)` from i to j lie j − i roots of modulus about `(|c_i|/|c_j|)^{1/(j−i)}`.
fn start_radii(c: &[Complex64]) -> Vec<f64> {
    let pts: Vec<(f64, f64)> = c
        .iter()
        .enumerate()
        .filter(|(_, a)| a.norm() > 0.0)
        .map(|(i, a)| (i as f64, a.norm().ln()))
        .collect();
    let mut hull: Vec<(f64, f64)> = Vec::new();
    for &p in &pts {
        while hull.len() >= 2 {
            let (a, b) = (hull[hull.len() - 2], hull[hull.len() - 1]);
            // Drop b if it lies on or below the segment from a to p.
            if (b.1 - a.1) * (p.0 - a.0) <= (p.1 - a.1) * (b.0 - a.0) {
                hull.pop();
            } else {
                break;
            }
        }
        hull.push(p);
    }
    let mut radii = Vec::with_capacity(c.len() - 1);
    for w in hull.windows(2) {
        let (a, b) = (w[0], w[1]);
        let r = ((a.1 - b.1) / (b.0 - a.0)).exp();
        radii.extend(std::iter::repeat_n(r, (b.0 - a.0) as usize));
    }
    radii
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
    let deg = hi - lo;
    if deg == 0 {
        return Ok(roots);
    }
    // z = r·y with r the roots' geometric-mean modulus: the polynomial in y has equal extreme
    // coefficients, the others scaled in logarithms so that nothing overflows.
    let ln_r = (c[lo].abs().ln() - c[hi].abs().ln()) / deg as f64;
    let ln_top = c[hi].abs().ln() + deg as f64 * ln_r;
    let poly: Vec<Complex64> = c[lo..=hi]
        .iter()
        .enumerate()
        .map(|(i, &a)| {
            let v = if a == 0.0 {
                0.0
            } else {
                a.signum() * (a.abs().ln() + i as f64 * ln_r - ln_top).exp()
            };
            Complex64::new(v, 0.0)
        })
        .collect();
    // Start on circles whose radii the Newton polygon gives (roots of moduli 10⁻¹⁵⁰ and 10⁷⁵ in
    // one polynomial start where they are), rotated off the real axis.
    let mut z: Vec<Complex64> = start_radii(&poly)
        .into_iter()
        .enumerate()
        .map(|(k, r)| Complex64::from_polar(r, 2.0 * PI * k as f64 / deg as f64 + 0.4))
        .collect();
    let mut converged = false;
    let mut worst: f64 = f64::INFINITY;
    for _ in 0..2000 {
        worst = 0.0;
        for i in 0..deg {
            let (ratio, _) = newton(&poly, z[i]);
            if ratio == Complex64::new(0.0, 0.0) {
                continue;
            }
            let sum: Complex64 = (0..deg)
                .filter(|&k| k != i)
                .map(|k| 1.0 / (z[i] - z[k]))
                .sum();
            let w = ratio / (1.0 - ratio * sum);
            if !w.is_finite() {
                // Never taken as convergence: an iterate the arithmetic cannot follow.
                worst = f64::INFINITY;
                continue;
            }
            z[i] -= w;
            worst = worst.max(w.norm() / z[i].norm().max(f64::MIN_POSITIVE));
        }
        if worst < 1e-15 {
            converged = true;
            break;
        }
    }
    // Close roots (a near-double pair) leave the corrections at a noise floor above 1e-15: accept
    // that floor, never a diverging or non-finite iterate.
    converged |= worst < 1e-9;
    if !converged || z.iter().any(|v| !v.is_finite()) {
        return Err(StabilityError::NoConvergence(deg));
    }
    // Newton polishing, kept only where it lowers |p|.
    for v in &mut z {
        for _ in 0..3 {
            let (ratio, ln_p) = newton(&poly, *v);
            let next = *v - ratio;
            if next.is_finite() && newton(&poly, next).1 < ln_p {
                *v = next;
            } else {
                break;
            }
        }
    }
    let scale = ln_r.exp();
    roots.extend(z.into_iter().map(|y| y * scale));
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
