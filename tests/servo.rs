//! The servo cycle closed around the exact plant, as the virtual rotor closes it over CAN, against
//! the offline simulation and the paper; and its supervision (following error, encoder jumps,
//! stops, fault reset).

use std::path::Path;

use fracaxis::config::Config;
use fracaxis::control::Law;
use fracaxis::metrics::MetricsAccumulator;
use fracaxis::plant::PlantState;
use fracaxis::servo::{FaultKind, Servo, ServoConfig, ServoState};
use fracaxis::sim::{simulate, SimSpec};
use fracaxis::units;

fn preset(name: &str) -> Config {
    Config::load(
        &Path::new(env!("CARGO_MANIFEST_DIR"))
            .join("config")
            .join(name),
    )
    .unwrap()
}

fn servo_for(c: &Config, following_error_limit: f64) -> Servo {
    let t = c.trajectory.unwrap();
    let cc = &c.controller;
    let law = Law::new(cc.gains, cc.period, cc.memory, cc.torque_limit).unwrap();
    Servo::new(
        ServoConfig {
            period: cc.period,
            counts_per_rad: f64::from(c.drive.counts_per_rev) / std::f64::consts::TAU,
            rated_torque: c.drive.rated_torque,
            max_torque_per_mille: i16::MAX as u16,
            following_error_limit,
            max_speed: 1000.0,
            accel: t.accel,
            speed: t.speed,
            max_accel: f64::INFINITY,
            travel: fracaxis::limits::Travel::NONE,
        },
        law,
    )
}

/// Run the servo against the exact plant for `n` periods, the drive applying each torque at once
/// and reporting its position in wrapping counts, as the virtual rotor does.
fn close_loop(
    servo: &mut Servo,
    c: &Config,
    n: usize,
    mut at: impl FnMut(usize, &mut Servo),
) -> (MetricsAccumulator, PlantState) {
    let zoh = c.plant.unwrap().zoh(c.controller.period);
    let mut state = PlantState::default();
    let mut acc = MetricsAccumulator::new(c.controller.period);
    for k in 0..n {
        at(k, servo);
        let raw = units::rad_to_wrapped_counts(state.position, c.drive.counts_per_rev);
        let out = servo.step(raw);
        acc.add(out.error, out.torque);
        state = zoh.apply(state, out.torque);
    }
    (acc, state)
}

#[test]
fn servo_loop_reproduces_the_simulation_and_table_2() {
    for (name, paper_e_max, paper_e_mean) in [
        ("pid.toml", 1.903, 0.532),
        ("piidd-h.toml", 0.556, 0.126),
        ("piidd-l.toml", 1.266, 0.284),
    ] {
        let c = preset(name);
        let spec = SimSpec::as_driven(&c).unwrap();
        let predicted = simulate(&spec, false).unwrap().metrics;
        let mut servo = servo_for(&c, f64::INFINITY);
        let distance = c.trajectory.unwrap().distance;
        let (acc, _) = close_loop(&mut servo, &c, spec.samples(), |k, s| {
            if k == 0 {
                s.start_move(distance).unwrap()
            }
        });
        let m = acc.metrics();
        // Same arithmetic path in different code: agreement to rounding.
        assert!(
            (m.e_max - predicted.e_max).abs() < 1e-9,
            "{name}: {} vs {}",
            m.e_max,
            predicted.e_max
        );
        assert!((m.e_c - predicted.e_c).abs() < 1e-9 * predicted.e_c);
        // And the paper's figures, independently.
        assert!(
            ((m.e_max - paper_e_max) / paper_e_max).abs() < 0.02,
            "{name} e_max {}",
            m.e_max
        );
        assert!(
            ((m.e_mean - paper_e_mean) / paper_e_mean).abs() < 0.02,
            "{name} e_mean {}",
            m.e_mean
        );
        assert_eq!(servo.state(), ServoState::Holding);
    }
}

