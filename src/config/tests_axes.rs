//! `[[axis]]` tables, `[bus]` and [`AxesConfig`].

use super::*;

/// Two PID axes on the paper's plant; text appended to it goes into axis "b"'s tables.
const TWO: &str = r#"
[controller]
law = "pid"
period = 0.006
kp = 0.25
ki = 0.005
kd = 0.035

[plant]
inertia = 1.04e-3
damping = 1.45e-3

[[axis]]
name = "a"
node_id = 1

[[axis]]
name = "b"
node_id = 2
"#;

fn axes(s: &str) -> Result<AxesConfig, ConfigError> {
    AxesConfig::parse(s, Path::new("test.toml"))
}

/// The 1-based line of the `n`-th (0-based) line of `text` that reads `needle`, found by plain
/// search: what an error's line must be.
fn nth_line(text: &str, needle: &str, n: usize) -> usize {
    text.lines()
        .enumerate()
        .filter(|(_, l)| l.trim() == needle)
        .nth(n)
        .map(|(i, _)| i + 1)
        .unwrap_or_else(|| panic!("{needle:?} #{n} not in the text"))
}

fn repo(rel: &str) -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join(rel)
}

fn pid(g: &Gains) -> PidGains {
    match g {
        Gains::Pid(p) => *p,
        other => panic!("not a PID: {other:?}"),
    }
}

fn piidd(g: &Gains) -> PiiddGains {
    match g {
        Gains::Piidd(p) => *p,
        other => panic!("not a PII½DD½: {other:?}"),
    }
}

#[test]
fn two_axis_example_parses_into_its_two_axes() {
    let path = repo("config/two-axis.toml");
    let c = AxesConfig::load(&path).unwrap();
    assert!(!c.is_single());
    let names: Vec<_> = c.axes.iter().map(|a| a.name.as_str()).collect();
    assert_eq!(names, ["a", "b"]);
    let (a, b) = (&c.axis("a").unwrap().config, &c.axis("b").unwrap().config);
    assert!(c.axis("c").is_none());
    assert_eq!((a.drive.node_id, b.drive.node_id), (1, 2));
    for x in [a, b] {
        assert_eq!(x.controller.period, 0.006);
        assert_eq!(x.controller.memory, 6);
        assert_eq!(x.drive.interface.as_str(), "vcan0");
        assert_eq!(x.drive.host_node_id, 127);
        assert_eq!(x.drive.heartbeat_ms, 100);
        assert_eq!(x.label(), "PII½DD½ C_H");
        assert_eq!(x.path, path);
    }
    assert_eq!(
        a.plant,
        Some(Plant {
            inertia: 1.04e-3,
            damping: 1.45e-3
        })
    );
    assert_eq!(
        b.plant,
        Some(Plant {
            inertia: 2.08e-3,
            damping: 2.90e-3
        })
    );
    // Axis "a" is config/piidd-h.toml's controller.
    let paper = Config::load(&repo("config/piidd-h.toml")).unwrap();
    assert_eq!(a.controller.gains, paper.controller.gains);
    // The ρ rule is linear in the PID (its corners depend on the PID's ratios only): axis "b"'s
    // doubled PID gives twice axis "a"'s five gains.
    let (ga, gb) = (piidd(&a.controller.gains), piidd(&b.controller.gains));
    for (x, y) in [
        (ga.kp, gb.kp),
        (ga.ki, gb.ki),
        (ga.khi, gb.khi),
        (ga.kd, gb.kd),
        (ga.khd, gb.khd),
    ] {
        assert!((2.0 * x - y).abs() <= 1e-12 * y.abs(), "{ga:?} {gb:?}");
    }
    // [axis.trajectory] replaced distance only.
    let (ta, tb) = (a.trajectory.unwrap(), b.trajectory.unwrap());
    assert_eq!((ta.accel, ta.speed, ta.distance), (500.0, 100.0, 80.0));
    assert_eq!((tb.accel, tb.speed, tb.distance), (500.0, 100.0, 40.0));
    assert_eq!(
        c.bus,
        BusConfig {
            bitrate: 1_000_000,
            max_load: 0.70
        }
    );
    // As the file's comment says: 55 + 2 × (115 + 115 + 95) = 705 bits (TPDO2 of
    // [drive].feedback, on by default, included), three heartbeats of 65 bits every 100 ms:
    // 3 × 0.06 × 65 = 11.7 bits; 716.7 bits in 6000 bit times, 11.9 %.
    let load = c.check_bus_load().unwrap();
    assert!((load.bits_per_period - 716.7).abs() < 1e-9, "{load:?}");
    assert!((load.load - 716.7 / 6000.0).abs() < 1e-12, "{load:?}");
    // Without feedback TPDO2 is not counted: 55 + 2 × (115 + 95) + 11.7 = 486.7 bits.
    let text = std::fs::read_to_string(repo("config/two-axis.toml")).unwrap();
    let off = text.replace("[bus]\n", "feedback = false\n\n[bus]\n");
    assert_ne!(off, text, "[drive] precedes [bus] in the example");
    let load = axes(&off).unwrap().check_bus_load().unwrap();
    assert!((load.bits_per_period - 486.7).abs() < 1e-9, "{load:?}");
}

