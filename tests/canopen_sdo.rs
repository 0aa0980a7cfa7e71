//! SDO client against SDO server, without a bus and over the in-memory bus: expedited and
//! segmented transfers both ways, every abort path, timeouts. Expected frame bytes are typed
//! from CiA 301 §7.2.4.3, not taken from the code.

use std::time::Duration;

use fracaxis::bus::memory::MemoryHub;
use fracaxis::bus::{BusEvent, CanBus};
use fracaxis::canopen::*;

const NODE: u8 = 5;
const NAME: &str = "fracaxis virtual rotor, CiA 402 torque drive";

fn node() -> NodeId {
    NodeId::new(NODE).unwrap()
}

fn ms(v: u64) -> Duration {
    Duration::from_millis(v)
}

/// A dictionary with one object of each kind used below.
fn dictionary() -> Dictionary {
    let mut d = Dictionary::new();
    d.insert_value(0x1000, 0, Access::Ro, Kind::U32, 0x0002_0192);
    d.insert_str(0x1008, 0, NAME);
    d.insert_value(0x1017, 0, Access::Rw, Kind::U16, 0);
    d.insert_value(0x2001, 0, Access::Wo, Kind::U32, 0);
    d.insert_value(0x6071, 0, Access::Rw, Kind::I16, 0);
    d.set_range(0x6071, 0, -1000, 1000);
    d.insert(od::Entry {
        index: 0x2002,
        sub: 1,
        access: Access::Rw,
        kind: Kind::Bytes,
        range: None,
        data: Vec::new(),
    });
    d
}

/// An OD whose 0x6060 refuses with ValueRange and whose 0x2FFF fails with a general error.
struct Device {
    dict: Dictionary,
    drive: Cia402Device,
}

impl ObjectDictionary for Device {
    fn read(&self, index: u16, sub: u8, buf: &mut [u8]) -> Result<usize, SdoAbort> {
        match (index, sub) {
            (0x6060, 0) => {
                buf[0] = self.drive.mode_of_operation() as u8;
                Ok(1)
            }
            (0x2FFF, _) => Err(SdoAbort::General),
            _ => self.dict.read(index, sub, buf),
        }
    }
    fn write(&mut self, index: u16, sub: u8, data: &[u8]) -> Result<(), SdoAbort> {
        match (index, sub) {
            (0x6060, 0) => {
                let [m] = <[u8; 1]>::try_from(data).map_err(|_| SdoAbort::LengthMismatch)?;
                self.drive.set_mode_of_operation(m as i8)
            }
            (0x2FFF, _) => Err(SdoAbort::General),
            _ => self.dict.write(index, sub, data),
        }
    }
}

fn device() -> Device {
    Device {
        dict: dictionary(),
        drive: Cia402Device::new(ModeOfOperation::supported_mask(&[
            ModeOfOperation::ProfileTorque,
            ModeOfOperation::CyclicSyncTorque,
        ])),
    }
}

/// Run one transfer to completion, shuttling frames directly; returns the outcome and the
/// number of frames exchanged (both directions).
fn run(
    client: &mut SdoClient,
    server: &mut SdoServer,
    od: &mut dyn ObjectDictionary,
    first: CanFrame,
) -> (SdoOutcome, usize) {
    let mut to_server = Some(first);
    let mut frames = 0;
    for _ in 0..200 {
        let req = to_server.take().expect("client stalled without an outcome");
        frames += 1;
        let Some(resp) = server.on_frame(&req, od) else {
            panic!("server did not answer {req:?}");
        };
        frames += 1;
        let step = client.on_frame(&resp, ms(0));
        if let Some(o) = step.outcome {
            assert!(client.is_idle());
            return (o, frames);
        }
        to_server = step.send;
    }
    panic!("transfer did not finish");
}

fn pair() -> (SdoClient, SdoServer, Device) {
    (
        SdoClient::new(node(), ms(100)),
        SdoServer::new(node()),
        device(),
    )
}

fn upload(index: u16, sub: u8) -> (SdoOutcome, usize) {
    let (mut c, mut s, mut od) = pair();
    let f = c.start_upload(index, sub, ms(0)).unwrap();
    run(&mut c, &mut s, &mut od, f)
}

