//! `fracaxis run`: the daemon's life from configuration to exit.
//!
//! 1. Load and validate the configuration; set up logging; the gains must pass the gain gate
//!    (continuous and sampled loop stable, M_s within `[safety].max_sensitivity`).
//! 2. Open the CAN interface and bring the drive up (SDO configuration, PDO mapping, NMT start).
//! 3. Build the law and the servo ([`compose::bring_up`]: the loop brought up), start the
//!    SCHED_FIFO thread with the [`crate::axis::AxisCycle`] ([`compose::Assembly::start`]: the
//!    loop operational).
//! 4. On one tokio thread: the control socket, the telemetry pump (status, move records, log
//!    lines of the RT side's events), the systemd notifications and watchdog, and the signals
//!    ([`Supervisor`]) — SIGHUP starts a review of the file (the same gate) on a thread of its
//!    own, so that this thread keeps pinging the watchdog and answering the socket however long
//!    the gate takes, and hands valid gains to the loop when the verdict comes; SIGTERM/SIGINT
//!    shut down.
//! 5. Shutdown: the loop sends torque 0 with Disable voltage and ends
//!    ([`compose::Operational::join`]: the loop stopped); the drive is put into NMT
//!    pre-operational ([`compose::Stopped::shut_down`]); open records are closed; the loop's
//!    figures are logged and written.
//!
//! Everything here runs outside the real-time thread; it never touches the bus while the loop
//! runs.

use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::time::Duration;

use thiserror::Error;
use tokio::signal::unix::{signal, SignalKind};

use crate::axis::service::{Axis, AxisSet};
use crate::axis::{AxisEvent, AxisHandle, FaultPolicy, MoveEnd, Telemetry};
use crate::bus::socketcan::SocketCanBus;
use crate::compose::{self, AxisPlan, ComposeError, LoopPlan};
use crate::config::AxisSetup;
use crate::config::{AxesConfig, Config, ConfigError};
use crate::control::LiveTuning;
use crate::daemon::control_socket::ControlSocket;
use crate::daemon::flight::FlightRecorder;
use crate::daemon::notify::{spawn_watchdog, Notifier};
use crate::daemon::prediction::Predictor;
use crate::daemon::records::Recorder;
use crate::daemon::reload::gain_gate;
use crate::daemon::reload::{
    verdict_reply, Asked, AxisReload, FileVerdict, ReloadAsk, ReloadAsks, Reviews,
};
use crate::rt::{self, EventReceiver, RtConfig, RtReport};
use crate::servo::FaultKind;

