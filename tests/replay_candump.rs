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
//! The replay runs on a clock of its own set from the recording's time stamps (`candump -L`
//! gives them, µs; time 0 is the first frame's): the replay bus hands the host the drive's
//! recorded frames in their recorded order, each at its recorded time (a receive that waits
//! moves the clock to it; one whose timeout ends first moves the clock by the timeout) and only
//! once every host frame recorded before it has been sent, and checks every frame the host sends
//! against the next recorded host frame, byte for byte. The host is the daemon's own loop, built
//! by the composition root (`compose::bring_up_on`, over that clock) and stepped cycle by cycle,
//! each cycle waking at the recorded time of its SYNC: so the SDO sequence, the controlwords, and
//! the torques its law computes from the recorded positions must be those of the recording. The
//! host's heartbeat (node 127, 0x77F), which follows the clock, is checked against its recorded
//! times: on the replay's clock the producer keeps its cadence exactly (every 100 ms from the
//! first, in the first cycle waking at or after it is due), and each recorded heartbeat is
//! replayed from one cycle before to two cycles after its own. That is the tolerance one cycle
//! gives: the recorded daemon read its clock for a cycle after the previous cycle's SYNC went out
//! and before its own did, while the replay's cycle reads its SYNC's time stamp — up to one
//! interval between SYNCs later, both for the first cycle, from which every due time counts
//! (later), and for the cycle that compares (sooner).
//!
//! This is a replay, not an independent check of the control law: it proves that the host core,
//! its pump and the composition root still speak to a drive exactly as they did when the log was
//! recorded — a change of any frame the host sends shows here, naming the frame. So that the
//! recording is no mere golden output, a second test holds its commissioning writes to CiA 301,
//! CiA 402 and the configuration (period, CST, the PDOs' COB-IDs, types and mappings).

use std::collections::VecDeque;
use std::path::Path;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::Arc;
use std::time::Duration;

use fracaxis::bus::{BusEvent, BusIoError, CanBus, CanFrame, IdFilter};
use fracaxis::compose::{self, AxisPlan, LoopPlan};
use fracaxis::config::Config;
use fracaxis::drive::DriveSettings;
use fracaxis::rt::timing::Clock;
use fracaxis::rt::{CycleControl, CycleInfo};

const LOG: &str = include_str!("data/piidd-h-vcan0.candump");
/// The host's own heartbeat (node 127): checked against its recorded times, not in order.
const HOST_HEARTBEAT: u16 = 0x77F;
const SYNC: u16 = 0x080;

/// Frames the host sends (the drive is node 1).
fn from_host(id: u16) -> bool {
    matches!(id, 0x000 | 0x080 | 0x201 | 0x601 | HOST_HEARTBEAT)
}

/// The recording: each frame with its time stamp, ns after the first frame's.
fn parse_timed(log: &str) -> Vec<(u64, CanFrame)> {
    let mut t0 = None;
    log.lines()
        .filter(|l| !l.trim().is_empty())
        .map(|l| {
            // (1765000000.123456) vcan0 181#3706000000000000
            let mut cells = l.split_whitespace();
            let stamp = cells.next().expect("candump -L line");
            let stamp = stamp.trim_start_matches('(').trim_end_matches(')');
            let (s, us) = stamp.split_once('.').expect("seconds.microseconds");
            assert_eq!(us.len(), 6, "{stamp}: candump -L gives µs");
            let ns = s.parse::<u64>().unwrap() * 1_000_000_000 + us.parse::<u64>().unwrap() * 1000;
            let t = ns - *t0.get_or_insert(ns);
            let frame = cells.nth(1).expect("candump -L line");
            let (id, data) = frame.split_once('#').expect("ID#DATA");
            let id = u16::from_str_radix(id, 16).expect("a standard ID");
            let bytes: Vec<u8> = (0..data.len() / 2)
                .map(|i| u8::from_str_radix(&data[2 * i..2 * i + 2], 16).expect("hex"))
                .collect();
            (t, CanFrame::new(id, &bytes).expect("a CAN frame"))
        })
        .collect()
}