fn download(od: &mut Device, index: u16, sub: u8, data: &[u8]) -> (SdoOutcome, usize) {
    let mut c = SdoClient::new(node(), ms(100));
    let mut s = SdoServer::new(node());
    let f = c.start_download(index, sub, data, ms(0)).unwrap();
    run(&mut c, &mut s, od, f)
}

fn aborted(o: &SdoOutcome) -> SdoAbort {
    match o {
        SdoOutcome::Aborted { abort, .. } => *abort,
        other => panic!("expected an abort, got {other:?}"),
    }
}

#[test]
fn expedited_upload_frames_are_cia301() {
    let (mut c, mut s, mut od) = pair();
    let req = c.start_upload(0x1000, 0, ms(0)).unwrap();
    assert_eq!(req.id, 0x605);
    assert_eq!(req.payload(), &[0x40, 0x00, 0x10, 0x00, 0, 0, 0, 0]);
    let resp = s.on_frame(&req, &mut od).unwrap();
    assert_eq!(resp.id, 0x585);
    // 0x43: scs 2, e = 1, s = 1, n = 0 (4 bytes).
    assert_eq!(
        resp.payload(),
        &[0x43, 0x00, 0x10, 0x00, 0x92, 0x01, 0x02, 0x00]
    );
    let step = c.on_frame(&resp, ms(1));
    assert_eq!(step.send, None);
    match step.outcome.unwrap() {
        SdoOutcome::Uploaded { index, sub, data } => {
            assert_eq!((index, sub), (0x1000, 0));
            assert_eq!(data.to_u32(), Ok(0x0002_0192));
        }
        o => panic!("{o:?}"),
    }
}

#[test]
fn expedited_download_frames_are_cia301() {
    let (mut c, mut s, mut od) = pair();
    let req = c
        .start_download(0x1017, 0, &100u16.to_le_bytes(), ms(0))
        .unwrap();
    // 0x2B: ccs 1, n = 2 (2 unused bytes), e = 1, s = 1.
    assert_eq!(req.payload(), &[0x2B, 0x17, 0x10, 0x00, 0x64, 0x00, 0, 0]);
    let resp = s.on_frame(&req, &mut od).unwrap();
    assert_eq!(resp.payload(), &[0x60, 0x17, 0x10, 0x00, 0, 0, 0, 0]);
    assert_eq!(
        c.on_frame(&resp, ms(1)).outcome,
        Some(SdoOutcome::Downloaded {
            index: 0x1017,
            sub: 0
        })
    );
    assert_eq!(od.dict.read_u16(0x1017, 0), Ok(100));
    // One-byte form: 0x2F.
    let req = c.start_download(0x6060, 0, &[10], ms(2)).unwrap();
    assert_eq!(req.data[0], 0x2F);
    let resp = s.on_frame(&req, &mut od).unwrap();
    assert!(c.on_frame(&resp, ms(3)).outcome.is_some());
    assert_eq!(od.drive.mode_of_operation(), 10);
}

#[test]
fn segmented_upload_of_a_long_string() {
    let (o, frames) = upload(0x1008, 0);
    match o {
        SdoOutcome::Uploaded { data, .. } => assert_eq!(data.to_string_lossy(), NAME),
        o => panic!("{o:?}"),
    }
    // Initiate request + response, then one request/response per 7-byte segment.
    let segments = NAME.len().div_ceil(7);
    assert_eq!(frames, 2 + 2 * segments);
}

