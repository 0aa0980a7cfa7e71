//! The gain sets of the three control laws, in SI units, and their validation.
//!
//! These are plain values: the configuration produces them, the tuning rule derives them, the
//! laws, frequency responses and stability test consume them.

use serde::{Deserialize, Serialize};

/// Classical PID, eq. (8): `M = (K_p + K_i D⁻¹ + K_d D¹) e`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct PidGains {
    /// K_p, N·m/rad.
    pub kp: f64,
    /// K_i, N·m/(rad·s).
    pub ki: f64,
    /// K_d, N·m·s/rad.
    pub kd: f64,
}

/// Podlubny's PI^λD^μ, eq. (9): `M = (K_p + K_fi D^−λ + K_fd D^μ) e`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct PiLambdaDMuGains {
    /// K_p, N·m/rad.
    pub kp: f64,
    /// K_fi, N·m/(rad·s^λ).
    pub kfi: f64,
    /// K_fd, N·m·s^μ/rad.
    pub kfd: f64,
    /// λ, the integral order (0 < λ ≤ 2 in practice).
    pub lambda: f64,
    /// μ, the derivative order.
    pub mu: f64,
}

/// The paper's PII^½DD^½, eq. (10): `M = (K_p + K_i D⁻¹ + K_hi D^−½ + K_d D¹ + K_hd D^½) e`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct PiiddGains {
    /// K_p, N·m/rad.
    pub kp: f64,
    /// K_i, N·m/(rad·s).
    pub ki: f64,
    /// K_hi, N·m/(rad·s^½).
    pub khi: f64,
    /// K_d, N·m·s/rad.
    pub kd: f64,
    /// K_hd, N·m·s^½/rad.
    pub khd: f64,
}

/// What a running loop may be retuned with, all at one cycle: its gains and its torque filter
/// (`[controller]`'s gains and `[controller.filter]`; [`super::Law::retune`]).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct LiveTuning {
    /// The law's gains.
    pub gains: Gains,
    /// The torque filter after the law.
    pub filter: super::FilterSpec,
}

/// One of the three laws with its gains.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(tag = "law", rename_all = "lowercase")]
pub enum Gains {
    /// `law = "pid"`
    Pid(PidGains),
    /// `law = "pilambdadmu"`
    PiLambdaDMu(PiLambdaDMuGains),
    /// `law = "piidd"`
    Piidd(PiiddGains),
}

impl Gains {
    /// The law's name as written in the configuration.
    pub fn law_name(&self) -> &'static str {
        match self {
            Gains::Pid(_) => "pid",
            Gains::PiLambdaDMu(_) => "pilambdadmu",
            Gains::Piidd(_) => "piidd",
        }
    }

    /// Every gain with its name, in the order the configuration lists them.
    pub fn named(&self) -> impl Iterator<Item = (&'static str, f64)> + Clone {
        // A fixed array, not a Vec: the law validates gains with this inside the RT cycle.
        let (list, n) = match *self {
            Gains::Pid(g) => (
                [
                    ("kp", g.kp),
                    ("ki", g.ki),
                    ("kd", g.kd),
                    ("", 0.0),
                    ("", 0.0),
                ],
                3,
            ),
            Gains::PiLambdaDMu(g) => (
                [
                    ("kp", g.kp),
                    ("kfi", g.kfi),
                    ("kfd", g.kfd),
                    ("lambda", g.lambda),
                    ("mu", g.mu),
                ],
                5,
            ),
            Gains::Piidd(g) => (
                [
                    ("kp", g.kp),
                    ("ki", g.ki),
                    ("khi", g.khi),
                    ("kd", g.kd),
                    ("khd", g.khd),
                ],
                5,
            ),
        };
        list.into_iter().take(n)
    }
}

impl PiiddGains {
    /// The five gains multiplied by `factor` (criterion C_L scales them all alike).
    pub fn scaled(&self, factor: f64) -> Self {
        Self {
            kp: self.kp * factor,
            ki: self.ki * factor,
            khi: self.khi * factor,
            kd: self.kd * factor,
            khd: self.khd * factor,
        }
    }
}

/// Which of the paper's two ρ-rule criteria (Section 6) derives the PII^½DD^½ gains.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum Criterion {
    /// C_H: same integral gain as the PID, corners by eq. (24).
    #[serde(rename = "H")]
    High,
    /// C_L: the C_H gains scaled so the exact magnitude minimum equals the PID's.
    #[serde(rename = "L")]
    Low,
}

/// A request to derive PII^½DD^½ gains from a PID by the ρ rule.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct TuneSpec {
    /// The PID the rule starts from.
    pub pid: PidGains,
    /// ρ, the spread of the half-order corners around the PID's, 1 < ρ < ρ_max.
    pub rho: f64,
    /// C_H or C_L.
    pub criterion: Criterion,
}
