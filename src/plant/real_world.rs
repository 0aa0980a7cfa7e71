//! What a real axis adds to the paper's rigid `J θ'' + B θ' = M`: Coulomb friction with a
//! breakaway (stiction) torque, a first-order current (torque) loop, a compliant load behind a
//! shaft (two masses, one resonance), a transport delay of the torque command, and an encoder of
//! finite resolution with noise. The virtual rotor ([`crate::rotor`]) drives its motor with it and
//! `fracaxis sim --as-driven` ([`crate::sim`]) predicts with it, so both integrate the same
//! equations; what they cannot share is the bus and the clock of a real-time run.
//!
//! The mechanics ([`AxisModel`]), with the motor's angle θ_m (the encoder's), the load's θ_l and
//! the torque τ the current loop delivers for the command M:
//!
//! ```text
//! τ' = ω_c (M − τ)                                   (ω_c = 2π·bandwidth; τ = M without a loop)
//! J_m θ_m'' = τ − B θ_m' − F − k (θ_m − θ_l) − d (θ_m' − θ_l')
//! J_l θ_l'' =              k (θ_m − θ_l) + d (θ_m' − θ_l')
//! F = c·sign θ_m' while turning; at rest the motor sticks while the rest of its torques stay
//!     within ±stiction, and breaks away beyond it
//! ```
//!
//! J_m = J − J_l: `[rotor].inertia` is the whole axis, `[rotor.load].inertia` the part beyond the
//! shaft, so a stiff shaft tends to the rigid rotor. With neither a current loop nor a load, and
//! stiction equal to the Coulomb torque, the motion is integrated exactly
//! ([`super::friction::FrictionZoh`], the paper's ZOH when c = 0); otherwise by classical
//! Runge–Kutta in sub-steps of at most [`MAX_SUBSTEP`] with the friction's direction fixed over a
//! sub-step; where the speed would change sign within one, the motor stops at the crossing (found
//! by linear interpolation) and the rest of the sub-step starts from rest. Stick–slip is so
//! resolved within a sub-step, to second order, not exactly.
//!
//! Pure computation: no I/O, no allocation (the rotor's hot path).

use super::friction::FrictionZoh;
use super::{Plant, PlantState};

/// The longest Runge–Kutta sub-step, s. With a 2 kHz current loop (ω_c·h ≈ 0.13) and shaft
/// resonances below 1 kHz the method is stable and its error far below an encoder count.
pub const MAX_SUBSTEP: f64 = 10e-6;

/// A load coupled to the motor through a compliant shaft.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CompliantLoad {
    /// J_l, kg·m²: the share of the axis's inertia beyond the shaft (0 < J_l < J).
    pub inertia: f64,
    /// k, N·m/rad.
    pub stiffness: f64,
    /// d, N·m·s/rad: the shaft's own damping.
    pub damping: f64,
}

/// The real-world options of a virtual drive (all off by default: the paper's rigid rotor).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct RealWorld {
    /// Coulomb friction c, N·m (≥ 0).
    pub coulomb: f64,
    /// Breakaway torque at rest, N·m (≥ c; `None`: equal to c).
    pub stiction: Option<f64>,
    /// −3 dB bandwidth of the first-order current loop, Hz (`None`: the torque follows the
    /// command at once).
    pub current_bandwidth: Option<f64>,
    /// A compliant load (`None`: a rigid rotor).
    pub load: Option<CompliantLoad>,
    /// Transport delay of the torque command, s (≥ 0, below the period): a command takes effect
    /// this long after the drive would otherwise apply it.
    pub transport_delay: f64,
    /// Encoder lines per motor revolution (`None`: as fine as 0x6064's counts): the reported
    /// position is the angle rounded down to a line, then to a count.
    pub encoder_resolution: Option<u32>,
    /// Standard deviation of Gaussian noise on the reported position, counts of 0x6064 (≥ 0).
    pub encoder_noise: f64,
    /// Seed of the noise.
    pub seed: u64,
}

/// Real-world options that cannot work.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum RealWorldError {
    /// A value outside its range.
    #[error("{0} must be {1}, got {2}")]
    Range(&'static str, &'static str, f64),
    /// The load's inertia is not a part of the axis's.
    #[error("the load's inertia ({load} kg·m²) must be below the axis's ({axis} kg·m²): [rotor].inertia is the whole axis, motor and load")]
    LoadInertia {
        /// J_l.
        load: f64,
        /// J.
        axis: f64,
    },
}

