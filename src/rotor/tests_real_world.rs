//! The rotor with `[rotor]`'s real-world options: each against a closed form, over frames.

use super::*;
use crate::plant::real_world::CompliantLoad;

/// TPDO2 in the default mapping: (velocity counts/s, torque actual ‰).
fn tpdo2(out: &Outbox) -> Option<(i32, i16)> {
    out.iter().find(|f| f.id == 0x280 + u16::from(N)).map(|f| {
        (
            i32::from_le_bytes([f.data[0], f.data[1], f.data[2], f.data[3]]),
            i16::from_le_bytes([f.data[4], f.data[5]]),
        )
    })
}

fn with(timing: Timing, rw: RealWorld) -> RotorNode {
    let mut s = settings(timing);
    s.real_world = rw;
    booted(s)
}

/// Lockstep: a torque received after SYNC k₀ acts from t_k₀ + d, so θ(t) is the closed form
/// from rest at t − t_k₀ − d.
#[test]
fn lockstep_transport_delay_shifts_the_torque_by_the_delay() {
    let d = 0.0015;
    let mut n = with(
        Timing::Lockstep,
        RealWorld {
            transport_delay: d,
            ..RealWorld::default()
        },
    );
    enable(&mut n, 0, MS(1));
    let p = n.settings().plant;
    for k in 0..5u64 {
        n.on_frame(&sync_frame(), MS(2 + k));
    }
    // Keep Operation enabled (0x0F) and command 100 ‰ = 0.34 N·m after SYNC 4.
    n.on_frame(&rpdo1(0x0F, 100), MS(7));
    for k in 1..=100u32 {
        let out = n.on_frame(&sync_frame(), MS(7) + MS(u64::from(k)));
        let (_, c) = tpdo1(&out).unwrap();
        let expect = closed_form(p, 0.34, f64::from(k) * 0.006 - d);
        let theta = counts_to_rad(c);
        assert!(
            (theta - expect).abs() <= 1e-5 + 1e-7 * expect,
            "k={k}: {theta} vs {expect}"
        );
    }
}

/// Real time, torque on receipt: the command received at t₀ acts from t₀ + d.
#[test]
fn real_time_transport_delay_shifts_the_torque_by_the_delay() {
    let d = 0.002;
    let mut n = with(
        Timing::RealTime,
        RealWorld {
            transport_delay: d,
            ..RealWorld::default()
        },
    );
    enable(&mut n, 0, MS(1));
    let p = n.settings().plant;
    let t0 = MS(10);
    n.on_frame(&sync_frame(), t0);
    n.on_frame(&rpdo1(0x0F, 100), t0);
    for (ms, expect) in [(1u64, 0.0), (2, 0.0), (6, closed_form(p, 0.34, 0.004))] {
        let out = n.on_frame(&sync_frame(), t0 + MS(ms));
        let (_, c) = tpdo1(&out).unwrap();
        let theta = counts_to_rad(c);
        assert!(
            (theta - expect).abs() <= 1e-5,
            "{ms} ms: {theta} vs {expect}"
        );
    }
}

/// A first-order current loop: 0x6077 reports τ = M (1 − e^{−ω_c t}) after a step of M.
#[test]
fn torque_actual_follows_the_current_loop() {
    let f = 20.0;
    let mut n = with(
        Timing::Lockstep,
        RealWorld {
            current_bandwidth: Some(f),
            ..RealWorld::default()
        },
    );
    enable(&mut n, 0, MS(1));
    n.on_frame(&sync_frame(), MS(2));
    n.on_frame(&rpdo1(0x0F, 500), MS(3));
    let wc = std::f64::consts::TAU * f;
    for k in 1..=10u32 {
        let out = n.on_frame(&sync_frame(), MS(3) + MS(u64::from(k)));
        let (_, tq) = tpdo2(&out).unwrap();
        let expect = 500.0 * (1.0 - (-wc * f64::from(k) * 0.006).exp());
        assert!(
            (f64::from(tq) - expect).abs() <= 0.5 + 1e-6,
            "k={k}: {tq} vs {expect}"
        );
    }
}

/// 1000 lines per revolution under 2²⁰ counts: every reported position is a whole number of
/// lines (1048.576 counts each), rounded down.
#[test]
fn positions_come_in_whole_encoder_lines() {
    let mut n = with(
        Timing::Lockstep,
        RealWorld {
            encoder_resolution: Some(1000),
            ..RealWorld::default()
        },
    );
    enable(&mut n, 40, MS(1));
    let per_line = f64::from(1u32 << 20) / 1000.0;
    let p = n.settings().plant;
    for k in 0..=60u32 {
        let out = n.on_frame(&sync_frame(), MS(2) + MS(u64::from(k)));
        let (_, c) = tpdo1(&out).unwrap();
        let theta = closed_form(p, 40.0 / 1000.0 * 3.4, f64::from(k) * 0.006);
        let lines = (theta / std::f64::consts::TAU * 1000.0).floor();
        assert_eq!(c, (lines * per_line).round() as i32, "k={k}");
    }
}

