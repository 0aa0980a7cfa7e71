//! Fuzz: random frames through every decoder and state machine of `canopen` — no panic, and
//! the responses keep their invariants. A seeded loop feeds 10⁶ frames (reproducible; set
//! `FUZZ_FRAMES` to change the count), and a proptest target explores structured inputs.
//!
//! Run: `cargo test --test fuzz_frames -- --nocapture` (prints count and elapsed time).

use std::time::{Duration, Instant};

use fracaxis::canopen::*;
use proptest::prelude::*;

const NODE: u8 = 5;

fn node() -> NodeId {
    NodeId::new(NODE).unwrap()
}

/// xorshift64*: a tiny reproducible generator (no dependency on proptest's RNG for the loop).
struct Rng(u64);

impl Rng {
    fn next(&mut self) -> u64 {
        let mut x = self.0;
        x ^= x >> 12;
        x ^= x << 25;
        x ^= x >> 27;
        self.0 = x;
        x.wrapping_mul(0x2545_F491_4F6C_DD1D)
    }
}

fn od() -> Dictionary {
    let mut d = Dictionary::new();
    d.insert_value(0x1000, 0, Access::Ro, Kind::U32, 0x0002_0192);
    d.insert_str(
        0x1008,
        0,
        "a device name long enough to need several segments",
    );
    d.insert_value(0x1017, 0, Access::Rw, Kind::U16, 0);
    d.insert_value(0x6040, 0, Access::Rw, Kind::U16, 0);
    d.insert(od::Entry {
        index: 0x2002,
        sub: 0,
        access: Access::Rw,
        kind: Kind::Bytes,
        range: None,
        data: Vec::new(),
    });
    d
}

/// Everything a node runs, fed the same frames.
struct Harness {
    server: SdoServer,
    od: Dictionary,
    client: SdoClient,
    nmt: NmtSlave,
    hb: HeartbeatConsumer,
    sync: SyncConsumer,
    drive: Cia402Device,
    map: PdoMapping,
    now: Duration,
}

impl Harness {
    fn new() -> Self {
        let mut nmt = NmtSlave::new(node());
        nmt.boot();
        Self {
            server: SdoServer::new(node()),
            od: od(),
            client: SdoClient::new(node(), Duration::from_millis(10)),
            nmt,
            hb: HeartbeatConsumer::new(node(), 50),
            sync: SyncConsumer::new(),
            drive: Cia402Device::new(0x208),
            map: PdoMapping::new(&[
                MapEntry::new(0x6041, 0, 16),
                MapEntry::new(0x6064, 0, 32),
                MapEntry::new(0x2000, 1, 3),
                MapEntry::new(0x2000, 2, 13),
            ])
            .unwrap(),
            now: Duration::ZERO,
        }
    }

    fn feed(&mut self, f: &CanFrame, r: u64) {
        self.now += Duration::from_micros(r & 0x3FF);
        let _ = cobid::classify(f.id);
        let _ = NmtCommand::decode(f);
        let _ = heartbeat::decode(f);
        let _ = sync::decode(f);
        let _ = Emcy::decode(f);
        let _ = self.nmt.on_frame(f);
        if self.nmt.state() == NmtState::Initialising {
            self.nmt.boot();
        }
        let _ = self.hb.on_frame(f, self.now);
        let _ = self.hb.poll(self.now);
        let _ = self.sync.on_frame(f);
        let _ = self.map.unpack(f);
        let word = u16::from_le_bytes([f.data[0], f.data[1]]);
        let _ = Cia402State::from_statusword(word);
        let _ = cia402::controlword_toward_enabled(word, u16::from(f.data[2]));
        let sw = self.drive.on_controlword(word);
        assert!(
            Cia402State::from_statusword(sw).is_some(),
            "device statusword {sw:#x} undecodable"
        );
        if r & 0x1000 != 0 {
            self.drive.finish_init();
            self.drive.complete_fault_reaction();
        }
        if r & 0xF000 == 0x3000 {
            self.drive.inject_fault();
        }
        if let Some(resp) = self.server.on_frame(f, &mut self.od) {
            assert_eq!(resp.id, node().sdo_tx());
            assert_eq!(resp.len, 8);
        }
        if self.client.is_idle() {
            let _ = match r % 4 {
                0 => self.client.start_upload(0x1008, 0, self.now),
                1 => self.client.start_upload(0x1000, 0, self.now),
                2 => self.client.start_download(0x2002, 0, &[7; 20], self.now),
                _ => self.client.start_download(0x1017, 0, &[1, 0], self.now),
            };
        }
        let step = self.client.on_frame(f, self.now);
        if let Some(s) = step.send {
            assert_eq!((s.id, s.len), (node().sdo_rx(), 8));
        }
        let _ = self.client.poll(self.now);
    }
}

