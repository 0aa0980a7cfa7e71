//! Several axes on one bus: the `[[axis]]` tables and [`AxesConfig`].
//!
//! One real-time thread drives every axis of a file with one SYNC, so some settings exist once for
//! the bus and others once per axis. How a file is read:
//!
//! - **No `[[axis]]` table**: the file is one axis, exactly as before; [`AxesConfig::axes`] holds one
//!   [`AxisSetup`] named [`SINGLE_AXIS_NAME`] (`"axis"`), whose node ID is `[drive].node_id`.
//! - **`[[axis]]` tables**: each is one axis, with a `name` (required, unique, 1…16 of `a-z 0-9 _ -`
//!   starting with a letter) and a `node_id` (required, unique, 1…127, not `[drive].host_node_id`),
//!   and optional sub-tables [`AXIS_TABLES`]: `[axis.controller]` (with `[axis.controller.tune]`),
//!   `[axis.plant]`, `[axis.drive]`, `[axis.safety]`, `[axis.trajectory]`, `[axis.rotor]`.
//!
//! An axis's configuration is the file's top-level tables with the axis's sub-tables laid over them
//! key by key — at the level of the TOML document, before the one raw → validated pipeline that a
//! single-axis file goes through, so every check and every error of a single-axis file applies to
//! each axis (prefixed `axis "b": `, with the line of the key, in the axis's table or the top-level
//! one it came from). The axis's `node_id` becomes its `[drive].node_id`. The rules of the merge:
//!
//! - A key set in `[axis.T]` replaces the key of `[T]`; every other key of `[T]` is inherited. An
//!   array of tables is one key: an axis's `[[axis.drive.sdo]]` list replaces the top-level
//!   `[[drive.sdo]]` list whole (the lists are not joined).
//! - `[axis.controller]` that names a `law` or has an `[axis.controller.tune]` inherits none of the
//!   top-level gains ([`GAIN_KEYS`]: `kp ki kd khi khd kfi kfd lambda mu` and `[controller.tune]`),
//!   only `period`, `memory` and `torque_limit` (and `law` itself when it names none): an axis can
//!   run another law without a "not a gain of law" error. Otherwise its gain keys replace the
//!   top-level ones one by one (and a top-level `[controller.tune]` is inherited whole).
//!   `[axis.controller.tune]` is always taken whole, never merged with `[controller.tune]`.
//! - Shared, set only at the top level ([`SHARED_KEYS`], [`SHARED_TABLES`]): `[controller].period`
//!   (one RT thread, one SYNC), `[drive].interface`, `host_node_id`, `host_heartbeat_ms`, `lockstep`,
//!   and the tables `[bus]`, `[daemon]`, `[rt]`, `[sim]`. Setting one in an `[axis.*]` table is an
//!   error that names the key and says it is shared. `[drive].node_id` is not written with
//!   `[[axis]]` tables (each axis has its `node_id`), nor as `[axis.drive].node_id`.
//! - Nothing is silently ignored: a top-level key of one of [`AXIS_TABLES`] that no axis inherits
//!   (every axis replaces it, or names its own law) is an error, as an unknown key is.
//! - The top-level `name` (the legend label) is every axis's.
//!
//! [`Config::load`] and [`Config::parse`] read such a file too, for the offline tools: they return
//! the FIRST axis's configuration (all axes are validated). `config/two-axis.toml` is the commented
//! example. The bus load of the cyclic traffic is [`AxesConfig::bus_load`]
//! ([`crate::bus::load`]); loading does not refuse an overloaded bus, the daemon does
//! ([`AxesConfig::check_bus_load`]).
//!
//! No I/O beyond reading the one file; no panics on any input.

use std::borrow::Cow;
use std::collections::HashMap;
use std::ops::Range;

use serde::Deserialize;
use toml::de::{DeTable, DeValue};
use toml::Spanned;

use super::*;
use crate::bus::load::{self, AxisTraffic, BusLoad};

/// The name of the one axis of a file without `[[axis]]` tables.
pub const SINGLE_AXIS_NAME: &str = "axis";