#[test]
fn moves_start_from_where_the_axis_holds_and_end_there() {
    let c = preset("piidd-h.toml");
    let mut servo = servo_for(&c, f64::INFINITY);
    let (_, end) = close_loop(&mut servo, &c, 2000, |k, s| match k {
        0 => s.start_move(-5.0).unwrap(),
        600 => s.start_move(12.5).unwrap(),
        _ => {}
    });
    assert_eq!(servo.state(), ServoState::Holding);
    assert!((end.position - 12.5).abs() < 0.01, "{}", end.position);
}

#[test]
fn following_error_over_the_limit_faults_and_cuts_torque() {
    let c = preset("pid.toml");
    let mut servo = servo_for(&c, 0.5); // the PID lags 1.9 rad on this move
    let mut faulted_at = None;
    let zoh = c.plant.unwrap().zoh(c.controller.period);
    let mut state = PlantState::default();
    servo.start_move(80.0).unwrap();
    for k in 0..300 {
        let out = servo.step(units::rad_to_wrapped_counts(state.position, 1 << 20));
        if out.fault.is_some() && faulted_at.is_none() {
            faulted_at = Some(k);
            assert_eq!(out.fault, Some(FaultKind::FollowingError));
            assert!(out.error.abs() > 0.5);
        }
        if faulted_at.is_some() {
            assert_eq!(out.torque_per_mille, 0);
        }
        state = zoh.apply(state, out.torque);
    }
    assert!(faulted_at.is_some());
    assert!(servo.start_move(0.0).is_err(), "moves refused in fault");
    servo.fault_reset().unwrap();
    assert_eq!(servo.state(), ServoState::Holding);
    // After the reset the axis holds where it is: no torque step from a stale reference.
    let here = units::rad_to_wrapped_counts(state.position, 1 << 20);
    let out = servo.step(here);
    assert!(out.error.abs() < 1e-5, "{}", out.error);
}

#[test]
fn an_impossible_encoder_step_is_a_fault() {
    let c = preset("pid.toml");
    let mut servo = servo_for(&c, f64::INFINITY);
    assert!(servo.step(1000).fault.is_none());
    // 1000 rad/s for 6 ms is 6 rad ≈ 10⁶ counts; jump by 2·10⁶.
    let out = servo.step(2_001_000);
    assert_eq!(out.fault, Some(FaultKind::EncoderJump));
    assert_eq!(out.torque_per_mille, 0);
    // Across the i32 wrap, a small real step is no jump.
    let mut servo = servo_for(&c, f64::INFINITY);
    servo.step(i32::MAX - 10);
    assert!(servo.step(i32::MIN + 10).fault.is_none());
}

/// Deadlines the loop skipped (its thread was kept from running) stretch the time between two
/// readings: with 2 skipped the reading lies 3 periods after the last, so the jump check allows
/// max_speed over 3 periods (1000 rad/s × 18 ms = 18 rad); a step one period could not make but
/// three can is no fault, one three cannot make is.
#[test]
fn skipped_phases_stretch_the_encoder_jump_limit_over_the_time_that_passed() {
    let c = preset("pid.toml");
    let per_rad = f64::from(c.drive.counts_per_rev) / std::f64::consts::TAU;
    let one_period = 1000.0 * c.controller.period; // rad
    let counts = |rad: f64| (rad * per_rad).round() as i32;
    let mut servo = servo_for(&c, f64::INFINITY);
    assert!(servo.step(0).fault.is_none());
    servo.skipped_phases(2);
    let out = servo.step(counts(2.9 * one_period));
    assert_eq!(out.fault, None, "2.9 periods' worth after 3 periods");
    // No skip: the next reading is one period later again.
    let mut servo = servo_for(&c, f64::INFINITY);
    servo.step(0);
    let out = servo.step(counts(1.1 * one_period));
    assert_eq!(out.fault, Some(FaultKind::EncoderJump));
    let mut servo = servo_for(&c, f64::INFINITY);
    servo.step(0);
    servo.skipped_phases(2);
    let out = servo.step(counts(3.1 * one_period));
    assert_eq!(out.fault, Some(FaultKind::EncoderJump));
}

