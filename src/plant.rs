//! The axis model `J θ'' + B θ' = M`, propagated exactly over a sample with the torque held
//! (zero-order hold).
//!
//! This is the one physics model of the project: the offline simulation ([`crate::sim`]) and the
//! virtual rotor (`sim/`) both step it, so what the daemon measures over CAN and what the
//! simulation predicts differ only by what the bus and the clock add. It must stay pure
//! computation: no I/O, no allocation.
//!
//! [`friction`] adds Coulomb friction with stiction, exactly; [`real_world`] what else a real
//! axis adds (current loop, compliant load, transport delay, encoder resolution and noise);
//! [`dynamics`] the delay and compliant load `[plant]` may name, and the exact discrete transfer
//! function of that plant for the sampled-loop analysis.

pub mod dynamics;
pub mod friction;
pub mod real_world;

/// Physical parameters of the rotor: inertia and viscous damping, SI units.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Plant {
    /// J, kg·m².
    pub inertia: f64,
    /// B, N·m·s/rad (0 allowed: a pure inertia).
    pub damping: f64,
}

/// Position and speed of the rotor.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct PlantState {
    /// θ, rad.
    pub position: f64,
    /// θ', rad/s.
    pub speed: f64,
}

/// The exact transition of [`Plant`] over a fixed interval `h` with a constant torque:
/// `θ⁺ = θ + φ_θω·ω + γ_θ·M`, `ω⁺ = φ_ωω·ω + γ_ω·M`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ZohStep {
    phi_pos_speed: f64,
    phi_speed_speed: f64,
    gamma_pos: f64,
    gamma_speed: f64,
}

impl Plant {
    /// The transition over `h` seconds with the torque held; computed once, applied many times.
    pub fn zoh(&self, h: f64) -> ZohStep {
        let j = self.inertia;
        let b = self.damping;
        let x = b * h / j; // dimensionless: h over the mechanical time constant J/B
                           // (1 − e^{−x})/x and (x − (1 − e^{−x}))/x², by series where the closed form cancels.
        let (f1, f2) = if x.abs() < 1e-3 {
            (
                1.0 - x / 2.0 + x * x / 6.0 - x * x * x / 24.0,
                0.5 - x / 6.0 + x * x / 24.0 - x * x * x / 120.0,
            )
        } else {
            let one_minus_exp = -(-x).exp_m1();
            (one_minus_exp / x, (x - one_minus_exp) / (x * x))
        };
        ZohStep {
            phi_pos_speed: h * f1,
            phi_speed_speed: (-x).exp(),
            gamma_pos: h * h * f2 / j,
            gamma_speed: h * f1 / j,
        }
    }

    /// One exact step of `h` seconds from `state` with torque `torque` (N·m) held.
    pub fn step(&self, state: PlantState, torque: f64, h: f64) -> PlantState {
        self.zoh(h).apply(state, torque)
    }
}

impl ZohStep {
    /// Advance `state` over the interval with `torque` (N·m) held.
    #[inline]
    pub fn apply(&self, state: PlantState, torque: f64) -> PlantState {
        PlantState {
            position: state.position + self.phi_pos_speed * state.speed + self.gamma_pos * torque,
            speed: self.phi_speed_speed * state.speed + self.gamma_speed * torque,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const PAPER: Plant = Plant {
        inertia: 1.04e-3,
        damping: 1.45e-3,
    };

    /// θ(t) from rest under constant M, the closed form of the issue:
    /// θ = (M/B)(t − (J/B)(1 − e^{−Bt/J})).
    fn closed_form(p: Plant, m: f64, t: f64) -> f64 {
        let tau = p.inertia / p.damping;
        (m / p.damping) * (t - tau * (1.0 - (-t / tau).exp()))
    }

    #[test]
    fn constant_torque_matches_closed_form_at_any_step_size() {
        for &h in &[1e-4, 6e-3, 0.1, 1.7] {
            let zoh = PAPER.zoh(h);
            let mut s = PlantState::default();
            for k in 1..=50 {
                s = zoh.apply(s, 0.2);
                let t = k as f64 * h;
                let want = closed_form(PAPER, 0.2, t);
                assert!(
                    (s.position - want).abs() <= 1e-9 * want.abs().max(1.0),
                    "h={h} k={k}"
                );
                let want_speed =
                    0.2 / PAPER.damping * (1.0 - (-t * PAPER.damping / PAPER.inertia).exp());
                assert!((s.speed - want_speed).abs() <= 1e-9 * want_speed.abs().max(1.0));
            }
        }
    }

    #[test]
    fn pure_inertia_is_the_parabola() {
        let p = Plant {
            inertia: 2.0,
            damping: 0.0,
        };
        let s = p.step(
            PlantState {
                position: 1.0,
                speed: 3.0,
            },
            4.0,
            0.5,
        );
        assert!((s.position - (1.0 + 1.5 + 0.5 * 2.0 * 0.25)).abs() < 1e-15);
        assert!((s.speed - 4.0).abs() < 1e-15);
    }

    #[test]
    fn series_branch_joins_closed_form_branch() {
        // Either side of the switch at x = 1e-3 the coefficients must agree to rounding.
        let h = 1e-3 * PAPER.inertia / PAPER.damping;
        let below = PAPER.zoh(h * (1.0 - 1e-9));
        let above = PAPER.zoh(h * (1.0 + 1e-9));
        for (a, b) in [
            (below.gamma_pos, above.gamma_pos),
            (below.gamma_speed, above.gamma_speed),
            (below.phi_pos_speed, above.phi_pos_speed),
        ] {
            assert!((a - b).abs() <= 1e-7 * a.abs());
        }
    }

    #[test]
    fn free_coasting_decays_to_speed_times_time_constant() {
        let s = PAPER.step(
            PlantState {
                position: 0.0,
                speed: 10.0,
            },
            0.0,
            100.0,
        );
        let tau = PAPER.inertia / PAPER.damping;
        assert!((s.position - 10.0 * tau).abs() < 1e-9);
        assert!(s.speed.abs() < 1e-9);
    }
}