/// Gaussian noise of σ = 40 counts at rest: the sample standard deviation of 4000 positions is
/// within 5 % of it (its standard error is about 1.1 %).
#[test]
fn encoder_noise_has_its_standard_deviation() {
    let mut n = with(
        Timing::Lockstep,
        RealWorld {
            encoder_noise: 40.0,
            seed: 3,
            ..RealWorld::default()
        },
    );
    enable(&mut n, 0, MS(1));
    let xs: Vec<f64> = (0..4000u64)
        .map(|k| f64::from(tpdo1(&n.on_frame(&sync_frame(), MS(2 + k))).unwrap().1))
        .collect();
    let mean = xs.iter().sum::<f64>() / xs.len() as f64;
    let sd = (xs.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / xs.len() as f64).sqrt();
    assert!((sd - 40.0).abs() < 2.0, "σ {sd}");
    assert!(mean.abs() < 3.0, "mean {mean}");
}

/// A compliant load: the encoder sees the motor; after a torque pulse the motor's speed rings at
/// the shaft's frequency while the whole axis's momentum is the pulse's impulse.
#[test]
fn the_encoder_sees_the_motor_of_a_two_mass_axis() {
    let load = CompliantLoad {
        inertia: 0.74e-3,
        stiffness: 190.0,
        damping: 0.0,
    };
    let mut s = settings(Timing::Lockstep);
    s.plant.damping = 0.0;
    s.real_world.load = Some(load);
    let mut n = booted(s);
    enable(&mut n, 0, MS(1));
    n.on_frame(&sync_frame(), MS(2));
    n.on_frame(&rpdo1(0x0F, 100), MS(3));
    n.on_frame(&sync_frame(), MS(4));
    n.on_frame(&rpdo1(0x0F, 0), MS(5));
    n.on_frame(&sync_frame(), MS(6));
    let st = n.axis_state();
    let jm = 1.04e-3 - load.inertia;
    let impulse = 0.34 * 0.006;
    let momentum = jm * st.motor.speed + load.inertia * st.load.speed;
    assert!(
        (momentum - impulse).abs() < 1e-9 * impulse.max(1.0),
        "{momentum} vs {impulse}"
    );
    assert_ne!(st.motor.speed, st.load.speed);
    assert_eq!(n.plant_state(), st.motor);
}

#[test]
fn rotor_table_reads_the_real_world_options() {
    let base = "[plant]\ninertia = 1.04e-3\ndamping = 1.45e-3\n\n[controller]\nlaw = \"pid\"\n\
                period = 0.006\nkp = 0.25\nki = 0.005\nkd = 0.035\n\n[rotor]\n";
    let text = format!(
        "{base}coulomb = 0.01\nstiction = 0.015\ncurrent_bandwidth = 800.0\n\
         transport_delay = 0.0005\nencoder_resolution = 65536\nencoder_noise = 2.0\nseed = 9\n\n\
         [rotor.load]\ninertia = 0.7e-3\nstiffness = 200.0\ndamping = 0.01\n"
    );
    let cfg = Config::parse(&text, std::path::Path::new("t.toml")).unwrap();
    let s = RotorSettings::from_config(&cfg, node_id(), Timing::RealTime).unwrap();
    let rw = s.real_world;
    assert_eq!(
        (
            rw.coulomb,
            rw.stiction,
            rw.current_bandwidth,
            rw.transport_delay
        ),
        (0.01, Some(0.015), Some(800.0), 0.0005)
    );
    assert_eq!(
        (rw.encoder_resolution, rw.encoder_noise, rw.seed),
        (Some(65536), 2.0, 9)
    );
    assert_eq!(
        rw.load,
        Some(CompliantLoad {
            inertia: 0.7e-3,
            stiffness: 200.0,
            damping: 0.01
        })
    );
    let bad = |extra: &str| {
        Config::parse(&format!("{base}{extra}"), std::path::Path::new("t.toml"))
            .unwrap_err()
            .to_string()
    };
    let e = bad("[rotor.load]\ninertia = 2e-3\nstiffness = 1.0\n");
    assert!(
        e.contains("[rotor.load].inertia") && e.contains("whole axis"),
        "{e}"
    );
    let e = bad("transport_delay = 0.006\n");
    assert!(e.contains("below the period"), "{e}");
    let e = bad("coulomb = 0.02\nstiction = 0.01\n");
    assert!(e.contains("[rotor].stiction"), "{e}");
    let e = bad("current_bandwidth = 0.0\n");
    assert!(e.contains("[rotor].current_bandwidth"), "{e}");
}

/// `[rt].slowdown` = 4 in real time: 24 ms of wall time advance the physics by 6 ms, and a
/// 1 ms transport delay takes 4 ms of wall time.
#[test]
fn a_slowed_down_rotor_runs_its_physics_slower_than_the_clock() {
    let mut s = settings(Timing::RealTime);
    s.slowdown = 4;
    s.real_world.transport_delay = 0.001;
    let mut n = booted(s);
    enable(&mut n, 0, MS(1));
    let p = n.settings().plant;
    let t0 = MS(10);
    n.on_frame(&sync_frame(), t0);
    n.on_frame(&rpdo1(0x0F, 100), t0);
    for (wall_ms, physics_s) in [(4u64, 0.0), (8, 0.001), (28, 0.006)] {
        let out = n.on_frame(&sync_frame(), t0 + MS(wall_ms));
        let (_, c) = tpdo1(&out).unwrap();
        let expect = closed_form(p, 0.34, physics_s);
        assert!(
            (counts_to_rad(c) - expect).abs() <= 1e-5,
            "{wall_ms} ms: {} vs {expect}",
            counts_to_rad(c)
        );
    }
}
