//! Writing a configuration for new gains: the input file's other tables (plant, trajectory, sim,
//! drive, safety, …) kept, `[controller]`'s law and gains replaced, a `name` for legends.

use std::path::Path;

use fracaxis::config::{Config, GAIN_KEYS};
use fracaxis::control::filter::Width;
use fracaxis::control::{FilterSpec, Gains};

/// `table`'s `[controller]` (made if absent) with its law and gains replaced by `gains`: every
/// gain key any law uses, and the ρ-rule table, removed before the new law's are written.
pub fn set_gains<'t>(
    table: &'t mut toml::Table,
    gains: &Gains,
) -> Result<&'t mut toml::Table, Box<dyn std::error::Error>> {
    let controller = table
        .entry("controller")
        .or_insert_with(|| toml::Value::Table(toml::Table::new()));
    let toml::Value::Table(c) = controller else {
        return Err("[controller] is not a table".into());
    };
    for k in GAIN_KEYS {
        c.remove(k);
    }
    c.insert("law".into(), toml::Value::String(gains.law_name().into()));
    for (k, v) in gains.named() {
        c.insert(k.into(), toml::Value::Float(v));
    }
    Ok(c)
}

/// `source`'s configuration with `[controller]` set to `gains` and the top-level `name`, headed
/// by the comment lines `header`, as TOML text; with `filter` given, `[controller.filter]`
/// replaced by it (each notch's centre, depth and width in Hz or q as configured, the low-pass).
pub fn with_gains_and_filter(
    source: &str,
    gains: &Gains,
    filter: Option<&FilterSpec>,
    name: &str,
    header: &[String],
) -> Result<String, Box<dyn std::error::Error>> {
    let mut table: toml::Table = toml::from_str(source)?;
    table.insert("name".into(), toml::Value::String(name.into()));
    let c = set_gains(&mut table, gains)?;
    if let Some(f) = filter {
        c.remove("filter");
        if !f.is_none() {
            let mut t = toml::Table::new();
            let notches: Vec<toml::Value> = f
                .notches()
                .map(|n| {
                    let mut e = toml::Table::new();
                    e.insert("frequency".into(), toml::Value::Float(n.frequency));
                    e.insert("depth".into(), toml::Value::Float(n.depth_db));
                    match n.width {
                        Width::Hz(w) => e.insert("width".into(), toml::Value::Float(w)),
                        Width::Q(q) => e.insert("q".into(), toml::Value::Float(q)),
                    };
                    toml::Value::Table(e)
                })
                .collect();
            if !notches.is_empty() {
                t.insert("notch".into(), toml::Value::Array(notches));
            }
            if let Some(lp) = f.lowpass() {
                t.insert("lowpass".into(), toml::Value::Float(lp));
            }
            c.insert("filter".into(), toml::Value::Table(t));
        }
    }
    let mut text: String = header.iter().map(|l| format!("# {l}\n")).collect();
    text.push('\n');
    // The top-level keys first (TOML needs them before any table).
    let (plain, tables): (toml::Table, toml::Table) = table
        .into_iter()
        .partition(|(_, v)| !matches!(v, toml::Value::Table(_)));
    text.push_str(&toml::to_string(&plain)?);
    text.push('\n');
    text.push_str(&toml::to_string(&tables)?);
    Ok(text)
}

/// Write `config`'s file with `gains` to `path` and read it back as `sim` would.
pub fn write_with_gains(
    config: &Config,
    gains: &Gains,
    name: &str,
    header: &[String],
    path: &Path,
) -> Result<Config, Box<dyn std::error::Error>> {
    write_with_gains_and_filter(config, gains, None, name, header, path)
}

/// [`write_with_gains`] with `[controller.filter]` replaced by `filter` where given.
pub fn write_with_gains_and_filter(
    config: &Config,
    gains: &Gains,
    filter: Option<&FilterSpec>,
    name: &str,
    header: &[String],
    path: &Path,
) -> Result<Config, Box<dyn std::error::Error>> {
    let source = std::fs::read_to_string(&config.path)
        .map_err(|e| format!("cannot read {}: {e}", config.path.display()))?;
    let text = with_gains_and_filter(&source, gains, filter, name, header)?;
    std::fs::write(path, &text).map_err(|e| format!("cannot write {}: {e}", path.display()))?;
    Ok(Config::load(path)?)
}
