//! The rotor's event loop over a [`CanBus`] — one node, or several nodes sharing one bus — and
//! thread helpers for tests and benchmarks.
//!
//! [`run_nodes`] owns the clock: it passes `now` = time since its start to every node (one
//! origin for all, so the fault-injection times of every node are on the same clock), hands
//! every received frame to every node (each node filters its own COB-IDs; an NMT broadcast and a
//! SYNC reach them all), sends what the nodes return, and waits on the bus until the earliest
//! deadline of all nodes (at most [`MAX_WAIT`], so a stop request is seen promptly). TPDO
//! delays and every other timing come from the nodes; the loop adds none of its own. A frame
//! one node sends is not handed to the other nodes of the same loop (a bus endpoint does not
//! receive its own frames); no object of the rotor consumes another drive's frames. [`run_loop`]
//! is the same loop for one node.
//!
//! It logs (tracing) NMT and drive state changes and the EMCYs it sends, each naming its node;
//! it never panics on bus input. It decides nothing about which nodes exist or how they are
//! configured: that comes in as [`RotorSettings`] ([`check_nodes`] refuses sets that cannot
//! share a bus).

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use crate::bus::{BusEvent, BusIoError, CanBus};
use crate::canopen::cia402::Cia402State;
use crate::canopen::emcy::Emcy;
use crate::canopen::NmtState;

use super::{Outbox, RotorNode, RotorSettings, RotorStats, SettingsError};

/// The longest the loop waits on the bus before looking at the stop flag again.
pub const MAX_WAIT: Duration = Duration::from_millis(20);

/// Why a rotor loop ended with an error, or could not start.
#[derive(Debug, thiserror::Error)]
pub enum RunError {
    /// The settings were refused.
    #[error("virtual rotor settings: {0}")]
    Settings(#[from] SettingsError),
    /// The settings of one node of several were refused.
    #[error("virtual rotor node {node}: {source}")]
    NodeSettings {
        /// Its node ID.
        node: u8,
        /// Why.
        #[source]
        source: SettingsError,
    },
    /// No node to serve.
    #[error("virtual rotor: no node to serve")]
    NoNodes,
    /// Two nodes with one node ID.
    #[error("virtual rotor: node ID {0} is given twice; every node on the bus needs its own")]
    DuplicateNode(u8),
    /// Nodes with different nominal periods (they answer one SYNC).
    #[error(
        "virtual rotor: the nodes answer one SYNC, so their nominal periods must be equal: node \
         {first} has {first_period:?}, node {node} has {period:?}"
    )]
    PeriodMismatch {
        /// The first node.
        first: u8,
        /// Its period.
        first_period: Duration,
        /// The node that differs.
        node: u8,
        /// Its period.
        period: Duration,
    },
    /// The bus failed (a fatal interface error, not a bus error event).
    #[error("virtual rotor bus: {0}")]
    Bus(#[from] BusIoError),
    /// The loop thread panicked (a bug).
    #[error("virtual rotor thread panicked")]
    Panicked,
}

/// Can these nodes share one bus? At least one node, every node's settings valid, no node ID
/// twice, one nominal period for all.
pub fn check_nodes(settings: &[RotorSettings]) -> Result<(), RunError> {
    let Some(first) = settings.first() else {
        return Err(RunError::NoNodes);
    };
    for (k, s) in settings.iter().enumerate() {
        s.validate().map_err(|source| RunError::NodeSettings {
            node: s.node.get(),
            source,
        })?;
        if settings[..k].iter().any(|o| o.node == s.node) {
            return Err(RunError::DuplicateNode(s.node.get()));
        }
        if s.period != first.period {
            return Err(RunError::PeriodMismatch {
                first: first.node.get(),
                first_period: first.period,
                node: s.node.get(),
                period: s.period,
            });
        }
    }
    Ok(())
}

