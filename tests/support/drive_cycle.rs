//! One cycle of the drive as the RT loop runs it, for the drive tests on any bus.

use std::time::Duration;

use fracaxis::bus::CanBus;
use fracaxis::drive::{Drive, DriveFault, Feedback};

/// SYNC, feedback, command (always sent, fault or not); the first error of the three.
pub fn cycle<B: CanBus>(
    d: &mut Drive<B>,
    clock: &mut impl FnMut() -> Duration,
    torque: i16,
) -> Result<Feedback, DriveFault> {
    let now = clock();
    let begun = d.begin_cycle(now);
    let fb = d.await_feedback(&mut *clock);
    d.send_command(torque).unwrap();
    begun?;
    fb
}
