//! The whole cycle — drive driver, servo, law, fault reaction — over the simulated bus and clock
//! (`bus::sim`, the daemon's default timeouts) against the virtual rotor in lockstep: the paper's move matches the offline simulation with the same
//! delay and quantisation model, and each fault class ends in torque 0 with the drive disabled
//! within two cycles.

#[path = "support/axis_rig.rs"]
mod rig;

use fracaxis::axis::{AxisEvent, AxisRequest, CycleRequest, MoveEnd, Telemetry};
use fracaxis::canopen::Cia402State;
use fracaxis::metrics::MetricsAccumulator;
use fracaxis::rotor::FaultInjection;
use fracaxis::servo::FaultKind;
use fracaxis::sim::{simulate, SimSpec};
use rig::{preset, rig};

#[test]
fn the_papers_move_over_the_bus_matches_the_simulation() {
    for name in ["pid.toml", "piidd-h.toml"] {
        let c = preset(name);
        let mut r = rig(&c, FaultInjection::default(), f64::INFINITY);
        assert!(r.run_until(200, rig::is_enabled).0, "{name}: drive enabled");
        let spec = SimSpec::as_driven(&c).unwrap();
        let predicted = simulate(&spec, false).unwrap().metrics;
        // Record the move over the simulation's horizon: the samples of move 1 are then exactly
        // the simulation's k = 0 … horizon/Ts.
        assert!(r.requests.push(AxisRequest::Move {
            target: c.trajectory.unwrap().distance,
            id: 1,
            record_samples: spec.samples() as u64,
        }));
        let mut acc = MetricsAccumulator::new(c.controller.period);
        let mut ended = false;
        for _ in 0..2 * spec.samples() {
            r.step();
            for t in r.telemetry.drain() {
                match t {
                    Telemetry::Sample(s) if s.move_id == 1 => acc.add(s.error, s.torque),
                    Telemetry::Event {
                        event: AxisEvent::MoveEnded { id: 1, end },
                        ..
                    } => {
                        assert_eq!(end, MoveEnd::Completed, "{name}");
                        ended = true;
                    }
                    Telemetry::Event {
                        event: AxisEvent::TpdoMissed { .. },
                        ..
                    } => panic!("{name}: a TPDO was missed"),
                    Telemetry::Event {
                        event: AxisEvent::Fault(f),
                        ..
                    } => panic!("{name}: fault {f}"),
                    _ => {}
                }
            }
            if ended {
                break;
            }
        }
        assert!(ended, "{name}: the move did not end");
        assert_eq!(
            acc.samples(),
            spec.samples() as u64,
            "{name}: samples in the record"
        );
        let m = acc.metrics();
        // The rotor in lockstep integrates the same exact ZOH as the simulation: agreement to
        // floating-point noise, far inside the 1 % the issue asks of the measured run.
        for (got, want, what) in [
            (m.e_max, predicted.e_max, "e_max"),
            (m.e_mean, predicted.e_mean, "e_mean"),
            (m.m_max, predicted.m_max, "m_max"),
            (m.e_c, predicted.e_c, "e_c"),
        ] {
            assert!(
                ((got - want) / want).abs() < 1e-6,
                "{name}: {what} {got} vs predicted {want}"
            );
        }
    }
}

