//! Logging setup: `tracing` events as text lines on stderr.
//!
//! Under systemd, stderr goes to the journal, which stamps each line itself: when
//! `JOURNAL_STREAM` is set the lines carry no timestamp of their own. Colours only when stderr is
//! a terminal. The level is `[daemon].log_level` unless `RUST_LOG` gives directives. Nothing on
//! the real-time thread may log; this is for the services.

use std::io::IsTerminal;

use tracing_subscriber::EnvFilter;

/// The filter: `RUST_LOG`'s directives if given (and not blank), else `level`.
pub fn filter(level: &str, rust_log: Option<&str>) -> Result<EnvFilter, String> {
    match rust_log.map(str::trim).filter(|s| !s.is_empty()) {
        Some(directives) => EnvFilter::try_new(directives)
            .map_err(|e| format!("RUST_LOG={directives:?} is not a valid filter: {e}")),
        None => {
            EnvFilter::try_new(level).map_err(|e| format!("log level {level:?} is not valid: {e}"))
        }
    }
}

/// Install the subscriber for the process, at `level` (one of
/// [`crate::config::LOG_LEVELS`]) unless `RUST_LOG` says otherwise. Fails if the filter is
/// invalid or a subscriber is already installed.
pub fn init(level: &str) -> Result<(), String> {
    let rust_log = std::env::var("RUST_LOG").ok();
    let filter = filter(level, rust_log.as_deref())?;
    let ansi = std::io::stderr().is_terminal();
    let builder = tracing_subscriber::fmt()
        .with_env_filter(filter)
        .with_writer(std::io::stderr)
        .with_ansi(ansi)
        .with_target(false);
    let installed = if std::env::var_os("JOURNAL_STREAM").is_some() {
        builder.without_time().try_init()
    } else {
        builder.try_init()
    };
    installed.map_err(|e| format!("cannot install the logger: {e}"))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rust_log_overrides_the_configured_level() {
        assert_eq!(filter("info", None).unwrap().to_string(), "info");
        assert_eq!(filter("warn", Some("  ")).unwrap().to_string(), "warn");
        assert_eq!(
            filter("info", Some("fracaxis=debug")).unwrap().to_string(),
            "fracaxis=debug"
        );
        let e = filter("info", Some("fracaxis=loud")).unwrap_err();
        assert!(e.contains("RUST_LOG"), "{e}");
    }

    #[test]
    fn every_configured_level_is_a_valid_filter() {
        for level in crate::config::LOG_LEVELS {
            assert!(filter(level, None).is_ok(), "{level}");
        }
    }
}
