//! A stand-in [`Axis`] for the tests of the watchdog and sd_notify: a loop counter that advances
//! on each look while `running`, nothing else.

use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};

use fracaxis::axis::service::{Axis, AxisCommand, AxisError, AxisStatus};
use fracaxis::control::{Gains, LiveTuning, PidGains};

/// A loop whose counter advances on each look while `running`, and counts the looks.
pub struct Loop {
    pub running: AtomicBool,
    pub cycles: AtomicU64,
    pub looks: AtomicU64,
}

impl Axis for Loop {
    fn status(&self) -> AxisStatus {
        AxisStatus::holding(
            Gains::Pid(PidGains {
                kp: 0.25,
                ki: 0.005,
                kd: 0.035,
            }),
            self.cycles.load(Ordering::SeqCst),
        )
    }
    fn command(&self, _: AxisCommand) -> Result<(), AxisError> {
        Ok(())
    }
    fn retune(&self, _: LiveTuning) -> Result<(), AxisError> {
        Ok(())
    }
    fn progressed(&self) -> u64 {
        self.looks.fetch_add(1, Ordering::SeqCst);
        if self.running.load(Ordering::SeqCst) {
            self.cycles.fetch_add(1, Ordering::SeqCst) + 1
        } else {
            self.cycles.load(Ordering::SeqCst)
        }
    }
}