/// Plumbing, not control: a `[rotor]` with every real-world option but noise (friction with
/// breakaway, a 300 Hz current loop, a compliant load resonating near 150 Hz, 1 ms transport
/// delay, 2¹⁶ encoder lines) in lockstep against the as-driven simulation of the same
/// configuration. Both integrate the same equations ([`fracaxis::plant::real_world`]), so this
/// shows that the rotor and the simulation agree on when the torque acts and what the encoder
/// reports — not that the model is right (its own tests hold it to closed forms).
#[test]
fn a_real_world_rotor_in_lockstep_matches_the_as_driven_simulation() {
    let mut c = preset("piidd-l.toml");
    let text = std::fs::read_to_string(&c.path).unwrap()
        + "\n[rotor]\ncoulomb = 0.01\nstiction = 0.015\ncurrent_bandwidth = 300.0\n\
           transport_delay = 0.001\nencoder_resolution = 65536\n\n\
           [rotor.load]\ninertia = 0.74e-3\nstiffness = 190.0\ndamping = 0.02\n";
    c = fracaxis::config::Config::parse(&text, &c.path).unwrap();
    let mut r = rig(&c, FaultInjection::default(), f64::INFINITY);
    assert!(r.run_until(200, rig::is_enabled).0, "drive enabled");
    let spec = SimSpec::as_driven(&c).unwrap();
    assert!(!spec.real_world.is_ideal());
    let ideal = simulate(&SimSpec::as_driven(&preset("piidd-l.toml")).unwrap(), false)
        .unwrap()
        .metrics;
    let predicted = simulate(&spec, false).unwrap().metrics;
    assert!(r.requests.push(AxisRequest::Move {
        target: c.trajectory.unwrap().distance,
        id: 1,
        record_samples: spec.samples() as u64,
    }));
    let mut acc = MetricsAccumulator::new(c.controller.period);
    let (hit, _) = r.run_until(2 * spec.samples(), |t| {
        if let Telemetry::Sample(s) = t {
            if s.move_id == 1 {
                acc.add(s.error, s.torque);
            }
        }
        matches!(
            t,
            Telemetry::Event {
                event: AxisEvent::MoveEnded {
                    id: 1,
                    end: MoveEnd::Completed
                },
                ..
            }
        )
    });
    assert!(hit, "the move did not complete");
    assert_eq!(acc.samples(), spec.samples() as u64);
    let m = acc.metrics();
    eprintln!("measured {m:?}\nas-driven {predicted:?}\nideal {ideal:?}");
    for (got, want, what) in [
        (m.e_max, predicted.e_max, "e_max"),
        (m.e_mean, predicted.e_mean, "e_mean"),
        (m.m_max, predicted.m_max, "m_max"),
    ] {
        assert!(
            ((got - want) / want).abs() < 1e-6,
            "{what} {got} vs as-driven {want}"
        );
    }
    // And the real-world options matter: the ideal prediction is off by more than 1 %.
    assert!(
        ((ideal.e_mean - m.e_mean) / m.e_mean).abs() > 0.01,
        "{ideal:?} vs {m:?}"
    );
}

/// Steps until the fault event, then checks that within two cycles the rotor is no longer in
/// Operation enabled and applies no torque.
fn assert_fault_reaction(r: &mut rig::Rig, want: impl Fn(FaultKind) -> bool, limit: usize) {
    let (hit, seen) = r.run_until(limit, |t| {
        matches!(
            t,
            Telemetry::Event {
                event: AxisEvent::Fault(_),
                ..
            }
        )
    });
    assert!(hit, "no fault within {limit} cycles");
    let fault = seen.iter().find_map(|t| match t {
        Telemetry::Event {
            event: AxisEvent::Fault(f),
            ..
        } => Some(*f),
        _ => None,
    });
    let fault = fault.unwrap();
    assert!(want(fault), "unexpected fault {fault}");
    // The RPDO of the fault's cycle already carried torque 0 and Disable voltage; one more cycle
    // lets the rotor's thread take it in.
    r.step();
    r.step();
    let (state, cw, torque) = r.host_view();
    assert_eq!(
        (cw, torque),
        (0x0000, 0),
        "RPDO1 must carry Disable voltage and torque 0"
    );
    assert!(
        !matches!(state, Some(Cia402State::OperationEnabled)),
        "drive still enabled: {state:?}"
    );
}

#[test]
fn following_error_faults_disable_the_drive() {
    let c = preset("pid.toml");
    let mut r = rig(&c, FaultInjection::default(), 0.5);
    assert!(r.run_until(200, rig::is_enabled).0);
    r.requests.push(AxisRequest::Move {
        target: 80.0,
        id: 7,
        record_samples: 0,
    });
    let (hit, seen) = r.run_until(400, |t| {
        matches!(
            t,
            Telemetry::Event {
                event: AxisEvent::MoveEnded { .. },
                ..
            }
        )
    });
    assert!(hit);
    assert!(seen.iter().any(|t| matches!(
        t,
        Telemetry::Event {
            event: AxisEvent::MoveEnded {
                id: 7,
                end: MoveEnd::Fault(FaultKind::FollowingError)
            },
            ..
        }
    )));
    r.assert_safe_within_two_cycles();
}