/// The tables an `[[axis]]` may give for itself, laid over the top-level ones key by key.
pub const AXIS_TABLES: [&str; 6] = [
    "controller",
    "plant",
    "drive",
    "safety",
    "trajectory",
    "rotor",
];

/// Tables shared by all axes: only at the top level.
pub const SHARED_TABLES: [&str; 4] = ["bus", "daemon", "rt", "sim"];

/// Keys shared by all axes (table, key): only at the top level.
pub const SHARED_KEYS: [(&str, &str); 5] = [
    ("controller", "period"),
    ("drive", "interface"),
    ("drive", "host_node_id"),
    ("drive", "host_heartbeat_ms"),
    ("drive", "lockstep"),
];

/// The `[controller]` keys that an `[axis.controller]` naming a `law` or with a `tune` table does
/// not inherit.
pub const GAIN_KEYS: [&str; 10] = [
    "kp", "ki", "kd", "khi", "khd", "kfi", "kfd", "lambda", "mu", "tune",
];

/// One axis of the bus.
#[derive(Debug, Clone, PartialEq)]
pub struct AxisSetup {
    /// The `[[axis]]` table's `name` ([`SINGLE_AXIS_NAME`] for a file without `[[axis]]`).
    pub name: String,
    /// The axis's whole validated configuration; `config.drive.node_id` is the axis's `node_id`.
    pub config: Config,
    /// The axis's tables as read (its `[[axis]]` tables merged in, defaults filled): what a
    /// reload compares key by key ([`crate::daemon::reload`]).
    pub raw: RawConfig,
}

/// A configuration file as the daemon reads it: one or several axes on one bus.
#[derive(Debug, Clone, PartialEq)]
pub struct AxesConfig {
    /// Where it was read from.
    pub path: PathBuf,
    /// The axes in the order of the file (never empty when built by [`AxesConfig::parse`]).
    pub axes: Vec<AxisSetup>,
    /// `[bus]`.
    pub bus: BusConfig,
}

impl AxesConfig {
    /// Read, parse and validate a configuration file.
    pub fn load(path: &Path) -> Result<AxesConfig, ConfigError> {
        let source = std::fs::read_to_string(path).map_err(|e| ConfigError {
            path: path.to_owned(),
            line: None,
            message: format!("cannot read: {e}"),
            key: None,
        })?;
        Self::parse(&source, path)
    }

    /// Parse and validate configuration text; `path` names it in errors.
    pub fn parse(source: &str, path: &Path) -> Result<AxesConfig, ConfigError> {
        match DeTable::parse(source) {
            Ok(doc) if doc.get_ref().contains_key("axis") => Multi { source, path }.read(doc),
            // Syntax errors are reported by the single-axis path, as they always were.
            _ => Self::single(source, path),
        }
    }

    /// One axis (a file without `[[axis]]` tables, or with one).
    pub fn is_single(&self) -> bool {
        self.axes.len() == 1
    }

    /// The axis of that name.
    pub fn axis(&self, name: &str) -> Option<&AxisSetup> {
        self.axes.iter().find(|a| a.name == name)
    }

    /// The one axis a tool that works on one axis should use: the file's only axis, or the one
    /// named `name`. A file of several axes without a name, and a name the file does not have,
    /// are errors that list the axes — never a silent choice of the first.
    pub fn select(self, name: Option<&str>) -> Result<Config, ConfigError> {
        let names = || {
            self.axes
                .iter()
                .map(|a| a.name.as_str())
                .collect::<Vec<_>>()
                .join(", ")
        };
        let fail = |message: String| ConfigError {
            path: self.path.clone(),
            line: None,
            message,
            key: None,
        };
        let index = match name {
            None if self.axes.len() == 1 => 0,
            None => {
                return Err(fail(format!(
                    "{} axes ({}): name the one to use with --axis NAME",
                    self.axes.len(),
                    names()
                )))
            }
            Some(n) => match self.axes.iter().position(|a| a.name == n) {
                Some(i) => i,
                None if self.is_single() && self.axes[0].name == SINGLE_AXIS_NAME => {
                    return Err(fail(format!(
                        "no [[axis]] tables, so no axis {n:?}: leave --axis out for this file"
                    )))
                }
                None => return Err(fail(format!("no axis {n:?}; the axes are {}", names()))),
            },
        };
        Ok(self
            .axes
            .into_iter()
            .nth(index)
            .expect("index found above")
            .config)
    }

