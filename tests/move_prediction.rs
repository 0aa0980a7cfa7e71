//! Each move beside its prediction ([`fracaxis::daemon::prediction`]), end to end without
//! hardware: the real AxisCycle and drive driver over the simulated bus against the virtual
//! rotor (tests/support/axis_rig.rs), every telemetry item handed to the daemon's
//! [`Recorder`] as the services hand it on, the record read back from `moves.jsonl`.
//!
//! - With the rotor equal to `[plant]` the prediction matches by construction: the same
//!   reference, the same start state, the same law with the same memory, on the same plant. What
//!   this proves is the plumbing. The deviation is not 0 because the start speed is estimated
//!   from two encoder readings, each rounded to a count (2π/2²⁰ rad): ω0 is off by up to about
//!   a count per period, 1e-3 rad/s (the last test measures 2e-4 rad/s against the rotor's own
//!   speed). The predicted θ carries that error as a drift of a few counts over the move's
//!   quarter second; the torques stay the same per-mille steps (E_c agrees to every digit), so
//!   e_max alone moves. A move from complete rest has ω0 = 0 exactly and deviates by 0.000 %;
//!   the moves from the not quite settled hold after another one measured 0.001 … 0.006 %
//!   (PID, PII½DD½, torque applied on receipt and at the next SYNC; 2026-12-21, this 2-CPU
//!   machine, debug build). The bound, [`MATCHED_PCT`], is about ten times that: far below a
//!   model error (a J 50 % off gives about 40 %), far above what rounding gives.
//! - With the rotor's J 50 % above `[plant]`'s the deviation is far beyond 20 %, and the
//!   third such move in a row, not the second, raises the drift event and its WARN.
//! - A move that supersedes one under way starts at speed: it is predicted from that speed (ω
//!   from the positions before it), which a prediction from rest is not.

#[path = "support/axis_rig.rs"]
mod rig;

use std::path::PathBuf;

use fracaxis::axis::{AxisEvent, AxisRequest, MoveEnd, Telemetry};
use fracaxis::config::Config;
use fracaxis::daemon::prediction::{OmegaFrom, Predictor, DRIFT_MOVES};
use fracaxis::daemon::records::{Recorder, COL_THETA_PRED, COL_TORQUE_PRED, MOVES_FILE};
use fracaxis::metrics::Metrics;
use fracaxis::rotor::FaultInjection;
use serde_json::Value;

/// The largest deviation, %, of a move from its prediction when the rotor is `[plant]` (module
/// documentation; the figures: `cargo test --test move_prediction -- --nocapture`).
const MATCHED_PCT: f64 = 0.05;

struct Dir(PathBuf);
impl Drop for Dir {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.0);
    }
}

/// The rig and the daemon's recorder behind it.
struct Bench {
    rig: rig::Rig,
    recorder: Recorder,
    dir: Dir,
    /// Every telemetry item seen, in order.
    seen: Vec<Telemetry>,
}

impl Bench {
    fn new(c: &Config, name: &str) -> Self {
        let dir = std::env::temp_dir().join(format!(
            "fracaxis-move-prediction-{}-{name}",
            std::process::id()
        ));
        let _ = std::fs::remove_dir_all(&dir);
        let recorder = Recorder::new(&dir, c.controller.period)
            .unwrap()
            .with_prediction(Predictor::of_config(c).unwrap(), c.daemon.model_drift_pct);
        let mut b = Self {
            rig: rig::rig(c, FaultInjection::default(), f64::INFINITY),
            recorder,
            dir: Dir(dir),
            seen: Vec::new(),
        };
        let mut enabled = false;
        for _ in 0..200 {
            enabled |= b.step().iter().any(rig::is_enabled);
            if enabled {
                break;
            }
        }
        assert!(enabled, "the drive did not enable");
        b.hold(20);
        b
    }

    /// One cycle, its telemetry handed to the recorder.
    fn step(&mut self) -> Vec<Telemetry> {
        self.rig.step();
        let items: Vec<Telemetry> = self.rig.telemetry.drain().collect();
        for t in &items {
            self.recorder.absorb(t);
        }
        self.seen.extend(items.iter().copied());
        items
    }

    fn hold(&mut self, cycles: usize) {
        for _ in 0..cycles {
            self.step();
        }
    }

    /// Push move `id` to `target`.
    fn start(&mut self, target: f64, id: u64) {
        assert!(self.rig.requests.push(AxisRequest::Move {
            target,
            id,
            record_samples: 0,
        }));
    }

    /// Step until move `id` ends; its line of moves.jsonl.
    fn finish(&mut self, id: u64) -> Value {
        let ended = |t: &Telemetry| matches!(t, Telemetry::Event { event: AxisEvent::MoveEnded { id: i, end: MoveEnd::Completed | MoveEnd::Stopped }, .. } if *i == id);
        for _ in 0..2000 {
            if self.step().iter().any(ended) {
                return self.line(id);
            }
        }
        panic!("move {id} did not end");
    }

