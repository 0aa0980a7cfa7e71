//! Determinism of the simulated rig: the same case run again and again gives the same run, bit
//! for bit — every frame on the wire at the same nanosecond, every telemetry item the same —
//! whatever else the machine does (the rig reads no wall clock and runs in one thread). Each run
//! is reduced to a fingerprint (a hash of the frame log and of every telemetry item's bits) and
//! its figures; all runs must agree with the first.
//!
//! `SIM_RUNS` sets the number of runs (default 3); BENCHMARKS.md records 200 in a row, alone and
//! beside `stress --cpu 2`:
//! `SIM_RUNS=200 cargo test --release --test axis_sim_determinism -- --nocapture`.

#[path = "support/axis_rig.rs"]
mod rig;

use std::collections::hash_map::DefaultHasher;
use std::hash::{Hash, Hasher};
use std::time::Duration;

use fracaxis::axis::{AxisEvent, AxisRequest, FaultPolicy, Telemetry};
use fracaxis::bus::sim::{self, Direction, Sim};
use fracaxis::canopen::NodeId;
use fracaxis::rotor::FaultInjection;
use rig::{preset, rig_on, AxisSpec};

/// What one run gives: its fingerprint and a few figures to print.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
struct Run {
    fingerprint: u64,
    frames: usize,
    end_ns: u64,
    misses: u64,
    fault_cycle: Option<u64>,
}

/// The moved cases in one run: the paper's move with a tenth of the SYNCs dropped (seeded), two
/// TPDO1s lost on the wire, a TPDO late by 1.5 ms on a real-time rotor, then the drive's
/// heartbeat stopped until the host faults it.
fn one_run() -> Run {
    let c = preset("pid.toml");
    let sim = Sim::new();
    sim.log_frames(1 << 20);
    let tpdo1 = NodeId::new(1).unwrap().tpdo(1).unwrap();
    sim.drop_where(Direction::ToHost, sim::during_syncs(tpdo1, 150..152));
    let faults = FaultInjection {
        sync_drop_rate: 0.1,
        seed: 7,
        tpdo_delay: Duration::from_micros(1500),
        stop_heartbeat_at: Some(Duration::from_millis(3000).into()),
        ..FaultInjection::default()
    };
    let mut spec = AxisSpec::new(&c, faults);
    spec.timing = fracaxis::rotor::Timing::RealTime;
    let mut r = rig_on(sim.clone(), &[spec], FaultPolicy::default()).unwrap();
    let mut h = DefaultHasher::new();
    let (mut misses, mut fault_cycle) = (0, None);
    for k in 0..800u64 {
        if k == 100 {
            assert!(r.requests.push(AxisRequest::Move {
                target: c.trajectory.unwrap().distance,
                id: 1,
                record_samples: 0,
            }));
        }
        r.step();
        for t in r.telemetry.drain() {
            match t {
                Telemetry::Sample(s) => {
                    (s.k, s.latency_ns, s.move_id, s.saturated).hash(&mut h);
                    for x in [
                        s.position,
                        s.error,
                        s.torque,
                        s.reference,
                        s.velocity_actual,
                        s.torque_actual,
                    ] {
                        x.to_bits().hash(&mut h);
                    }
                }
                Telemetry::Event { k, axis, event } => {
                    (k, axis, format!("{event:?}")).hash(&mut h);
                    match event {
                        AxisEvent::TpdoMissed { .. } => misses += 1,
                        AxisEvent::Fault(_) => {
                            fault_cycle.get_or_insert(k);
                        }
                        _ => {}
                    }
                }
            }
        }
    }
    let log = sim.logged();
    for l in &log {
        (l.at_ns, l.direction == Direction::ToHost, l.dropped).hash(&mut h);
        (l.frame.id, l.frame.len, l.frame.data).hash(&mut h);
    }
    Run {
        fingerprint: h.finish(),
        frames: log.len(),
        end_ns: r.now_ns(),
        misses,
        fault_cycle,
    }
}

#[test]
fn the_same_case_gives_the_same_run_every_time() {
    let runs: usize = std::env::var("SIM_RUNS")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(3);
    let first = one_run();
    // The case shows something: exchanges were missed and the heartbeat loss faulted.
    assert!(first.misses >= 10, "{first:?}");
    assert!(first.fault_cycle.is_some(), "{first:?}");
    for i in 1..runs {
        assert_eq!(one_run(), first, "run {i} differs from run 0");
    }
    println!("{runs} runs identical: {first:?}");
}
