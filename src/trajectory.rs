//! Position references: the trapezoid of the paper (constant acceleration, constant speed,
//! constant deceleration), a triangle when the distance is too short to reach the speed limit;
//! and the multisine of an identification move ([`Multisine`]: a sum of sines around a centre,
//! faded in and out, which starts and ends at rest where it began); and a dwell, the reference
//! held still for a given time (the move of a torque excitation, `fracaxis ctl bode --excite
//! torque`, whose multisine is added to the torque instead). [`Profile`] is any of them.
//!
//! A profile is planned once (outside the real-time loop) and then sampled at any time with no
//! allocation — it is `Copy`, its components in fixed arrays — so the RT cycle can evaluate
//! `θ_ref(t)` every period.

use thiserror::Error;

use crate::plant::Plant;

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
    /// A multisine that cannot be built.
    #[error("multisine: {components} components (1…{MULTISINE_MAX}) over {w_lo}…{w_hi} rad/s with fades of {fade} s in {duration} s cannot be planned")]
    Multisine {
        /// Components asked for.
        components: usize,
        /// Lowest frequency, rad/s.
        w_lo: f64,
        /// Highest frequency, rad/s.
        w_hi: f64,
        /// Fade time, s.
        fade: f64,
        /// Duration, s.
        duration: f64,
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

/// Most sine components of a [`Multisine`].
pub const MULTISINE_MAX: usize = 16;

/// An identification reference: `θ_ref(t) = c + w(t)·Σ a_i sin(ω_i t + φ_i)` over
/// `0 ≤ t ≤ T`, where the window `w` rises as a quintic smoothstep over the first `fade` seconds
/// and falls the same way over the last (so θ_ref, θ_ref' and θ_ref'' are continuous, also at 0
/// and T: the move starts and ends at rest at `c` without a torque step). The ω_i are log-spaced over the band, the a_i give every component the
/// same speed amplitude (a_i ∝ 1/ω_i: low frequencies move the axis far, high ones accelerate
/// it), the φ_i are Schroeder's (φ_i = −π i (i+1)/n, a low crest factor), and the sum is scaled
/// so that its largest excursion from `c` is the requested amplitude (found on a grid of 64
/// points per shortest period: within 0.2 % of the true peak).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Multisine {
    center: f64,
    n: usize,
    amp: [f64; MULTISINE_MAX],
    freq: [f64; MULTISINE_MAX],
    phase: [f64; MULTISINE_MAX],
    duration: f64,
    fade: f64,
}

/// The largest figures of a planned reference over its whole duration.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Peaks {
    /// max |θ_ref − c|, rad.
    pub excursion: f64,
    /// max |θ_ref'|, rad/s.
    pub speed: f64,
    /// max |θ_ref''|, rad/s².
    pub accel: f64,
    /// max |J θ_ref'' + B θ_ref'|: the torque the plant model needs to follow it, N·m.
    pub torque: f64,
}

impl Multisine {
    /// Plan `components` sines log-spaced over `[w_lo, w_hi]` rad/s, peak excursion
    /// `amplitude` rad, `duration` s with fades of `fade` s at both ends, around 0 (see
    /// [`around`](Self::around)).
    pub fn new(
        amplitude: f64,
        duration: f64,
        w_lo: f64,
        w_hi: f64,
        components: usize,
        fade: f64,
    ) -> Result<Self, TrajectoryError> {
        Self::weighted(amplitude, duration, w_lo, w_hi, components, fade, -1.0)
    }

    /// [`Multisine::new`] with every component of the same amplitude (a_i ∝ ω_i⁰): the torque of
    /// a torque excitation, which the plant's 1/(Jω²) already tilts towards the low lines.
    pub fn flat(
        amplitude: f64,
        duration: f64,
        w_lo: f64,
        w_hi: f64,
        components: usize,
        fade: f64,
    ) -> Result<Self, TrajectoryError> {
        Self::weighted(amplitude, duration, w_lo, w_hi, components, fade, 0.0)
    }

    /// a_i ∝ ω_i^`tilt` before the scaling to `amplitude`.
    fn weighted(
        amplitude: f64,
        duration: f64,
        w_lo: f64,
        w_hi: f64,
        components: usize,
        fade: f64,
        tilt: f64,
    ) -> Result<Self, TrajectoryError> {
        for (name, value) in [
            ("amplitude", amplitude),
            ("duration", duration),
            ("lowest frequency", w_lo),
            ("highest frequency", w_hi),
            ("fade", fade),
        ] {
            if !(value.is_finite() && value > 0.0) {
                return Err(TrajectoryError::NonPositive { name, value });
            }
        }
        if !(1..=MULTISINE_MAX).contains(&components) || w_hi < w_lo || 2.0 * fade > duration {
            return Err(TrajectoryError::Multisine {
                components,
                w_lo,
                w_hi,
                fade,
                duration,
            });
        }
        let mut m = Self {
            center: 0.0,
            n: components,
            amp: [0.0; MULTISINE_MAX],
            freq: [0.0; MULTISINE_MAX],
            phase: [0.0; MULTISINE_MAX],
            duration,
            fade,
        };
        let nf = components as f64;
        for i in 0..components {
            let x = if components == 1 {
                0.0
            } else {
                i as f64 / (nf - 1.0)
            };
            let w = w_lo * (w_hi / w_lo).powf(x);
            m.freq[i] = w;
            // 1/ω exactly for the speed-flat reference (its plans unchanged to the bit).
            m.amp[i] = if tilt == -1.0 { 1.0 / w } else { w.powf(tilt) };
            let k = i as f64;
            m.phase[i] = -std::f64::consts::PI * k * (k + 1.0) / nf;
        }
        let peak = m.peaks(None).excursion;
        let scale = amplitude / peak;
        for a in &mut m.amp[..components] {
            *a *= scale;
        }
        Ok(m)
    }

