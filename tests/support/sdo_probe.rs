//! An SDO client on the host's side of a bus, for tests that read objects back from the drive
//! after the driver wrote them: frames other than the answer (TPDOs, heartbeats) are skipped.
#![allow(dead_code)]

use std::time::{Duration, Instant};

use fracaxis::bus::{BusEvent, CanBus};
use fracaxis::canopen::{NodeId, SdoAbort, SdoBytes, SdoClient, SdoOutcome};

fn transfer<B: CanBus>(
    bus: &mut B,
    client: &mut SdoClient,
    first: fracaxis::canopen::CanFrame,
) -> Result<SdoBytes, SdoAbort> {
    let t0 = Instant::now();
    bus.send(&first).expect("send SDO request");
    loop {
        let now = t0.elapsed();
        assert!(now < Duration::from_secs(5), "no SDO answer");
        let Ok(Some(BusEvent::Frame(f))) = bus.recv(Duration::from_millis(20)) else {
            continue;
        };
        let step = client.on_frame(&f, now);
        if let Some(s) = step.send {
            bus.send(&s).expect("send SDO segment");
        }
        match step.outcome {
            Some(SdoOutcome::Uploaded { data, .. }) => return Ok(data),
            Some(SdoOutcome::Downloaded { .. }) => return Ok(SdoBytes::default()),
            Some(SdoOutcome::Aborted { abort, .. }) => return Err(abort),
            None => {}
        }
    }
}

/// Upload `index:sub` from `node`.
pub fn read<B: CanBus>(
    bus: &mut B,
    node: NodeId,
    index: u16,
    sub: u8,
) -> Result<SdoBytes, SdoAbort> {
    let mut c = SdoClient::new(node, Duration::from_secs(1));
    let first = c
        .start_upload(index, sub, Duration::ZERO)
        .expect("idle client");
    transfer(bus, &mut c, first)
}

/// Download `data` to `index:sub` of `node` (expedited up to 4 bytes, else segmented).
pub fn write<B: CanBus>(
    bus: &mut B,
    node: NodeId,
    index: u16,
    sub: u8,
    data: &[u8],
) -> Result<(), SdoAbort> {
    let mut c = SdoClient::new(node, Duration::from_secs(1));
    let first = c
        .start_download(index, sub, data, Duration::ZERO)
        .expect("idle client");
    transfer(bus, &mut c, first).map(|_| ())
}
