//! A drive with reversed polarity (`[drive].polarity = "reversed"`, 0x607E = 0xC0) moved by the
//! daemon's own cycle over the simulated bus: the virtual rotor turns the other way, reports the
//! position negated and applies the torque negated, so the host sees the same axis — the paper's
//! move reaches its positive target and matches the offline simulation as with normal polarity.

#[path = "support/axis_rig.rs"]
mod rig;

use fracaxis::axis::{AxisEvent, AxisRequest, MoveEnd, Telemetry};
use fracaxis::config::Polarity;
use fracaxis::metrics::MetricsAccumulator;
use fracaxis::rotor::FaultInjection;
use fracaxis::sim::{simulate, SimSpec};
use rig::{preset, rig};

#[test]
fn a_reversed_drive_makes_the_papers_move_in_the_hosts_positive_sense() {
    let mut c = preset("piidd-h.toml");
    c.drive.polarity = Polarity::Reversed;
    let mut r = rig(&c, FaultInjection::default(), f64::INFINITY);
    assert!(r.run_until(200, rig::is_enabled).0, "drive enabled");
    let spec = SimSpec::as_driven(&c).unwrap();
    let run = simulate(&spec, true).unwrap();
    let predicted = run.metrics;
    let target = c.trajectory.unwrap().distance;
    assert!(target > 0.0);
    assert!(r.requests.push(AxisRequest::Move {
        target,
        id: 1,
        record_samples: spec.samples() as u64,
    }));
    let mut acc = MetricsAccumulator::new(c.controller.period);
    let mut last_position = 0.0;
    let mut ended = false;
    for _ in 0..2 * spec.samples() {
        r.step();
        for t in r.telemetry.drain() {
            match t {
                Telemetry::Sample(s) if s.move_id == 1 => {
                    acc.add(s.error, s.torque);
                    last_position = s.position;
                }
                Telemetry::Event {
                    event: AxisEvent::MoveEnded { id: 1, end },
                    ..
                } => {
                    assert_eq!(end, MoveEnd::Completed);
                    ended = true;
                }
                Telemetry::Event {
                    event: AxisEvent::Fault(f),
                    ..
                } => panic!("fault {f}"),
                _ => {}
            }
        }
        if ended {
            break;
        }
    }
    assert!(ended, "the move did not end");
    // Where the move left the axis: the simulation's θ at its last sample (normal polarity,
    // the same exact ZOH in lockstep: to rounding), near the positive target — a mirrored
    // axis would be at −target.
    let simulated = run.trace[run.trace.len() - 1].theta;
    assert!(
        (last_position - simulated).abs() < 1e-9,
        "θ = {last_position} rad, simulated {simulated} rad (target {target} rad)"
    );
    assert!((last_position - target).abs() < 0.05 * target);
    let m = acc.metrics();
    for (got, want, what) in [
        (m.e_max, predicted.e_max, "e_max"),
        (m.e_mean, predicted.e_mean, "e_mean"),
        (m.m_max, predicted.m_max, "m_max"),
    ] {
        assert!(
            ((got - want) / want).abs() < 1e-6,
            "{what} {got} vs predicted {want}"
        );
    }
}
