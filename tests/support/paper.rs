//! The paper's case (Bruzzone et al. 2021, Section 7), shared by the integration tests.
#![allow(dead_code)]

use fracaxis::control::{Criterion, Gains, PidGains, PiiddGains, TuneSpec};
use fracaxis::plant::Plant;

/// The axis of the paper.
pub const PLANT: Plant = Plant {
    inertia: 1.04e-3,
    damping: 1.45e-3,
};

/// The paper's PID.
pub const PID: PidGains = PidGains {
    kp: 0.25,
    ki: 0.005,
    kd: 0.035,
};

/// PII½DD½ by the ρ rule with ρ = 4.
pub fn tuned(criterion: Criterion) -> PiiddGains {
    fracaxis::control::tuning::tune(&TuneSpec {
        pid: PID,
        rho: 4.0,
        criterion,
    })
    .expect("the paper's PID tunes")
}

/// Relative closeness.
pub fn close(a: f64, b: f64, rel: f64) -> bool {
    (a - b).abs() <= rel * b.abs()
}

/// `x` rounded to two significant digits.
pub fn two_digits(x: f64) -> f64 {
    let e = x.abs().log10().floor();
    let f = 10f64.powf(e - 1.0);
    (x / f).round() * f
}

/// Gains::Pid of the paper.
pub fn pid() -> Gains {
    Gains::Pid(PID)
}
