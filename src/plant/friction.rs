//! Coulomb friction with stiction, integrated exactly over a zero-order-hold interval:
//! `J θ'' + B θ' + c·sign(θ') = M`, and at rest (θ' = 0) the rotor sticks while |M| ≤ c.
//!
//! Within one interval of held torque the motion is piecewise the linear plant of
//! [`crate::plant`] driven by the effective torque `u = M − c·s` (s the sign of the speed):
//! while moving, the piece runs until the speed reaches zero (found in closed form, an *event*),
//! then the rotor either sticks for the rest of the interval (|M| ≤ c) or breaks away in the
//! direction of M with `u = M − c·sign M`, from which it cannot reach zero speed again within
//! the interval (its speed then moves monotonically towards u/B, of the same sign). So an
//! interval has at most two moving pieces and the result is exact to rounding whatever its
//! length. With `c = 0` this is exactly [`ZohStep::apply`].
//!
//! Pure computation: no I/O, no allocation (the rotor's hot path).

use crate::plant::{Plant, PlantState, ZohStep};

/// The plant with Coulomb friction `coulomb` (c, N·m, ≥ 0) and a precomputed transition for
/// the nominal interval (the lockstep period); other intervals are computed on the way.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FrictionZoh {
    plant: Plant,
    coulomb: f64,
    h: f64,
    zoh_h: ZohStep,
}

impl FrictionZoh {
    /// For `plant` with Coulomb torque `coulomb` N·m, nominal interval `h` s.
    pub fn new(plant: Plant, coulomb: f64, h: f64) -> Self {
        Self {
            plant,
            coulomb: coulomb.max(0.0),
            h,
            zoh_h: plant.zoh(h),
        }
    }

    /// The Coulomb torque c, N·m.
    pub fn coulomb(&self) -> f64 {
        self.coulomb
    }

    /// Advance `state` over the nominal interval with `torque` held.
    pub fn step(&self, state: PlantState, torque: f64) -> PlantState {
        self.advance(state, torque, self.h)
    }

    /// Advance `state` over `h` seconds with `torque` (N·m) held.
    pub fn advance(&self, state: PlantState, torque: f64, h: f64) -> PlantState {
        if h.is_nan() || h <= 0.0 {
            return state;
        }
        let c = self.coulomb;
        let zoh = |t: f64| {
            if t == self.h {
                self.zoh_h
            } else {
                self.plant.zoh(t)
            }
        };
        if c == 0.0 {
            return zoh(h).apply(state, torque);
        }
        let mut s = state;
        let mut left = h;
        if s.speed != 0.0 {
            let dir = s.speed.signum();
            let u = torque - c * dir;
            match self.time_to_rest(s.speed, u) {
                Some(t) if t < left => {
                    s = self.plant.zoh(t).apply(s, u);
                    s.speed = 0.0;
                    left -= t;
                }
                _ => return zoh(left).apply(s, u),
            }
        }
        // At rest: stick, or break away towards M (and then never back to rest within `left`).
        if torque.abs() <= c {
            return PlantState {
                position: s.position,
                speed: 0.0,
            };
        }
        let u = torque - c * torque.signum();
        zoh(left).apply(s, u)
    }

