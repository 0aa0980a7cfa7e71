//! Logging setup: `tracing` events to the systemd journal, or as text lines on stderr.
//!
//! Under systemd (`JOURNAL_STREAM` names the device and inode of stderr, so stderr really is the
//! journal's stream) events go to journald natively through `tracing-journald`: each event's
//! fields become journal fields of their own, upper-cased and without prefix (`FAULT_KIND`,
//! `AXIS`, `GAINS`, `CYCLE` …, see `journalctl -u fracaxis -o json`), and the level becomes the
//! entry's `PRIORITY` (error 3, warn 4, info 5, debug 6, trace 7). If journald cannot be reached,
//! or elsewhere, events are text lines on stderr (without a timestamp of their own when
//! `JOURNAL_STREAM` is set, as the journal stamps each line). Colours only when stderr is a
//! terminal. The level is `[daemon].log_level` unless `RUST_LOG` gives directives. Nothing on
//! the real-time thread may log; this is for the services.

use std::io::IsTerminal;

use tracing_subscriber::layer::SubscriberExt;
use tracing_subscriber::util::SubscriberInitExt;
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

/// Whether `journal_stream` (the value of `JOURNAL_STREAM`, "DEVICE:INODE") names the file
/// `stderr` is open on, as systemd.exec(5) asks a service to check before it logs to the journal
/// natively (a service may have redirected its stderr elsewhere).
pub fn stderr_is_journal(journal_stream: &str, stderr: &nix::sys::stat::FileStat) -> bool {
    let Some((dev, ino)) = journal_stream.trim().split_once(':') else {
        return false;
    };
    match (dev.parse::<u64>(), ino.parse::<u64>()) {
        // dev_t and ino_t are u64 here but not on every target.
        #[allow(clippy::unnecessary_cast)]
        (Ok(dev), Ok(ino)) => stderr.st_dev as u64 == dev && stderr.st_ino as u64 == ino,
        _ => false,
    }
}

fn journal_wanted() -> bool {
    let Some(stream) = std::env::var_os("JOURNAL_STREAM") else {
        return false;
    };
    let Ok(stat) = nix::sys::stat::fstat(std::io::stderr()) else {
        return false;
    };
    stderr_is_journal(&stream.to_string_lossy(), &stat)
}

/// Install the subscriber for the process, at `level` (one of
/// [`crate::config::LOG_LEVELS`]) unless `RUST_LOG` says otherwise. Fails if the filter is
/// invalid or a subscriber is already installed.
pub fn init(level: &str) -> Result<(), String> {
    let rust_log = std::env::var("RUST_LOG").ok();
    let filter = filter(level, rust_log.as_deref())?;
    let under_journal = std::env::var_os("JOURNAL_STREAM").is_some();
    if journal_wanted() {
        if let Ok(layer) = tracing_journald::layer() {
            // SYSLOG_IDENTIFIER stays the program's name (fracaxis, virtual-rotor).
            let layer = layer.with_field_prefix(None);
            return tracing_subscriber::registry()
                .with(filter)
                .with(layer)
                .try_init()
                .map_err(|e| format!("cannot install the logger: {e}"));
        }
    }
    let ansi = std::io::stderr().is_terminal();
    let builder = tracing_subscriber::fmt()
        .with_env_filter(filter)
        .with_writer(std::io::stderr)
        .with_ansi(ansi)
        .with_target(false);
    let installed = if under_journal {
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
    fn journal_stream_must_name_stderr_itself() {
        let f = std::fs::File::open("/").unwrap();
        let st = nix::sys::stat::fstat(&f).unwrap();
        let me = format!("{}:{}", st.st_dev, st.st_ino);
        assert!(stderr_is_journal(&me, &st));
        assert!(stderr_is_journal(&format!("{me}\n"), &st));
        assert!(!stderr_is_journal(
            &format!("{}:{}", st.st_dev, st.st_ino + 1),
            &st
        ));
        assert!(!stderr_is_journal("", &st));
        assert!(!stderr_is_journal("8:x", &st));
    }

    #[test]
    fn every_configured_level_is_a_valid_filter() {
        for level in crate::config::LOG_LEVELS {
            assert!(filter(level, None).is_ok(), "{level}");
        }
    }
}
