//! Helpers shared by the subcommands: loading configurations, output directories, CSV files,
//! and the error type the command line reports.

use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use fracaxis::config::Config;
use fracaxis::control::Gains;

/// Restore SIGPIPE's default action, so that a write to a pipe whose reader has gone (`fracaxis
/// sim … | head`) ends the process quietly (status 141 in a shell), as for any Unix filter, instead
/// of the standard library's "failed printing to stdout" panic. Only for a process that writes to
/// no socket whose peer may hang up: never in the daemon (`fracaxis run`); `ctl` calls it after
/// its exchange with the daemon.
pub fn quiet_on_closed_stdout() {
    use nix::sys::signal::{signal, SigHandler, Signal};
    // SAFETY: SIG_DFL installs no handler; nothing else in this process relies on SIGPIPE.
    let _ = unsafe { signal(Signal::SIGPIPE, SigHandler::SigDfl) };
}

/// A subcommand's failure, shown as `fracaxis: error: …`.
pub type CliResult = Result<(), Box<dyn std::error::Error>>;

/// `--axis NAME`: which axis of a configuration file with `[[axis]]` tables a one-axis tool uses.
#[derive(clap::Args, Debug, Clone, Default)]
pub struct AxisChoice {
    /// In a configuration file with several `[[axis]]` tables, the axis to use, by name (required
    /// for such a file; a file of one axis needs none).
    #[arg(long, value_name = "NAME")]
    pub axis: Option<String>,
}

impl AxisChoice {
    /// The chosen axis of the file at `path` ([`Config::load_axis`]).
    pub fn load(&self, path: &Path) -> Result<Config, fracaxis::config::ConfigError> {
        Config::load_axis(path, self.axis.as_deref())
    }
}

/// Load every configuration named with `--config`, each the axis `axis` chooses.
pub fn load_all(
    paths: &[PathBuf],
    axis: &AxisChoice,
) -> Result<Vec<Config>, Box<dyn std::error::Error>> {
    if paths.is_empty() {
        return Err("give at least one --config FILE (see config/ for the paper's presets)".into());
    }
    Ok(paths
        .iter()
        .map(|p| axis.load(p))
        .collect::<Result<_, _>>()?)
}

/// A short name for a configuration: its file stem.
pub fn name_of(config: &Config) -> String {
    config
        .path
        .file_stem()
        .map(|s| s.to_string_lossy().into_owned())
        .unwrap_or_else(|| "config".into())
}

/// Create `dir` (and parents) for output files.
pub fn ensure_dir(dir: &Path) -> Result<(), Box<dyn std::error::Error>> {
    std::fs::create_dir_all(dir)
        .map_err(|e| format!("cannot create output directory {}: {e}", dir.display()).into())
}

/// Write rows as CSV with a header line.
pub fn write_csv(
    path: &Path,
    header: &[&str],
    rows: impl Iterator<Item = Vec<f64>>,
) -> Result<(), Box<dyn std::error::Error>> {
    let mut text = header.join(",");
    text.push('\n');
    for row in rows {
        let cells: Vec<String> = row.iter().map(|v| format!("{v:.9e}")).collect();
        text.push_str(&cells.join(","));
        text.push('\n');
    }
    std::fs::write(path, text).map_err(|e| format!("cannot write {}: {e}", path.display()).into())
}

/// The gains as a JSON object `{"law": …, "kp": …, …}`.
pub fn gains_json(g: &Gains) -> serde_json::Value {
    let mut map = serde_json::Map::new();
    map.insert("law".into(), g.law_name().into());
    for (k, v) in g.named() {
        map.insert(k.into(), v.into());
    }
    map.into()
}

/// The gains on one line, for people.
pub fn gains_line(g: &Gains) -> String {
    let mut s = format!("{}:", g.law_name());
    for (k, v) in g.named() {
        let _ = write!(s, " {k}={v:.4e}");
    }
    s
}
