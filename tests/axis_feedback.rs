//! `[drive].feedback` end to end, hardware-free: the daemon's cycle over the simulated bus
//! against the virtual rotor in lockstep, its samples written by the daemon's recorder, and the
//! move CSV read back by column name. The recorded `torque_actual` must be the torque commanded
//! the cycle before, quantised as the rotor quantises it (per mille of its 0x6076), and
//! `velocity_actual` must agree with the position's finite difference; with feedback off both
//! columns are empty.

#[path = "support/axis_rig.rs"]
mod rig;

use std::path::{Path, PathBuf};

use fracaxis::axis::{AxisEvent, AxisRequest, MoveEnd, Telemetry};
use fracaxis::config::Config;
use fracaxis::daemon::records::{
    MoveOutcome, Recorder, TraceSample, COL_THETA, COL_THETA_REF, COL_TORQUE, COL_TORQUE_ACTUAL,
    COL_VELOCITY_ACTUAL, MOVES_FILE,
};
use fracaxis::rotor::FaultInjection;
use fracaxis::sim::{simulate, SimSpec};
use rig::{preset, rig};

struct Dir(PathBuf);
impl Drop for Dir {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.0);
    }
}

fn dir(name: &str) -> Dir {
    let d = std::env::temp_dir().join(format!("fracaxis-feedback-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    Dir(d)
}

/// Enable the axis of `c`, make a move of `target` rad, record it; the move CSV's header and
/// rows (cells as text).
fn recorded_move(c: &Config, target: f64, records: &Path) -> (Vec<String>, Vec<Vec<String>>) {
    let mut r = rig(c, FaultInjection::default(), f64::INFINITY);
    assert!(r.run_until(200, rig::is_enabled).0, "drive enabled");
    let period = c.controller.period;
    let mut rec = Recorder::new(records, period).unwrap();
    assert!(r.requests.push(AxisRequest::Move {
        target,
        id: 1,
        record_samples: 0,
    }));
    let mut ended = false;
    for _ in 0..5000 {
        r.step();
        for t in r.telemetry.drain() {
            let sample = match t {
                Telemetry::Sample(s) if s.move_id == 1 => TraceSample::of_cycle(&s),
                Telemetry::Event {
                    k,
                    event: AxisEvent::MoveStarted { id: 1, .. },
                    ..
                } => TraceSample::start(1, k, k as f64 * period),
                Telemetry::Event {
                    k,
                    event: AxisEvent::MoveEnded { id: 1, end },
                    ..
                } => {
                    assert_eq!(end, MoveEnd::Completed);
                    ended = true;
                    TraceSample::end(1, k, k as f64 * period, MoveOutcome::Completed)
                }
                Telemetry::Event {
                    event: AxisEvent::Fault(f),
                    ..
                } => panic!("fault {f}"),
                Telemetry::Event {
                    event: AxisEvent::TpdoMissed { .. },
                    ..
                } => panic!("a TPDO1 was missed"),
                _ => continue,
            };
            rec.record(sample).unwrap();
        }
        if ended {
            break;
        }
    }
    assert!(ended, "the move did not end");
    assert_eq!(r.cycle.drive(0).feedback_misses(), 0, "TPDO2 missed");
    let line = std::fs::read_to_string(records.join(MOVES_FILE)).unwrap();
    let v: serde_json::Value = serde_json::from_str(line.lines().next().unwrap()).unwrap();
    let csv = std::fs::read_to_string(records.join(v["csv"].as_str().unwrap())).unwrap();
    let mut lines = csv.lines();
    let header = lines.next().unwrap().split(',').map(String::from).collect();
    let rows = lines
        .map(|l| l.split(',').map(String::from).collect())
        .collect();
    (header, rows)
}

fn column(header: &[String], rows: &[Vec<String>], name: &str) -> Vec<f64> {
    let j = header
        .iter()
        .position(|h| h == name)
        .unwrap_or_else(|| panic!("no column {name} in {header:?}"));
    rows.iter()
        .map(|r| {
            r[j].parse()
                .unwrap_or_else(|_| panic!("{name}: cell {:?} is not a number", r[j]))
        })
        .collect()
}

#[test]
fn recorded_torque_and_velocity_actual_are_the_rotors() {
    let c = preset("pid.toml");
    assert!(c.drive.feedback, "feedback is on by default");
    let d = dir("on");
    let (header, rows) = recorded_move(&c, c.trajectory.unwrap().distance, &d.0);
    assert!(rows.len() > 100, "{} samples", rows.len());
    let theta = column(&header, &rows, COL_THETA);
    let m = column(&header, &rows, COL_TORQUE);
    let v = column(&header, &rows, COL_VELOCITY_ACTUAL);
    let tq = column(&header, &rows, COL_TORQUE_ACTUAL);

    // Torque: the rotor reports at SYNC k the torque it applies since RPDO1 k−1 (on receipt):
    // M of the cycle before, in whole per mille of its rated torque 0x6076 = 3400 mN·m, within
    // its 0x6072 (the default 3000 ‰, far above this move's torques: checked below).
    let rated = c.drive.rated_torque;
    let mut biggest = 0i64;
    for k in 1..rows.len() {
        let per_mille = (m[k - 1] / rated * 1000.0).round() as i64;
        biggest = biggest.max(per_mille.abs());
        let want = per_mille as f64 * rated / 1000.0;
        assert!(
            (tq[k] - want).abs() <= 1e-12,
            "sample {k}: torque_actual {} N·m, but M of the cycle before was {} N·m = {per_mille} ‰ = {want} N·m",
            tq[k],
            m[k - 1]
        );
    }
    assert!(biggest > 100 && biggest < 3000, "{biggest} ‰");

    // Velocity: over one period the torque is held, so J θ'' + B θ' = M gives a monotonic speed,
    // and the mean speed (θ_k − θ_(k−1))/Ts lies between v_(k−1) and v_k. Tolerance: the two
    // positions are each rounded to a count (1 count over Ts) and each velocity to a count per
    // second (½ count/s): 1/(c·Ts) + 1/(2c) rad/s, c counts per radian — about 1.0e-3 rad/s
    // here, against the a·Ts/2 = 1.5 rad/s by which v_k and the mean differ while the move
    // accelerates at 500 rad/s² (a velocity one cycle late would fail).
    let ts = c.controller.period;
    let per_rad = f64::from(c.drive.counts_per_rev) / std::f64::consts::TAU;
    let tol = 1.0 / (per_rad * ts) + 0.5 / per_rad + 1e-9;
    let mut fastest = 0.0f64;
    for k in 1..rows.len() {
        let mean = (theta[k] - theta[k - 1]) / ts;
        let (lo, hi) = (v[k - 1].min(v[k]), v[k - 1].max(v[k]));
        assert!(
            mean >= lo - tol && mean <= hi + tol,
            "sample {k}: (θ_k − θ_(k−1))/Ts = {mean} rad/s outside [v_(k−1), v_k] = [{lo}, {hi}] ± {tol}"
        );
        fastest = fastest.max(v[k].abs());
    }
    // The move reaches its cruise speed [trajectory].speed, 100 rad/s (the PID overshoots it a
    // little): the check above ran over the whole speed range.
    assert!(
        fastest > 0.9 * c.trajectory.unwrap().speed,
        "{fastest} rad/s"
    );
}

#[test]
fn without_feedback_the_columns_are_empty() {
    let mut c = preset("pid.toml");
    c.drive.feedback = false;
    let d = dir("off");
    let (header, rows) = recorded_move(&c, 5.0, &d.0);
    assert!(!rows.is_empty());
    let j = |name: &str| header.iter().position(|h| h == name).unwrap();
    let (jv, jt) = (j(COL_VELOCITY_ACTUAL), j(COL_TORQUE_ACTUAL));
    for (k, r) in rows.iter().enumerate() {
        assert_eq!((r[jv].as_str(), r[jt].as_str()), ("", ""), "sample {k}");
    }
    // The other columns are all there and hold the move: every row has a cell per header
    // column, θ_ref runs to the 5 rad the move was asked for, and θ is the offline as-driven
    // simulation's θ of the same move (a second method: the lockstep rotor integrates the same
    // exact ZOH, so they agree to rounding; the recorder writing another column under
    // "theta", or a row out of step, is off by far more).
    for (k, r) in rows.iter().enumerate() {
        assert_eq!(
            r.len(),
            header.len(),
            "sample {k}: {r:?} against {header:?}"
        );
    }
    let reference = column(&header, &rows, COL_THETA_REF);
    assert_eq!(
        reference[reference.len() - 1],
        5.0,
        "θ_ref ends at the target"
    );
    let theta = column(&header, &rows, COL_THETA);
    c.trajectory.as_mut().unwrap().distance = 5.0;
    let trace = simulate(&SimSpec::as_driven(&c).unwrap(), true)
        .unwrap()
        .trace;
    assert!(
        trace.len() >= theta.len(),
        "{} samples simulated",
        trace.len()
    );
    let worst = theta
        .iter()
        .zip(&trace)
        .map(|(got, sim)| (got - sim.theta).abs())
        .fold(0.0, f64::max);
    eprintln!(
        "θ against the simulation: {worst:e} rad over {} samples",
        theta.len()
    );
    assert!(worst < 1e-9, "θ {worst} rad from the simulation's");
}
