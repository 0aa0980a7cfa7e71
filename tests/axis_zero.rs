//! `ctl home`'s host-side zero in the RT cycle, hardware-free (simulated bus, virtual rotor in
//! lockstep): refused while moving, taken while holding without a bump, and moves count from
//! it — the drive's own position (unwrapped 0x6064) ends at zero + target.

#[path = "support/axis_rig.rs"]
mod rig;

use fracaxis::axis::{AxisEvent, AxisRequest, MoveEnd, Telemetry};
use fracaxis::rotor::FaultInjection;
use fracaxis::servo::ServoRefusal;
use rig::{preset, rig, Rig};

fn ended(r: &mut Rig, id: u64) -> Vec<Telemetry> {
    let (hit, _) = r.run_until(3000, |t| {
        matches!(
            t,
            Telemetry::Event {
                event: AxisEvent::MoveEnded { id: i, end: MoveEnd::Completed },
                ..
            } if *i == id
        )
    });
    assert!(hit, "move {id} did not complete");
    // Settle: the profile's end is not the loop's.
    r.run_until(800, |_| false).1
}

fn last_position(seen: &[Telemetry]) -> f64 {
    seen.iter()
        .rev()
        .find_map(|t| match t {
            Telemetry::Sample(s) => Some(s.position),
            _ => None,
        })
        .unwrap()
}

#[test]
fn zero_is_refused_while_moving_and_moves_count_from_it() {
    let c = preset("piidd-h.toml");
    let mut r = rig(&c, FaultInjection::default(), f64::INFINITY);
    assert!(r.run_until(200, rig::is_enabled).0);
    assert!(r.requests.push(AxisRequest::Move {
        target: 7.5,
        id: 1,
        record_samples: 0,
    }));
    r.step();
    r.step();
    assert!(r.requests.push(AxisRequest::Zero));
    let (_, seen) = r.run_until(2, |_| false);
    assert!(
        seen.iter().any(|t| matches!(
            t,
            Telemetry::Event {
                event: AxisEvent::Refused(ServoRefusal::NotHolding),
                ..
            }
        )),
        "zero while moving must be refused: {seen:?}"
    );
    assert_eq!(r.cycle.servo(0).zero(), 0.0);
    let _ = seen;
    let seen = ended(&mut r, 1);
    let here = last_position(&seen);
    assert!((here - 7.5).abs() < 0.01, "{here}");

    assert!(r.requests.push(AxisRequest::Zero));
    let (hit, seen) = r.run_until(5, |t| {
        matches!(
            t,
            Telemetry::Event {
                event: AxisEvent::Zeroed { .. },
                ..
            }
        )
    });
    assert!(hit, "{seen:?}");
    let zero = r.cycle.servo(0).zero();
    // The zero is the drive's position when it was taken: within the hold's few counts of 7.5.
    assert!((zero - 7.5).abs() < 0.01, "{zero}");
    let (_, after) = r.run_until(20, |_| false);
    let p = last_position(&after);
    // The axis holds still (settled 800 cycles): the zero is the position read when it was taken
    // and the host then reads 0, both to the few counts a hold may wander (measured: 0 counts;
    // a zero taken or applied 0.1 % wrong is over a hundred counts off).
    let count = 1.0 / r.cycle.drive(0).info().counts_per_rad;
    assert!(
        (zero - here).abs() <= 10.0 * count,
        "zero {zero} rad, held at {here} rad"
    );
    assert!(p.abs() <= 10.0 * count, "position after zeroing: {p}");

    assert!(r.requests.push(AxisRequest::Move {
        target: -2.0,
        id: 2,
        record_samples: 0,
    }));
    let seen = ended(&mut r, 2);
    let homed = last_position(&seen);
    assert!((homed + 2.0).abs() < 0.01, "{homed}");
    // Independently of the host's frame: the drive's own 0x6064 of this cycle (the raw counts
    // of its TPDO1, which the zero never touches) is 7.5 − 2 = 5.5 rad, where the axis was
    // zeroed less the move. (Host position + zero would be equal to it by construction.)
    let Some(fracaxis::drive::Feedback::Fresh(reading)) = r.cycle.drive(0).feedback() else {
        panic!("no fresh TPDO1 in the last cycle");
    };
    let counts_per_rad = r.cycle.drive(0).info().counts_per_rad;
    let drive = f64::from(reading.position) / counts_per_rad;
    assert!(
        (drive - (zero + homed)).abs() <= 1.0 / counts_per_rad + 1e-12,
        "drive position {drive} rad, the host's {homed} rad + zero {zero} rad"
    );
    assert!((drive - 5.5).abs() < 0.02, "drive position {drive} rad");
}
