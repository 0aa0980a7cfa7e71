//! The rotor's commissioning objects (issue 10): polarity 0x607E, the factor group 0x6091/0x6092,
//! 0x1006 and the AKD-like 0x60C2 rule. Expected values are closed forms and CiA 402's, not the
//! node's own output.

use super::*;

#[test]
fn reversed_polarity_negates_position_velocity_and_torque() {
    // 0x607E = 0xC0: the rotor turns the other way under a positive setpoint, and reports the
    // position negated, so the host sees θ(t) of the closed form with M > 0 all the same.
    let mut n = booted(settings(Timing::Lockstep));
    assert_eq!(read(&mut n, 0x607E, 0).unwrap().to_u8(), Ok(0));
    write(&mut n, 0x607E, 0, &[0xC0]).unwrap();
    let pm = 100i16; // 0.34 N·m
    enable(&mut n, pm, MS(1));
    let p = n.settings().plant;
    for k in 0..=200u32 {
        let out = n.on_frame(&sync_frame(), MS(2));
        let (_, c) = tpdo1(&out).unwrap();
        let t = f64::from(k) * 0.006;
        let expect = closed_form(p, 0.34, t);
        let theta = counts_to_rad(c);
        assert_within_half_a_count(theta, expect, &format!("k={k}: reported"));
        // The physics turned the other way: exactly the closed form, negated.
        let physics = n.plant_state().position;
        assert!(
            (physics + expect).abs() <= 1e-12 + 1e-9 * expect,
            "k={k}: the rotor is at {physics} rad, −closed form {}",
            -expect
        );
    }
    // 0x606C negated with the speed: the physics turn negatively, the report is positive.
    let v = i32::from_le_bytes(
        read(&mut n, 0x606C, 0)
            .unwrap()
            .to_u32()
            .unwrap()
            .to_le_bytes(),
    );
    assert!(n.plant_state().speed < 0.0 && v > 0, "{v}");
    // … and it is the closed form's ω(t) = (M/B)(1 − e^{−Bt/J}) at the last SYNC, t = 1.2 s,
    // in counts per second (rounded to one).
    let t = 200.0 * 0.006;
    let w = 0.34 / p.damping * (1.0 - (-p.damping * t / p.inertia).exp());
    let want = w / counts_to_rad(1);
    assert!(
        (f64::from(v) - want).abs() <= 0.5 + 1e-6,
        "0x606C = {v} counts/s, closed form {want}"
    );
    assert!(n.torque() < 0.0);
}

#[test]
fn gear_and_feed_scale_the_reported_position() {
    // 4096 increments per motor revolution, gear 3/1, no feed: 3·4096 counts per load revolution.
    let mut s = settings(Timing::Lockstep);
    s.counts_per_rev = 4096;
    s.gear = Ratio::new(3, 1);
    let mut n = booted(s.clone());
    assert_eq!(read(&mut n, 0x6091, 1).unwrap().to_u32(), Ok(3));
    assert_eq!(read(&mut n, 0x6091, 2).unwrap().to_u32(), Ok(1));
    assert_eq!(read(&mut n, 0x6092, 1), Err(SdoAbort::ObjectDoesNotExist));
    assert!((n.od().counts_per_load_rev() - 12288.0).abs() < 1e-9);
    // With a feed constant of 1000 per shaft revolution: 1000 counts per load revolution.
    s.feed = Some(Ratio::new(1000, 1));
    let mut n = booted(s);
    assert_eq!(read(&mut n, 0x6092, 1).unwrap().to_u32(), Ok(1000));
    assert!((n.od().counts_per_load_rev() - 1000.0).abs() < 1e-9);
    assert_eq!(
        write(&mut n, 0x6092, 2, &0u32.to_le_bytes()),
        Err(SdoAbort::ValueRange)
    );
}