#[test]
fn config_parse_of_a_multi_axis_file_gives_the_first_axis() {
    let path = repo("config/two-axis.toml");
    let all = AxesConfig::load(&path).unwrap();
    let first = Config::load(&path).unwrap();
    assert_eq!(first, all.axes[0].config);
    assert_eq!(first.drive.node_id, 1);
    let text = std::fs::read_to_string(&path).unwrap();
    assert_eq!(Config::parse(&text, &path).unwrap(), first);
    // An error in a later axis makes the file unusable for the tools too.
    let bad = format!("{TWO}\n[axis.plant]\ninertia = -1.0\n");
    let e = Config::parse(&bad, Path::new("test.toml")).unwrap_err();
    assert!(e.message.starts_with("axis \"b\": "), "{e}");
}

#[test]
fn single_axis_files_in_config_are_one_axis_named_axis() {
    let mut files = Vec::new();
    for dir in ["config", "config/figures"] {
        for entry in std::fs::read_dir(repo(dir)).unwrap() {
            let p = entry.unwrap().path();
            if p.extension().is_some_and(|e| e == "toml") && !p.ends_with("two-axis.toml") {
                files.push(p);
            }
        }
    }
    assert!(files.len() >= 9, "{files:?}");
    for p in files {
        let c = AxesConfig::load(&p).unwrap_or_else(|e| panic!("{e}"));
        assert!(c.is_single(), "{}", p.display());
        assert_eq!(c.axes.len(), 1);
        assert_eq!(c.axes[0].name, SINGLE_AXIS_NAME);
        assert_eq!(c.axes[0].name, "axis");
        assert_eq!(c.axes[0].config.drive.node_id, 1, "{}", p.display());
        assert!(c.axis("axis").is_some());
        assert_eq!(
            c.bus,
            BusConfig {
                bitrate: 1_000_000,
                max_load: 0.70
            }
        );
    }
}

#[test]
fn axes_inherit_the_top_level_and_override_key_by_key() {
    let text = format!(
        "{TWO}
[axis.plant]
inertia = 3.0e-3

[axis.controller]
kp = 0.5
torque_limit = 1.5

[axis.drive]
rated_torque = 1.2
tpdo_timeout_us = 1500
vendor_id = 0x9a

[axis.safety]
max_speed = 200.0

[axis.rotor]
coulomb = 0.01
"
    );
    let c = axes(&text).unwrap();
    let (a, b) = (&c.axes[0].config, &c.axes[1].config);
    // "a" is the top level as it is.
    assert_eq!(
        a.plant,
        Some(Plant {
            inertia: 1.04e-3,
            damping: 1.45e-3
        })
    );
    assert_eq!(
        pid(&a.controller.gains),
        PidGains {
            kp: 0.25,
            ki: 0.005,
            kd: 0.035
        }
    );
    assert_eq!(a.controller.torque_limit, None);
    assert_eq!(a.drive.rated_torque, 3.4);
    assert_eq!(a.drive.tpdo_timeout, std::time::Duration::from_millis(2));
    assert_eq!(a.drive.vendor_id, None);
    assert_eq!(a.safety.max_speed, 1000.0);
    assert_eq!(a.rotor.real_world.coulomb, 0.0);
    // "b": each key it sets, the rest inherited.
    assert_eq!(
        b.plant,
        Some(Plant {
            inertia: 3.0e-3,
            damping: 1.45e-3
        })
    );
    assert_eq!(
        pid(&b.controller.gains),
        PidGains {
            kp: 0.5,
            ki: 0.005,
            kd: 0.035
        }
    );
    assert_eq!(b.controller.torque_limit, Some(1.5));
    assert_eq!(b.controller.period, 0.006);
    assert_eq!(b.drive.rated_torque, 1.2);
    assert_eq!(b.drive.counts_per_rev, 1 << 20);
    assert_eq!(b.drive.tpdo_timeout, std::time::Duration::from_micros(1500));
    assert_eq!(b.drive.vendor_id, Some(0x9a));
    assert_eq!(b.safety.max_speed, 200.0);
    assert_eq!(b.safety.overrun_limit, 5);
    assert_eq!(b.rotor.real_world.coulomb, 0.01);
    assert_eq!((a.drive.node_id, b.drive.node_id), (1, 2));
    // Shared keys set at the top level reach every axis.
    let text = TWO.replace(
        "[plant]",
        "[drive]\ninterface = \"can1\"\nhost_node_id = 100\nhost_heartbeat_ms = 50\n\n[rt]\npriority = 70\n\n[plant]",
    );
    let c = axes(&text).unwrap();
    for x in &c.axes {
        let d = &x.config.drive;
        assert_eq!(
            (d.interface.as_str(), d.host_node_id, d.host_heartbeat_ms),
            ("can1", 100, 50)
        );
        assert_eq!(x.config.rt.priority, 70);
    }
}

