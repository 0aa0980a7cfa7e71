//! `identify --model two-mass --frf` on config/real-world.toml's rotor at a 1 ms period (Nyquist
//! 500 Hz), measured in-process on the rig (the real AxisCycle and drive driver, the virtual
//! rotor with its 150 Hz shaft, 0.5 ms transport delay, 1 kHz first-order current loop,
//! friction, encoder lines and noise, in lockstep): issue 22's "must show".
//!
//! The figures it is held to are the rotor's own, from closed forms, never from the code's
//! output:
//! - the resonance `f_r = √(k (1/J_m + 1/J_l))/2π` of `[rotor.load]` (J_m = J − J_l) within 5 %;
//! - the delay within 20 %: with the drive's current loop modelled (`--current-bandwidth
//!   1000`), the fitted τ against `[rotor].transport_delay` (0.5 ms); without it, against the
//!   effective delay 0.5 ms + 1/(2π·1000 Hz) = 0.659 ms, the current loop's phase-equivalent lag
//!   (atan(f/f_c) ≈ f/f_c below f_c);
//! - a notch designed from the fitted plant ([`propose_notch`], as `design` does) lowers the
//!   measured peak of |S| = |1/(1 + C·P)| over the band against the loop without it, under the
//!   same torque excitation.
//!
//! B is held at `[plant]`'s (the time-domain fit's, `identify --record`): a band above 40 Hz
//! does not determine it (the fit refuses to free it, see the unit tests).

#[path = "support/axis_rig.rs"]
mod rig;

use std::f64::consts::TAU;
use std::path::{Path, PathBuf};
use std::process::Command;

use fracaxis::axis::excitation::{plan_any, Excite, IdentifyLimits, IdentifySpec};
use fracaxis::axis::AxisRequest;
use fracaxis::config::Config;
use fracaxis::control::design::{design_pid, DesignSpec};
use fracaxis::control::filter::FilterSpec;
use fracaxis::control::notch_rule::propose_notch;
use fracaxis::control::{Gains, PidGains};
use fracaxis::daemon::records::CSV_COLUMNS;
use fracaxis::daemon::reload::gain_gate;
use fracaxis::frf::{measure_reading, Excitation, MeasuredBode, Reading, COHERENCE_MIN};
use fracaxis::identify::autotune::{
    confirm, fit_move, fit_plant, plant_band, trial_bands, trial_margins,
};
use fracaxis::identify::frequency::{fit_frf, FrfData, FrfFit, FrfOptions, Model};
use fracaxis::rotor::FaultInjection;
use num_complex::Complex64;

/// The band of the torque excitation, rad/s: 40 … 240 Hz, under the plan's top of half the
/// Nyquist frequency (1571 rad/s at 1 ms), around the shaft's 80.6 Hz anti-resonance and
/// 150 Hz resonance.
const BAND: [f64; 2] = [250.0, 1500.0];
/// The excitation's length, s.
const DURATION: f64 = 6.0;

/// config/real-world.toml at a 1 ms period.
fn real_world_1ms() -> Config {
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("config/real-world.toml");
    let text = std::fs::read_to_string(&path).unwrap();
    let fast = text.replace("period = 0.006 ", "period = 0.001 ");
    assert_ne!(fast, text, "real-world.toml's period line");
    Config::parse(&fast, &path).unwrap()
}

/// The rotor's resonance (Hz) and transport delay (s), from `[rotor]`.
fn rotor_truth(c: &Config) -> (f64, f64, f64) {
    let rw = c.rotor.real_world;
    let l = rw.load.unwrap();
    let j = c.rotor.inertia.unwrap_or(c.plant.unwrap().inertia);
    let jm = j - l.inertia;
    let fr = (l.stiffness * (1.0 / jm + 1.0 / l.inertia)).sqrt() / TAU;
    (fr, rw.transport_delay, rw.current_bandwidth.unwrap())
}

/// `ctl bode --excite torque --band …`'s run on the rig: the record as the daemon writes it.
fn rig_torque_record(c: &Config) -> Excitation {
    excited_record(c, Excite::Torque, Some(BAND), DURATION)
}

