//! The flight recorder, hardware-free: the daemon's cycle over the simulated bus against the
//! virtual rotor, which raises a drive fault (EMCY 0x2310) at 3 s of simulated time in the middle
//! of a move. The services' pieces run as `fracaxis run` composes them: every sample into the
//! axis' ring, the fault (and the end of the move by it) arming the flight recorder, the move's
//! record, and the recorder polled after each cycle.
//!
//! Independent figures: the span before the fault is `[daemon].flight_pre` = 2 s, so at Ts = 6 ms
//! the record holds ⌊2 / 0.006⌋ = 333 samples before the fault's own and ⌊0.5 / 0.006⌋ = 83
//! after it; the cycle that took the fault ran within a few periods after the rotor's 3 s.

#[path = "support/axis_rig.rs"]
mod rig;

use std::path::PathBuf;

use fracaxis::axis::handle::SampleRing;
use fracaxis::axis::{AxisEvent, AxisRequest, MoveEnd, Telemetry};
use fracaxis::daemon::flight::FlightRecorder;
use fracaxis::daemon::records::{MoveOutcome, Recorder, TraceSample, MOVES_FILE};
use fracaxis::rotor::FaultInjection;
use rig::{preset, rig};

struct Dir(PathBuf);
impl Drop for Dir {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.0);
    }
}

#[test]
fn a_fault_leaves_the_two_seconds_before_it_and_its_own_sample() {
    let c = preset("pid.toml");
    assert_eq!((c.daemon.flight_pre, c.daemon.flight_post), (2.0, 0.5));
    let period = c.controller.period;
    assert_eq!(period, 0.006);
    let dir = Dir(std::env::temp_dir().join(format!("fracaxis-flight-{}", std::process::id())));
    let _ = std::fs::remove_dir_all(&dir.0);
    let faults = FaultInjection {
        // SYNC 501: the host's cycle 500 (cycle k sends SYNC k + 1), 3 s of cycles.
        fault_at: Some(fracaxis::rotor::Trigger::Sync(501)),
        ..FaultInjection::default()
    };
    let mut r = rig(&c, faults, f64::INFINITY);
    let mut ring = SampleRing::spanning(12.5, period);
    let mut rec = Recorder::new(&dir.0, period).unwrap();
    let mut flight = FlightRecorder::new(&dir.0, "axis", 2.0, 0.5, period);
    let mut moved = false;
    let mut fault_k = None;
    let mut fault_seen_ns = 0;
    let mut written = Vec::new();
    for _ in 0..2000 {
        r.step();
        let now_ns = r.now_ns();
        let items: Vec<Telemetry> = r.telemetry.drain().collect();
        for t in items {
            let sample = match t {
                Telemetry::Sample(s) => {
                    ring.push(s);
                    if s.move_id != 1 {
                        continue;
                    }
                    TraceSample::of_cycle(&s)
                }
                Telemetry::Event { k, event, .. } => match event {
                    AxisEvent::Enabled if !moved => {
                        moved = true;
                        assert!(r.requests.push(AxisRequest::Move {
                            target: 20.0,
                            id: 1,
                            record_samples: 2000,
                        }));
                        continue;
                    }
                    AxisEvent::MoveStarted { id: 1, .. } => {
                        TraceSample::start(1, k, k as f64 * period)
                    }
                    AxisEvent::MoveEnded {
                        id: 1,
                        end: MoveEnd::Fault(f),
                    } => {
                        rec.set_flight(flight.arm(k, &f.to_string()));
                        TraceSample::end(1, k, k as f64 * period, MoveOutcome::Fault(f.label()))
                    }
                    AxisEvent::MoveEnded { end, .. } => panic!("the move ended {end:?}"),
                    AxisEvent::Fault(f) => {
                        fault_k = Some(k);
                        fault_seen_ns = now_ns;
                        flight.arm(k, &f.to_string());
                        continue;
                    }
                    _ => continue,
                },
            };
            rec.record(sample).unwrap();
        }
        written.extend(flight.poll(ring.newest(), false, |a, b| ring.range(a, b)));
        if !written.is_empty() {
            break;
        }
    }
    let k_fault = fault_k.expect("the rotor's fault came");
    assert_eq!(written.len(), 1, "one flight record");
    let w = written.pop().unwrap().unwrap();
    assert_eq!(w.k, k_fault);
    assert!(std::fs::read_to_string(&w.svg).unwrap().contains("<svg"));

    let csv = std::fs::read_to_string(&w.csv).unwrap();
    let mut lines = csv.lines();
    let header: Vec<&str> = lines.next().unwrap().split(',').collect();
    assert_eq!(header, fracaxis::daemon::records::CSV_COLUMNS);
    let t: Vec<f64> = lines
        .map(|l| l.split(',').next().unwrap().parse().unwrap())
        .collect();
    let t_fault = ring.range(k_fault, k_fault)[0].t;
    // The cycle that sent the rotor's SYNC 501 took the fault.
    assert_eq!(
        k_fault, 500,
        "fault taken at {fault_seen_ns} ns of simulated time"
    );
    let before = t.iter().filter(|&&x| x < t_fault).count();
    let after = t.iter().filter(|&&x| x > t_fault).count();
    assert_eq!(before, 333, "samples in the 2 s before the fault");
    assert_eq!(
        t.iter().filter(|&&x| x == t_fault).count(),
        1,
        "the fault's own"
    );
    assert_eq!(after, 83, "samples in the 0.5 s after it");
    // No sample missing (a cycle each 6 ms) and none beyond the spans.
    assert!(t.windows(2).all(|p| (p[1] - p[0] - period).abs() < 1e-9));
    assert!(t_fault - t[0] <= 2.0 + 1e-9 && t_fault - t[0] > 2.0 - period);

    // The move the fault ended names the record.
    let moves = std::fs::read_to_string(dir.0.join(MOVES_FILE)).unwrap();
    let line: serde_json::Value = serde_json::from_str(moves.lines().next().unwrap()).unwrap();
    assert!(
        line["outcome"].as_str().unwrap().starts_with("fault"),
        "{line}"
    );
    assert_eq!(
        line["flight"].as_str(),
        w.csv.file_name().and_then(|n| n.to_str())
    );
}
