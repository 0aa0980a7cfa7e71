//! The daemon's services behind the simulated rig (tests/support/axis_rig.rs): what `fracaxis
//! run` puts between the control socket and the RT cycle, in process and on simulated time. The
//! services' [`AxisHandle`] (what `ctl status` serialises and what `ctl move`, `ctl fault-reset`
//! … go through, so its fault reasons and refusals are the daemon's own texts) and the daemon's
//! move [`Recorder`] (with `[plant]`'s prediction, as `run` builds it: `moves.jsonl` and one CSV
//! per move in a temporary directory, removed when dropped) take every telemetry item of every
//! cycle in the order the services do (handle, then recorder). The frame log of the simulation is
//! on, so a test reads the wire as the VM's raw listener does, with simulated time stamps.
//!
//! What this does not bring up: the socket itself, signals, the reload review, sd_notify and the
//! flight recorder (the daemon's process boundary; sim/tests/can_daemon.rs keeps those).
#![allow(dead_code)]

use std::path::{Path, PathBuf};
use std::sync::atomic::AtomicU64;
use std::sync::Arc;

use fracaxis::axis::handle::AxisHandle;
use fracaxis::axis::service::{Axis, AxisCommand, AxisError, AxisState, AxisStatus};
use fracaxis::axis::{AxisEvent, FaultPolicy, Retune, Telemetry};
use fracaxis::bus::sim::{Direction, Logged, Sim};
use fracaxis::config::Config;
use fracaxis::control::LiveTuning;
use fracaxis::daemon::prediction::Predictor;
use fracaxis::daemon::records::{Recorder, MOVES_FILE};
use fracaxis::rotor::FaultInjection;
use fracaxis::rt::handoff::mailbox;
use fracaxis::rt::RtStats;
use serde_json::Value;

use crate::rig::{rig_on, AxisSpec, Rig};

/// Frames the log keeps (a minute of 6 ms cycles is about 40 000).
const LOG_FRAMES: usize = 1 << 20;

/// The rig with the daemon's services (see the module docs).
pub struct Daemon {
    pub rig: Rig,
    pub handle: AxisHandle,
    pub recorder: Recorder,
    pub dir: PathBuf,
    /// Every telemetry item, in order.
    pub seen: Vec<Telemetry>,
}

impl Drop for Daemon {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.dir);
    }
}

/// A fresh records directory for case `name` of this process.
fn records_dir(name: &str) -> PathBuf {
    static N: AtomicU64 = AtomicU64::new(0);
    let n = N.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
    let dir = std::env::temp_dir().join(format!(
        "fracaxis-axis-daemon-{}-{name}-{n}",
        std::process::id()
    ));
    let _ = std::fs::remove_dir_all(&dir);
    dir
}

impl Daemon {
    /// `config`'s axis (node 1) with `faults` in its rotor on `sim`, brought up through the
    /// composition root; the services as `run` builds them; the frame log on.
    pub fn on(sim: Sim, config: &Config, faults: FaultInjection, name: &str) -> Self {
        Self::with_spec(sim, AxisSpec::new(config, faults), name)
    }

    /// [`Daemon::on`] with the rotor's whole spec (its timing too).
    pub fn with_spec(sim: Sim, spec: AxisSpec, name: &str) -> Self {
        sim.log_frames(LOG_FRAMES);
        let c = spec.config.clone();
        let rig = rig_on(sim, &[spec], FaultPolicy::default()).expect("bring-up");
        let tuning = LiveTuning {
            gains: c.controller.gains,
            filter: c.controller.filter,
        };
        let handle = AxisHandle::new(
            0,
            rig.requests.0.clone(),
            // The rig's cycle reads the tuning mailbox the rig keeps (`Rig::gains`): tunings
            // set through this handle do not reach it (no case here retunes).
            mailbox(Retune { seq: 0, tuning }).0,
            Arc::new(RtStats::default()),
            tuning,
            c.controller.period,
            Arc::new(AtomicU64::new(1)),
        )
        .with_axis_names(Arc::from(vec!["axis".to_string()]));
        handle.set_limits(rig.limits[0]);
        let dir = records_dir(name);
        let recorder = Recorder::new(&dir, c.controller.period)
            .unwrap()
            .with_prediction(Predictor::of_config(&c).unwrap(), c.daemon.model_drift_pct);
        Self {
            rig,
            handle,
            recorder,
            dir,
            seen: Vec::new(),
        }
    }

    /// One cycle; its telemetry handed to the handle, then to the recorder, as the services do.
    pub fn step(&mut self) -> fracaxis::rt::CycleControl {
        let c = self.rig.step();
        for t in self.rig.telemetry.drain() {
            self.handle.absorb(&t);
            self.recorder.absorb(&t);
            if let Telemetry::Event {
                event: AxisEvent::TuningApplied { seq, .. },
                ..
            } = t
            {
                if let Some(tuning) = self.handle.tuning_of(seq) {
                    self.recorder.tuning_applied(tuning);
                }
            }
            self.seen.push(t);
        }
        c
    }

    /// Step until the status' state word is `word`, at most `limit` cycles; the status.
    pub fn until_state(&mut self, word: &str, limit: usize) -> AxisStatus {
        for _ in 0..limit {
            self.step();
            let st = self.status();
            if st.state.word() == word {
                return st;
            }
        }
        panic!(
            "not {word} within {limit} cycles (cycle {}): {:?}",
            self.rig.k,
            self.status()
        )
    }

    /// What `ctl status` reports.
    pub fn status(&self) -> AxisStatus {
        self.handle.status()
    }

