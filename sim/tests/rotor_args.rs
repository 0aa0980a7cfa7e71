//! The `virtual-rotor` command line refuses what cannot work before it touches a bus: wrong
//! --config counts, duplicate node IDs, --fault-node outside --node-id, configurations of
//! different periods for nodes that answer one SYNC, and fault triggers that are neither seconds
//! nor a SYNC count (exit status 2, the reason on stderr). No CAN interface is needed.

use std::path::PathBuf;
use std::process::{Command, Output};

fn pid_toml() -> String {
    concat!(env!("CARGO_MANIFEST_DIR"), "/../config/pid.toml").to_string()
}

fn rotor(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_virtual-rotor"))
        // An interface that does not exist: arguments that pass get as far as opening it.
        .args(["--interface", "fxnone0"])
        .args(args)
        .output()
        .expect("run virtual-rotor")
}

fn refused(args: &[&str], says: &[&str]) {
    let out = rotor(args);
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(2), "{args:?}: {err}");
    for s in says {
        assert!(err.contains(s), "{args:?}: stderr lacks {s:?}: {err}");
    }
}

/// A copy of config/pid.toml with another [controller].period, in the temporary directory.
fn with_period(period: &str) -> PathBuf {
    let text = std::fs::read_to_string(pid_toml()).unwrap();
    assert!(text.contains("period = 0.006"));
    let p = std::env::temp_dir().join(format!(
        "fracaxis-rotor-args-{}-{period}.toml",
        std::process::id()
    ));
    std::fs::write(
        &p,
        text.replace("period = 0.006", &format!("period = {period}")),
    )
    .unwrap();
    p
}

#[test]
fn a_config_count_other_than_one_or_one_per_node_is_refused() {
    let c = pid_toml();
    refused(
        &["--node-id", "1,2,3", "--config", &c, "--config", &c],
        &["--config is given 2 times for 3 node IDs", "once per node"],
    );
    refused(
        &["--node-id", "1", "--config", &c, "--config", &c],
        &["--config is given 2 times for 1 node IDs"],
    );
}

#[test]
fn duplicate_node_ids_and_foreign_fault_nodes_are_refused() {
    let c = pid_toml();
    refused(
        &["--node-id", "4,5,4", "--config", &c],
        &["node ID 4 is given twice"],
    );
    refused(
        &["--node-id", "4", "--node-id", "4", "--config", &c],
        &["node ID 4 is given twice"],
    );
    refused(
        &[
            "--node-id",
            "4,5",
            "--config",
            &c,
            "--fault-node",
            "6",
            "--fault-at",
            "1",
        ],
        &["--fault-node 6 is not one of the --node-id nodes (4,5)"],
    );
    refused(&["--node-id", "4,0", "--config", &c], &["outside 1..=127"]);
}

#[test]
fn different_periods_are_refused_with_the_figures() {
    let fast = with_period("0.004");
    let fast_s = fast.to_str().unwrap();
    let c = pid_toml();
    refused(
        &["--node-id", "1,2", "--config", &c, "--config", fast_s],
        &[
            "[controller].period",
            "gives 0.006 s (node 1)",
            "gives 0.004 s (node 2)",
        ],
    );
    // --period sets one period for all: accepted, it gets as far as the bus.
    let out = rotor(&["-n", "1,2", "-c", &c, "-c", fast_s, "--period", "0.005"]);
    std::fs::remove_file(&fast).unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(1), "{err}");
}

#[test]
fn good_multi_node_arguments_get_as_far_as_the_bus() {
    let c = pid_toml();
    for args in [
        &["--node-id", "1,2,3", "--config", &c][..],
        &[
            "--node-id",
            "1,2",
            "--config",
            &c,
            "--config",
            &c,
            "--fault-node",
            "2",
            "--fault-at",
            "1",
        ],
        &["--node-id", "9", "--config", &c],
    ] {
        let out = rotor(args);
        let err = String::from_utf8_lossy(&out.stderr);
        // 1: the interface could not be opened (2 would be an argument error).
        assert_eq!(out.status.code(), Some(1), "{args:?}: {err}");
    }
}

/// `--fault-at`, `--stop-heartbeat-at`, `--ignore-target-at` take seconds (`40`, `40s`) or a
/// SYNC count (`300sync`); SYNC 0, a fraction of a SYNC and words are refused naming the forms.
#[test]
fn fault_triggers_are_seconds_or_a_sync_count() {
    let c = pid_toml();
    for flag in ["--fault-at", "--stop-heartbeat-at", "--ignore-target-at"] {
        for good in ["40", "2.5s", "300sync"] {
            let out = rotor(&["--node-id", "1", "--config", &c, flag, good]);
            let err = String::from_utf8_lossy(&out.stderr);
            assert_eq!(out.status.code(), Some(1), "{flag} {good}: {err}");
        }
        refused(&["-n", "1", "-c", &c, flag, "0sync"], &["start at 1"]);
        refused(&["-n", "1", "-c", &c, flag, "1.5sync"], &["whole number"]);
        refused(&["-n", "1", "-c", &c, flag, "soon"], &["300sync", "40s"]);
    }
}

#[test]
fn help_explains_the_multi_node_mode() {
    let out = Command::new(env!("CARGO_BIN_EXE_virtual-rotor"))
        .arg("--help")
        .output()
        .unwrap();
    assert!(out.status.success());
    let text = String::from_utf8_lossy(&out.stdout);
    for s in [
        "--fault-node",
        "300sync",
        "Several nodes",
        "once per node",
        "[controller].period",
    ] {
        assert!(text.contains(s), "--help lacks {s:?}");
    }
}
