//! Writing a configuration for new gains: the input file's other tables (plant, trajectory, sim,
//! drive, safety, …) kept, `[controller]`'s law and gains replaced, a `name` for legends.

use std::path::Path;

use fracaxis::config::{Config, GAIN_KEYS};
use fracaxis::control::filter::Width;
use fracaxis::control::{FilterSpec, Gains};

/// `doc`'s table `key` (made if absent, not inline): for writing into it in place.
pub fn table_mut<'d>(
    doc: &'d mut toml_edit::Table,
    key: &str,
) -> Result<&'d mut toml_edit::Table, Box<dyn std::error::Error>> {
    doc.entry(key)
        .or_insert_with(toml_edit::table)
        .as_table_mut()
        .ok_or_else(|| format!("[{key}] is not a table").into())
}

/// `value` written in place of `t[key]` (the key's own comments and position kept), or appended.
pub fn set_value(t: &mut toml_edit::Table, key: &str, value: impl Into<toml_edit::Value>) {
    match t.get_mut(key).and_then(toml_edit::Item::as_value_mut) {
        Some(v) => {
            let decor = v.decor().clone();
            *v = value.into();
            *v.decor_mut() = decor;
        }
        None => {
            t.insert(key, toml_edit::value(value));
        }
    }
}

/// `doc`'s `[controller]` (made if absent) with its law and gains replaced by `gains`: the new
/// law's gains written in place of the old values (their comments kept), every other gain key
/// any law uses, and the ρ-rule table, removed. The rest of the file, comments and layout
/// included, is left as it was.
pub fn set_gains<'d>(
    doc: &'d mut toml_edit::DocumentMut,
    gains: &Gains,
) -> Result<&'d mut toml_edit::Table, Box<dyn std::error::Error>> {
    let c = table_mut(doc.as_table_mut(), "controller")?;
    let named: Vec<(&str, f64)> = gains.named().collect();
    for k in GAIN_KEYS {
        if !named.iter().any(|(n, _)| *n == k) {
            c.remove(k);
        }
    }
    set_value(c, "law", gains.law_name());
    for (k, v) in named {
        set_value(c, k, v);
    }
    Ok(c)
}

/// `header` as comment lines, a blank line, then `doc`.
pub fn headed(header: &[String], doc: &toml_edit::DocumentMut) -> String {
    let mut text: String = header.iter().map(|l| format!("# {l}\n")).collect();
    if !text.is_empty() {
        text.push('\n');
    }
    text.push_str(&doc.to_string());
    text
}

/// `source`'s configuration with `[controller]` set to `gains` and the top-level `name`, headed
/// by the comment lines `header`, as TOML text; with `filter` given, `[controller.filter]`
/// replaced by it (each notch's centre, depth and width in Hz or q as configured, the low-pass).
/// The rest of `source`, its comments included, is kept as written.
pub fn with_gains_and_filter(
    source: &str,
    gains: &Gains,
    filter: Option<&FilterSpec>,
    name: &str,
    header: &[String],
) -> Result<String, Box<dyn std::error::Error>> {
    let mut doc: toml_edit::DocumentMut = source.parse()?;
    set_value(doc.as_table_mut(), "name", name);
    let c = set_gains(&mut doc, gains)?;
    if let Some(f) = filter {
        set_filter(c, f);
    }
    Ok(headed(header, &doc))
}

/// `[controller]` table `c` with its `filter` replaced by `f` (each notch's centre, depth and
/// width in Hz or q as configured, the low-pass; no table for no filter).
pub fn set_filter(c: &mut toml_edit::Table, f: &FilterSpec) {
    c.remove("filter");
    if f.is_none() {
        return;
    }
    let mut t = toml_edit::Table::new();
    let mut notches = toml_edit::ArrayOfTables::new();
    for n in f.notches() {
        let mut e = toml_edit::Table::new();
        e.insert("frequency", toml_edit::value(n.frequency));
        e.insert("depth", toml_edit::value(n.depth_db));
        match n.width {
            Width::Hz(w) => e.insert("width", toml_edit::value(w)),
            Width::Q(q) => e.insert("q", toml_edit::value(q)),
        };
        notches.push(e);
    }
    if !notches.is_empty() {
        t.insert("notch", toml_edit::Item::ArrayOfTables(notches));
    }
    match f.lowpass() {
        Some(lp) => {
            t.insert("lowpass", toml_edit::value(lp));
        }
        // Only [[controller.filter.notch]] tables: no empty [controller.filter] header.
        None => t.set_implicit(true),
    }
    c.insert("filter", toml_edit::Item::Table(t));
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
