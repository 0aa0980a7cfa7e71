//! `fracaxis ctl reload`: the review SIGHUP asks for, asked over the control socket and answered
//! with its verdict. The daemon's own services ([`Supervisor`], the real control socket, the
//! daemon's gain gate) over a stand-in axis, and the real `fracaxis ctl`:
//! - new gains: "applied", handed to the axis once, with the sampled loop's margins — the figures
//!   the gate computes for those gains (plumbing: the same gate, computed again here);
//! - the same file again: "unchanged", nothing handed;
//! - a key that is not live (`[controller].period`): "refused" naming it, exit status 1, the
//!   running gains kept; a file that does not parse: refused as a whole, exit status 1;
//! - `--json`: the reply as the protocol gives it; `--axis` refused (the whole file is reviewed).
//!
//! The signal handlers are process-wide, so this binary holds one test.

#[path = "support/stand_in_axis.rs"]
mod stand_in;

use std::sync::Arc;

use fracaxis::axis::service::{Axis, AxisSet};
use fracaxis::config::AxesConfig;
use fracaxis::daemon::control_socket::ControlSocket;
use fracaxis::daemon::notify::Notifier;
use fracaxis::daemon::reload::{gain_gate, Reviews};
use fracaxis::daemon::run::Supervisor;
use nix::sys::signal::{raise, Signal};
use serde_json::Value;
use stand_in::{config, ctl, ctl_output, StandIn};

#[test]
fn ctl_reload_answers_with_the_verdict_and_the_margins() {
    let dir = std::env::temp_dir().join(format!("fracaxis-ctl-reload-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    let (file, socket) = (dir.join("axis.toml"), dir.join("ctl.sock"));
    std::fs::write(&file, config(0.25, &socket)).unwrap();
    let axes = AxesConfig::load(&file).unwrap().axes;
    let new = AxesConfig::parse(&config(0.30, &socket), &file)
        .unwrap()
        .axes[0]
        .clone();
    let new_gains = new.config.controller.gains;
    assert_ne!(new_gains, axes[0].config.controller.gains);
    let plant = new.config.plant_for("the test").unwrap();
    let want = gain_gate(&new_gains, &plant, &new.config).unwrap();

    let (axis, axis_loop) = StandIn::start(axes[0].config.controller.gains);
    let runtime = tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()
        .unwrap();
    runtime.block_on(async {
        std::env::remove_var("NOTIFY_SOCKET");
        std::env::remove_var("WATCHDOG_USEC");
        let mut supervisor = Supervisor {
            notifier: Notifier::from_env(),
            axes: axes.clone(),
            labels: vec!["vcan0/1".into()],
            handles: vec![axis.clone() as Arc<dyn Axis>],
            reviews: Reviews::new(&file, Arc::new(gain_gate)),
        };
        let control = ControlSocket::bind(&socket).unwrap();
        let (stop_tx, stop_rx) = tokio::sync::oneshot::channel::<()>();
        let set = AxisSet::single(axis.clone() as Arc<dyn Axis>);
        let server =
            tokio::spawn(
                control.serve(Arc::new(set), supervisor.reviews.status(), async move {
                    let _ = stop_rx.await;
                }),
            );
        let (file2, socket2, axis2) = (file.clone(), socket.clone(), axis.clone());
        let driver = tokio::spawn(async move {
            std::fs::write(&file2, config(0.30, &socket2)).unwrap();
            let out = ctl(&socket2, &["reload"]).await;
            assert!(out.starts_with("axis axis: applied"), "{out}");
            assert!(out.contains("sampled loop: PM "), "{out}");
            assert_eq!(axis2.handed.lock().unwrap()[..], [new_gains]);

            let json: Value =
                serde_json::from_str(&ctl(&socket2, &["reload", "--json"]).await).unwrap();
            let a = &json["reload"]["axes"][0];
            assert_eq!(json["reload"]["applied"], true, "{json}");
            assert_eq!(a["verdict"], "unchanged", "{json}");
            let m = &a["margins"];
            assert_eq!(m["ms"].as_f64(), want.ms, "{json}");
            assert_eq!(m["pm_deg"].as_f64(), want.pm_deg, "{json}");
            assert_eq!(m["gm_db"].as_f64(), want.gm_db, "{json}");
            assert_eq!(m["crossover"].as_f64(), want.crossover, "{json}");
            assert_eq!(axis2.handed.lock().unwrap().len(), 1, "nothing new handed");

            let slower = config(0.35, &socket2).replace("period = 0.006", "period = 0.005");
            std::fs::write(&file2, slower).unwrap();
            let out = ctl_output(&socket2, &["reload"]).await;
            let (stdout, stderr) = (
                String::from_utf8_lossy(&out.stdout),
                String::from_utf8_lossy(&out.stderr),
            );
            assert_eq!(out.status.code(), Some(1), "{stdout}{stderr}");
            assert!(stdout.contains("axis axis: refused"), "{stdout}");
            assert!(stdout.contains("[controller].period"), "{stdout}");
            assert!(stderr.contains("the reload was refused"), "{stderr}");

            std::fs::write(&file2, "[controller\n").unwrap();
            let out = ctl_output(&socket2, &["reload", "--json"]).await;
            assert_eq!(out.status.code(), Some(1));
            let json: Value = serde_json::from_slice(&out.stdout).unwrap();
            assert_eq!(json["reload"]["applied"], false, "{json}");
            assert!(json["reload"]["refused"].is_string(), "{json}");
            assert_eq!(axis2.handed.lock().unwrap().len(), 1, "the gains kept");

            let out = ctl_output(&socket2, &["reload", "--axis", "axis"]).await;
            assert_eq!(out.status.code(), Some(1));
            assert!(String::from_utf8_lossy(&out.stderr).contains("leave out --axis"));
            raise(Signal::SIGTERM).unwrap();
        });
        let outcome = supervisor
            .run(
                |stopping| (stopping || driver.is_finished()).then_some(Ok(())),
                |why| assert_eq!(why, "SIGTERM"),
            )
            .await;
        assert!(outcome.is_ok(), "{outcome:?}");
        driver.await.unwrap();
        let _ = stop_tx.send(());
        let _ = server.await;
        assert_eq!(supervisor.axes[0].config.controller.gains, new_gains);
    });
    axis.end(axis_loop);
    let _ = std::fs::remove_dir_all(&dir);
}
