//! The watchdog task's verdicts, read from its log: a loop that runs from the first look on is
//! never reported as stalled (the first look is a baseline, not a stall), and a loop that does
//! not advance is reported once.
//!
//! `NOTIFY_SOCKET` is removed first, so the pings are no-ops; only the log is looked at. The
//! environment is process-global, so this binary holds a single test.

use std::io::Write;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::time::Duration;

use fracaxis::axis::service::Axis;
use fracaxis::daemon::notify::{self, Notifier};

#[path = "support/fake_loop.rs"]
mod fake_loop;
use fake_loop::Loop;

/// The log lines, shared with the subscriber.
#[derive(Clone, Default)]
struct Captured(Arc<Mutex<Vec<u8>>>);

impl Write for Captured {
    fn write(&mut self, buf: &[u8]) -> std::io::Result<usize> {
        self.0.lock().unwrap().extend_from_slice(buf);
        Ok(buf.len())
    }
    fn flush(&mut self) -> std::io::Result<()> {
        Ok(())
    }
}

impl Captured {
    fn text(&self) -> String {
        String::from_utf8_lossy(&self.0.lock().unwrap()).into_owned()
    }
}

/// Run the watchdog over `axis` (interval 40 ms: a look every 20 ms) until it looked `n` times.
fn watch(axis: Arc<Loop>, n: u64) -> String {
    let log = Captured::default();
    let writer = log.clone();
    let subscriber = tracing_subscriber::fmt()
        .with_writer(move || writer.clone())
        .with_ansi(false)
        .finish();
    let rt = tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()
        .unwrap();
    tracing::subscriber::with_default(subscriber, || {
        rt.block_on(async {
            let dyn_axis: Arc<dyn Axis> = axis.clone();
            let task = tokio::spawn(notify::run_watchdog(
                Notifier::from_env(),
                dyn_axis,
                Duration::from_millis(40),
            ));
            while axis.looks.load(Ordering::SeqCst) < n {
                tokio::time::sleep(Duration::from_millis(2)).await;
            }
            task.abort();
        })
    });
    log.text()
}

#[test]
fn a_running_loop_is_never_reported_as_stalled_and_a_stalled_one_is() {
    std::env::remove_var("NOTIFY_SOCKET");
    std::env::remove_var("WATCHDOG_USEC");

    // Running from the start, with cycles already counted (the daemon spawns the watchdog after
    // the loop began): no false alarm, not even at the first look.
    let running = Arc::new(Loop {
        running: AtomicBool::new(true),
        cycles: AtomicU64::new(1234),
        looks: AtomicU64::new(0),
    });
    let log = watch(running, 6);
    assert!(
        !log.contains("made no progress"),
        "a running loop was reported as stalled:\n{log}"
    );

    // Stalled from the start: reported, once.
    let stalled = Arc::new(Loop {
        running: AtomicBool::new(false),
        cycles: AtomicU64::new(1234),
        looks: AtomicU64::new(0),
    });
    let log = watch(stalled, 6);
    assert_eq!(
        log.matches("control loop made no progress").count(),
        1,
        "a stalled loop is reported once:\n{log}"
    );
}