/// The recording's frames in order, the host heartbeat left out (for the commissioning test).
fn parse(log: &str) -> Vec<CanFrame> {
    parse_timed(log)
        .into_iter()
        .map(|(_, f)| f)
        .filter(|f| f.id != HOST_HEARTBEAT)
        .collect()
}

/// The replay's clock: a nanosecond count the bus and the test move; sleeping moves it to the
/// deadline.
#[derive(Clone, Default)]
struct ReplayClock(Arc<AtomicU64>);

impl ReplayClock {
    fn advance_to(&self, t: u64) {
        self.0.fetch_max(t, Ordering::Relaxed);
    }
}

impl Clock for ReplayClock {
    fn now_ns(&self) -> u64 {
        self.0.load(Ordering::Relaxed)
    }

    fn sleep_until_ns(&self, deadline_ns: u64) -> Result<(), i32> {
        self.advance_to(deadline_ns);
        Ok(())
    }
}

struct ReplayBus {
    /// The recording less its host heartbeats, in order.
    log: VecDeque<(u64, CanFrame)>,
    clock: ReplayClock,
    sent: usize,
    /// Frames sent after the recording's last host frame.
    past_end: usize,
    /// The host heartbeats sent: (time, SYNCs sent before it).
    heartbeats: Vec<(u64, usize)>,
    syncs: usize,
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
            self.heartbeats.push((self.clock.now_ns(), self.syncs));
            return Ok(());
        }
        if frame.id == SYNC {
            self.syncs += 1;
        }
        // Drive frames before the next host frame were due before it: the host did not wait
        // for them (a frame a real drive would have sent by now), which is fine; skip to it.
        let next = self.log.iter().position(|(_, f)| from_host(f.id));
        let Some(i) = next else {
            // The recording ends here; what the host sends now is past it.
            self.past_end += 1;
            return Ok(());
        };
        let want = self.log[i].1;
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

    fn recv(&mut self, timeout: Duration) -> Result<Option<BusEvent>, BusIoError> {
        let now = self.clock.now_ns();
        let end = now.saturating_add(timeout.as_nanos() as u64);
        match self.log.front() {
            Some(&(t, f)) if !from_host(f.id) && t <= end => {
                self.clock.advance_to(t);
                self.log.pop_front();
                Ok(Some(BusEvent::Frame(f)))
            }
            _ => {
                self.clock.advance_to(end);
                Ok(None)
            }
        }
    }

    fn set_filters(&mut self, _filters: &[IdFilter]) -> Result<(), BusIoError> {
        Ok(())
    }
}