#[test]
fn cycle_and_interpolation_periods_are_objects() {
    let mut n = booted(settings(Timing::Lockstep));
    assert_eq!(read(&mut n, 0x1006, 0).unwrap().to_u32(), Ok(0));
    write(&mut n, 0x1006, 0, &6000u32.to_le_bytes()).unwrap();
    assert_eq!(read(&mut n, 0x1006, 0).unwrap().to_u32(), Ok(6000));
    assert_eq!(read(&mut n, 0x60C2, 0).unwrap().to_u8(), Ok(2));
    assert_eq!(read(&mut n, 0x60C2, 1).unwrap().to_u8(), Ok(0));
    assert_eq!(read(&mut n, 0x60C2, 2).unwrap().to_i8(), Ok(-3));
    // Reset communication restores 0x1006 (a communication object), keeps 0x60C2.
    write(&mut n, 0x60C2, 1, &[6]).unwrap();
    nmt(&mut n, NmtCommand::ResetCommunication, MS(1));
    assert_eq!(read(&mut n, 0x1006, 0).unwrap().to_u32(), Ok(0));
    assert_eq!(read(&mut n, 0x60C2, 1).unwrap().to_u8(), Ok(6));
}

#[test]
fn a_wrong_interpolation_period_refuses_operation_enabled_with_emcy_6320() {
    // 6 ms nominal: 6·10⁻³ and 60·10⁻⁴ enable; 59·10⁻⁴ and 61·10⁻⁴ (1.7 % off) and 2·10⁻³ do
    // not.
    let cases = [
        (6u8, -3i8, true),
        (60, -4, true),
        (59, -4, false),
        (61, -4, false),
        (2, -3, false),
    ];
    for (value, index, ok) in cases {
        let mut n = booted(settings(Timing::Lockstep));
        write(&mut n, 0x60C2, 1, &[value]).unwrap();
        write(&mut n, 0x60C2, 2, &[index as u8]).unwrap();
        nmt(&mut n, NmtCommand::Start, MS(1));
        let mut cw = 0;
        let mut seen = Vec::new();
        for _ in 0..6 {
            if matches!(
                n.drive_state(),
                Cia402State::OperationEnabled | Cia402State::Fault
            ) {
                break;
            }
            cw = controlword_toward_enabled(n.statusword(), cw);
            seen.extend(emcys(&n.on_frame(&rpdo1(cw, 0), MS(1))));
        }
        if ok {
            assert_eq!(
                n.drive_state(),
                Cia402State::OperationEnabled,
                "{value}e{index}"
            );
            assert!(seen.is_empty());
        } else {
            assert_eq!(n.drive_state(), Cia402State::Fault, "{value}e{index}");
            assert_eq!(seen.len(), 1, "{seen:?}");
            assert_eq!(seen[0].code, 0x6320);
            assert_eq!(seen[0].manufacturer[0], INTERPOLATION_MISMATCH);
            assert_eq!(n.torque(), 0.0);
        }
    }
}

/// An internal limit below 0x6072 (`FaultInjection::internal_limit`, as a drive's current limit):
/// 500 ‰ of 3.4 N·m applies 1.7 N·m and sets bit 11 above it; at or below it the setpoint acts
/// as sent and bit 11 is clear; 0x6072 below the internal limit wins.
#[test]
fn an_internal_limit_below_0x6072_clamps_and_sets_bit_11() {
    let mut s = settings(Timing::Lockstep);
    s.faults.internal_limit = Some(500);
    let mut n = booted(s);
    enable(&mut n, 800, MS(1));
    assert!((n.torque() - 1.7).abs() < 1e-12, "{}", n.torque());
    assert_ne!(n.statusword() & (1 << 11), 0);
    n.on_frame(&rpdo1(0x000F, -500), MS(2));
    assert!((n.torque() + 1.7).abs() < 1e-12, "{}", n.torque());
    assert_eq!(n.statusword() & (1 << 11), 0, "at the limit, not above it");
    write(&mut n, 0x6072, 0, &300u16.to_le_bytes()).unwrap();
    n.on_frame(&rpdo1(0x000F, 400), MS(3));
    assert!((n.torque() - 1.02).abs() < 1e-12, "{}", n.torque());
    assert_ne!(n.statusword() & (1 << 11), 0);
}