/// Why the daemon could not start or ended badly.
#[derive(Debug, Error)]
pub enum RunError {
    /// The configuration is invalid.
    #[error(transparent)]
    Config(#[from] ConfigError),
    /// Something the configuration asks for is missing.
    #[error("{0}")]
    Setup(String),
    /// The CAN interface could not be opened.
    #[error("CAN interface {iface}: {message}")]
    Bus {
        /// The interface.
        iface: String,
        /// Why.
        message: String,
    },
    /// The drive could not be brought up.
    #[error("drive bring-up: {0}")]
    BringUp(String),
    /// The real-time thread could not start or failed.
    #[error("real-time loop: {0}")]
    Rt(String),
    /// An I/O failure of the services (socket, records).
    #[error("{0}")]
    Io(String),
}

/// One axis as the daemon runs it: its name, its configuration (the whole file's, with its
/// `[[axis]]` table merged in) and the tables it was read from.
pub type RunAxis = AxisSetup;

/// The axes of the file at `path` (one, named "axis", without `[[axis]]` tables), refused when
/// their cyclic traffic would load the bus above `[bus].max_load`.
fn load_axes(path: &Path) -> Result<Vec<RunAxis>, RunError> {
    let axes = AxesConfig::load(path)?;
    axes.check_bus_load()?;
    Ok(axes.axes)
}

/// Run the daemon with the configuration at `path` until SIGTERM/SIGINT (Ok) or a failure (Err).
pub fn run(path: &Path) -> Result<(), RunError> {
    let axes = load_axes(path)?;
    let shared = axes[0].config.clone();
    if let Err(e) = crate::daemon::logging::init(&shared.daemon.log_level) {
        eprintln!("fracaxis: logging: {e}");
    }
    // The gains must pass the gate before anything touches the bus; the gate needs the plant, at
    // start and at every reload.
    for a in &axes {
        let plant = a
            .config
            .plant_for("fracaxis run (the gain gate at start and on every reload)")?;
        gain_gate(&a.config.controller.gains, &plant, &a.config).map_err(|e| {
            RunError::Setup(format!(
                "{}: axis {:?}: the gains are refused by the gain gate: {e}",
                path.display(),
                a.name
            ))
        })?;
    }
    if axes.len() > 1 {
        let load = AxesConfig::load(path)?.bus_load();
        tracing::info!(
            axes = axes.len(),
            load_percent = load.load * 100.0,
            limit_percent = load.max_load * 100.0,
            "bus load of the cyclic traffic (worst-case bit stuffing)"
        );
    }
    let period = Duration::from_secs_f64(shared.controller.period);
    let iface = shared.drive.interface.as_str().to_string();
    tracing::info!(config = %path.display(), axes = axes.len(), period_ms = shared.controller.period * 1e3, interface = %iface, "fracaxis starting");

    let bus = SocketCanBus::open(&iface).map_err(|e| RunError::Bus {
        iface: iface.clone(),
        message: e.to_string(),
    })?;
    // In lockstep the drive's physics wait for each SYNC: a late cycle costs time, not accuracy.
    let overrun_limit = if shared.drive.lockstep {
        tracing::warn!("[drive].lockstep = true: the drive must be a lockstep simulation (virtual-rotor --lockstep); overruns do not fault. Never use this with a real axis.");
        u32::MAX
    } else {
        shared.safety.overrun_limit
    };
    // The zeros kept by `ctl home`, read before anything touches the bus: a file that cannot be
    // read refuses the start (a lost zero would move every target).
    let mut zeros: Vec<f64> = axes
        .iter()
        .map(|a| crate::daemon::zero::load(&a.config.daemon.state, &a.name))
        .collect::<Result<_, _>>()
        .map_err(|e| RunError::Setup(format!("[daemon].state: {e}")))?;
    let plans: Vec<AxisPlan> = axes
        .iter()
        .map(|a| AxisPlan::from_config(&a.name, &a.config))
        .collect();
    let loop_plan = LoopPlan {
        period: shared.controller.period,
        overrun_limit,
        policy: if shared.daemon.stop_all_on_fault {
            FaultPolicy::StopAll
        } else {
            FaultPolicy::ThisAxis
        },
    };
    let assembly = compose::bring_up(bus, &plans, loop_plan).map_err(|e| match e {
        ComposeError::BringUp { .. } => RunError::BringUp(e.to_string()),
        ComposeError::Setup(m) => RunError::Setup(m),
    })?;
    let labels: Vec<String> = axes
        .iter()
        .map(|a| axis_label(&a.name, &a.config, axes.len()))
        .collect();
    for (i, (label, info)) in labels.iter().zip(&assembly.ends.drives).enumerate() {
        tracing::info!(axis = %label, rated_torque_nm = info.rated_torque, counts_per_rev = info.counts_per_rev, mode = ?info.mode, "drive up");
        // [drive].homing_method: the drive's own reference was just set where the axis stands,
        // so a zero kept by an earlier `ctl home` (a position against the old reference) no
        // longer means anything: it is cleared, in memory and in its file.
        if let Some(h) = info.homed {
            if zeros[i] != 0.0 {
                tracing::warn!(axis = %label, kept = zeros[i], method = h.method.code(), "the drive was homed at bring-up: the zero kept from an earlier `ctl home` ({} rad of the old reference) is cleared; positions count from the drive's home", zeros[i]);
                zeros[i] = 0.0;
                let a = &axes[i];
                if let Err(e) = crate::daemon::zero::store(&a.config.daemon.state, &a.name, 0.0) {
                    tracing::warn!(axis = %label, "could not clear the kept zero's file ({e}); the next start homes the drive and clears it again");
                }
            }
        }
    }
    let mut assembly = assembly;
    for (i, (&zero, label)) in zeros.iter().zip(&labels).enumerate() {
        assembly.cycle.keep_zero(i, zero);
        if zero != 0.0 {
            tracing::info!(axis = %label, zero, "zero kept from an earlier `ctl home`: the drive's position {zero} rad counts as 0");
        }
    }
    let slowdown = shared.rt.slowdown;
    if slowdown > 1 {
        tracing::warn!(slowdown, "[rt].slowdown > 1: the loop runs every {slowdown} periods of wall time; the drive must be a virtual rotor slowed down as much. Never use this with a real axis.");
    }
    let rt_config = RtConfig {
        priority: shared.rt.priority,
        cpu: shared.rt.cpu,
        require_realtime: shared.rt.require_realtime,
        period: period * slowdown,
        cpu_dma_latency_us: shared.rt.cpu_dma_latency_us,
        ..RtConfig::default()
    };
    let mut operational = assembly
        .start(rt_config)
        .map_err(|e| RunError::Rt(e.to_string()))?;
    let handles = operational.handles();
    let startup = operational.startup();
    for w in &startup.warnings {
        tracing::warn!("REAL-TIME NOT GUARANTEED: {w}");
    }
    for ((a, label), h) in axes.iter().zip(&labels).zip(&handles.axes) {
        tracing::info!(axis = %label, gains = ?a.config.controller.gains, realtime = startup.realtime, policy = ?startup.policy, priority = startup.priority, memory_locked = startup.memory_locked, "control loop running");
        h.note_zero(zeros[h.index() as usize]);
        h.set_ring_span(ring_seconds(&a.config.daemon));
        h.set_identify_limits(identify_limits(
            &a.config,
            &operational.ends.drives[h.index() as usize],
        )?);
    }
    let set = AxisSet::new(
        axes.iter()
            .zip(&handles.axes)
            .map(|(a, h)| (a.name.clone(), h.clone() as Arc<dyn Axis>))
            .collect(),
        Some(handles.group.clone()),
    );

    let runtime = tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()
        .map_err(|e| RunError::Io(format!("cannot start the services' runtime: {e}")))?;
    let telemetry = std::mem::replace(&mut operational.ends.telemetry, rt::event_queue(1).1);
    let services = runtime.block_on(services(
        &axes,
        &labels,
        path,
        &handles.axes,
        set,
        telemetry,
        &operational,
    ));
    // Whatever ended the services, end the loop (brake, torque 0, disable) and take the drives
    // back.
    if !operational.is_finished() {
        handles.axes[0].request_shutdown();
        let give_up = rt::monotonic() + Duration::from_secs(6);
        while !operational.is_finished() && rt::monotonic() < give_up {
            std::thread::sleep(Duration::from_millis(5));
        }
        operational.stop();
    }
    let (report, stopped, _) = operational
        .join()
        .map_err(|e| RunError::Rt(e.to_string()))?;
    for (stopped, label) in stopped.shut_down(period).into_iter().zip(&labels) {
        if let Err(e) = stopped {
            tracing::error!(axis = %label, "safe stop: {e}");
        }
    }
    log_report(&report);
    let (recorders, outcome) = services?;
    for mut r in recorders {
        if let Err(e) = r.finish("daemon shutdown") {
            tracing::error!("closing the move records: {e}");
        }
    }
    let missed: u64 = handles.axes.iter().map(|h| h.status().missed).sum();
    write_loop_report(&shared.daemon.records, &report, missed);
    tracing::info!("fracaxis stopped");
    outcome
}

/// Seconds of samples the services keep of each axis: the flight recorder's span and 10 s more
/// (the scope's captures come from the same ring).
pub fn ring_seconds(daemon: &crate::config::DaemonConfig) -> f64 {
    daemon.flight_pre + daemon.flight_post + 10.0
}

/// The limits an identification move of this axis is planned within: the host torque limit in
/// force (min of [controller].torque_limit, the drive's 0x6072, else its rated torque; see
/// [`crate::limits`]), [safety].max_speed and [safety].following_error_limit.
fn identify_limits(
    config: &Config,
    info: &crate::drive::DriveInfo,
) -> Result<crate::axis::excitation::IdentifyLimits, RunError> {
    Ok(crate::axis::excitation::IdentifyLimits {
        plant: config.plant_for("identification moves")?,
        period: config.controller.period,
        torque_limit: crate::limits::TorqueLimit::at_bring_up(config, info).value,
        max_speed: config.safety.max_speed,
        following_error_limit: config.safety.following_error_limit,
    })
}

fn log_report(r: &RtReport) {
    let us = |ns: Option<u64>| ns.map(|n| n as f64 / 1e3).unwrap_or(f64::NAN);
    tracing::info!(
        cycles = r.cycles,
        overruns = r.overruns,
        missed_phases = r.missed_phases,
        latency_p50_us = us(r.latency.percentile(50.0)),
        latency_p99_us = us(r.latency.percentile(99.0)),
        latency_max_us = us(r.latency.max()),
        "control loop ended"
    );
}

/// The loop's figures for this run, as `loop.json` beside the move records.
fn write_loop_report(dir: &Path, r: &RtReport, missed: u64) {
    let us = |ns: Option<u64>| ns.map(|n| n as f64 / 1e3);
    let v = serde_json::json!({
        "cycles": r.cycles,
        "missed": missed,
        "overruns": r.overruns,
        "missed_phases": r.missed_phases,
        "latency_us": {
            "p50": us(r.latency.percentile(50.0)),
            "p99": us(r.latency.percentile(99.0)),
            "p999": us(r.latency.percentile(99.9)),
            "max": us(r.latency.max()),
        },
        "compute_us": {
            "p50": us(r.compute.percentile(50.0)),
            "p99": us(r.compute.percentile(99.0)),
            "max": us(r.compute.max()),
        },
    });
    if let Err(e) = std::fs::write(dir.join("loop.json"), format!("{v}\n")) {
        tracing::warn!("cannot write loop.json: {e}");
    }
}

type ServicesEnd = (Vec<Recorder>, Result<(), RunError>);

/// Where axis `name`'s move records go: `[daemon].records` itself for a single axis (as before
/// there were several), its subdirectory `name` when the loop drives several.
pub fn records_dir(config: &Config, name: &str, axes: usize) -> PathBuf {
    if axes == 1 {
        config.daemon.records.clone()
    } else {
        config.daemon.records.join(name)
    }
}

/// The services' event loop; returns the recorders (to close) and how the daemon should end.
async fn services(
    axes: &[RunAxis],
    labels: &[String],
    path: &Path,
    handles: &[Arc<AxisHandle>],
    set: AxisSet,
    mut telemetry: EventReceiver<Telemetry>,
    operational: &compose::Operational<SocketCanBus>,
) -> Result<ServicesEnd, RunError> {
    let notifier = Notifier::from_env();
    let shared = axes[0].config.clone();
    let period = shared.controller.period;
    let mut recorders = Vec::with_capacity(axes.len());
    for a in axes.iter() {
        let dir = records_dir(&a.config, &a.name, axes.len());
        let recorder = Recorder::new(&dir, period)
            .map_err(|e| RunError::Io(format!("records directory {}: {e}", dir.display())))?;
        recorders.push(match Predictor::of_config(&a.config) {
            Ok(p) => recorder.with_prediction(p, a.config.daemon.model_drift_pct),
            Err(e) => {
                tracing::warn!(axis = %a.name, "moves are recorded without their prediction: {e}");
                recorder
            }
        });
    }
    let socket =
        ControlSocket::bind(&shared.daemon.socket).map_err(|e| RunError::Io(e.to_string()))?;
    let mut supervisor = Supervisor {
        notifier,
        axes: axes.to_vec(),
        labels: labels.to_vec(),
        handles: handles.iter().map(|h| h.clone() as Arc<dyn Axis>).collect(),
        reviews: Reviews::new(path, Arc::new(gain_gate)),
    };
    // `ctl autotune`'s trials of gains: the running files' plants and timing, the same gate.
    supervisor
        .reviews
        .status()
        .set_trials(Arc::new(crate::daemon::trial::Trials::new(
            axes.iter().map(|a| a.config.clone()).collect(),
            Arc::new(gain_gate),
        )));
    let (stop_tx, stop_rx) = tokio::sync::oneshot::channel::<()>();
    let server =
        tokio::spawn(
            socket.serve(Arc::new(set), supervisor.reviews.status(), async move {
                let _ = stop_rx.await;
            }),
        );
    let watchdog = spawn_watchdog(notifier, handles[0].clone() as Arc<dyn Axis>);
    tracing::info!(socket = %shared.daemon.socket.display(), "ready");

    let states: Vec<(String, PathBuf)> = axes
        .iter()
        .map(|a| (a.name.clone(), a.config.daemon.state.clone()))
        .collect();
    let mut flights: Vec<FlightRecorder> = axes
        .iter()
        .map(|a| {
            let d = &a.config.daemon;
            let dir = records_dir(&a.config, &a.name, axes.len());
            FlightRecorder::new(&dir, &a.name, d.flight_pre, d.flight_post, period)
        })
        .collect();
    let absorb = |t: &Telemetry, recorders: &mut [Recorder], flights: &mut [FlightRecorder]| {
        let i = usize::from(t.axis());
        if let (Some(h), Some(r), Some(f), Some(label)) = (
            handles.get(i),
            recorders.get_mut(i),
            flights.get_mut(i),
            labels.get(i),
        ) {
            h.absorb(t);
            arm_flight(f, r, label, t);
            r.absorb(t);
            if let Telemetry::Event {
                event: AxisEvent::TuningApplied { seq, .. },
                ..
            } = t
            {
                // The event names its filter by number; the handle that handed it knows it.
                if let Some(tuning) = h.tuning_of(*seq) {
                    r.tuning_applied(tuning);
                }
            }
            log_event(label, labels, t);
            if let (
                Telemetry::Event {
                    event: AxisEvent::Zeroed { zero },
                    ..
                },
                Some((name, dir)),
            ) = (t, states.get(i))
            {
                keep_zero(label, dir, name, *zero);
            }
        }
    };
    let outcome = supervisor
        .run(
            |stopping| {
                for t in telemetry.drain() {
                    absorb(&t, &mut recorders, &mut flights);
                }
                for (h, (f, label)) in handles.iter().zip(flights.iter_mut().zip(labels)) {
                    h.note_dropped(telemetry.dropped());
                    write_flights(f, h, label, false);
                }
                if operational.is_finished() {
                    Some(if stopping {
                        Ok(())
                    } else {
                        Err(RunError::Rt("the control loop ended unexpectedly".into()))
                    })
                } else {
                    None
                }
            },
            |why| begin_stop(&notifier, &handles[0], why),
        )
        .await;
    // Drain what the loop said last (its shutdown, a final fault) into the records.
    for t in telemetry.drain() {
        absorb(&t, &mut recorders, &mut flights);
    }
    for (h, (f, label)) in handles.iter().zip(flights.iter_mut().zip(labels)) {
        write_flights(f, h, label, true);
    }
    let _ = stop_tx.send(());
    let _ = server.await;
    if let Some(w) = watchdog {
        w.abort();
    }
    Ok((recorders, outcome))
}

/// The services' handling of signals and of the reviews of the file, over the axes as the
/// control socket sees them ([`Axis`]): what `fracaxis run` does on SIGHUP, SIGTERM and SIGINT,
/// runnable without a bus (the tests drive it with stand-in axes).
pub struct Supervisor {
    /// sd_notify: READY=1 when it starts, RELOADING=1 … READY=1 around each review.
    pub notifier: Notifier,
    /// The running axes: what each was started with, its gains as last retuned.
    pub axes: Vec<AxisSetup>,
    /// Their names in the log.
    pub labels: Vec<String>,
    /// Their handles, in the same order.
    pub handles: Vec<Arc<dyn Axis>>,
    /// The reviews of the file, each on a thread of its own.
    pub reviews: Reviews,
}

impl Supervisor {
    /// Install the signal handlers, tell systemd the service is ready, and serve signals and
    /// verdicts until `tick` (called every 5 ms with whether shutdown has begun) gives the
    /// outcome. SIGTERM/SIGINT call `stop` once; SIGHUP starts a review off this thread (or
    /// asks for one more after the one that runs), and its verdict is applied here when it comes.
    pub async fn run(
        &mut self,
        mut tick: impl FnMut(bool) -> Option<Result<(), RunError>>,
        mut stop: impl FnMut(&str),
    ) -> Result<(), RunError> {
        let sig = |k| {
            signal(k).map_err(|e| RunError::Io(format!("cannot install a signal handler: {e}")))
        };
        let (mut hup, mut term, mut int) = (
            sig(SignalKind::hangup())?,
            sig(SignalKind::terminate())?,
            sig(SignalKind::interrupt())?,
        );
        let _ = self.notifier.ready();
        let _ = self.notifier.status("control loop running");
        let mut pump = tokio::time::interval(Duration::from_millis(5));
        let mut stopping = false;
        let mut asks = self.reviews.take_asks();
        loop {
            tokio::select! {
                _ = pump.tick() => {
                    if let Some(end) = tick(stopping) {
                        return end;
                    }
                }
                _ = hup.recv() => self.sighup(stopping),
                Some(ask) = next_ask(&mut asks) => self.reload_asked(ask, stopping),
                verdict = self.reviews.verdict(), if self.reviews.busy() => {
                    self.apply(verdict);
                }
                _ = term.recv(), if !stopping => {
                    stopping = true;
                    self.reviews.abandon();
                    stop("SIGTERM");
                }
                _ = int.recv(), if !stopping => {
                    stopping = true;
                    self.reviews.abandon();
                    stop("SIGINT");
                }
            }
        }
    }

