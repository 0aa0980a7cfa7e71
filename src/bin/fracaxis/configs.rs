//! Writing a configuration for new gains: the input file's other tables (plant, trajectory, sim,
//! drive, safety, …) kept, `[controller]`'s law and gains replaced, a `name` for legends.

use std::path::Path;

use fracaxis::config::{Config, GAIN_KEYS};
use fracaxis::control::Gains;

/// `source`'s configuration with `[controller]` set to `gains` and the top-level `name`, headed
/// by the comment lines `header`, as TOML text.
pub fn with_gains(
    source: &str,
    gains: &Gains,
    name: &str,
    header: &[String],
) -> Result<String, Box<dyn std::error::Error>> {
    let mut table: toml::Table = toml::from_str(source)?;
    table.insert("name".into(), toml::Value::String(name.into()));
    let controller = table
        .entry("controller")
        .or_insert_with(|| toml::Value::Table(toml::Table::new()));
    let toml::Value::Table(c) = controller else {
        return Err("[controller] is not a table".into());
    };
    // Every gain key any law uses, and the ρ-rule table: removed before the new law's are written.
    for k in GAIN_KEYS {
        c.remove(k);
    }
    c.insert("law".into(), toml::Value::String(gains.law_name().into()));
    for (k, v) in gains.named() {
        c.insert(k.into(), toml::Value::Float(v));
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
    let source = std::fs::read_to_string(&config.path)
        .map_err(|e| format!("cannot read {}: {e}", config.path.display()))?;
    let text = with_gains(&source, gains, name, header)?;
    std::fs::write(path, &text).map_err(|e| format!("cannot write {}: {e}", path.display()))?;
    Ok(Config::load(path)?)
}
