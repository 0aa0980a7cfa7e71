//! SocketCAN integration tests on a real `vcan0` (ignored by default: this needs a kernel with
//! CAN and `ip link add dev vcan0 type vcan && ip link set up vcan0`).
//! Run through the VM harness: `scripts/with-vcan cargo test --test can_socketcan -- --ignored`.
//! The non-ignored test checks the error path on any kernel.

use std::time::Duration;

use fracaxis::bus::socketcan::SocketCanBus;
use fracaxis::bus::{BusEvent, BusIoError, CanBus, IdFilter};
use fracaxis::canopen::CanFrame;

const IFACE: &str = "vcan0";

fn open() -> SocketCanBus {
    SocketCanBus::open(IFACE).unwrap_or_else(|e| panic!("open {IFACE}: {e}"))
}

fn frame(id: u16, data: &[u8]) -> CanFrame {
    CanFrame::new(id, data).unwrap()
}

fn recv_frame(bus: &mut SocketCanBus) -> Option<CanFrame> {
    match bus.recv(Duration::from_secs(2)).unwrap() {
        Some(BusEvent::Frame(f)) => Some(f),
        Some(BusEvent::Error(e)) => panic!("unexpected bus error on vcan: {e}"),
        None => None,
    }
}

#[test]
fn open_fails_clearly_without_can_or_interface() {
    match SocketCanBus::open("nosuchcan9") {
        Ok(_) => panic!("nosuchcan9 should not exist"),
        Err(BusIoError::NoKernelSupport) => {}
        Err(BusIoError::Open { iface, .. }) => assert_eq!(iface, "nosuchcan9"),
        Err(e) => panic!("unexpected error: {e}"),
    }
}

#[test]
#[ignore = "needs vcan0: run through scripts/with-vcan"]
fn send_and_receive_between_two_sockets() {
    // Tests run in parallel threads on the one vcan0: each listens only for its own identifiers.
    let ids = [0x605, 0x080, 0x28A];
    let own: Vec<IdFilter> = ids.iter().map(|&i| IdFilter::exact(i)).collect();
    let mut a = open();
    let mut b = open();
    a.set_filters(&own).unwrap();
    b.set_filters(&own).unwrap();
    let sent = [
        frame(ids[0], &[0x40, 0x00, 0x10, 0x00, 0, 0, 0, 0]),
        frame(ids[1], &[]),
        frame(ids[2], &[1, 2, 3]),
    ];
    for f in &sent {
        a.send(f).unwrap();
    }
    for f in &sent {
        assert_eq!(recv_frame(&mut b).as_ref(), Some(f));
    }
    // A socket does not receive its own frames by default.
    assert_eq!(a.recv(Duration::from_millis(50)).unwrap(), None);
}

#[test]
#[ignore = "needs vcan0: run through scripts/with-vcan"]
fn filters_select_identifiers() {
    let mut tx = open();
    let mut rx = open();
    rx.set_filters(&[
        IdFilter::exact(0x585),
        IdFilter {
            id: 0x180,
            mask: 0x780,
        },
    ])
    .unwrap();
    for id in [0x585u16, 0x586, 0x183, 0x203, 0x1FF] {
        tx.send(&frame(id, &[id as u8])).unwrap();
    }
    let got: Vec<u16> = std::iter::from_fn(|| match rx.recv(Duration::from_millis(200)).unwrap() {
        Some(BusEvent::Frame(f)) => Some(f.id),
        _ => None,
    })
    .collect();
    assert_eq!(got, [0x585, 0x183, 0x1FF]);
    rx.set_filters(&[]).unwrap();
    tx.send(&frame(0x585, &[])).unwrap();
    assert_eq!(rx.recv(Duration::from_millis(100)).unwrap(), None);
}

#[test]
#[ignore = "needs vcan0: run through scripts/with-vcan"]
fn receive_times_out() {
    let mut a = open();
    a.set_filters(&[IdFilter::exact(0x7FE)]).unwrap();
    let t0 = std::time::Instant::now();
    assert_eq!(a.recv(Duration::from_millis(100)).unwrap(), None);
    // Only that it waited at all (no timing assertion beyond "not instantly").
    assert!(t0.elapsed() >= Duration::from_millis(50));
    assert_eq!(a.recv(Duration::ZERO).unwrap(), None);
}

#[test]
#[ignore = "needs vcan0: run through scripts/with-vcan"]
fn a_frame_queued_before_set_filters_is_not_delivered() {
    // A socket accepts everything until its filters are set; what it queued meanwhile must not
    // slip past them (the kernel filters only what arrives after the call).
    let mut tx = open();
    let mut rx = open();
    let (kept, other) = (0x70B, 0x70C);
    tx.send(&frame(other, &[1])).unwrap();
    tx.send(&frame(kept, &[2])).unwrap();
    // Both are in rx's queue now (vcan delivers on send); the filter then admits only `kept`.
    rx.set_filters(&[IdFilter::exact(kept)]).unwrap();
    assert_eq!(recv_frame(&mut rx), Some(frame(kept, &[2])));
    tx.send(&frame(other, &[3])).unwrap();
    assert_eq!(rx.recv(Duration::from_millis(100)).unwrap(), None);
}
