//! fracaxis: fractional-order (PII^½DD^½, PI^λD^μ) and PID position control of a servo axis over
//! CANopen, with the tools of Bruzzone, Baggetta & Fanghella (Appl. Sci. 2021) to choose and trust
//! the gains.
//!
//! Layers, from pure to I/O: [`control`] (the mathematics), [`plant`], [`trajectory`],
//! [`metrics`], [`sim`] (offline closed loop), [`identify`] (J, B, c from a recorded move), [`config`] (the TOML schema).
#![deny(missing_docs)]
// Unsafe code is allowed only in the modules that say why (the rt thread, the SocketCAN bus, the
// wait-free hand-offs and the SIMD dot products): each opts in with `#![allow(unsafe_code)]`.
#![deny(unsafe_code)]

pub mod axis;
pub mod bench;
pub mod bus;
pub mod canopen;
pub mod compare;
pub mod compose;
pub mod config;
pub mod control;
pub mod daemon;
pub mod drive;
pub mod identify;
pub mod limits;
pub mod metrics;
pub mod plant;
pub mod plot;
pub mod rotor;
pub mod rt;
pub mod servo;
pub mod sim;
pub mod trajectory;
pub mod units;