    /// The time the speed `w` (≠ 0) takes to reach 0 under effective torque `u`, if it does.
    fn time_to_rest(&self, w: f64, u: f64) -> Option<f64> {
        // Only a torque against the motion brings it to rest.
        if w * u >= 0.0 {
            return None;
        }
        let (j, b) = (self.plant.inertia, self.plant.damping);
        if b == 0.0 {
            return Some(-w * j / u);
        }
        // ω(t) = ω∞ + (w − ω∞) e^{−t B/J}, ω∞ = u/B of the other sign: ω = 0 at
        // t = (J/B) ln(1 − w/ω∞) = (J/B) ln(1 − w B/u); ln_1p keeps small w B/u exact.
        Some((j / b) * (-w * b / u).ln_1p())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const P: Plant = Plant {
        inertia: 1.04e-3,
        damping: 1.45e-3,
    };

    #[test]
    fn without_friction_it_is_the_linear_plant() {
        let f = FrictionZoh::new(P, 0.0, 0.006);
        let s0 = PlantState {
            position: 0.3,
            speed: -2.0,
        };
        assert_eq!(f.step(s0, 0.4), P.zoh(0.006).apply(s0, 0.4));
    }

    #[test]
    fn from_rest_below_c_it_sticks() {
        let f = FrictionZoh::new(P, 0.05, 0.006);
        let mut s = PlantState {
            position: 1.0,
            speed: 0.0,
        };
        for _ in 0..1000 {
            s = f.step(s, 0.05);
            s = f.step(s, -0.0499);
        }
        assert_eq!(
            s,
            PlantState {
                position: 1.0,
                speed: 0.0
            }
        );
    }

    #[test]
    fn from_rest_above_c_it_follows_the_closed_form_with_m_minus_c() {
        // θ(t) = (u/B)(t − τ(1 − e^{−t/τ})), ω(t) = (u/B)(1 − e^{−t/τ}), u = M − c, τ = J/B.
        let (m, c) = (0.2, 0.05);
        let u = m - c;
        let tau = P.inertia / P.damping;
        for h in [1e-4, 0.006, 0.37] {
            let f = FrictionZoh::new(P, c, h);
            let mut s = PlantState::default();
            for k in 1..=200 {
                s = f.step(s, m);
                let t = k as f64 * h;
                let want = (u / P.damping) * (t - tau * (1.0 - (-t / tau).exp()));
                let want_w = (u / P.damping) * (1.0 - (-t / tau).exp());
                assert!(
                    (s.position - want).abs() <= 1e-9 * want.abs().max(1.0),
                    "h={h} k={k}"
                );
                assert!((s.speed - want_w).abs() <= 1e-9 * want_w.abs().max(1.0));
            }
        }
        // Negative torque mirrors.
        let f = FrictionZoh::new(P, c, 0.01);
        let s = f.step(PlantState::default(), -m);
        let s2 = f.step(PlantState::default(), m);
        assert_eq!(s.position, -s2.position);
        assert_eq!(s.speed, -s2.speed);
    }

    #[test]
    fn coasting_stops_where_the_closed_form_says_and_stays() {
        // M = 0, ω0 > 0: J ω' = −Bω − c ⇒ ω(t) = (ω0 + c/B) e^{−t/τ} − c/B, at rest at
        // t* = τ ln(1 + ω0 B/c), having covered θ* = τ(ω0 + c/B)(1 − e^{−t*/τ}) − (c/B)·t*.
        let (c, w0) = (0.02, 30.0);
        let tau = P.inertia / P.damping;
        let t_star = tau * (1.0 + w0 * P.damping / c).ln();
        let theta_star =
            tau * (w0 + c / P.damping) * (1.0 - (-t_star / tau).exp()) - (c / P.damping) * t_star;
        for h in [0.001, 0.006, 0.05, 10.0] {
            let f = FrictionZoh::new(P, c, h);
            let mut s = PlantState {
                position: 0.0,
                speed: w0,
            };
            let mut t = 0.0;
            let mut stopped_at = None;
            for _ in 0..((3.0 * t_star / h).ceil() as usize).max(2) {
                s = f.step(s, 0.0);
                t += h;
                if s.speed == 0.0 && stopped_at.is_none() {
                    stopped_at = Some(t);
                }
                assert!(s.speed >= 0.0, "the speed never changes sign");
            }
            let at = stopped_at.expect("it stops");
            assert!(
                at >= t_star - 1e-12 && at < t_star + h + 1e-12,
                "h={h}: {at} vs {t_star}"
            );
            assert!(
                (s.position - theta_star).abs() < 1e-9,
                "h={h}: {} vs {theta_star}",
                s.position
            );
        }
    }

    #[test]
    fn a_reversing_torque_stops_then_breaks_away_within_one_interval() {
        // ω0 = 1 rad/s, M = −0.3, c = 0.05: decelerates under u = −0.35 to rest, then accelerates
        // backwards under u = −0.25 — the same as two exact pieces.
        let (c, m, h) = (0.05, -0.3, 0.02);
        let f = FrictionZoh::new(P, c, h);
        let s0 = PlantState {
            position: 0.0,
            speed: 1.0,
        };
        let tau = P.inertia / P.damping;
        let t1 = tau * (1.0 + 1.0 * P.damping / (c - m)).ln();
        assert!(t1 < h);
        let mid = P.zoh(t1).apply(s0, m - c);
        assert!(mid.speed.abs() < 1e-12);
        let want = P.zoh(h - t1).apply(
            PlantState {
                position: mid.position,
                speed: 0.0,
            },
            m + c,
        );
        let got = f.step(s0, m);
        assert!((got.position - want.position).abs() < 1e-15);
        assert!((got.speed - want.speed).abs() < 1e-12);
        assert!(got.speed < 0.0);
    }

    #[test]
    fn pure_inertia_with_friction() {
        let p = Plant {
            inertia: 2.0,
            damping: 0.0,
        };
        let f = FrictionZoh::new(p, 1.0, 1.0);
        // ω0 = 2, M = 0: decelerates at c/J = 0.5 rad/s², stops at t = 4 s after θ = 4 rad.
        let mut s = PlantState {
            position: 0.0,
            speed: 2.0,
        };
        for _ in 0..6 {
            s = f.step(s, 0.0);
        }
        assert_eq!(s.speed, 0.0);
        assert!((s.position - 4.0).abs() < 1e-12);
    }
}
