//! The mathematics of the paper: Grünwald–Letnikov operators, the three control laws, the ρ
//! tuning rule, frequency responses and Matignon's stability test.
//!
//! Pure computation. Nothing here does I/O, reads a clock or logs; a law allocates only when it is
//! built, never in its step, so the real-time loop can call it.

pub mod gains;

pub use gains::{Criterion, Gains, PiLambdaDMuGains, PidGains, PiiddGains, TuneSpec};
pub mod tuning;