    fn line(&self, id: u64) -> Value {
        std::fs::read_to_string(self.dir.0.join(MOVES_FILE))
            .unwrap()
            .lines()
            .map(|l| serde_json::from_str::<Value>(l).unwrap())
            .find(|v| v["move"].as_u64() == Some(id))
            .unwrap_or_else(|| panic!("no line of move {id}"))
    }

    /// Move to `target` from hold, then hold 30 cycles; the move's line.
    fn move_to(&mut self, target: f64, id: u64) -> Value {
        self.start(target, id);
        let line = self.finish(id);
        self.hold(30);
        line
    }
}

fn figures(v: &Value) -> Metrics {
    let f = |k: &str| v[k].as_f64().unwrap();
    Metrics {
        e_max: f("e_max"),
        e_mean: f("e_mean"),
        m_max: f("m_max"),
        e_c: f("e_c"),
    }
}

/// The deviation as the module defines it, recomputed from the line's own figures.
fn deviation(p: &Predictor, line: &Value) -> f64 {
    p.deviation_pct(&figures(line), &figures(&line["predicted"]))
}

fn moves() -> [(f64, u64); 3] {
    [(5.0, 1), (-3.0, 2), (0.5, 3)]
}

#[test]
fn with_the_rotor_equal_to_plant_each_move_matches_its_prediction() {
    matched(&rig::preset("pid.toml"), "matched-pid");
}

/// The fractional law: the shadow law's GL memory is the loop's.
#[test]
fn the_fractional_law_matches_its_prediction_too() {
    matched(&rig::preset("piidd-h.toml"), "matched-piidd");
}

/// The drive applying each torque at the next SYNC: the torque pending at the move's start is
/// part of the state it starts from.
#[test]
fn a_drive_applying_torque_at_the_next_sync_matches_its_prediction() {
    let mut c = rig::preset("pid.toml");
    c.drive.torque_apply = fracaxis::config::TorqueApply::NextSync;
    matched(&c, "matched-next-sync");
}

/// Three moves of `c` on a rotor that is its `[plant]`, each within [`MATCHED_PCT`].
fn matched(c: &Config, name: &str) {
    let mut b = Bench::new(c, name);
    let p = Predictor::of_config(c).unwrap();
    for (target, id) in moves() {
        let line = b.move_to(target, id);
        let d = line["deviation_pct"].as_f64().unwrap();
        eprintln!(
            "{name} move {id}: deviation {d:.3} %, e_max {} vs {}, m_max {} vs {}, e_c {} vs {}, from {} ω0 {}",
            line["e_max"],
            line["predicted"]["e_max"],
            line["m_max"],
            line["predicted"]["m_max"],
            line["e_c"],
            line["predicted"]["e_c"],
            line["predicted"]["omega_from"],
            line["predicted"]["omega0"]
        );
        eprintln!("{line}");
        assert_eq!(line["outcome"], "completed");
        assert!((d - deviation(&p, &line)).abs() < 1e-9);
        assert!(d < MATCHED_PCT, "move {id}: {d} %");
        assert_eq!(line["predicted"]["memory_exact"], true);
        // Each figure, not only the two the deviation weighs.
        let (m, q) = (figures(&line), figures(&line["predicted"]));
        assert!((m.e_c / q.e_c - 1.0).abs() < 2.0 * MATCHED_PCT / 100.0);
        // The CSV carries the prediction of each cycle: its θ within a few counts of the
        // measured one (the rotor, never the recorder, made those).
        let csv = std::fs::read_to_string(b.dir.0.join(line["csv"].as_str().unwrap())).unwrap();
        let mut rows = csv.lines();
        let header: Vec<&str> = rows.next().unwrap().split(',').collect();
        let col = |n: &str| header.iter().position(|h| *h == n).unwrap();
        let (th, thp, mp) = (col("theta"), col(COL_THETA_PRED), col(COL_TORQUE_PRED));
        let mut n = 0;
        for r in rows {
            let cells: Vec<&str> = r.split(',').collect();
            let (a, b): (f64, f64) = (cells[th].parse().unwrap(), cells[thp].parse().unwrap());
            assert!((a - b).abs() < 1e-3, "{r}");
            assert!(cells[mp].parse::<f64>().unwrap().is_finite());
            n += 1;
        }
        assert_eq!(Some(n), line["samples"].as_u64());
        // Its SVG draws measured solid and predicted dashed.
        let svg = std::fs::read_to_string(b.dir.0.join(line["svg"].as_str().unwrap())).unwrap();
        assert!(svg.contains("θ predicted") && svg.contains("M measured"));
        assert!(svg.contains("stroke-dasharray"));
    }
    assert!(b.recorder.take_drift_events().is_empty());
}

