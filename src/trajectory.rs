//! Speed laws for the position reference: the trapezoid of the paper (constant acceleration,
//! constant speed, constant deceleration), a triangle when the distance is too short to reach the
//! speed limit.
//!
//! A profile is planned once (outside the real-time loop) and then sampled at any time with no
//! allocation, so the RT cycle can evaluate `θ_ref(t)` every period.

use thiserror::Error;

/// Why a move cannot be planned.
#[derive(Debug, Error, PartialEq)]
pub enum TrajectoryError {
    /// A limit that must be positive and finite is not.
    #[error("trajectory {name} must be positive and finite, got {value}")]
    NonPositive {
        /// Which limit.
        name: &'static str,
        /// The offending value.
        value: f64,
    },
    /// Start or target is not a finite number.
    #[error("trajectory endpoints must be finite, got start {start} and target {target}")]
    NotFinite {
        /// Start position, rad.
        start: f64,
        /// Target position, rad.
        target: f64,
    },
}

/// A planned point-to-point move with a trapezoidal (or triangular) speed law.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Trapezoid {
    start: f64,
    /// +1 or −1: the direction of travel.
    sign: f64,
    distance: f64,
    accel: f64,
    /// The speed actually reached (≤ the limit; lower for a triangle).
    peak_speed: f64,
    /// Duration of the acceleration (and of the deceleration) phase, s.
    t_accel: f64,
    /// Duration of the constant-speed phase, s (0 for a triangle).
    t_cruise: f64,
}

/// Reference position, speed and acceleration at one instant.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Setpoint {
    /// rad
    pub position: f64,
    /// rad/s
    pub speed: f64,
    /// rad/s²
    pub accel: f64,
}

impl Trapezoid {
    /// Plan a move from `start` to `target` (rad) within `accel` (rad/s²) and `speed` (rad/s).
    pub fn new(start: f64, target: f64, accel: f64, speed: f64) -> Result<Self, TrajectoryError> {
        for (name, value) in [("accel", accel), ("speed", speed)] {
            if !(value.is_finite() && value > 0.0) {
                return Err(TrajectoryError::NonPositive { name, value });
            }
        }
        if !(start.is_finite() && target.is_finite()) {
            return Err(TrajectoryError::NotFinite { start, target });
        }
        let distance = (target - start).abs();
        let sign = if target >= start { 1.0 } else { -1.0 };
        // Distance covered by accelerating to `speed` and braking back: speed²/accel.
        let (peak_speed, t_accel, t_cruise) = if distance >= speed * speed / accel {
            (speed, speed / accel, distance / speed - speed / accel)
        } else {
            let peak = (distance * accel).sqrt();
            (peak, peak / accel, 0.0)
        };
        Ok(Self {
            start,
            sign,
            distance,
            accel,
            peak_speed,
            t_accel,
            t_cruise,
        })
    }

    /// Total duration of the move, s.
    pub fn duration(&self) -> f64 {
        2.0 * self.t_accel + self.t_cruise
    }

    /// Where the move ends, rad.
    pub fn target(&self) -> f64 {
        self.start + self.sign * self.distance
    }

    /// The speed reached at the end of acceleration, rad/s.
    pub fn peak_speed(&self) -> f64 {
        self.peak_speed
    }

    /// The reference at time `t` seconds after the start; before 0 the start, after the end the target.
    pub fn sample(&self, t: f64) -> Setpoint {
        let (a, v) = (self.accel, self.peak_speed);
        let (p, s, acc) = if t <= 0.0 {
            (0.0, 0.0, 0.0)
        } else if t < self.t_accel {
            (0.5 * a * t * t, a * t, a)
        } else if t < self.t_accel + self.t_cruise {
            let tc = t - self.t_accel;
            (0.5 * a * self.t_accel * self.t_accel + v * tc, v, 0.0)
        } else if t < self.duration() {
            let td = self.duration() - t;
            (self.distance - 0.5 * a * td * td, a * td, -a)
        } else {
            (self.distance, 0.0, 0.0)
        };
        Setpoint {
            position: self.start + self.sign * p,
            speed: self.sign * s,
            accel: self.sign * acc,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn paper_move_has_the_papers_phases() {
        // Section 8.2: 0.2 s at 500 rad/s², 0.6 s at 100 rad/s, 0.2 s braking; 0 → 80 rad in 1 s.
        let m = Trapezoid::new(0.0, 80.0, 500.0, 100.0).unwrap();
        assert!((m.duration() - 1.0).abs() < 1e-12);
        assert!((m.sample(0.2).position - 10.0).abs() < 1e-12);
        assert!((m.sample(0.5).speed - 100.0).abs() < 1e-12);
        assert!((m.sample(0.8).position - 70.0).abs() < 1e-12);
        assert!((m.sample(0.9).position - 77.5).abs() < 1e-12);
        assert_eq!(m.sample(5.0).position, 80.0);
        assert_eq!(m.sample(-1.0).position, 0.0);
    }

    #[test]
    fn short_move_is_a_triangle_and_backwards_moves_mirror() {
        let m = Trapezoid::new(3.0, -1.0, 4.0, 100.0).unwrap();
        // 4 rad at 4 rad/s²: peak √16 = 4 rad/s after 1 s, 2 s in all.
        assert!((m.peak_speed() - 4.0).abs() < 1e-12);
        assert!((m.duration() - 2.0).abs() < 1e-12);
        assert!((m.sample(1.0).position - 1.0).abs() < 1e-12);
        assert!((m.sample(1.0).speed + 4.0).abs() < 1e-12);
        assert_eq!(m.target(), -1.0);
    }

    #[test]
    fn continuity_at_phase_boundaries() {
        let m = Trapezoid::new(0.0, 80.0, 500.0, 100.0).unwrap();
        for t in [0.2, 0.8, 1.0] {
            let (a, b) = (m.sample(t - 1e-9), m.sample(t + 1e-9));
            assert!((a.position - b.position).abs() < 1e-6);
            assert!((a.speed - b.speed).abs() < 1e-5);
        }
    }

    #[test]
    fn refuses_bad_limits() {
        assert!(Trapezoid::new(0.0, 1.0, 0.0, 1.0).is_err());
        assert!(Trapezoid::new(0.0, 1.0, 1.0, f64::NAN).is_err());
        assert!(Trapezoid::new(0.0, f64::INFINITY, 1.0, 1.0).is_err());
    }
}