    fn begin_review(&self, why: &str) {
        let _ = self.notifier.reloading();
        let _ = self.notifier.status("reviewing the configuration (reload)");
        tracing::info!("{why}: reviewing the configuration off the services thread; the loop runs on with its gains until the verdict");
    }

    fn sighup(&mut self, stopping: bool) {
        if stopping {
            tracing::info!("SIGHUP during shutdown: the file is not reviewed");
            return;
        }
        match self.reviews.request(&self.axes) {
            Asked::Started => self.begin_review("SIGHUP"),
            Asked::Queued => tracing::info!(
                "SIGHUP during a review: the file will be reviewed once more when this review ends"
            ),
            Asked::AlreadyQueued => tracing::info!(
                "SIGHUP during a review: one more review is already due after this one"
            ),
        }
    }

    /// `ctl reload`: a review as for SIGHUP, its verdict sent back to the client when it ends.
    fn reload_asked(&mut self, ask: ReloadAsk, stopping: bool) {
        if stopping {
            let _ = ask.send(crate::daemon::protocol::error_reply(
                "the daemon is stopping: the file is not reviewed",
            ));
            return;
        }
        match self.reviews.request_for(&self.axes, ask) {
            Asked::Started => self.begin_review("ctl reload"),
            Asked::Queued | Asked::AlreadyQueued => tracing::info!(
                "ctl reload during a review: its verdict comes from the review after this one"
            ),
        }
    }

