//! A recorded bus fed to the host: `tests/data/piidd-h-vcan0.candump` is `candump -L vcan0` of
//! a real run over vcan0 (in the with-vcan VM, 2026-12-16, recorded again after the
//! commissioning objects and the torque limit of issue 10 joined the bring-up) — `fracaxis run`
//! on config/piidd-h.toml (lockstep) against `virtual-rotor --lockstep`: the bring-up (NMT,
//! every SDO transfer: identity, heartbeats, 0x1006, 0x60C2, 0x607E, the PDO mapping, the
//! factor group, 0x6072), the CiA 402 enable sequence and the first cycles holding position.
//! The file is the head of the capture: further on, candump in the emulated VM lost
//! frames (SYNCs with no RPDO1 between them, though the daemon sent one every cycle), and a
//! lossy capture cannot be replayed frame for frame.
//!
//! The replay bus hands the host the drive's recorded frames in their recorded order, each only
//! once every host frame recorded before it has been sent, and checks every frame the host sends
//! against the next recorded host frame, byte for byte. The host is the daemon's own loop, built
//! by the composition root (`compose::bring_up`) and stepped cycle by cycle: so the SDO sequence,
//! the controlwords, and the torques its law computes from the recorded positions must be those
//! of the recording. (The host's heartbeat is the one frame left out: it follows the wall clock,
//! which a replay does not.)
//!
//! This is a replay, not an independent check of the control law: it proves that the host core,
//! its pump and the composition root still speak to a drive exactly as they did when the log was
//! recorded — a change of any frame the host sends shows here, naming the frame. So that the
//! recording is no mere golden output, a second test holds its commissioning writes to CiA 301,
//! CiA 402 and the configuration (period, CST, the PDOs' COB-IDs, types and mappings).

use std::collections::VecDeque;
use std::path::Path;
use std::time::Duration;

use fracaxis::bus::{BusEvent, BusIoError, CanBus, CanFrame, IdFilter};
use fracaxis::compose::{self, AxisPlan, LoopPlan};
use fracaxis::config::Config;
use fracaxis::drive::DriveSettings;
use fracaxis::rt::{monotonic, CycleControl, CycleInfo};

const LOG: &str = include_str!("data/piidd-h-vcan0.candump");
/// The host's own heartbeat (node 127): on the wall clock, left out of the comparison.
const HOST_HEARTBEAT: u16 = 0x77F;

/// Frames the host sends (the drive is node 1).
fn from_host(id: u16) -> bool {
    matches!(id, 0x000 | 0x080 | 0x201 | 0x601 | HOST_HEARTBEAT)
}

fn parse(log: &str) -> Vec<CanFrame> {
    log.lines()
        .filter(|l| !l.trim().is_empty())
        .map(|l| {
            // (1765000000.123456) vcan0 181#3706000000000000
            let frame = l.split_whitespace().nth(2).expect("candump -L line");
            let (id, data) = frame.split_once('#').expect("ID#DATA");
            let id = u16::from_str_radix(id, 16).expect("a standard ID");
            let bytes: Vec<u8> = (0..data.len() / 2)
                .map(|i| u8::from_str_radix(&data[2 * i..2 * i + 2], 16).expect("hex"))
                .collect();
            CanFrame::new(id, &bytes).expect("a CAN frame")
        })
        .filter(|f| f.id != HOST_HEARTBEAT)
        .collect()
}

struct ReplayBus {
    log: VecDeque<CanFrame>,
    sent: usize,
    /// Frames sent after the recording's last host frame.
    past_end: usize,
}

impl ReplayBus {
    fn show(f: &CanFrame) -> String {
        let hex: String = f.payload().iter().map(|b| format!("{b:02X}")).collect();
        format!("{:03X}#{hex}", f.id)
    }
}

impl CanBus for ReplayBus {
    fn send(&mut self, frame: &CanFrame) -> Result<(), BusIoError> {
        if frame.id == HOST_HEARTBEAT {
            return Ok(());
        }
        // Drive frames before the next host frame were due before it: the host did not wait
        // for them (a frame a real drive would have sent by now), which is fine; skip to it.
        let next = self.log.iter().position(|f| from_host(f.id));
        let Some(i) = next else {
            // The recording ends here; what the host sends now is past it.
            self.past_end += 1;
            return Ok(());
        };
        let want = self.log[i];
        assert_eq!(
            (frame.id, frame.payload()),
            (want.id, want.payload()),
            "host frame #{} is {}, the recording has {} (drive frames still queued before it: {})",
            self.sent,
            Self::show(frame),
            Self::show(&want),
            i
        );
        self.log.remove(i);
        self.sent += 1;
        Ok(())
    }

    fn recv(&mut self, _timeout: Duration) -> Result<Option<BusEvent>, BusIoError> {
        match self.log.front() {
            Some(f) if !from_host(f.id) => Ok(self.log.pop_front().map(BusEvent::Frame)),
            _ => Ok(None),
        }
    }

    fn set_filters(&mut self, _filters: &[IdFilter]) -> Result<(), BusIoError> {
        Ok(())
    }
}

