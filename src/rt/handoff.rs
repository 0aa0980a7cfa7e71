//! The hand-offs between the real-time thread and the rest of the process, and the events the RT
//! thread reports through them.
//!
//! The channels themselves — [`mailbox`], a latest-value mailbox into the RT thread, and
//! [`event_queue`], a bounded event queue out of it, both wait-free and allocation-free after
//! construction — live in the workspace crate `fracaxis-handoff` (crates/handoff), re-exported
//! here so the rest of the code names them by this path. They are a crate of their own so that
//! `scripts/loom` builds only them (and loom) under `--cfg fracaxis_loom`, not the daemon and its
//! dependencies.
//!
//! What this module must not do: hold channel code of its own (the unsafe protocol and its model
//! checks are in the crate), or give the events anything but plain `Copy` data: no `String`s, so
//! the RT side never allocates or frees.

pub use fracaxis_handoff::{
    event_queue, mailbox, EventReceiver, EventSender, MailboxReader, MailboxWriter,
};

/// An event the RT thread machinery reports to the non-RT side. Plain data, `Copy`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
#[serde(tag = "event", rename_all = "snake_case")]
pub enum RtEvent {
    /// A cycle did not finish before the following deadline, or began with skipped phases.
    Overrun {
        /// Index of the cycle (0-based).
        cycle: u64,
        /// Its wake-up latency, ns.
        latency_ns: u64,
        /// Its compute time, ns.
        compute_ns: u64,
        /// Deadlines skipped before it began.
        missed_phases: u64,
    },
}
