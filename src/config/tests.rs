//! The configuration's parsing and validation, from TOML text.

use super::*;

const PID: &str = r#"
[plant]
inertia = 1.04e-3
damping = 1.45e-3

[controller]
law = "pid"
period = 0.006
kp = 0.25
ki = 0.005
kd = 0.035

[trajectory]
accel = 500.0
speed = 100.0
distance = 80.0
"#;

fn parse(s: &str) -> Result<Config, ConfigError> {
    Config::parse(s, Path::new("test.toml"))
}

#[test]
fn rt_and_safety_defaults_and_ranges() {
    let c = parse(PID).unwrap();
    assert_eq!(
        c.rt,
        RtSection {
            priority: 80,
            cpu: None,
            require_realtime: false,
            slowdown: 1,
            cpu_dma_latency_us: None,
        }
    );
    let c = parse(&format!("{PID}\n[rt]\ncpu_dma_latency_us = 0\n")).unwrap();
    assert_eq!(c.rt.cpu_dma_latency_us, Some(0));
    let e = parse(&format!("{PID}\n[rt]\ncpu_dma_latency_us = 1000001\n")).unwrap_err();
    assert!(
        e.message
            .contains("[rt].cpu_dma_latency_us must be 0 … 1000000 µs"),
        "{}",
        e.message
    );
    assert_eq!(c.safety.overrun_limit, 5);
    let e = parse(&format!("{PID}\n[rt]\nslowdown = 0\n")).unwrap_err();
    assert!(
        e.message.contains("[rt].slowdown must be 1 … 100"),
        "{}",
        e.message
    );
    // The loop's TPDO window follows the slowed-down period: 6 ms × 4 = 24 ms of wall time.
    let c = parse(&format!("{PID}\n[rt]\nslowdown = 4\n")).unwrap();
    assert_eq!(c.drive.tpdo_timeout, std::time::Duration::from_millis(8));
    let e = parse(&format!("{PID}\n[drive]\ntpdo_timeout_us = 7000\n")).unwrap_err();
    assert!(
        e.message
            .contains("shorter than the loop's period (6000 µs)"),
        "{}",
        e.message
    );
    assert!(parse(&format!(
        "{PID}\n[rt]\nslowdown = 4\n\n[drive]\ntpdo_timeout_us = 7000\n"
    ))
    .is_ok());
    let e = parse(&format!("{PID}\n[rt]\npriority = 100\n")).unwrap_err();
    assert!(e.message.contains("1 … 99"), "{}", e.message);
    let e = parse(&format!("{PID}\n[safety]\nmax_speed = -1.0\n")).unwrap_err();
    assert!(e.message.contains("max_speed"), "{}", e.message);
}

#[test]
fn pid_preset_parses_with_defaults() {
    let c = parse(PID).unwrap();
    assert_eq!(
        c.controller.gains,
        Gains::Pid(PidGains {
            kp: 0.25,
            ki: 0.005,
            kd: 0.035
        })
    );
    assert_eq!(c.controller.memory, 6);
    assert_eq!(c.horizon, 2.0);
    assert_eq!(c.drive.counts_per_rev, 1 << 20);
}

#[test]
fn unknown_key_names_file_line_and_key() {
    let text = PID.replace("kd = 0.035", "kd = 0.035\nkdd = 1.0");
    let e = parse(&text).unwrap_err();
    let shown = e.to_string();
    assert!(shown.starts_with("test.toml:12:"), "{shown}");
    assert!(shown.contains("kdd"), "{shown}");
}

#[test]
fn gain_of_another_law_is_refused_not_ignored() {
    let text = PID.replace("kd = 0.035", "kd = 0.035\nkhd = 0.2");
    let e = parse(&text).unwrap_err();
    assert_eq!(e.line, Some(12));
    assert!(e.message.contains("khd"), "{}", e.message);
}

#[test]
fn negative_inertia_and_millisecond_period_are_refused_with_their_line() {
    let e = parse(&PID.replace("inertia = 1.04e-3", "inertia = -1.0")).unwrap_err();
    assert_eq!(e.line, Some(3));
    let e = parse(&PID.replace("period = 0.006", "period = 6.0")).unwrap_err();
    assert_eq!(e.line, Some(8));
    assert!(e.message.contains("seconds"));
}

#[test]
fn daemon_section_defaults_and_relative_paths() {
    let c = Config::parse(PID, Path::new("etc/axis.toml")).unwrap();
    assert_eq!(c.daemon.socket, PathBuf::from(DEFAULT_SOCKET));
    assert_eq!(c.daemon.records, PathBuf::from(DEFAULT_RECORDS));
    assert_eq!(c.daemon.log_level, "info");
    let text = format!("{PID}\n[daemon]\nsocket = \"run/a.sock\"\nlog_level = \"debug\"\n");
    let c = Config::parse(&text, Path::new("etc/axis.toml")).unwrap();
    assert_eq!(c.daemon.socket, PathBuf::from("etc/run/a.sock"));
    assert_eq!(c.daemon.log_level, "debug");
}