    /// The worst-case load of the cyclic traffic on the bus: per period one SYNC, each axis's
    /// TPDO1, TPDO2 where `[drive].feedback` maps it, and RPDO1, and the heartbeats of the host
    /// and of every drive.
    pub fn bus_load(&self) -> BusLoad {
        let traffic: Vec<AxisTraffic> = self
            .axes
            .iter()
            .map(|a| {
                let d = &a.config.drive;
                AxisTraffic::cia402(Some(f64::from(d.heartbeat_ms) * 1e-3), d.feedback)
            })
            .collect();
        let (period, host) = match self.axes.first() {
            Some(a) => (
                a.config.controller.period,
                Some(f64::from(a.config.drive.host_heartbeat_ms) * 1e-3),
            ),
            None => (0.0, None),
        };
        load::bus_load(period, self.bus.bitrate, host, &traffic, self.bus.max_load)
    }

    /// [`AxesConfig::bus_load`], refused above `[bus].max_load` with the figures.
    pub fn check_bus_load(&self) -> Result<BusLoad, ConfigError> {
        let figure = self.bus_load();
        figure.check().map_err(|e| ConfigError {
            path: self.path.clone(),
            line: None,
            message: e.to_string(),
            key: None,
        })?;
        Ok(figure)
    }

    fn single(source: &str, path: &Path) -> Result<AxesConfig, ConfigError> {
        let raw: RawConfig = toml::from_str(source).map_err(|e| ConfigError {
            path: path.to_owned(),
            line: e.span().map(|s| line_of(source, s.start)),
            message: super::raw::name_key(source, e.span(), e.message()),
            key: None,
        })?;
        let (config, bus) = Config::validate(raw.clone(), source, path, None)?;
        Ok(AxesConfig {
            path: path.to_owned(),
            axes: vec![AxisSetup {
                name: SINGLE_AXIS_NAME.into(),
                config,
                raw,
            }],
            bus,
        })
    }
}

/// The 1-based line of byte `offset` of `source`.
fn line_of(source: &str, offset: usize) -> usize {
    let end = offset.min(source.len());
    source.as_bytes()[..end]
        .iter()
        .filter(|&&b| b == b'\n')
        .count()
        + 1
}

/// Where one axis's merged keys were written: what [`Config::validate`] points its errors at.
#[derive(Debug, Default)]
pub(super) struct KeyLines {
    /// (table, key) → line; the table of `[controller.tune]` is "controller.tune".
    keys: HashMap<(String, String), usize>,
    /// table → the line of its header (the axis's own where it has one).
    headers: HashMap<String, usize>,
    /// The `[[axis]]` header.
    axis: Option<usize>,
}

impl KeyLines {
    /// The key's line, else its table's header, else the axis's header.
    pub(super) fn line(&self, section: &str, key: &str) -> Option<usize> {
        self.keys
            .get(&(section.to_string(), key.to_string()))
            .or_else(|| self.headers.get(section))
            .copied()
            .or(self.axis)
    }
}

/// `name` and `node_id` of an `[[axis]]`.
#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct AxisHead {
    name: Spanned<String>,
    node_id: Spanned<i64>,
}

/// Is `name` an axis name: 1…16 of `a-z 0-9 _ -`, starting with a letter?
fn valid_name(name: &str) -> bool {
    let b = name.as_bytes();
    (1..=16).contains(&b.len())
        && b[0].is_ascii_lowercase()
        && b.iter()
            .all(|c| c.is_ascii_lowercase() || c.is_ascii_digit() || matches!(c, b'_' | b'-'))
}

/// The reading of a file with `[[axis]]` tables.
struct Multi<'a> {
    source: &'a str,
    path: &'a Path,
}

impl<'i> Multi<'i> {
    fn line(&self, span: Range<usize>) -> Option<usize> {
        Some(line_of(self.source, span.start))
    }