#[test]
fn segmented_upload_frames_and_toggle() {
    let (mut c, mut s, mut od) = pair();
    let req = c.start_upload(0x1008, 0, ms(0)).unwrap();
    let resp = s.on_frame(&req, &mut od).unwrap();
    // 0x41: scs 2, e = 0, s = 1, size in bytes 4..7.
    assert_eq!(resp.data[0], 0x41);
    assert_eq!(
        u32::from_le_bytes(resp.data[4..8].try_into().unwrap()),
        NAME.len() as u32
    );
    let mut req = c.on_frame(&resp, ms(1)).send.unwrap();
    let mut expect_toggle = 0u8;
    let mut text = Vec::new();
    loop {
        assert_eq!(req.data[0], 0x60 | (expect_toggle << 4));
        let seg = s.on_frame(&req, &mut od).unwrap();
        assert_eq!(seg.data[0] >> 5, 0);
        assert_eq!((seg.data[0] >> 4) & 1, expect_toggle);
        let n = 7 - usize::from((seg.data[0] >> 1) & 7);
        text.extend_from_slice(&seg.data[1..1 + n]);
        let step = c.on_frame(&seg, ms(2));
        if seg.data[0] & 1 == 1 {
            assert!(step.outcome.is_some());
            break;
        }
        req = step.send.unwrap();
        expect_toggle ^= 1;
    }
    assert_eq!(text, NAME.as_bytes());
}

#[test]
fn segmented_download_and_read_back() {
    let mut od = device();
    let value: Vec<u8> = (0u8..40).collect();
    let (o, frames) = download(&mut od, 0x2002, 1, &value);
    assert_eq!(
        o,
        SdoOutcome::Downloaded {
            index: 0x2002,
            sub: 1
        }
    );
    assert_eq!(frames, 2 + 2 * 40usize.div_ceil(7));
    assert_eq!(od.dict.entry(0x2002, 1).unwrap().data, value);
    // Empty value: segmented with size 0 and one empty last segment.
    let (o, _) = download(&mut od, 0x2002, 1, &[]);
    assert_eq!(
        o,
        SdoOutcome::Downloaded {
            index: 0x2002,
            sub: 1
        }
    );
    assert!(od.dict.entry(0x2002, 1).unwrap().data.is_empty());
    let mut c = SdoClient::new(node(), ms(100));
    let mut s = SdoServer::new(node());
    let f = c.start_upload(0x2002, 1, ms(0)).unwrap();
    match run(&mut c, &mut s, &mut od, f).0 {
        SdoOutcome::Uploaded { data, .. } => assert!(data.is_empty()),
        o => panic!("{o:?}"),
    }
}

#[test]
fn every_server_abort_path() {
    let a = |o: (SdoOutcome, usize)| aborted(&o.0);
    assert_eq!(a(upload(0x1234, 0)).code(), 0x0602_0000);
    assert_eq!(a(upload(0x1000, 1)).code(), 0x0609_0011);
    assert_eq!(a(upload(0x2001, 0)).code(), 0x0601_0001);
    assert_eq!(a(upload(0x2FFF, 0)).code(), 0x0800_0000);
    let mut od = device();
    assert_eq!(a(download(&mut od, 0x1000, 0, &[0; 4])).code(), 0x0601_0002);
    assert_eq!(a(download(&mut od, 0x1017, 0, &[1])).code(), 0x0607_0010);
    assert_eq!(a(download(&mut od, 0x6060, 0, &[3])).code(), 0x0609_0030);
    assert_eq!(
        a(download(&mut od, 0x6071, 0, &1001i16.to_le_bytes())).code(),
        0x0609_0031
    );
    assert_eq!(
        a(download(&mut od, 0x6071, 0, &(-1001i16).to_le_bytes())).code(),
        0x0609_0032
    );
    assert_eq!(a(download(&mut od, 0x2FFF, 0, &[1, 2])).code(), 0x0800_0000);
    // Segmented write of a fixed-length object: the length check happens at the end.
    assert_eq!(a(download(&mut od, 0x1017, 0, &[0; 9])).code(), 0x0607_0010);
    let (o, _) = download(&mut od, 0x1017, 0, &7u16.to_le_bytes());
    assert_eq!(
        o,
        SdoOutcome::Downloaded {
            index: 0x1017,
            sub: 0
        }
    );
    // The aborts come from the server.
    match upload(0x1234, 0).0 {
        SdoOutcome::Aborted {
            origin, index, sub, ..
        } => {
            assert_eq!((origin, index, sub), (AbortOrigin::Server, 0x1234, 0));
        }
        o => panic!("{o:?}"),
    }
}

