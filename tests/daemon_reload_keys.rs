//! A reload never ignores a setting: for every key of every table — enumerated from the
//! configuration types themselves (the running tables as serde reads them, every default filled,
//! serialised back), not from a list — a changed value is either applied live (the axis' gains
//! or its torque filter change) or refused by its `[section].key`, with the line where the file now writes it. The
//! same for every key written inside one `[[axis]]` table: reviewed for that axis, the other
//! axis untouched.
//!
//! The changed values are found by trial: for each key a few candidates (numbers scaled and
//! shifted, booleans flipped, the strings the other baselines give that key), the first that the
//! file's validation accepts. A key none of whose candidates validates is refused as invalid,
//! naming it. The gain gate is a stand-in that passes everything: stability is not the question.
//!
//! That the enumeration reaches every key is checked against the types' own field names
//! ([`fracaxis::config::schema::keys`]): a key none of the baselines reaches (an optional table
//! none of them gives, say) fails the test by name, so a key added to the configuration types is
//! tried here without an edit, or the test says which baseline must give it.

use std::path::{Path, PathBuf};

use std::collections::BTreeSet;

use fracaxis::config::schema::keys;
use fracaxis::config::{AxesConfig, AxisSetup, Config, RawConfig, AXIS_TABLES, SHARED_KEYS};
use fracaxis::control::Gains;
use fracaxis::daemon::reload::{review_reload, GateMargins, GateResult, ReloadRefusal};
use fracaxis::plant::Plant;
use serde_json::{json, Value};

/// PII^½DD^½ from the ρ rule, every optional table given (so that their keys are enumerated).
const PIIDD: &str = r#"
[plant]
inertia = 1.04e-3
damping = 1.45e-3
transport_delay = 0.0005

[plant.load]
inertia = 0.74e-3
stiffness = 190.0
damping = 0.02

[controller]
law = "piidd"
period = 0.006
torque_limit = 2.0

[controller.tune]
kp = 0.25
ki = 0.005
kd = 0.035
rho = 4.0
criterion = "H"

[controller.filter]
notch = [{ frequency = 40.0, depth = -20.0, width = 10.0 }]
lowpass = 70.0

[trajectory]
accel = 500.0
speed = 100.0
distance = 80.0

[drive]
tpdo_timeout_us = 2000
homing_method = 35

[[drive.sdo]]
index = 0x2000
sub = 1
type = "u8"
value = 3

[safety]
max_accel = 1000.0
min_position = -1000.0
max_position = 1000.0

[rotor]
coulomb = 0.01

[rotor.load]
inertia = 1e-4
stiffness = 50.0
"#;

/// The PID with its gains written out, and the other words of the string settings.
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

[drive]
torque_apply = "next-sync"
polarity = "reversed"
interface = "vcan1"

[daemon]
log_level = "debug"
fault_policy = "this-axis"
"#;

/// PI^λD^μ, its orders written out.
const PLD: &str = r#"
[plant]
inertia = 1.04e-3
damping = 1.45e-3

[controller]
law = "pilambdadmu"
period = 0.006
kp = 0.25
kfi = 0.005
kfd = 0.035
lambda = 0.5
mu = 0.5
"#;

/// PII^½DD^½ with its five gains written out (not derived by the ρ rule): `khi`, `khd`.
const PIIDD_GAINS: &str = r#"
[plant]
inertia = 1.04e-3
damping = 1.45e-3

[controller]
law = "piidd"
period = 0.006
kp = 0.25
ki = 0.005
khi = 0.01
kd = 0.035
khd = 0.02
"#;

/// Two axes; axis b's own tables are filled in by the test, one key at a time.
const TWO: &str = r#"
[plant]
inertia = 1.04e-3
damping = 1.45e-3

[controller]
law = "pid"
period = 0.006
kp = 0.25
ki = 0.005
kd = 0.035

[[axis]]
name = "a"
node_id = 1

[[axis]]
name = "b"
node_id = 2
"#;

fn stable(_: &Gains, _: &Plant, _: &Config) -> GateResult {
    Ok(GateMargins::default())
}

fn dir() -> PathBuf {
    let d = std::env::temp_dir().join(format!("fracaxis-reload-keys-{}", std::process::id()));
    std::fs::create_dir_all(&d).unwrap();
    d
}

