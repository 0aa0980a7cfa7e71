//! The rig the daemon-and-rotor CAN tests share: a fresh directory, a configuration in it with the
//! emulated VM's lockstep and supervision settings, the `virtual-rotor` process and the daemon
//! (`fracaxis run`) started on it, requests on the daemon's control socket, and the waits on its
//! state, its log and its move records. Include it beside `procs.rs` (`#[path =
//! "support/procs.rs"] mod procs;` and `#[path = "support/rig.rs"] mod rig;` at the test's root).
//! Tests only: panics, with both processes' logs, on what a test cannot go on without; it checks
//! nothing about the daemon itself, which is each test's business.
#![allow(dead_code)]

use std::fs::File;
use std::io::{BufRead, BufReader, Write};
use std::os::unix::net::UnixStream;
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::sync::atomic::{AtomicU32, Ordering};
use std::time::{Duration, Instant};

use fracaxis::axis::service::AxisStatus;
use serde_json::Value;

use crate::procs::{self, fracaxis_bin, iface, socket_path, OnDrop, Proc};

/// The rig's heartbeat period (both ways), ms, and the periods until one is lost: the emulated
/// VM's scheduling stalls reach 0.3 s.
pub const HB_MS: u32 = 250;
pub const HB_FACTOR: u32 = 8;
/// The rig's consecutive missing TPDO1s before the fault.
pub const TPDO_LIMIT: usize = 3;
/// The rig's TPDO window after SYNC, µs. The daemon is told the rotor runs in lockstep
/// (`[drive].lockstep`): it may wait past the period, so the emulated VM's stalls cost time, not
/// exchanges; a missing TPDO then means the rotor really did not answer.
pub const TPDO_TIMEOUT_US: u32 = 100_000;

/// The text of the preset `name` of the repository's config/.
pub fn preset(name: &str) -> String {
    let p = concat!(env!("CARGO_MANIFEST_DIR"), "/../config/").to_string() + name;
    std::fs::read_to_string(&p).unwrap_or_else(|e| panic!("read {p}: {e}"))
}

/// A fresh, empty directory named for the test binary, with `records/` in it.
pub fn fresh_dir() -> PathBuf {
    static N: AtomicU32 = AtomicU32::new(0);
    let dir = std::env::temp_dir().join(format!(
        "{}-{}-{}",
        env!("CARGO_CRATE_NAME").replace('_', "-"),
        std::process::id(),
        N.fetch_add(1, Ordering::Relaxed)
    ));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(dir.join("records")).unwrap();
    dir
}

/// The preset `base` (whose last table is `[drive]`) with `drive_extra` and the rig's `[drive]`
/// settings, a `[daemon]` table pointing into `dir` followed by `daemon_extra`, and a `[safety]`
/// table followed by `safety_extra` (each: lines of that table's keys).
pub fn config_text(
    dir: &Path,
    base: &str,
    drive_extra: &str,
    daemon_extra: &str,
    safety_extra: &str,
) -> String {
    let base = preset(base) + drive_extra;
    assert!(
        base.rfind("[drive]") > base.rfind("[sim]"),
        "the preset must end with [drive]"
    );
    format!(
        "{base}interface = {:?}\n# The VM's CPU is emulated: lockstep, and the TPDO may take its time.\n\
         lockstep = true\ntpdo_timeout_us = {TPDO_TIMEOUT_US}\n\
         # A cold VM loads the rotor's binary slowly: wait for its boot-up.\nboot_timeout_ms = 30000\n\
         # Its scheduling stalls reach 0.3 s: supervision with room ({HB_MS} ms × {HB_FACTOR}, \
         {TPDO_LIMIT} TPDOs).\nheartbeat_ms = {HB_MS}\nhost_heartbeat_ms = {HB_MS}\n\
         heartbeat_timeout_factor = {HB_FACTOR}\ntpdo_missing_limit = {TPDO_LIMIT}\n\n\
         [daemon]\nsocket = {:?}\nrecords = {:?}\nstate = {:?}\nlog_level = \"info\"\n{daemon_extra}\n\
         # The VM's loop overruns often; only the tests' own faults may end it.\n\
         [safety]\noverrun_limit = 1000\n{safety_extra}",
        iface(),
        socket_path(dir).display().to_string(),
        dir.join("records").display().to_string(),
        dir.join("state").display().to_string(),
    )
}