#[test]
fn an_axis_that_names_a_law_inherits_no_gains() {
    // "b" runs PI^λD^μ under a PID top level: the PID gains are not its, the memory and the
    // torque limit are.
    let text = TWO.replace(
        "kd = 0.035\n",
        "kd = 0.035\nmemory = 12\ntorque_limit = 2.0\n",
    ) + "
[axis.controller]
law = \"pilambdadmu\"
kp = 0.3
kfi = 0.01
kfd = 0.04
lambda = 0.5
mu = 0.7
";
    let c = axes(&text).unwrap();
    let b = &c.axes[1].config.controller;
    assert_eq!(
        b.gains,
        Gains::PiLambdaDMu(PiLambdaDMuGains {
            kp: 0.3,
            kfi: 0.01,
            kfd: 0.04,
            lambda: 0.5,
            mu: 0.7
        })
    );
    assert_eq!((b.memory, b.torque_limit, b.period), (12, Some(2.0), 0.006));
    assert_eq!(
        c.axes[0].config.controller.gains,
        Gains::Pid(PidGains {
            kp: 0.25,
            ki: 0.005,
            kd: 0.035
        })
    );

    // A tune table alone (the law inherited) also starts from no gains: the paper's C_L.
    let piidd_top = TWO.replace(
        "law = \"pid\"\nperiod = 0.006\nkp = 0.25\nki = 0.005\nkd = 0.035\n",
        "law = \"piidd\"\nperiod = 0.006\nkp = 0.3\nki = 0.005\nkhi = 0.09\nkd = 0.04\nkhd = 0.25\n",
    );
    let text = format!(
        "{piidd_top}\n[axis.controller.tune]\nkp = 0.25\nki = 0.005\nkd = 0.035\nrho = 4.0\ncriterion = \"L\"\n"
    );
    let c = axes(&text).unwrap();
    let paper_l = Config::load(&repo("config/piidd-l.toml")).unwrap();
    assert_eq!(c.axes[1].config.controller.gains, paper_l.controller.gains);
    assert_eq!(c.axes[1].config.label(), "PII½DD½ C_L");
    assert_eq!(c.axes[0].config.label(), "PII½DD½");

    // A law named with no gains of its own: the missing gain is named, with why.
    let text = format!("{TWO}\n[axis.controller]\nlaw = \"pid\"\n");
    let e = axes(&text).unwrap_err();
    assert!(e.message.starts_with("axis \"b\": "), "{e}");
    assert!(e.message.contains("kp is required"), "{e}");
    assert!(e.message.contains("inherits no gains"), "{e}");
    assert_eq!(e.line, Some(nth_line(&text, "[axis.controller]", 0)), "{e}");

    // Without a law, an axis's gain keys replace the top-level ones one by one, so a key of
    // another law is still refused.
    let text = format!("{TWO}\n[axis.controller]\nkhd = 0.2\n");
    let e = axes(&text).unwrap_err();
    assert!(e.message.contains("not a gain of law \"pid\""), "{e}");
    assert_eq!(e.line, Some(nth_line(&text, "khd = 0.2", 0)), "{e}");
}

