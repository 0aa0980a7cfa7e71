//! The triggered scope and the flight recorder over a real SocketCAN interface (vcan0; name from
//! `FRACAXIS_CAN_IF`), the daemon (`fracaxis run`) against the virtual rotor in lockstep:
//!
//! - `fracaxis ctl scope --trigger move` armed before a move holds the pre-trigger samples
//!   (at least pre·f of them before `t_trigger`), and its CSV is the daemon's own move record
//!   sample for sample over their overlap: the same t, θ_ref, θ, e and M, character for character
//!   (both are written from the same cycle samples, the scope's through the control socket's
//!   JSON; any difference is a defect of one path).
//! - After an EMCY the rotor sends on its own (`--fault-at` a SYNC count), the fault's flight
//!   record is of the cycle that sent that SYNC and holds the
//!   `[daemon].flight_pre` seconds before the fault's cycle and `flight_post` after it, one
//!   sample per period without a gap, with the drive's torque 0 after the reaction; the fault's
//!   log line, `ctl status` and the move's line in moves.jsonl all name that file.
//!
//! The fault's cycle comes from the daemon's log line, the trigger's time from the scope's own
//! JSON; what is checked against them comes from files written by other paths (the recorder,
//! the flight recorder). Run through `scripts/can-tests`, which builds the binaries and boots a
//! VM with vcan where the kernel has no CAN. Both tests share vcan0 and node 1 (a lockstep rotor
//! advances on every SYNC on the wire): they run one at a time (a process-wide lock).

use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use serde_json::Value;

#[path = "support/procs.rs"]
mod procs;
#[path = "support/rig.rs"]
mod rig;

use procs::{fracaxis_bin, serial};
use rig::{Rig, HB_FACTOR, HB_MS};

/// Ts of the presets, s.
const TS: f64 = 0.006;
/// The SYNC at which the rotor sends its EMCY (`--fault-at 2000sync`): the daemon's cycle 1999
/// sends it (cycle k sends SYNC k + 1), 12 s of cycles after its loop starts however long the
/// bring-up took; the move begins as soon as the daemon holds, so it cruises well over
/// `flight_pre` before it.
const INJECT_SYNC: u64 = 2000;

/// Start the rotor (node 1, lockstep, with `rotor_args`) and the daemon on `base` with
/// `daemon_extra` lines in `[daemon]`; wait until the daemon holds.
fn start(base: &str, daemon_extra: &str, rotor_args: &[&str]) -> Rig {
    let dir = rig::fresh_dir();
    let config = rig::config_text(&dir, base, "", daemon_extra, "");
    let sync_timeout = (HB_MS * HB_FACTOR).to_string();
    let args: Vec<&str> = ["--lockstep", "--sync-timeout-ms", sync_timeout.as_str()]
        .into_iter()
        .chain(rotor_args.iter().copied())
        .collect();
    let mut rig = Rig::spawn(dir, &config, &[1], &args);
    rig.wait_state("holding", procs::PROCESS_START);
    rig
}

/// A CSV as its header's cells and its rows' cells, as written.
fn read_csv(path: &Path) -> (Vec<String>, Vec<Vec<String>>) {
    let text = std::fs::read_to_string(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    let mut lines = text.lines();
    let split = |l: &str| l.split(',').map(str::to_string).collect::<Vec<_>>();
    let header = split(lines.next().expect("a header"));
    (header, lines.map(split).collect())
}

fn num(cell: &str) -> f64 {
    cell.parse()
        .unwrap_or_else(|e| panic!("{cell:?} is not a number: {e}"))
}

/// The value of `key=` in a log line (tracing's field syntax).
fn field<'a>(line: &'a str, key: &str) -> Option<&'a str> {
    line.split_whitespace()
        .find_map(|w| w.strip_prefix(&format!("{key}=")))
}

/// How many periods `seconds` are.
fn periods(seconds: f64) -> usize {
    (seconds / TS + 1e-9).floor() as usize
}

/// Consecutive samples are one period apart (t = k·Ts): the rows where they are not.
fn gaps(ts: &[f64]) -> Vec<(f64, f64)> {
    ts.windows(2)
        .filter(|w| ((w[1] - w[0]) - TS).abs() > 1e-9)
        .map(|w| (w[0], w[1]))
        .collect()
}