#[test]
fn stop_brakes_the_reference_at_the_acceleration_limit() {
    let c = preset("piidd-h.toml");
    let mut servo = servo_for(&c, f64::INFINITY);
    // Stop at 0.5 s, mid-cruise at 100 rad/s and 30 rad: braking at 500 rad/s² adds v²/2a = 10 rad.
    let stop_k = (0.5f64 / 0.006).round() as usize;
    let (_, end) = close_loop(&mut servo, &c, 600, |k, s| {
        if k == 0 {
            s.start_move(80.0).unwrap()
        }
        if k == stop_k {
            s.stop()
        }
    });
    let t_stop = stop_k as f64 * 0.006;
    // The trapezoid's position at t_stop (10 rad of acceleration to 0.2 s, then 100 rad/s) plus
    // v²/2a: exact, the stop taking the reference of that very cycle (a cycle early or late is
    // 0.6 rad off, which the 0.6 rad this allowed before did not tell apart).
    let expected = 10.0 + 100.0 * (t_stop - 0.2) + 10.0;
    assert_eq!(servo.state(), ServoState::Holding);
    assert!(
        (servo.target() - expected).abs() < 1e-9,
        "{} vs {expected}",
        servo.target()
    );
    assert!((end.position - servo.target()).abs() < 0.01);
}

/// Missed exchanges never freeze time: with a PID (kp, ki, kd) on a move, cycles 40 and 41 lose
/// their position; the servo predicts θ̂ by repeating the last change per period, and the torque
/// is the PID's closed form on that error, the reference having advanced two periods. Written out
/// here: M_k = kp e_k + ki Ts Σ_{j≤k} e_j + kd (e_k − e_{k−1})/Ts, quantised to per mille.
#[test]
fn missed_exchanges_advance_the_reference_and_the_law_on_the_predicted_position() {
    let c = preset("pid.toml");
    let fracaxis::control::Gains::Pid(g) = c.controller.gains else {
        panic!("pid.toml is a PID")
    };
    let ts = c.controller.period;
    let cpr = c.drive.counts_per_rev;
    let mut servo = servo_for(&c, 1e9);
    let zoh = c.plant.unwrap().zoh(ts);
    let mut state = PlantState::default();
    // The reference each cycle, and θ as the servo takes it (measured or predicted).
    let (mut sum_e, mut e_prev) = (0.0, 0.0);
    let mut seen: Vec<f64> = Vec::new();
    let mut refs = Vec::new();
    for k in 0..80 {
        if k == 1 {
            servo.start_move(80.0).unwrap();
        }
        let out = if k == 40 || k == 41 {
            let n = seen.len();
            let predicted = seen[n - 1] + (seen[n - 1] - seen[n - 2]);
            let out = servo.step_missed();
            assert!(
                (out.position - predicted).abs() < 1e-12,
                "cycle {k}: predicted {predicted}, servo used {}",
                out.position
            );
            out
        } else {
            let raw = units::rad_to_wrapped_counts(state.position, cpr);
            servo.step(raw)
        };
        seen.push(out.position);
        refs.push(out.reference);
        let e = out.reference - out.position;
        sum_e += e;
        let m = g.kp * e + g.ki * ts * sum_e + g.kd * (e - e_prev) / ts;
        let want = units::torque_to_per_mille(m, c.drive.rated_torque, i16::MAX as u16);
        assert_eq!(out.torque_per_mille, want, "cycle {k}: M = {m}");
        e_prev = e;
        state = zoh.apply(state, out.torque);
    }
    // The reference advanced on every cycle, misses included (no frozen period).
    for k in 2..79 {
        assert!(refs[k + 1] > refs[k], "reference stalled at cycle {k}");
    }
}

