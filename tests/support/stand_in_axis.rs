//! A stand-in axis for tests of the daemon's services (the [`Supervisor`]'s signals and reviews,
//! the control socket): its loop counter advances on a thread of its own (every millisecond),
//! and it keeps the gains handed to it. Also the paper's PII^½DD^½ as a configuration file with
//! a chosen K_p and control socket, and `fracaxis ctl` run off the services thread.
//!
//! [`Supervisor`]: fracaxis::daemon::run::Supervisor

#![allow(dead_code)]

use std::path::Path;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::thread::JoinHandle;
use std::time::Duration;

use fracaxis::axis::service::{Axis, AxisCommand, AxisError, AxisStatus};
use fracaxis::control::{FilterSpec, Gains, LiveTuning};

/// The paper's PII^½DD^½ (ρ rule, C_H) with a 256-tap memory, its PID's K_p = `kp`, the control
/// socket at `socket`.
pub fn config(kp: f64, socket: &Path) -> String {
    format!(
        "[plant]
inertia = 1.04e-3
damping = 1.45e-3

[controller]
law = \"piidd\"
period = 0.006
memory = 256

[controller.tune]
kp = {kp}
ki = 0.005
kd = 0.035
rho = 4.0

[daemon]
socket = \"{}\"
",
        socket.display()
    )
}

/// The stand-in axis.
pub struct StandIn {
    pub cycles: AtomicU64,
    pub gains: Mutex<Gains>,
    /// The filter it reports in force (the last handed).
    pub filter: Mutex<FilterSpec>,
    /// Every gain set handed over, in order.
    pub handed: Mutex<Vec<Gains>>,
    pub stop: AtomicBool,
}

impl StandIn {
    /// Holding with `gains`, its loop thread running (stop it with [`StandIn::end`]).
    pub fn start(gains: Gains) -> (Arc<Self>, JoinHandle<()>) {
        let axis = Arc::new(Self {
            cycles: AtomicU64::new(0),
            gains: Mutex::new(gains),
            filter: Mutex::new(FilterSpec::NONE),
            handed: Mutex::new(Vec::new()),
            stop: AtomicBool::new(false),
        });
        let a = axis.clone();
        let thread = std::thread::spawn(move || {
            while !a.stop.load(Ordering::SeqCst) {
                a.cycles.fetch_add(1, Ordering::SeqCst);
                std::thread::sleep(Duration::from_millis(1));
            }
        });
        (axis, thread)
    }

    /// Stop its loop thread.
    pub fn end(&self, thread: JoinHandle<()>) {
        self.stop.store(true, Ordering::SeqCst);
        thread.join().unwrap();
    }
}

impl Axis for StandIn {
    fn status(&self) -> AxisStatus {
        AxisStatus {
            filter: *self.filter.lock().unwrap(),
            ..AxisStatus::holding(
                *self.gains.lock().unwrap(),
                self.cycles.load(Ordering::SeqCst),
            )
        }
    }
    fn command(&self, _: AxisCommand) -> Result<(), AxisError> {
        Ok(())
    }
    fn retune(&self, t: LiveTuning) -> Result<(), AxisError> {
        self.handed.lock().unwrap().push(t.gains);
        *self.gains.lock().unwrap() = t.gains;
        *self.filter.lock().unwrap() = t.filter;
        Ok(())
    }
    fn progressed(&self) -> u64 {
        self.cycles.load(Ordering::SeqCst)
    }
}

/// `fracaxis ctl --socket SOCKET ARGS…`, run off this thread (the socket is served by it).
pub async fn ctl_output(socket: &Path, args: &[&str]) -> std::process::Output {
    let mut cmd = std::process::Command::new(env!("CARGO_BIN_EXE_fracaxis"));
    cmd.arg("ctl").arg("--socket").arg(socket).args(args);
    tokio::task::spawn_blocking(move || cmd.output().unwrap())
        .await
        .unwrap()
}

/// [`ctl_output`] that must succeed: its standard output.
pub async fn ctl(socket: &Path, args: &[&str]) -> String {
    let out = ctl_output(socket, args).await;
    assert!(out.status.success(), "ctl {args:?}: {out:?}");
    String::from_utf8(out.stdout).unwrap()
}