#[test]
fn model_drift_pct_defaults_to_20_and_must_be_positive() {
    assert_eq!(parse(PID).unwrap().daemon.model_drift_pct, 20.0);
    let c = parse(&format!("{PID}\n[daemon]\nmodel_drift_pct = 35.5\n")).unwrap();
    assert_eq!(c.daemon.model_drift_pct, 35.5);
    for bad in ["0.0", "-5.0", "nan", "inf"] {
        let e = parse(&format!("{PID}\n[daemon]\nmodel_drift_pct = {bad}\n")).unwrap_err();
        assert_eq!(e.line, Some(PID.lines().count() + 3), "{bad}: {e}");
        assert_eq!(
            e.key.as_ref().map(|k| (k.table.as_str(), k.key.as_str())),
            Some(("daemon", "model_drift_pct")),
            "{bad}: {e}"
        );
    }
}

#[test]
fn bad_log_level_and_unknown_daemon_key_are_named() {
    let text = format!("{PID}\n[daemon]\nlog_level = \"loud\"\n");
    let e = parse(&text).unwrap_err();
    // PID's lines, the blank line, `[daemon]`, then the key.
    assert_eq!(e.line, Some(PID.lines().count() + 3), "{e}");
    assert!(e.message.contains("log_level"), "{e}");
    let text = format!("{PID}\n[daemon]\nsockett = \"x\"\n");
    let e = parse(&text).unwrap_err();
    assert!(e.to_string().contains("sockett"), "{e}");
}

#[test]
fn drive_link_defaults_and_checks() {
    let c = parse(PID).unwrap();
    assert_eq!(c.drive.node_id, 1);
    assert_eq!(c.drive.host_node_id, 127);
    assert_eq!(c.drive.interface.as_str(), "vcan0");
    assert_eq!(c.drive.heartbeat_ms, 100);
    // A third of the 6 ms period.
    assert_eq!(c.drive.tpdo_timeout, std::time::Duration::from_millis(2));
    let text =
        format!("{PID}\n[drive]\nnode_id = 3\ninterface = \"can1\"\ntpdo_timeout_us = 1500\n");
    let c = parse(&text).unwrap();
    assert_eq!((c.drive.node_id, c.drive.interface.as_str()), (3, "can1"));
    assert_eq!(c.drive.tpdo_timeout, std::time::Duration::from_micros(1500));
    let header = PID.lines().count() + 2;
    let e = parse(&format!("{PID}\n[drive]\nnode_id = 128\n")).unwrap_err();
    assert_eq!(e.line, Some(header + 1), "{e}");
    assert!(e.message.contains("node_id"), "{e}");
    let e = parse(&format!("{PID}\n[drive]\nhost_node_id = 1\n")).unwrap_err();
    assert!(e.message.contains("differ"), "{e}");
    let e = parse(&format!("{PID}\n[drive]\ntpdo_timeout_us = 6000\n")).unwrap_err();
    assert_eq!(e.line, Some(header + 1), "{e}");
    let e = parse(&format!("{PID}\n[drive]\ninterface = \"a/b\"\n")).unwrap_err();
    assert!(e.message.contains("interface"), "{e}");
    let e = parse(&format!("{PID}\n[drive]\nheartbeat_ms = 30000\n")).unwrap_err();
    assert!(e.message.contains("65535"), "{e}");
    let e = parse(&format!("{PID}\n[drive]\nsdo_timeout = 3\n")).unwrap_err();
    assert!(e.to_string().contains("sdo_timeout"), "{e}");
}

#[test]
fn missing_gain_is_named() {
    let e = parse(&PID.replace("ki = 0.005\n", "")).unwrap_err();
    assert!(e.message.contains("ki is required"), "{}", e.message);
}

