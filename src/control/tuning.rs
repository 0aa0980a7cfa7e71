//! The paper's Bode-plot tuning of PII^½DD^½ from a PID (Section 6): the PID corner frequencies
//! (eq. 23), the ρ rule for the four half-order corners (eq. 24), the gains by eqs. (17)–(20)
//! (criterion C_H), and criterion C_L, which scales those gains by the ratio of the exact
//! magnitude minima `min|C_PID(jω)| / min|C_H(jω)|`.
//!
//! Pure computation, run outside the real-time loop; refuses, with the bound, what the rule cannot
//! give: complex PID zeros, non-positive gains, ρ ∉ (1, ρ_max).

use num_complex::Complex64;
use thiserror::Error;

use super::gains::{Criterion, PidGains, PiiddGains, TuneSpec};

/// Why the ρ rule cannot be applied.
#[derive(Debug, Error, PartialEq)]
pub enum TuningError {
    /// A PID gain is zero, negative or not finite.
    #[error("PID gain {name} must be positive and finite for the ρ rule, got {value}")]
    NonPositiveGain {
        /// kp, ki or kd
        name: &'static str,
        /// the value given
        value: f64,
    },
    /// K_p² < 4 K_d K_i: the PID's zeros are complex, it has no real corner frequencies.
    #[error("the PID zeros are complex (kp² = {kp2:.4e} < 4·kd·ki = {four_kd_ki:.4e}): no real corner frequencies to spread")]
    ComplexZeros {
        /// K_p²
        kp2: f64,
        /// 4 K_d K_i
        four_kd_ki: f64,
    },
    /// ρ outside (1, ρ_max).
    #[error("rho = {rho} is outside (1, rho_max) with rho_max = (ω_c2/ω_c1)^½ = {rho_max:.4} for this PID")]
    RhoOutOfRange {
        /// the ρ given
        rho: f64,
        /// the bound
        rho_max: f64,
    },
}

/// The PID's two corner frequencies ω_c1 < ω_c2 (rad/s), the opposites of its zeros, eq. (23).
pub fn pid_corners(pid: &PidGains) -> Result<(f64, f64), TuningError> {
    for (name, value) in [("kp", pid.kp), ("ki", pid.ki), ("kd", pid.kd)] {
        if !(value.is_finite() && value > 0.0) {
            return Err(TuningError::NonPositiveGain { name, value });
        }
    }
    let disc = pid.kp * pid.kp - 4.0 * pid.kd * pid.ki;
    if disc < 0.0 {
        return Err(TuningError::ComplexZeros {
            kp2: pid.kp * pid.kp,
            four_kd_ki: 4.0 * pid.kd * pid.ki,
        });
    }
    // ω_c1 = (kp − √disc)/(2kd) cancels for small ki; use the product of the roots ki/kd instead.
    let wc2 = (pid.kp + disc.sqrt()) / (2.0 * pid.kd);
    let wc1 = pid.ki / (pid.kd * wc2);
    Ok((wc1, wc2))
}

/// ρ_max = (ω_c2/ω_c1)^½ for this PID.
pub fn rho_max(pid: &PidGains) -> Result<f64, TuningError> {
    let (wc1, wc2) = pid_corners(pid)?;
    Ok((wc2 / wc1).sqrt())
}

/// The four PII^½DD^½ corners of eq. (24): ω_c1/ρ, ρ·ω_c1, ω_c2/ρ, ρ·ω_c2.
pub fn piidd_corners(pid: &PidGains, rho: f64) -> Result<[f64; 4], TuningError> {
    let (wc1, wc2) = pid_corners(pid)?;
    let rho_max = (wc2 / wc1).sqrt();
    if !(rho > 1.0 && rho < rho_max) {
        return Err(TuningError::RhoOutOfRange { rho, rho_max });
    }
    Ok([wc1 / rho, rho * wc1, wc2 / rho, rho * wc2])
}

/// The four corners of eq. (24) for any ρ > 0, inside the rule's range or not. Figures use it to
/// draw what the paper draws beside the rule — ρ = 1 (corners paired two by two on the PID's) and
/// ρ ≥ ρ_max (ω'_c2 ≥ ω'_c3) — while tuning goes through [`piidd_corners`], which refuses them.
/// Only a ρ that is not positive and finite is refused here.
pub fn spread_corners(pid: &PidGains, rho: f64) -> Result<[f64; 4], TuningError> {
    let (wc1, wc2) = pid_corners(pid)?;
    if !(rho.is_finite() && rho > 0.0) {
        return Err(TuningError::RhoOutOfRange {
            rho,
            rho_max: (wc2 / wc1).sqrt(),
        });
    }
    Ok([wc1 / rho, rho * wc1, wc2 / rho, rho * wc2])
}

/// The PID's magnitude minimum in closed form: (ω_min, min_PID) = ((K_i/K_d)^½, K_p). At
/// ω_min = (ω_c1·ω_c2)^½ the terms K_d·ω and K_i/ω cancel, so |C_PID(jω)|² = K_p² + (K_d·ω − K_i/ω)²
/// is smallest there and equals K_p; the magnitude is symmetric about ω_min on a log axis.
pub fn pid_minimum(pid: &PidGains) -> Result<(f64, f64), TuningError> {
    pid_corners(pid)?;
    Ok(((pid.ki / pid.kd).sqrt(), pid.kp))
}