#[test]
fn duplicate_names_and_node_ids_are_refused() {
    let text = TWO.replace("name = \"b\"", "name = \"a\"");
    let e = axes(&text).unwrap_err();
    assert_eq!(
        e.message,
        "axis \"a\" is named twice ([[axis]] #1 and #2): axis names must be unique"
    );
    assert_eq!(e.line, Some(nth_line(&text, "name = \"a\"", 1)));

    let text = TWO.replace("node_id = 2", "node_id = 1");
    let e = axes(&text).unwrap_err();
    assert!(
        e.message
            .starts_with("axis \"b\": node_id 1 is already axis \"a\"'s"),
        "{e}"
    );
    assert_eq!(e.line, Some(nth_line(&text, "node_id = 1", 1)));
    assert!(e.to_string().starts_with("test.toml:"), "{e}");
}

#[test]
fn node_id_must_be_a_node_id_and_not_the_hosts() {
    let text = TWO.replace("node_id = 2", "node_id = 127");
    let e = axes(&text).unwrap_err();
    assert!(
        e.message
            .starts_with("axis \"b\": node_id 127 is the host's ([drive].host_node_id)"),
        "{e}"
    );
    assert_eq!(e.line, Some(nth_line(&text, "node_id = 127", 0)));
    // With a host ID of its own, 127 is free.
    let text = TWO
        .replace("node_id = 2", "node_id = 127")
        .replace("[plant]", "[drive]\nhost_node_id = 2\n\n[plant]");
    assert_eq!(axes(&text).unwrap().axes[1].config.drive.node_id, 127);
    let text = TWO
        .replace("node_id = 2", "node_id = 5")
        .replace("[plant]", "[drive]\nhost_node_id = 5\n\n[plant]");
    assert!(axes(&text).unwrap_err().message.contains("is the host's"));

    for bad in ["0", "128", "-1", "100000000000"] {
        let text = TWO.replace("node_id = 2", &format!("node_id = {bad}"));
        let e = axes(&text).unwrap_err();
        assert_eq!(
            e.message,
            format!("axis \"b\": node_id must be a CANopen node ID 1…127, got {bad}")
        );
        assert_eq!(
            e.line,
            Some(nth_line(&text, &format!("node_id = {bad}"), 0))
        );
    }
    let text = TWO.replace("node_id = 2", "node_id = \"2\"");
    let e = axes(&text).unwrap_err();
    assert!(e.message.starts_with("[[axis]] #2: "), "{e}");
    let text = TWO.replace("node_id = 2\n", "");
    let e = axes(&text).unwrap_err();
    assert!(e.message.contains("node_id"), "{e}");
    assert_eq!(e.line, Some(nth_line(&text, "[[axis]]", 1)), "{e}");

    // The node ID is the axis's own key, not a [drive] key.
    let text = format!("{TWO}\n[axis.drive]\nnode_id = 3\n");
    let e = axes(&text).unwrap_err();
    assert!(e.message.contains("not [axis.drive].node_id"), "{e}");
    assert_eq!(e.line, Some(nth_line(&text, "node_id = 3", 0)));
    let text = TWO.replace("[plant]", "[drive]\nnode_id = 3\n\n[plant]");
    let e = axes(&text).unwrap_err();
    assert!(
        e.message
            .starts_with("[drive].node_id is not used with [[axis]] tables"),
        "{e}"
    );
    assert_eq!(e.line, Some(nth_line(&text, "node_id = 3", 0)));
}

