//! The daemon (`fracaxis run`) against the virtual rotor over a real SocketCAN interface (vcan0;
//! name from `FRACAXIS_CAN_IF`): every fault class ends in torque 0 with the drive disabled
//! within two cycles, with the move record flushed; signals end the daemon gracefully; SIGHUP
//! applies valid gains bumplessly and refuses bad files. Run through `scripts/can-tests`, which
//! builds both binaries and boots a VM with vcan where the kernel has no CAN.
//!
//! What each test checks comes from the bus itself, seen by a raw CAN_RAW listener with kernel
//! time stamps (RPDO1 0x201 = controlword + target torque, TPDO1 0x181, EMCY 0x081, NMT 0x000,
//! heartbeat 0x701), from the move records and from the daemon's own log — never from the
//! daemon's earlier output. All tests share vcan0 and node 1, and the rotor in lockstep advances
//! on every SYNC on the wire, so they run one at a time (a process-wide lock).

use std::os::unix::net::UnixStream;
use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::{Duration, Instant};

use fracaxis::axis::service::{AxisState, AxisStatus};
use fracaxis::bus::socketcan::SocketCanBus;
use fracaxis::canopen::cia402::SW_TARGET_USED;
use fracaxis::canopen::{Cia402State, NodeId};
use serde_json::Value;

#[path = "../../tests/support/sdo_probe.rs"]
mod probe;
#[path = "support/procs.rs"]
mod procs;
#[path = "support/raw_can.rs"]
mod raw_can;
#[path = "support/rig.rs"]
mod rig;

use procs::{fracaxis_bin, iface, serial};
use raw_can::{Capture, Frame};
use rig::{Rig, HB_FACTOR, HB_MS, TPDO_LIMIT};

const RPDO1: u32 = 0x201;
const TPDO1: u32 = 0x181;
const TPDO2: u32 = 0x281;
const EMCY: u32 = 0x081;
const HEARTBEAT: u32 = 0x701;
const NMT: u32 = 0x000;
const SYNC: u32 = 0x080;
/// Counts per revolution of the presets.
const CPR: f64 = 1_048_576.0;
/// Ts of the presets, s.
const TS: f64 = 0.006;
/// The SYNC at which the injections (--fault-at, --stop-heartbeat-at, --ignore-target-at) fire:
/// the daemon's cycle 1999 sends it, 12 s of 6 ms cycles after its loop starts, however long the
/// bring-up took (the SYNCs begin with the loop). The tests begin their move as soon as the
/// daemon holds, a few hundred cycles at most, and the move (6000 rad, 60 s) runs through it.
const INJECT_SYNC: u64 = 2000;
/// How many SYNCs the rotor may lag behind the wire under load (its answer to SYNC N may come
/// after SYNC N + 1 was sent), for the checks by count of the SYNCs on the wire.
const LAG_SYNCS: usize = 5;

/// The calling thread at SCHED_FIFO `priority` while this lives (best effort: without the
/// privilege it stays where it was and says so), back to SCHED_OTHER when dropped.
struct FifoPriority(bool);

impl FifoPriority {
    fn raise(priority: libc::c_int) -> FifoPriority {
        let p = libc::sched_param {
            sched_priority: priority,
        };
        // SAFETY: pid 0 is the calling thread; `p` is a valid, initialised sched_param.
        let ok = unsafe { libc::sched_setscheduler(0, libc::SCHED_FIFO, &p) } == 0;
        if !ok {
            eprintln!(
                "SCHED_FIFO {priority} refused ({}): the test thread races at its normal priority",
                std::io::Error::last_os_error()
            );
        }
        FifoPriority(ok)
    }
}

impl Drop for FifoPriority {
    fn drop(&mut self) {
        if self.0 {
            let p = libc::sched_param { sched_priority: 0 };
            // SAFETY: as in `raise`.
            unsafe { libc::sched_setscheduler(0, libc::SCHED_OTHER, &p) };
        }
    }
}

/// The rig's configuration on the preset `base` with `extra` lines of `[safety]` keys.
fn config_text(dir: &Path, base: &str, extra: &str) -> String {
    rig::config_text(dir, base, "", "", extra)
}

impl Rig {
    /// Start the rotor (node 1, with `rotor_args`) and the daemon on `base` + `extra`; wait until
    /// the daemon reports holding.
    fn start(base: &str, extra: &str, rotor_args: &[&str]) -> Self {
        let mut rig = Self::spawn_on(base, extra, rotor_args);
        rig.wait_state("holding", procs::PROCESS_START);
        eprintln!(
            "daemon holding {:.1} s after the rotor started",
            rig.rotor_started.elapsed().as_secs_f64()
        );
        rig
    }

    /// Start the rotor and the daemon; do not wait.
    fn spawn_on(base: &str, extra: &str, rotor_args: &[&str]) -> Self {
        Self::spawn_with(base, "", extra, rotor_args)
    }

    /// [`Rig::spawn_on`] with `drive_extra` lines in the preset's `[drive]`.
    fn spawn_with(base: &str, drive_extra: &str, extra: &str, rotor_args: &[&str]) -> Self {
        Self::spawn_prepared(base, drive_extra, extra, rotor_args, |_| {})
    }

    /// [`Rig::spawn_with`], with `prepare` run on the rig's fresh directory before either
    /// process starts (e.g. to leave a kept zero in `state/`).
    fn spawn_prepared(
        base: &str,
        drive_extra: &str,
        extra: &str,
        rotor_args: &[&str],
        prepare: impl FnOnce(&Path),
    ) -> Self {
        let dir = rig::fresh_dir();
        prepare(&dir);
        let config = rig::config_text(&dir, base, drive_extra, "", extra);
        // The SYNC watchdog as long as the heartbeats' (HB_MS × HB_FACTOR = 2 s): the rotor's
        // default is within reach of the emulated CPU's stalls.
        let sync_timeout = (HB_MS * HB_FACTOR).to_string();
        let args: Vec<&str> = ["--sync-timeout-ms", sync_timeout.as_str()]
            .into_iter()
            .chain(rotor_args.iter().copied())
            .collect();
        Rig::spawn(dir, &config, &[1], &args)
    }

