//! Shared by the rotor tests (in-memory and vcan0): settings, one RT-style cycle, and the
//! constant-torque run checked against the closed form θ = (M/B)(t − (J/B)(1 − e^{−Bt/J})).

use std::time::Duration;

use fracaxis::bus::CanBus;
use fracaxis::canopen::NodeId;
use fracaxis::drive::{Drive, DriveSettings, Feedback};
use fracaxis::rotor::RotorSettings;
use fracaxis::units::{counts_to_rad, per_mille_to_torque, Unwrapper};

#[path = "drive_cycle.rs"]
mod cycle_support;
pub use cycle_support::cycle;

pub fn settings(node: NodeId) -> DriveSettings {
    DriveSettings {
        node_id: node,
        host_node_id: NodeId::new(100).unwrap(),
        sdo_timeout: Duration::from_secs(1),
        boot_timeout: Duration::from_secs(5),
        drive_heartbeat_ms: 20,
        host_heartbeat_ms: 20,
        heartbeat_timeout_factor: 10,
        tpdo_timeout: Duration::from_millis(50),
        tpdo_missing_limit: 3,
        enable_timeout: Duration::from_secs(5),
        ..DriveSettings::default()
    }
}

/// Enabled drive on a lockstep rotor: command `per_mille` for `n` cycles; every TPDO must
/// arrive and θ must follow the closed form to the encoder's resolution. The rotor integrates
/// J θ'' + B θ' = M exactly (the torque is a whole per mille, so exact too) and reports θ rounded
/// to the nearest count: the only error is that rounding, at most half a count (a wrong J, B,
/// rated torque or scale, or a torque one cycle late, is thousands of counts off within the
/// run). Returns the largest error seen, in counts.
pub fn constant_torque_run<B: CanBus>(
    d: &mut Drive<B>,
    clock: &mut impl FnMut() -> Duration,
    rotor: &RotorSettings,
    per_mille: i16,
    n: usize,
) -> f64 {
    let (j, b) = (rotor.plant.inertia, rotor.plant.damping);
    let ts = rotor.period.as_secs_f64();
    let m = per_mille_to_torque(per_mille, rotor.rated_torque);
    let cpr = d.info().counts_per_rev;
    let rad_per_count = counts_to_rad(1, cpr);
    let mut unwrap = Unwrapper::new();
    let mut worst: f64 = 0.0;
    for k in 0..n {
        let r = match cycle(d, clock, per_mille).unwrap() {
            Feedback::Fresh(r) => r,
            Feedback::Missed { consecutive } => panic!("cycle {k}: TPDO missed ({consecutive})"),
        };
        let theta = counts_to_rad(unwrap.update(r.position), cpr);
        // Cycle 0's TPDO is sampled before the first torque command: θ(0) = 0; the torque
        // sent in cycle k acts over the period up to the SYNC of cycle k + 1.
        let t = k as f64 * ts;
        let exact = (m / b) * (t - (j / b) * (1.0 - (-b * t / j).exp()));
        let counts = (theta - exact).abs() / rad_per_count;
        worst = worst.max(counts);
        assert!(
            counts <= HALF_COUNT,
            "cycle {k}: θ = {theta} rad, closed form {exact} rad: {counts:.3} counts apart"
        );
    }
    eprintln!("constant torque: largest error {worst:.4} counts");
    worst
}

/// Rounding to the nearest count, with room for the floating-point error of θ in radians.
const HALF_COUNT: f64 = 0.5 + 1e-6;