    /// A command as the control socket hands it on.
    pub fn command(&self, cmd: AxisCommand) -> Result<(), AxisError> {
        self.handle.command(cmd)
    }

    /// `ctl move TARGET` (recorded as every move is), accepted.
    pub fn move_to(&self, target: f64) {
        self.command(AxisCommand::Move {
            target,
            record: None,
        })
        .unwrap_or_else(|e| panic!("move to {target}: {e}"));
    }

    /// `ctl fault-reset`, then step until the axis holds again (at most `limit` cycles).
    pub fn fault_reset_to_holding(&mut self, limit: usize) -> AxisStatus {
        self.command(AxisCommand::FaultReset).expect("fault-reset");
        self.until_state("holding", limit)
    }

    /// Step until a record whose outcome begins with `prefix` is written, at most `limit`
    /// cycles; that record.
    pub fn until_record(&mut self, prefix: &str, limit: usize) -> Value {
        for _ in 0..limit {
            self.step();
            if let Some(v) = self.find_record(prefix) {
                return v;
            }
        }
        panic!(
            "no record {prefix:?} within {limit} cycles: {:?}",
            self.moves()
        )
    }

    fn find_record(&self, prefix: &str) -> Option<Value> {
        self.moves()
            .into_iter()
            .find(|v| v["outcome"].as_str().is_some_and(|o| o.starts_with(prefix)))
    }

    /// The lines of `moves.jsonl` so far.
    pub fn moves(&self) -> Vec<Value> {
        std::fs::read_to_string(self.dir.join(MOVES_FILE))
            .unwrap_or_default()
            .lines()
            .map(|l| serde_json::from_str(l).unwrap())
            .collect()
    }

    /// The record whose outcome begins with `prefix`.
    pub fn record(&self, prefix: &str) -> Value {
        self.find_record(prefix)
            .unwrap_or_else(|| panic!("no record {prefix:?}: {:?}", self.moves()))
    }

    /// A record's CSV: its header and its rows of cells (empty cells as NaN).
    pub fn csv(&self, record: &Value) -> (Vec<String>, Vec<Vec<f64>>) {
        let p: &Path = record["csv"].as_str().expect("csv").as_ref();
        let p = if p.is_absolute() {
            p.to_path_buf()
        } else {
            self.dir.join(p)
        };
        let text = std::fs::read_to_string(&p).unwrap_or_else(|e| panic!("{}: {e}", p.display()));
        let mut lines = text.lines();
        let head: Vec<String> = lines
            .next()
            .unwrap()
            .split(',')
            .map(str::to_string)
            .collect();
        let rows = lines
            .map(|l| {
                let cells: Vec<f64> = l
                    .split(',')
                    .map(|c| {
                        if c.is_empty() {
                            f64::NAN
                        } else {
                            c.parse().unwrap()
                        }
                    })
                    .collect();
                assert_eq!(cells.len(), head.len(), "{l}");
                cells
            })
            .collect();
        (head, rows)
    }

    /// The column `name` of a record's CSV.
    pub fn column(&self, record: &Value, name: &str) -> Vec<f64> {
        let (head, rows) = self.csv(record);
        let i = head
            .iter()
            .position(|h| h == name)
            .unwrap_or_else(|| panic!("no column {name} in {head:?}"));
        rows.iter().map(|r| r[i]).collect()
    }

    /// The frame log so far.
    pub fn frames(&self) -> Vec<Logged> {
        self.rig.sim.logged()
    }
}

/// The status is the fault whose reason contains `reason`.
pub fn assert_fault(st: &AxisStatus, reason: &str) {
    match &st.state {
        AxisState::Fault { reason: r } => assert!(r.contains(reason), "fault {r:?}, want {reason}"),
        s => panic!("state {s:?}, want fault {reason}"),
    }
}

/// The frames the host sent with identifier `id` (lost to a wire rule or not: the host sent
/// them).
pub fn sent(log: &[Logged], id: u16) -> impl Iterator<Item = (usize, &Logged)> {
    log.iter()
        .enumerate()
        .filter(move |(_, l)| l.direction == Direction::ToNodes && l.frame.id == id)
}

/// An RPDO1 that does anything but "Disable voltage, torque 0" (controlword 0 and torque 0).
pub fn active_rpdo(l: &Logged) -> bool {
    let d = l.frame.data;
    u16::from_le_bytes([d[0], d[1]]) != 0 || i16::from_le_bytes([d[2], d[3]]) != 0
}

/// The fault reaction on the wire after log entry `from`: the RPDO1s of node 1 (0x201) that are
/// still active before the first one that disables, and that one's index. (The VM's check was
/// "at most two active, then a disabling one"; on simulated time the count is exact.)
pub fn reaction_after(log: &[Logged], from: usize) -> (usize, usize) {
    let mut active = 0;
    for (i, l) in sent(log, 0x201) {
        if i <= from {
            continue;
        }
        if active_rpdo(l) {
            active += 1;
        } else {
            return (active, i);
        }
    }
    panic!("no disabling RPDO1 after log entry {from}")
}

/// The index in the log of the host's SYNC number `n` (1 = the first).
pub fn sync_index(log: &[Logged], n: u64) -> usize {
    sent(log, 0x080)
        .nth(n as usize - 1)
        .map(|(i, _)| i)
        .unwrap_or_else(|| panic!("no SYNC {n} in the log"))
}

/// SYNCs the host sent before log entry `i`.
pub fn syncs_before(log: &[Logged], i: usize) -> u64 {
    sent(log, 0x080).take_while(|(j, _)| *j < i).count() as u64
}
