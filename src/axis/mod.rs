//! The axes under closed-loop control: the real-time cycle of all of them ([`cycle`], each axis'
//! state and its transitions in `life`), the
//! services' handle on each ([`handle`]), joined by the wait-free rings of [`crate::rt::handoff`]
//! carrying the types of [`telemetry`]; the seam the services see ([`service`]: the [`Axis`]
//! trait, [`AxisSet`] of named axes) and the planning of identification moves ([`excitation`]).
//!
//! [`Axis`]: service::Axis
//! [`AxisSet`]: service::AxisSet
//!
//! The RT side decides nothing about configuration, logging or files; the services side never
//! touches the bus. What must be fast and safe happens in the cycle; what may be slow (records,
//! logs, the status the socket shows) happens on the services' thread from the telemetry.

pub mod cycle;
pub mod excitation;
pub mod handle;
mod life;
pub mod service;
pub mod telemetry;

pub use cycle::{AxisCycle, AxisParts, FaultPolicy};
pub use handle::AxisHandle;
pub use telemetry::{
    AxisEvent, AxisRequest, CycleRequest, CycleSample, MoveEnd, MoveSet, Retune, SetMove,
    Telemetry, MAX_AXES,
};