    /// The CSV of a record: rows of t, θ_ref, θ, e, M, latency (the 0/1 columns `saturated`
    /// and `drive_limit` after them are read by [`Rig::csv_flags`]; `velocity_actual` and
    /// `torque_actual`, the TPDO2 of `[drive].feedback`, on by default, must be in nearly every
    /// row: a cell is empty only in a cycle whose TPDO2 missed; then the move's prediction from
    /// `[plant]`, `theta_pred` and `M_pred`, which every preset here has).
    fn csv(&self, record: &Value) -> Vec<[f64; 6]> {
        let p = self.record_csv(record);
        let text = std::fs::read_to_string(&p).unwrap_or_else(|e| panic!("{}: {e}", p.display()));
        let mut lines = text.lines();
        assert_eq!(
            lines.next(),
            Some(
                "t,theta_ref,theta,e,M,latency_us,saturated,drive_limit,velocity_actual,torque_actual,\
                 theta_pred,M_pred"
            )
        );
        let mut with_feedback = 0;
        let rows: Vec<[f64; 6]> = lines
            .map(|l| {
                let cells: Vec<&str> = l.split(',').collect();
                assert_eq!(cells.len(), 12, "{l}");
                if cells[8..10].iter().all(|c| c.parse::<f64>().is_ok()) {
                    with_feedback += 1;
                }
                let v: Vec<f64> = cells[..6].iter().map(|x| x.parse().unwrap()).collect();
                [v[0], v[1], v[2], v[3], v[4], v[5]]
            })
            .collect();
        assert!(
            with_feedback * 100 >= rows.len() * 95,
            "{with_feedback} of {} rows carry the drive's velocity and torque actual",
            rows.len()
        );
        rows
    }

    /// The `saturated` and `drive_limit` columns of a record's CSV.
    fn csv_flags(&self, record: &Value) -> Vec<[bool; 2]> {
        let p = self.record_csv(record);
        let text = std::fs::read_to_string(&p).unwrap_or_else(|e| panic!("{}: {e}", p.display()));
        text.lines()
            .skip(1)
            .map(|l| {
                let v: Vec<&str> = l.split(',').collect();
                [v[6] == "1", v[7] == "1"]
            })
            .collect()
    }