#[test]
fn protocol_errors_on_the_server() {
    let mut s = SdoServer::new(node());
    let mut od = device();
    let req = |b: [u8; 8]| CanFrame::new8(0x605, b).unwrap();
    let code = |f: CanFrame| {
        assert_eq!(f.data[0], 0x80);
        u32::from_le_bytes(f.data[4..8].try_into().unwrap())
    };
    // Block upload (ccs 5) and reserved ccs 6, 7: command specifier invalid.
    for cs in [0xA0u8, 0xC0, 0xE0] {
        assert_eq!(
            code(
                s.on_frame(&req([cs, 0, 0x10, 0, 0, 0, 0, 0]), &mut od)
                    .unwrap()
            ),
            0x0504_0001
        );
    }
    // A segment without a transfer in progress.
    assert_eq!(
        code(
            s.on_frame(&req([0x60, 0, 0, 0, 0, 0, 0, 0]), &mut od)
                .unwrap()
        ),
        0x0504_0001
    );
    assert_eq!(
        code(
            s.on_frame(&req([0x00, 0, 0, 0, 0, 0, 0, 0]), &mut od)
                .unwrap()
        ),
        0x0504_0001
    );
    // Short frame.
    assert_eq!(
        code(
            s.on_frame(&CanFrame::new(0x605, &[0x40]).unwrap(), &mut od)
                .unwrap()
        ),
        0x0504_0001
    );
    // Toggle bit not alternated in a segmented upload.
    let r = s
        .on_frame(&req([0x40, 0x08, 0x10, 0, 0, 0, 0, 0]), &mut od)
        .unwrap();
    assert_eq!(r.data[0], 0x41);
    assert_eq!(
        code(
            s.on_frame(&req([0x70, 0, 0, 0, 0, 0, 0, 0]), &mut od)
                .unwrap()
        ),
        0x0503_0000
    );
    assert!(!s.is_busy());
    // Segmented download larger than the buffer: out of memory.
    let big = (SDO_MAX_LEN as u32 + 1).to_le_bytes();
    assert_eq!(
        code(
            s.on_frame(
                &req([0x21, 0x02, 0x20, 1, big[0], big[1], big[2], big[3]]),
                &mut od
            )
            .unwrap()
        ),
        0x0504_0005
    );
    // Frames for other nodes and client aborts get no answer.
    assert_eq!(
        s.on_frame(&CanFrame::new8(0x606, [0x40; 8]).unwrap(), &mut od),
        None
    );
    assert_eq!(s.on_frame(&req([0x80, 0, 0, 0, 0, 0, 0, 0]), &mut od), None);
}

#[test]
fn client_timeout_busy_and_protocol_errors() {
    let mut c = SdoClient::new(node(), ms(100));
    c.start_upload(0x1000, 0, ms(1000)).unwrap();
    assert_eq!(
        c.start_upload(0x1000, 0, ms(1000)),
        Err(SdoClientError::Busy)
    );
    assert_eq!(c.poll(ms(1099)), SdoStep::default());
    let step = c.poll(ms(1100));
    let abort = step.send.unwrap();
    assert_eq!(abort.id, 0x605);
    assert_eq!(
        abort.payload(),
        &[0x80, 0x00, 0x10, 0x00, 0x00, 0x00, 0x04, 0x05]
    );
    assert_eq!(
        step.outcome,
        Some(SdoOutcome::Aborted {
            index: 0x1000,
            sub: 0,
            abort: SdoAbort::Timeout,
            origin: AbortOrigin::Client
        })
    );
    // A late answer after the timeout is ignored.
    let late = CanFrame::new8(0x585, [0x43, 0, 0x10, 0, 1, 2, 3, 4]).unwrap();
    assert_eq!(c.on_frame(&late, ms(1200)), SdoStep::default());
    // An unexpected response (download ack to an upload): command specifier invalid.
    c.start_upload(0x1000, 0, ms(2000)).unwrap();
    let step = c.on_frame(
        &CanFrame::new8(0x585, [0x60, 0, 0x10, 0, 0, 0, 0, 0]).unwrap(),
        ms(2001),
    );
    assert_eq!(aborted(&step.outcome.unwrap()), SdoAbort::CommandSpecifier);
    assert_eq!(step.send.unwrap().data[4..8], 0x0504_0001u32.to_le_bytes());
    // A response for another object: general error.
    c.start_upload(0x1000, 0, ms(3000)).unwrap();
    let step = c.on_frame(
        &CanFrame::new8(0x585, [0x43, 1, 0x10, 0, 0, 0, 0, 0]).unwrap(),
        ms(3001),
    );
    assert_eq!(aborted(&step.outcome.unwrap()), SdoAbort::General);
    // Too long to download.
    assert_eq!(
        c.start_download(0x2002, 1, &[0; SDO_MAX_LEN + 1], ms(0)),
        Err(SdoClientError::TooLong(SDO_MAX_LEN + 1))
    );
    // cancel
    c.start_upload(0x1000, 0, ms(4000)).unwrap();
    let f = c.cancel(SdoAbort::General).unwrap();
    assert_eq!(f.data[4..8], 0x0800_0000u32.to_le_bytes());
    assert!(c.is_idle());
    assert_eq!(c.cancel(SdoAbort::General), None);
}

