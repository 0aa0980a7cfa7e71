//! The daemon (`fracaxis run`) against the virtual rotor over a real SocketCAN interface (vcan0;
//! name from `FRACAXIS_CAN_IF`), as processes: what needs the kernel's CAN or a process boundary
//! (signals, a restart that reads a kept file, the `fracaxis ctl` client over the socket against
//! the real daemon binary). Run through `scripts/can-tests`, which builds both binaries and boots
//! a VM with vcan where the kernel has no CAN.
//!
//! What stays here, and why:
//! - `sigterm_is_graceful`, `sigint_is_graceful`: the signal to the daemon process, its exit
//!   status, the socket gone, `loop.json` and the move closed as "daemon shutdown" on disk.
//! - `sigkill_rotor_stops_itself`: the daemon process killed outright; the rotor process alone
//!   on the bus faults itself (EMCY 0x8130), read back by SDO over SocketCAN.
//! - `sighup_applies_valid_gains_bumplessly`, `sighup_refuses_bad_files_and_keeps_the_gains`:
//!   SIGHUP, the review of the file on disk, the daemon's log lines, `ctl gains` over the socket.
//! - `identification_move_identifies_the_rotor_not_the_model`: `ctl identify` over the socket,
//!   then `fracaxis identify` on the record the daemon wrote.
//! - `kept_zero_ctl_home_and_drive_homing`: a zero kept in `[daemon].state` read at start,
//!   `ctl home` rewriting it, a second daemon start clearing it after the drive's homing.
//! - `ctl_bode_measures_the_rotors_plant_by_either_excitation`: `ctl bode` over the socket.
//!
//! Moved to the in-process rig on simulated time (tests/axis_sim_faults.rs: the daemon's axis
//! handle and move recorder behind the real cycle and drive driver, tests/support/axis_daemon.rs),
//! the same facts with exact cycle and SYNC counts where this file could only bound them:
//! `drive_heartbeat_lost`, `tpdo_missing_then_fault_reset`, `emcy_then_fault_reset`,
//! `statusword_fault_without_emcy`, `following_error_over_the_limit_then_fault_reset`,
//! `encoder_jump`, `max_torque_limits_every_rpdo_and_saturation_is_reported`,
//! `crossing_a_soft_limit_brakes_then_faults`, `drive_internal_limit_bit_11_is_recorded`,
//! `target_ignored_bit_12_faults` (each test there says which it was). The drive-side timing
//! of those faults is in tests/axis_sim_timing.rs too; the bring-up over real frames stays in
//! tests/can_drive.rs and sim/tests/can_commission.rs.
//!
//! What each test here checks comes from the bus itself, seen by a raw CAN_RAW listener with
//! kernel time stamps (RPDO1 0x201 = controlword + target torque, EMCY 0x081, NMT 0x000), from
//! the move records and from the daemon's own log — never from the daemon's earlier output. All
//! tests share vcan0 and node 1, and the rotor in lockstep advances on every SYNC on the wire,
//! so they run one at a time (a process-wide lock).

use std::os::unix::net::UnixStream;
use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::{Duration, Instant};

use fracaxis::bus::socketcan::SocketCanBus;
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
use raw_can::Capture;
use rig::{Rig, HB_FACTOR, HB_MS};

const RPDO1: u32 = 0x201;
const EMCY: u32 = 0x081;
const NMT: u32 = 0x000;
/// Ts of the presets, s.
const TS: f64 = 0.006;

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
        Self::spawn_prepared(base, "", extra, rotor_args, |_| {})
    }

    /// [`Rig::spawn_on`] with `drive_extra` lines in the preset's `[drive]`, and `prepare` run on the rig's fresh directory before either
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

    /// The CSV of a record: rows of t, θ_ref, θ, e, M, latency (then the 0/1 columns `saturated`
    /// and `drive_limit`; `velocity_actual` and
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
}

/// Start a long move (the presets cruise at 100 rad/s: 6000 rad is 60 s, 10000 cycles).
fn long_move(rig: &mut Rig) {
    rig.command(r#"{"cmd":"move","target":6000.0}"#);
    rig.wait_state("moving", Duration::from_secs(10));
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