/// Moves are checked against the soft travel limits and `[safety]` speed and acceleration, a
/// time-scaled (`--together`) move too, each refusal with the figures.
#[test]
fn moves_outside_the_travel_or_beyond_the_limits_are_refused() {
    use fracaxis::servo::ServoRefusal;
    let c = preset("pid.toml");
    let t = c.trajectory.unwrap();
    let cc = &c.controller;
    let make = |max_speed: f64, max_accel: f64| {
        let law = Law::new(cc.gains, cc.period, cc.memory, Some(3.4)).unwrap();
        Servo::new(
            ServoConfig {
                period: cc.period,
                counts_per_rad: f64::from(c.drive.counts_per_rev) / std::f64::consts::TAU,
                rated_torque: c.drive.rated_torque,
                max_torque_per_mille: 1000,
                following_error_limit: f64::INFINITY,
                max_speed,
                accel: t.accel,
                speed: t.speed,
                max_accel,
                travel: fracaxis::limits::Travel {
                    min: -2.0,
                    max: 50.0,
                },
            },
            law,
        )
    };
    let mut s = make(1000.0, f64::INFINITY);
    s.step(0);
    assert_eq!(
        s.start_move(80.0),
        Err(ServoRefusal::OutsideTravel {
            target: 80.0,
            min: -2.0,
            max: 50.0
        })
    );
    let e = s.start_move(-3.0).unwrap_err().to_string();
    assert!(e.contains("-3 rad") && e.contains("[-2, 50]"), "{e}");
    assert!(s.start_move(50.0).is_ok());
    // A 40 rad trapezoid at 500 rad/s², 100 rad/s reaches 100 rad/s: beyond max_speed 90.
    let mut s = make(90.0, f64::INFINITY);
    s.step(0);
    match s.start_move(40.0) {
        Err(ServoRefusal::TooFast { speed, .. }) => assert!((speed - 100.0).abs() < 1e-9),
        other => panic!("{other:?}"),
    }
    // A short move (a triangle peaking at √(500·4) ≈ 44.7 rad/s) passes; slowed to last 2 s it
    // passes too (time scaling only slows down).
    assert!(s.start_move(4.0).is_ok());
    let mut s = make(1000.0, 400.0);
    s.step(0);
    match s.start_move(10.0) {
        Err(ServoRefusal::TooFast {
            accel, max_accel, ..
        }) => {
            assert_eq!((accel, max_accel), (500.0, 400.0))
        }
        other => panic!("{other:?}"),
    }
    // The same move slowed to 10 s by a together move: acceleration 500/s² with s ≥ 2 passes.
    assert!(s.start_move_lasting(10.0, 10.0).is_ok());
}

