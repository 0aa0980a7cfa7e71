//! The notch `fracaxis design` proposes for a compliant load's resonance: where it goes, how
//! deep and how wide, by a stated rule from `[plant]` alone (before any gains exist).
//!
//! # The rule
//!
//! The two-mass plant of [`crate::plant::dynamics`] seen from the motor is
//! `P(s) = (J_l s² + d s + k) / ((J_m s² + B s)(J_l s² + d s + k) + (d s + k) J_l s²)`; the rigid
//! one is `P_r(s) = 1/(J s² + B s)`. Its resonance is `ω_r = √(k (1/J_m + 1/J_l))` and the mode's
//! damping ratio `ζ_r = d (1/J_m + 1/J_l) / (2 ω_r)`.
//!
//! - **centre**: `f_r = ω_r / 2π`;
//! - **depth**: the gain that brings the plant's resonant peak back to the rigid plant's level
//!   there, `−20 log₁₀ |P(jω_r)/P_r(jω_r)|` dB, held within [−40, −3] dB ([`MAX_DEPTH_DB`],
//!   [`MIN_DEPTH_DB`]): whatever the gains, `|L|` at the resonance is then no higher than the
//!   rigid loop's;
//! - **width**: twice the mode's half-power band `2·(2ζ_r f_r)`, at least `f_r/10`
//!   ([`MIN_RELATIVE_WIDTH`]) so that a resonance a few per cent off the model stays in the notch,
//!   and below the Nyquist frequency.
//!
//! No notch is proposed for a rigid plant, for a resonance at or above 0.9 × Nyquist (a notch of
//! the loop as it runs cannot reach it; a low-pass or a shorter period can), or when the peak rises
//! less than 3 dB above the rigid plant ([`NoNotch`] says which).
//!
//! Offline, for the design tool: never in the real-time step.

use std::f64::consts::PI;

use num_complex::Complex64;

use super::filter::{Notch, Width};
use crate::plant::dynamics::PlantDynamics;
use crate::plant::Plant;

/// The deepest notch proposed, dB.
pub const MAX_DEPTH_DB: f64 = -40.0;
/// The shallowest notch proposed, dB: a peak lower than this is not worth a notch.
pub const MIN_DEPTH_DB: f64 = -3.0;
/// The narrowest notch proposed, as a fraction of its centre.
pub const MIN_RELATIVE_WIDTH: f64 = 0.1;
/// The highest resonance a notch is proposed for, as a fraction of the Nyquist frequency.
pub const MAX_NYQUIST_FRACTION: f64 = 0.9;

/// The notch proposed and the figures it came from.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct NotchProposal {
    /// The notch (width in Hz).
    pub notch: Notch,
    /// ω_r, rad/s.
    pub resonance: f64,
    /// ζ_r of the mode.
    pub damping_ratio: f64,
    /// `20 log₁₀ |P(jω_r)/P_r(jω_r)|`, dB: how far the resonance lifts the plant above the rigid one.
    pub peak_db: f64,
}

/// Why no notch is proposed.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum NoNotch {
    /// `[plant]` has no `[plant.load]`.
    Rigid,
    /// The resonance, Hz, is at or above [`MAX_NYQUIST_FRACTION`] of the Nyquist frequency, Hz.
    AboveNyquist {
        /// f_r, Hz.
        resonance_hz: f64,
        /// 1/(2T_s), Hz.
        nyquist_hz: f64,
    },
    /// The resonance lifts the plant by less than 3 dB.
    NoPeak {
        /// f_r, Hz.
        resonance_hz: f64,
        /// dB.
        peak_db: f64,
    },
}

impl std::fmt::Display for NoNotch {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            NoNotch::Rigid => write!(f, "the plant is rigid ([plant.load] absent): no resonance"),
            NoNotch::AboveNyquist { resonance_hz, nyquist_hz } => write!(
                f,
                "the resonance at {resonance_hz:.2} Hz is above {MAX_NYQUIST_FRACTION} × the Nyquist frequency {nyquist_hz:.2} Hz: a notch of the loop as it runs cannot reach it"
            ),
            NoNotch::NoPeak { resonance_hz, peak_db } => write!(
                f,
                "the resonance at {resonance_hz:.2} Hz lifts the plant only {peak_db:.2} dB above the rigid one (under 3 dB)"
            ),
        }
    }
}

/// The continuous two-mass plant seen from the motor at `s` (module documentation); the rigid
/// one without a load.
pub fn plant_response(plant: &Plant, dynamics: &PlantDynamics, s: Complex64) -> Complex64 {
    let (j, b) = (plant.inertia, plant.damping);
    match dynamics.load {
        None => 1.0 / (j * s * s + b * s),
        Some(l) => {
            let jm = j - l.inertia;
            let shaft = l.damping * s + l.stiffness;
            let load = l.inertia * s * s + shaft;
            load / ((jm * s * s + b * s) * load + shaft * l.inertia * s * s)
        }
    }
}

/// The notch for `[plant]`'s resonance at the loop period `period`, s, or why none.
pub fn propose_notch(
    plant: &Plant,
    dynamics: &PlantDynamics,
    period: f64,
) -> Result<NotchProposal, NoNotch> {
    let Some(l) = dynamics.load else {
        return Err(NoNotch::Rigid);
    };
    let jm = plant.inertia - l.inertia;
    let inv = 1.0 / jm + 1.0 / l.inertia;
    let wr = (l.stiffness * inv).sqrt();
    let zeta = l.damping * inv / (2.0 * wr);
    let fr = wr / (2.0 * PI);
    let nyquist = 0.5 / period;
    if fr >= MAX_NYQUIST_FRACTION * nyquist {
        return Err(NoNotch::AboveNyquist {
            resonance_hz: fr,
            nyquist_hz: nyquist,
        });
    }
    let s = Complex64::new(0.0, wr);
    let rigid = PlantDynamics {
        load: None,
        ..*dynamics
    };
    let peak_db = 20.0
        * (plant_response(plant, dynamics, s).norm() / plant_response(plant, &rigid, s).norm())
            .log10();
    if peak_db < -MIN_DEPTH_DB {
        return Err(NoNotch::NoPeak {
            resonance_hz: fr,
            peak_db,
        });
    }
    let depth_db = (-peak_db).clamp(MAX_DEPTH_DB, MIN_DEPTH_DB);
    // Below Nyquist with room for the band: the notch's width must stay under it.
    let width = (4.0 * zeta * fr)
        .max(MIN_RELATIVE_WIDTH * fr)
        .min(0.9 * (nyquist - fr) * 2.0)
        .min(0.9 * nyquist);
    Ok(NotchProposal {
        notch: Notch {
            frequency: fr,
            depth_db,
            width: Width::Hz(width),
        },
        resonance: wr,
        damping_ratio: zeta,
        peak_db,
    })
}
