//! The paper's performance figures of a move (Section 8.3): maximum and mean absolute tracking
//! error, maximum absolute torque and the control effort `E_c = ∫ M² dt`, taken as the sum
//! `Σ M_k² · Ts` over the samples of a move.
//!
//! An accumulator is fed one sample at a time, so the same code serves the offline simulation and
//! the daemon's move records; it allocates nothing.

use serde::{Deserialize, Serialize};

/// The four figures of Table 2, in rad, rad, N·m and N²·m²·s.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct Metrics {
    /// max |e_k|, rad.
    pub e_max: f64,
    /// mean |e_k|, rad.
    pub e_mean: f64,
    /// max |M_k|, N·m.
    pub m_max: f64,
    /// Σ M_k² Ts, N²·m²·s.
    pub e_c: f64,
}

/// Running accumulation of [`Metrics`] over equally spaced samples.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MetricsAccumulator {
    period: f64,
    samples: u64,
    e_max: f64,
    e_abs_sum: f64,
    m_max: f64,
    m_sq_sum: f64,
}

impl MetricsAccumulator {
    /// An empty accumulator for samples `period` seconds apart.
    pub fn new(period: f64) -> Self {
        Self {
            period,
            samples: 0,
            e_max: 0.0,
            e_abs_sum: 0.0,
            m_max: 0.0,
            m_sq_sum: 0.0,
        }
    }

    /// Add the error (rad) and torque (N·m) of one sample.
    #[inline]
    pub fn add(&mut self, error: f64, torque: f64) {
        self.samples += 1;
        self.e_max = self.e_max.max(error.abs());
        self.e_abs_sum += error.abs();
        self.m_max = self.m_max.max(torque.abs());
        self.m_sq_sum += torque * torque;
    }

    /// How many samples were added.
    pub fn samples(&self) -> u64 {
        self.samples
    }

    /// The figures so far (all zero before the first sample).
    pub fn metrics(&self) -> Metrics {
        let n = self.samples.max(1) as f64;
        Metrics {
            e_max: self.e_max,
            e_mean: self.e_abs_sum / n,
            m_max: self.m_max,
            e_c: self.m_sq_sum * self.period,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn figures_of_a_known_sequence() {
        let mut acc = MetricsAccumulator::new(0.5);
        for (e, m) in [(1.0, -2.0), (-3.0, 1.0), (0.0, 0.0), (2.0, 1.0)] {
            acc.add(e, m);
        }
        let got = acc.metrics();
        assert_eq!(got.e_max, 3.0);
        assert_eq!(got.e_mean, 1.5);
        assert_eq!(got.m_max, 2.0);
        assert_eq!(got.e_c, (4.0 + 1.0 + 0.0 + 1.0) * 0.5);
        assert_eq!(acc.samples(), 4);
    }

    #[test]
    fn effort_of_a_constant_torque_is_m_squared_times_duration() {
        let mut acc = MetricsAccumulator::new(0.006);
        for _ in 0..1000 {
            acc.add(0.0, 0.3);
        }
        assert!((acc.metrics().e_c - 0.09 * 6.0).abs() < 1e-12);
    }
}