#[test]
fn the_host_sends_every_recorded_frame_from_the_recorded_drive_frames_at_their_times() {
    let timed = parse_timed(LOG);
    let recorded_hb: Vec<(u64, usize)> = timed
        .iter()
        .enumerate()
        .filter(|(_, (_, f))| f.id == HOST_HEARTBEAT)
        .map(|(i, &(t, _))| (t, timed[..i].iter().filter(|(_, f)| f.id == SYNC).count()))
        .collect();
    let sync_times: Vec<u64> = timed
        .iter()
        .filter(|(_, f)| f.id == SYNC)
        .map(|&(t, _)| t)
        .collect();
    let frames: VecDeque<(u64, CanFrame)> = timed
        .into_iter()
        .filter(|(_, f)| f.id != HOST_HEARTBEAT)
        .collect();
    // The recording's loop: the SYNCs after NMT start of the drive, up to the safe stop's.
    let host_frames = frames.iter().filter(|(_, f)| from_host(f.id)).count();
    assert!(
        host_frames > 100,
        "{host_frames} host frames in the recording"
    );
    assert!(
        recorded_hb.len() > 20,
        "{} host heartbeats",
        recorded_hb.len()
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
    // The daemon started after the rotor (the recording begins with the rotor's boot-up and 11 s
    // of its heartbeats): the replay's clock starts at the host's first frame, the drive's
    // frames before it are there at once.
    let first_host = frames.iter().find(|(_, f)| from_host(f.id)).unwrap().0;
    let clock = ReplayClock::default();
    clock.advance_to(first_host);
    let bus = ReplayBus {
        log: frames,
        clock: clock.clone(),
        sent: 0,
        past_end: 0,
        heartbeats: Vec::new(),
        syncs: 0,
    };
    let plan = LoopPlan {
        period,
        overrun_limit: u32::MAX,
        policy: Default::default(),
    };
    let compose::Assembly { mut cycle, .. } =
        compose::bring_up_on(bus, clock.clone(), &plans, plan)
            .expect("bring-up from the recording");
    // Step the daemon's cycle, each waking at its SYNC's recorded time, until the recording's
    // host frames are all sent.
    let mut k = 0;
    while cycle.bus().past_end == 0 {
        let wake = sync_times
            .get(k as usize)
            .copied()
            .unwrap_or(clock.now_ns());
        clock.advance_to(wake);
        let now = clock.now_ns();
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
    let syncs = sync_times.len() as u64;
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
    // The host heartbeats, on the replay's clock: the producer's fixed cadence (CiA 301, every
    // host_heartbeat_ms from the first, sent by the first cycle that wakes at or after it is
    // due; no interval of this recording is as long as a period, so it never resynchronises),
    // exactly.
    let p = u64::from(config.drive.host_heartbeat_ms) * 1_000_000;
    assert_eq!(p, 100_000_000);
    assert!(
        sync_times.windows(2).all(|w| w[1] - w[0] < p),
        "an interval between SYNCs of a heartbeat period or more"
    );
    let replayed: Vec<(u64, usize)> = cycle
        .bus()
        .heartbeats
        .iter()
        .copied()
        .filter(|&(_, s)| s <= sync_times.len())
        .collect();
    let t0 = replayed[0].0;
    assert_eq!(
        replayed[0],
        (sync_times[0], 1),
        "the first with the first SYNC"
    );
    for (j, &(t, c)) in replayed.iter().enumerate() {
        let due = t0 + j as u64 * p;
        let k = sync_times.iter().position(|&s| s >= due).unwrap();
        assert_eq!(
            (t, c),
            (sync_times[k], k + 1),
            "replayed heartbeat {j}, due at {due} ns"
        );
    }
    // Against the recording (the module docs): the recorded daemon read its clock for cycle k
    // after SYNC k − 1 went out and before SYNC k did; the replay reads the time stamp of SYNC
    // k, up to one interval later. The anchor (the first cycle's reading) can be later by one
    // interval, which delays every due time, and the sending cycle's reading later by one, which
    // may send it a cycle sooner: so each recorded heartbeat is replayed from one cycle before
    // to two after its own, and all but a last one the replay's end cuts off are replayed.
    let cycles = sync_times.len();
    let recorded_in: Vec<&(u64, usize)> =
        recorded_hb.iter().filter(|h| h.1 + 2 <= cycles).collect();
    assert!(
        replayed.len() >= recorded_in.len() && replayed.len() <= recorded_hb.len(),
        "host heartbeats replayed {replayed:?}, recorded {recorded_hb:?}"
    );
    for (j, (&(t_rep, c_rep), &&(t_rec, c_rec))) in replayed.iter().zip(&recorded_in).enumerate() {
        assert!(
            c_rep + 1 >= c_rec && c_rep <= c_rec + 2,
            "heartbeat {j}: replayed after SYNC {c_rep}, recorded after SYNC {c_rec}"
        );
        let lo = sync_times[c_rec.saturating_sub(2)];
        let hi = sync_times[(c_rec + 2).min(cycles) - 1];
        assert!(
            t_rep.abs_diff(t_rec) <= hi - lo,
            "heartbeat {j}: replayed at {t_rep} ns, recorded at {t_rec} ns"
        );
    }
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
