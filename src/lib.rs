//! fracaxis: fractional-order (PII^½DD^½, PI^λD^μ) and PID position control of a servo axis over
//! CANopen, with the tools of Bruzzone, Baggetta & Fanghella, *Fractional-Order PI^{1/2}DD^{1/2}
//! Control: Theoretical Aspects and Application to a Mechatronic Axis*, Appl. Sci. 2021, 11, 3631
//! (doi:10.3390/app11083631) to choose and trust the gains.
//!
//! # The library's surface
//!
//! What a user of the library is meant to use is re-exported here, at the crate root:
//!
//! - **Laws and gains**: [`Law`] (one `step(error) -> torque` per period, no allocation once built),
//!   [`Gains`] with [`PidGains`], [`PiiddGains`], [`PiLambdaDMuGains`]; the Grünwald–Letnikov
//!   weights [`gl_weights`] and the fixed-memory [`Differintegrator`].
//! - **Tuning and design**: the ρ rule ([`tune`], [`tune_detailed`], [`rho_max`], [`pid_corners`],
//!   [`piidd_corners`], with [`TuneSpec`] and [`Criterion`] C_H / C_L); a PID placed on the sampled
//!   loop ([`design_pid`], [`DesignSpec`]); the fair comparison of the laws is [`compare`].
//! - **Analysis**: frequency responses and margins ([`loop_figures`], [`controller_response`],
//!   [`open_loop`], [`closed_loop`]), Matignon's test ([`matignon`]), the loop as it runs
//!   ([`SampledLoop`]), continuous-time step responses ([`StepResponse`]) and **the gain gate** the
//!   daemon applies at start and on every reload ([`gate()`], [`judge`], [`LoopTiming`]).
//! - **Plant, references, simulation, metrics**: [`Plant`] (J θ'' + B θ' = M, exact zero-order
//!   hold), [`Trapezoid`] and [`Profile`], [`simulate`] / [`simulate_batch`] with [`SimSpec`]
//!   (the paper's discrete-time simulation), [`Metrics`] (e_max, e_mean, M_max, E_c).
//! - **Identification**: [`identify()`] fits J, B (and Coulomb c) to a move [`Record`].
//! - **Configuration**: [`Config`] (one axis) and [`AxesConfig`] (every `[[axis]]` of a file),
//!   errors as [`ConfigError`] naming the file, line and key.
//! - **The bus and bring-up**: the [`CanBus`] trait with [`CanFrame`]; [`SocketCanBus`] and the
//!   in-memory [`MemoryHub`]; [`bring_up`] with [`AxisPlan`] and [`LoopPlan`] (the composition
//!   root: every drive brought up on one bus and the real-time cycle built, as `fracaxis run` does);
//!   [`DriveSettings`]; the virtual rotor's [`RotorSettings`] and [`spawn_many_on_bus`] to stand
//!   in for the drives.
//!
//! `examples/loopback_axis.rs` closes two loops on the in-memory bus with these.
//!
//! # Map of the modules
//!
//! Pure computation (no I/O, no clock, no log):
//!
//! - [`control`] — the mathematics: GL operators, the three laws, the ρ rule, frequency and step
//!   responses, Matignon, the sampled loop, the gain gate, PID design.
//! - [`plant`] — the axis model and its exact zero-order-hold step; friction and the real-world
//!   axis of the virtual rotor (current loop, compliant load, encoder).
//! - [`trajectory`] — references: trapezoid, triangle, the identification multisine.
//! - [`metrics`] — e_max, e_mean, M_max, E_c of a move.
//! - [`sim`] — the discrete-time closed-loop simulation (ideal, as driven, batched).
//! - [`identify`](mod@identify) — J, B, c from a move record by output error.
//! - [`compare`] — every law tuned under the same limits (differential evolution + Nelder–Mead).
//! - [`units`] — counts ↔ rad, N·m ↔ per mille: the only place CANopen units exist.
//! - [`limits`] — the host torque limit in force and the soft travel limits.
//! - [`servo`] — one period's computation (counts → rad → error → law → per mille) and its
//!   supervision (following error, encoder jump, travel limits).
//! - [`canopen`] — a sans-I/O CiA 301/402 subset for both ends of the link.
//! - [`config`] — the TOML schema, its validation, `[[axis]]` merging.
//! - [`plot`] — the SVG figures (time histories, Bode diagrams, the σ-plane map).
//!
//! The bus, the drives and the loop:
//!
//! - [`bus`] — the [`CanBus`] trait, SocketCAN, the in-memory bus, the bus-load estimate.
//! - [`drive`] — the host side of CiA 402 drives: sans-I/O cores, bring-up, cyclic exchange,
//!   homing, faults.
//! - [`compose`] — the composition root used by `run`, `bench` and the test rigs alike.
//!
//! # For the binaries and the tests
//!
//! These are public so that the `fracaxis` and `virtual-rotor` binaries, `sim/`, the benches and
//! the integration tests can reach them; they are the daemon's and the stand-in drive's
//! internals, not an interface meant for other programs, and may change with them:
//!
//! - [`axis`] — the real-time cycle of N axes on one bus and the services' handle on each.
//! - [`rt`] — the `SCHED_FIFO` periodic thread, its timer, histograms and wait-free hand-offs.
//! - [`daemon`] — `fracaxis run`'s services: control socket, reload review, sd_notify, records,
//!   logging, the axes' zeros.
//! - [`rotor`] — the virtual rotor's node (a sans-I/O CiA 402 drive with the exact plant).
//! - [`bench`](mod@bench) — the hardware-free loop of `fracaxis bench`.
//! - [`doctor`] — `fracaxis doctor`: the machine's fitness for the configured loop, read from
//!   `/proc` and `/sys` (and `ip`), with a short measurement of the loop's timer.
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
pub mod doctor;
pub mod drive;
pub mod frf;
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

pub use bus::memory::MemoryHub;
pub use bus::socketcan::SocketCanBus;
pub use bus::{BusError, CanBus, CanFrame};
pub use compose::{bring_up, Assembly, AxisPlan, ComposeError, LoopPlan};
pub use config::{AxesConfig, Config, ConfigError};
pub use control::design::{design_pid, DesignError, DesignSpec, Designed};
pub use control::tuning::{
    pid_corners, piidd_corners, rho_max, tune, tune_detailed, Tuned, TuningError,
};
pub use control::{
    closed_loop, controller_response, gate, gl_weights, judge, loop_figures, matignon, open_loop,
    Criterion, Differintegrator, Gains, GateRefusal, Law, LawError, LoopFigures, LoopTiming,
    LoopVerdict, PiLambdaDMuGains, PidGains, PiiddGains, SampledLoop, SampledReport,
    StabilityReport, StepFigures, StepResponse, TuneSpec,
};
pub use drive::DriveSettings;
pub use identify::{identify, Identified, IdentifyError, IdentifyOptions, Record};
pub use metrics::Metrics;
pub use plant::Plant;
pub use rotor::{spawn_many_on_bus, RotorSettings};
pub use sim::{simulate, simulate_batch, SimError, SimRun, SimSpec};
pub use trajectory::{Profile, Trapezoid};