#[test]
fn a_drive_fault_with_emcy_is_answered_within_two_cycles_and_reset_recovers() {
    let c = preset("piidd-h.toml");
    let faults = FaultInjection {
        fault_at: Some(std::time::Duration::from_millis(600).into()),
        ..Default::default()
    };
    let mut r = rig(&c, faults, f64::INFINITY);
    assert!(r.run_until(200, rig::is_enabled).0);
    assert_fault_reaction(
        &mut r,
        |f| matches!(f, FaultKind::Emcy { .. } | FaultKind::DriveFault),
        100_000,
    );
    // fault-reset: the drive comes back to Operation enabled and the loop holds again.
    r.requests.push(AxisRequest::FaultReset);
    assert!(
        r.run_until(500, rig::is_enabled).0,
        "re-enabled after fault-reset"
    );
}

#[test]
fn a_dead_drive_heartbeat_is_a_fault() {
    let c = preset("pid.toml");
    let faults = FaultInjection {
        stop_heartbeat_at: Some(std::time::Duration::from_millis(300).into()),
        ..Default::default()
    };
    let mut r = rig(&c, faults, f64::INFINITY);
    assert!(r.run_until(200, rig::is_enabled).0);
    assert_fault_reaction(&mut r, |f| f == FaultKind::HeartbeatLost, 1_000_000);
}

/// A burst of overruns (made here by stalling the simulated clock past the next deadlines, so
/// the timer reports the missed phases as it does to the RT thread): `[safety] overrun_limit` consecutive late
/// cycles fault the axis in the last one's own RPDO1, fewer do not.
#[test]
fn a_burst_of_overruns_faults_in_the_cycle_that_completes_it() {
    let c = preset("pid.toml");
    let limit = c.safety.overrun_limit;
    assert!(limit >= 2, "the preset's overrun_limit is {limit}");
    let mut r = rig(&c, FaultInjection::default(), f64::INFINITY);
    assert!(r.run_until(200, rig::is_enabled).0);
    let faulted = |r: &mut rig::Rig| {
        r.telemetry.drain().into_iter().find_map(|t| match t {
            Telemetry::Event {
                event: AxisEvent::Fault(f),
                ..
            } => Some(f),
            _ => None,
        })
    };
    // limit − 1 late cycles, one on time, limit − 1 late again: the streak restarts, no fault.
    for _ in 0..2 {
        for _ in 1..limit {
            r.step_late(1);
        }
        r.step();
    }
    assert_eq!(faulted(&mut r), None);
    assert_eq!(r.host_view().1, 0x000F, "still Enable operation");
    // limit in a row: the last one faults, and its own RPDO1 is already Disable voltage, torque 0.
    for _ in 1..limit {
        r.step_late(2);
        assert_eq!(faulted(&mut r), None);
    }
    r.step_late(1);
    assert_eq!(faulted(&mut r), Some(FaultKind::Overruns));
    let (_, cw, torque) = r.host_view();
    assert_eq!((cw, torque), (0x0000, 0));
    r.step();
    let (state, _, _) = r.host_view();
    assert!(
        !matches!(state, Some(Cia402State::OperationEnabled)),
        "{state:?}"
    );
    r.requests.push(AxisRequest::FaultReset);
    assert!(
        r.run_until(500, rig::is_enabled).0,
        "re-enabled after fault-reset"
    );
}

