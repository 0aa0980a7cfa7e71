//! A reload whose gain gate takes far longer than the systemd watchdog interval does not starve
//! the watchdog: the daemon's own signal and reload handling ([`Supervisor`], what `fracaxis
//! run` runs on its services thread) over a stand-in axis whose loop counter advances, with a
//! real datagram socket as `NOTIFY_SOCKET`, `WATCHDOG_USEC` = 1 s, the real control socket and
//! the real `fracaxis ctl`, and real signals to this process.
//!
//! The review's gate is the daemon's gain gate on PII^½DD^½ with 256 taps, held after its
//! verdict until the test has seen the watchdog pings go on (so the review lasts as long as the
//! test says, whatever the gate costs on this machine): RELOADING=1, then WATCHDOG=1 every half
//! interval while the gate is held, `ctl status` answering "reload in progress", a second
//! SIGHUP queued (one more review, logged), then the verdict applied (the new gains handed to
//! the axis) before READY=1. If the gate ran on the services thread no ping would come while it
//! is held and the test would fail.
//!
//! The environment and the signal handlers are process-wide, so this binary holds one test.

use std::io::Write;
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};
use std::sync::{mpsc, Arc, Mutex};
use std::time::{Duration, Instant};

#[path = "support/stand_in_axis.rs"]
mod stand_in;

use fracaxis::axis::service::Axis;
use fracaxis::config::{AxesConfig, Config};
use fracaxis::control::Gains;
use fracaxis::daemon::control_socket::ControlSocket;
use fracaxis::daemon::notify::{self, Notifier};
use fracaxis::daemon::reload::{gain_gate, Reviews};
use fracaxis::daemon::run::Supervisor;
use fracaxis::plant::Plant;
use nix::sys::signal::{raise, Signal};
use stand_in::{config, ctl, StandIn};
use tokio::net::UnixDatagram;

/// The watchdog interval systemd would ask for: pings every half of it.
const WATCHDOG_USEC: u64 = 1_000_000;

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

/// The next notification, with when it came.
async fn next(sock: &UnixDatagram) -> (String, Instant) {
    let mut buf = [0u8; 512];
    let n = tokio::time::timeout(Duration::from_secs(60), sock.recv(&mut buf))
        .await
        .expect("a notification within 60 s")
        .unwrap();
    (
        String::from_utf8(buf[..n].to_vec()).unwrap(),
        Instant::now(),
    )
}

/// The next notification that is neither a watchdog ping nor a status text.
async fn next_state(sock: &UnixDatagram) -> String {
    loop {
        let (m, _) = next(sock).await;
        if m != "WATCHDOG=1\n" && !m.starts_with("STATUS=") {
            return m;
        }
    }
}

async fn until(what: &str, cond: impl Fn() -> bool) {
    let give_up = Instant::now() + Duration::from_secs(120);
    while !cond() {
        assert!(Instant::now() < give_up, "{what}: not within 120 s");
        tokio::time::sleep(Duration::from_millis(5)).await;
    }
}