#[test]
fn shared_keys_and_tables_in_an_axis_are_refused_as_shared() {
    for (table, key, value) in [
        ("controller", "period", "0.004"),
        ("drive", "interface", "\"can1\""),
        ("drive", "host_node_id", "100"),
        ("drive", "host_heartbeat_ms", "50"),
        ("drive", "lockstep", "true"),
    ] {
        let text = format!("{TWO}\n[axis.{table}]\n{key} = {value}\n");
        let e = axes(&text).unwrap_err();
        assert_eq!(
            e.message,
            format!(
                "axis \"b\": [axis.{table}].{key} cannot be set per axis: [{table}].{key} is shared by all axes on the bus (one RT thread, one SYNC); set it once, in [{table}]"
            )
        );
        assert_eq!(
            e.line,
            Some(nth_line(&text, &format!("{key} = {value}"), 0))
        );
    }
    for table in ["rt", "daemon", "bus", "sim"] {
        let text = format!("{TWO}\n[axis.{table}]\n");
        let e = axes(&text).unwrap_err();
        assert_eq!(
            e.message,
            format!(
                "axis \"b\": [axis.{table}] cannot be set per axis: [{table}] is shared by all axes on the bus; set it once, at the top level"
            )
        );
        assert_eq!(e.line, Some(nth_line(&text, &format!("[axis.{table}]"), 0)));
    }
    // Unknown keys of an axis, and of its tables.
    let text = TWO.replace("node_id = 2", "node_id = 2\nlabel = \"x\"");
    let e = axes(&text).unwrap_err();
    assert!(e.message.contains("unknown key `label` in [[axis]]"), "{e}");
    assert_eq!(e.line, Some(nth_line(&text, "label = \"x\"", 0)));
    let text = format!("{TWO}\n[axis.plant]\ninertiaa = 1.0\n");
    let e = axes(&text).unwrap_err();
    assert!(e.message.starts_with("axis \"b\": "), "{e}");
    assert!(e.message.contains("inertiaa"), "{e}");
    assert_eq!(e.line, Some(nth_line(&text, "inertiaa = 1.0", 0)), "{e}");
    let text = TWO.replace("node_id = 2", "node_id = 2\nplant = 3");
    let e = axes(&text).unwrap_err();
    assert!(e.message.contains("[axis.plant] must be a table"), "{e}");
}

#[test]
fn axis_names_are_short_lowercase_words() {
    for good in ["b", "x2", "left_arm", "z-axis", "abcdefghijklmnop"] {
        let text = TWO.replace("name = \"b\"", &format!("name = \"{good}\""));
        assert_eq!(axes(&text).unwrap().axes[1].name, good);
    }
    for bad in ["", "B", "1a", "_a", "-a", "a b", "abcdefghijklmnopq", "ä"] {
        let text = TWO.replace("name = \"b\"", &format!("name = \"{bad}\""));
        let e = axes(&text).unwrap_err();
        assert_eq!(
            e.message,
            format!(
                "[[axis]] #2: name must be 1…16 of a-z, 0-9, _ and -, starting with a letter, got {bad:?}"
            )
        );
        assert_eq!(
            e.line,
            Some(nth_line(&text, &format!("name = \"{bad}\""), 0))
        );
    }
    let text = TWO.replace("name = \"b\"", "name = 2");
    let e = axes(&text).unwrap_err();
    assert!(e.message.starts_with("[[axis]] #2: "), "{e}");
    assert_eq!(e.line, Some(nth_line(&text, "name = 2", 0)), "{e}");
    let text = TWO.replace("name = \"b\"\n", "");
    let e = axes(&text).unwrap_err();
    assert!(e.message.starts_with("[[axis]] #2: "), "{e}");
    assert!(e.message.contains("name"), "{e}");
}

