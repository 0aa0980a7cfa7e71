//! `{"cmd":"trial"}` (`ctl autotune`'s measured step) through the daemon's own services — the
//! [`Supervisor`], the real control socket, the daemon's gain gate — over a stand-in axis whose
//! excitation lasts 1.5 s:
//! - the first line comes once the trial gains and the trial's notch are in force, with the
//!   gate's margins for them (the figures the gate computes for those gains with that filter,
//!   computed again here: plumbing);
//! - a `ctl reload` with new gains while the trial runs is refused, naming the trial, and hands
//!   nothing to the axis (so the trial's restore cannot undo it);
//! - the second line comes when the excitation has ended, the running gains back in force: the
//!   axis was handed exactly [trial gains and notch, running gains and no filter];
//! - the same reload once the trial is over is applied.
//!
//! The signal handlers are process-wide, so this binary holds one test.

#[path = "support/stand_in_axis.rs"]
mod stand_in;

use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use fracaxis::axis::excitation::{Excite, IdentifyPlan, IdentifySpec};
use fracaxis::axis::service::{Axis, AxisCommand, AxisError, AxisSet, AxisState, AxisStatus};
use fracaxis::config::AxesConfig;
use fracaxis::control::filter::{Notch, Width};
use fracaxis::control::{FilterSpec, Gains, LiveTuning};
use fracaxis::daemon::control_socket::ControlSocket;
use fracaxis::daemon::notify::Notifier;
use fracaxis::daemon::protocol::Request;
use fracaxis::daemon::reload::{gain_gate, Reviews};
use fracaxis::daemon::run::Supervisor;
use fracaxis::daemon::trial::Trials;
use nix::sys::signal::{raise, Signal};
use serde_json::Value;
use stand_in::{config, ctl_output};
use tokio::io::{AsyncBufReadExt, AsyncWriteExt, BufReader};

/// Holding, or moving until its excitation's end.
struct Exciting {
    gains: Mutex<Gains>,
    filter: Mutex<FilterSpec>,
    handed: Mutex<Vec<LiveTuning>>,
    moving_until: Mutex<Option<Instant>>,
}

impl Axis for Exciting {
    fn status(&self) -> AxisStatus {
        let mut s = AxisStatus::holding(*self.gains.lock().unwrap(), 0);
        s.filter = *self.filter.lock().unwrap();
        if self
            .moving_until
            .lock()
            .unwrap()
            .is_some_and(|t| Instant::now() < t)
        {
            s.state = AxisState::Moving;
        }
        s
    }
    fn command(&self, _: AxisCommand) -> Result<(), AxisError> {
        Ok(())
    }
    fn retune(&self, t: LiveTuning) -> Result<(), AxisError> {
        self.handed.lock().unwrap().push(t);
        *self.gains.lock().unwrap() = t.gains;
        *self.filter.lock().unwrap() = t.filter;
        Ok(())
    }
    fn identify(&self, spec: IdentifySpec) -> Result<IdentifyPlan, AxisError> {
        *self.moving_until.lock().unwrap() = Some(Instant::now() + Duration::from_millis(1500));
        Ok(IdentifyPlan {
            amplitude: 0.5,
            duration: 1.5,
            fade: 0.2,
            band: spec.band.unwrap_or([1.0, 10.0]),
            components: 12,
            crossover: 30.0,
            peak_torque: 0.1,
            torque_limit: 3.4,
            peak_speed: 1.0,
            excite: Excite::Reference,
            excursion: 0.5,
        })
    }
    fn progressed(&self) -> u64 {
        0
    }
}