    fn fail(&self, line: Option<usize>, message: String) -> ConfigError {
        ConfigError {
            path: self.path.to_owned(),
            line,
            message,
            key: None,
        }
    }

    fn read(&self, doc: Spanned<DeTable<'i>>) -> Result<AxesConfig, ConfigError> {
        let span = doc.span();
        let mut top = doc.into_inner();
        let Some((axis_key, axis_value)) = top.remove_entry("axis") else {
            return AxesConfig::single(self.source, self.path);
        };
        let items = match axis_value.into_inner() {
            DeValue::Array(items) => items,
            DeValue::Table(_) => {
                return Err(self.fail(
                    self.line(axis_key.span()),
                    "[axis] must be written [[axis]]: an array of tables, one per axis".into(),
                ))
            }
            other => {
                return Err(self.fail(
                    self.line(axis_key.span()),
                    format!(
                        "axis must be [[axis]] tables, one per axis, got a {}",
                        other.type_str()
                    ),
                ))
            }
        };
        if items.is_empty() {
            return Err(self.fail(
                self.line(axis_key.span()),
                "axis is empty: give one [[axis]] table per axis, or none for one axis".into(),
            ));
        }
        if let Some((key, _)) = top
            .get("drive")
            .and_then(|d| d.get_ref().as_table())
            .and_then(|d| d.get_key_value("node_id"))
        {
            return Err(self.fail(
                self.line(key.span()),
                "[drive].node_id is not used with [[axis]] tables: each [[axis]] gives its own node_id"
                    .into(),
            ));
        }

        // The top-level keys of the axis tables that no axis has inherited yet, with their lines.
        let mut unused: Vec<(String, String, Option<usize>)> = Vec::new();
        for (table, value) in top.iter() {
            if let (true, Some(t)) = (
                AXIS_TABLES.contains(&table.get_ref().as_ref()),
                value.get_ref().as_table(),
            ) {
                for (key, _) in t.iter() {
                    unused.push((
                        table.get_ref().to_string(),
                        key.get_ref().to_string(),
                        self.line(key.span()),
                    ));
                }
            }
        }

        let mut axes: Vec<AxisSetup> = Vec::new();
        let mut ids: Vec<(u8, String)> = Vec::new();
        let mut bus = None;
        for (index, item) in items.iter().enumerate() {
            let (setup, bus_config, inherited) = self.axis(index, item, &top, span.clone())?;
            if let Some(other) = axes.iter().find(|a| a.name == setup.name) {
                return Err(self.fail(
                    self.axis_line(index, item, "name"),
                    format!(
                        "axis \"{}\" is named twice ([[axis]] #{} and #{}): axis names must be unique",
                        other.name,
                        axes.iter().position(|a| a.name == other.name).unwrap_or(0) + 1,
                        index + 1
                    ),
                ));
            }
            let node_id = setup.config.drive.node_id;
            if let Some((_, other)) = ids.iter().find(|(id, _)| *id == node_id) {
                return Err(self.fail(
                    self.axis_line(index, item, "node_id"),
                    format!(
                        "axis \"{}\": node_id {node_id} is already axis \"{other}\"'s: each drive on the bus needs its own node ID",
                        setup.name
                    ),
                ));
            }
            unused.retain(|(t, k, _)| !inherited.iter().any(|(it, ik)| it == t && ik == k));
            ids.push((node_id, setup.name.clone()));
            axes.push(setup);
            bus.get_or_insert(bus_config);
        }
        if let Some((table, key, line)) = unused.into_iter().min_by_key(|(_, _, l)| *l) {
            let why = if table == "controller" && GAIN_KEYS.contains(&key.as_str()) {
                "every [[axis]] sets it or names its own law or [axis.controller.tune]"
            } else {
                "every [[axis]] sets its own"
            };
            let shown = if key == "tune" {
                "[controller.tune]".to_string()
            } else {
                format!("[{table}].{key}")
            };
            return Err(self.fail(
                line,
                format!("{shown} is inherited by no axis ({why}): remove it"),
            ));
        }
        Ok(AxesConfig {
            path: self.path.to_owned(),
            axes,
            bus: bus.unwrap_or(BusConfig {
                bitrate: 1_000_000,
                max_load: 0.70,
            }),
        })
    }

