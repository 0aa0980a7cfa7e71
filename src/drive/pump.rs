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

/// Wait until `clock` reads `at` by receiving, every event handed to the core at the time it
/// came (between the cycles of a non-RT procedure: enabling, a safe stop). The bus is the only
/// thing that waits: a simulated bus advances its clock instead of sleeping. Returns early only
/// when the interface fails (the core latched it).
pub fn idle_until<B: CanBus, C: FnMut() -> Duration>(
    bus: &mut B,
    host: &mut HostCore,
    clock: &mut C,
    at: Duration,
) {
    loop {
        let now = clock();
        if now >= at || deliver(bus, host, at - now, now) == Received::Failed {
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
///
/// A window expires only once the queue is empty at or after its deadline: a TPDO1 already
/// received when the host looks (late, say, because it was preempted while it waited) counts
/// as on time. It was sent after this cycle's SYNC — what came before the SYNC was drained in
/// [`begin`] — so it is taken as this SYNC's answer, whatever the host's own delay. A TPDO1
/// carries no cycle number: a drive that answers a period or more late has its answer taken
/// for a later cycle's, and a cycle whose own SYNC the drive dropped can then look answered
/// (tests/axis_sim_bench.rs holds the misses on late answers exactly).
pub fn await_feedback<B: CanBus, C: FnMut() -> Duration>(
    bus: &mut B,
    host: &mut HostCore,
    clock: &mut C,
) {
    loop {
        let t = clock();
        if host.next_deadline().is_some_and(|d| t >= d) {
            // The deadline has passed by the clock, but the thread may have been kept off the
            // CPU past it while the TPDO1 sat in the receive queue: take what is queued before
            // judging, so a frame is judged by when it came, not by when the host looked.
            drain(bus, host, t);
        }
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

#[cfg(test)]
mod tests {
    use super::*;
    use crate::bus::memory::MemoryHub;
    use crate::canopen::NodeId;
    use crate::drive::{tpdo1_mapping, DriveCore, DriveSettings, Feedback};

    fn host(timeout: Duration) -> HostCore {
        let settings = DriveSettings {
            node_id: NodeId::new(3).unwrap(),
            tpdo_timeout: timeout,
            ..DriveSettings::default()
        };
        HostCore::new(vec![DriveCore::new(settings)], NodeId::new(127).unwrap(), 0).unwrap()
    }

    fn tpdo1(statusword: u16, position: i32) -> crate::bus::CanFrame {
        let node = NodeId::new(3).unwrap();
        tpdo1_mapping()
            .pack(
                node.tpdo(1).unwrap(),
                &[u64::from(statusword), position as u32 as u64],
            )
            .unwrap()
    }

    /// The host looks only after the deadline (its clock jumped: it was off the CPU), but the
    /// TPDO1 had arrived in time: it is this cycle's feedback, not a miss.
    #[test]
    fn a_queued_tpdo1_is_on_time_however_late_the_host_looks() {
        let (mut bus, mut drive) = MemoryHub::pair(16);
        let mut h = host(Duration::from_micros(500));
        begin(&mut bus, &mut h, Duration::ZERO);
        drive.send(&tpdo1(0x0637, 1234)).unwrap();
        let mut late = || Duration::from_millis(3);
        await_feedback(&mut bus, &mut h, &mut late);
        match h.drive(0).feedback() {
            Some(Feedback::Fresh(r)) => assert_eq!(r.position, 1234),
            other => panic!("expected the queued TPDO1, got {other:?}"),
        }
    }

    /// Nothing queued when the deadline has passed: a miss, and the pump does not wait on.
    #[test]
    fn an_empty_queue_after_the_deadline_is_a_miss() {
        let (mut bus, _drive) = MemoryHub::pair(16);
        let mut h = host(Duration::from_micros(500));
        begin(&mut bus, &mut h, Duration::ZERO);
        let mut late = || Duration::from_millis(3);
        await_feedback(&mut bus, &mut h, &mut late);
        assert!(matches!(
            h.drive(0).feedback(),
            Some(Feedback::Missed { consecutive: 1 })
        ));
    }

    /// A TPDO1 that came before this cycle's SYNC is stale, even when the host looks late.
    #[test]
    fn a_tpdo1_from_before_the_sync_is_stale() {
        let (mut bus, mut drive) = MemoryHub::pair(16);
        let mut h = host(Duration::from_micros(500));
        drive.send(&tpdo1(0x0637, 99)).unwrap();
        begin(&mut bus, &mut h, Duration::ZERO);
        let mut late = || Duration::from_millis(3);
        await_feedback(&mut bus, &mut h, &mut late);
        assert!(matches!(
            h.drive(0).feedback(),
            Some(Feedback::Missed { .. })
        ));
        assert_eq!(h.drive(0).stale_tpdos(), 1);
    }
}
