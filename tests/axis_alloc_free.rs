//! The RT cycle of the daemon — SYNC, TPDO1, servo, law, RPDO1, telemetry — allocates nothing:
//! a counting global allocator counts this thread's allocations while the cycle runs the paper's
//! move and an identification move (and holds, takes requests, new gains and a new torque filter
//! — two notches and a low-pass computed in the loop) over the simulated bus against the virtual
//! rotor's node, stepped in this thread on the simulated clock (`bus::sim`, which allocates
//! nothing per frame either).

#[path = "support/counting_alloc.rs"]
mod counting_alloc;
#[path = "support/axis_rig.rs"]
mod rig;

use fracaxis::axis::{AxisEvent, AxisRequest, Retune, Telemetry};
use fracaxis::control::filter::{Notch, Width};
use fracaxis::control::{FilterSpec, Gains, LiveTuning, TuneSpec};
use fracaxis::rotor::FaultInjection;

#[test]
fn the_axis_cycle_allocates_nothing() {
    let c = rig::preset("piidd-h.toml");
    let mut r = rig::rig(&c, FaultInjection::default(), f64::INFINITY);
    assert!(r.run_until(200, rig::is_enabled).0);
    let new_gains = Gains::Piidd(
        fracaxis::control::tuning::tune(&TuneSpec {
            rho: 6.0,
            ..c.controller.tune.unwrap()
        })
        .unwrap(),
    );
    let notch = |frequency, depth_db, width| Notch {
        frequency,
        depth_db,
        width,
    };
    let new_filter = FilterSpec::new(
        &[
            notch(30.0, -20.0, Width::Hz(6.0)),
            notch(55.0, f64::NEG_INFINITY, Width::Q(4.0)),
        ],
        Some(70.0),
    )
    .unwrap();
    let retune = Retune {
        seq: 1,
        tuning: LiveTuning {
            gains: new_gains,
            filter: new_filter,
        },
    };
    let mut retuned = false;

    // Planned outside the loop, as the services do: 4 s, ±0.5 rad, 12 sines over 2…50 rad/s.
    let identify = fracaxis::trajectory::Multisine::new(0.5, 4.0, 2.0, 50.0, 12, 0.5).unwrap();
    let mut identified = (false, false);
    // A torque excitation after it: 4 s, 0.2 N·m, 12 equal sines over 2…50 rad/s, the
    // reference held (the servo adds its sample to the law's output every cycle).
    let torque = fracaxis::trajectory::Multisine::flat(0.2, 4.0, 2.0, 50.0, 12, 0.5).unwrap();
    let mut excited = (false, false);
    let mut torque_moved = 0.0f64;

    // Count only the cycles: the test's own draining of telemetry is outside the window.
    let mut events = 0;
    let mut cycles = 0;
    for k in 0..3000u32 {
        match k {
            10 => assert!(r.requests.push(AxisRequest::Move {
                target: 80.0,
                id: 1,
                record_samples: 0,
            })),
            400 => r.gains.publish(retune),
            700 => assert!(r.requests.push(AxisRequest::Stop)),
            800 => assert!(r.requests.push(AxisRequest::Move {
                target: -20.0,
                id: 2,
                record_samples: 0,
            })),
            1500 => assert!(r.requests.push(AxisRequest::Identify {
                reference: identify,
                id: 3,
                record_samples: 0,
            })),
            2200 => assert!(r.requests.push(AxisRequest::ExciteTorque {
                torque,
                id: 4,
                record_samples: 0,
            })),
            _ => {}
        }
        let (_, n) = counting_alloc::count(|| r.step());
        if n > 0 {
            eprintln!("cycle {k}: {n} allocation events");
        }
        events += n;
        cycles += 1;
        for t in r.telemetry.drain() {
            match t {
                Telemetry::Event {
                    event: AxisEvent::MoveStarted { id: 3, target },
                    ..
                } => identified.0 = (target + 20.0).abs() < 1e-9,
                Telemetry::Event {
                    event:
                        AxisEvent::MoveEnded {
                            id: 3,
                            end: fracaxis::axis::MoveEnd::Completed,
                        },
                    ..
                } => identified.1 = true,
                Telemetry::Event {
                    event: AxisEvent::MoveStarted { id: 4, .. },
                    ..
                } => excited.0 = true,
                Telemetry::Event {
                    event:
                        AxisEvent::MoveEnded {
                            id: 4,
                            end: fracaxis::axis::MoveEnd::Completed,
                        },
                    ..
                } => excited.1 = true,
                Telemetry::Event {
                    event: AxisEvent::TuningApplied { gains, seq: 1 },
                    ..
                } => retuned = gains == new_gains,
                Telemetry::Sample(s) if s.move_id == 4 => {
                    torque_moved = torque_moved.max((s.torque - s.torque_law).abs());
                }
                _ => {}
            }
        }
    }
    assert_eq!(cycles, 3000);
    assert!(retuned, "the loop took the new gains and filter");
    assert_eq!(
        excited,
        (true, true),
        "the torque excitation ran to its end"
    );
    // The commanded torque left the law's: the excitation reached it (0.2 N·m peak).
    assert!(torque_moved > 0.1, "{torque_moved} N·m");
    assert_eq!(
        identified,
        (true, true),
        "the identification move around −20 rad started and completed"
    );
    assert_eq!(
        events, 0,
        "allocations, reallocations or frees in the RT cycle"
    );
}

#[test]
fn the_counter_sees_allocations() {
    let (v, n) = counting_alloc::count(|| (0..10).collect::<Vec<u64>>());
    assert_eq!(v.len(), 10);
    assert!(n >= 1);
}

#[test]
fn a_stalled_telemetry_reader_costs_the_cycle_nothing() {
    // The services side stops draining (a stalled reader of the samples): the telemetry queue
    // fills, and every sample after that is dropped and counted — without an allocation, a wait
    // or a fault in the cycle. A move runs throughout, so every cycle offers a sample.
    let c = rig::preset("pid.toml");
    let mut r = rig::rig(&c, FaultInjection::default(), f64::INFINITY);
    assert!(r.run_until(200, rig::is_enabled).0);
    r.telemetry.drain().for_each(drop);
    let capacity = r.telemetry.capacity();
    let dropped_before = r.telemetry.dropped();
    // Back and forth between two targets: a sample every cycle, events now and then.
    let cycles = capacity as u32 + 2000;
    let mut events = 0;
    for k in 0..cycles {
        if k % 500 == 0 {
            let target = if (k / 500) % 2 == 0 { 40.0 } else { 0.0 };
            assert!(r.requests.push(AxisRequest::Move {
                target,
                id: u64::from(k),
                record_samples: 0,
            }));
        }
        let (_, n) = counting_alloc::count(|| r.step());
        events += n;
    }
    assert_eq!(
        events, 0,
        "allocations, reallocations or frees in the RT cycle"
    );
    assert_eq!(r.telemetry.len(), capacity, "the queue is full, not grown");
    let dropped = r.telemetry.dropped() - dropped_before;
    assert!(
        dropped >= 2000,
        "at least a sample per cycle beyond the capacity is dropped and counted: {dropped}"
    );
    // No fault: the drive is still enabled (a Fault event could itself have been dropped, so the
    // drive's own state is the witness). The reader comes back and the queue drains.
    assert_eq!(
        r.rotor_state(0),
        fracaxis::canopen::cia402::Cia402State::OperationEnabled,
        "the stall faulted the axis"
    );
    r.telemetry.drain().for_each(drop);
    r.step();
    assert_eq!(
        r.telemetry.len(),
        1,
        "the next cycle's sample is queued again"
    );
}