const READING: Reading = Reading {
    excite: Excite::Torque,
    band: Some(BAND),
};

fn frf_of(m: &MeasuredBode) -> FrfData {
    let mut d = FrfData::default();
    for p in &m.points {
        d.push(p.w, p.p_db, p.p_deg, p.coherence);
    }
    d
}

fn fit(c: &Config, data: &FrfData, current: Option<f64>) -> FrfFit {
    let mut o = FrfOptions::new(Model::TwoMass, c.controller.period);
    o.damping = Some(c.plant.unwrap().damping);
    o.current_bandwidth = current;
    fit_frf(data, &o).unwrap()
}

/// The peak of |S| = |1/(1 + L)| over the coherent measured points.
fn peak_sensitivity(m: &MeasuredBode) -> f64 {
    m.points
        .iter()
        .filter(|p| p.coherence >= COHERENCE_MIN)
        .map(|p| {
            let l = Complex64::from_polar(10f64.powf(p.l_db / 20.0), p.l_deg.to_radians());
            (1.0 + l).inv().norm()
        })
        .fold(0.0, f64::max)
}

/// Write `rec` as the daemon's move record.
fn write_record(rec: &Excitation, path: &Path) {
    let mut text = CSV_COLUMNS.join(",");
    text.push('\n');
    for k in 0..rec.len() {
        text.push_str(&format!(
            "{},{},{},{},{},0,0,0,,\n",
            rec.t[k],
            rec.reference[k],
            rec.theta[k],
            rec.reference[k] - rec.theta[k],
            rec.torque[k]
        ));
    }
    std::fs::write(path, text).unwrap();
}