    /// The line of `key` in the `index`-th `[[axis]]`, else of its header.
    fn axis_line(&self, index: usize, item: &Spanned<DeValue<'i>>, key: &str) -> Option<usize> {
        item.get_ref()
            .as_table()
            .and_then(|t| t.get_key_value(key))
            .map(|(k, _)| line_of(self.source, k.span().start))
            .or_else(|| self.header_line(index, item))
    }

    /// The line of the `index`-th `[[axis]]` header.
    fn header_line(&self, index: usize, item: &Spanned<DeValue<'i>>) -> Option<usize> {
        self.source
            .lines()
            .enumerate()
            .filter(|(_, l)| {
                l.trim_start()
                    .strip_prefix("[[")
                    .and_then(|r| r.split("]]").next())
                    .map(str::trim)
                    == Some("axis")
            })
            .nth(index)
            .map(|(i, _)| i + 1)
            .or_else(|| self.line(item.span()))
    }

    /// One `[[axis]]`: its checks, its merge over `top`, its validation. Also gives the top-level
    /// keys of axis tables that this axis inherits.
    #[allow(clippy::type_complexity)]
    fn axis(
        &self,
        index: usize,
        item: &Spanned<DeValue<'i>>,
        top: &DeTable<'i>,
        doc_span: Range<usize>,
    ) -> Result<(AxisSetup, BusConfig, Vec<(String, String)>), ConfigError> {
        let header = self.header_line(index, item);
        let ordinal = format!("[[axis]] #{}", index + 1);
        let Some(table) = item.get_ref().as_table() else {
            return Err(self.fail(
                header,
                format!(
                    "{ordinal} must be a table, got a {}",
                    item.get_ref().type_str()
                ),
            ));
        };

        // name and node_id
        let mut head = DeTable::new();
        // Where the values given are: an error inside one is that value's; any other (a key
        // missing) is the table's, reported at its header.
        let mut given: Vec<Range<usize>> = Vec::new();
        for key in ["name", "node_id"] {
            if let Some((k, v)) = table.get_key_value(key) {
                given.push(k.span().start..v.span().end);
                head.insert(k.clone(), v.clone());
            }
        }
        let head = AxisHead::deserialize(toml::de::Deserializer::from(Spanned::new(
            item.span(),
            head,
        )))
        .map_err(|e| {
            let line = match e.span() {
                Some(s) if given.iter().any(|g| g.start <= s.start && s.end <= g.end) => {
                    Some(line_of(self.source, s.start))
                }
                _ => header,
            };
            self.fail(line, format!("{ordinal}: {}", e.message()))
        })?;
        let name = head.name.get_ref().clone();
        if !valid_name(&name) {
            return Err(self.fail(
                self.line(head.name.span()),
                format!(
                    "{ordinal}: name must be 1…16 of a-z, 0-9, _ and -, starting with a letter, got {name:?}"
                ),
            ));
        }
        let node_line = self.line(head.node_id.span());
        let node_id = match u8::try_from(*head.node_id.get_ref()) {
            Ok(id) if (1..=127).contains(&id) => id,
            _ => {
                return Err(self.fail(
                    node_line,
                    format!(
                        "axis \"{name}\": node_id must be a CANopen node ID 1…127, got {}",
                        head.node_id.get_ref()
                    ),
                ))
            }
        };

        // Its tables: only the per-axis ones, without shared keys.
        for (key, value) in table.iter() {
            let k = key.get_ref().as_ref();
            if k == "name" || k == "node_id" {
                continue;
            }
            if SHARED_TABLES.contains(&k) {
                return Err(self.fail(
                    self.line(key.span()),
                    format!(
                        "axis \"{name}\": [axis.{k}] cannot be set per axis: [{k}] is shared by all axes on the bus; set it once, at the top level"
                    ),
                ));
            }
            if !AXIS_TABLES.contains(&k) {
                return Err(self.fail(
                    self.line(key.span()),
                    format!(
                        "axis \"{name}\": unknown key `{k}` in [[axis]]: it takes name, node_id and the tables {}",
                        AXIS_TABLES.map(|t| format!("[axis.{t}]")).join(", ")
                    ),
                ));
            }
            let Some(sub) = value.get_ref().as_table() else {
                return Err(self.fail(
                    self.line(key.span()),
                    format!(
                        "axis \"{name}\": [axis.{k}] must be a table, got a {}",
                        value.get_ref().type_str()
                    ),
                ));
            };
            for (sk, _) in sub.iter() {
                let s = sk.get_ref().as_ref();
                if SHARED_KEYS.contains(&(k, s)) {
                    return Err(self.fail(
                        self.line(sk.span()),
                        format!(
                            "axis \"{name}\": [axis.{k}].{s} cannot be set per axis: [{k}].{s} is shared by all axes on the bus (one RT thread, one SYNC); set it once, in [{k}]"
                        ),
                    ));
                }
                if k == "drive" && s == "node_id" {
                    return Err(self.fail(
                        self.line(sk.span()),
                        format!(
                            "axis \"{name}\": the drive's node ID is the axis's node_id, in its [[axis]] table, not [axis.drive].node_id"
                        ),
                    ));
                }
            }
        }

        // The merge.
        let mut merged = top.clone();
        let mut lines = KeyLines {
            axis: header,
            ..KeyLines::default()
        };
        for (key, value) in top.iter() {
            if let Some(t) = value.get_ref().as_table() {
                lines.headers.insert(
                    key.get_ref().to_string(),
                    line_of(self.source, value.span().start),
                );
                if let Some(tune) = t.get("tune").filter(|v| v.get_ref().is_table()) {
                    lines.headers.insert(
                        format!("{}.tune", key.get_ref()),
                        line_of(self.source, tune.span().start),
                    );
                }
            }
        }
        let mut skipped: Vec<&str> = Vec::new();
        let mut overridden: Vec<(String, String)> = Vec::new();
        for (key, value) in table.iter() {
            let k = key.get_ref().as_ref();
            let Some(sub) = value.get_ref().as_table() else {
                continue; // name, node_id
            };
            lines
                .headers
                .insert(k.to_string(), line_of(self.source, value.span().start));
            if let Some(tune) = sub.get("tune").filter(|v| v.get_ref().is_table()) {
                lines
                    .headers
                    .insert(format!("{k}.tune"), line_of(self.source, tune.span().start));
            }
            match merged.get_mut(k).map(|v| v.get_mut()) {
                Some(DeValue::Table(base)) => {
                    if k == "controller" && (sub.contains_key("law") || sub.contains_key("tune")) {
                        for g in GAIN_KEYS {
                            if base.remove(g).is_some() {
                                skipped.push(g);
                            }
                        }
                    }
                    for (sk, sv) in sub.iter() {
                        overridden.push((k.to_string(), sk.get_ref().to_string()));
                        // Removed first: `insert` would keep the top-level key, and its line.
                        base.remove(sk.get_ref().as_ref());
                        base.insert(sk.clone(), sv.clone());
                    }
                }
                // A top-level value that is not a table: left for the deserializer to refuse.
                Some(_) => {}
                None => {
                    merged.insert(key.clone(), value.clone());
                }
            }
        }
        if let Some((k, v)) = table.get_key_value("node_id") {
            match merged.get_mut("drive").map(|d| d.get_mut()) {
                Some(DeValue::Table(drive)) => {
                    drive.remove("node_id");
                    drive.insert(k.clone(), v.clone());
                }
                Some(_) => {}
                None => {
                    let mut drive = DeTable::new();
                    drive.insert(k.clone(), v.clone());
                    merged.insert(
                        Spanned::new(item.span(), Cow::Borrowed("drive")),
                        Spanned::new(item.span(), DeValue::Table(drive)),
                    );
                }
            }
        }
        for (table_key, value) in merged.iter() {
            let Some(t) = value.get_ref().as_table() else {
                continue;
            };
            for (key, v) in t.iter() {
                lines.keys.insert(
                    (table_key.get_ref().to_string(), key.get_ref().to_string()),
                    line_of(self.source, key.span().start),
                );
                if let Some(inner) = v.get_ref().as_table() {
                    for (ik, _) in inner.iter() {
                        lines.keys.insert(
                            (
                                format!("{}.{}", table_key.get_ref(), key.get_ref()),
                                ik.get_ref().to_string(),
                            ),
                            line_of(self.source, ik.span().start),
                        );
                    }
                }
            }
        }
        let mut inherited: Vec<(String, String)> = Vec::new();
        for (table_key, value) in top.iter() {
            let t = table_key.get_ref().as_ref();
            let Some(tab) = value.get_ref().as_table() else {
                continue;
            };
            for (key, _) in tab.iter() {
                let k = key.get_ref().to_string();
                let replaced = overridden.iter().any(|(ot, ok)| ot == t && *ok == k)
                    || (t == "controller" && skipped.contains(&k.as_str()));
                if !replaced {
                    inherited.push((t.to_string(), k));
                }
            }
        }

        // An error about a shared value is the file's, not the axis's: no prefix.
        let prefix = |e: ConfigError| {
            let shared = e.key.as_ref().is_some_and(|k| {
                SHARED_TABLES.contains(&k.table.as_str())
                    || SHARED_KEYS.iter().any(|&(t, key)| k.is(t, key))
            });
            if shared {
                e
            } else {
                ConfigError {
                    message: format!("axis \"{name}\": {}", e.message),
                    ..e
                }
            }
        };
        let raw =
            RawConfig::deserialize(toml::de::Deserializer::from(Spanned::new(doc_span, merged)))
                .map_err(|e| {
                    self.fail(
                        e.span().map(|s| line_of(self.source, s.start)).or(header),
                        format!(
                            "axis \"{name}\": {}",
                            super::raw::name_key(self.source, e.span(), e.message())
                        ),
                    )
                })?;
        if raw.drive.host_node_id == node_id {
            return Err(self.fail(
                node_line,
                format!(
                    "axis \"{name}\": node_id {node_id} is the host's ([drive].host_node_id): the host needs its own node ID on the bus"
                ),
            ));
        }
        let (config, bus) =
            Config::validate(raw.clone(), self.source, self.path, Some(&lines)).map_err(|e| {
                let mut e = prefix(e);
                // A gain not inherited and not given by the axis is missing: the only error
                // that can be about such a key is that its law requires it.
                let about_skipped = e.key.as_ref().is_some_and(|k| {
                    k.table == "controller"
                        && skipped.contains(&k.key.as_str())
                        && !overridden.iter().any(|(t, g)| t == "controller" && *g == k.key)
                });
                if about_skipped {
                    e.message.push_str(
                        " (an [axis.controller] that names a law or has an [axis.controller.tune] inherits no gains from [controller])",
                    );
                }
                e
            })?;
        Ok((AxisSetup { name, config, raw }, bus, inherited))
    }
}

