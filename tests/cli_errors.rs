//! What `fracaxis` says about wrong input: each error names the file, the line, the key (or the
//! option) that is wrong, and negative numbers parse as values wherever a number is expected.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

fn repo(p: &str) -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join(p)
}

fn fracaxis(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_fracaxis"))
        .args(args)
        .output()
        .unwrap()
}

/// The paper's PID file with `edit` applied, written under a name of its own.
fn variant(name: &str, edit: impl Fn(&str) -> String) -> PathBuf {
    let dir = PathBuf::from(env!("CARGO_TARGET_TMPDIR")).join("cli-errors");
    std::fs::create_dir_all(&dir).unwrap();
    let text = std::fs::read_to_string(repo("config/pid.toml")).unwrap();
    let path = dir.join(name);
    std::fs::write(&path, edit(&text)).unwrap();
    path
}

/// The error line of a failed run (exit 1, no panic).
fn error(out: &Output) -> String {
    let err = String::from_utf8_lossy(&out.stderr).into_owned();
    assert_eq!(out.status.code(), Some(1), "{err}");
    assert!(!err.contains("panicked"), "{err}");
    err
}

fn line_of(path: &Path, needle: &str) -> usize {
    std::fs::read_to_string(path)
        .unwrap()
        .lines()
        .position(|l| l.contains(needle))
        .unwrap()
        + 1
}

#[test]
fn a_period_too_short_is_blamed_on_the_period() {
    let p = variant("period.toml", |t| {
        t.replace("period = 0.006", "period = 1e-9")
    });
    let err = error(&fracaxis(&["sim", "--config", p.to_str().unwrap()]));
    let at = format!("period.toml:{}:", line_of(&p, "period = 1e-9"));
    assert!(
        err.contains(&at) && err.contains("[controller].period"),
        "{err}"
    );
    assert!(!err.contains("horizon"), "{err}");
}

#[test]
fn a_value_of_the_wrong_type_names_its_key() {
    let p = variant("memory.toml", |t| {
        t.replace("law = \"pid\"", "law = \"pid\"\nmemory = 2.5")
    });
    let err = error(&fracaxis(&["sim", "--config", p.to_str().unwrap()]));
    let at = format!("memory.toml:{}:", line_of(&p, "memory = 2.5"));
    assert!(
        err.contains(&at) && err.contains("[controller].memory"),
        "{err}"
    );
    let p = variant("kp.toml", |t| t.replace("kp = 0.25", "kp = \"x\""));
    let err = error(&fracaxis(&["sim", "--config", p.to_str().unwrap()]));
    assert!(err.contains("[controller].kp"), "{err}");
    let p = variant("accel.toml", |t| t.replace("accel = 500.0", "accel = true"));
    let err = error(&fracaxis(&["bode", "--config", p.to_str().unwrap()]));
    assert!(err.contains("[trajectory].accel"), "{err}");
}

#[test]
fn a_duplicate_key_is_named() {
    let p = variant("dup.toml", |t| {
        t.replace("kd = 0.035", "kd = 0.035\nkd = 0.1")
    });
    let err = error(&fracaxis(&["stability", "--config", p.to_str().unwrap()]));
    let at = format!("dup.toml:{}:", line_of(&p, "kd = 0.1"));
    assert!(
        err.contains(&at) && err.contains("[controller].kd"),
        "{err}"
    );
}

#[test]
fn a_file_without_plant_is_named() {
    let p = variant("noplant.toml", |t| {
        t.lines()
            .filter(|l| {
                !(l.starts_with("[plant]") || l.starts_with("inertia") || l.starts_with("damping"))
            })
            .map(|l| format!("{l}\n"))
            .collect()
    });
    // (bode draws the controller alone without [plant]: not an error.)
    for cmd in ["sim", "design", "step", "stability"] {
        let err = error(&fracaxis(&[cmd, "--config", p.to_str().unwrap()]));
        assert!(err.contains("noplant.toml"), "{cmd}: {err}");
    }
}

#[test]
fn negative_numbers_are_values_not_flags() {
    let pid = repo("config/pid.toml");
    let pid = pid.to_str().unwrap();
    // Each is refused for its value (exit 1, the command's own message), never by the parser as
    // an unknown flag (exit 2).
    for args in [
        &["bode", "--config", pid, "--w-min", "-1"][..],
        &[
            "tune", "--kp", "-0.25", "--ki", "0.005", "--kd", "0.035", "--rho", "4",
        ],
        &[
            "tune", "--kp", "0.25", "--ki", "0.005", "--kd", "0.035", "--rho", "-4",
        ],
        &["design", "--config", pid, "--crossover", "-35"],
        &["design", "--config", pid, "--phase-margin", "-60"],
        &[
            "design",
            "--config",
            pid,
            "--rho",
            "-4",
            "--crossover",
            "35",
            "--phase-margin",
            "60",
            "--out",
            env!("CARGO_TARGET_TMPDIR"),
        ],
    ] {
        let out = fracaxis(args);
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(!err.contains("unexpected argument"), "{args:?}: {err}");
        assert_eq!(out.status.code(), Some(1), "{args:?}: {err}");
    }
}

#[test]
fn a_gap_in_a_record_is_reported_where_it_is() {
    let dir = PathBuf::from(env!("CARGO_TARGET_TMPDIR")).join("cli-errors-gap");
    let _ = std::fs::remove_dir_all(&dir);
    let out = fracaxis(&[
        "sim",
        "--config",
        repo("config/pid.toml").to_str().unwrap(),
        "--out",
        dir.to_str().unwrap(),
    ]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let text = std::fs::read_to_string(dir.join("pid.csv")).unwrap();
    // Drop data row 100 (t = 99·6 ms): the gap lies between data rows 99 and 100 of what is left.
    let gap: String = text
        .lines()
        .enumerate()
        .filter(|(i, _)| *i != 100)
        .map(|(_, l)| format!("{l}\n"))
        .collect();
    let path = dir.join("gap.csv");
    std::fs::write(&path, gap).unwrap();
    let err = error(&fracaxis(&["identify", "--record", path.to_str().unwrap()]));
    assert!(err.contains("data rows 99 and 100"), "{err}");
    assert!(err.contains("t = 0.588 and 0.6 s"), "{err}");
}

#[test]
fn design_refuses_a_request_by_what_is_wrong_with_it() {
    let pid = repo("config/pid.toml");
    let pid = pid.to_str().unwrap();
    for (args, says) in [
        (&["--corner-ratio", "0.5"][..], "corner ratio must be > 1"),
        (
            &["--phase-margin", "-60"],
            "phase margin must lie in (0°, 90°)",
        ),
        (
            &["--phase-margin", "95", "--crossover", "35"],
            "phase margin must lie in (0°, 90°)",
        ),
        (&["--rho", "0.5"], "ρ must lie in (1, ρ_max)"),
        (
            &["--crossover", "1e6"],
            "the crossover must lie in (0, π/T_s = 523.5988) rad/s",
        ),
    ] {
        let err = error(&fracaxis(
            &[&["design", "--config", pid][..], args].concat(),
        ));
        assert!(err.contains(says), "{args:?}: {err}");
    }
}