    fn fault_reset_to_holding(&mut self) {
        self.command(r#"{"cmd":"fault-reset"}"#);
        self.wait_state("holding", Duration::from_secs(20));
    }
}

/// Is the statusword `sw` Operation enabled (the library's CiA 402 decoder)?
fn enabled(sw: u16) -> bool {
    Cia402State::from_statusword(sw) == Some(Cia402State::OperationEnabled)
}

/// Active RPDO1s (anything but Disable voltage with torque 0) after frame `from`, before the
/// first one that disables: the cycles the fault reaction took.
fn active_after(frames: &[Frame], from: usize) -> usize {
    frames[from + 1..]
        .iter()
        .filter(|f| f.id == RPDO1)
        .take_while(|f| f.active_rpdo())
        .count()
}

/// The fault reaction on the wire: after `from`, at most two active RPDO1s, then one with
/// Disable voltage and torque 0.
fn assert_reaction(frames: &[Frame], from: usize, what: &str) {
    let active = active_after(frames, from);
    assert!(
        active <= 2,
        "{what}: {active} RPDO1 frames with torque or an enabling controlword after the fault"
    );
    let disabled = frames[from + 1..]
        .iter()
        .any(|f| f.id == RPDO1 && !f.active_rpdo());
    assert!(disabled, "{what}: no RPDO1 with Disable voltage, torque 0");
    eprintln!("{what}: {active} active RPDO1 after the fault");
}

fn emcy_index(frames: &[Frame], code: u16) -> Option<usize> {
    frames
        .iter()
        .position(|f| f.id == EMCY && f.len == 8 && f.u16_at(0) == code)
}

impl Rig {
    /// The axis state is the fault `reason`, else fail with both logs.
    fn expect_fault(&self, st: &AxisStatus, reason: &str) {
        match &st.state {
            AxisState::Fault { reason: r } if r.contains(reason) => {}
            s => self.fail(&format!("state {s:?}, want fault {reason}")),
        }
    }
}

fn assert_fault_state(st: &AxisStatus, reason: &str) {
    match &st.state {
        AxisState::Fault { reason: r } => assert!(r.contains(reason), "fault {r:?}, want {reason}"),
        s => panic!("state {s:?}, want fault {reason}"),
    }
}

/// Start a long move (the presets cruise at 100 rad/s: 6000 rad is 60 s, 10000 cycles, past
/// INJECT_SYNC).
fn long_move(rig: &mut Rig) {
    rig.command(r#"{"cmd":"move","target":6000.0}"#);
    rig.wait_state("moving", Duration::from_secs(10));
}

/// SYNCs on the wire before frame `i`.
fn syncs_before(frames: &[Frame], i: usize) -> usize {
    frames[..i].iter().filter(|f| f.id == SYNC).count()
}

/// The injection came at SYNC `n`: the rotor's frame `i` (its EMCY, its last heartbeat) follows
/// at least `n − early` SYNCs on the wire (the rotor cannot act on a SYNC not yet sent) and at
/// most `n + LAG_SYNCS`.
fn assert_at_sync(frames: &[Frame], i: usize, n: u64, early: usize, what: &str) {
    let k = syncs_before(frames, i);
    let n = n as usize;
    assert!(
        k + early >= n && k <= n + LAG_SYNCS,
        "{what} after {k} SYNCs on the wire, injected at SYNC {n}"
    );
    eprintln!("{what} after {k} SYNCs on the wire (injected at SYNC {n})");
}

#[test]
#[ignore = "needs vcan0: run through scripts/with-vcan"]
fn drive_heartbeat_lost() {
    let _g = serial();
    let cap = Capture::start(&iface());
    let at = format!("{INJECT_SYNC}sync");
    let mut rig = Rig::start("pid.toml", "", &["--lockstep", "--stop-heartbeat-at", &at]);
    long_move(&mut rig);
    let st = rig.wait_state("fault", Duration::from_secs(90));
    assert_fault_state(&st, "heartbeat");
    let rec = rig.wait_record("fault: drive heartbeat lost", Duration::from_secs(10));
    assert!(rec["samples"].as_u64().unwrap() > 10, "{rec}");
    let frames = cap.finish();
    // The condition exists from the last heartbeat + the host's consumer timeout.
    let last_hb = frames.iter().rposition(|f| f.id == HEARTBEAT).unwrap();
    // The last heartbeat: before SYNC N was handled, within one heartbeat period (HB_MS, 42
    // cycles) of it.
    let hb_syncs = (HB_MS as f64 / 1e3 / TS).ceil() as usize;
    assert_at_sync(
        &frames,
        last_hb,
        INJECT_SYNC,
        hb_syncs + 1,
        "the last heartbeat",
    );
    let deadline = frames[last_hb].ts + f64::from(HB_MS * HB_FACTOR) / 1e3;
    let from = frames
        .iter()
        .rposition(|f| f.ts <= deadline)
        .expect("frames before the deadline");
    assert_reaction(&frames, from, "heartbeat lost");
    // The rotor has no heartbeat to give back: a reset cannot bring it back; the daemon lives.
    assert!(rig.daemon.alive());
}

#[test]
#[ignore = "needs vcan0: run through scripts/with-vcan"]
fn tpdo_missing_then_fault_reset() {
    let _g = serial();
    let cap = Capture::start(&iface());
    let mut rig = Rig::start("pid.toml", "", &["--lockstep"]);
    long_move(&mut rig);
    std::thread::sleep(Duration::from_millis(300));
    // Freeze the rotor for 2.5 s: TPDO1 misses its 100 ms window in 3 cycles (300 ms), before
    // the heartbeats (2 s both ways) time out, so the daemon's fault is TPDO missing. Thawed,
    // the rotor finds the host's heartbeat 2.5 s old: it goes Fault and Pre-operational (EMCY
    // 0x8130), as a drive does, so the fault reset must restart it (NMT start) and clear its
    // Fault (a fault-reset edge) before the daemon holds again.
    rig.rotor.signal(libc::SIGSTOP);
    std::thread::sleep(Duration::from_millis(2500));
    rig.rotor.signal(libc::SIGCONT);
    let st = rig.wait_state("fault", Duration::from_secs(10));
    assert_fault_state(&st, "TPDO");
    rig.wait_record("fault: TPDO missing", Duration::from_secs(10));
    rig.fault_reset_to_holding();
    let frames = cap.finish();
    let hb_emcy = emcy_index(&frames, 0x8130).expect("the rotor's EMCY 0x8130");
    let start = frames[hb_emcy..]
        .iter()
        .position(|f| f.id == NMT && f.len == 2 && f.data[..2] == [0x01, 0x01])
        .map(|i| hb_emcy + i)
        .expect("NMT start to node 1 after the rotor's EMCY");
    assert!(
        frames[start..]
            .iter()
            .any(|f| f.id == RPDO1 && f.u16_at(0) & 0x0080 != 0),
        "no fault-reset edge after the NMT start"
    );
    // The last TPDO1 before the freeze: the one followed by the longest silence of TPDO1s.
    let tpdos: Vec<usize> = (0..frames.len())
        .filter(|&i| frames[i].id == TPDO1)
        .collect();
    let last_tpdo = tpdos
        .windows(2)
        .max_by(|a, b| {
            let gap = |w: &[usize]| frames[w[1]].ts - frames[w[0]].ts;
            gap(a).total_cmp(&gap(b))
        })
        .map(|w| w[0])
        .expect("TPDO1s on the wire");
    // The missed cycles before the limit hold the last torque by design; the condition exists
    // from the SYNC of the limit-th cycle without TPDO1.
    let nth_sync = frames[last_tpdo..]
        .iter()
        .enumerate()
        .filter(|(_, f)| f.id == SYNC)
        .nth(TPDO_LIMIT - 1)
        .map(|(i, _)| last_tpdo + i)
        .expect("SYNCs after the last TPDO1");
    assert_reaction(&frames, nth_sync, "TPDO missing");
}

#[test]
#[ignore = "needs vcan0: run through scripts/with-vcan"]
fn emcy_then_fault_reset() {
    let _g = serial();
    let cap = Capture::start(&iface());
    let at = format!("{INJECT_SYNC}sync");
    let mut rig = Rig::start("piidd-h.toml", "", &["--lockstep", "--fault-at", &at]);
    long_move(&mut rig);
    let st = rig.wait_state("fault", Duration::from_secs(90));
    rig.expect_fault(&st, "EMCY 0x2310");
    rig.wait_record("fault: EMCY from the drive", Duration::from_secs(10));
    rig.fault_reset_to_holding();
    let frames = cap.finish();
    let e = emcy_index(&frames, 0x2310).expect("EMCY 0x2310 on the wire");
    assert_at_sync(&frames, e, INJECT_SYNC, 0, "EMCY 0x2310");
    assert_reaction(&frames, e, "EMCY");
    // The rotor acknowledged the reset with EMCY 0x0000.
    assert!(emcy_index(&frames, 0x0000).is_some_and(|i| i > e));
}

#[test]
#[ignore = "needs vcan0: run through scripts/with-vcan"]
fn statusword_fault_without_emcy() {
    let _g = serial();
    let cap = Capture::start(&iface());
    // The rotor answers each SYNC 20 ms late (inside the 100 ms window); the test answers SYNCs at
    // once with a TPDO1 of statusword Fault (0x0008) at the last position the rotor reported, and
    // a copy of the rotor's last TPDO2 (velocity and torque actual). The daemon keeps the newest
    // TPDO1 of the window and closes it when TPDO1 and TPDO2 both came: the forged pair closes it,
    // and the rotor's answers come after, stale. The forging thread runs SCHED_FIFO above the
    // daemon's loop where it may. On a slow machine the rotor's pair may still come first (the
    // daemon then drops the forged frames as stale): the test forges again at the next SYNC,
    // until the daemon disables the drive.
    let mut rig = Rig::start("pid.toml", "", &["--lockstep", "--tpdo-delay-us", "20000"]);
    long_move(&mut rig);
    std::thread::sleep(Duration::from_millis(200));
    let fifo = FifoPriority::raise(90);
    let fd = raw_can::open(&iface(), 20_000);
    let t0 = Instant::now();
    let mut last_pos = None;
    let mut last_tpdo2 = None;
    let mut forged = 0;
    while t0.elapsed() < Duration::from_secs(10) {
        match raw_can::read(fd) {
            Some(f) if f.id == TPDO1 && f.u16_at(0) & 0x004F != 0x0008 => {
                last_pos = Some(f.i32_at(2))
            }
            Some(f) if f.id == TPDO2 => last_tpdo2 = Some(f),
            Some(f) if f.id == SYNC => {
                if let (Some(p), Some(t2)) = (last_pos, last_tpdo2) {
                    let mut d = [0u8; 6];
                    d[..2].copy_from_slice(&0x0008u16.to_le_bytes());
                    d[2..].copy_from_slice(&p.to_le_bytes());
                    raw_can::write(fd, TPDO1, &d);
                    raw_can::write(fd, TPDO2, &t2.data[..t2.len]);
                    forged += 1;
                }
            }
            Some(f) if f.id == RPDO1 && !f.active_rpdo() && forged > 0 => break,
            _ => {}
        }
    }
    // SAFETY: closing our own descriptor.
    unsafe { libc::close(fd) };
    drop(fifo);
    assert!(forged > 0, "no SYNC/TPDO1 seen to answer");
    eprintln!("forged {forged} TPDO1/TPDO2 pairs before the daemon disabled the drive");
    let st = rig.wait_state("fault", Duration::from_secs(10));
    assert_fault_state(&st, "drive reports Fault");
    rig.wait_record("fault: drive reports Fault", Duration::from_secs(10));
    rig.fault_reset_to_holding();
    let frames = cap.finish();
    // The forged frame the daemon acted on: the last TPDO1 with statusword Fault before the first
    // disabling RPDO1 that follows a forged frame.
    let is_forged = |f: &Frame| f.id == TPDO1 && f.u16_at(0) & 0x004F == 0x0008;
    let first = frames.iter().position(is_forged).expect("the forged TPDO1");
    let disabled = frames[first..]
        .iter()
        .position(|f| f.id == RPDO1 && !f.active_rpdo())
        .map(|i| first + i)
        .expect("a disabling RPDO1 after the forged TPDO1");
    let f = frames[..disabled]
        .iter()
        .rposition(is_forged)
        .expect("the forged TPDO1");
    assert!(
        frames.iter().all(|f| f.id != EMCY),
        "an EMCY was sent: the fault is not the statusword's alone"
    );
    assert_reaction(&frames, f, "statusword fault");
}

#[test]
#[ignore = "needs vcan0: run through scripts/with-vcan"]
fn following_error_over_the_limit_then_fault_reset() {
    let _g = serial();
    let cap = Capture::start(&iface());
    // The PID lags the trapezoid's 500 rad/s² ramp by far more than 1 mrad.
    let limit = 0.001;
    let mut rig = Rig::start(
        "pid.toml",
        &format!("following_error_limit = {limit}\n"),
        &["--lockstep"],
    );
    rig.command(r#"{"cmd":"move","target":80.0}"#);
    let st = rig.wait_state("fault", Duration::from_secs(20));
    assert_fault_state(&st, "following error");
    let rec = rig.wait_record(
        "fault: following error over the limit",
        Duration::from_secs(10),
    );
    let rows = rig.csv(&rec);
    // The first sample over the limit is the last of the move: the fault acts in its cycle.
    let over = rows
        .iter()
        .position(|r| r[3].abs() > limit)
        .expect("|e| > limit");
    assert_eq!(
        over,
        rows.len() - 1,
        "samples after |e| first exceeded the limit"
    );
    let theta = rows[over][2];
    rig.fault_reset_to_holding();
    let frames = cap.finish();
    // The TPDO1 that carried that θ: the last one with it before the loop first disabled the
    // drive (θ stays near 0 for the first cycles of the move, as it did while holding).
    let counts = (theta * CPR / std::f64::consts::TAU).round() as i32;
    let rpdos: Vec<usize> = (0..frames.len())
        .filter(|&i| frames[i].id == RPDO1)
        .collect();
    let disable = rpdos
        .windows(2)
        .find(|w| frames[w[0]].active_rpdo() && !frames[w[1]].active_rpdo())
        .map(|w| w[1])
        .expect("the loop disabled the drive");
    let t = frames[..disable]
        .iter()
        .rposition(|f| f.id == TPDO1 && f.i32_at(2) == counts)
        .expect("the TPDO1 of the faulting cycle");
    assert_reaction(&frames, t, "following error");
}

#[test]
#[ignore = "needs vcan0: run through scripts/with-vcan"]
fn encoder_jump() {
    let _g = serial();
    let cap = Capture::start(&iface());
    // ±400000 counts of noise (±2.4 rad) per sample; 100 rad/s (the preset's move speed, which
    // [safety].max_speed must not be below) allows 0.6 rad per period.
    let max_speed = 100.0;
    let mut rig = Rig::spawn_on(
        "pid.toml",
        &format!("max_speed = {max_speed}\n"),
        &["--lockstep", "--encoder-jitter", "400000"],
    );
    // The noise is there from the first sample: the fault comes as the loop closes.
    let st = rig.wait_state("fault", Duration::from_secs(60));
    assert_fault_state(&st, "encoder jump");
    assert!(rig.daemon.alive());
    let frames = cap.finish();
    // The first TPDO1 in Operation enabled whose step from the previous exceeds what max_speed
    // allows in one period.
    let allowed = max_speed * TS * CPR / std::f64::consts::TAU;
    let tp: Vec<usize> = (0..frames.len())
        .filter(|&i| frames[i].id == TPDO1 && enabled(frames[i].u16_at(0)))
        .collect();
    let jump = tp
        .windows(2)
        .find(|w| f64::from(frames[w[1]].i32_at(2) - frames[w[0]].i32_at(2)).abs() > allowed)
        .map(|w| w[1])
        .expect("a jump on the wire");
    assert_reaction(&frames, jump, "encoder jump");
}

#[test]
#[ignore = "needs vcan0: run through scripts/with-vcan"]
fn sigterm_is_graceful() {
    graceful(libc::SIGTERM, "SIGTERM");
}

#[test]
#[ignore = "needs vcan0: run through scripts/with-vcan"]
fn sigint_is_graceful() {
    graceful(libc::SIGINT, "SIGINT");
}

fn graceful(sig: libc::c_int, name: &str) {
    let _g = serial();
    let cap = Capture::start(&iface());
    let mut rig = Rig::start("pid.toml", "", &["--lockstep"]);
    long_move(&mut rig);
    std::thread::sleep(Duration::from_millis(300));
    rig.daemon.signal(sig);
    let st = rig
        .daemon
        .wait(Duration::from_secs(20))
        .unwrap_or_else(|| rig.fail(&format!("the daemon did not exit on {name}")));
    if !st.success() {
        rig.fail(&format!("{name}: exit {st:?}"));
    }
    let frames = cap.finish();
    let last_rpdo = frames.iter().rposition(|f| f.id == RPDO1).unwrap();
    let f = frames[last_rpdo];
    assert_eq!(
        (f.u16_at(0), f.i16_at(2)),
        (0, 0),
        "last RPDO1: controlword, torque"
    );
    let nmt = frames
        .iter()
        .rposition(|f| f.id == NMT && f.len == 2 && f.data[..2] == [0x80, 0x01])
        .expect("NMT enter pre-operational to node 1");
    assert!(nmt > last_rpdo, "NMT pre-operational before the last RPDO1");
    // The move in progress was closed in the records; the loop's figures were written.
    let rec = rig.wait_record("fault: daemon shutdown", Duration::from_secs(2));
    assert!(!rig.csv(&rec).is_empty());
    assert!(rig.records.join("loop.json").is_file());
    assert!(!rig.socket.exists() || UnixStream::connect(&rig.socket).is_err());
}

#[test]
#[ignore = "needs vcan0: run through scripts/with-vcan"]
fn sigkill_rotor_stops_itself() {
    let _g = serial();
    let cap = Capture::start(&iface());
    let mut rig = Rig::start("pid.toml", "", &["--lockstep"]);
    long_move(&mut rig);
    std::thread::sleep(Duration::from_millis(300));
    rig.daemon.signal(libc::SIGKILL);
    rig.daemon.wait(Duration::from_secs(5)).expect("killed");
    // The rotor's consumer of the host heartbeat (or its SYNC watchdog) times out: EMCY 0x8130.
    cap.wait_for(Duration::from_secs(10), |f| {
        f.id == EMCY && f.len == 8 && f.u16_at(0) == 0x8130
    })
    .unwrap_or_else(|| rig.fail("no EMCY 0x8130 after SIGKILL"));
    let mut bus = SocketCanBus::open(&iface()).unwrap();
    let sw = probe::read(&mut bus, NodeId::new(1).unwrap(), 0x6041, 0)
        .and_then(|d| d.to_u16())
        .expect("0x6041");
    assert_eq!(
        Cia402State::from_statusword(sw),
        Some(Cia402State::Fault),
        "statusword {sw:#06x}"
    );
    assert!(rig.rotor.alive());
    drop(cap);
}

#[test]
#[ignore = "needs vcan0: run through scripts/with-vcan"]
fn sighup_applies_valid_gains_bumplessly() {
    let _g = serial();
    let mut rig = Rig::start("pid.toml", "", &["--lockstep"]);
    // A 300 rad move cruises at 100 rad/s for 2.8 s; there the integral term carries the viscous
    // torque B·ω = 0.145 N·m alone (type-2 loop: e → 0), so doubling ki without a bumpless
    // transfer would step M by 0.145 N·m.
    rig.command(r#"{"cmd":"move","target":300.0}"#);
    rig.wait_state("moving", Duration::from_secs(10));
    std::thread::sleep(Duration::from_millis(1000));
    let text = config_text(&rig.dir, "pid.toml", "").replace("ki = 0.005", "ki = 0.01");
    std::fs::write(&rig.config, text).unwrap();
    rig.daemon.signal(libc::SIGHUP);
    let applied = rig.wait_log("new gains in effect", 1, Duration::from_secs(10));
    let k: u64 = applied[0]
        .split("cycle=")
        .nth(1)
        .and_then(|s| s.split_whitespace().next())
        .and_then(|s| s.parse().ok())
        .unwrap_or_else(|| rig.fail(&format!("no cycle in {:?}", applied[0])));
    let g = rig.request(r#"{"cmd":"gains"}"#);
    assert_eq!(g["gains"]["ki"], 0.01, "{g}");
    let rec = rig.wait_record("completed", Duration::from_secs(30));
    let rows = rig.csv(&rec);
    let t_change = k as f64 * TS;
    let i = rows
        .iter()
        .position(|r| (r[0] - t_change).abs() < TS / 2.0)
        .unwrap_or_else(|| rig.fail(&format!("no sample at t = {t_change}")));
    assert!(i >= 5 && i + 5 < rows.len());
    let speed = (rows[i + 1][1] - rows[i - 1][1]) / (rows[i + 1][0] - rows[i - 1][0]);
    assert!(
        (speed - 100.0).abs() < 1.0,
        "the change fell outside the cruise (θ_ref' = {speed})"
    );
    for j in i - 3..i + 4 {
        let dm = rows[j + 1][4] - rows[j][4];
        assert!(
            dm.abs() < 0.02,
            "M steps by {dm} N·m at t = {} (gains changed at {t_change})",
            rows[j + 1][0]
        );
    }
    assert!(rig.daemon.alive());
}

#[test]
#[ignore = "needs vcan0: run through scripts/with-vcan"]
fn sighup_refuses_bad_files_and_keeps_the_gains() {
    let _g = serial();
    let mut rig = Rig::start("piidd-h.toml", "", &["--lockstep"]);
    let before = rig.request(r#"{"cmd":"gains"}"#)["gains"].clone();
    let good = config_text(&rig.dir, "piidd-h.toml", "");
    // An unstable explicit PII½DD½ set: `fracaxis stability` finds roots at |arg σ| = 31° < 45°.
    let tune = good.find("[controller.tune]").unwrap();
    let traj = good.find("[trajectory]").unwrap();
    let unstable = format!(
        "{}kp = 0.001\nki = 10.0\nkd = 0.001\nkhi = 0.01\nkhd = 0.001\n\n{}",
        &good[..tune],
        &good[traj..]
    );
    let sampled_unstable = format!(
        "{}kp = 25.0\nki = 0.5\nkd = 3.5\nkhi = 0.0\nkhd = 0.0\n\n{}",
        &good[..tune],
        &good[traj..]
    );
    let cases = [
        (
            "broken TOML",
            good.replace("kp = 0.25", "kp = = 0.25"),
            "fracaxis.toml",
        ),
        (
            "period in ms",
            good.replace("period = 0.006", "period = 6"),
            "period",
        ),
        ("unstable gains", unstable, "unstable"),
        // Stable in the continuous ideal (Matignon), unstable as sampled at 6 ms: the gate's
        // sampled-loop criterion refuses it (spectral radius 8.2 for this PID-like set).
        (
            "sampled-unstable gains",
            sampled_unstable,
            "sampled loop unstable",
        ),
        (
            "rho out of range",
            good.replace("rho = 4.0", "rho = 1000.0"),
            "rho",
        ),
    ];
    for (n, (what, text, needle)) in cases.iter().enumerate() {
        std::fs::write(&rig.config, text).unwrap();
        rig.daemon.signal(libc::SIGHUP);
        let lines = rig.wait_log("reload refused", n + 1, Duration::from_secs(10));
        let line = &lines[n];
        assert!(line.contains(needle), "{what}: {line}");
        assert!(rig.daemon.alive(), "{what}: the daemon died");
        assert_eq!(rig.status().state.word(), "holding", "{what}");
        // `fracaxis ctl gains` reports the old gains.
        let out = Command::new(fracaxis_bin())
            .args(["ctl", "--config"])
            .arg(rig.config_for_ctl())
            .args(["gains", "--json"])
            .output()
            .unwrap();
        assert!(out.status.success(), "{what}: ctl: {out:?}");
        let v: Value = serde_json::from_slice(&out.stdout).unwrap();
        assert_eq!(v["gains"], before, "{what}: the gains changed");
        eprintln!("{what}: refused: {line}");
    }
    assert!(rig.log_lines("new gains in effect").is_empty());
}

impl Rig {
    /// A config for `fracaxis ctl` (the daemon's own file may be broken on purpose).
    fn config_for_ctl(&self) -> PathBuf {
        let p = self.dir.join("ctl.toml");
        if !p.exists() {
            std::fs::write(&p, config_text(&self.dir, "pid.toml", "").replace("\r", "")).unwrap();
        }
        p
    }
}

/// `fracaxis identify --record CSV [--friction] --json` on a record of the rig; its JSON.
fn identify_record(rig: &Rig, record: &Value, friction: bool) -> Value {
    let p = rig.record_csv(record);
    let mut cmd = Command::new(fracaxis_bin());
    cmd.args(["identify", "--record"]).arg(&p).arg("--json");
    if friction {
        cmd.arg("--friction");
    }
    let out = cmd.output().unwrap();
    if !out.status.success() {
        rig.fail(&format!(
            "fracaxis identify on {}: {}",
            p.display(),
            String::from_utf8_lossy(&out.stderr)
        ));
    }
    let text = String::from_utf8_lossy(&out.stdout);
    serde_json::from_str(text.lines().last().unwrap_or_default())
        .unwrap_or_else(|e| rig.fail(&format!("identify's JSON {text:?}: {e}")))
}

#[test]
#[ignore = "needs vcan0: run through scripts/with-vcan"]
fn identification_move_identifies_the_rotor_not_the_model() {
    let _g = serial();
    // The daemon's [plant] is the paper's (J = 1.04e-3, B = 1.45e-3); the rotor's own physics
    // ([rotor], which the daemon ignores) are J +20 %, B −30 %, then also c = 0.02 N·m.
    let (j, b) = (1.04e-3 * 1.2, 1.45e-3 * 0.7);
    for coulomb in [0.0, 0.02] {
        let friction = coulomb > 0.0;
        let extra = format!("\n[rotor]\ninertia = {j:e}\ndamping = {b:e}\ncoulomb = {coulomb}\n");
        let mut rig = Rig::start("pid.toml", &extra, &["--lockstep"]);
        let out = Command::new(fracaxis_bin())
            .args(["ctl", "--config"])
            .arg(&rig.config)
            .args(["identify", "--json"])
            .output()
            .unwrap();
        if !out.status.success() {
            rig.fail(&format!("ctl identify: {out:?}"));
        }
        let plan: Value = serde_json::from_slice(&out.stdout).unwrap();
        let plan = &plan["identify"];
        eprintln!("identification move: {plan}");
        assert!(plan["peak_torque"].as_f64().unwrap() <= 0.5 * 3.4);
        rig.wait_state("moving", Duration::from_secs(10));
        // 12 s of lockstep cycles; the emulated VM may step them slower than real time.
        let rec = rig.wait_record("completed", Duration::from_secs(300));
        assert_eq!(rec["missing"], 0, "{rec}");
        let rows = rig.csv(&rec);
        let duration = plan["duration"].as_f64().unwrap();
        assert!(rows.len() as f64 >= duration / TS, "{} rows", rows.len());
        // It moved around where it was and came back there.
        let (first, last) = (rows[0][1], rows[rows.len() - 1][1]);
        assert!((first - last).abs() < 1e-9, "{first} … {last}");
        let id = identify_record(&rig, &rec, friction);
        let (ij, ib) = (
            id["inertia"].as_f64().unwrap(),
            id["damping"].as_f64().unwrap(),
        );
        let (ej, eb) = (ij / j - 1.0, ib / b - 1.0);
        eprintln!(
            "rotor J {j:.4e} B {b:.4e} c {coulomb}: identified J {ij:.6e} ({:+.4} %), B {ib:.6e} ({:+.4} %), c {}, rms {} rad, {} samples",
            ej * 100.0,
            eb * 100.0,
            id["coulomb"],
            id["rms_rad"],
            id["samples"]
        );
        // Held to the rotor's own [rotor] J, B and c. The rotor runs in lockstep and the record
        // keeps every digit, so the fit is as exact as in memory (tests/identify_move.rs: within
        // 3.2e-6 measured; 3e-5 allowed): the only misfit is the encoder's rounding to a count,
        // rms q/√12 with q = 2π/2²⁰ rad (config/pid.toml's counts_per_rev).
        const REL: f64 = 3e-5;
        assert!(ej.abs() < REL, "J off by {ej:+.2e}");
        assert!(eb.abs() < REL, "B off by {eb:+.2e}");
        if friction {
            let ic = id["coulomb"].as_f64().unwrap();
            assert!((ic / coulomb - 1.0).abs() < REL, "c = {ic} N·m");
        }
        let q = std::f64::consts::TAU / f64::from(1u32 << 20) / 12f64.sqrt();
        let rms = id["rms_rad"].as_f64().unwrap();
        assert!(
            (rms / q - 1.0).abs() < 0.1,
            "rms {rms:.3e} rad, the count rounding alone gives {q:.3e} rad"
        );
        assert!(rig.daemon.alive());
    }
}

/// The host torque limit on the wire: `[drive].max_torque` = 0.34 N·m is written to the
/// rotor's 0x6072 (100 ‰ of 3.4 N·m, read back by SDO here too), no RPDO1 of the paper's PID
/// move carries more than 100 ‰ (the PID asks up to 0.69 N·m, 202 ‰), the record marks the
/// saturated cycles and the status counts them and names the limit's source.
#[test]
#[ignore = "needs vcan0: run through scripts/with-vcan"]
fn max_torque_limits_every_rpdo_and_saturation_is_reported() {
    let _g = serial();
    let cap = Capture::start(&iface());
    // At 0.34 N·m the axis cannot follow the 500 rad/s² ramp: no following-error fault here.
    let mut rig = Rig::spawn_with(
        "pid.toml",
        "max_torque = 0.34\n",
        "following_error_limit = 1000.0\n",
        &["--lockstep"],
    );
    rig.wait_state("holding", procs::PROCESS_START);
    rig.command(r#"{"cmd":"move","target":80.0,"record":2.0}"#);
    let rec = rig.wait_record("completed", Duration::from_secs(120));
    let flags = rig.csv_flags(&rec);
    let saturated = flags.iter().filter(|f| f[0]).count();
    assert!(saturated > 10, "saturated cycles {saturated}");
    assert_eq!(rec["saturated_cycles"].as_u64(), Some(saturated as u64));
    let m_max = rec["m_max"].as_f64().unwrap();
    assert!((m_max - 0.34).abs() < 1e-9, "M_max {m_max}");
    let st = rig.status();
    let limit = st.torque_limit.expect("the status names the limit");
    assert!((limit.value - 0.34).abs() < 1e-12, "{limit:?}");
    assert_eq!(
        limit.source,
        fracaxis::limits::TorqueLimitSource::DriveMaxTorque
    );
    assert!(st.saturated_cycles >= saturated as u64);
    drop(rig);
    let frames = cap.finish();
    let over = frames
        .iter()
        .filter(|f| f.id == RPDO1 && f.len >= 4)
        .map(|f| f.u16_at(2) as i16)
        .filter(|t| t.abs() > 100)
        .count();
    assert_eq!(over, 0, "RPDO1s beyond 100 ‰");
    // The bring-up wrote 0x6072 = 100: an SDO download to node 1 (0x601) of 6072:00.
    let wrote = frames.iter().any(|f| {
        f.id == 0x601 && f.len == 8 && f.data[1] == 0x72 && f.data[2] == 0x60 && f.u16_at(4) == 100
    });
    assert!(wrote, "no SDO write of 0x6072 = 100");
}

/// Soft travel limits over the bus: a move beyond `[safety].max_position` is refused with the
/// figures; a move to just inside whose overshoot crosses the limit (where: the offline
/// as-driven simulation of the same lockstep move) is braked, then faulted naming the limit,
/// the record ends in that fault and the drive is disabled.
#[test]
#[ignore = "needs vcan0: run through scripts/with-vcan"]
fn crossing_a_soft_limit_brakes_then_faults() {
    let _g = serial();
    let dir = std::env::temp_dir();
    let target = 10.0;
    let text = config_text(&dir, "pid.toml", "").replace("distance = 80.0", "distance = 10.0");
    let c = fracaxis::config::Config::parse(&text, Path::new("x.toml")).unwrap();
    let spec = fracaxis::sim::SimSpec::as_driven(&c).unwrap();
    let trace = fracaxis::sim::simulate(&spec, true).unwrap().trace;
    let peak = trace.iter().map(|s| s.theta).fold(f64::MIN, f64::max);
    assert!(peak > target + 0.05, "the PID overshoots: {peak}");
    let limit = target + 0.5 * (peak - target);
    let cap = Capture::start(&iface());
    let mut rig = Rig::start(
        "pid.toml",
        &format!("min_position = -1.0\nmax_position = {limit}\n"),
        &["--lockstep"],
    );
    let r = rig.request(&format!(r#"{{"cmd":"move","target":{}}}"#, limit + 1.0));
    assert_eq!(r["ok"], false, "{r}");
    assert!(
        r.to_string().contains("outside the soft travel limits"),
        "{r}"
    );
    rig.command(&format!(r#"{{"cmd":"move","target":{target}}}"#));
    let st = rig.wait_state("fault", Duration::from_secs(60));
    assert_fault_state(&st, &format!("soft travel limit {limit} rad crossed"));
    rig.wait_record("fault: soft travel limit crossed", Duration::from_secs(10));
    rig.wait_log(
        "braking to a stop on the host-side ramp, then fault",
        1,
        Duration::from_secs(5),
    );
    drop(rig);
    let frames = cap.finish();
    let last = frames.iter().rev().find(|f| f.id == RPDO1).expect("RPDO1s");
    assert!(!last.active_rpdo(), "the drive is left disabled");
}

/// The zero file of the single axis ("axis") in the rig directory `dir`.
fn zero_file(dir: &Path) -> PathBuf {
    dir.join("state").join("axis.zero.json")
}

fn kept_zero(dir: &Path) -> f64 {
    let text = std::fs::read_to_string(zero_file(dir)).unwrap();
    let v: Value = serde_json::from_str(&text).unwrap();
    assert_eq!(v["axis"], "axis", "{text}");
    v["zero"].as_f64().unwrap()
}

fn leave_zero(dir: &Path, zero: f64) {
    std::fs::create_dir_all(dir.join("state")).unwrap();
    std::fs::write(
        zero_file(dir),
        format!("{{\"axis\":\"axis\",\"zero\":{zero}}}\n"),
    )
    .unwrap();
}

/// The host-side zero end to end: a zero kept in `[daemon].state` is loaded by `fracaxis run`
/// (the rotor at rest at 0 rad reads −0.5 rad from a zero of 0.5 rad), `ctl home` over the
/// control socket makes the current position 0 and rewrites the file; with
/// `[drive].homing_method = 37` the drive itself is homed at bring-up and the kept zero, which
/// was measured against the drive's old reference, is cleared in memory and in its file.
#[test]
#[ignore = "needs vcan0: run through scripts/with-vcan"]
fn kept_zero_ctl_home_and_drive_homing() {
    let _g = serial();
    let rig = Rig::spawn_prepared("pid.toml", "", "", &["--lockstep"], |d| leave_zero(d, 0.5));
    let mut rig = rig;
    let st = rig.wait_state("holding", procs::PROCESS_START);
    assert_eq!(st.zero, 0.5, "{st:?}");
    assert!((st.position + 0.5).abs() < 1e-3, "{st:?}");
    rig.command(r#"{"cmd":"home"}"#);
    // The loop takes the zero at its next cycle and the status follows its telemetry: wait.
    let t0 = Instant::now();
    let st = loop {
        let st = rig.status();
        if st.zero != 0.5 || t0.elapsed() > Duration::from_secs(10) {
            break st;
        }
        std::thread::sleep(Duration::from_millis(50));
    };
    assert!(st.position.abs() < 1e-3, "{st:?}");
    assert!(
        st.zero.abs() < 1e-3,
        "the drive's position, ≈ 0 rad: {st:?}"
    );
    assert_eq!(kept_zero(&rig.dir), st.zero, "the file holds the new zero");
    drop(rig);

    let rig = Rig::spawn_prepared(
        "pid.toml",
        "homing_method = 37\nhoming_timeout_ms = 20000\n",
        "",
        &["--lockstep"],
        |d| leave_zero(d, 0.5),
    );
    let mut rig = rig;
    let st = rig.wait_state("holding", procs::PROCESS_START);
    assert_eq!(st.zero, 0.0, "cleared after the drive's homing: {st:?}");
    assert!(st.position.abs() < 1e-3, "{st:?}");
    assert_eq!(kept_zero(&rig.dir), 0.0, "the file is cleared too");
    rig.wait_log(
        "drive homed on its current position",
        1,
        Duration::from_secs(5),
    );
    rig.wait_log("the drive was homed at bring-up", 1, Duration::from_secs(5));
}

/// Statusword bit 11 over the bus: a rotor whose internal limit (40 ‰ = 0.136 N·m, below its
/// 0x6072) clamps what the PID asks on the paper's move reports bit 11; the daemon counts those
/// cycles in the record's `drive_limit` column and `drive_limit_cycles`, and in `ctl status`.
#[test]
#[ignore = "needs vcan0: run through scripts/with-vcan"]
fn drive_internal_limit_bit_11_is_recorded() {
    let _g = serial();
    let rig = Rig::start(
        "pid.toml",
        "following_error_limit = 1000.0\n",
        &["--lockstep", "--internal-limit", "40"],
    );
    rig.command(r#"{"cmd":"move","target":80.0,"record":2.0}"#);
    let rec = rig.wait_record("completed", Duration::from_secs(120));
    let flags = rig.csv_flags(&rec);
    let limited = flags.iter().filter(|f| f[1]).count();
    assert!(limited > 10, "cycles with bit 11: {limited}");
    assert_eq!(rec["drive_limit_cycles"].as_u64(), Some(limited as u64));
    assert!(rig.status().drive_limit_cycles >= limited as u64);
}

/// Statusword bit 12 over the bus: from SYNC INJECT_SYNC on, the rotor ignores the target torque and
/// clears bit 12 in cyclic synchronous torque; after `tpdo_missing_limit` such TPDO1s the daemon
/// faults, naming it, and disables the drive.
#[test]
#[ignore = "needs vcan0: run through scripts/with-vcan"]
fn target_ignored_bit_12_faults() {
    let _g = serial();
    let cap = Capture::start(&iface());
    let mut rig = Rig::start(
        "pid.toml",
        "",
        &[
            "--lockstep",
            "--ignore-target-at",
            &format!("{INJECT_SYNC}sync"),
        ],
    );
    long_move(&mut rig);
    let st = rig.wait_state("fault", Duration::from_secs(90));
    assert_fault_state(&st, "drive ignores the target torque");
    drop(rig);
    let frames = cap.finish();
    // The first TPDO1 in Operation enabled with bit 12 clear, then the reaction.
    let first = frames
        .iter()
        .position(|f| f.id == TPDO1 && enabled(f.u16_at(0)) && f.u16_at(0) & SW_TARGET_USED == 0)
        .expect("a TPDO1 in Operation enabled with bit 12 clear");
    assert_at_sync(
        &frames,
        first,
        INJECT_SYNC,
        0,
        "the first TPDO1 without bit 12",
    );
    let n = frames[first..]
        .iter()
        .take_while(|f| f.id != RPDO1 || f.active_rpdo())
        .filter(|f| f.id == TPDO1)
        .count();
    assert!(
        n <= TPDO_LIMIT + 1,
        "{n} TPDO1s before the drive was disabled (limit {TPDO_LIMIT})"
    );
}

/// `fracaxis ctl bode` against the real daemon over vcan0, both excitations: the rotor's own
/// `[rotor]` J +20 % and B −30 % from the daemon's `[plant]`; every coherent point (γ² ≥ 0.95)
/// of the measured P within 0.5 dB and 3° of that rotor's discrete plant as the loop sees it
/// (the closed form of tests/bode_measured.rs: the ZOH of J θ'' + B θ' = M, no whole period of
/// delay in lockstep), and not the `[plant]` the daemon was given.
#[test]
#[ignore = "needs vcan0: run through scripts/with-vcan"]
fn ctl_bode_measures_the_rotors_plant_by_either_excitation() {
    let _g = serial();
    let (j, b) = (1.04e-3 * 1.2, 1.45e-3 * 0.7);
    // (re, im) arithmetic: this crate's tests have no complex type.
    let mul = |a: (f64, f64), b: (f64, f64)| (a.0 * b.0 - a.1 * b.1, a.0 * b.1 + a.1 * b.0);
    let div = |a: (f64, f64), b: (f64, f64)| {
        let n = b.0 * b.0 + b.1 * b.1;
        ((a.0 * b.0 + a.1 * b.1) / n, (a.1 * b.0 - a.0 * b.1) / n)
    };
    // |P| in dB and ∠P in degrees.
    let plant = |j: f64, b: f64, w: f64| {
        let a = b / j;
        let phi = (-a * TS).exp();
        let alpha = (1.0 - phi) / a;
        let g_w = (1.0 - phi) / b;
        let g_th = (TS - alpha) / b;
        let x = ((w * TS).cos(), -(w * TS).sin());
        let c = alpha * g_w - phi * g_th;
        let num = mul(x, (g_th + c * x.0, c * x.1));
        let den = mul((1.0 - x.0, -x.1), (1.0 - phi * x.0, -phi * x.1));
        let p = div(num, den);
        (
            10.0 * (p.0 * p.0 + p.1 * p.1).log10(),
            p.1.atan2(p.0).to_degrees(),
        )
    };
    let extra = format!("\n[rotor]\ninertia = {j:e}\ndamping = {b:e}\n");
    let mut rig = Rig::start("pid.toml", &extra, &["--lockstep"]);
    for excite in ["reference", "torque"] {
        rig.wait_state("holding", Duration::from_secs(60));
        let out_dir = rig.dir.join(format!("bode-{excite}"));
        let out = Command::new(fracaxis_bin())
            .args(["ctl", "--config"])
            .arg(&rig.config)
            .args(["bode", "--excite", excite, "--json", "--out"])
            .arg(&out_dir)
            .output()
            .unwrap();
        if !out.status.success() {
            rig.fail(&format!("ctl bode --excite {excite}: {out:?}"));
        }
        let m: Value = serde_json::from_slice(&out.stdout)
            .unwrap_or_else(|e| rig.fail(&format!("ctl bode's JSON: {e}: {out:?}")));
        for f in ["record.csv", "bode.csv", "bode.svg"] {
            assert!(out_dir.join(f).is_file(), "{excite}: no {f}");
        }
        let points = m["points"].as_array().unwrap();
        let (mut good, mut off_model) = (0, false);
        for p in points {
            let (w, db, deg, coh) = (
                p["w"].as_f64().unwrap(),
                p["p_db"].as_f64().unwrap(),
                p["p_deg"].as_f64().unwrap(),
                p["coherence"].as_f64().unwrap(),
            );
            off_model |= (db - plant(1.04e-3, 1.45e-3, w).0).abs() > 0.5;
            if coh < 0.95 {
                continue;
            }
            good += 1;
            let (want_db, want_deg) = plant(j, b, w);
            let ddb = db - want_db;
            let mut dp = deg - want_deg;
            dp -= 360.0 * ((dp + 180.0) / 360.0).floor();
            eprintln!("{excite}: ω {w:8.3}  γ² {coh:.6}  ΔdB {ddb:+.2e}  Δdeg {dp:+.2e}");
            assert!(
                ddb.abs() < 0.5 && dp.abs() < 3.0,
                "{excite}: {ddb} dB, {dp}° at {w}"
            );
        }
        assert!(
            good >= 8,
            "{excite}: {good} coherent points of {}",
            points.len()
        );
        assert!(
            off_model,
            "{excite}: the measurement matches [plant], not the rotor"
        );
        assert!(m["measured"]["crossover"].as_f64().is_some(), "{m}");
    }
    // The daemon recorded each run as a move too.
    let t0 = Instant::now();
    let completed = || {
        rig.moves()
            .iter()
            .filter(|v| v["outcome"].as_str() == Some("completed"))
            .count()
    };
    while completed() < 2 && t0.elapsed() < Duration::from_secs(60) {
        std::thread::sleep(Duration::from_millis(100));
    }
    assert_eq!(completed(), 2, "{:?}", rig.moves());
    assert!(rig.daemon.alive());
}