#[test]
fn with_the_rotors_inertia_half_again_the_third_move_warns() {
    let mut c = rig::preset("pid.toml");
    let plant = c.plant.unwrap();
    c.rotor.inertia = Some(plant.inertia * 1.5);
    c.rotor.damping = Some(plant.damping);
    let mut b = Bench::new(&c, "heavier");
    for (i, (target, id)) in moves().into_iter().enumerate() {
        let line = b.move_to(target, id);
        let d = line["deviation_pct"].as_f64().unwrap();
        eprintln!(
            "move {id}: deviation {d:.1} %, m_max {:.4} vs {:.4} N·m",
            line["m_max"], line["predicted"]["m_max"]
        );
        assert!(d > c.daemon.model_drift_pct, "move {id}: {d} %");
        let events = b.recorder.take_drift_events();
        if i + 1 < DRIFT_MOVES as usize {
            assert!(events.is_empty(), "move {id}: {events:?}");
        } else {
            assert_eq!(events.len(), 1);
            let e = &events[0];
            assert_eq!(e.moves, vec![1, 2, 3]);
            assert_eq!(e.limit_pct, 20.0);
            // The figures are the line's own.
            let m_max = e.figures.iter().find(|f| f.name == "m_max").unwrap();
            assert_eq!(Some(m_max.measured), line["m_max"].as_f64());
            assert_eq!(Some(m_max.predicted), line["predicted"]["m_max"].as_f64());
            // A heavier rotor needs more torque than the model says.
            assert!(m_max.measured > m_max.predicted);
            let text = e.to_string();
            eprintln!("WARN: {text}");
            assert!(text.contains("re-identify (`fracaxis ctl identify`)"));
        }
    }
}

#[test]
fn a_move_begun_at_speed_is_predicted_from_that_speed() {
    let c = rig::preset("pid.toml");
    let mut b = Bench::new(&c, "at-speed");
    // A shadow predictor beside the recorder's, fed the same cycles, to predict the second move
    // from rest as well.
    let mut p = Predictor::of_config(&c).unwrap();
    for t in &b.seen {
        if let Telemetry::Sample(s) = t {
            p.observe(s);
        }
    }
    b.start(10.0, 1);
    let mut start = None;
    let mut k_second = None;
    let mut reference = Vec::new();
    let mut rotor_speed = None;
    for cycle in 0..400 {
        if cycle == 15 {
            b.start(-2.0, 2);
        }
        for t in b.step() {
            if let Telemetry::Sample(s) = t {
                if s.move_id == 2 {
                    if start.is_none() {
                        start = Some(p.start_of(&s));
                        k_second = Some(s.k);
                        // The rotor's own speed at the SYNC whose position this cycle read:
                        // its physics advance only at the next SYNC.
                        rotor_speed = Some(b.rig.sim.node(0, |n| n.plant_state().speed));
                    }
                    reference.push(s.reference);
                }
                p.observe(&s);
            }
        }
        if b.seen.iter().any(|t| {
            matches!(
                t,
                Telemetry::Event {
                    event: AxisEvent::MoveEnded { id: 2, .. },
                    ..
                }
            )
        }) {
            break;
        }
    }
    let line = b.line(2);
    let start = start.unwrap();
    let k2 = k_second.unwrap();
    eprintln!("move 2 begins at cycle {k2}: {start:?}");
    // The speed the prediction starts from is the rotor's own, to what one encoder count per
    // period leaves (2π/2²⁰ rad / 6 ms ≈ 1e-3 rad/s).
    let rotor_speed = rotor_speed.unwrap();
    eprintln!("ω0 {} rad/s, the rotor's {rotor_speed} rad/s", start.omega);
    assert_eq!(start.omega_from, OmegaFrom::Positions);
    assert!(
        rotor_speed > 10.0,
        "the first move was under way: {rotor_speed} rad/s"
    );
    assert!(
        (start.omega - rotor_speed).abs() < 2e-3,
        "ω0 {} against the rotor's {rotor_speed}",
        start.omega
    );
    assert_eq!(line["predicted"]["omega_from"], "positions");
    assert_eq!(line["predicted"]["omega0"].as_f64(), Some(start.omega));

    let measured = vec![true; reference.len()];
    let at_speed = p.predict(&start, &reference, &measured).unwrap();
    let mut rest = start.clone();
    rest.omega = 0.0;
    let from_rest = p.predict(&rest, &reference, &measured).unwrap();
    let m = figures(&line);
    let (d_speed, d_rest) = (
        p.deviation_pct(&m, &at_speed.metrics),
        p.deviation_pct(&m, &from_rest.metrics),
    );
    eprintln!("deviation at speed {d_speed:.3} %, from rest {d_rest:.1} %");
    // The record's prediction is the one at speed, and within the bound; from rest is far off.
    assert!((line["deviation_pct"].as_f64().unwrap() - d_speed).abs() < 1e-9);
    assert!(d_speed < MATCHED_PCT, "{d_speed} %");
    assert!(d_rest > 10.0 * MATCHED_PCT, "{d_rest} %");
}