fn axes(text: &str, path: &Path) -> Result<Vec<AxisSetup>, String> {
    AxesConfig::parse(text, path)
        .map(|a| a.axes)
        .map_err(|e| e.to_string())
}

/// A table as serde reads it, as JSON: every key the types know.
fn tables(axis: &AxisSetup) -> Value {
    serde_json::to_value(&axis.raw).unwrap()
}

/// `v` without its nulls (TOML has none: a key not set is a key not written).
fn strip(v: &Value) -> Value {
    match v {
        Value::Object(m) => Value::Object(
            m.iter()
                .filter(|(_, v)| !v.is_null())
                .map(|(k, v)| (k.clone(), strip(v)))
                .collect(),
        ),
        Value::Array(a) => Value::Array(a.iter().map(strip).collect()),
        other => other.clone(),
    }
}

fn toml_text(v: &Value) -> String {
    toml::to_string(&strip(v)).unwrap()
}

/// Every leaf key of `v`: (path, value); a list is one key.
fn leaves(v: &Value, path: &mut Vec<String>, out: &mut Vec<(Vec<String>, Value)>) {
    match v {
        Value::Object(m) => {
            for (k, x) in m {
                path.push(k.clone());
                leaves(x, path, out);
                path.pop();
            }
        }
        other => out.push((path.clone(), other.clone())),
    }
}

/// The tables `into` lacks (absent or null) taken from `from`, at every depth.
fn fill(into: &mut Value, from: &Value) {
    if into.is_null() && from.is_object() {
        *into = from.clone();
        return;
    }
    if let (Value::Object(a), Value::Object(b)) = (into, from) {
        for (k, v) in b {
            let mine = a.entry(k.clone()).or_insert(Value::Null);
            if mine.is_null() && v.is_object() || mine.is_object() {
                fill(mine, v);
            }
        }
    }
}

fn get<'a>(v: &'a Value, path: &[String]) -> Option<&'a Value> {
    path.iter().try_fold(v, |v, k| v.get(k))
}

fn set(v: &mut Value, path: &[String], x: Value) {
    let (last, parents) = path.split_last().unwrap();
    let mut at = v;
    for p in parents {
        at = at
            .as_object_mut()
            .unwrap()
            .entry(p.clone())
            .or_insert_with(|| json!({}));
        if at.is_null() {
            *at = json!({});
        }
    }
    at.as_object_mut().unwrap().insert(last.clone(), x);
}

/// Other values to try for a key now `v`; `others` are the values other baselines give it.
fn candidates(v: &Value, others: &[Value]) -> Vec<Value> {
    let mut c: Vec<Value> = others.iter().filter(|o| *o != v).cloned().collect();
    match v {
        Value::Null => c.extend([
            json!(0.5),
            json!(1),
            json!(2),
            json!(35),
            json!(1000),
            json!(-1000),
            json!(5000),
            json!("x"),
        ]),
        Value::Bool(b) => c.push(json!(!b)),
        Value::Number(n) if n.is_u64() || n.is_i64() => {
            let n = n.as_i64().unwrap();
            c.extend([n + 1, n - 1, n * 2, n / 2].map(|x| json!(x)));
        }
        Value::Number(n) => {
            let x = n.as_f64().unwrap();
            // x + 1e-3: a change of a key that is 0 and must stay below a period.
            c.extend(
                [
                    x * 1.1,
                    x * 0.9,
                    x * 2.0,
                    x * 0.5,
                    x + 1.0,
                    x - 1.0,
                    x + 1e-3,
                ]
                .map(|x| json!(x)),
            );
        }
        Value::String(s) => c.push(json!(format!("{s}2"))),
        Value::Array(a) if !a.is_empty() => c.push(json!([])),
        _ => {}
    }
    // A candidate equal to the value (0 × 1.1, 2 as 2.0) is no change.
    let same = |x: &Value| x == v || (x.as_f64().is_some() && x.as_f64() == v.as_f64());
    c.retain(|x| !same(x));
    c
}

