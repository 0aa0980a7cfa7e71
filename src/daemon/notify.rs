//! systemd notification: readiness, reload, stop and status messages, and the watchdog.
//!
//! A thin wrapper over `sd_notify`. Without `NOTIFY_SOCKET` (not started by systemd) every
//! message is a no-op, noted once at debug level. The watchdog pings at half the interval systemd
//! asks for (`WATCHDOG_USEC`) and only while the axis's cycle counter advances: a stalled
//! real-time loop stops the pings, and systemd restarts the service. The services thread being
//! alive is not evidence that the loop is.

use std::io;
use std::sync::Arc;
use std::time::Duration;

use sd_notify::NotifyState;
use tokio::task::JoinHandle;

use crate::axis::service::Axis;

/// Sends state changes to the service manager, or nothing when there is none.
#[derive(Debug, Clone, Copy)]
pub struct Notifier {
    enabled: bool,
}

impl Notifier {
    /// A notifier for the service manager named by `NOTIFY_SOCKET`, if any.
    pub fn from_env() -> Self {
        let enabled = std::env::var_os("NOTIFY_SOCKET").is_some();
        if !enabled {
            tracing::debug!(
                "NOTIFY_SOCKET is not set: not under systemd, notifications are no-ops"
            );
        }
        Self { enabled }
    }

    /// Whether messages go anywhere.
    pub fn enabled(&self) -> bool {
        self.enabled
    }

    fn send(&self, states: &[NotifyState]) -> io::Result<()> {
        if self.enabled {
            sd_notify::notify(states)
        } else {
            Ok(())
        }
    }

    /// `READY=1`: start-up is complete (the loop runs and the socket listens).
    pub fn ready(&self) -> io::Result<()> {
        self.send(&[NotifyState::Ready])
    }

    /// `RELOADING=1` with `MONOTONIC_USEC`, as `Type=notify-reload` requires; follow with
    /// [`Notifier::ready`] when the reload is done, whatever its outcome.
    pub fn reloading(&self) -> io::Result<()> {
        if !self.enabled {
            return Ok(());
        }
        self.send(&[NotifyState::Reloading, NotifyState::monotonic_usec_now()?])
    }

    /// `STOPPING=1`: shutdown has begun.
    pub fn stopping(&self) -> io::Result<()> {
        self.send(&[NotifyState::Stopping])
    }

    /// `STATUS=…`, one line shown by `systemctl status` (newlines become spaces).
    pub fn status(&self, text: &str) -> io::Result<()> {
        let line = text.replace(['\n', '\r'], " ");
        self.send(&[NotifyState::Status(&line)])
    }

    /// `WATCHDOG=1`: one keep-alive ping.
    pub fn watchdog(&self) -> io::Result<()> {
        self.send(&[NotifyState::Watchdog])
    }
}

/// The watchdog interval systemd asks for (`WATCHDOG_USEC`, for this process), if any.
pub fn watchdog_interval() -> Option<Duration> {
    sd_notify::watchdog_enabled().filter(|d| !d.is_zero())
}

/// Decides, one observation of the cycle counter at a time, whether a ping is deserved: only when
/// the counter moved since the previous observation.
#[derive(Debug, Clone, Copy, Default)]
pub struct WatchdogGate {
    last: Option<u64>,
}

impl WatchdogGate {
    /// Record `progressed`; true when it differs from the previous observation (the first one
    /// only sets the baseline).
    pub fn observe(&mut self, progressed: u64) -> bool {
        let advanced = self.last.is_some_and(|last| last != progressed);
        self.last = Some(progressed);
        advanced
    }
}

/// Every `interval / 2`, ping the watchdog if the axis's cycle counter advanced. Runs until the
/// task is aborted.
///
/// The counter is read once at the start as the baseline, without a verdict: the first look
/// cannot tell a stall from a loop that just started (a `tokio::time::interval` also completes
/// its first tick at once, so judging that look reported every healthy start as a stall). The
/// first verdict comes half an interval later, well inside systemd's `WatchdogSec`.
pub async fn run_watchdog(notifier: Notifier, axis: Arc<dyn Axis>, interval: Duration) {
    let half = interval / 2;
    let mut ticks = tokio::time::interval_at(tokio::time::Instant::now() + half, half);
    ticks.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Delay);
    let mut gate = WatchdogGate::default();
    gate.observe(axis.progressed());
    let mut stalled = false;
    loop {
        ticks.tick().await;
        let progressed = axis.progressed();
        if gate.observe(progressed) {
            if stalled {
                tracing::info!(
                    cycles = progressed,
                    "control loop runs again: watchdog pings resume"
                );
                stalled = false;
            }
            if let Err(e) = notifier.watchdog() {
                tracing::warn!("cannot ping the systemd watchdog: {e}");
            }
        } else if !stalled && progressed > 0 {
            tracing::error!(
                cycles = progressed,
                "control loop made no progress: withholding watchdog pings"
            );
            stalled = true;
        }
    }
}

/// Start [`run_watchdog`] if systemd asked for a watchdog; abort the handle at shutdown.
pub fn spawn_watchdog(notifier: Notifier, axis: Arc<dyn Axis>) -> Option<JoinHandle<()>> {
    let interval = watchdog_interval()?;
    tracing::info!(
        interval_ms = interval.as_millis() as u64,
        "systemd watchdog enabled"
    );
    Some(tokio::spawn(run_watchdog(notifier, axis, interval)))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn gate_pings_only_when_the_counter_moved() {
        let mut gate = WatchdogGate::default();
        let seen: Vec<bool> = [5, 5, 6, 9, 9, 9, 10, 0]
            .iter()
            .map(|&c| gate.observe(c))
            .collect();
        assert_eq!(seen, [false, false, true, true, false, false, true, true]);
    }
}