#[test]
fn a_trial_runs_its_gains_for_one_excitation_and_a_reload_waits_for_it() {
    let dir = std::env::temp_dir().join(format!("fracaxis-trial-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    let (file, socket) = (dir.join("axis.toml"), dir.join("ctl.sock"));
    std::fs::write(&file, config(0.25, &socket)).unwrap();
    let axes = AxesConfig::load(&file).unwrap().axes;
    let running = axes[0].config.controller.gains;
    let gains_at = |kp| {
        AxesConfig::parse(&config(kp, &socket), &file).unwrap().axes[0]
            .config
            .controller
            .gains
    };
    let (tried, reloaded) = (gains_at(0.30), gains_at(0.35));
    let plant = axes[0].config.plant.unwrap();
    let notch = FilterSpec::new(
        &[Notch {
            frequency: 40.0,
            depth_db: -20.0,
            width: Width::Hz(8.0),
        }],
        None,
    )
    .unwrap();
    let mut with_notch = axes[0].config.clone();
    with_notch.controller.filter = notch;
    let want = gain_gate(&tried, &plant, &with_notch).unwrap();
    assert_ne!(
        Some(want.ms),
        Some(gain_gate(&tried, &plant, &axes[0].config).unwrap().ms),
        "the notch changes the loop the gate judges"
    );
    let tune = |gains, filter| LiveTuning { gains, filter };
    let (trial, back) = (tune(tried, notch), tune(running, FilterSpec::NONE));

    let axis = Arc::new(Exciting {
        gains: Mutex::new(running),
        filter: Mutex::new(FilterSpec::NONE),
        handed: Mutex::new(Vec::new()),
        moving_until: Mutex::new(None),
    });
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
        // As `fracaxis run` does.
        assert!(supervisor.reviews.status().set_trials(Arc::new(Trials::new(
            vec![axes[0].config.clone()],
            Arc::new(gain_gate),
        ))));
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
            let stream = tokio::net::UnixStream::connect(&socket2).await.unwrap();
            let (read, mut write) = stream.into_split();
            let mut lines = BufReader::new(read).lines();
            let request = Request::Trial {
                gains: tried,
                filter: Some(notch),
                amplitude: None,
                duration: None,
                excite: None,
                band: Some([2.0, 80.0]),
                axis: None,
            };
            write.write_all(request.to_line().as_bytes()).await.unwrap();
            let first: Value =
                serde_json::from_str(&lines.next_line().await.unwrap().unwrap()).unwrap();
            assert_eq!(first["ok"], true, "{first}");
            assert_eq!(first["trial"]["margins"]["ms"].as_f64(), want.ms, "{first}");
            assert_eq!(first["trial"]["plan"]["band"][1], 80.0, "{first}");
            assert_eq!(axis2.status().gains, tried);
            assert_eq!(axis2.status().filter, notch);
            assert_eq!(
                first["trial"]["filter"],
                serde_json::to_value(notch).unwrap()
            );

            // A reload meanwhile: refused for the axis, nothing handed.
            std::fs::write(&file2, config(0.35, &socket2)).unwrap();
            let out = ctl_output(&socket2, &["reload"]).await;
            let stdout = String::from_utf8_lossy(&out.stdout).into_owned();
            assert_eq!(out.status.code(), Some(1), "{stdout}");
            assert!(
                stdout.contains("refused") && stdout.contains("a trial of gains"),
                "{stdout}"
            );
            assert_eq!(axis2.handed.lock().unwrap()[..], [trial]);

            let end: Value =
                serde_json::from_str(&lines.next_line().await.unwrap().unwrap()).unwrap();
            assert_eq!(end["ok"], true, "{end}");
            assert_eq!(end["trial_end"]["ended"], "completed", "{end}");
            let restored: Gains =
                serde_json::from_value(end["trial_end"]["restored"].clone()).unwrap();
            assert_eq!(restored, running);
            assert!(end["trial_end"]["restored_filter"]["notch"]
                .as_array()
                .is_some_and(Vec::is_empty));
            assert_eq!(axis2.handed.lock().unwrap()[..], [trial, back]);
            assert!(axis2.status().filter.is_none());

            // The trial over, the same file is applied.
            let out = ctl_output(&socket2, &["reload"]).await;
            assert!(out.status.success(), "{out:?}");
            let reloaded = tune(reloaded, FilterSpec::NONE);
            assert_eq!(axis2.handed.lock().unwrap()[..], [trial, back, reloaded]);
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
        stop_tx.send(()).unwrap();
        server.await.unwrap();
    });
    let _ = std::fs::remove_dir_all(&dir);
}