    /// The same reference around `center` rad.
    pub fn around(mut self, center: f64) -> Self {
        self.center = center;
        self
    }

    /// The centre (where it starts and ends), rad.
    pub fn center(&self) -> f64 {
        self.center
    }

    /// Total duration, s.
    pub fn duration(&self) -> f64 {
        self.duration
    }

    /// The fade-in (and fade-out) time, s.
    pub fn fade(&self) -> f64 {
        self.fade
    }

    /// The components as (amplitude rad, frequency rad/s, phase rad).
    pub fn components(&self) -> impl Iterator<Item = (f64, f64, f64)> + '_ {
        (0..self.n).map(|i| (self.amp[i], self.freq[i], self.phase[i]))
    }

    /// The window w(t) and its two derivatives.
    fn window(&self, t: f64) -> (f64, f64, f64) {
        let f = self.fade;
        let ramp = |t: f64| {
            // The quintic smoothstep u³(10 − 15u + 6u²), u = t/f: 0 → 1 with zero first and
            // second derivatives at both ends, so θ_ref'' has no step at the start or the end.
            let u = t / f;
            (
                u * u * u * (10.0 - 15.0 * u + 6.0 * u * u),
                30.0 * u * u * (1.0 - u) * (1.0 - u) / f,
                60.0 * u * (1.0 - u) * (1.0 - 2.0 * u) / (f * f),
            )
        };
        if t < f {
            ramp(t)
        } else if t > self.duration - f {
            let (w, d, dd) = ramp(self.duration - t);
            (w, -d, dd)
        } else {
            (1.0, 0.0, 0.0)
        }
    }

    /// The reference at `t` s after the start (the centre, at rest, outside 0…T).
    pub fn sample(&self, t: f64) -> Setpoint {
        if !(t > 0.0 && t < self.duration) {
            return Setpoint {
                position: self.center,
                speed: 0.0,
                accel: 0.0,
            };
        }
        let (mut s, mut ds, mut dds) = (0.0, 0.0, 0.0);
        for i in 0..self.n {
            let (a, w) = (self.amp[i], self.freq[i]);
            let (sin, cos) = (w * t + self.phase[i]).sin_cos();
            s += a * sin;
            ds += a * w * cos;
            dds -= a * w * w * sin;
        }
        let (w, dw, ddw) = self.window(t);
        Setpoint {
            position: self.center + w * s,
            speed: dw * s + w * ds,
            accel: ddw * s + 2.0 * dw * ds + w * dds,
        }
    }

    /// The peaks over the whole reference on a grid of 64 points per shortest period (and at
    /// most 1 ms apart); the torque with `plant` (0 without).
    pub fn peaks(&self, plant: Option<&Plant>) -> Peaks {
        let w_max = self.freq[..self.n].iter().fold(0.0f64, |a, &b| a.max(b));
        let dt = (std::f64::consts::TAU / w_max / 64.0).min(1e-3);
        let steps = (self.duration / dt).ceil() as usize;
        let mut p = Peaks::default();
        for k in 0..=steps {
            let sp = self.sample(k as f64 * dt);
            p.excursion = p.excursion.max((sp.position - self.center).abs());
            p.speed = p.speed.max(sp.speed.abs());
            p.accel = p.accel.max(sp.accel.abs());
            if let Some(pl) = plant {
                let m = pl.inertia * sp.accel + pl.damping * sp.speed;
                p.torque = p.torque.max(m.abs());
            }
        }
        p
    }
}

/// A planned reference of any kind: what the servo follows.
// Inline, not boxed: the servo holds it without a heap (the RT step allocates nothing).
#[allow(clippy::large_enum_variant)]
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Profile {
    /// A point-to-point move.
    Trapezoid(Trapezoid),
    /// An identification move.
    Multisine(Multisine),
    /// The reference held at `at` rad for `duration` s (a torque excitation's move).
    Dwell {
        /// rad
        at: f64,
        /// s
        duration: f64,
    },
}

impl Profile {
    /// The reference at `t` s after the start.
    #[inline]
    pub fn sample(&self, t: f64) -> Setpoint {
        match self {
            Profile::Trapezoid(p) => p.sample(t),
            Profile::Multisine(m) => m.sample(t),
            Profile::Dwell { at, .. } => Setpoint {
                position: *at,
                speed: 0.0,
                accel: 0.0,
            },
        }
    }

