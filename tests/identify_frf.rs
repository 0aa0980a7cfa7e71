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

use fracaxis::axis::excitation::{plan_torque, Excite, IdentifyLimits, IdentifySpec};
use fracaxis::axis::AxisRequest;
use fracaxis::config::Config;
use fracaxis::control::filter::FilterSpec;
use fracaxis::control::notch_rule::propose_notch;
use fracaxis::daemon::records::CSV_COLUMNS;
use fracaxis::frf::{measure_reading, Excitation, MeasuredBode, Reading, COHERENCE_MIN};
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
    let mut r = rig::rig(c, FaultInjection::default(), f64::INFINITY);
    assert!(r.run_until(200, rig::is_enabled).0);
    for _ in 0..20 {
        r.step();
    }
    let limits = IdentifyLimits {
        plant: c.plant.unwrap(),
        period: c.controller.period,
        torque_limit: c.drive.rated_torque,
        max_speed: c.safety.max_speed,
    };
    let spec = IdentifySpec {
        excite: Some(Excite::Torque),
        band: Some(BAND),
        duration: Some(DURATION),
        ..Default::default()
    };
    let (torque, _) = plan_torque(&c.controller.gains, &limits, &spec).unwrap();
    assert!(r.requests.push(AxisRequest::ExciteTorque {
        torque,
        id: 11,
        record_samples: 0,
    }));
    let mut rec = Excitation::default();
    let limit = (torque.duration() / c.controller.period) as usize + 100;
    for s in r.samples_of_move(11, limit) {
        rec.t.push(s.t);
        rec.reference.push(s.reference);
        rec.theta.push(s.position);
        rec.torque.push(s.torque);
    }
    rec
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
