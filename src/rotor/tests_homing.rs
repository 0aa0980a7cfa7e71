//! The rotor's CiA 402 homing mode (6), methods 35 and 37: expected values from CiA 402's homing
//! statusword table and `sim/virtual-rotor-od.md` ("0x6064 reads 0x607C at the home").

use super::*;
use crate::canopen::cia402::SW_HOMING_ATTAINED;

const SW_HOMING: u16 = SW_HOMING_ERROR | SW_TARGET_USED | SW_TARGET_REACHED;

fn sw(n: &mut RotorNode) -> u16 {
    read(n, 0x6041, 0).unwrap().to_u16().unwrap()
}

fn position(n: &mut RotorNode) -> i32 {
    read(n, 0x6064, 0).unwrap().to_i32().unwrap()
}

fn cw(n: &mut RotorNode, v: u16) {
    write(n, 0x6040, 0, &v.to_le_bytes()).unwrap();
}

/// The rotor's angle in 0x6064 counts (no noise, normal polarity, 2²⁰ per revolution).
fn encoder(n: &RotorNode) -> i64 {
    (n.plant_state().position / std::f64::consts::TAU * f64::from(1u32 << 20)).round() as i64
}

#[test]
fn homing_on_the_current_position_sets_0x6064_to_the_home_offset() {
    let mut n = booted(settings(Timing::RealTime));
    enable(&mut n, 300, MS(1));
    n.on_frame(&sync_frame(), MS(200));
    let moved = position(&mut n);
    assert!(moved > 1000, "the rotor turned: {moved} counts");
    assert_eq!(i64::from(moved), encoder(&n));
    // Power stage off, mode 6, method 37, offset 12345; on again by SDO.
    n.on_frame(&rpdo1(0x0006, 300), MS(201));
    write(&mut n, 0x6060, 0, &[6]).unwrap();
    assert_eq!(read(&mut n, 0x6061, 0).unwrap().to_i8(), Ok(6));
    write(&mut n, 0x6098, 0, &[37]).unwrap();
    write(&mut n, 0x607C, 0, &12345i32.to_le_bytes()).unwrap();
    cw(&mut n, 0x000F);
    assert_eq!(n.drive_state(), Cia402State::OperationEnabled);
    // Not started: 0 0 1; no torque in mode 6 though 0x6071 holds 300 ‰.
    assert_eq!(sw(&mut n) & SW_HOMING, SW_TARGET_REACHED);
    assert_eq!(n.torque(), 0.0);
    // Start (rising bit 4): completed, 0 1 1, and the position reads the offset here.
    cw(&mut n, 0x001F);
    assert_eq!(
        sw(&mut n) & SW_HOMING,
        SW_HOMING_ATTAINED | SW_TARGET_REACHED
    );
    assert_eq!(position(&mut n), 12345);
    let shift = 12345 - encoder(&n);
    // The shift holds as the rotor coasts on, and in the torque mode again.
    write(&mut n, 0x6060, 0, &[10]).unwrap();
    assert_eq!(
        sw(&mut n) & SW_HOMING,
        SW_TARGET_USED,
        "CST: bit 12 is target used, 13 and 10 clear"
    );
    let out = n.on_frame(&sync_frame(), MS(400));
    let (_, p) = tpdo1(&out).expect("TPDO1 at SYNC");
    assert_eq!(i64::from(p), encoder(&n) + shift);
    // Bit 4 held high is no new start; a new rising edge re-homes with the new offset.
    write(&mut n, 0x6060, 0, &[6]).unwrap();
    write(&mut n, 0x607C, 0, &0i32.to_le_bytes()).unwrap();
    cw(&mut n, 0x001F);
    assert_eq!(
        sw(&mut n) & SW_HOMING,
        SW_TARGET_REACHED,
        "mode left: cleared"
    );
    assert_ne!(position(&mut n), 0);
    cw(&mut n, 0x000F);
    cw(&mut n, 0x001F);
    assert_eq!(position(&mut n), 0);
    // NMT reset node is an application reset: the home is lost.
    nmt(&mut n, NmtCommand::ResetNode, MS(401));
    assert_eq!(i64::from(position(&mut n)), encoder(&n));
}