/// The lists above are held to the types they name: a table or key added to the raw types, or a
/// gain to a law, without its place here fails these.
#[cfg(test)]
mod lists {
    use std::collections::BTreeSet;

    use super::*;
    use crate::config::schema::{keys, KeyKind};
    use crate::control::{Gains, PiLambdaDMuGains, PidGains, PiiddGains};

    #[test]
    fn the_axis_and_the_shared_tables_are_every_table_of_the_file_each_once() {
        let all = keys::<RawConfig>().unwrap();
        let tables: BTreeSet<&str> = all
            .iter()
            .filter(|k| k.path.len() == 1 && k.kind == KeyKind::Table)
            .map(|k| k.path[0])
            .collect();
        let axis: BTreeSet<&str> = AXIS_TABLES.into_iter().collect();
        let shared: BTreeSet<&str> = SHARED_TABLES.into_iter().collect();
        assert_eq!(
            axis.len(),
            AXIS_TABLES.len(),
            "a table twice in AXIS_TABLES"
        );
        assert_eq!(
            shared.len(),
            SHARED_TABLES.len(),
            "a table twice in SHARED_TABLES"
        );
        assert!(
            axis.is_disjoint(&shared),
            "{:?}",
            axis.intersection(&shared)
        );
        assert_eq!(&axis | &shared, tables);
        // The shared keys are keys (not tables) of the per-axis tables.
        for (t, k) in SHARED_KEYS {
            assert!(AXIS_TABLES.contains(&t), "{t}");
            assert!(
                all.iter().any(|x| x.path == [t, k] && x.is_leaf()),
                "[{t}].{k} is no key of the file"
            );
        }
    }

