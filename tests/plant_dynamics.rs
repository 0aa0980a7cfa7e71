//! `[plant]`'s transport delay and compliant load in the sampled loop: the exact ZOH transfer
//! function the analysis uses (`SampledLoop::with_dynamics`, `plant::dynamics::DiscretePlant`)
//! checked against numbers computed here another way — the modified z-transform of the delayed
//! rigid plant (closed form) and, for the two-mass plant, the response of the rotor's Runge–Kutta
//! model (`plant::real_world::AxisModel`, the virtual rotor's physics) to a held torque — and the
//! configuration's keys read, refused by name out of range, and used by `stability`.

use std::f64::consts::PI;
use std::path::PathBuf;
use std::process::Command;

use fracaxis::control::{Gains, PidGains, SampledLoop};
use fracaxis::plant::dynamics::PlantDynamics;
use fracaxis::plant::real_world::{AxisModel, AxisState, CompliantLoad, RealWorld};
use fracaxis::Plant;
use num_complex::Complex64;

const PAPER: Plant = Plant {
    inertia: 1.04e-3,
    damping: 1.45e-3,
};

/// config/real-world.toml's shaft (150 Hz).
const SHAFT: CompliantLoad = CompliantLoad {
    inertia: 0.74e-3,
    stiffness: 190.0,
    damping: 0.02,
};

/// The plant alone, `G(e^{jωT_s})`: the loop of a unit proportional gain on it.
fn plant_response(dynamics: &PlantDynamics, ts: f64, w: f64) -> Complex64 {
    let unit = Gains::Pid(PidGains {
        kp: 1.0,
        ki: 0.0,
        kd: 0.0,
    });
    SampledLoop::new(&unit, &PAPER, ts, 1, 0)
        .unwrap()
        .with_dynamics(dynamics)
        .unwrap()
        .open_loop(w)
}

/// The modified z-transform of the ZOH of `1/(s(Js + B))` delayed by δ = (1 − m)T:
/// `G(z) = (1 − z⁻¹)·F(z, m)`, `F` of `P(s)/s = (1/J)[1/(a s²) − 1/(a² s) + 1/(a²(s + a))]`,
/// with `F{1/s} = 1/(z − 1)`, `F{1/s²} = T/(z − 1)² + mT/(z − 1)`,
/// `F{1/(s + a)} = e^{−amT}/(z − e^{−aT})`.
fn delayed_rigid_closed_form(ts: f64, delay: f64, w: f64) -> Complex64 {
    let (j, a) = (PAPER.inertia, PAPER.damping / PAPER.inertia);
    let m = 1.0 - delay / ts;
    let z = Complex64::from_polar(1.0, w * ts);
    let f = (ts / ((z - 1.0) * (z - 1.0)) + m * ts / (z - 1.0)) / a - 1.0 / (a * a * (z - 1.0))
        + (-a * m * ts).exp() / (a * a * (z - (-a * ts).exp()));
    (1.0 - 1.0 / z) * f / j
}

#[test]
fn the_delayed_rigid_plant_is_its_modified_z_transform() {
    for ts in [0.006, 0.001] {
        for frac in [0.0, 0.1, 0.5, 0.83] {
            let d = PlantDynamics {
                transport_delay: frac * ts,
                load: None,
            };
            for i in 1..=40 {
                let w = PI / ts * 1e-3f64.powf(1.0 - i as f64 / 40.0);
                let got = plant_response(&d, ts, w);
                let want = delayed_rigid_closed_form(ts, frac * ts, w);
                // The closed form cancels terms of 1/(a²J) to give G: its rounding, not the
                // analysis's, sets the tolerance.
                let scale = PAPER.inertia / (PAPER.damping * PAPER.damping);
                assert!(
                    (got - want).norm() <= 1e-9 * want.norm() + 1e-14 * scale,
                    "T_s {ts} δ/T_s {frac} ω {w}: {got} vs {want}"
                );
            }
        }
    }
}

/// The motor's angle at the instants kT after a torque `u_k` held over [kT, (k+1)T) and reaching
/// the motor δ later, integrated by the rotor's Runge–Kutta model.
fn rotor_response(load: CompliantLoad, ts: f64, delay: f64, torque: &[f64]) -> Vec<f64> {
    let rw = RealWorld {
        load: Some(load),
        ..RealWorld::default()
    };
    let model = AxisModel::new(PAPER, rw, ts);
    let mut s = AxisState::default();
    let mut out = vec![s.motor.position];
    let mut previous = 0.0;
    for &u in torque {
        if delay > 0.0 {
            s = model.advance(s, previous, delay);
        }
        s = model.advance(s, u, ts - delay);
        previous = u;
        out.push(s.motor.position);
    }
    out
}