#[test]
fn the_real_world_rotors_resonance_delay_and_notch() {
    let c = real_world_1ms();
    let (fr, delay, fc) = rotor_truth(&c);
    eprintln!("rotor: f_r = {fr:.3} Hz, transport delay {delay} s, current loop {fc} Hz");
    assert!((fr - 150.0).abs() < 0.5, "{fr}");
    let rec = rig_torque_record(&c);
    let m = measure_reading(&c, &rec, &READING).unwrap();
    for p in &m.points {
        eprintln!(
            "ω {:8.2}  |P| {:8.3} dB  ∠P {:8.2}°  γ² {:.5}",
            p.w, p.p_db, p.p_deg, p.coherence
        );
    }
    let data = frf_of(&m);

    // With the current loop modelled: the transport delay itself.
    let f = fit(&c, &data, Some(fc));
    let r = f.resonance.unwrap();
    eprintln!(
        "two-mass, current loop {fc} Hz: f_a {:.3} ± {:.3} Hz, f_r {:.3} ± {:.3} Hz, ζ {:.4}, τ {:.4} ± {:.4} ms, J {:.4e}; rms {:.3} dB {:.2}°",
        r.anti_hz,
        f.stderr.anti_hz.unwrap(),
        r.resonance_hz,
        f.stderr.resonance_hz.unwrap(),
        r.zeta,
        1e3 * f.delay,
        1e3 * f.stderr.delay.unwrap(),
        f.plant.inertia,
        f.rms_db,
        f.rms_deg
    );
    assert!(
        (r.resonance_hz / fr - 1.0).abs() < 0.05,
        "{} vs {fr}",
        r.resonance_hz
    );
    assert!(
        (f.delay / delay - 1.0).abs() < 0.2,
        "{} vs {delay}",
        f.delay
    );

    // Without it: the effective delay, transport plus the current loop's lag.
    let g = fit(&c, &data, None);
    let effective = delay + 1.0 / (TAU * fc);
    let rg = g.resonance.unwrap();
    eprintln!(
        "two-mass, no current loop: f_r {:.3} Hz, τ {:.4} ms (effective {:.4} ms); rms {:.3} dB {:.2}°",
        rg.resonance_hz,
        1e3 * g.delay,
        1e3 * effective,
        g.rms_db,
        g.rms_deg
    );
    assert!(
        (rg.resonance_hz / fr - 1.0).abs() < 0.05,
        "{}",
        rg.resonance_hz
    );
    assert!(
        (g.delay / effective - 1.0).abs() < 0.2,
        "{} vs {effective}",
        g.delay
    );
    // …and not the transport delay alone: the current loop's lag is in it.
    assert!(g.delay > 1.1 * delay, "{}", g.delay);

    // The notch the fitted plant gets (`design`'s rule), against the loop without it, under the
    // same excitation: the measured peak of |S| over the band is lower with it.
    let proposal = propose_notch(&f.plant, &f.dynamics(), c.controller.period).unwrap();
    eprintln!("notch: {:?}", proposal.notch);
    let mut notched = c.clone();
    notched.controller.filter = FilterSpec::new(&[proposal.notch], None).unwrap();
    let mn = measure_reading(&notched, &rig_torque_record(&notched), &READING).unwrap();
    let (without, with) = (peak_sensitivity(&m), peak_sensitivity(&mn));
    eprintln!("measured peak |S| over the band: {without:.4} without the notch, {with:.4} with it");
    assert!(with < without, "{with} vs {without}");

    // The command line reads `bode --record --out`'s measured.csv the same way.
    let dir = PathBuf::from(env!("CARGO_TARGET_TMPDIR")).join("identify-frf");
    std::fs::create_dir_all(&dir).unwrap();
    let record = dir.join("record.csv");
    write_record(&rec, &record);
    let config = dir.join("real-world-1ms.toml");
    let text = std::fs::read_to_string(
        Path::new(env!("CARGO_MANIFEST_DIR")).join("config/real-world.toml"),
    )
    .unwrap();
    std::fs::write(&config, text.replace("period = 0.006 ", "period = 0.001 ")).unwrap();
    let run = |args: &[&str]| {
        let o = Command::new(env!("CARGO_BIN_EXE_fracaxis"))
            .args(args)
            .output()
            .unwrap();
        assert!(
            o.status.success(),
            "{args:?}: {}",
            String::from_utf8_lossy(&o.stderr)
        );
        String::from_utf8(o.stdout).unwrap()
    };
    let (rs, cs, ds) = (
        record.to_str().unwrap(),
        config.to_str().unwrap(),
        dir.to_str().unwrap(),
    );
    let band = format!("{}:{}", BAND[0], BAND[1]);
    let b = c.plant.unwrap().damping.to_string();
    run(&[
        "bode", "--record", rs, "--config", cs, "--excite", "torque", "--band", &band, "--out", ds,
    ]);
    let csv = dir.join("measured.csv");
    let out = run(&[
        "identify",
        "--model",
        "two-mass",
        "--frf",
        csv.to_str().unwrap(),
        "--config",
        cs,
        "--damping",
        &b,
        "--current-bandwidth",
        "1000",
        "--json",
    ]);
    let v: serde_json::Value = serde_json::from_str(&out).unwrap();
    let got = v["resonance_hz"].as_f64().unwrap();
    assert!(
        (got / r.resonance_hz - 1.0).abs() < 1e-6,
        "{got} vs {}",
        r.resonance_hz
    );
    let got = v["transport_delay"].as_f64().unwrap();
    assert!((got / f.delay - 1.0).abs() < 1e-6, "{got} vs {}", f.delay);
    let text = run(&[
        "identify",
        "--model",
        "two-mass",
        "--frf",
        csv.to_str().unwrap(),
        "--config",
        cs,
        "--damping",
        &b,
    ]);
    eprintln!("{text}");
    assert!(
        text.contains("[plant.load]") && text.contains("transport_delay ="),
        "{text}"
    );
    // Without B held, nor a record to take it from, the band does not determine B: refused.
    let refused = |args: &[&str], want: &[&str]| {
        let o = Command::new(env!("CARGO_BIN_EXE_fracaxis"))
            .args(args)
            .output()
            .unwrap();
        let err = String::from_utf8_lossy(&o.stderr);
        assert_eq!(o.status.code(), Some(1), "{args:?}: {err}");
        for w in want {
            assert!(err.contains(w), "{args:?}: {err}");
        }
    };
    let frf = csv.to_str().unwrap();
    refused(
        &[
            "identify", "--model", "two-mass", "--frf", frf, "--config", cs,
        ],
        &["does not determine the damping", "--damping"],
    );
    // A move record alone does not determine a delay or a resonance: refused, with the
    // measurement to make.
    refused(
        &["identify", "--model", "two-mass", "--record", rs],
        &["needs a measured response", "ctl bode --excite torque"],
    );
}