    /// One gain set of every law.
    fn every_law() -> [Gains; 3] {
        let every = [
            Gains::Pid(PidGains {
                kp: 1.0,
                ki: 2.0,
                kd: 3.0,
            }),
            Gains::PiLambdaDMu(PiLambdaDMuGains {
                kp: 1.0,
                kfi: 2.0,
                kfd: 3.0,
                lambda: 0.5,
                mu: 0.25,
            }),
            Gains::Piidd(PiiddGains {
                kp: 1.0,
                ki: 2.0,
                khi: 3.0,
                kd: 4.0,
                khd: 5.0,
            }),
        ];
        // A law added to `Gains` stops this match compiling: add one of its gain sets above.
        for g in &every {
            match g {
                Gains::Pid(_) | Gains::PiLambdaDMu(_) | Gains::Piidd(_) => {}
            }
        }
        every
    }

    #[test]
    fn the_gain_keys_are_the_keys_of_every_law_and_the_tune_table() {
        let every = every_law();
        let mut used: BTreeSet<&str> = every
            .iter()
            .flat_map(|g| g.named().map(|(k, _)| k))
            .collect();
        // `[controller.tune]`: the table the ρ rule derives the gains from.
        let controller = keys::<RawController>().unwrap();
        assert!(controller
            .iter()
            .any(|k| k.path == ["tune"] && k.kind == KeyKind::Table));
        used.insert("tune");
        let listed: BTreeSet<&str> = GAIN_KEYS.into_iter().collect();
        assert_eq!(listed.len(), GAIN_KEYS.len(), "a key twice in GAIN_KEYS");
        assert_eq!(listed, used);
        // Each a key of [controller] as the file writes it.
        for g in GAIN_KEYS {
            assert!(controller.iter().any(|k| k.path == [g]), "{g}");
        }
    }