#[test]
fn the_two_mass_plant_is_the_rotor_models_response_to_a_pulse() {
    // G(x) = Σ θ_k x^k, θ_k the motor's response to a one-period pulse of unit torque; it
    // settles to a constant (the rigid mode's integrator), so (1 − x)·G(x) is compared: the
    // differenced response decays (B > 0) and its sum over a long record converges.
    let ts = 0.001;
    for delay in [0.0, 0.0005] {
        let d = PlantDynamics {
            transport_delay: delay,
            load: Some(SHAFT),
        };
        let n = 20_000; // 20 s: the rigid mode's J/B = 0.72 s decays 28 times
        let mut pulse = vec![0.0; n];
        pulse[0] = 1.0;
        let theta = rotor_response(SHAFT, ts, delay, &pulse);
        for w in [3.0, 30.0, 300.0, 800.0, 940.0, 1000.0, 1500.0, 3000.0] {
            let x = Complex64::from_polar(1.0, -w * ts);
            // Σ (θ_k − θ_{k−1}) x^k: the pulse's response differenced, which decays.
            let diff: Vec<f64> = std::iter::once(theta[0])
                .chain(theta.windows(2).map(|p| p[1] - p[0]))
                .collect();
            let sum = diff
                .iter()
                .rev()
                .fold(Complex64::new(0.0, 0.0), |acc, &t| acc * x + t);
            let got = plant_response(&d, ts, w) * (1.0 - x);
            assert!(
                (got - sum).norm() <= 1e-6 * sum.norm(),
                "δ {delay} ω {w}: analysis {got} vs rotor model {sum}"
            );
        }
    }
}

#[test]
fn the_resonance_shows_where_the_shaft_puts_it() {
    // The anti-resonance √(k/J_l) and resonance √(k J/(J_m J_l)) of the file's shaft: the
    // plant's gain dips at the first and peaks at the second (the rigid plant's does neither).
    let d = PlantDynamics {
        transport_delay: 0.0,
        load: Some(SHAFT),
    };
    let (wz, wp) = d.resonances(PAPER.inertia).unwrap();
    let jm = PAPER.inertia - SHAFT.inertia;
    assert!(
        (wp / (2.0 * PI)
            - (SHAFT.stiffness * (1.0 / jm + 1.0 / SHAFT.inertia)).sqrt() / (2.0 * PI))
            .abs()
            < 1e-9
    );
    assert!((wp / (2.0 * PI) - 150.0).abs() < 1.0, "{}", wp / (2.0 * PI));
    let ts = 0.0002; // Nyquist 2.5 kHz, far above the resonance
    let ratio = |w: f64| {
        plant_response(&d, ts, w).norm() / plant_response(&PlantDynamics::RIGID, ts, w).norm()
    };
    assert!(ratio(wz) < 0.2, "at the anti-resonance {}", ratio(wz));
    assert!(ratio(wp) > 5.0, "at the resonance {}", ratio(wp));
    assert!((ratio(wz / 30.0) - 1.0).abs() < 0.01);
}

fn fracaxis(args: &[&str]) -> std::process::Output {
    Command::new(env!("CARGO_BIN_EXE_fracaxis"))
        .args(args)
        .output()
        .unwrap()
}

/// config/pid.toml with `plant_keys` added to `[plant]` and `tables` before `[controller]`.
fn config_with(plant_keys: &str, tables: &str, name: &str) -> PathBuf {
    let root = PathBuf::from(env!("CARGO_MANIFEST_DIR"));
    let text = std::fs::read_to_string(root.join("config/pid.toml")).unwrap();
    let text = text
        .replacen("[plant]\n", &format!("[plant]\n{plant_keys}\n"), 1)
        .replacen("[controller]\n", &format!("{tables}\n[controller]\n"), 1);
    let dir = root.join("target/tmp-plant-dynamics");
    std::fs::create_dir_all(&dir).unwrap();
    let path = dir.join(name);
    std::fs::write(&path, text).unwrap();
    path
}

#[test]
fn the_keys_are_read_refused_by_name_and_used_by_stability() {
    let rigid = config_with("", "", "rigid.toml");
    let delayed = config_with("transport_delay = 0.003", "", "delayed.toml");
    let ms = |p: &PathBuf| -> f64 {
        let out = fracaxis(&["stability", "--config", p.to_str().unwrap(), "--json"]);
        assert!(
            out.status.success(),
            "{}",
            String::from_utf8_lossy(&out.stderr)
        );
        let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
        v["sampled"]["ms"].as_f64().unwrap()
    };
    // Half a period more delay at the paper's 34.9 rad/s crossover: 6° less phase, M_s up.
    assert!(
        ms(&delayed) > ms(&rigid) + 0.01,
        "{} vs {}",
        ms(&delayed),
        ms(&rigid)
    );
    let too_long = config_with("transport_delay = 0.006", "", "too-long.toml");
    let out = fracaxis(&["stability", "--config", too_long.to_str().unwrap()]);
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("[plant].transport_delay must be below"),
        "{err}"
    );
    let heavy = config_with(
        "",
        "[plant.load]\ninertia = 2e-3\nstiffness = 190.0\n",
        "heavy.toml",
    );
    let out = fracaxis(&["stability", "--config", heavy.to_str().unwrap()]);
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("[plant.load].inertia"), "{err}");
}