/// The length of each of autotune's excitations in the run below, s (as sim/tests/can_autotune.rs
/// passes `--duration`).
const AUTOTUNE_DURATION: f64 = 4.0;

/// One excitation of `excite` over `band` for `duration` s, planned for `c`'s gains (within its
/// limits, as the daemon plans it) on a rig of `c`, recorded as the daemon records it.
fn excited_record(c: &Config, excite: Excite, band: Option<[f64; 2]>, duration: f64) -> Excitation {
    let mut r = rig::rig(c, FaultInjection::default(), f64::INFINITY);
    assert!(r.run_until(200, rig::is_enabled).0);
    for _ in 0..20 {
        r.step();
    }
    let limits = IdentifyLimits::of_config(c, c.plant.unwrap());
    let spec = IdentifySpec {
        excite: Some(excite),
        band,
        duration: Some(duration),
        ..Default::default()
    };
    let (multisine, plan) = plan_any(&c.controller.gains, &limits, &spec).unwrap();
    eprintln!(
        "{excite:?}: {:.4} peak over {:.2} … {:.2} rad/s, {} s",
        plan.amplitude, plan.band[0], plan.band[1], plan.duration
    );
    let request = match excite {
        Excite::Reference => AxisRequest::Identify {
            reference: multisine,
            id: 21,
            record_samples: 0,
        },
        Excite::Torque => AxisRequest::ExciteTorque {
            torque: multisine,
            id: 21,
            record_samples: 0,
        },
    };
    assert!(r.requests.push(request));
    r.excitation_of_move(21, multisine.duration())
}