#[test]
#[ignore = "needs vcan0: run through scripts/with-vcan"]
fn scope_on_move_holds_pre_trigger_and_matches_the_move_record() {
    let _g = serial();
    let (pre, post) = (0.5, 1.0);
    let mut rig = start("pid.toml", "", &[]);
    // The ring must hold the pre-trigger span before the move: wait for its cycles.
    let t0 = Instant::now();
    while rig.status_json()["cycles"].as_u64().unwrap_or(0) < 2 * periods(pre) as u64 {
        if t0.elapsed() > Duration::from_secs(60) {
            rig.fail("the loop did not run 2·pre s of cycles within 60 s");
        }
        std::thread::sleep(Duration::from_millis(100));
    }
    let out = rig.dir.join("scope-move");
    let mut scope = Command::new(fracaxis_bin())
        .args(["ctl", "--config"])
        .arg(&rig.config)
        .args(["scope", "--trigger", "move", "--pre", &pre.to_string()])
        .args(["--post", &post.to_string(), "--timeout", "300", "--out"])
        .arg(&out)
        .arg("--json")
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("start fracaxis ctl scope");
    // The scope arms when its request reaches the daemon; a move begun before that is not its
    // trigger, so the test moves again (back and forth) until the scope has answered.
    let mut answer = None;
    let mut target = 0.0;
    for _ in 0..4 {
        std::thread::sleep(Duration::from_secs(3));
        let closed = rig.moves().len();
        target = if target == 0.0 { 80.0 } else { 0.0 };
        rig.command(&format!(
            r#"{{"cmd":"move","target":{target},"record":2.0}}"#
        ));
        // The move (80 rad, ~1 s) and its 2 s record take a few s of cycles; the VM may be
        // slower. Its record closed, the scope has had its post samples: it answers if armed.
        let t_move = Instant::now();
        while rig.moves().len() == closed {
            if t_move.elapsed() > Duration::from_secs(120) {
                rig.fail("the move's record did not close within 120 s");
            }
            std::thread::sleep(Duration::from_millis(100));
        }
        rig.wait_state("holding", Duration::from_secs(30));
        let t_answer = Instant::now();
        while answer.is_none() && t_answer.elapsed() < Duration::from_secs(10) {
            if scope.try_wait().unwrap().is_some() {
                answer = Some(());
            }
            std::thread::sleep(Duration::from_millis(100));
        }
        if answer.is_some() {
            break;
        }
    }
    if answer.is_none() {
        let _ = scope.kill();
        rig.fail(&format!(
            "ctl scope did not answer after 4 moves: {:?}",
            scope.wait_with_output().unwrap()
        ));
    }
    let output = scope.wait_with_output().unwrap();
    if !output.status.success() {
        rig.fail(&format!("ctl scope: {output:?}"));
    }
    let reply: Value = serde_json::from_slice(&output.stdout)
        .unwrap_or_else(|e| rig.fail(&format!("ctl scope's JSON: {e}: {output:?}")));
    eprintln!("scope: {reply}");
    assert_eq!(reply["trigger"], "move", "{reply}");
    let t_trigger = reply["t_trigger"].as_f64().expect("t_trigger");
    let csv = PathBuf::from(reply["csv"].as_str().expect("csv"));
    assert!(PathBuf::from(reply["svg"].as_str().expect("svg")).is_file());
    let (header, rows) = read_csv(&csv);
    assert_eq!(
        header,
        [
            "t [s]",
            "theta_ref [rad]",
            "theta [rad]",
            "e [rad]",
            "m [N·m]"
        ],
        "the scope's default channels"
    );
    assert_eq!(rows.len() as u64, reply["samples"].as_u64().unwrap());
    let ts: Vec<f64> = rows.iter().map(|r| num(&r[0])).collect();
    let before = ts.iter().filter(|&&t| t < t_trigger).count();
    let after = ts.iter().filter(|&&t| t > t_trigger).count();
    eprintln!(
        "scope: {before} samples before t_trigger = {t_trigger} s, {after} after, {} dropped",
        reply["dropped"]
    );
    assert!(
        before >= periods(pre),
        "{before} samples before the trigger, pre·f = {}",
        periods(pre)
    );
    assert!(
        after >= periods(post),
        "{after} samples after it, post·f = {}",
        periods(post)
    );
    if reply["dropped"] == 0 {
        assert_eq!(gaps(&ts), [], "gaps in the scope's samples");
    }
    // The pre-trigger samples are the axis holding before the move: θ_ref does not change.
    let held: Vec<&Vec<String>> = rows.iter().filter(|r| num(&r[0]) < t_trigger).collect();
    assert!(
        held.iter().all(|r| r[1] == held[0][1]),
        "θ_ref moved before the trigger"
    );

    // The daemon's record of the move the scope triggered on: the one whose first sample is
    // the trigger's.
    let t_wait = Instant::now();
    let (record, rec_rows) = loop {
        let found = rig.moves().into_iter().find_map(|m| {
            let p = rig.records.join(m["csv"].as_str()?);
            let (h, r) = read_csv(&p);
            (r.first().map(|r| num(&r[0])) == Some(t_trigger)).then_some((m, (h, r)))
        });
        if let Some(f) = found {
            break f;
        }
        if t_wait.elapsed() > Duration::from_secs(30) {
            rig.fail(&format!(
                "no move record begins at t_trigger = {t_trigger} s: {:?}",
                rig.moves()
            ));
        }
        std::thread::sleep(Duration::from_millis(100));
    };
    let (rec_header, rec_rows) = rec_rows;
    assert_eq!(
        &rec_header[..5],
        ["t", "theta_ref", "theta", "e", "M"],
        "the move record's columns"
    );
    eprintln!("move record: {record}");
    // Sample for sample over the overlap: every scope row from the trigger on is in the record
    // at its position, with the same t, θ_ref, θ, e and M as written.
    let first = ts
        .iter()
        .position(|&t| t == t_trigger)
        .expect("the trigger's row");
    let overlap = (rows.len() - first).min(rec_rows.len());
    assert!(
        overlap > periods(post),
        "overlap of {overlap} samples, post·f = {}",
        periods(post)
    );
    let mismatches: Vec<(usize, &Vec<String>, &[String])> = (0..overlap)
        .filter(|&i| rows[first + i][..] != rec_rows[i][..5])
        .map(|i| (i, &rows[first + i], &rec_rows[i][..5]))
        .collect();
    assert!(
        mismatches.is_empty(),
        "{} of {overlap} samples differ; first: {:?}",
        mismatches.len(),
        mismatches.first()
    );
    // The move moved: not a comparison of two constant traces.
    let thetas: Vec<f64> = rows[first..first + overlap]
        .iter()
        .map(|r| num(&r[2]))
        .collect();
    let span = thetas.iter().cloned().fold(f64::MIN, f64::max)
        - thetas.iter().cloned().fold(f64::MAX, f64::min);
    assert!(span > 10.0, "θ spans only {span} rad over the overlap");
    eprintln!("{overlap} samples identical in the scope and the move record");
    assert!(rig.daemon.alive());
}