/// "Current position is zero": refused while moving; taken while holding, it shifts position
/// and hold reference together (the torque of the next cycle is what it would have been, the
/// axis does not move); moves then count from it — a move to 0 returns to the plant's absolute
/// position where the zero was taken, and a move to 3 rad ends 3 rad beyond it. A zero kept
/// from an earlier run (`with_zero`) reads the drive's position relative to it from the start.
#[test]
fn the_host_side_zero_shifts_positions_and_moves_count_from_it() {
    use fracaxis::servo::ServoRefusal;
    let c = preset("piidd-h.toml");
    let zoh = c.plant.unwrap().zoh(c.controller.period);
    let cpr = c.drive.counts_per_rev;
    let mut servo = servo_for(&c, f64::INFINITY);
    let mut state = PlantState::default();
    let step = |servo: &mut Servo, state: &mut PlantState| {
        let out = servo.step(units::rad_to_wrapped_counts(state.position, cpr));
        *state = zoh.apply(*state, out.torque);
        out
    };
    assert_eq!(servo.set_zero_here(), Err(ServoRefusal::NotHolding));
    step(&mut servo, &mut state);
    servo.start_move(7.5).unwrap();
    for _ in 0..20 {
        step(&mut servo, &mut state);
    }
    assert_eq!(servo.set_zero_here(), Err(ServoRefusal::NotHolding));
    for _ in 0..1500 {
        step(&mut servo, &mut state);
    }
    assert_eq!(servo.state(), ServoState::Holding);
    let here = state.position;
    assert!((here - 7.5).abs() < 0.01, "{here}");

    // A twin that is not zeroed: the torques must stay the same cycle for cycle.
    let mut twin = servo_for(&c, f64::INFINITY);
    let mut twin_state = PlantState::default();
    let twin_step = |twin: &mut Servo, st: &mut PlantState| {
        let out = twin.step(units::rad_to_wrapped_counts(st.position, cpr));
        *st = zoh.apply(*st, out.torque);
        out
    };
    twin_step(&mut twin, &mut twin_state);
    twin.start_move(7.5).unwrap();
    for _ in 0..1520 {
        twin_step(&mut twin, &mut twin_state);
    }
    let zero = servo.set_zero_here().unwrap();
    assert_eq!(servo.zero(), zero);
    // The zero is the drive's position as the servo last read it: its count, in rad.
    let read = f64::from(units::rad_to_wrapped_counts(twin_state.position, cpr))
        * units::rad_per_count(cpr);
    assert!((zero - read).abs() < 1e-12, "{zero} vs {read}");
    for k in 0..50 {
        let (a, b) = (
            step(&mut servo, &mut state),
            twin_step(&mut twin, &mut twin_state),
        );
        assert_eq!(
            a.torque_per_mille, b.torque_per_mille,
            "cycle {k} after zeroing"
        );
        assert!((a.position - (b.position - zero)).abs() < 1e-9, "cycle {k}");
        assert!(a.position.abs() < 0.01, "cycle {k}: {}", a.position);
    }
    servo.start_move(3.0).unwrap();
    for _ in 0..1500 {
        step(&mut servo, &mut state);
    }
    assert!(
        (state.position - (here + 3.0)).abs() < 0.01,
        "{} vs {here} + 3",
        state.position
    );
    servo.start_move(0.0).unwrap();
    for _ in 0..1500 {
        step(&mut servo, &mut state);
    }
    assert!(
        (state.position - here).abs() < 0.01,
        "{} vs {here}",
        state.position
    );

    // After a restart the kept zero applies from the first reading.
    let mut again = servo_for(&c, f64::INFINITY).with_zero(zero);
    let out = again.step(units::rad_to_wrapped_counts(state.position, cpr));
    assert!(out.position.abs() < 0.01, "{}", out.position);
    assert!((out.position - (state.position - zero)).abs() < 1e-5);
}

/// The soft travel limits count from the zero: a zero that would leave the axis beyond them
/// (0 outside [min, max]) is refused, naming them.
#[test]
fn a_zero_outside_the_travel_limits_is_refused() {
    use fracaxis::servo::ServoRefusal;
    let c = preset("pid.toml");
    let cc = &c.controller;
    let law = Law::new(cc.gains, cc.period, cc.memory, Some(3.4)).unwrap();
    let t = c.trajectory.unwrap();
    let mut s = Servo::new(
        ServoConfig {
            period: cc.period,
            counts_per_rad: f64::from(c.drive.counts_per_rev) / std::f64::consts::TAU,
            rated_torque: c.drive.rated_torque,
            max_torque_per_mille: 1000,
            following_error_limit: f64::INFINITY,
            max_speed: 1000.0,
            accel: t.accel,
            speed: t.speed,
            max_accel: f64::INFINITY,
            travel: fracaxis::limits::Travel {
                min: 1.0,
                max: 50.0,
            },
        },
        law,
    );
    s.step(units::rad_to_wrapped_counts(5.0, c.drive.counts_per_rev));
    let e = s.set_zero_here().unwrap_err();
    assert_eq!(
        e,
        ServoRefusal::ZeroOutsideTravel {
            min: 1.0,
            max: 50.0
        }
    );
    assert!(e.to_string().contains("[1, 50]"), "{e}");
    assert_eq!(s.zero(), 0.0);
}