#[test]
fn errors_inside_an_axis_name_it_and_the_line() {
    // A value of the axis's own.
    let text = format!("{TWO}\n[axis.plant]\ninertia = -1.0\n");
    let e = axes(&text).unwrap_err();
    assert_eq!(
        e.message,
        "axis \"b\": [plant].inertia must be positive and finite, got -1"
    );
    assert_eq!(e.line, Some(nth_line(&text, "inertia = -1.0", 0)));
    // An inherited one: the line of the top-level key.
    let text = TWO.replace("kp = 0.25", "kp = -0.25");
    let e = axes(&text).unwrap_err();
    assert!(e.message.starts_with("axis \"a\": [controller].kp"), "{e}");
    assert_eq!(e.line, Some(nth_line(&text, "kp = -0.25", 0)));
    // A wrong type in an axis's table.
    let text = format!("{TWO}\n[axis.drive]\nrated_torque = \"3\"\n");
    let e = axes(&text).unwrap_err();
    assert!(e.message.starts_with("axis \"b\": "), "{e}");
    assert_eq!(
        e.line,
        Some(nth_line(&text, "rated_torque = \"3\"", 0)),
        "{e}"
    );
    // A check across keys of the axis: its TPDO timeout against the shared period.
    let text = format!("{TWO}\n[axis.drive]\ntpdo_timeout_us = 7000\n");
    let e = axes(&text).unwrap_err();
    assert!(
        e.message
            .starts_with("axis \"b\": [drive].tpdo_timeout_us must be positive and shorter than the loop's period (6000 µs)"),
        "{e}"
    );
    assert_eq!(e.line, Some(nth_line(&text, "tpdo_timeout_us = 7000", 0)));
    // A shared value's error is the file's: no axis named.
    let text = TWO.replace("period = 0.006", "period = 6.0");
    let e = axes(&text).unwrap_err();
    assert!(
        e.message.starts_with("[controller].period is in seconds"),
        "{e}"
    );
    assert_eq!(e.line, Some(nth_line(&text, "period = 6.0", 0)));
    // An axis's own gain replacing the top-level one: the axis's line.
    let text = format!("{TWO}\n[axis.controller]\nkp = -0.5\n");
    let e = axes(&text).unwrap_err();
    assert!(e.message.starts_with("axis \"b\": [controller].kp"), "{e}");
    assert_eq!(e.line, Some(nth_line(&text, "kp = -0.5", 0)));
    // A [plant] missing in one axis only is that axis's to need (the commands say so).
    let text = TWO.replace("[plant]\ninertia = 1.04e-3\ndamping = 1.45e-3\n", "")
        + "\n[axis.plant]\ninertia = 1.0e-3\ndamping = 1.0e-3\n";
    let c = axes(&text).unwrap();
    assert!(c.axes[0].config.plant.is_none());
    assert!(c.axes[1].config.plant.is_some());
}

#[test]
fn a_top_level_key_no_axis_inherits_is_refused() {
    let text = TWO.replace(
        "name = \"a\"\nnode_id = 1\n",
        "name = \"a\"\nnode_id = 1\n\n[axis.plant]\ndamping = 2.0e-3\n",
    ) + "\n[axis.plant]\ndamping = 3.0e-3\n";
    let e = axes(&text).unwrap_err();
    assert_eq!(
        e.message,
        "[plant].damping is inherited by no axis (every [[axis]] sets its own): remove it"
    );
    assert_eq!(e.line, Some(nth_line(&text, "damping = 1.45e-3", 0)));
    // Both axes naming a law: the top-level gains are dead.
    let own = "\n[axis.controller]\nlaw = \"pid\"\nkp = 0.2\nki = 0.004\nkd = 0.03\n";
    let text = TWO.replace(
        "name = \"a\"\nnode_id = 1\n",
        &format!("name = \"a\"\nnode_id = 1\n{own}"),
    ) + own;
    let e = axes(&text).unwrap_err();
    assert!(
        e.message
            .starts_with("[controller].law is inherited by no axis"),
        "{e}"
    );
    // Without the dead keys it is a good file.
    let text = text.replace(
        "law = \"pid\"\nperiod = 0.006\nkp = 0.25\nki = 0.005\nkd = 0.035\n",
        "period = 0.006\n",
    );
    assert_eq!(axes(&text).unwrap().axes.len(), 2);
}

#[test]
fn axis_must_be_an_array_of_tables() {
    let text = TWO
        .replace("[[axis]]\nname = \"b\"\nnode_id = 2\n", "")
        .replace("[[axis]]", "[axis]");
    let e = axes(&text).unwrap_err();
    assert!(e.message.contains("[[axis]]"), "{e}");
    assert_eq!(e.line, Some(nth_line(&text, "[axis]", 0)), "{e}");
    let e = axes(
        "axis = 3\n[controller]\nlaw = \"pid\"\nperiod = 0.006\nkp = 1.0\nki = 0.0\nkd = 0.0\n",
    )
    .unwrap_err();
    assert!(e.message.contains("[[axis]]"), "{e}");
    assert_eq!(e.line, Some(1));
    let e = axes("axis = []\n").unwrap_err();
    assert!(e.message.contains("empty"), "{e}");
    // One [[axis]] is one axis, with its name.
    let one = TWO.replace("[[axis]]\nname = \"b\"\nnode_id = 2\n", "");
    let c = axes(&one).unwrap();
    assert!(c.is_single());
    assert_eq!(c.axes[0].name, "a");
}