/// Time never slips: with a tenth of the SYNCs lost before the rotor (so their TPDOs never come),
/// the paper's move still ends on the cycle it ends on without drops, its
/// record has one sample per cycle, and the missed cycles are among them (the servo stepped on its
/// predicted position instead of freezing the reference and the law).
#[test]
fn missed_exchanges_do_not_delay_the_move() {
    let c = preset("pid.toml");
    let spec = SimSpec::as_driven(&c).unwrap();
    let run = |drop_rate: f64| -> (u64, u64, u64) {
        let faults = FaultInjection {
            sync_drop_rate: drop_rate,
            seed: 7,
            ..FaultInjection::default()
        };
        let mut r = rig(&c, faults, f64::INFINITY);
        assert!(r.run_until(400, rig::is_enabled).0, "drive enabled");
        assert!(r.requests.push(AxisRequest::Move {
            target: c.trajectory.unwrap().distance,
            id: 1,
            record_samples: spec.samples() as u64,
        }));
        let (mut started, mut samples, mut missed) = (None, 0u64, 0u64);
        for _ in 0..2 * spec.samples() {
            r.step();
            for t in r.telemetry.drain() {
                match t {
                    Telemetry::Sample(s) if s.move_id == 1 => samples += 1,
                    Telemetry::Event {
                        k,
                        event: AxisEvent::MoveStarted { id: 1, .. },
                        ..
                    } => started = Some(k),
                    Telemetry::Event {
                        event: AxisEvent::TpdoMissed { .. },
                        ..
                    } if started.is_some() => missed += 1,
                    Telemetry::Event {
                        k,
                        event: AxisEvent::MoveEnded { id: 1, end },
                        ..
                    } => {
                        assert_eq!(end, MoveEnd::Completed, "drop rate {drop_rate}");
                        return (k - started.unwrap(), samples, missed);
                    }
                    Telemetry::Event {
                        event: AxisEvent::Fault(f),
                        ..
                    } => panic!("drop rate {drop_rate}: fault {f}"),
                    _ => {}
                }
            }
        }
        panic!("drop rate {drop_rate}: the move did not end");
    };
    let (clean_cycles, clean_samples, clean_missed) = run(0.0);
    let (cycles, samples, missed) = run(0.1);
    assert_eq!(clean_missed, 0);
    assert!(
        missed >= 3,
        "only {missed} exchanges missed: the test shows nothing"
    );
    assert_eq!(
        cycles, clean_cycles,
        "the move ended {missed} misses later or earlier"
    );
    assert_eq!(samples, clean_samples);
    assert_eq!(samples, spec.samples() as u64);
}

