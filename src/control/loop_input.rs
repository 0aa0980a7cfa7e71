//! What every analysis of a closed loop checks first: a physical plant and finite gains. One
//! check and one error, shared by the frequency responses, Matignon's test, the sampled loop and
//! the step responses. Pure computation.

use thiserror::Error;

use super::gains::Gains;
use crate::plant::Plant;

/// Why a loop cannot be analysed at all.
#[derive(Debug, Error, Clone, PartialEq)]
pub enum LoopInputError {
    /// J must be positive and finite, B non-negative and finite.
    #[error("the plant needs inertia > 0 and damping ≥ 0, both finite (got J = {inertia}, B = {damping})")]
    Plant {
        /// J
        inertia: f64,
        /// B
        damping: f64,
    },
    /// A gain is not finite.
    #[error("gain {name} = {value} is not finite")]
    Gain {
        /// the gain's name
        name: &'static str,
        /// its value
        value: f64,
    },
}

/// `Ok` if `p` is a physical plant and every gain of `g` is finite.
pub fn check(g: &Gains, p: &Plant) -> Result<(), LoopInputError> {
    if !(p.inertia.is_finite() && p.inertia > 0.0 && p.damping.is_finite() && p.damping >= 0.0) {
        return Err(LoopInputError::Plant {
            inertia: p.inertia,
            damping: p.damping,
        });
    }
    for (name, value) in g.named() {
        if !value.is_finite() {
            return Err(LoopInputError::Gain { name, value });
        }
    }
    Ok(())
}