#[test]
fn name_key_labels_the_controller_and_the_default_comes_from_law_and_criterion() {
    assert_eq!(parse(PID).unwrap().label(), "PID");
    let named = parse(&format!("name = \"my PID\"\n{PID}")).unwrap();
    assert_eq!(named.name.as_deref(), Some("my PID"));
    assert_eq!(named.label(), "my PID");
    let tuned = |criterion: &str| {
        PID.replace(
            "law = \"pid\"\nperiod = 0.006\nkp = 0.25\nki = 0.005\nkd = 0.035",
            &format!("law = \"piidd\"\nperiod = 0.006\n\n[controller.tune]\nkp = 0.25\nki = 0.005\nkd = 0.035\nrho = 4.0\ncriterion = \"{criterion}\""),
        )
    };
    assert_eq!(parse(&tuned("H")).unwrap().label(), "PII½DD½ C_H");
    assert_eq!(parse(&tuned("L")).unwrap().label(), "PII½DD½ C_L");
    let explicit = PID.replace(
        "law = \"pid\"\nperiod = 0.006\nkp = 0.25\nki = 0.005\nkd = 0.035",
        "law = \"piidd\"\nperiod = 0.006\nkp = 0.3\nki = 0.005\nkhi = 0.09\nkd = 0.04\nkhd = 0.25",
    );
    assert_eq!(parse(&explicit).unwrap().label(), "PII½DD½");
    let fomcon = PID.replace(
        "law = \"pid\"\nperiod = 0.006\nkp = 0.25\nki = 0.005\nkd = 0.035",
        "law = \"pilambdadmu\"\nperiod = 0.006\nkp = 0.3\nkfi = 0.01\nkfd = 0.04\nlambda = 0.5\nmu = 0.7",
    );
    assert_eq!(parse(&fomcon).unwrap().label(), "PI^λD^μ (λ=0.5, μ=0.7)");
    // An empty name is refused with its line; an unknown top-level key still is.
    let e = parse(&format!("name = \"  \"\n{PID}")).unwrap_err();
    assert_eq!(e.line, Some(1));
    assert!(e.message.contains("name"), "{}", e.message);
    let e = parse(&format!("nmae = \"x\"\n{PID}")).unwrap_err();
    assert!(e.to_string().contains("nmae"), "{e}");
}

#[test]
fn plant_is_optional_and_its_users_say_they_need_it() {
    let text = PID.replace("[plant]\ninertia = 1.04e-3\ndamping = 1.45e-3\n", "");
    assert!(!text.contains("[plant]"));
    let c = parse(&text).unwrap();
    assert_eq!(c.plant, None);
    let e = c.plant_for("fracaxis sim").unwrap_err();
    assert!(
        e.to_string()
            .starts_with("test.toml: fracaxis sim needs a [plant] table"),
        "{e}"
    );
    assert!(parse(PID).unwrap().plant_for("x").is_ok());
    // A [plant] table with a key missing is still an error.
    let e = parse(&PID.replace("damping = 1.45e-3\n", "")).unwrap_err();
    assert!(e.to_string().contains("damping"), "{e}");
}

#[test]
fn limits_keys_defaults_and_refusals() {
    let c = parse(PID).unwrap();
    assert_eq!(
        (
            c.drive.max_torque,
            c.safety.max_accel,
            c.safety.min_position,
            c.safety.max_position
        ),
        (None, None, None, None)
    );
    let c = parse(&format!(
        "{PID}\n[drive]\nmax_torque = 1.7\n[safety]\nmax_accel = 600.0\nmin_position = -1.5\nmax_position = 90.0\n"
    ))
    .unwrap();
    assert_eq!(c.drive.max_torque, Some(1.7));
    assert_eq!(c.safety.max_accel, Some(600.0));
    assert_eq!(
        (c.safety.min_position, c.safety.max_position),
        (Some(-1.5), Some(90.0))
    );
    // 0x6072 is UNSIGNED16 per mille of the rated torque (3.4 N·m): at most 222.819 N·m.
    let e = parse(&format!("{PID}\n[drive]\nmax_torque = 222.82\n")).unwrap_err();
    assert!(
        e.message.contains("0x6072") && e.message.contains("222.819"),
        "{}",
        e.message
    );
    let src = format!("{PID}\n[drive]\nmax_torque = 222.82\n");
    assert_eq!(e.line, locate(&src, "drive", "max_torque"));
    assert!(e.line.is_some());
    let e = parse(&format!("{PID}\n[drive]\nmax_torque = 0.0\n")).unwrap_err();
    assert!(
        e.message.contains("max_torque must be positive"),
        "{}",
        e.message
    );
    let e = parse(&format!(
        "{PID}\n[safety]\nmin_position = 2.0\nmax_position = 1.0\n"
    ))
    .unwrap_err();
    assert!(
        e.message
            .contains("must be above [safety].min_position (2 rad)"),
        "{}",
        e.message
    );
    // The trapezoid of [trajectory] within [safety]: speed 100 rad/s, accel 500 rad/s².
    let e = parse(&format!("{PID}\n[safety]\nmax_speed = 99.0\n")).unwrap_err();
    assert!(
        e.message
            .contains("[trajectory].speed 100 rad/s exceeds [safety].max_speed 99 rad/s"),
        "{}",
        e.message
    );
    assert_eq!(e.line, locate(PID, "trajectory", "speed"));
    assert!(e.line.is_some());
    let e = parse(&format!("{PID}\n[safety]\nmax_accel = 499.0\n")).unwrap_err();
    assert!(
        e.message
            .contains("[trajectory].accel 500 rad/s² exceeds [safety].max_accel 499 rad/s²"),
        "{}",
        e.message
    );
}