impl RealWorld {
    /// The breakaway torque at rest, N·m.
    pub fn breakaway(&self) -> f64 {
        self.stiction.unwrap_or(self.coulomb)
    }

    /// Are all options off (the paper's rotor)?
    pub fn is_ideal(&self) -> bool {
        *self
            == Self {
                seed: self.seed,
                ..Self::default()
            }
    }

    /// Check the options against the axis (J) and the period.
    pub fn validate(&self, plant: &Plant, period: f64) -> Result<(), RealWorldError> {
        let finite_ge0 = |name, v: f64| {
            if v.is_finite() && v >= 0.0 {
                Ok(())
            } else {
                Err(RealWorldError::Range(name, "a finite value ≥ 0", v))
            }
        };
        finite_ge0("Coulomb friction", self.coulomb)?;
        if let Some(s) = self.stiction {
            if !(s.is_finite() && s >= self.coulomb) {
                return Err(RealWorldError::Range(
                    "the stiction (breakaway) torque",
                    "finite and ≥ the Coulomb friction",
                    s,
                ));
            }
        }
        if let Some(f) = self.current_bandwidth {
            if !(f.is_finite() && f > 0.0) {
                return Err(RealWorldError::Range(
                    "the current-loop bandwidth",
                    "a finite value > 0 Hz",
                    f,
                ));
            }
        }
        if let Some(l) = self.load {
            if !(l.inertia.is_finite() && l.inertia > 0.0) {
                return Err(RealWorldError::Range(
                    "the load's inertia",
                    "a finite value > 0",
                    l.inertia,
                ));
            }
            if l.inertia >= plant.inertia {
                return Err(RealWorldError::LoadInertia {
                    load: l.inertia,
                    axis: plant.inertia,
                });
            }
            if !(l.stiffness.is_finite() && l.stiffness > 0.0) {
                return Err(RealWorldError::Range(
                    "the shaft's stiffness",
                    "a finite value > 0",
                    l.stiffness,
                ));
            }
            finite_ge0("the shaft's damping", l.damping)?;
        }
        if !(self.transport_delay.is_finite()
            && self.transport_delay >= 0.0
            && self.transport_delay < period)
        {
            return Err(RealWorldError::Range(
                "the transport delay",
                "≥ 0 s and below the period",
                self.transport_delay,
            ));
        }
        if self.encoder_resolution == Some(0) {
            return Err(RealWorldError::Range(
                "the encoder resolution",
                "> 0 lines per revolution",
                0.0,
            ));
        }
        finite_ge0("the encoder noise", self.encoder_noise)?;
        Ok(())
    }

    /// The position the encoder reports for the motor at `theta` rad: rounded down to one of
    /// `encoder_resolution` lines per motor revolution (`motor_per_load` motor revolutions per
    /// revolution of `theta`), unchanged without a resolution.
    pub fn encoder_angle(&self, theta: f64, motor_per_load: f64) -> f64 {
        match self.encoder_resolution {
            None => theta,
            Some(lines) => {
                let per_line = std::f64::consts::TAU / (f64::from(lines) * motor_per_load);
                (theta / per_line).floor() * per_line
            }
        }
    }
}

/// The state of the axis: motor, load (equal to the motor without a load) and delivered torque.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct AxisState {
    /// θ_m, θ_m' — what the encoder sees.
    pub motor: PlantState,
    /// θ_l, θ_l'.
    pub load: PlantState,
    /// τ, N·m: the torque the current loop delivers.
    pub torque: f64,
}

/// The mechanics of [`RealWorld`] on a plant (see the module docs).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct AxisModel {
    plant: Plant,
    rw: RealWorld,
    /// Exact path: rigid, no current loop, stiction = Coulomb.
    exact: Option<FrictionZoh>,
    h: f64,
}

impl AxisModel {
    /// For `plant` (the whole axis: J, B on the motor) with `rw`, nominal interval `h` s. The
    /// options must have passed [`RealWorld::validate`].
    pub fn new(plant: Plant, rw: RealWorld, h: f64) -> Self {
        let exact =
            (rw.load.is_none() && rw.current_bandwidth.is_none() && rw.breakaway() == rw.coulomb)
                .then(|| FrictionZoh::new(plant, rw.coulomb, h));
        Self {
            plant,
            rw,
            exact,
            h,
        }
    }