/// The line where `text` writes `key` in table `table` ("" for the top level), else that
/// table's header: a plain reading of the lines, independent of the daemon's.
fn line_of(text: &str, table: &str, key: &str) -> Option<usize> {
    let mut current = String::new();
    let mut header = None;
    let whole = if table.is_empty() {
        key.to_string()
    } else {
        format!("{table}.{key}")
    };
    for (i, l) in text.lines().enumerate() {
        let t = l.trim();
        if let Some(h) = t.strip_prefix("[[").and_then(|r| r.strip_suffix("]]")) {
            current = h.trim().to_string();
            if current == whole {
                return Some(i + 1);
            }
        } else if let Some(h) = t.strip_prefix('[').and_then(|r| r.strip_suffix(']')) {
            current = h.trim().to_string();
            if current == whole {
                return Some(i + 1);
            }
            if current == table && header.is_none() {
                header = Some(i + 1);
            }
        } else if current == table && t.split('=').next().map(str::trim) == Some(key) {
            return Some(i + 1);
        }
    }
    header
}

/// The name a reader gives the key: `[controller.tune].kp`, `name`, `[rotor.load]`, `[[drive.sdo]]`.
fn expected_name(path: &[String], was: &Value, now: &Value) -> String {
    let (key, table) = path.split_last().unwrap();
    let tables = |v: &Value| v.as_array().is_some_and(|a| a.iter().any(Value::is_object));
    if tables(was) || tables(now) {
        format!("[[{}]]", path.join("."))
    } else if was.is_object() || now.is_object() {
        format!("[{}]", path.join("."))
    } else if table.is_empty() {
        key.clone()
    } else {
        format!("[{}].{key}", table.join("."))
    }
}

#[derive(Default)]
struct Tally {
    live: Vec<String>,
    refused: Vec<String>,
    invalid: Vec<String>,
}