    /// A review's verdict: each axis' valid new gains to its loop, each refusal logged (that
    /// axis keeps its running gains), the verdict to the `ctl reload`s that wait for it; then
    /// READY=1, and the review a SIGHUP or `ctl reload` asked for meanwhile.
    fn apply(&mut self, verdict: FileVerdict) {
        let refused = |label: &str, e: &dyn std::fmt::Display, g: &crate::control::Gains| tracing::error!(axis = %label, reload = "refused", reason = %e, gains = ?g, "reload refused: {e}; the running gains are kept");
        let outcome = |a: &AxisSetup, verdict, reason: Option<String>, margins| AxisReload {
            axis: a.name.clone(),
            verdict,
            reason,
            gains: a.config.controller.gains,
            filter: a.config.controller.filter,
            margins,
        };
        let mut report = Vec::with_capacity(self.axes.len());
        let file_refused = match verdict {
            Err(e) => {
                for (a, label) in self.axes.iter().zip(&self.labels) {
                    refused(label, &e, &a.config.controller.gains);
                    report.push(outcome(a, "refused", Some(e.to_string()), None));
                }
                Some(e.to_string())
            }
            Ok(verdicts) => {
                let status = self.reviews.status();
                let trials = status.trials();
                for (i, (((a, label), h), v)) in self
                    .axes
                    .iter_mut()
                    .zip(&self.labels)
                    .zip(&self.handles)
                    .zip(verdicts)
                    .enumerate()
                {
                    match v {
                        Ok(r)
                            if r.gains == a.config.controller.gains
                                && r.filter == a.config.controller.filter =>
                        {
                            a.raw = r.raw;
                            report.push(outcome(a, "unchanged", None, Some(r.margins)));
                        }
                        // A trial's restore must not undo a reload: the file is reviewed again later.
                        Ok(_) if trials.is_some_and(|t| t.is_active(i)) => {
                            let e = "a trial of gains (ctl autotune) runs on this axis: reload again when it ends";
                            refused(label, &e, &a.config.controller.gains);
                            report.push(outcome(a, "refused", Some(e.into()), None));
                        }
                        Ok(r) => match h.retune(LiveTuning {
                            gains: r.gains,
                            filter: r.filter,
                        }) {
                            Ok(()) => {
                                a.config.controller.gains = r.gains;
                                a.config.controller.filter = r.filter;
                                a.raw = r.raw;
                                tracing::info!(axis = %label, reload = "applied", gains = ?r.gains, filter = ?r.filter, "reload: new gains handed to the loop, with [controller.filter] (bumpless, at the next cycle)");
                                report.push(outcome(a, "applied", None, Some(r.margins)));
                            }
                            Err(e) => {
                                refused(label, &e, &a.config.controller.gains);
                                report.push(outcome(a, "refused", Some(e.to_string()), None));
                            }
                        },
                        Err(e) => {
                            refused(label, &e, &a.config.controller.gains);
                            report.push(outcome(a, "refused", Some(e.to_string()), None));
                        }
                    }
                }
                None
            }
        };
        self.reviews
            .answer(&verdict_reply(&report, file_refused.as_deref()));
        let _ = self.notifier.ready();
        let _ = self.notifier.status("control loop running");
        if self.reviews.finish(&self.axes) {
            self.begin_review("a SIGHUP came during the last review");
        }
    }
}

/// The next `ctl reload`, if this loop serves them; never ready otherwise.
async fn next_ask(asks: &mut Option<ReloadAsks>) -> Option<ReloadAsk> {
    match asks {
        Some(a) => Some(a.next().await),
        None => std::future::pending().await,
    }
}

fn begin_stop(notifier: &Notifier, handle: &AxisHandle, why: &str) {
    tracing::info!("{why}: stopping (a moving axis is braked first; then torque 0, drive disabled, NMT pre-operational)");
    let _ = notifier.stopping();
    handle.request_shutdown();
}

/// Keep axis `name`'s new zero in the state directory `dir`; a failure is logged loudly (the
/// loop runs on with the zero, but a restart would not find it).
fn keep_zero(label: &str, dir: &Path, name: &str, zero: f64) {
    match crate::daemon::zero::store(dir, name, zero) {
        Ok(()) => {
            tracing::info!(axis = %label, zero, file = %crate::daemon::zero::path(dir, name).display(), "zero kept for the next start")
        }
        Err(e) => {
            tracing::error!(axis = %label, zero, "cannot keep the zero in {}: {e}; it applies until the daemon stops, and a restart will not find it", dir.display())
        }
    }
}

/// A fault (or the end of a move by a fault, which comes first in the same cycle) arms the
/// axis' flight recorder, whose file's name the move's record and the log name at once.
fn arm_flight(f: &mut FlightRecorder, r: &mut Recorder, label: &str, t: &Telemetry) {
    match *t {
        Telemetry::Event {
            k,
            event:
                AxisEvent::MoveEnded {
                    end: MoveEnd::Fault(fault),
                    ..
                },
            ..
        } => r.set_flight(f.arm(k, &fault.to_string())),
        Telemetry::Event {
            k,
            event: AxisEvent::Fault(fault),
            ..
        } => {
            let file = f.arm(k, &fault.to_string());
            let (pre, post) = f.counts();
            tracing::info!(axis = %label, cycle = k, flight_record = %file, "the fault's flight record ({pre} samples before it, its own, {post} after) is written to {file} once they have come");
        }
        _ => {}
    }
}

/// Write the axis' flight records whose samples have come (all of them with `finish`).
fn write_flights(f: &mut FlightRecorder, h: &AxisHandle, label: &str, finish: bool) {
    for w in f.poll(h.ring_newest(), finish, |a, b| h.ring_range(a, b)) {
        match w {
            Ok(w) => {
                let file = w
                    .csv
                    .file_name()
                    .map(|n| n.to_string_lossy().into_owned())
                    .unwrap_or_default();
                tracing::info!(axis = %label, cycle = w.k, samples = w.samples, csv = %w.csv.display(), svg = %w.svg.display(), "flight record written");
                h.note_flight(file);
            }
            Err(e) => tracing::error!(axis = %label, "flight record lost: {e}"),
        }
    }
}

/// The axis as the log names it (journal field `AXIS`): interface and drive node, "vcan0/1",
/// and its name when the loop drives several, "vcan0/2 b".
fn axis_label(name: &str, config: &Config, axes: usize) -> String {
    let node = format!(
        "{}/{}",
        config.drive.interface.as_str(),
        config.drive.node_id
    );
    if axes == 1 {
        node
    } else {
        format!("{node} {name}")
    }
}

/// The fault's kind as a stable word (its serde tag: "heartbeat-lost", "emcy" …), for the
/// journal field `FAULT_KIND`.
fn fault_kind(f: &FaultKind) -> String {
    serde_json::to_value(f)
        .ok()
        .and_then(|v| v.get("kind").and_then(|k| k.as_str()).map(str::to_string))
        .unwrap_or_else(|| format!("{f:?}"))
}

fn log_event(axis: &str, labels: &[String], t: &Telemetry) {
    let Telemetry::Event { k, event, .. } = *t else {
        return;
    };
    let name = |a: u8| labels.get(usize::from(a)).map_or("?", String::as_str);
    match event {
        AxisEvent::Enabled => {
            tracing::info!(axis, cycle = k, "drive enabled: holding position")
        }
        AxisEvent::Fault(f) => tracing::error!(
            axis,
            cycle = k,
            fault_kind = %fault_kind(&f),
            emcy_code = %match f { FaultKind::Emcy { code } => format!("0x{code:04X}"), _ => String::new() },
            "FAULT: {f}: torque 0, drive disabled; send fault-reset to resume"
        ),
        AxisEvent::Refused(r) => tracing::warn!(axis, cycle = k, "request refused: {r}"),
        AxisEvent::TuningApplied { gains, seq } => tracing::info!(axis, cycle = k, gains = ?gains, tuning = seq, "new gains in effect, with the filter handed with them"),
        AxisEvent::TuningRefused { seq } => tracing::error!(
            axis,
            cycle = k,
            tuning = seq,
            "the law refused the new gains and filter; the old ones are kept"
        ),
        AxisEvent::Zeroed { zero } => tracing::info!(
            axis,
            cycle = k,
            zero,
            "current position is zero: the drive's position {zero} rad counts as 0 from now on"
        ),
        AxisEvent::FeedbackMissed { consecutive } => {
            tracing::warn!(axis, cycle = k, consecutive, "TPDO2 (velocity and torque actual) missed: the record's cells of this cycle are empty")
        }
        AxisEvent::TpdoMissed { consecutive } => {
            tracing::warn!(axis, cycle = k, consecutive, "TPDO1 missed: the loop stepped on the predicted position")
        }
        AxisEvent::MoveStarted { id, target } => {
            tracing::info!(axis, cycle = k, id, target, "move started")
        }
        AxisEvent::MoveEnded { id, end } => tracing::info!(axis, cycle = k, id, end = ?end, "move ended"),
        AxisEvent::ShutdownBraking { speed } => tracing::info!(
            axis,
            cycle = k,
            speed,
            "shutdown: the axis moves at {speed:.2} rad/s; braking on the host-side ramp ([trajectory].accel) under the running law before disabling"
        ),
        AxisEvent::ShutDown => {
            tracing::info!(axis, cycle = k, "loop shut down: torque 0, drive disabled")
        }
        AxisEvent::MovesRefused { axis: a, why } => tracing::warn!(
            axis,
            cycle = k,
            "moves together refused: axis {} cannot move ({why}); none started",
            name(a)
        ),
        AxisEvent::TravelStopping { limit, position } => tracing::error!(
            axis,
            cycle = k,
            limit,
            position,
            "soft travel limit {limit} rad crossed at {position} rad: braking to a stop on the host-side ramp, then fault"
        ),
        AxisEvent::PeerStopping { axis: a } => tracing::warn!(
            axis,
            cycle = k,
            "axis {} faulted: braking this axis to a stop, then disabling it (fault policy: stop all)",
            name(a)
        ),
    }
}