/// A random frame, biased toward the identifiers the state machines listen on.
fn frame(rng: &mut Rng) -> CanFrame {
    let r = rng.next();
    let id = match r % 8 {
        0 => 0x605,
        1 => 0x585,
        2 => 0x000,
        3 => 0x080,
        4 => 0x705,
        5 => 0x085,
        _ => (r >> 8) as u16 & 0x7FF,
    };
    let len = ((r >> 24) % 9) as u8;
    let mut data = rng.next().to_le_bytes();
    // Bias SDO command bytes toward valid specifiers.
    if r & 0x8000_0000 != 0 {
        data[0] &= 0xF3;
        data[1] = [0x00, 0x08, 0x17, 0x40, 0x02][((r >> 40) % 5) as usize];
        data[2] = [0x10, 0x60, 0x20][((r >> 44) % 3) as usize];
        data[3] = 0;
    }
    for b in data.iter_mut().skip(usize::from(len)) {
        *b = 0;
    }
    // Sometimes break the invariants a hand-built frame might break.
    if r & 0xFF00_0000_0000 == 0 {
        return CanFrame {
            id: 0xFFFF,
            len: 200,
            data,
        };
    }
    CanFrame { id, len, data }
}

#[test]
fn a_million_random_frames_do_not_panic() {
    let count: u64 = std::env::var("FUZZ_FRAMES")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(1_000_000);
    let mut rng = Rng(0x9E37_79B9_7F4A_7C15);
    let mut h = Harness::new();
    let t0 = Instant::now();
    for _ in 0..count {
        let f = frame(&mut rng);
        let r = rng.next();
        h.feed(&f, r);
    }
    println!("fuzz_frames: {count} frames in {:.2?}", t0.elapsed());
}

fn any_frame() -> impl Strategy<Value = CanFrame> {
    (0u16..=0x7FF, 0u8..=8, any::<[u8; 8]>()).prop_map(|(id, len, mut data)| {
        for b in data.iter_mut().skip(usize::from(len)) {
            *b = 0;
        }
        CanFrame { id, len, data }
    })
}

fn sdo_request() -> impl Strategy<Value = CanFrame> {
    (
        any::<u8>(),
        prop::sample::select(vec![0x1000u16, 0x1008, 0x1017, 0x2002, 0x6040, 0x1234]),
        0u8..3,
        any::<[u8; 4]>(),
    )
        .prop_map(|(cmd, index, sub, d)| {
            let i = index.to_le_bytes();
            CanFrame::new8(0x605, [cmd, i[0], i[1], sub, d[0], d[1], d[2], d[3]]).unwrap()
        })
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 2000, failure_persistence: None, ..ProptestConfig::default() })]

    #[test]
    fn random_frame_sequences(frames in prop::collection::vec(prop_oneof![any_frame(), sdo_request()], 1..64), seed in any::<u64>()) {
        let mut h = Harness::new();
        let mut rng = Rng(seed | 1);
        for f in &frames {
            h.feed(f, rng.next());
        }
    }

    #[test]
    fn heartbeat_and_emcy_round_trip(id in 1u8..=127, code in any::<u16>(), reg in any::<u8>(), m in any::<[u8; 5]>()) {
        let n = NodeId::new(id).unwrap();
        let e = Emcy { code, register: reg, manufacturer: m };
        prop_assert_eq!(Emcy::decode(&e.encode(n)), Some((n, e)));
        for st in [NmtState::Stopped, NmtState::Operational, NmtState::PreOperational] {
            prop_assert_eq!(heartbeat::decode(&heartbeat::encode(n, st)), Some((n, st)));
        }
    }

    #[test]
    fn pdo_pack_unpack_round_trip(bits in prop::collection::vec(1u8..=16, 1..=4), vals in prop::collection::vec(any::<u64>(), 4)) {
        let entries: Vec<MapEntry> = bits.iter().enumerate().map(|(i, &b)| MapEntry::new(0x2000, i as u8, b)).collect();
        let m = PdoMapping::new(&entries).unwrap();
        let f = m.pack(0x183, &vals[..entries.len()]).unwrap();
        let out = m.unpack(&f).unwrap();
        for (i, e) in entries.iter().enumerate() {
            prop_assert_eq!(out[i], vals[i] & ((1u64 << e.bits) - 1));
        }
    }
}
