//! sd_notify messages and the watchdog against a real datagram socket bound as `NOTIFY_SOCKET`.
//!
//! The environment is process-global, so this binary holds a single test that sets it once.

use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::Arc;
use std::time::Duration;

use fracaxis::daemon::notify::{self, Notifier};
use tokio::net::UnixDatagram;

#[path = "support/fake_loop.rs"]
mod fake_loop;
use fake_loop::Loop;

async fn recv(sock: &UnixDatagram) -> String {
    let mut buf = [0u8; 512];
    let n = tokio::time::timeout(Duration::from_secs(10), sock.recv(&mut buf))
        .await
        .expect("a notification within 10 s")
        .unwrap();
    String::from_utf8(buf[..n].to_vec()).unwrap()
}

fn pending(sock: &UnixDatagram) -> Vec<String> {
    let mut out = Vec::new();
    let mut buf = [0u8; 512];
    while let Ok(n) = sock.try_recv(&mut buf) {
        out.push(String::from_utf8(buf[..n].to_vec()).unwrap());
    }
    out
}

/// Wait until the watchdog has looked at the counter `n` more times.
async fn looks(axis: &Loop, n: u64) {
    let start = axis.looks.load(Ordering::SeqCst);
    while axis.looks.load(Ordering::SeqCst) < start + n {
        tokio::time::sleep(Duration::from_millis(2)).await;
    }
}

fn monotonic_us() -> i128 {
    let t = nix::time::clock_gettime(nix::time::ClockId::CLOCK_MONOTONIC).unwrap();
    t.tv_sec() as i128 * 1_000_000 + t.tv_nsec() as i128 / 1000
}

#[test]
fn notifications_and_watchdog_reach_the_socket() {
    // Not under systemd: every message is a quiet no-op.
    std::env::remove_var("NOTIFY_SOCKET");
    std::env::remove_var("WATCHDOG_USEC");
    let off = Notifier::from_env();
    assert!(!off.enabled());
    off.ready().unwrap();
    off.reloading().unwrap();
    assert_eq!(notify::watchdog_interval(), None);

    let dir = std::env::temp_dir().join(format!("fracaxis-notify-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let path = dir.join("notify.sock");
    let _ = std::fs::remove_file(&path);
    let rt = tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()
        .unwrap();
    rt.block_on(async {
        let sock = UnixDatagram::bind(&path).unwrap();
        std::env::set_var("NOTIFY_SOCKET", &path);
        std::env::set_var("WATCHDOG_USEC", "40000");
        std::env::remove_var("WATCHDOG_PID");
        let n = Notifier::from_env();
        assert!(n.enabled());

        n.ready().unwrap();
        assert_eq!(recv(&sock).await, "READY=1\n");
        let before = monotonic_us();
        n.reloading().unwrap();
        let after = monotonic_us();
        let msg = recv(&sock).await;
        let lines: Vec<&str> = msg.lines().collect();
        assert_eq!(lines[0], "RELOADING=1");
        let usec: i128 = lines[1]
            .strip_prefix("MONOTONIC_USEC=")
            .unwrap()
            .parse()
            .unwrap();
        assert!(
            before <= usec && usec <= after,
            "{before} ≤ {usec} ≤ {after}"
        );
        n.status("moving\nto 3 rad").unwrap();
        assert_eq!(recv(&sock).await, "STATUS=moving to 3 rad\n");
        n.stopping().unwrap();
        assert_eq!(recv(&sock).await, "STOPPING=1\n");

        assert_eq!(
            notify::watchdog_interval(),
            Some(Duration::from_micros(40_000))
        );
        let axis = Arc::new(Loop {
            running: AtomicBool::new(false),
            cycles: AtomicU64::new(7),
            looks: AtomicU64::new(0),
        });
        let task = notify::spawn_watchdog(n, axis.clone()).expect("watchdog enabled");

        // Stalled loop: several looks, no ping.
        looks(&axis, 4).await;
        assert_eq!(pending(&sock), Vec::<String>::new());

        // Running loop: pings.
        axis.running.store(true, Ordering::SeqCst);
        assert_eq!(recv(&sock).await, "WATCHDOG=1\n");
        assert_eq!(recv(&sock).await, "WATCHDOG=1\n");

        // Stalled again: after one look to settle, silence.
        axis.running.store(false, Ordering::SeqCst);
        looks(&axis, 2).await;
        pending(&sock);
        looks(&axis, 4).await;
        assert_eq!(pending(&sock), Vec::<String>::new());

        task.abort();
    });
    let _ = std::fs::remove_dir_all(&dir);
}