#[test]
fn timeout_is_measured_from_the_last_response() {
    // A segmented upload whose server stalls after the first segment.
    let (mut c, mut s, mut od) = pair();
    let req = c.start_upload(0x1008, 0, ms(0)).unwrap();
    let resp = s.on_frame(&req, &mut od).unwrap();
    let seg_req = c.on_frame(&resp, ms(90)).send.unwrap();
    let _seg = s.on_frame(&seg_req, &mut od).unwrap(); // lost
    assert_eq!(c.poll(ms(189)).outcome, None); // 99 ms after the last response
    assert_eq!(
        aborted(&c.poll(ms(190)).outcome.unwrap()),
        SdoAbort::Timeout
    );
}

#[test]
fn sdo_over_the_in_memory_bus_across_threads() {
    let (mut host, mut slave) = MemoryHub::pair(32);
    let server = std::thread::spawn(move || {
        let mut s = SdoServer::new(node());
        let mut od = device();
        let mut nmt = NmtSlave::new(node());
        slave.send(&nmt.boot()).unwrap();
        while let Ok(Some(ev)) = slave.recv(Duration::from_secs(5)) {
            let BusEvent::Frame(f) = ev else { continue };
            if let Some(NmtTransition::ResetNode) = nmt.on_frame(&f) {
                break;
            }
            if let Some(r) = s.on_frame(&f, &mut od) {
                slave.send(&r).unwrap();
            }
        }
        od.dict.read_u16(0x1017, 0).unwrap()
    });
    let recv = |bus: &mut fracaxis::bus::memory::MemoryEndpoint| match bus
        .recv(Duration::from_secs(5))
        .unwrap()
    {
        Some(BusEvent::Frame(f)) => f,
        other => panic!("{other:?}"),
    };
    let boot = recv(&mut host);
    assert_eq!(
        heartbeat::decode(&boot),
        Some((node(), NmtState::Initialising))
    );
    let mut c = SdoClient::new(node(), ms(1000));
    let transfer =
        |c: &mut SdoClient, first: CanFrame, host: &mut fracaxis::bus::memory::MemoryEndpoint| {
            host.send(&first).unwrap();
            loop {
                let f = recv(host);
                let step = c.on_frame(&f, ms(0));
                if let Some(s) = step.send {
                    host.send(&s).unwrap();
                }
                if let Some(o) = step.outcome {
                    return o;
                }
            }
        };
    let f = c.start_upload(0x1008, 0, ms(0)).unwrap();
    match transfer(&mut c, f, &mut host) {
        SdoOutcome::Uploaded { data, .. } => assert_eq!(data.to_string_lossy(), NAME),
        o => panic!("{o:?}"),
    }
    let f = c
        .start_download(0x1017, 0, &250u16.to_le_bytes(), ms(0))
        .unwrap();
    assert!(matches!(
        transfer(&mut c, f, &mut host),
        SdoOutcome::Downloaded { .. }
    ));
    host.send(&NmtCommand::ResetNode.encode(Some(node())))
        .unwrap();
    assert_eq!(server.join().unwrap(), 250);
}