#[test]
#[ignore = "needs vcan0: run through scripts/with-vcan"]
fn flight_record_after_emcy_holds_the_seconds_before_it() {
    let _g = serial();
    let mut rig = start(
        "pid.toml",
        "",
        &["--fault-at", &format!("{INJECT_SYNC}sync")],
    );
    let config = fracaxis::config::Config::parse(
        &std::fs::read_to_string(&rig.config).unwrap(),
        &rig.config,
    )
    .unwrap();
    let (pre, post) = (config.daemon.flight_pre, config.daemon.flight_post);
    assert_eq!(
        (pre, post),
        (2.0, 0.5),
        "[daemon]'s defaults, as issue 21 asks"
    );
    // A long move (6000 rad cruise at 100 rad/s): the fault comes in it.
    rig.command(r#"{"cmd":"move","target":6000.0}"#);
    rig.wait_state("moving", Duration::from_secs(10));
    let t0 = Instant::now();
    let st = loop {
        let st = rig.status_json();
        if st["state"] == "fault" {
            break st;
        }
        if t0.elapsed() > Duration::from_secs(90) {
            rig.fail(&format!("no fault: {st}"));
        }
        std::thread::sleep(Duration::from_millis(50));
    };
    let reason = st["reason"].as_str().unwrap_or_default();
    if !reason.contains("EMCY 0x2310") {
        rig.fail(&format!("fault {st}, want the rotor's EMCY 0x2310"));
    }
    // The fault's log line names the file and the fault's cycle.
    let armed = rig.wait_log("the fault's flight record", 1, Duration::from_secs(10));
    let file = field(&armed[0], "flight_record")
        .unwrap_or_else(|| rig.fail(&format!("no flight_record= in {:?}", armed[0])))
        .to_string();
    let k: u64 = field(&armed[0], "cycle")
        .and_then(|c| c.parse().ok())
        .unwrap_or_else(|| rig.fail(&format!("no cycle= in {:?}", armed[0])));
    assert!(
        file.starts_with("fault-") && file.ends_with("-axis.csv"),
        "{file}"
    );
    // The cycle that sent SYNC INJECT_SYNC: the rotor's EMCY comes before its TPDO1 answering
    // that SYNC, which the cycle waits for.
    assert_eq!(k, INJECT_SYNC - 1, "the fault's cycle");
    let t_fault = k as f64 * TS;
    // moves.jsonl names it for the move the fault ended.
    let rec = rig.wait_record("fault: EMCY from the drive", Duration::from_secs(10));
    assert_eq!(rec["flight"], file.as_str(), "{rec}");
    // Written once the post-fault samples have come; then `ctl status` names it too.
    let written = rig.wait_log("flight record written", 1, Duration::from_secs(60));
    assert!(written[0].contains(&file), "{}", written[0]);
    let st = rig.status_json();
    assert_eq!(st["flight_record"], file.as_str(), "{st}");
    let out = Command::new(fracaxis_bin())
        .args(["ctl", "--config"])
        .arg(&rig.config)
        .arg("status")
        .output()
        .unwrap();
    assert!(out.status.success(), "ctl status: {out:?}");
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(
        text.contains(&file),
        "ctl status does not name {file}: {text}"
    );

    let path = rig.records.join(&file);
    let (header, rows) = read_csv(&path);
    assert!(path.with_extension("svg").is_file(), "the SVG beside it");
    assert_eq!(
        header,
        fracaxis::daemon::records::CSV_COLUMNS,
        "the move records' columns"
    );
    let ts: Vec<f64> = rows.iter().map(|r| num(&r[0])).collect();
    let (first, last) = (ts[0], ts[ts.len() - 1]);
    eprintln!(
        "flight record {file}: {} samples, t = {first} … {last} s, fault at cycle {k} (t = {t_fault} s)",
        rows.len()
    );
    // The span before the fault: at least flight_pre less one period's rounding.
    assert!(
        t_fault - first >= pre * (1.0 - 0.01),
        "the record begins {} s before the fault, flight_pre = {pre} s",
        t_fault - first
    );
    assert!(
        last - t_fault >= post * (1.0 - 0.02),
        "the record ends {} s after the fault, flight_post = {post} s",
        last - t_fault
    );
    // One sample a period, the fault's own among them: the record is contiguous.
    assert_eq!(gaps(&ts), [], "gaps in the flight record");
    assert!(
        ts.contains(&t_fault),
        "the fault's own sample at {t_fault} s"
    );
    // Before the fault the axis was moving (the cruise, 100 rad/s); from two cycles after it the
    // loop commands torque 0 (the fault reaction, checked on the wire in tests/axis_sim_faults.rs).
    let i_fault = ts.iter().position(|&t| t == t_fault).unwrap();
    let speed = (num(&rows[i_fault - 1][1]) - num(&rows[0][1])) / (ts[i_fault - 1] - first);
    assert!(
        (speed - 100.0).abs() < 5.0,
        "θ_ref' = {speed} rad/s before the fault"
    );
    for r in &rows[i_fault + 2..] {
        assert_eq!(num(&r[4]), 0.0, "M after the fault's reaction: {r:?}");
    }
    assert!(rig.daemon.alive());
}