/// A shutdown while the axis cruises at 100 rad/s brakes it on the host-side ramp under the law
/// (500 rad/s²: 0.2 s) before disabling the drive, instead of letting it coast: the loop stops only
/// once the axis is slower than 0.5 rad/s, and the move is ended by the shutdown.
#[test]
fn shutdown_while_moving_brakes_before_disabling() {
    let c = preset("pid.toml");
    let ts = c.controller.period;
    let mut r = rig(&c, FaultInjection::default(), f64::INFINITY);
    assert!(r.run_until(200, rig::is_enabled).0, "drive enabled");
    assert!(r.requests.push(AxisRequest::Move {
        target: 300.0,
        id: 1,
        record_samples: 0,
    }));
    for _ in 0..120 {
        r.step();
    }
    // The cycle of the move's first sample (its k = 0 in the simulation below).
    let before: Vec<Telemetry> = r.telemetry.drain().collect();
    let k0 = before
        .into_iter()
        .find_map(|t| match t {
            Telemetry::Sample(s) if s.move_id == 1 => Some(s.k),
            _ => None,
        })
        .expect("the move's samples");
    assert!(r.requests.push_cycle(CycleRequest::Shutdown));
    let mut cycles = 0;
    let mut positions = Vec::new();
    let (mut braking_speed, mut end) = (None, None);
    loop {
        cycles += 1;
        let stop = r.step() == fracaxis::rt::CycleControl::Stop;
        for t in r.telemetry.drain() {
            match t {
                Telemetry::Sample(s) => positions.push((s.k - k0, s.reference, s.position)),
                Telemetry::Event {
                    event: AxisEvent::ShutdownBraking { speed },
                    ..
                } => braking_speed = Some(speed),
                Telemetry::Event {
                    event: AxisEvent::MoveEnded { id: 1, end: e },
                    ..
                } => end = Some(e),
                _ => {}
            }
        }
        if stop {
            break;
        }
        assert!(cycles < 2000, "the shutdown never ended");
    }
    let v0 = braking_speed.expect("a moving axis is braked");
    assert!((v0 - 100.0).abs() < 5.0, "braking began at {v0} rad/s");
    // The ramp alone takes 0.2 s (33 cycles); disabling at once would take one cycle.
    assert!(cycles as f64 * ts >= 0.2, "stopped after {cycles} cycles");
    // Braked on the ramp, the reference ends where the ramp ends: the reference of the first
    // braking sample plus v²/(2a) with the config's cruise speed and acceleration (100 rad/s,
    // 500 rad/s²: 10 rad), the closed form of a constant deceleration.
    let traj = c.trajectory.unwrap();
    let braking_distance = traj.speed * traj.speed / (2.0 * traj.accel);
    let (_, r_first, _) = positions[0];
    let (_, r_end, theta_end) = positions[positions.len() - 1];
    assert!(
        (r_end - r_first - braking_distance).abs() < 1e-9,
        "the ramp covered {} rad, v²/(2a) = {braking_distance} rad",
        r_end - r_first
    );
    // Cruising when the shutdown came (after the 0.2 s of acceleration), the reference the axis
    // followed is the trapezoid move to r_end: the offline as-driven simulation of that move (a
    // second method, the rotor in lockstep integrating the same exact ZOH) gives θ and θ_ref
    // of every braking sample to rounding. So the axis was disabled where the PID under that
    // ramp puts it — past r_end by its overshoot — and not where it would coast to (v·J/B ≈ 72
    // rad on) or a ramp at another rate would leave it. (Not its final speed against
    // SHUTDOWN_STOPPED_SPEED: that is the very figure the code stops on.)
    let mut braked = c.clone();
    braked.trajectory.as_mut().unwrap().distance = r_end;
    let mut spec = SimSpec::as_driven(&braked).unwrap();
    spec.horizon = (positions[positions.len() - 1].0 + 1) as f64 * ts;
    let trace = simulate(&spec, true).unwrap().trace;
    for &(k, reference, theta) in &positions {
        let sim = trace[k as usize];
        assert!(
            (reference - sim.theta_ref).abs() < 1e-9 && (theta - sim.theta).abs() < 1e-9,
            "move sample {k}: θ_ref {reference}, θ {theta}; simulated {} and {}",
            sim.theta_ref,
            sim.theta
        );
    }
    eprintln!("disabled at θ {theta_end} rad, the ramp ends at {r_end} rad");
    assert_eq!(end, Some(MoveEnd::Shutdown));
}