/// The `virtual-rotor` command serving `nodes` on the interface with the configuration `config`;
/// its stdout discarded. The caller adds its options and where stderr goes.
pub fn rotor_command(nodes: &[u8], config: &Path) -> Command {
    let nodes: Vec<String> = nodes.iter().map(u8::to_string).collect();
    let mut c = Command::new(procs::workspace_bin("virtual-rotor"));
    c.args(["--interface", &iface(), "--node-id", &nodes.join(",")])
        .arg("--config")
        .arg(config)
        .stdout(Stdio::null());
    c
}

/// The rotor, the daemon, their files.
pub struct Rig {
    pub dir: PathBuf,
    pub config: PathBuf,
    pub socket: PathBuf,
    pub records: PathBuf,
    pub log: PathBuf,
    pub rotor_started: Instant,
    // Drop order: the daemon first (it is the SYNC producer), then the rotor.
    pub daemon: Proc,
    pub rotor: Proc,
}

impl Rig {
    /// In `dir` (from [`fresh_dir`]), with `config` written there: the rotor serving `nodes` with
    /// `rotor_args` (its log rotor.log), and once every node is heard, the daemon (its log
    /// daemon.log); no wait beyond that. On drop the daemon is killed, the rotor terminated.
    pub fn spawn(dir: PathBuf, config: &str, nodes: &[u8], rotor_args: &[&str]) -> Self {
        let config_path = dir.join("fracaxis.toml");
        std::fs::write(&config_path, config).unwrap();
        let rotor_started = Instant::now();
        let rotor = Proc::new(
            rotor_command(nodes, &config_path)
                .args(rotor_args)
                .stderr(Stdio::from(File::create(dir.join("rotor.log")).unwrap()))
                .spawn()
                .expect("start virtual-rotor"),
            OnDrop::Terminate(Duration::from_secs(10)),
        );
        // The rotor up before the daemon looks for its nodes' boot-ups or heartbeats.
        for &n in nodes {
            procs::await_heard(n);
        }
        let log = dir.join("daemon.log");
        let daemon = Proc::new(
            Command::new(fracaxis_bin())
                .args(["run", "--config"])
                .arg(&config_path)
                .env("RUST_LOG", "info")
                .env("NO_COLOR", "1")
                .stdout(Stdio::null())
                .stderr(Stdio::from(File::create(&log).unwrap()))
                .spawn()
                .expect("start fracaxis run"),
            OnDrop::Kill,
        );
        Rig {
            socket: socket_path(&dir),
            records: dir.join("records"),
            dir,
            config: config_path,
            log,
            rotor_started,
            daemon,
            rotor,
        }
    }

    pub fn log_text(&self) -> String {
        std::fs::read_to_string(&self.log).unwrap_or_default()
    }

    /// Panic with `what` and both processes' logs.
    pub fn fail(&self, what: &str) -> ! {
        let rotor = std::fs::read_to_string(self.dir.join("rotor.log")).unwrap_or_default();
        panic!(
            "{what}\n--- daemon log ---\n{}\n--- rotor log ---\n{rotor}",
            self.log_text()
        );
    }

    /// One request on the control socket, its reply.
    pub fn request(&self, line: &str) -> Value {
        let s = UnixStream::connect(&self.socket)
            .unwrap_or_else(|e| self.fail(&format!("connect {}: {e}", self.socket.display())));
        s.set_read_timeout(Some(Duration::from_secs(10))).unwrap();
        (&s).write_all(format!("{line}\n").as_bytes()).unwrap();
        let mut reply = String::new();
        BufReader::new(&s).read_line(&mut reply).unwrap();
        serde_json::from_str(&reply).unwrap_or_else(|e| self.fail(&format!("reply {reply:?}: {e}")))
    }