#[test]
fn every_key_of_every_table_is_applied_live_or_refused_by_name() {
    let d = dir();
    let path = d.join("axis.toml");
    // PII^½DD^½ also by the other criterion, C_L.
    let piidd_l = PIIDD.replace("criterion = \"H\"", "criterion = \"L\"");
    let baselines: Vec<Value> = [PIIDD, PID, PLD, piidd_l.as_str(), PIIDD_GAINS]
        .iter()
        .map(|t| tables(&axes(t, &path).unwrap()[0]))
        .collect();
    let mut tally = Tally::default();
    let mut keys_seen = std::collections::BTreeSet::new();
    for base in &baselines {
        let running_text = toml_text(base);
        let running = axes(&running_text, &path).unwrap();
        let mut all = Vec::new();
        leaves(base, &mut Vec::new(), &mut all);
        for (key, value) in all {
            keys_seen.insert(key.join("."));
            let others: Vec<Value> = baselines
                .iter()
                .filter_map(|b| get(b, &key).cloned())
                .filter(|o| !o.is_null())
                .collect();
            let mut first_error = None;
            let mut changed = None;
            for now in candidates(&value, &others) {
                let mut v = base.clone();
                set(&mut v, &key, now.clone());
                let text = toml_text(&v);
                match axes(&text, &path) {
                    Ok(_) => {
                        changed = Some((now, text));
                        break;
                    }
                    Err(e) => {
                        first_error.get_or_insert(e);
                    }
                }
            }
            let name = key.join(".");
            let Some((now, text)) = changed else {
                // No other value validates: such a file is refused as invalid, naming the key.
                let e = first_error.unwrap_or_default();
                assert!(
                    e.contains(key.last().unwrap().as_str()),
                    "{name}: no valid change, and the refusal does not name it: {e}"
                );
                tally.invalid.push(name);
                continue;
            };
            std::fs::write(&path, &text).unwrap();
            let verdict = review_reload(&running, &path, &stable)
                .unwrap_or_else(|e| panic!("{name} = {now}: the file was refused: {e}"))
                .remove(0);
            match verdict {
                Ok(r) => {
                    let c = &running[0].config.controller;
                    assert_ne!(
                        (r.gains, r.filter),
                        (c.gains, c.filter),
                        "{name} {value} → {now}: passed review but neither the gains nor the filter changed: ignored"
                    );
                    tally.live.push(name);
                }
                Err(ReloadRefusal::NotLive(n)) => {
                    let (k, line) = (n.key, n.line);
                    assert_eq!(k, expected_name(&key, &value, &now), "{name} → {now}");
                    let (leaf, table) = key.split_last().unwrap();
                    assert_eq!(
                        line,
                        line_of(&text, &table.join("."), leaf),
                        "{name}: the line\n{text}"
                    );
                    tally.refused.push(name);
                }
                Err(other) => panic!("{name} → {now}: {other}"),
            }
        }
    }
    // The gains and the filter are live, everything else refused; the issue's instances among
    // the refused.
    for live in [
        "controller.kp",
        "controller.tune.rho",
        "controller.kfd",
        "controller.filter.lowpass",
    ] {
        assert!(
            tally.live.iter().any(|k| k == live),
            "{live}: {:?}",
            tally.live
        );
    }
    for fixed in [
        "daemon.state",
        "daemon.fault_policy",
        "controller.mu",
        "drive.sdo",
        "name",
    ] {
        assert!(
            tally.refused.iter().any(|k| k == fixed),
            "{fixed}: {:?}",
            tally.refused
        );
    }
    // Every key was changed and reviewed in some baseline (a gain of another law cannot be set
    // in this one), but for the few that take no other value a single change can give.
    let reviewed: std::collections::BTreeSet<&String> =
        tally.live.iter().chain(&tally.refused).collect();
    tally.invalid.retain(|k| !reviewed.contains(k));
    tally.invalid.sort();
    tally.invalid.dedup();
    // Every key the configuration types know was reached, and nothing else was.
    let schema = keys::<RawConfig>().unwrap();
    let known: BTreeSet<String> = schema.iter().map(|k| k.dotted()).collect();
    let reached: BTreeSet<String> = reviewed
        .iter()
        .map(|k| k.to_string())
        .chain(tally.invalid.iter().cloned())
        .collect();
    let missed: Vec<String> = schema
        .iter()
        .filter(|k| k.is_leaf() && !reached.contains(&k.dotted()))
        .map(|k| k.dotted())
        .collect();
    assert!(
        missed.is_empty(),
        "keys of the configuration types no baseline reached (give them in one): {missed:?}"
    );
    // Only these keys take no other value that a single change can give: the law (another law
    // needs other gains) and the trajectory's kind (there is one). A table left out in one
    // baseline is no leaf: its keys are reached where another gives it.
    let only_invalid: Vec<&String> = tally
        .invalid
        .iter()
        .filter(|k| schema.iter().any(|s| s.dotted() == **k && s.is_leaf()))
        .collect();
    assert_eq!(
        only_invalid,
        ["controller.law", "trajectory.kind"],
        "keys no change of which was reviewed"
    );
    let strange: Vec<&String> = keys_seen.difference(&known).collect();
    assert!(strange.is_empty(), "not keys of the types: {strange:?}");
    assert!(
        tally.invalid.len() * 10 < keys_seen.len(),
        "too many keys could not be changed: {:?}",
        tally.invalid
    );
    eprintln!(
        "{} keys: {} changes applied live, {} refused by name, {} with no other valid value ({:?})",
        keys_seen.len(),
        tally.live.len(),
        tally.refused.len(),
        tally.invalid.len(),
        tally.invalid
    );

    // [[axis]]: every key an axis table may hold, written in axis b's own table.
    let two: toml::Table = toml::from_str(TWO).unwrap();
    let running_text = toml::to_string(&two).unwrap();
    let running = axes(&running_text, &path).unwrap();
    let b = tables(&running[1]);
    let mut axis_keys = 0;
    let mut axis_seen = BTreeSet::new();
    let mut axis_unchanged = Vec::new();
    for table in AXIS_TABLES {
        // The table's keys as axis b has them, or (a table b has not) as a baseline has them.
        // Nested tables b has not (`[axis.controller.tune]`, `[axis.rotor.load]`) are filled
        // from a baseline that gives them, so that their keys are tried too.
        let mut source = b.get(table).cloned().unwrap_or(Value::Null);
        for base in &baselines {
            if let Some(t) = base.get(table) {
                fill(&mut source, t);
            }
        }
        let mut all = Vec::new();
        leaves(&source, &mut vec![table.to_string()], &mut all);
        for (key, value) in all {
            if key.len() < 2 {
                continue;
            }
            let (t, k) = (key[0].as_str(), key[1].as_str());
            if SHARED_KEYS.contains(&(t, k)) || (t, k) == ("drive", "node_id") {
                continue; // set once for the bus / as the axis' node_id: refused per axis
            }
            let others: Vec<Value> = baselines
                .iter()
                .filter_map(|x| get(x, &key).cloned())
                .filter(|o| !o.is_null())
                .collect();
            let name = key.join(".");
            axis_seen.insert(name.clone());
            let found = candidates(&value, &others).into_iter().find_map(|now| {
                let mut doc = two.clone();
                let axis = doc["axis"].as_array_mut().unwrap()[1]
                    .as_table_mut()
                    .unwrap();
                let mut inner = json!({});
                set(&mut inner, &key[1..], now.clone());
                let sub: toml::Table = toml::Table::try_from(strip(&inner)).ok()?;
                axis.insert(t.to_string(), toml::Value::Table(sub));
                let text = toml::to_string(&doc).unwrap();
                axes(&text, &path).ok().map(|_| (now, text))
            });
            let Some((now, text)) = found else {
                axis_unchanged.push(name);
                continue;
            };
            axis_keys += 1;
            std::fs::write(&path, &text).unwrap();
            let mut v = review_reload(&running, &path, &stable)
                .unwrap_or_else(|e| panic!("[axis.{t}].{k} = {now}: {e}"));
            let vb = v.remove(1);
            let va = v.remove(0);
            let (ca, cb) = (&running[0].config.controller, &running[1].config.controller);
            assert!(
                matches!(&va, Ok(r) if (r.gains, r.filter) == (ca.gains, ca.filter)),
                "[axis.{t}].{k} of axis b changed axis a: {va:?}"
            );
            match vb {
                // A filter written as the one axis b runs (an empty notch list for none) is
                // no change: what is handed must be the file's filter.
                Ok(r) if key.iter().any(|k| k == "filter") => assert_eq!(
                    r.filter,
                    axes(&text, &path).unwrap()[1].config.controller.filter,
                    "[axis.{t}].{k} → {now}: the filter handed is not the file's"
                ),
                Ok(r) => assert_ne!(
                    (r.gains, r.filter),
                    (cb.gains, cb.filter),
                    "[axis.{t}].{k} → {now}: passed review, gains and filter unchanged: ignored"
                ),
                Err(ReloadRefusal::NotLive(n)) => {
                    let (name_b, line) = (n.key, n.line);
                    // A key of a sub-table axis b runs without (filled from a baseline): the
                    // change is that table appearing, refused by the table's name and header.
                    let absent = (2..key.len())
                        .map(|n| &key[..n])
                        .find(|p| get(&b, p).is_none_or(Value::is_null));
                    let (want_name, want_line) = match absent {
                        Some(p) => {
                            let (last, parent) = p.split_last().unwrap();
                            (
                                format!("[{}]", p.join(".")),
                                line_of(&text, &format!("axis.{}", parent.join(".")), last),
                            )
                        }
                        None => (
                            expected_name(&key, &value, &now),
                            line_of(&text, &format!("axis.{t}"), key.last().unwrap()),
                        ),
                    };
                    assert_eq!(name_b, want_name, "{name}");
                    assert_eq!(line, want_line, "[axis.{t}].{k}: the line\n{text}");
                }
                Err(other) => panic!("[axis.{t}].{k} → {now}: {other}"),
            }
        }
    }
    // Every key of every per-axis table was tried in axis b's own table (but the shared ones).
    let per_axis_missed: Vec<String> = schema
        .iter()
        .filter(|k| k.is_leaf() && AXIS_TABLES.contains(&k.path[0]) && k.path.len() >= 2)
        .filter(|k| {
            !SHARED_KEYS.contains(&(k.path[0], k.path[1])) && k.path[..] != ["drive", "node_id"]
        })
        .map(|k| k.dotted())
        .filter(|k| !axis_seen.contains(k))
        .collect();
    assert!(
        per_axis_missed.is_empty(),
        "keys of [[axis]] tables never tried: {per_axis_missed:?}"
    );
    eprintln!(
        "[[axis]]: {axis_keys} keys changed and reviewed, {} with no other value valid for axis b ({axis_unchanged:?})",
        axis_unchanged.len()
    );
    assert!(
        axis_keys > 40,
        "only {axis_keys} keys of [[axis]] tables exercised"
    );
    let _ = std::fs::remove_dir_all(&d);
}
