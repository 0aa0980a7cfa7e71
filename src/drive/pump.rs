//! The thin pump between a [`CanBus`] and a [`HostCore`]: it moves frames, and waits on the bus
//! no longer than the core's next deadline. Every rule is the core's; the pump has none of its
//! own beyond "drain what is queued" and "stop waiting when nobody waits".
//!
//! Real-time safe: no allocation, no lock, no log; the system calls are the bus' send and receive.

use std::time::Duration;

use super::fault::IoFailure;
use super::HostCore;
use crate::bus::{BusEvent, CanBus};

/// Frames taken off the queue in one drain at most: a babbling bus cannot hold the cycle.
pub const DRAIN_LIMIT: usize = 64;

/// Send every frame the core has queued.
pub fn flush<B: CanBus>(bus: &mut B, host: &mut HostCore) {
    while let Some((f, from)) = host.next_transmit() {
        if let Err(e) = bus.send(&f) {
            host.on_send_failure(from, IoFailure::from_bus(&e));
        }
    }
}

/// What one receive gave.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Received {
    Event,
    Nothing,
    /// The interface failed (the core latched it): stop receiving this cycle.
    Failed,
}

/// Hand one received event to the core.
fn deliver<B: CanBus>(
    bus: &mut B,
    host: &mut HostCore,
    timeout: Duration,
    now: Duration,
) -> Received {
    match bus.recv(timeout) {
        Err(e) => {
            host.on_receive_failure(IoFailure::from_bus(&e));
            Received::Failed
        }
        Ok(None) => Received::Nothing,
        Ok(Some(BusEvent::Error(e))) => {
            host.on_bus_error(e);
            Received::Event
        }
        Ok(Some(BusEvent::Frame(f))) => {
            host.on_frame(&f, now);
            Received::Event
        }
    }
}

/// Take what is queued now (at most [`DRAIN_LIMIT`] events) without waiting.
pub fn drain<B: CanBus>(bus: &mut B, host: &mut HostCore, now: Duration) {
    for _ in 0..DRAIN_LIMIT {
        if deliver(bus, host, Duration::ZERO, now) != Received::Event {
            return;
        }
    }
}

/// One cycle's exchange up to the laws, at `now`: drain what arrived before this SYNC (a TPDO1
/// among it is stale), begin the cycle and send SYNC, then receive until every drive has its
/// TPDO1 or its deadline passed (reading `clock`), drain what queued behind, and close the
/// feedback phase. Afterwards each drive's [`super::DriveCore::feedback`] tells what came.
pub fn exchange<B: CanBus, C: FnMut() -> Duration>(
    bus: &mut B,
    host: &mut HostCore,
    now: Duration,
    mut clock: C,
) {
    begin(bus, host, now);
    await_feedback(bus, host, &mut clock);
}

/// The first half of [`exchange`]: drain what arrived before this SYNC, begin the cycle, send.
pub fn begin<B: CanBus>(bus: &mut B, host: &mut HostCore, now: Duration) {
    drain(bus, host, now);
    host.begin_cycle(now);
    flush(bus, host);
}

/// The second half of [`exchange`]: receive until no drive awaits its TPDO1, drain what queued
/// behind, close the feedback phase.
pub fn await_feedback<B: CanBus, C: FnMut() -> Duration>(
    bus: &mut B,
    host: &mut HostCore,
    clock: &mut C,
) {
    loop {
        let t = clock();
        host.poll(t);
        let Some(deadline) = host.next_deadline() else {
            break;
        };
        if deliver(bus, host, deadline.saturating_sub(t), t) == Received::Failed {
            break;
        }
    }
    // Frames queued behind the last TPDO1 (a newer TPDO, an EMCY) belong to this cycle too.
    drain(bus, host, clock());
    host.end_feedback(clock());
}
