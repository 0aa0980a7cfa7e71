//! Several axes on one bus over a real SocketCAN interface (vcan0; name from `FRACAXIS_CAN_IF`):
//! the daemon (`fracaxis run` with `[[axis]]` tables) against one `virtual-rotor` process serving
//! every node (`--node-id 1,2[,3]`, each node the plant of its `[[axis]]`). Run through
//! `scripts/can-tests`.
//!
//! What is checked comes from the bus (a raw CAN_RAW listener), the move records and the
//! daemon's replies — never from the daemon's earlier output:
//! - one SYNC per period: between two SYNCs every drive sends exactly one TPDO1 and gets exactly
//!   one RPDO1;
//! - a move of two axes begun together with `--together` ends together (their references reach
//!   their targets on the same cycle), though their distances differ;
//! - a fault on one of three axes is handled by the policy: stop-all brings every axis to fault,
//!   this-axis leaves the others holding and moving.
//!
//! The rotor runs in lockstep (`[drive].lockstep`): the emulated VM's stalls cost time, not
//! exchanges. The tests share the interface, so they run one at a time.

use std::os::unix::net::UnixStream;
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use serde_json::Value;

#[path = "support/procs.rs"]
mod procs;
#[path = "support/raw_can.rs"]
mod raw_can;
#[path = "support/rig.rs"]
mod rig;

use procs::{iface, serial, socket_path};
use raw_can::{Capture, Frame};
use rig::Rig;

const SYNC: u32 = 0x080;
/// The SYNC at which the rotor's injected fault fires (`--fault-at 1000sync`): the daemon's cycle
/// 999, 6 s of cycles after its loop starts however long the bring-up of the axes took (the
/// SYNCs begin with the loop); the tests look for it once every axis holds.
const FAULT_SYNC: u64 = 1000;

/// A configuration of `axes` (name, node, J, B) with its files in `dir`.
fn config_text(dir: &Path, policy: &str, axes: &[(&str, u8, f64, f64)]) -> String {
    let mut s = format!(
        "[controller]\nlaw = \"piidd\"\nperiod = 0.006\nmemory = 6\n\n\
         [controller.tune]\nkp = 0.25\nki = 0.005\nkd = 0.035\nrho = 4.0\ncriterion = \"H\"\n\n\
         [trajectory]\nkind = \"trapezoid\"\naccel = 500.0\nspeed = 100.0\ndistance = 80.0\n\n\
         [drive]\ninterface = {:?}\nrated_torque = 3.4\ncounts_per_rev = 1048576\n\
         lockstep = true\ntpdo_timeout_us = 100000\nboot_timeout_ms = 30000\n\
         heartbeat_ms = 250\nhost_heartbeat_ms = 250\nheartbeat_timeout_factor = 4\n\
         tpdo_missing_limit = 3\n\n\
         [daemon]\nsocket = {:?}\nrecords = {:?}\nlog_level = \"info\"\nfault_policy = {policy:?}\n\n\
         [safety]\noverrun_limit = 1000\n",
        iface(),
        socket_path(dir).display().to_string(),
        dir.join("records").display().to_string(),
    );
    for (name, node, j, b) in axes {
        s += &format!(
            "\n[[axis]]\nname = {name:?}\nnode_id = {node}\n[axis.plant]\ninertia = {j:e}\ndamping = {b:e}\n"
        );
    }
    s
}

impl Rig {
    /// The daemon and one rotor process serving every node of `axes` (name, node, J, B), in a
    /// fresh directory; wait until every axis holds.
    fn start(policy: &str, axes: &[(&str, u8, f64, f64)], rotor_args: &[&str]) -> Self {
        let dir = rig::fresh_dir();
        let config = config_text(&dir, policy, axes);
        let nodes: Vec<u8> = axes.iter().map(|a| a.1).collect();
        let args: Vec<&str> = std::iter::once("--lockstep")
            .chain(rotor_args.iter().copied())
            .collect();
        let mut rig = Rig::spawn(dir, &config, &nodes, &args);
        let names: Vec<&str> = axes.iter().map(|a| a.0).collect();
        rig.wait_states(&names, "holding", procs::PROCESS_START);
        rig
    }

