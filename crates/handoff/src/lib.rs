//! Lock-free, allocation-free hand-offs between fracaxis' real-time thread and the rest of the
//! process (re-exported by the daemon as `fracaxis::rt::handoff`).
//!
//! * [`mailbox`] — a single-producer/single-consumer *latest-value* mailbox (a triple buffer): the
//!   non-RT side publishes new parameters (gains, a move command); the RT thread picks up the most
//!   recent one at the start of a cycle. Both sides are wait-free: a publish is one copy and one
//!   atomic swap, a read one load (and a swap when something new arrived). Intermediate values the
//!   reader never saw are overwritten, which is what a set-point or a gain set wants.
//! * [`event_queue`] — a single-producer/single-consumer bounded FIFO for events from the RT thread
//!   to the non-RT side (overruns, faults seen by the cycle). Pushing onto a full queue drops the
//!   event and counts it, it never blocks; both ends are wait-free.
//!
//! Both carry `T: Copy + Send` by value, so nothing is allocated or freed after construction and no
//! destructor runs on the RT side. Each channel is split into two halves that are `Send` but not
//! `Clone`, which is what makes the single-producer / single-consumer contract hold by
//! construction.
//!
//! What this crate must not do: lock, allocate after construction, log, or make a system call;
//! nor name `std::sync` or `std::cell` outside its `sync` shim, which gives the standard library's
//! atomics, `Arc` and `UnsafeCell`, or loom's model-checked ones under `--cfg fracaxis_loom`, so
//! that `scripts/loom` checks these very hand-offs (the `loom_tests` of each module). Its one
//! dependency is crossbeam-utils (`CachePadded`; loom too under that cfg): the flag, passed to
//! every crate through RUSTFLAGS, then rebuilds this crate, it and loom alone. What the events mean (`fracaxis::rt::RtEvent`) is the
//! daemon's, not this crate's.
#![deny(missing_docs)]
// Unsafe code is allowed only in the two channels, whose slots are written by one thread and read
// by another under the atomics' protocol; each opts in with `#![allow(unsafe_code)]`.
#![deny(unsafe_code)]

mod event_queue;
mod mailbox;
mod sync;

pub use event_queue::{event_queue, EventReceiver, EventSender};
pub use mailbox::{mailbox, MailboxReader, MailboxWriter};