fn send_all<B: CanBus>(bus: &mut B, node: &RotorNode, out: &Outbox) -> Result<(), BusIoError> {
    for f in out {
        if let Some((_, e)) = Emcy::decode(f) {
            tracing::warn!(
                node = node.settings().node.get(),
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

/// Run all `nodes` on `bus` until `stop` is set (see the module docs). Their counters stay in
/// the nodes ([`RotorNode::stats`]).
pub fn run_nodes<B: CanBus>(
    bus: &mut B,
    nodes: &mut [RotorNode],
    stop: &AtomicBool,
) -> Result<(), BusIoError> {
    let origin = Instant::now();
    let mut last: Vec<(NmtState, Cia402State)> = nodes
        .iter()
        .map(|n| (n.nmt_state(), n.drive_state()))
        .collect();
    while !stop.load(Ordering::Relaxed) {
        let now = origin.elapsed();
        for node in nodes.iter_mut() {
            let out = node.poll(now);
            send_all(bus, node, &out)?;
        }
        let now = origin.elapsed();
        let wait = nodes
            .iter()
            .filter_map(RotorNode::next_deadline)
            .min()
            .map_or(MAX_WAIT, |d| d.saturating_sub(now).min(MAX_WAIT));
        match bus.recv(wait)? {
            Some(BusEvent::Frame(f)) => {
                for node in nodes.iter_mut() {
                    let out = node.on_frame(&f, origin.elapsed());
                    send_all(bus, node, &out)?;
                }
            }
            Some(BusEvent::Error(e)) => tracing::warn!(error = %e, "CAN bus error"),
            None => {}
        }
        for (node, last) in nodes.iter().zip(last.iter_mut()) {
            let now_state = (node.nmt_state(), node.drive_state());
            if now_state != *last {
                tracing::info!(
                    node = node.settings().node.get(),
                    nmt = ?now_state.0,
                    drive = ?now_state.1,
                    "state"
                );
                *last = now_state;
            }
        }
    }
    Ok(())
}

/// Run `node` on `bus` until `stop` is set: [`run_nodes`] for one node. Returns its counters.
pub fn run_loop<B: CanBus>(
    bus: &mut B,
    node: &mut RotorNode,
    stop: &AtomicBool,
) -> Result<RotorStats, BusIoError> {
    run_nodes(bus, std::slice::from_mut(node), stop)?;
    Ok(node.stats())
}

/// Several rotors on one bus in their own thread; stopped by [`stop`](Self::stop) or on drop.
#[derive(Debug)]
pub struct RotorsHandle {
    stop: Arc<AtomicBool>,
    thread: Option<JoinHandle<Result<Vec<RotorStats>, BusIoError>>>,
}

impl RotorsHandle {
    /// Stop the loop and wait for it; every node's counters in the order the nodes were given,
    /// or why it failed.
    pub fn stop(mut self) -> Result<Vec<RotorStats>, RunError> {
        self.join()
    }

    /// Has the loop ended (a bus failure)?
    pub fn is_finished(&self) -> bool {
        self.thread.as_ref().is_none_or(|t| t.is_finished())
    }

    fn join(&mut self) -> Result<Vec<RotorStats>, RunError> {
        self.stop.store(true, Ordering::Relaxed);
        match self.thread.take() {
            Some(t) => match t.join() {
                Ok(r) => r.map_err(RunError::Bus),
                Err(_) => Err(RunError::Panicked),
            },
            None => Ok(Vec::new()),
        }
    }
}

impl Drop for RotorsHandle {
    fn drop(&mut self) {
        let _ = self.join();
    }
}

/// A rotor running in its own thread; stopped by [`stop`](Self::stop) or on drop.
#[derive(Debug)]
pub struct RotorHandle(RotorsHandle);

impl RotorHandle {
    /// Stop the loop and wait for it; the node's counters, or why it failed.
    pub fn stop(self) -> Result<RotorStats, RunError> {
        Ok(self.0.stop()?.first().copied().unwrap_or_default())
    }

    /// Has the loop ended (a bus failure)?
    pub fn is_finished(&self) -> bool {
        self.0.is_finished()
    }
}

fn spawn_nodes<B: CanBus + Send + 'static>(
    mut bus: B,
    mut nodes: Vec<RotorNode>,
) -> Result<RotorsHandle, RunError> {
    let stop = Arc::new(AtomicBool::new(false));
    let flag = Arc::clone(&stop);
    let thread = std::thread::Builder::new()
        .name("virtual-rotor".into())
        .spawn(move || {
            run_nodes(&mut bus, &mut nodes, &flag)?;
            Ok(nodes.iter().map(RotorNode::stats).collect())
        })
        .map_err(|e| RunError::Bus(BusIoError::Io(e)))?;
    Ok(RotorsHandle {
        stop,
        thread: Some(thread),
    })
}

/// Start a rotor with `settings` on `bus` in a new thread (named `virtual-rotor`). It boots at
/// once (boot-up message) and runs until the handle is stopped or dropped.
pub fn spawn_on_bus<B: CanBus + Send + 'static>(
    bus: B,
    settings: RotorSettings,
) -> Result<RotorHandle, RunError> {
    let node = RotorNode::new(settings)?;
    Ok(RotorHandle(spawn_nodes(bus, vec![node])?))
}

/// Start one rotor per entry of `settings` on `bus`, all in one new thread (named
/// `virtual-rotor`, [`run_nodes`]). They boot at once (a boot-up message each, in the order
/// given) and run until the handle is stopped or dropped. The set is checked first
/// ([`check_nodes`]).
pub fn spawn_many_on_bus<B: CanBus + Send + 'static>(
    bus: B,
    settings: Vec<RotorSettings>,
) -> Result<RotorsHandle, RunError> {
    check_nodes(&settings)?;
    let nodes = settings
        .into_iter()
        .map(|s| {
            let node = s.node.get();
            RotorNode::new(s).map_err(|source| RunError::NodeSettings { node, source })
        })
        .collect::<Result<Vec<_>, _>>()?;
    spawn_nodes(bus, nodes)
}
