//! The daemon's services around the real-time loop: the control socket, configuration reload
//! (SIGHUP), systemd notification and watchdog, move records and logging.
//!
//! Everything here runs on an ordinary tokio thread and reaches the loop only through the
//! [`crate::axis::service::Axis`] seam and a lock-free queue of trace samples. None of it may ever block, lock
//! against or allocate on behalf of the RT thread: a slow disk or a stuck client must cost the
//! services time, never the loop.

pub mod control_socket;
pub mod flight;
pub mod logging;
pub mod notify;
pub mod prediction;
pub mod protocol;
pub mod records;
pub mod reload;
pub mod run;
pub mod scope;
pub mod trial;
pub mod zero;