#[test]
fn bus_table_bitrate_and_load_limit() {
    let c = axes(TWO).unwrap();
    assert_eq!(
        c.bus,
        BusConfig {
            bitrate: 1_000_000,
            max_load: 0.70
        }
    );
    let single = TWO.replace(
        "[[axis]]\nname = \"a\"\nnode_id = 1\n\n[[axis]]\nname = \"b\"\nnode_id = 2\n",
        "",
    );
    for rate in BITRATES {
        let c = axes(&format!(
            "{single}\n[bus]\nbitrate = {rate}\nmax_load = 0.5\n"
        ))
        .unwrap();
        assert_eq!(
            c.bus,
            BusConfig {
                bitrate: rate,
                max_load: 0.5
            }
        );
    }
    // A [bus] header after the [[axis]] tables is a top-level table as well.
    for text in [single.as_str(), TWO] {
        let bad = format!("{text}\n[bus]\nbitrate = 100000\n");
        let e = axes(&bad).unwrap_err();
        // A shared table's error is the file's: no axis named.
        assert!(
            e.message.starts_with("[bus].bitrate must be a CiA 301 bit rate in bit/s, one of 10000, 20000, 50000, 125000, 250000, 500000, 800000, 1000000, got 100000"),
            "{e}"
        );
        assert_eq!(e.line, Some(nth_line(&bad, "bitrate = 100000", 0)), "{e}");
        // Config::parse refuses it too.
        assert!(Config::parse(&bad, Path::new("t.toml")).is_err());
    }
    for bad in ["0.0", "1.5", "-0.1", "nan"] {
        let e = axes(&format!("{single}\n[bus]\nmax_load = {bad}\n")).unwrap_err();
        assert!(e.message.contains("[bus].max_load"), "{e}");
    }
    let e = axes(&format!("{single}\n[bus]\nbaudrate = 500000\n")).unwrap_err();
    assert!(e.to_string().contains("baudrate"), "{e}");
}

#[test]
fn eight_axes_at_1_ms_on_125_kbit_overload_the_bus() {
    let mut text = String::from(
        "[controller]\nlaw = \"pid\"\nperiod = 0.001\nkp = 0.25\nki = 0.005\nkd = 0.035\n\n[bus]\nbitrate = 125000\n",
    );
    for i in 1..=8 {
        text.push_str(&format!("\n[[axis]]\nname = \"j{i}\"\nnode_id = {i}\n"));
    }
    let c = axes(&text).unwrap();
    assert_eq!(c.axes.len(), 8);
    // 55 + 8 × (115 + 115 + 95) = 2655 bits (TPDO2 of [drive].feedback included); 9
    // heartbeats of 65 bits every 100 ms: 9 × 0.01 × 65 = 5.85 bits; 2660.85 bits in 125 bit
    // times: 2128.68 %.
    let load = c.bus_load();
    assert!((load.load - 2660.85 / 125.0).abs() < 1e-9, "{load:?}");
    let e = c.check_bus_load().unwrap_err();
    assert_eq!(e.path, Path::new("test.toml"));
    assert!(e.message.contains("2128.7 %"), "{e}");
    assert!(e.message.contains("fewer axes"), "{e}");
    // At 1 Mbit/s: 2660.85 / 1000 = 266 %, still too much; at 6 ms: 2655 + 9 × 0.06 × 65
    // = 2690.1 bits in 6000: 44.8 %, fine.
    let fast = text.replace("bitrate = 125000", "bitrate = 1000000");
    assert!(axes(&fast).unwrap().check_bus_load().is_err());
    let slow = fast.replace("period = 0.001", "period = 0.006");
    let load = axes(&slow).unwrap().check_bus_load().unwrap();
    assert!((load.load - 2690.1 / 6000.0).abs() < 1e-9, "{load:?}");
}

#[test]
fn every_cut_of_the_example_is_read_or_refused_without_a_panic() {
    let text = std::fs::read_to_string(repo("config/two-axis.toml")).unwrap();
    let mut refused = 0;
    for (i, _) in text.char_indices().step_by(5) {
        match axes(&text[..i]) {
            Ok(c) => assert!(!c.axes.is_empty()),
            Err(e) => {
                assert!(!e.message.is_empty());
                refused += 1;
            }
        }
    }
    assert!(refused > 0);
    // The whole file, and the file with every line dropped in turn.
    assert!(axes(&text).is_ok());
    let lines: Vec<&str> = text.lines().collect();
    for skip in 0..lines.len() {
        let cut: Vec<&str> = (0..lines.len())
            .filter(|&i| i != skip)
            .map(|i| lines[i])
            .collect();
        let _ = axes(&cut.join("\n"));
    }
}