/// `ctl autotune --model two-mass`'s computational steps on config/real-world.toml's rotor at
/// 1 ms under the paper's PID, in process on simulated time (deterministic), each excitation on
/// the rig as the daemon runs it: the identification move under the running gains → J, B; the
/// torque excitation over [`plant_band`] → the response → the two-mass fit (B held at the
/// move's) → `design`'s notch for the fitted resonance → the design on the fitted plant with it
/// (`design`'s PID with 50° of phase margin) → the gate on the fitted plant: the prediction → the
/// proposed gains and filter run on the rig under a torque excitation over each of
/// [`trial_bands`] → the measured PM and M_s within 10 % of the prediction.
///
/// Off-model: the rotor is not the fitted model (friction, stiction, encoder lines and noise,
/// a first-order current loop the model carries only as extra delay), so the 10 % is a real
/// check of the fit and the gate, not an identity. The fit is also held to the rotor's own
/// figures: f_r within 5 % of √(k(1/J_m + 1/J_l))/2π, the effective delay (transport plus the
/// current loop's lag) within 20 %, J within 5 % of `[plant]`'s.
#[test]
fn autotunes_steps_on_the_real_world_rotor_confirm_the_prediction_of_the_fitted_plant() {
    let mut c = real_world_1ms();
    c.controller.gains = Gains::Pid(PidGains {
        kp: 0.25,
        ki: 0.005,
        kd: 0.035,
    });
    c.controller.tune = None;
    let (fr, delay, fc) = rotor_truth(&c);
    let ts = c.controller.period;

    // 1. Identification move under the running gains; J, B.
    let mv = excited_record(&c, Excite::Reference, None, AUTOTUNE_DURATION);
    let record = fracaxis::identify::Record {
        t: mv.t.clone(),
        theta: mv.theta.clone(),
        torque: mv.torque.clone(),
    };
    let move_fit = fit_move(&record, &c).unwrap();
    eprintln!("move fit: {:?}", move_fit);

    // 1b. The response under a torque excitation over the plant band.
    let band = plant_band(ts);
    let tq = excited_record(&c, Excite::Torque, Some(band), AUTOTUNE_DURATION);
    let reading = Reading {
        excite: Excite::Torque,
        band: Some(band),
    };
    let response = frf_of(&measure_reading(&c, &tq, &reading).unwrap());

    // 2. The fit.
    let fitted = fit_plant(Model::TwoMass, move_fit, Some(&response), &c).unwrap();
    assert_eq!(fitted.model, Model::TwoMass, "{:?}", fitted.fallback);
    let r = fitted.response.as_ref().unwrap().resonance.unwrap();
    let effective = delay + 1.0 / (TAU * fc);
    eprintln!(
        "fit: J {:.5e}, B {:.5e}, f_r {:.3} Hz (rotor {fr:.3}), τ {:.4} ms (effective {:.4} ms)",
        fitted.plant.inertia,
        fitted.plant.damping,
        r.resonance_hz,
        1e3 * fitted.dynamics.transport_delay,
        1e3 * effective
    );
    assert!(
        (r.resonance_hz / fr - 1.0).abs() < 0.05,
        "{}",
        r.resonance_hz
    );
    let tau = fitted.dynamics.transport_delay;
    assert!((tau / effective - 1.0).abs() < 0.2, "{tau} vs {effective}");
    let j = c.plant.unwrap().inertia;
    assert!(
        (fitted.plant.inertia / j - 1.0).abs() < 0.05,
        "{}",
        fitted.plant.inertia
    );
    let mut model_config = fitted.into_config(&c);

    // 2b. The notch `design`'s rule gives for the fitted resonance, in the loop from here on (as
    // autotune adds it to the running filter, which is none here).
    let notch = propose_notch(&fitted.plant, &model_config.plant_dynamics, ts)
        .unwrap()
        .notch;
    eprintln!("notch: {notch:?}");
    assert!((notch.frequency / fr - 1.0).abs() < 0.05, "{notch:?}");
    let filter = FilterSpec::new(&[notch], c.controller.filter.lowpass()).unwrap();
    model_config.controller.filter = filter;

    // 3. Design on the fitted plant, with the notch.
    let spec = DesignSpec {
        max_sensitivity: c.safety.max_sensitivity,
        memory: c.controller.memory,
        dynamics: model_config.plant_dynamics,
        filter,
        ..DesignSpec::default()
    };
    let d = design_pid(&fitted.plant, ts, 0, &spec).unwrap();
    let gains = Gains::Pid(d.gains);
    eprintln!("design: {:?} → {gains:?}", d.gains);

    // 4. The gate on the fitted plant: the prediction.
    let predicted = gain_gate(&gains, &fitted.plant, &model_config).unwrap();
    eprintln!("predicted: {predicted:?}");

    // 5. The proposed gains on the rotor (its own [plant] for the plan, as the daemon's), under
    // a torque excitation over each trial band; measured with the fitted plant's loop.
    let mut trial = c.clone();
    trial.controller.gains = gains;
    trial.controller.filter = filter;
    let mut proposed = model_config.clone();
    proposed.controller.gains = gains;
    let bands = trial_bands(&proposed, predicted.crossover.unwrap(), AUTOTUNE_DURATION).unwrap();
    eprintln!("trial bands {bands:?}");
    let parts: Vec<_> = bands
        .iter()
        .map(|&b| {
            let rec = excited_record(&trial, Excite::Torque, Some(b), AUTOTUNE_DURATION);
            let m = measure_reading(
                &proposed,
                &rec,
                &Reading {
                    excite: Excite::Torque,
                    band: Some(b),
                },
            )
            .unwrap();
            for p in &m.points {
                eprintln!(
                    "  ω {:8.2} |L| {:7.3} dB ∠L {:8.2}° |S| {:6.3} dB γ² {:.4}",
                    p.w, p.l_db, p.l_deg, p.s_db, p.coherence
                );
            }
            m.measured
        })
        .collect();
    let m = trial_margins(&parts);
    eprintln!("measured: {m:?}");
    confirm(&predicted, &m).unwrap();
}
