//! The rotor's event loop over a [`CanBus`], and a thread helper for tests and benchmarks.
//!
//! [`run_loop`] owns the clock: it passes `now` = time since its start to the node, waits on
//! the bus until the node's next deadline (at most [`MAX_WAIT`], so a stop request is seen
//! promptly), and sends what the node returns. TPDO delays and every other timing come from
//! the node; the loop adds none of its own. It logs (tracing) NMT and drive state changes and
//! the EMCYs it sends; it never panics on bus input.

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use crate::bus::{BusEvent, BusIoError, CanBus};
use crate::canopen::emcy::Emcy;

use super::{Outbox, RotorNode, RotorSettings, RotorStats, SettingsError};

/// The longest the loop waits on the bus before looking at the stop flag again.
pub const MAX_WAIT: Duration = Duration::from_millis(20);

/// Why a rotor loop ended with an error.
#[derive(Debug, thiserror::Error)]
pub enum RunError {
    /// The settings were refused.
    #[error("virtual rotor settings: {0}")]
    Settings(#[from] SettingsError),
    /// The bus failed (a fatal interface error, not a bus error event).
    #[error("virtual rotor bus: {0}")]
    Bus(#[from] BusIoError),
    /// The loop thread panicked (a bug).
    #[error("virtual rotor thread panicked")]
    Panicked,
}

fn send_all<B: CanBus>(bus: &mut B, node: &RotorNode, out: &Outbox) -> Result<(), BusIoError> {
    for f in out {
        if let Some((_, e)) = Emcy::decode(f) {
            tracing::warn!(
                code = format_args!("{:#06x}", e.code),
                register = format_args!("{:#04x}", e.register),
                detail = e.manufacturer[0],
                drive = ?node.drive_state(),
                "EMCY sent"
            );
        }
        match bus.send(f) {
            Ok(()) => {}
            // A full transmit queue loses this frame, as on a real controller; go on.
            Err(BusIoError::Rejected(why)) => tracing::warn!(id = f.id, why, "frame not sent"),
            Err(BusIoError::Io(e)) if e.raw_os_error() == Some(libc::ENOBUFS) => {
                tracing::warn!(id = f.id, "transmit queue full, frame lost")
            }
            Err(e) => return Err(e),
        }
    }
    Ok(())
}

/// Run `node` on `bus` until `stop` is set. Returns the node's counters.
pub fn run_loop<B: CanBus>(
    bus: &mut B,
    node: &mut RotorNode,
    stop: &AtomicBool,
) -> Result<RotorStats, BusIoError> {
    let origin = Instant::now();
    let mut last = (node.nmt_state(), node.drive_state());
    while !stop.load(Ordering::Relaxed) {
        let now = origin.elapsed();
        let out = node.poll(now);
        send_all(bus, node, &out)?;
        let now = origin.elapsed();
        let wait = node
            .next_deadline()
            .map_or(MAX_WAIT, |d| d.saturating_sub(now).min(MAX_WAIT));
        match bus.recv(wait)? {
            Some(BusEvent::Frame(f)) => {
                let out = node.on_frame(&f, origin.elapsed());
                send_all(bus, node, &out)?;
            }
            Some(BusEvent::Error(e)) => tracing::warn!(error = %e, "CAN bus error"),
            None => {}
        }
        let now_state = (node.nmt_state(), node.drive_state());
        if now_state != last {
            tracing::info!(nmt = ?now_state.0, drive = ?now_state.1, "state");
            last = now_state;
        }
    }
    Ok(node.stats())
}

/// A rotor running in its own thread; stopped by [`stop`](Self::stop) or on drop.
#[derive(Debug)]
pub struct RotorHandle {
    stop: Arc<AtomicBool>,
    thread: Option<JoinHandle<Result<RotorStats, BusIoError>>>,
}

impl RotorHandle {
    /// Stop the loop and wait for it; the node's counters, or why it failed.
    pub fn stop(mut self) -> Result<RotorStats, RunError> {
        self.join()
    }

    /// Has the loop ended (a bus failure)?
    pub fn is_finished(&self) -> bool {
        self.thread.as_ref().is_none_or(|t| t.is_finished())
    }

    fn join(&mut self) -> Result<RotorStats, RunError> {
        self.stop.store(true, Ordering::Relaxed);
        match self.thread.take() {
            Some(t) => match t.join() {
                Ok(r) => r.map_err(RunError::Bus),
                Err(_) => Err(RunError::Panicked),
            },
            None => Ok(RotorStats::default()),
        }
    }
}

impl Drop for RotorHandle {
    fn drop(&mut self) {
        let _ = self.join();
    }
}

/// Start a rotor with `settings` on `bus` in a new thread (named `virtual-rotor`). It boots at
/// once (boot-up message) and runs until the handle is stopped or dropped.
pub fn spawn_on_bus<B: CanBus + Send + 'static>(
    mut bus: B,
    settings: RotorSettings,
) -> Result<RotorHandle, RunError> {
    let mut node = RotorNode::new(settings)?;
    let stop = Arc::new(AtomicBool::new(false));
    let flag = Arc::clone(&stop);
    let thread = std::thread::Builder::new()
        .name("virtual-rotor".into())
        .spawn(move || run_loop(&mut bus, &mut node, &flag))
        .map_err(|e| RunError::Bus(BusIoError::Io(e)))?;
    Ok(RotorHandle {
        stop,
        thread: Some(thread),
    })
}
