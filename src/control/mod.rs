//! The mathematics of the paper: Grünwald–Letnikov operators, the three control laws, the ρ
//! tuning rule, frequency responses, continuous-time step responses and Matignon's stability test.
//!
//! Pure computation. Nothing here does I/O, reads a clock or logs; a law allocates only when it is
//! built, never in its step, so the real-time loop can call it.

pub mod design;
pub mod filter;
pub mod freq;
pub mod gains;
pub mod gate;
pub mod gl;
mod gl_tail;
pub mod law;
pub mod loop_input;
pub mod notch_rule;
mod numeric;
pub(crate) mod rules;
pub mod sampled;
pub mod stability;
pub mod step_response;
pub mod tuning;

pub use filter::{Filter, FilterError, FilterSpec};
pub use freq::{
    closed_loop, closed_loop_at, controller_at, controller_response, log_space, loop_figures,
    open_loop, plant_response, FreqError, LoopFigures,
};
pub use gains::{Criterion, Gains, LiveTuning, PiLambdaDMuGains, PidGains, PiiddGains, TuneSpec};
pub use gate::{gate, judge, GateRefusal, LoopTiming, LoopVerdict};
pub use gl::{gl_weights, scaled_gl_weights, Differintegrator, GlError};
pub use law::{Law, LawError};
pub use sampled::{SampledLoop, SampledReport};
pub use stability::{matignon, Region, Root, StabilityError, StabilityReport};
pub use step_response::{StepError, StepFigures, StepResponse};
