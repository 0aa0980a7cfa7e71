//! One axis under closed-loop control: the real-time cycle ([`cycle`]) and the services' handle on
//! it ([`handle`]), joined by the wait-free rings of [`crate::rt::handoff`] carrying the types of
//! [`telemetry`].
//!
//! The RT side decides nothing about configuration, logging or files; the services side never
//! touches the bus. What must be fast and safe happens in the cycle; what may be slow (records,
//! logs, the status the socket shows) happens on the services' thread from the telemetry.

pub mod cycle;
pub mod handle;
pub mod telemetry;

pub use cycle::{monotonic, AxisCycle};
pub use handle::AxisHandle;
pub use telemetry::{AxisEvent, AxisRequest, CycleSample, MoveEnd, Telemetry};
