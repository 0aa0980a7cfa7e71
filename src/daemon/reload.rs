//! Live retuning on SIGHUP: decide whether the configuration file now on disk may replace the
//! gains of the running loop.
//!
//! [`review_reload`] re-reads and fully validates the file (syntax, unknown keys, units, ranges,
//! the ρ rule's bounds: all by [`Config::parse`]), refuses every change that the running loop
//! cannot take without a restart, naming the key, and asks a stability check (the gain gate of
//! [`crate::control::gate()`] in the daemon — continuous and sampled loop, M_s — a stand-in in
//! tests) for its verdict on the new gains with the file's `[plant]` and timing. Only gains
//! come out; the caller hands them to the axis, which applies them bumplessly.
//!
//! This module decides; it never touches the axis, and a refusal leaves the running loop as it was.

use std::path::{Path, PathBuf};

use thiserror::Error;

use crate::config::{locate, Config, ConfigError};
use crate::control::Gains;
use crate::plant::Plant;

/// Why a reload was refused; the running gains stay in force.
#[derive(Debug, Error)]
pub enum ReloadRefusal {
    /// The file does not read, parse or validate.
    #[error("configuration refused: {0}")]
    Invalid(#[from] ConfigError),
    /// A setting changed that the running loop cannot take.
    #[error("{}{}: {key} changed from {was} to {now}; it cannot be applied while running (restart the service to use it)", path.display(), line.map(|l| format!(":{l}")).unwrap_or_default())]
    NotLive {
        /// The file.
        path: PathBuf,
        /// Its line, where known.
        line: Option<usize>,
        /// `[section].key`
        key: String,
        /// The running value.
        was: String,
        /// The value in the file.
        now: String,
    },
    /// The stability check (the gain gate) rejected the new gains.
    #[error("new gains refused by the gain gate: {0}")]
    Unstable(String),
}

/// One setting that must not change live: section, key, running value, value on disk.
type Fixed = (&'static str, &'static str, String, String);

/// Every setting of `now` that differs from `was` and cannot be applied live.
fn fixed_settings(was: &Config, now: &Config) -> Vec<Fixed> {
    let (a, b) = (was, now);
    let mut keys: Vec<Fixed> = vec![
        (
            "plant",
            "inertia",
            a.plant.map_or("none".into(), |p| p.inertia.to_string()),
            b.plant.map_or("none".into(), |p| p.inertia.to_string()),
        ),
        (
            "plant",
            "damping",
            a.plant.map_or("none".into(), |p| p.damping.to_string()),
            b.plant.map_or("none".into(), |p| p.damping.to_string()),
        ),
        (
            "controller",
            "law",
            a.controller.gains.law_name().to_string(),
            b.controller.gains.law_name().to_string(),
        ),
        (
            "controller",
            "period",
            a.controller.period.to_string(),
            b.controller.period.to_string(),
        ),
        (
            "controller",
            "memory",
            a.controller.memory.to_string(),
            b.controller.memory.to_string(),
        ),
        (
            "controller",
            "torque_limit",
            format!("{:?}", a.controller.torque_limit),
            format!("{:?}", b.controller.torque_limit),
        ),
        (
            "drive",
            "rated_torque",
            a.drive.rated_torque.to_string(),
            b.drive.rated_torque.to_string(),
        ),
        (
            "drive",
            "counts_per_rev",
            a.drive.counts_per_rev.to_string(),
            b.drive.counts_per_rev.to_string(),
        ),
        (
            "drive",
            "torque_apply",
            format!("{:?}", a.drive.torque_apply),
            format!("{:?}", b.drive.torque_apply),
        ),
        (
            "daemon",
            "socket",
            a.daemon.socket.display().to_string(),
            b.daemon.socket.display().to_string(),
        ),
        (
            "daemon",
            "records",
            a.daemon.records.display().to_string(),
            b.daemon.records.display().to_string(),
        ),
        (
            "daemon",
            "log_level",
            a.daemon.log_level.clone(),
            b.daemon.log_level.clone(),
        ),
    ];
    // The move profile; `distance` and `[sim]` only serve the offline simulation.
    let profile = |c: &Config| c.trajectory.map(|t| (t.accel, t.speed));
    match (profile(a), profile(b)) {
        (Some((aa, sa)), Some((ab, sb))) => {
            keys.push(("trajectory", "accel", aa.to_string(), ab.to_string()));
            keys.push(("trajectory", "speed", sa.to_string(), sb.to_string()));
        }
        (x, y) => keys.push((
            "trajectory",
            "",
            if x.is_some() { "present" } else { "absent" }.into(),
            if y.is_some() { "present" } else { "absent" }.into(),
        )),
    }
    // PI^λD^μ orders: new orders mean new weight tables, built (allocated) outside the loop only.
    if let (Gains::PiLambdaDMu(x), Gains::PiLambdaDMu(y)) = (a.controller.gains, b.controller.gains)
    {
        keys.push((
            "controller",
            "lambda",
            x.lambda.to_string(),
            y.lambda.to_string(),
        ));
        keys.push(("controller", "mu", x.mu.to_string(), y.mu.to_string()));
    }
    // Every other table the loop was started with.
    let sections: [(&'static str, String, String); 3] = [
        ("drive", format!("{:?}", a.drive), format!("{:?}", b.drive)),
        ("rt", format!("{:?}", a.rt), format!("{:?}", b.rt)),
        (
            "safety",
            format!("{:?}", a.safety),
            format!("{:?}", b.safety),
        ),
    ];
    for (section, was, now) in sections {
        keys.push((section, "", was, now));
    }
    keys.retain(|(_, _, was, now)| was != now);
    keys
}

/// The daemon's stability check, at start and on every reload: the gain gate
/// ([`crate::control::gate()`]) on `gains` with `plant`, run with `config`'s period, memory and
/// torque timing, against its `[safety].max_sensitivity`. `Err` names the failing criterion.
pub fn gain_gate(gains: &Gains, plant: &Plant, config: &Config) -> Result<(), String> {
    let timing = crate::control::SampledLoop::timing_of(config);
    match crate::control::gate(gains, plant, timing, config.safety.max_sensitivity) {
        Ok(v) => {
            let s = &v.sampled;
            tracing::info!(
                ms = s.ms,
                spectral_radius = s.spectral_radius,
                phase_margin_deg = s.phase_margin_deg,
                gain_margin_db = s.gain_margin_db,
                delay_margin_periods = s.delay_periods,
                "gain gate passed: continuous and sampled loop stable, M_s {:.3} ≤ {}",
                s.ms,
                config.safety.max_sensitivity
            );
            Ok(())
        }
        Err(e) => Err(e.to_string()),
    }
}

/// Review the file at `path` as a replacement for the running configuration `current`: the new
/// gains if they may be applied live, else why not. `check` is the stability test of the gains
/// with the plant, run as the (unchanged) rest of the file says (`Err` carries its reason).
pub fn review_reload(
    current: &Config,
    axis: &str,
    path: &Path,
    check: impl Fn(&Gains, &Plant, &Config) -> Result<(), String>,
) -> Result<Gains, ReloadRefusal> {
    // As Config::load, keeping the text to point at the offending line.
    let source = std::fs::read_to_string(path).map_err(|e| ConfigError {
        path: path.to_owned(),
        line: None,
        message: format!("cannot read: {e}"),
        key: None,
    })?;
    let axes = crate::config::AxesConfig::parse(&source, path)?;
    let new = match axes.axis(axis) {
        Some(a) => a.config.clone(),
        None => {
            return Err(ReloadRefusal::Invalid(ConfigError {
                path: path.to_owned(),
                line: None,
                message: format!(
                    "axis {axis:?} is no longer in the file (the axes cannot change while running: restart the service)"
                ),
                key: None,
            }))
        }
    };
    let plant = new.plant_for("a reload (the gain gate's check of the new gains)")?;
    if let Some((section, key, was, now)) = fixed_settings(current, &new).into_iter().next() {
        let name = if key.is_empty() {
            format!("[{section}]")
        } else {
            format!("[{section}].{key}")
        };
        return Err(ReloadRefusal::NotLive {
            path: path.to_owned(),
            line: locate(&source, section, if key.is_empty() { section } else { key }),
            key: name,
            was,
            now,
        });
    }
    let gains = new.controller.gains;
    check(&gains, &plant, &new).map_err(ReloadRefusal::Unstable)?;
    Ok(gains)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::control::PidGains;
    use std::cell::RefCell;

    const PID: &str = "[plant]
inertia = 1.04e-3
damping = 1.45e-3

[controller]
law = \"pid\"
period = 0.006
kp = 0.25
ki = 0.005
kd = 0.035

[trajectory]
accel = 500.0
speed = 100.0
distance = 80.0
";

    const PIIDD: &str = "[plant]
inertia = 1.04e-3
damping = 1.45e-3

[controller]
law = \"piidd\"
period = 0.006

[controller.tune]
kp = 0.25
ki = 0.005
kd = 0.035
rho = 4.0
";

    struct Dir(PathBuf);
    impl Drop for Dir {
        fn drop(&mut self) {
            let _ = std::fs::remove_dir_all(&self.0);
        }
    }

    /// The running config from `running`, and the path of a file holding `on_disk`.
    fn setup(name: &str, running: &str, on_disk: &str) -> (Dir, Config, PathBuf) {
        let dir =
            std::env::temp_dir().join(format!("fracaxis-reload-{}-{name}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("axis.toml");
        let current = Config::parse(running, &path).unwrap();
        std::fs::write(&path, on_disk).unwrap();
        (Dir(dir), current, path)
    }

    fn stable(_: &Gains, _: &Plant, _: &Config) -> Result<(), String> {
        Ok(())
    }

    #[test]
    fn new_gains_are_accepted_and_checked_with_the_plant() {
        let (_d, current, path) = setup("ok", PID, &PID.replace("kp = 0.25", "kp = 0.3"));
        let seen = RefCell::new(None);
        let gains = review_reload(&current, "axis", &path, |g, p, _| {
            *seen.borrow_mut() = Some((*g, *p));
            Ok(())
        })
        .unwrap();
        let expected = Gains::Pid(PidGains {
            kp: 0.3,
            ki: 0.005,
            kd: 0.035,
        });
        assert_eq!(gains, expected);
        let (g, p) = seen.into_inner().unwrap();
        assert_eq!(g, expected);
        assert_eq!((p.inertia, p.damping), (1.04e-3, 1.45e-3));
    }

    #[test]
    fn a_file_without_plant_is_refused_naming_it() {
        let start = PID.find("[plant]").unwrap();
        let end = start + PID[start..].find("[controller]").unwrap();
        let text = format!("{}{}", &PID[..start], &PID[end..]);
        let (_d, current, path) = setup("noplant", PID, &text);
        let e = review_reload(&current, "axis", &path, stable).unwrap_err();
        assert!(matches!(e, ReloadRefusal::Invalid(_)), "{e}");
        assert!(e.to_string().contains("needs a [plant] table"), "{e}");
    }

    #[test]
    fn distance_and_horizon_may_change_they_serve_only_the_simulation() {
        let text = PID.replace("distance = 80.0", "distance = 40.0") + "\n[sim]\nhorizon = 3.0\n";
        let (_d, current, path) = setup("sim", PID, &text);
        assert!(review_reload(&current, "axis", &path, stable).is_ok());
    }

    #[test]
    fn broken_file_is_refused_with_its_line() {
        let (_d, current, path) = setup("syntax", PID, &PID.replace("ki = 0.005", "ki = "));
        let e = review_reload(&current, "axis", &path, stable).unwrap_err();
        assert!(
            matches!(&e, ReloadRefusal::Invalid(c) if c.line == Some(9)),
            "{e}"
        );
    }

    #[test]
    fn period_in_the_wrong_unit_is_refused() {
        let (_d, current, path) = setup("unit", PID, &PID.replace("period = 0.006", "period = 6"));
        let e = review_reload(&current, "axis", &path, stable)
            .unwrap_err()
            .to_string();
        assert!(e.contains("period") && e.contains("seconds"), "{e}");
    }

    #[test]
    fn negative_gain_is_refused() {
        let (_d, current, path) = setup("neg", PID, &PID.replace("kd = 0.035", "kd = -0.035"));
        let e = review_reload(&current, "axis", &path, stable)
            .unwrap_err()
            .to_string();
        assert!(e.contains("kd") && e.contains("-0.035"), "{e}");
    }

    #[test]
    fn rho_beyond_its_maximum_is_refused() {
        // The PID's corners are ω_c1,c2 = (kp ∓ √(kp² − 4 ki kd)) / (2 kd): 0.0201 and 7.122 rad/s,
        // so ρ_max = (ω_c2/ω_c1)^½ ≈ 18.8 and ρ = 25 is out of range.
        let (_d, current, path) = setup("rho", PIIDD, &PIIDD.replace("rho = 4.0", "rho = 25.0"));
        let e = review_reload(&current, "axis", &path, stable)
            .unwrap_err()
            .to_string();
        assert!(e.contains("rho = 25") && e.contains("18.8"), "{e}");
        // And a ρ inside the range is taken.
        let (_d, current, path) = setup("rho2", PIIDD, &PIIDD.replace("rho = 4.0", "rho = 3.0"));
        assert!(matches!(
            review_reload(&current, "axis", &path, stable),
            Ok(Gains::Piidd(_))
        ));
    }

    #[test]
    fn changed_period_is_named_as_not_live() {
        let (_d, current, path) = setup(
            "period",
            PID,
            &PID.replace("period = 0.006", "period = 0.004"),
        );
        let e = review_reload(&current, "axis", &path, stable).unwrap_err();
        match &e {
            ReloadRefusal::NotLive {
                key,
                was,
                now,
                line,
                ..
            } => {
                assert_eq!(key, "[controller].period");
                assert_eq!((was.as_str(), now.as_str()), ("0.006", "0.004"));
                assert_eq!(*line, Some(7));
            }
            other => panic!("{other}"),
        }
        assert!(e.to_string().contains("restart"), "{e}");
    }

    #[test]
    fn other_fixed_settings_are_named() {
        for (from, to, key) in [
            ("law = \"pid\"\nperiod = 0.006\nkp = 0.25\nki = 0.005\nkd = 0.035",
             "law = \"piidd\"\nperiod = 0.006\nkp = 0.25\nki = 0.005\nkhi = 0.0\nkd = 0.035\nkhd = 0.0",
             "[controller].law"),
            ("inertia = 1.04e-3", "inertia = 2e-3", "[plant].inertia"),
            ("period = 0.006", "period = 0.006\nmemory = 8", "[controller].memory"),
            ("speed = 100.0", "speed = 50.0", "[trajectory].speed"),
        ] {
            let text = PID.replace(from, to);
            assert_ne!(text, PID);
            let (_d, current, path) = setup("fixed", PID, &text);
            match review_reload(&current, "axis", &path, stable).unwrap_err() {
                ReloadRefusal::NotLive { key: k, .. } => assert_eq!(k, key),
                other => panic!("{key}: {other}"),
            }
        }
        let text = format!("{PID}\n[drive]\ncounts_per_rev = 4096\n");
        let (_d, current, path) = setup("drive", PID, &text);
        let e = review_reload(&current, "axis", &path, stable)
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("[drive].counts_per_rev") && e.contains("4096"),
            "{e}"
        );
    }

    #[test]
    fn unstable_verdict_is_refused_with_its_reason() {
        let (_d, current, path) = setup("unstable", PID, &PID.replace("kp = 0.25", "kp = 90.0"));
        let e = review_reload(&current, "axis", &path, |_, _, _| {
            Err("root at arg 12° < 45°".into())
        })
        .unwrap_err();
        assert!(
            matches!(&e, ReloadRefusal::Unstable(r) if r.contains("12°")),
            "{e}"
        );
        assert!(e.to_string().contains("gain gate"), "{e}");
    }

    /// The daemon's own check: gains stable in the continuous ideal but not as sampled at 6 ms
    /// are refused, naming the spectral radius; the paper's PID passes.
    #[test]
    fn the_gain_gate_refuses_a_sampled_unstable_set() {
        let hot = PID
            .replace("kp = 0.25", "kp = 25.0")
            .replace("ki = 0.005", "ki = 0.5")
            .replace("kd = 0.035", "kd = 3.5");
        let (_d, current, path) = setup("sampled", PID, &hot);
        let e = review_reload(&current, "axis", &path, gain_gate)
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("sampled loop unstable") && e.contains("spectral radius"),
            "{e}"
        );
        let (_d, current, path) = setup("paper", PID, PID);
        assert!(review_reload(&current, "axis", &path, gain_gate).is_ok());
    }

    /// A reloaded file whose `[trajectory]` would exceed `[safety].max_speed` or `max_accel` is
    /// refused as invalid, with the figures (before any live-change rule is looked at).
    #[test]
    fn a_trapezoid_beyond_the_safety_limits_is_refused() {
        for (extra, want) in [
            (
                "\n[safety]\nmax_speed = 80.0\n",
                "[trajectory].speed 100 rad/s exceeds [safety].max_speed 80 rad/s",
            ),
            (
                "\n[safety]\nmax_accel = 400.0\n",
                "[trajectory].accel 500 rad/s² exceeds [safety].max_accel 400 rad/s²",
            ),
        ] {
            let (_d, current, path) = setup("safety", PID, &format!("{PID}{extra}"));
            let e = review_reload(&current, "axis", &path, stable).unwrap_err();
            assert!(matches!(e, ReloadRefusal::Invalid(_)), "{e}");
            assert!(e.to_string().contains(want), "{e}");
        }
    }

    #[test]
    fn missing_file_is_refused() {
        let (_d, current, path) = setup("missing", PID, PID);
        std::fs::remove_file(&path).unwrap();
        let e = review_reload(&current, "axis", &path, stable)
            .unwrap_err()
            .to_string();
        assert!(e.contains("cannot read"), "{e}");
    }
}