#[test]
fn the_host_sends_every_recorded_frame_from_the_recorded_drive_frames() {
    let frames = parse(LOG);
    // The recording's loop: the SYNCs after NMT start of the drive, up to the safe stop's.
    let host_frames = frames.iter().filter(|f| from_host(f.id)).count();
    assert!(
        host_frames > 100,
        "{host_frames} host frames in the recording"
    );
    let config =
        Config::load(&Path::new(env!("CARGO_MANIFEST_DIR")).join("config/piidd-h.toml")).unwrap();
    let period = config.controller.period;
    let settings = DriveSettings {
        tpdo_timeout: Duration::from_millis(100),
        // Recorded before [drive].feedback mapped TPDO2: its bring-up has no TPDO2 writes.
        feedback: false,
        ..DriveSettings::from_config(&config.drive, config.controller.period)
    };
    let plans = [AxisPlan {
        name: "axis".into(),
        config: config.clone(),
        settings,
    }];
    let bus = ReplayBus {
        log: frames.into(),
        sent: 0,
        past_end: 0,
    };
    let plan = LoopPlan {
        period,
        overrun_limit: u32::MAX,
        policy: Default::default(),
    };
    let compose::Assembly { mut cycle, .. } =
        compose::bring_up(bus, &plans, plan).expect("bring-up from the recording");
    // Step the daemon's cycle until the recording's host frames are all sent.
    let mut k = 0;
    while cycle.bus().past_end == 0 {
        let now = monotonic().as_nanos() as u64;
        let info = CycleInfo::on_time(k, now, (period * 1e9) as u64);
        assert_eq!(cycle.step(&info), CycleControl::Continue, "cycle {k}");
        assert!(
            cycle.drive(0).fault().is_none(),
            "cycle {k}: {:?}",
            cycle.drive(0).fault()
        );
        k += 1;
        assert!(k < 10_000, "the recording never ends");
    }
    let syncs = LOG.matches(" 080#").count() as u64;
    // The last cycle's SYNC was the recording's last host frame, or the one just past it.
    assert!(
        (syncs..=syncs + 1).contains(&k),
        "{k} cycles replayed, the recording has {syncs} SYNCs"
    );
    // The drive reached Operation enabled in the recording, and so did the replayed host.
    assert_eq!(
        cycle.drive(0).state(),
        Some(fracaxis::canopen::Cia402State::OperationEnabled)
    );
}

/// The replay holds the host to the recording; this holds the recording to figures of its own
/// origin, so that the pair holds the host to them: every expedited SDO download the host made
/// (the last write of each object) against what CiA 301, CiA 402 and the configuration say for
/// node 1 at config/piidd-h.toml's 6 ms period — not against anything the host computed.
#[test]
fn the_recorded_commissioning_is_what_cia_301_and_402_and_the_config_say() {
    let frames = parse(LOG);
    let mut written = std::collections::BTreeMap::new();
    for f in frames.iter().filter(|f| f.id == 0x601) {
        let d = f.payload();
        // Expedited download with the size given: 0x2F, 0x2B, 0x27, 0x23 for 1 … 4 bytes.
        let bytes = match d[0] {
            0x2F => 1,
            0x2B => 2,
            0x27 => 3,
            0x23 => 4,
            _ => continue,
        };
        let index = u16::from_le_bytes([d[1], d[2]]);
        let mut v = [0u8; 4];
        v[..bytes].copy_from_slice(&d[4..4 + bytes]);
        written.insert((index, d[3]), u32::from_le_bytes(v));
    }
    let config =
        Config::load(&Path::new(env!("CARGO_MANIFEST_DIR")).join("config/piidd-h.toml")).unwrap();
    let period_us = (config.controller.period * 1e6).round() as u32;
    assert_eq!(period_us, 6000);
    for ((index, sub), want, what) in [
        (
            (0x1006, 0),
            period_us,
            "communication cycle period, µs (CiA 301)",
        ),
        ((0x60C2, 1), 6, "interpolation period 6 × 10^−3 s (CiA 402)"),
        ((0x60C2, 2), (-3i8) as u8 as u32, "its index −3"),
        (
            (0x6060, 0),
            10,
            "mode of operation: cyclic synchronous torque (CiA 402)",
        ),
        (
            (0x1400, 1),
            0x201,
            "RPDO1 COB-ID: 0x200 + node, valid (CiA 301)",
        ),
        ((0x1600, 0), 2, "RPDO1: two objects"),
        ((0x1600, 1), 0x6040_0010, "RPDO1: controlword, 16 bits"),
        ((0x1600, 2), 0x6071_0010, "RPDO1: target torque, 16 bits"),
        (
            (0x1800, 1),
            0x4000_0181,
            "TPDO1 COB-ID: 0x180 + node, valid, no RTR",
        ),
        ((0x1800, 2), 1, "TPDO1: synchronous, every SYNC"),
        ((0x1A00, 0), 2, "TPDO1: two objects"),
        ((0x1A00, 1), 0x6041_0010, "TPDO1: statusword, 16 bits"),
        (
            (0x1A00, 2),
            0x6064_0020,
            "TPDO1: position actual value, 32 bits",
        ),
    ] {
        assert_eq!(
            written.get(&(index, sub)),
            Some(&want),
            "{index:04X}:{sub:02X} ({what}): the recording wrote {:?}",
            written.get(&(index, sub)).map(|v| format!("{v:#x}"))
        );
    }
}