    /// The options.
    pub fn real_world(&self) -> &RealWorld {
        &self.rw
    }

    /// Is the motion integrated exactly (rigid, no current loop, stiction = Coulomb)?
    pub fn is_exact(&self) -> bool {
        self.exact.is_some()
    }

    /// Advance over the nominal interval with the command `m` N·m held.
    pub fn step(&self, s: AxisState, m: f64) -> AxisState {
        self.advance(s, m, self.h)
    }

    /// Advance over `h` seconds with the command `m` N·m held.
    pub fn advance(&self, s: AxisState, m: f64, h: f64) -> AxisState {
        if h.is_nan() || h <= 0.0 {
            return s;
        }
        if let Some(x) = &self.exact {
            let motor = if h == self.h {
                x.step(s.motor, m)
            } else {
                x.advance(s.motor, m, h)
            };
            return AxisState {
                motor,
                load: motor,
                torque: m,
            };
        }
        // At rest, untwisted, with no torque delivered or commanded, nothing moves: skip the
        // sub-steps (a rotor idle between heartbeats would otherwise integrate every 10 µs).
        if m == 0.0
            && s.torque == 0.0
            && s.motor.speed == 0.0
            && s.load.speed == 0.0
            && s.motor.position == s.load.position
        {
            return s;
        }
        let n = (h / MAX_SUBSTEP).ceil().max(1.0);
        let dt = h / n;
        let mut x = Vec5::of(&s, self.rw.load.is_some());
        for _ in 0..n as u64 {
            x = self.substep(x, m, dt);
        }
        x.state(self.rw.load.is_some())
    }

    /// One sub-step: friction's direction decided at its start; where the motor's speed
    /// crosses zero within it (friction cannot reverse the motion), the crossing is found by
    /// linear interpolation, the motor stops there, and the rest of the sub-step starts from
    /// rest (stick, or break away).
    fn substep(&self, x: Vec5, m: f64, dt: f64) -> Vec5 {
        let dir = self.direction(&x, m);
        let y = self.rk4(x, m, dir, dt);
        match dir {
            Some(d) if d != 0.0 && y.wm * d < 0.0 && self.rw.breakaway() > 0.0 => {
                let phi = (x.wm / (x.wm - y.wm)).clamp(0.0, 1.0);
                let mut at_rest = self.rk4(x, m, dir, phi * dt);
                at_rest.wm = 0.0;
                let rest = (1.0 - phi) * dt;
                let dir = self.direction(&at_rest, m);
                let mut z = self.rk4(at_rest, m, dir, rest);
                if dir.is_some_and(|d| z.wm * d < 0.0) {
                    z.wm = 0.0;
                }
                z
            }
            _ => y,
        }
    }

    /// The direction of the friction over a sub-step from `x`: the speed's sign while turning;
    /// at rest the direction of the driving torque if it exceeds the breakaway torque, else
    /// `None` (stuck). Without any friction nothing sticks (`Some(0.0)`).
    fn direction(&self, x: &Vec5, m: f64) -> Option<f64> {
        if x.wm != 0.0 {
            return Some(x.wm.signum());
        }
        let tau = if self.rw.current_bandwidth.is_some() {
            x.tau
        } else {
            m
        };
        let drive = tau - self.coupling(x);
        if drive.abs() > self.rw.breakaway() {
            Some(drive.signum())
        } else if self.rw.breakaway() == 0.0 {
            Some(0.0)
        } else {
            None
        }
    }

    /// Classical Runge–Kutta over `dt` with the friction's direction `dir` held.
    fn rk4(&self, x: Vec5, m: f64, dir: Option<f64>, dt: f64) -> Vec5 {
        let c = self.rw.coulomb;
        let f = |y: &Vec5| self.derivative(y, m, dir.map(|d| c * d));
        let k1 = f(&x);
        let k2 = f(&x.plus(&k1, dt / 2.0));
        let k3 = f(&x.plus(&k2, dt / 2.0));
        let k4 = f(&x.plus(&k3, dt));
        let mut y = x.rk4(&k1, &k2, &k3, &k4, dt);
        if dir.is_none() {
            y.wm = 0.0;
        }
        if self.rw.current_bandwidth.is_none() {
            y.tau = m;
        }
        y
    }

    /// The shaft's torque on the motor (0 without a load).
    fn coupling(&self, y: &Vec5) -> f64 {
        self.rw.load.map_or(0.0, |l| {
            l.stiffness * (y.pm - y.pl) + l.damping * (y.wm - y.wl)
        })
    }

