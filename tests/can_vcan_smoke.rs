//! Smoke tests of the real SocketCAN path: frames sent on a virtual CAN interface by one raw
//! socket arrive, intact, in order and filtered, at another.
//!
//! These tests need a CAN interface that is up (`vcan0`, or the one named by `FRACAXIS_CAN_IF`),
//! so they are ignored by a plain `cargo test` and run by `scripts/can-tests`, which runs every
//! test binary `tests/can_*.rs` with `--ignored` inside `scripts/with-vcan`. They only prove that
//! the kernel, the interface and the `socketcan` crate work together; fracaxis's own bus layer is
//! tested elsewhere.
//!
//! Tests in one binary run in parallel on the same interface and every socket sees every frame,
//! so each test uses its own CAN identifiers and filters its receiver to them. Timeouts are only
//! bounds against a hang (generous, because the VM's CPU is emulated); nothing asserts a time.

use std::io::ErrorKind;
use std::time::Duration;

use socketcan::{
    CanFilter, CanFrame, CanSocket, EmbeddedFrame, ExtendedId, Id, ShouldRetry, Socket,
    SocketOptions, StandardId,
};

/// Bound on any single wait for a frame that must arrive.
const ARRIVAL_TIMEOUT: Duration = Duration::from_secs(10);

/// The interface under test: `FRACAXIS_CAN_IF`, or `vcan0`.
fn iface() -> String {
    std::env::var("FRACAXIS_CAN_IF").unwrap_or_else(|_| "vcan0".to_string())
}

/// Opens a raw CAN socket on the interface under test, or fails with a message saying how to
/// get one.
fn open() -> CanSocket {
    let name = iface();
    CanSocket::open(&name).unwrap_or_else(|e| {
        panic!("cannot open CAN interface {name}: {e} (run these tests through scripts/can-tests)")
    })
}

/// A receiver that sees only frames whose identifier matches one of `filters`. A socket receives
/// everything from the moment it is opened, so frames of the other tests that arrived before the
/// filter was set are drained here; nothing of this test's own has been sent yet.
fn receiver(filters: &[CanFilter]) -> CanSocket {
    let rx = open();
    rx.set_filters(filters).expect("set CAN filters");
    while rx.read_frame_timeout(Duration::from_millis(20)).is_ok() {}
    rx
}

/// Reads the next data frame, failing on timeout or on any other kind of frame.
fn next_data(rx: &CanSocket) -> (Id, Vec<u8>) {
    match rx.read_frame_timeout(ARRIVAL_TIMEOUT) {
        Ok(CanFrame::Data(f)) => (f.id(), f.data().to_vec()),
        Ok(other) => panic!("expected a data frame, got {other:?}"),
        Err(e) => panic!("no frame within {ARRIVAL_TIMEOUT:?}: {e}"),
    }
}

/// Standard frame filter that matches exactly `id` (and never an extended frame).
fn exact_standard(id: u16) -> CanFilter {
    CanFilter::new(
        u32::from(id),
        libc::CAN_SFF_MASK | libc::CAN_EFF_FLAG | libc::CAN_RTR_FLAG,
    )
}

#[test]
#[ignore = "needs vcan0: run through scripts/with-vcan"]
fn can_standard_frame_round_trip() {
    const ID: u16 = 0x321;
    let rx = receiver(&[exact_standard(ID)]);
    let tx = open();
    let payload = [0x01, 0x23, 0x45, 0x67, 0x89, 0xab, 0xcd, 0xef];
    let id = StandardId::new(ID).expect("11-bit id");
    let frame = CanFrame::new(id, &payload).expect("8-byte frame");
    tx.write_frame(&frame).expect("send frame");

    let (got_id, got_data) = next_data(&rx);
    assert_eq!(got_id, Id::Standard(id));
    assert_eq!(got_data, payload);

    // A short frame keeps its length: CANopen relies on the DLC (e.g. a 2-byte RPDO).
    let short = CanFrame::new(id, &[0xfe, 0x7f]).expect("2-byte frame");
    tx.write_frame(&short).expect("send short frame");
    let (got_id, got_data) = next_data(&rx);
    assert_eq!(got_id, Id::Standard(id));
    assert_eq!(got_data, [0xfe, 0x7f]);
}

#[test]
#[ignore = "needs vcan0: run through scripts/with-vcan"]
fn can_id_filter_passes_only_matching_frames() {
    const WANTED: u16 = 0x2a0;
    let rx = receiver(&[exact_standard(WANTED)]);
    let tx = open();
    // Sent in this order on one socket, so the receiver would see them in this order: the first
    // frame it gets must be the wanted one, which proves the three before it were dropped.
    let near_miss = StandardId::new(WANTED + 1).expect("11-bit id");
    let other = StandardId::new(0x0a0).expect("11-bit id");
    let same_bits_extended = ExtendedId::new(u32::from(WANTED)).expect("29-bit id");
    let wanted = StandardId::new(WANTED).expect("11-bit id");
    for (id, data) in [
        (Id::Standard(near_miss), [1u8]),
        (Id::Standard(other), [2]),
        (Id::Extended(same_bits_extended), [3]),
        (Id::Standard(wanted), [4]),
    ] {
        let frame = CanFrame::new(id, &data).expect("1-byte frame");
        tx.write_frame(&frame).expect("send frame");
    }

    let (got_id, got_data) = next_data(&rx);
    assert_eq!(got_id, Id::Standard(wanted));
    assert_eq!(got_data, [4]);

    // Nothing else may be queued behind it. (`read_frame_timeout` reports its own timeout as
    // `ErrorKind::TimedOut`, which `should_retry` does not recognise; a socket read timeout gives
    // `WouldBlock`, which it does.)
    let rest = rx.read_frame_timeout(Duration::from_millis(300));
    assert!(
        matches!(&rest, Err(e) if e.kind() == ErrorKind::TimedOut || e.should_retry()),
        "a filtered-out frame got through: {rest:?}"
    );
}

#[test]
#[ignore = "needs vcan0: run through scripts/with-vcan"]
fn can_extended_burst_arrives_complete_and_in_order() {
    const BASE: u32 = 0x1abc_de00;
    const COUNT: u32 = 64;
    // Match BASE..BASE+0xff, extended frames only.
    let rx = receiver(&[CanFilter::new(
        BASE | libc::CAN_EFF_FLAG,
        (libc::CAN_EFF_MASK & !0xff) | libc::CAN_EFF_FLAG | libc::CAN_RTR_FLAG,
    )]);
    let tx = open();
    for k in 0..COUNT {
        let id = ExtendedId::new(BASE + k).expect("29-bit id");
        let frame = CanFrame::new(id, &k.to_le_bytes()).expect("4-byte frame");
        tx.write_frame_insist(&frame).expect("send frame");
    }
    for k in 0..COUNT {
        let (got_id, got_data) = next_data(&rx);
        let want = ExtendedId::new(BASE + k).expect("29-bit id");
        assert_eq!(got_id, Id::Extended(want), "frame {k} out of order");
        assert_eq!(got_data, k.to_le_bytes(), "frame {k} payload");
    }
}