/// Soft travel limits over the bus. A move beyond `[safety].max_position` is refused with the
/// figures. A move to just inside it whose overshoot crosses it (the offline as-driven
/// simulation of the same move says where: lockstep reproduces it) brakes the axis and faults
/// it with the limit and the first position measured beyond it, torque 0 and Disable voltage.
#[test]
fn crossing_a_soft_limit_brakes_and_faults_naming_limit_and_position() {
    let mut c = preset("pid.toml");
    let target = 10.0;
    c.trajectory.as_mut().unwrap().distance = target;
    let spec = SimSpec::as_driven(&c).unwrap();
    let trace = simulate(&spec, true).unwrap().trace;
    let peak = trace.iter().map(|s| s.theta).fold(f64::MIN, f64::max);
    assert!(
        peak > target + 0.05,
        "the PID overshoots {target} rad: {peak}"
    );
    let limit = target + 0.5 * (peak - target);
    let first_beyond = trace.iter().find(|s| s.theta > limit).unwrap().theta;
    c.safety.max_position = Some(limit);
    c.safety.min_position = Some(-1.0);

    let mut r = rig(&c, FaultInjection::default(), f64::INFINITY);
    assert!(r.run_until(200, rig::is_enabled).0);
    r.requests.push(AxisRequest::Move {
        target: limit + 1.0,
        id: 1,
        record_samples: 0,
    });
    let (hit, _) = r.run_until(5, |t| {
        matches!(
            t,
            Telemetry::Event {
                event: AxisEvent::Refused(fracaxis::servo::ServoRefusal::OutsideTravel { .. }),
                ..
            }
        )
    });
    assert!(hit, "a target beyond the limit is refused");
    r.requests.push(AxisRequest::Move {
        target,
        id: 2,
        record_samples: 0,
    });
    let mut stopping_at = None;
    let (hit, seen) = r.run_until(1000, |t| {
        matches!(
            t,
            Telemetry::Event {
                event: AxisEvent::Fault(_),
                ..
            }
        )
    });
    assert!(hit, "crossing the limit faults");
    for t in &seen {
        if let Telemetry::Event {
            event: AxisEvent::TravelStopping { limit: l, position },
            k,
            ..
        } = t
        {
            assert_eq!(*l, limit);
            assert!(
                (position - first_beyond).abs() < 1e-9,
                "{position} vs {first_beyond}"
            );
            stopping_at = Some(*k);
        }
    }
    let stopping_at = stopping_at.expect("braking announced");
    let fault = seen
        .iter()
        .find_map(|t| match t {
            Telemetry::Event {
                event: AxisEvent::Fault(f),
                k,
                ..
            } => Some((*f, *k)),
            _ => None,
        })
        .unwrap();
    match fault.0 {
        FaultKind::SoftLimit { limit: l, position } => {
            assert_eq!(l, limit);
            assert!((position - first_beyond).abs() < 1e-9);
        }
        other => panic!("{other:?}"),
    }
    assert!(fault.1 >= stopping_at, "faulted after braking");
    assert!(seen.iter().any(|t| matches!(
        t,
        Telemetry::Event {
            event: AxisEvent::MoveEnded {
                id: 2,
                end: MoveEnd::Fault(FaultKind::SoftLimit { .. })
            },
            ..
        }
    )));
    r.assert_safe_within_two_cycles();
}

/// `[drive].max_torque` is written to the rotor's 0x6072 and becomes the host limit (below
/// `[controller].torque_limit`): no RPDO1 carries more than its per mille, the law reports
/// saturation in those cycles, and the figures are those of the offline simulation with the
/// same limit.
#[test]
fn the_drives_max_torque_limits_the_host_and_saturation_is_counted() {
    let mut c = preset("pid.toml");
    c.drive.max_torque = Some(0.34); // 100 ‰ of 3.4 N·m, below the PID's 0.69 N·m peak
    c.controller.torque_limit = Some(1.0);
    let mut r = rig(&c, FaultInjection::default(), f64::INFINITY);
    // Written (100 ‰) and read back at bring-up.
    let max = r.cycle.drive(0).info().max_torque.unwrap();
    assert!((max - 0.34).abs() < 1e-12, "{max}");
    assert!(r.run_until(200, rig::is_enabled).0);
    r.requests.push(AxisRequest::Move {
        target: 80.0,
        id: 3,
        record_samples: 0,
    });
    let mut saturated = 0;
    let mut max_pm = 0i16;
    let mut acc = MetricsAccumulator::new(c.controller.period);
    let mut samples = 0;
    let spec = SimSpec::as_driven(&c).unwrap();
    let predicted = simulate(&spec, false).unwrap().metrics;
    for _ in 0..spec.samples() + 50 {
        r.step();
        max_pm = max_pm.max(r.host_view().2.abs());
        for t in r.telemetry.drain() {
            if let Telemetry::Sample(s) = t {
                if s.move_id == 3 && samples < spec.samples() {
                    samples += 1;
                    acc.add(s.error, s.torque);
                    saturated += usize::from(s.saturated);
                }
            }
        }
    }
    assert!(max_pm <= 100, "an RPDO1 carried {max_pm} ‰");
    assert!(saturated > 10, "saturated cycles: {saturated}");
    let m = acc.metrics();
    assert!((m.m_max - 0.34).abs() < 1e-12, "M_max {}", m.m_max);
    assert!(
        (m.e_max - predicted.e_max).abs() < 1e-6 * predicted.e_max,
        "e_max {} vs predicted {}",
        m.e_max,
        predicted.e_max
    );
}