    /// The state word of each axis (`ctl status` of all).
    fn states(&self) -> Vec<(String, String, Value)> {
        let r = self.request(r#"{"cmd":"status"}"#);
        let Some(axes) = r["axes"].as_object() else {
            self.fail(&format!("status of several axes: {r}"))
        };
        axes.iter()
            .map(|(n, v)| {
                (
                    n.clone(),
                    v["state"].as_str().unwrap_or("").to_string(),
                    v.clone(),
                )
            })
            .collect()
    }

    /// Wait until every axis of `names` is in state `word`.
    fn wait_states(&mut self, names: &[&str], word: &str, timeout: Duration) {
        let t0 = Instant::now();
        let mut last = Vec::new();
        while t0.elapsed() < timeout {
            if let Some(st) = self.daemon.exited() {
                self.fail(&format!("the daemon exited ({st}) waiting for {word}"));
            }
            if UnixStream::connect(&self.socket).is_ok() {
                last = self.states();
                if names
                    .iter()
                    .all(|n| last.iter().any(|(m, w, _)| m == n && w == word))
                {
                    return;
                }
            }
            std::thread::sleep(Duration::from_millis(100));
        }
        self.fail(&format!(
            "axes {names:?} not all {word} within {timeout:?}: {last:?}"
        ))
    }

    /// The CSV rows (t, θ_ref, …) of the first move record of axis `name` with outcome `outcome`.
    fn record_rows(&self, name: &str, outcome: &str) -> Vec<[f64; 2]> {
        let dir = self.dir.join("records").join(name);
        let t0 = Instant::now();
        while t0.elapsed() < Duration::from_secs(30) {
            let jsonl = std::fs::read_to_string(dir.join("moves.jsonl")).unwrap_or_default();
            for line in jsonl.lines() {
                let Ok(v) = serde_json::from_str::<Value>(line) else {
                    continue;
                };
                if v["outcome"]
                    .as_str()
                    .is_some_and(|o| o.starts_with(outcome))
                {
                    let csv = v["csv"].as_str().unwrap();
                    let p = dir.join(csv);
                    let p = if p.exists() { p } else { PathBuf::from(csv) };
                    let text = std::fs::read_to_string(&p).unwrap();
                    return text
                        .lines()
                        .skip(1)
                        .map(|l| {
                            let v: Vec<f64> = l.split(',').map(|x| x.parse().unwrap()).collect();
                            [v[0], v[1]]
                        })
                        .collect();
                }
            }
            std::thread::sleep(Duration::from_millis(100));
        }
        self.fail(&format!(
            "no {outcome} record of axis {name} in {}",
            dir.display()
        ))
    }
}

/// Between consecutive SYNCs, each node's TPDO1 (0x180 + n) and RPDO1 (0x200 + n) exactly once.
fn assert_one_exchange_per_sync(frames: &[Frame], nodes: &[u8]) {
    let syncs: Vec<usize> = frames
        .iter()
        .enumerate()
        .filter(|(_, f)| f.id == SYNC)
        .map(|(i, _)| i)
        .collect();
    assert!(syncs.len() > 50, "only {} SYNCs seen", syncs.len());
    // The last round may be cut off by the end of the capture.
    for (rounds, w) in syncs.windows(2).enumerate() {
        let between = &frames[w[0] + 1..w[1]];
        for &n in nodes {
            for (base, what) in [(0x180u32, "TPDO1"), (0x200u32, "RPDO1")] {
                let c = between
                    .iter()
                    .filter(|f| f.id == base + u32::from(n))
                    .count();
                assert_eq!(
                    c, 1,
                    "{c} {what}s of node {n} between SYNCs {} and {} (round {rounds})",
                    w[0], w[1]
                );
            }
        }
    }
}

#[test]
#[ignore = "needs vcan0: run through scripts/with-vcan"]
fn two_axes_one_sync_per_period_and_moves_begun_together_end_together() {
    let _g = serial();
    let mut rig = Rig::start(
        "stop-all",
        &[("a", 1, 1.04e-3, 1.45e-3), ("b", 2, 2.08e-3, 2.90e-3)],
        &[],
    );
    let cap = Capture::start(&iface());
    // 2 rad and 6 rad at 500 rad/s², 100 rad/s: triangles of 2·√(d/a) = 0.126 s and 0.219 s on
    // their own; together both last 0.219 s.
    let r =
        rig.request(r#"{"cmd":"move","targets":{"a":2.0,"b":6.0},"together":true,"record":1.0}"#);
    assert_eq!(r["ok"], true, "{r}");
    std::thread::sleep(Duration::from_millis(500));
    rig.wait_states(&["a", "b"], "holding", Duration::from_secs(60));
    let frames = cap.finish();
    assert_one_exchange_per_sync(&frames, &[1, 2]);
    // The references reach their targets on the same cycle.
    let end = |name: &str, target: f64| -> f64 {
        let rows = rig.record_rows(name, "completed");
        let t0 = rows[0][0];
        rows.iter()
            .find(|r| (r[1] - target).abs() < 1e-9)
            .map(|r| r[0] - t0)
            .unwrap_or_else(|| rig.fail(&format!("axis {name} never reached {target}")))
    };
    let (ta, tb) = (end("a", 2.0), end("b", 6.0));
    let own_a = 2.0 * (2.0f64 / 500.0).sqrt();
    let own_b = 2.0 * (6.0f64 / 500.0).sqrt();
    assert!(
        (ta - tb).abs() <= 0.0061,
        "the moves end {ta:.4} s and {tb:.4} s after their start: not together"
    );
    assert!(
        (tb - own_b).abs() <= 0.0121 && (ta - own_a).abs() > 0.05,
        "durations {ta:.4} s, {tb:.4} s; on their own {own_a:.4} s, {own_b:.4} s"
    );
}

#[test]
#[ignore = "needs vcan0: run through scripts/with-vcan"]
fn a_fault_on_one_of_three_axes_stops_all_by_default() {
    let _g = serial();
    let at = format!("{FAULT_SYNC}sync");
    let mut rig = Rig::start(
        "stop-all",
        &[
            ("a", 1, 1.04e-3, 1.45e-3),
            ("b", 2, 2.08e-3, 2.90e-3),
            ("c", 3, 1.04e-3, 1.45e-3),
        ],
        &["--fault-node", "2", "--fault-at", &at],
    );
    let cap = Capture::start(&iface());
    rig.wait_states(&["a", "b", "c"], "fault", Duration::from_secs(90));
    let frames = cap.finish();
    let states = rig.states();
    let reason = |n: &str| {
        states
            .iter()
            .find(|(m, _, _)| m == n)
            .map(|(_, _, v)| v["reason"].as_str().unwrap_or("").to_string())
            .unwrap()
    };
    assert!(reason("b").contains("EMCY 0x2310"), "{states:?}");
    for n in ["a", "c"] {
        assert!(reason(n).contains("axis b faulted"), "{n}: {states:?}");
    }
    // Every drive's last RPDO1 carries torque 0 with Disable voltage.
    for n in [1u32, 2, 3] {
        let last = frames
            .iter()
            .rev()
            .find(|f| f.id == 0x200 + n)
            .unwrap_or_else(|| rig.fail(&format!("no RPDO1 of node {n}")));
        assert_eq!(
            (last.len, &last.data[..4]),
            (4, &[0u8, 0, 0, 0][..]),
            "node {n}: {last:?}"
        );
    }
}

#[test]
#[ignore = "needs vcan0: run through scripts/with-vcan"]
fn with_policy_this_axis_the_other_axis_runs_on() {
    let _g = serial();
    let at = format!("{FAULT_SYNC}sync");
    let mut rig = Rig::start(
        "this-axis",
        &[("a", 1, 1.04e-3, 1.45e-3), ("b", 2, 2.08e-3, 2.90e-3)],
        &["--fault-node", "2", "--fault-at", &at],
    );
    rig.wait_states(&["b"], "fault", Duration::from_secs(90));
    let states = rig.states();
    assert!(
        states.iter().any(|(n, w, _)| n == "a" && w == "holding"),
        "{states:?}"
    );
    let r = rig.request(r#"{"cmd":"move","target":1.0,"axis":"a","record":0.5}"#);
    assert_eq!(r["ok"], true, "{r}");
    let rows = rig.record_rows("a", "completed");
    assert!(
        rows.iter().any(|r| (r[1] - 1.0).abs() < 1e-9),
        "axis a did not move to 1 rad after b's fault"
    );
}