#[test]
fn a_slow_review_keeps_the_watchdog_fed_and_its_verdict_is_applied_after() {
    let dir = std::env::temp_dir().join(format!("fracaxis-reload-wd-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    let (file, socket, notify_path) = (
        dir.join("axis.toml"),
        dir.join("ctl.sock"),
        dir.join("notify.sock"),
    );
    std::fs::write(&file, config(0.25, &socket)).unwrap();
    let axes = AxesConfig::load(&file).unwrap().axes;
    let new_gains = AxesConfig::parse(&config(0.30, &socket), &file)
        .unwrap()
        .axes[0]
        .config
        .controller
        .gains;
    assert_ne!(new_gains, axes[0].config.controller.gains);

    let (rig, rt_loop) = StandIn::start(axes[0].config.controller.gains);

    // The gate: the daemon's, then held until released.
    let entered = Arc::new(AtomicUsize::new(0));
    let (release, held) = mpsc::channel::<()>();
    let held = Mutex::new(held);
    let seen = entered.clone();
    let gate = Arc::new(move |g: &Gains, p: &Plant, c: &Config| {
        let verdict = gain_gate(g, p, c);
        seen.fetch_add(1, Ordering::SeqCst);
        held.lock().unwrap().recv().map_err(|e| e.to_string())?;
        verdict
    });

    let log = Captured::default();
    let writer = log.clone();
    let subscriber = tracing_subscriber::fmt()
        .with_writer(move || writer.clone())
        .with_ansi(false)
        .finish();
    let runtime = tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()
        .unwrap();
    let mut gaps = Vec::new();
    tracing::subscriber::with_default(subscriber, || {
        runtime.block_on(async {
            let notify_sock = UnixDatagram::bind(&notify_path).unwrap();
            std::env::set_var("NOTIFY_SOCKET", &notify_path);
            std::env::set_var("WATCHDOG_USEC", WATCHDOG_USEC.to_string());
            std::env::remove_var("WATCHDOG_PID");
            let notifier = Notifier::from_env();
            let mut supervisor = Supervisor {
                notifier,
                axes: axes.clone(),
                labels: vec!["vcan0/1".into()],
                handles: vec![rig.clone() as Arc<dyn Axis>],
                reviews: Reviews::new(&file, gate),
            };
            let control = ControlSocket::bind(&socket).unwrap();
            let (stop_tx, stop_rx) = tokio::sync::oneshot::channel::<()>();
            let set = fracaxis::axis::service::AxisSet::single(rig.clone() as Arc<dyn Axis>);
            let server = tokio::spawn(control.serve(
                Arc::new(set),
                supervisor.reviews.status(),
                async move {
                    let _ = stop_rx.await;
                },
            ));
            let watchdog = notify::spawn_watchdog(notifier, rig.clone() as Arc<dyn Axis>)
                .expect("WATCHDOG_USEC is set");

            let (file2, socket2, rig2, entered2) =
                (file.clone(), socket.clone(), rig.clone(), entered.clone());
            let driver = tokio::spawn(async move {
                assert_eq!(next_state(&notify_sock).await, "READY=1\n");
                std::fs::write(&file2, config(0.30, &socket2)).unwrap();
                raise(Signal::SIGHUP).unwrap();
                let m = next_state(&notify_sock).await;
                assert!(m.starts_with("RELOADING=1\nMONOTONIC_USEC="), "{m:?}");
                let mut last = Instant::now();
                until("the gate entered", || entered2.load(Ordering::SeqCst) == 1).await;
                // The gate is held: the services thread must go on pinging.
                let mut gaps = Vec::new();
                while gaps.len() < 6 {
                    let (m, at) = next(&notify_sock).await;
                    if m.starts_with("STATUS=") {
                        continue;
                    }
                    assert_eq!(m, "WATCHDOG=1\n", "only pings while the review runs");
                    gaps.push(at - last);
                    last = at;
                }
                // The socket answers, and says a review runs.
                let status = ctl(&socket2, &["status"]).await;
                assert!(
                    status.contains("reload    in progress"),
                    "ctl status during the review:\n{status}"
                );
                assert!(status.contains("state     holding"), "{status}");
                // A SIGHUP now: one more review after this one.
                raise(Signal::SIGHUP).unwrap();
                // (ctl runs off this thread: the socket is served by this one.)
                let give_up = Instant::now() + Duration::from_secs(120);
                while !ctl(&socket2, &["status", "--json"])
                    .await
                    .contains("one more review follows")
                {
                    assert!(Instant::now() < give_up, "the second SIGHUP not reported");
                    tokio::time::sleep(Duration::from_millis(5)).await;
                }
                assert!(
                    rig2.handed.lock().unwrap().is_empty(),
                    "no verdict before the gate's"
                );
                release.send(()).unwrap();
                // The verdict is applied, then READY=1; then the queued review.
                assert_eq!(next_state(&notify_sock).await, "READY=1\n");
                assert_eq!(rig2.handed.lock().unwrap()[..], [new_gains]);
                let m = next_state(&notify_sock).await;
                assert!(m.starts_with("RELOADING=1\n"), "the queued review: {m:?}");
                until("the second gate", || entered2.load(Ordering::SeqCst) == 2).await;
                release.send(()).unwrap();
                assert_eq!(next_state(&notify_sock).await, "READY=1\n");
                // The same file again: nothing new to hand over.
                assert_eq!(rig2.handed.lock().unwrap().len(), 1);
                let gains = ctl(&socket2, &["status"]).await;
                assert!(!gains.contains("reload"), "no review runs now:\n{gains}");
                raise(Signal::SIGTERM).unwrap();
                gaps
            });
            let stopping = Arc::new(AtomicBool::new(false));
            let stop_flag = stopping.clone();
            let outcome = supervisor
                .run(
                    // A driver that failed ends the loop too: its panic is reported below.
                    |s| {
                        ((s && stopping.load(Ordering::SeqCst)) || driver.is_finished())
                            .then_some(Ok(()))
                    },
                    |why| {
                        assert_eq!(why, "SIGTERM");
                        stop_flag.store(true, Ordering::SeqCst);
                    },
                )
                .await;
            assert!(outcome.is_ok(), "{outcome:?}");
            gaps = driver.await.unwrap();
            watchdog.abort();
            let _ = stop_tx.send(());
            let _ = server.await;
            assert_eq!(
                supervisor.axes[0].config.controller.gains, new_gains,
                "the running configuration follows the verdict"
            );
        })
    });
    rig.end(rt_loop);

    // A gap as long as WATCHDOG_USEC is what systemd kills for.
    let limit = Duration::from_micros(WATCHDOG_USEC);
    eprintln!("gaps between watchdog pings while the gate was held: {gaps:?}");
    assert!(
        gaps.iter().all(|g| *g < limit),
        "{gaps:?} against {limit:?}"
    );
    let text = String::from_utf8_lossy(&log.0.lock().unwrap()).into_owned();
    for line in [
        "SIGHUP: reviewing the configuration off the services thread",
        "SIGHUP during a review: the file will be reviewed once more when this review ends",
        "a SIGHUP came during the last review: reviewing the configuration",
        "reload: new gains handed to the loop",
    ] {
        assert_eq!(
            text.matches(line).count(),
            1,
            "{line:?} once in the log:\n{text}"
        );
    }
    assert!(!text.contains("made no progress"), "{text}");
    let _ = std::fs::remove_dir_all(&dir);
}