/// The magnitude minimum of K_i/s · Π_k (1 + (s/ω_k)^½) in closed form, for four corners
/// symmetric about ω_m (the outer pair's and the inner pair's products both ω_m², as eq. (24)
/// gives for every ρ): `None` if they are not. Each pair is (1 + u·√R)(1 + u/√R) with
/// u = (s/ω_m)^½ and R = ω_m/ω_lower, so C(s) = (K_i/ω_m) · Π_pairs (u + 1/u + √R + 1/√R). On s = jω
/// with y = (ω/ω_m)^½, u + 1/u = ((y + 1/y) + j(y − 1/y))/√2, and every factor's modulus is smallest
/// at y = 1: the minimum is at ω_m and equals (K_i/ω_m) · Π_pairs (√2 + √R + 1/√R) — min_PIIDD of
/// the paper's Section 6 for C_H. Returns (ω_m, minimum).
pub fn symmetric_minimum(ki: f64, corners: [f64; 4]) -> Option<(f64, f64)> {
    let mut c = corners;
    if c.iter().any(|w| !(w.is_finite() && *w > 0.0)) {
        return None;
    }
    c.sort_by(f64::total_cmp);
    let (outer, inner) = ((c[0] * c[3]).ln(), (c[1] * c[2]).ln());
    if (outer - inner).abs() > 1e-9 * outer.abs().max(1.0) {
        return None;
    }
    let wm = (c[0] * c[3]).sqrt();
    let factor = |lower: f64| {
        let r = (wm / lower).sqrt();
        2f64.sqrt() + r + 1.0 / r
    };
    Some((wm, ki / wm * factor(c[0]) * factor(c[1])))
}

/// Gains of PII^½DD^½ with integral gain `ki` and the four corners given, eqs. (17)–(20), with
/// half-zeros z_i = −ω_i^½.
pub fn gains_from_corners(ki: f64, corners: [f64; 4]) -> PiiddGains {
    // With a_i = −1/z_i = ω_i^{−½} > 0 the numerator is Π (1 + a_i σ) = 1 + e1 σ + e2 σ² + e3 σ³ + e4 σ⁴.
    let a = corners.map(|w| 1.0 / w.sqrt());
    let e1: f64 = a.iter().sum();
    let mut e2 = 0.0;
    let mut e3 = 0.0;
    for i in 0..4 {
        for j in i + 1..4 {
            e2 += a[i] * a[j];
            for k in j + 1..4 {
                e3 += a[i] * a[j] * a[k];
            }
        }
    }
    let e4 = a.iter().product::<f64>();
    PiiddGains {
        kp: ki * e2,
        ki,
        khi: ki * e1,
        kd: ki * e4,
        khd: ki * e3,
    }
}

/// |C_PID(jω)|.
pub fn pid_magnitude(g: &PidGains, w: f64) -> f64 {
    let s = Complex64::new(0.0, w);
    (g.kp + g.ki / s + g.kd * s).norm()
}

/// |C_PII½DD½(jω)|, with s^½ on the principal branch.
pub fn piidd_magnitude(g: &PiiddGains, w: f64) -> f64 {
    let s = Complex64::new(0.0, w);
    let r = s.sqrt();
    (g.kp + g.ki / s + g.khi / r + g.kd * s + g.khd * r).norm()
}

/// The minimum of `f` over ω > 0 on a log axis: a dense scan over `[lo, hi]` brackets it, a golden
/// section search in log ω refines it. Returns (ω_min, f(ω_min)).
pub fn log_minimum(f: impl Fn(f64) -> f64, lo: f64, hi: f64) -> (f64, f64) {
    let n = 2000;
    let (llo, lhi) = (lo.ln(), hi.ln());
    let at = |i: usize| llo + (lhi - llo) * i as f64 / n as f64;
    let best = (0..=n)
        .min_by(|&i, &j| f(at(i).exp()).total_cmp(&f(at(j).exp())))
        .unwrap_or(0);
    let (mut a, mut b) = (at(best.saturating_sub(1)), at((best + 1).min(n)));
    let g = (5f64.sqrt() - 1.0) / 2.0;
    for _ in 0..200 {
        let c = b - g * (b - a);
        let d = a + g * (b - a);
        if f(c.exp()) < f(d.exp()) {
            b = d;
        } else {
            a = c;
        }
        if b - a < 1e-14 {
            break;
        }
    }
    let w = ((a + b) / 2.0).exp();
    (w, f(w))
}

/// Everything the ρ rule produces, for the `tune` command.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Tuned {
    /// The PII^½DD^½ gains.
    pub gains: PiiddGains,
    /// ω'_c1 … ω'_c4, rad/s.
    pub corners: [f64; 4],
    /// ρ_max for the PID.
    pub rho_max: f64,
    /// The C_L scale factor min|C_PID| / min|C_H| (applied only for C_L).
    pub low_scale: f64,
}

/// Apply the ρ rule with full detail.
pub fn tune_detailed(spec: &TuneSpec) -> Result<Tuned, TuningError> {
    let corners = piidd_corners(&spec.pid, spec.rho)?;
    let (wc1, wc2) = pid_corners(&spec.pid)?;
    let high = gains_from_corners(spec.pid.ki, corners);
    // Both magnitudes have their minimum between the outermost corners.
    let (lo, hi) = (corners[0] / 10.0, corners[3] * 10.0);
    let (_, min_pid) = log_minimum(|w| pid_magnitude(&spec.pid, w), lo, hi);
    let (_, min_high) = log_minimum(|w| piidd_magnitude(&high, w), lo, hi);
    let low_scale = min_pid / min_high;
    let gains = match spec.criterion {
        Criterion::High => high,
        Criterion::Low => high.scaled(low_scale),
    };
    Ok(Tuned {
        gains,
        corners,
        rho_max: (wc2 / wc1).sqrt(),
        low_scale,
    })
}

/// Apply the ρ rule: the PII^½DD^½ gains for this PID, ρ and criterion.
pub fn tune(spec: &TuneSpec) -> Result<PiiddGains, TuningError> {
    tune_detailed(spec).map(|t| t.gains)
}