    /// dy/dt with the friction torque `friction` (`None`: the motor is stuck).
    fn derivative(&self, y: &Vec5, m: f64, friction: Option<f64>) -> Vec5 {
        let jl = self.rw.load.map_or(0.0, |l| l.inertia);
        let jm = self.plant.inertia - jl;
        let shaft = self.coupling(y);
        let tau_dot = self
            .rw
            .current_bandwidth
            .map_or(0.0, |f| std::f64::consts::TAU * f * (m - y.tau));
        let tau = if self.rw.current_bandwidth.is_some() {
            y.tau
        } else {
            m
        };
        let am = match friction {
            None => 0.0,
            Some(fr) => (tau - self.plant.damping * y.wm - fr - shaft) / jm,
        };
        let (vl, al) = match self.rw.load {
            Some(_) => (y.wl, shaft / jl),
            None => (0.0, 0.0),
        };
        Vec5 {
            pm: if friction.is_some() { y.wm } else { 0.0 },
            wm: am,
            pl: vl,
            wl: al,
            tau: tau_dot,
        }
    }
}

/// The integrator's state vector.
#[derive(Debug, Clone, Copy)]
struct Vec5 {
    pm: f64,
    wm: f64,
    pl: f64,
    wl: f64,
    tau: f64,
}

impl Vec5 {
    fn of(s: &AxisState, load: bool) -> Self {
        let l = if load { s.load } else { s.motor };
        Self {
            pm: s.motor.position,
            wm: s.motor.speed,
            pl: l.position,
            wl: l.speed,
            tau: s.torque,
        }
    }

    fn state(&self, load: bool) -> AxisState {
        let motor = PlantState {
            position: self.pm,
            speed: self.wm,
        };
        AxisState {
            motor,
            load: if load {
                PlantState {
                    position: self.pl,
                    speed: self.wl,
                }
            } else {
                motor
            },
            torque: self.tau,
        }
    }

    fn plus(&self, k: &Vec5, h: f64) -> Vec5 {
        Vec5 {
            pm: self.pm + h * k.pm,
            wm: self.wm + h * k.wm,
            pl: self.pl + h * k.pl,
            wl: self.wl + h * k.wl,
            tau: self.tau + h * k.tau,
        }
    }

    fn rk4(&self, k1: &Vec5, k2: &Vec5, k3: &Vec5, k4: &Vec5, h: f64) -> Vec5 {
        let w = |a: f64, b: f64, c: f64, d: f64| h / 6.0 * (a + 2.0 * b + 2.0 * c + d);
        Vec5 {
            pm: self.pm + w(k1.pm, k2.pm, k3.pm, k4.pm),
            wm: self.wm + w(k1.wm, k2.wm, k3.wm, k4.wm),
            pl: self.pl + w(k1.pl, k2.pl, k3.pl, k4.pl),
            wl: self.wl + w(k1.wl, k2.wl, k3.wl, k4.wl),
            tau: self.tau + w(k1.tau, k2.tau, k3.tau, k4.tau),
        }
    }
}

/// Seeded Gaussian noise (SplitMix64, Box–Muller): the encoder noise of the rotor and of the
/// simulation. Deterministic for a seed, allocation-free.
#[derive(Debug, Clone, Copy)]
pub struct Noise {
    state: u64,
    spare: Option<f64>,
}

impl Noise {
    /// A generator seeded with `seed`.
    pub fn new(seed: u64) -> Self {
        Self {
            state: seed,
            spare: None,
        }
    }

    fn unit(&mut self) -> f64 {
        self.state = self.state.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.state;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^= z >> 31;
        (z >> 11) as f64 / (1u64 << 53) as f64
    }

    /// A sample of N(0, σ²) (0 when σ = 0, without drawing).
    pub fn gaussian(&mut self, sigma: f64) -> f64 {
        if sigma == 0.0 {
            return 0.0;
        }
        if let Some(z) = self.spare.take() {
            return sigma * z;
        }
        let u1 = 1.0 - self.unit(); // (0, 1]
        let u2 = self.unit();
        let r = (-2.0 * u1.ln()).sqrt();
        let (s, c) = (std::f64::consts::TAU * u2).sin_cos();
        self.spare = Some(r * s);
        sigma * r * c
    }
}

#[cfg(test)]
mod tests;