    /// `[controller]` as the validation reads it agrees with the laws' own names: each law
    /// takes exactly the gains [`Gains::named`] gives it (one more is refused by its key, one
    /// fewer is missing by its key), and the refusal of an unknown law names every law.
    #[test]
    fn each_law_takes_exactly_the_gains_it_names() {
        let path = Path::new("gains.toml");
        let file = |law: &str, gains: &[(&str, f64)]| {
            let mut s = format!("[controller]\nlaw = \"{law}\"\nperiod = 0.006\n");
            for (k, v) in gains {
                s.push_str(&format!("{k} = {v:?}\n"));
            }
            s
        };
        let refused_by = |text: String, key: &str| {
            let e = Config::parse(&text, path).unwrap_err();
            assert!(
                e.key.as_ref().is_some_and(|k| k.is("controller", key)),
                "{e}\n{text}"
            );
        };
        for g in every_law() {
            let law = g.law_name();
            let named: Vec<(&str, f64)> = g.named().collect();
            let read = Config::parse(&file(law, &named), path).unwrap();
            assert_eq!(read.controller.gains, g);
            for key in GAIN_KEYS.into_iter().filter(|k| *k != "tune") {
                if named.iter().any(|(n, _)| *n == key) {
                    let fewer: Vec<_> = named.iter().filter(|(n, _)| *n != key).copied().collect();
                    refused_by(file(law, &fewer), key);
                } else {
                    let mut more = named.clone();
                    more.push((key, 0.5));
                    refused_by(file(law, &more), key);
                }
            }
        }
        let e = Config::parse(&file("nope", &[]), path).unwrap_err();
        assert!(
            e.key.as_ref().is_some_and(|k| k.is("controller", "law")),
            "{e}"
        );
        for g in every_law() {
            assert!(e.message.contains(&format!("\"{}\"", g.law_name())), "{e}");
        }
    }
}