    /// Total duration, s.
    pub fn duration(&self) -> f64 {
        match self {
            Profile::Trapezoid(p) => p.duration(),
            Profile::Multisine(m) => m.duration(),
            Profile::Dwell { duration, .. } => *duration,
        }
    }

    /// Where it ends, rad.
    pub fn target(&self) -> f64 {
        match self {
            Profile::Trapezoid(p) => p.target(),
            Profile::Multisine(m) => m.center(),
            Profile::Dwell { at, .. } => *at,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn multisine_starts_and_ends_at_rest_and_peaks_at_its_amplitude() {
        let m = Multisine::new(0.8, 10.0, 2.0, 50.0, 12, 1.0)
            .unwrap()
            .around(3.0);
        for t in [-1.0, 0.0, 10.0, 11.0] {
            assert_eq!(
                m.sample(t),
                Setpoint {
                    position: 3.0,
                    speed: 0.0,
                    accel: 0.0
                }
            );
        }
        // Continuous at both ends and at the fades' edges (position, speed and acceleration).
        for t in [1e-9, 10.0 - 1e-9] {
            let s = m.sample(t);
            assert!(
                (s.position - 3.0).abs() < 1e-9 && s.speed.abs() < 1e-6 && s.accel.abs() < 1e-6
            );
        }
        for t in [1.0, 9.0] {
            let (a, b) = (m.sample(t - 1e-9), m.sample(t + 1e-9));
            assert!((a.position - b.position).abs() < 1e-8);
            assert!((a.speed - b.speed).abs() < 1e-6);
            assert!((a.accel - b.accel).abs() < 1e-4);
        }
        // Excursion: the grid's peak is the amplitude; a 10× finer search finds at most 0.2 % more.
        let p = m.peaks(None);
        assert!((p.excursion - 0.8).abs() < 1e-12);
        let fine = (0..=1_000_000)
            .map(|k| (m.sample(k as f64 * 1e-5).position - 3.0).abs())
            .fold(0.0, f64::max);
        assert!((0.8..=0.8 * 1.002).contains(&fine), "{fine}");
        // Components: log-spaced, equal speed amplitudes.
        let c: Vec<_> = m.components().collect();
        assert_eq!(c.len(), 12);
        assert!((c[0].1 - 2.0).abs() < 1e-12 && (c[11].1 - 50.0).abs() < 1e-9);
        let ratio = c[1].1 / c[0].1;
        for w in c.windows(2) {
            assert!((w[1].1 / w[0].1 - ratio).abs() < 1e-12);
            assert!((w[1].0 * w[1].1 - w[0].0 * w[0].1).abs() < 1e-12);
        }
    }

    #[test]
    fn multisine_derivatives_are_those_of_its_position() {
        let m = Multisine::new(1.0, 6.0, 1.0, 30.0, 8, 0.5).unwrap();
        let h = 1e-6;
        for t in [0.2, 0.49, 0.7, 3.1, 5.7] {
            let (a, b, c) = (m.sample(t - h), m.sample(t), m.sample(t + h));
            let ds = (c.position - a.position) / (2.0 * h);
            let dds = (c.position - 2.0 * b.position + a.position) / (h * h);
            assert!(
                (ds - b.speed).abs() < 1e-5 * b.speed.abs().max(1.0),
                "t={t}"
            );
            assert!(
                (dds - b.accel).abs() < 1e-3 * b.accel.abs().max(10.0),
                "t={t}"
            );
        }
        // The model torque is J θ'' + B θ' at its worst instant.
        let pl = Plant {
            inertia: 1e-3,
            damping: 2e-3,
        };
        let p = m.peaks(Some(&pl));
        assert!(p.torque <= pl.inertia * p.accel + pl.damping * p.speed);
        // Against a search 100 µs apart over the whole reference (θ' and θ'' checked by finite
        // differences above): the grid's peak torque is below the true one and within 0.2 % of
        // it, as the excursion's is.
        let fine = (0..=(m.duration() / 1e-4).ceil() as usize)
            .map(|k| {
                let sp = m.sample(k as f64 * 1e-4);
                (pl.inertia * sp.accel + pl.damping * sp.speed).abs()
            })
            .fold(0.0, f64::max);
        assert!(
            p.torque <= fine * (1.0 + 1e-12) && p.torque >= fine / 1.002,
            "grid {} N·m, fine search {fine} N·m",
            p.torque
        );
    }

    #[test]
    fn multisine_refuses_bad_plans() {
        assert!(Multisine::new(0.0, 10.0, 1.0, 10.0, 4, 1.0).is_err());
        assert!(Multisine::new(1.0, 10.0, 10.0, 1.0, 4, 1.0).is_err());
        assert!(Multisine::new(1.0, 1.0, 1.0, 10.0, 4, 1.0).is_err());
        assert!(Multisine::new(1.0, 10.0, 1.0, 10.0, 0, 1.0).is_err());
        assert!(Multisine::new(1.0, 10.0, 1.0, 10.0, MULTISINE_MAX + 1, 1.0).is_err());
        assert!(Multisine::new(1.0, f64::NAN, 1.0, 10.0, 4, 1.0).is_err());
    }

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