#[test]
fn homing_method_35_homes_and_no_method_fails() {
    let mut n = booted(settings(Timing::RealTime));
    write(&mut n, 0x6060, 0, &[6]).unwrap();
    for (cwd, _) in [(0x0006u16, 0), (0x0007, 0), (0x000F, 0)] {
        cw(&mut n, cwd);
    }
    assert_eq!(n.drive_state(), Cia402State::OperationEnabled);
    // Method 0 (the default): the start fails, 1 0 1.
    cw(&mut n, 0x001F);
    assert_eq!(sw(&mut n) & SW_HOMING, SW_HOMING_ERROR | SW_TARGET_REACHED);
    cw(&mut n, 0x000F);
    write(&mut n, 0x6098, 0, &[35]).unwrap();
    write(&mut n, 0x607C, 0, &(-777i32).to_le_bytes()).unwrap();
    cw(&mut n, 0x001F);
    assert_eq!(
        sw(&mut n) & SW_HOMING,
        SW_HOMING_ATTAINED | SW_TARGET_REACHED
    );
    assert_eq!(position(&mut n), -777);
    // Bit 4 outside Operation enabled starts nothing.
    cw(&mut n, 0x0006);
    cw(&mut n, 0x0016);
    write(&mut n, 0x6098, 0, &[0]).unwrap();
    cw(&mut n, 0x001F);
    assert_eq!(
        sw(&mut n) & SW_HOMING,
        SW_HOMING_ATTAINED | SW_TARGET_REACHED,
        "bit 4 was already high when Operation enabled was entered: no rising edge there"
    );
}

#[test]
fn homing_methods_that_move_the_axis_are_refused() {
    let mut n = booted(settings(Timing::Lockstep));
    for m in [1u8, 17, 33, 34, 36, 0xFF] {
        assert_eq!(
            write(&mut n, 0x6098, 0, &[m]),
            Err(SdoAbort::ValueRange),
            "method {m}"
        );
    }
    assert_eq!(read(&mut n, 0x6098, 0).unwrap().to_i8(), Ok(0));
    assert_eq!(read(&mut n, 0x607C, 0).unwrap().to_i32(), Ok(0));
    assert_eq!(
        write(&mut n, 0x6098, 0, &[37, 0]),
        Err(SdoAbort::LengthMismatch)
    );
}

/// `FaultInjection::homing`: a start that completes late is in progress (`0 0 0`, CiA 402's
/// "homing procedure is in progress") until exactly its time, which the node names as a
/// deadline, then attained (`0 1 1`); one that never completes stays in progress, and leaving
/// mode 6 clears it (`0 0 1` when back).
#[test]
fn a_late_or_endless_homing_is_in_progress_until_its_time() {
    for (homing, done) in [
        (HomingCompletion::After(MS(50)), Some(MS(50))),
        (HomingCompletion::Never, None),
    ] {
        let mut s = settings(Timing::Lockstep);
        s.faults.homing = homing;
        let mut n = booted(s);
        write(&mut n, 0x6060, 0, &[6]).unwrap();
        write(&mut n, 0x6098, 0, &[35]).unwrap();
        for c in [0x0006, 0x0007, 0x000F, 0x001F] {
            cw(&mut n, c);
        }
        assert_eq!(sw(&mut n) & SW_HOMING, 0, "{homing:?}: in progress");
        assert_eq!(n.next_deadline().filter(|&d| d == MS(50)), done);
        n.poll(MS(50) - Duration::from_micros(1));
        assert_eq!(sw(&mut n) & SW_HOMING, 0, "{homing:?}: 1 µs before");
        n.poll(MS(50));
        let want = if done.is_some() {
            SW_HOMING_ATTAINED | SW_TARGET_REACHED
        } else {
            0
        };
        assert_eq!(sw(&mut n) & SW_HOMING, want, "{homing:?}: at 50 ms");
        n.poll(Duration::from_secs(3600));
        assert_eq!(sw(&mut n) & SW_HOMING, want, "{homing:?}: an hour on");
        write(&mut n, 0x6060, 0, &[10]).unwrap();
        write(&mut n, 0x6060, 0, &[6]).unwrap();
        assert_eq!(
            sw(&mut n) & SW_HOMING,
            SW_TARGET_REACHED,
            "{homing:?}: left"
        );
    }
}