    /// A request that must succeed.
    pub fn command(&self, line: &str) {
        let r = self.request(line);
        if r["ok"] != true {
            self.fail(&format!("{line}: {r}"));
        }
    }

    /// `status`'s `status` object as it was sent.
    pub fn status_json(&self) -> Value {
        let r = self.request(r#"{"cmd":"status"}"#);
        if r["ok"] != true {
            self.fail(&format!("status: {r}"));
        }
        r["status"].clone()
    }

    /// `status`'s `status` object, read as the daemon's type.
    pub fn status(&self) -> AxisStatus {
        let v = self.status_json();
        serde_json::from_value(v.clone()).unwrap_or_else(|e| self.fail(&format!("status {v}: {e}")))
    }

    /// Wait until the daemon reports state `word`; the status then. A fault counts only when
    /// asked for; the daemon's exit ends the wait.
    pub fn wait_state(&mut self, word: &str, timeout: Duration) -> AxisStatus {
        let t0 = Instant::now();
        let mut last = None;
        while t0.elapsed() < timeout {
            if let Some(st) = self.daemon.exited() {
                self.fail(&format!(
                    "the daemon exited ({st}) while waiting for {word}"
                ));
            }
            if UnixStream::connect(&self.socket).is_ok() {
                let st = self.status();
                if st.state.word() == word {
                    return st;
                }
                if st.state.word() == "fault" {
                    self.fail(&format!("fault while waiting for {word}: {st:?}"));
                }
                last = Some(st);
            }
            std::thread::sleep(Duration::from_millis(50));
        }
        self.fail(&format!(
            "no state {word} within {timeout:?}; last {last:?}"
        ))
    }

    /// Every whole line of moves.jsonl so far (the recorder may be writing the last one).
    pub fn moves(&self) -> Vec<Value> {
        std::fs::read_to_string(self.records.join("moves.jsonl"))
            .unwrap_or_default()
            .lines()
            .filter_map(|l| serde_json::from_str(l).ok())
            .collect()
    }

    /// The moves.jsonl line of a move whose outcome begins with `prefix`, within `timeout`.
    pub fn wait_record(&self, prefix: &str, timeout: Duration) -> Value {
        let t0 = Instant::now();
        while t0.elapsed() < timeout {
            if let Some(v) = self
                .moves()
                .into_iter()
                .find(|v| v["outcome"].as_str().is_some_and(|o| o.starts_with(prefix)))
            {
                return v;
            }
            std::thread::sleep(Duration::from_millis(50));
        }
        self.fail(&format!(
            "no move record with outcome {prefix:?}: {:?}",
            self.moves()
        ))
    }

    /// The CSV file a moves.jsonl line names (relative to the records directory, or as given).
    pub fn record_csv(&self, record: &Value) -> PathBuf {
        let name = record["csv"]
            .as_str()
            .unwrap_or_else(|| self.fail(&format!("no csv field in {record}")));
        let p = self.records.join(name);
        if p.exists() {
            p
        } else {
            PathBuf::from(name)
        }
    }

    /// Lines of the daemon's log containing `needle`.
    pub fn log_lines(&self, needle: &str) -> Vec<String> {
        self.log_text()
            .lines()
            .filter(|l| l.contains(needle))
            .map(str::to_string)
            .collect()
    }

    /// The daemon's log lines containing `needle`, once there are `count`.
    pub fn wait_log(&self, needle: &str, count: usize, timeout: Duration) -> Vec<String> {
        let t0 = Instant::now();
        while t0.elapsed() < timeout {
            let l = self.log_lines(needle);
            if l.len() >= count {
                return l;
            }
            std::thread::sleep(Duration::from_millis(50));
        }
        self.fail(&format!("{count} log lines with {needle:?} not seen"))
    }
}
