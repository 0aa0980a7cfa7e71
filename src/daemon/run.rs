//! `fracaxis run`: the daemon's life from configuration to exit.
//!
//! 1. Load and validate the configuration; set up logging; the gains must pass the gain gate
//!    (continuous and sampled loop stable, M_s within `[safety].max_sensitivity`).
//! 2. Open the CAN interface and bring the drive up (SDO configuration, PDO mapping, NMT start).
//! 3. Build the law and the servo, start the SCHED_FIFO thread with the [`AxisCycle`].
//! 4. On one tokio thread: the control socket, the telemetry pump (status, move records, log
//!    lines of the RT side's events), the systemd notifications and watchdog, and the signals —
//!    SIGHUP reviews the file (the same gate) and hands valid gains to the loop, SIGTERM/SIGINT shut down.
//! 5. Shutdown: the loop sends torque 0 with Disable voltage and ends; the drive is put into NMT
//!    pre-operational; open records are closed; the loop's figures are logged and written.
//!
//! Everything here runs outside the real-time thread; it never touches the bus while the loop
//! runs.

use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::time::Duration;

use thiserror::Error;
use tokio::signal::unix::{signal, SignalKind};

use crate::axis::{monotonic, AxisCycle, AxisEvent, AxisHandle, MoveEnd, Telemetry};
use crate::bus::socketcan::SocketCanBus;
use crate::config::{Config, ConfigError};
use crate::control::Law;
use crate::daemon::axis::Axis;
use crate::daemon::control_socket::ControlSocket;
use crate::daemon::notify::{spawn_watchdog, Notifier};
use crate::daemon::records::{MoveOutcome, Recorder, TraceSample};
use crate::daemon::reload::{gain_gate, review_reload};
use crate::drive::{Drive, DriveSettings};
use crate::rt::{self, EventReceiver, RtConfig, RtReport};
use crate::servo::{FaultKind, Servo, ServoConfig};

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

fn servo_for(config: &Config, rated_torque: f64, counts_per_rev: u32) -> Result<Servo, RunError> {
    let c = &config.controller;
    let servo = ServoConfig::for_axis(config, c.period, rated_torque, counts_per_rev)
        .map_err(RunError::Setup)?;
    let law = Law::new(c.gains, c.period, c.memory, c.torque_limit)
        .map_err(|e| RunError::Setup(format!("control law: {e}")))?;
    Ok(Servo::new(servo, law))
}

/// Run the daemon with the configuration at `path` until SIGTERM/SIGINT (Ok) or a failure (Err).
pub fn run(path: &Path) -> Result<(), RunError> {
    let mut config = Config::load(path)?;
    // The gain gate needs the plant, at start and at every reload.
    let plant = config.plant_for("fracaxis run (the gain gate at start and on every reload)")?;
    if let Err(e) = crate::daemon::logging::init(&config.daemon.log_level) {
        eprintln!("fracaxis: logging: {e}");
    }
    // The gains must pass the gate before anything touches the bus.
    gain_gate(&config.controller.gains, &plant, &config).map_err(|e| {
        RunError::Setup(format!(
            "{}: the gains are refused by the gain gate: {e}",
            path.display()
        ))
    })?;
    let period = Duration::from_secs_f64(config.controller.period);
    let iface = config.drive.interface.as_str().to_string();
    tracing::info!(config = %path.display(), law = config.controller.gains.law_name(), period_ms = config.controller.period * 1e3, interface = %iface, "fracaxis starting");

    let bus = SocketCanBus::open(&iface).map_err(|e| RunError::Bus {
        iface: iface.clone(),
        message: e.to_string(),
    })?;
    let settings = DriveSettings::from_config(&config.drive);
    let drive =
        Drive::bring_up(bus, settings, monotonic).map_err(|e| RunError::BringUp(e.to_string()))?;
    let info = *drive.info();
    drive.warn_if_config_differs(config.drive.rated_torque, config.drive.counts_per_rev);
    tracing::info!(axis = %axis_label(&config), rated_torque_nm = info.rated_torque, counts_per_rev = info.counts_per_rev, mode = ?info.mode, "drive up");

    let servo = servo_for(&config, info.rated_torque, info.counts_per_rev)?;
    let gains = config.controller.gains;
    let (req_tx, req_rx) = rt::event_queue(64);
    let (gains_tx, gains_rx) = rt::mailbox(gains);
    let (tel_tx, tel_rx) = rt::event_queue(1 << 15);
    // In lockstep the drive's physics wait for each SYNC: a late cycle costs time, not accuracy.
    let overrun_limit = if config.drive.lockstep {
        tracing::warn!("[drive].lockstep = true: the drive must be a lockstep simulation (virtual-rotor --lockstep); overruns do not fault. Never use this with a real axis.");
        u32::MAX
    } else {
        config.safety.overrun_limit
    };
    let cycle = AxisCycle::new(
        drive,
        servo,
        req_rx,
        gains_rx,
        tel_tx,
        config.controller.period,
        overrun_limit,
    );
    let rt_config = RtConfig {
        priority: config.rt.priority,
        cpu: config.rt.cpu,
        require_realtime: config.rt.require_realtime,
        period,
        ..RtConfig::default()
    };
    let rt_handle = rt::spawn(rt_config, cycle).map_err(|e| RunError::Rt(e.to_string()))?;
    let startup = rt_handle.startup();
    for w in &startup.warnings {
        tracing::warn!("REAL-TIME NOT GUARANTEED: {w}");
    }
    tracing::info!(axis = %axis_label(&config), gains = ?gains, realtime = startup.realtime, policy = ?startup.policy, priority = startup.priority, memory_locked = startup.memory_locked, "control loop running");
    let handle = Arc::new(AxisHandle::new(
        req_tx,
        gains_tx,
        rt_handle.stats().clone(),
        gains,
        config.controller.period,
    ));
    // Identification moves (`ctl identify`) are planned with the model and checked against the
    // torque limit the drive will really meet: [controller].torque_limit, else the rated torque.
    handle.set_identify_limits(crate::daemon::excitation::IdentifyLimits {
        plant,
        period: config.controller.period,
        torque_limit: config
            .controller
            .torque_limit
            .map_or(info.rated_torque, |l| l.min(info.rated_torque)),
        max_speed: config.safety.max_speed,
    });

    let runtime = tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()
        .map_err(|e| RunError::Io(format!("cannot start the services' runtime: {e}")))?;
    let services = runtime.block_on(services(
        &mut config,
        path,
        handle.clone(),
        tel_rx,
        &rt_handle,
    ));
    // Whatever ended the services, end the loop (torque 0, disable) and take the drive back.
    if !rt_handle.is_finished() {
        handle.request_shutdown();
        let give_up = monotonic() + Duration::from_secs(1);
        while !rt_handle.is_finished() && monotonic() < give_up {
            std::thread::sleep(Duration::from_millis(5));
        }
        rt_handle.stop();
    }
    let (report, cycle) = rt_handle.join().map_err(|e| RunError::Rt(e.to_string()))?;
    let mut drive = cycle.into_drive();
    if let Err(e) = drive.safe_stop(monotonic, period) {
        tracing::error!("safe stop: {e}");
    }
    log_report(&report);
    let (recorder, outcome) = services?;
    if let Some(mut r) = recorder {
        if let Err(e) = r.finish("daemon shutdown") {
            tracing::error!("closing the move records: {e}");
        }
        write_loop_report(&config.daemon.records, &report, handle.status().missed);
    }
    tracing::info!("fracaxis stopped");
    outcome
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

type ServicesEnd = (Option<Recorder>, Result<(), RunError>);

/// The services' event loop; returns the recorder (to close) and how the daemon should end.
async fn services(
    config: &mut Config,
    path: &Path,
    handle: Arc<AxisHandle>,
    mut telemetry: EventReceiver<Telemetry>,
    rt_handle: &rt::RtHandle<AxisCycle<SocketCanBus>>,
) -> Result<ServicesEnd, RunError> {
    let notifier = Notifier::from_env();
    let axis_label = axis_label(config);
    let records_dir: PathBuf = config.daemon.records.clone();
    let mut recorder = Recorder::new(&records_dir, config.controller.period)
        .map_err(|e| RunError::Io(format!("records directory {}: {e}", records_dir.display())))?;
    let socket =
        ControlSocket::bind(&config.daemon.socket).map_err(|e| RunError::Io(e.to_string()))?;
    let (stop_tx, stop_rx) = tokio::sync::oneshot::channel::<()>();
    let axis: Arc<dyn Axis> = handle.clone();
    let server = tokio::spawn(socket.serve(axis.clone(), async move {
        let _ = stop_rx.await;
    }));
    let watchdog = spawn_watchdog(notifier, axis.clone());
    let sig =
        |k| signal(k).map_err(|e| RunError::Io(format!("cannot install a signal handler: {e}")));
    let (mut hup, mut term, mut int) = (
        sig(SignalKind::hangup())?,
        sig(SignalKind::terminate())?,
        sig(SignalKind::interrupt())?,
    );
    let _ = notifier.ready();
    let _ = notifier.status("control loop running");
    tracing::info!(socket = %config.daemon.socket.display(), "ready");

    let mut pump = tokio::time::interval(Duration::from_millis(5));
    let mut stopping = false;
    let outcome = loop {
        tokio::select! {
            _ = pump.tick() => {
                for t in telemetry.drain() {
                    handle.absorb(&t);
                    record(&mut recorder, &t, config.controller.period);
                    log_event(&axis_label, &t);
                }
                if rt_handle.is_finished() {
                    break if stopping { Ok(()) } else {
                        Err(RunError::Rt("the control loop ended unexpectedly".into()))
                    };
                }
            }
            _ = hup.recv() => {
                let _ = notifier.reloading();
                match review_reload(config, path, gain_gate) {
                    Ok(g) => match handle.set_gains(g) {
                        Ok(()) => {
                            config.controller.gains = g;
                            tracing::info!(axis = %axis_label, reload = "applied", gains = ?g, "reload: new gains handed to the loop (bumpless, at the next cycle)");
                        }
                        Err(e) => tracing::error!(axis = %axis_label, reload = "refused", reason = %e, gains = ?config.controller.gains, "reload refused: {e}; the running gains are kept"),
                    },
                    Err(e) => tracing::error!(axis = %axis_label, reload = "refused", reason = %e, gains = ?config.controller.gains, "reload refused: {e}; the running gains are kept"),
                }
                let _ = notifier.ready();
            }
            _ = term.recv(), if !stopping => { stopping = true; begin_stop(&notifier, &handle, "SIGTERM"); }
            _ = int.recv(), if !stopping => { stopping = true; begin_stop(&notifier, &handle, "SIGINT"); }
        }
    };
    // Drain what the loop said last (its shutdown, a final fault) into the records.
    for t in telemetry.drain() {
        handle.absorb(&t);
        record(&mut recorder, &t, config.controller.period);
        log_event(&axis_label, &t);
    }
    let _ = stop_tx.send(());
    let _ = server.await;
    if let Some(w) = watchdog {
        w.abort();
    }
    Ok((Some(recorder), outcome))
}

fn begin_stop(notifier: &Notifier, handle: &AxisHandle, why: &str) {
    tracing::info!("{why}: stopping (a moving axis is braked first; then torque 0, drive disabled, NMT pre-operational)");
    let _ = notifier.stopping();
    handle.request_shutdown();
}

fn record(recorder: &mut Recorder, t: &Telemetry, period: f64) {
    let sample = match *t {
        Telemetry::Sample(s) if s.move_id != 0 => TraceSample {
            move_id: s.move_id,
            k: s.k,
            mark: crate::daemon::records::Mark::Sample,
            t: s.t,
            theta_ref: s.reference,
            theta: s.position,
            error: s.error,
            torque: s.torque,
            latency_us: (s.latency_ns / 1000).min(u32::MAX as u64) as u32,
        },
        Telemetry::Event {
            k,
            event: AxisEvent::MoveStarted { id, .. },
        } => TraceSample::start(id, k, k as f64 * period),
        Telemetry::Event {
            k,
            event: AxisEvent::MoveEnded { id, end },
        } => {
            let outcome = match end {
                MoveEnd::Completed => MoveOutcome::Completed,
                MoveEnd::Stopped => MoveOutcome::Stopped,
                MoveEnd::Fault(f) => MoveOutcome::Fault(f.label()),
                MoveEnd::Shutdown => MoveOutcome::Fault("daemon shutdown"),
            };
            TraceSample::end(id, k, k as f64 * period, outcome)
        }
        _ => return,
    };
    if let Err(e) = recorder.record(sample) {
        tracing::error!("move record: {e}");
    }
}

/// The axis as the log names it (journal field `AXIS`): interface and drive node, "vcan0/1".
fn axis_label(config: &Config) -> String {
    format!(
        "{}/{}",
        config.drive.interface.as_str(),
        config.drive.node_id
    )
}

/// The fault's kind as a stable word (its serde tag: "heartbeat-lost", "emcy" …), for the
/// journal field `FAULT_KIND`.
fn fault_kind(f: &FaultKind) -> String {
    serde_json::to_value(f)
        .ok()
        .and_then(|v| v.get("kind").and_then(|k| k.as_str()).map(str::to_string))
        .unwrap_or_else(|| format!("{f:?}"))
}

fn log_event(axis: &str, t: &Telemetry) {
    let Telemetry::Event { k, event } = *t else {
        return;
    };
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
        AxisEvent::Refused(r) => tracing::warn!(cycle = k, "request refused: {r}"),
        AxisEvent::GainsApplied(g) => tracing::info!(cycle = k, gains = ?g, "new gains in effect"),
        AxisEvent::GainsRefused => tracing::error!(
            cycle = k,
            "the law refused the new gains; the old ones are kept"
        ),
        AxisEvent::TpdoMissed { consecutive } => {
            tracing::warn!(cycle = k, consecutive, "TPDO1 missed: the loop stepped on the predicted position")
        }
        AxisEvent::MoveStarted { id, target } => {
            tracing::info!(cycle = k, id, target, "move started")
        }
        AxisEvent::MoveEnded { id, end } => tracing::info!(cycle = k, id, end = ?end, "move ended"),
        AxisEvent::ShutdownBraking { speed } => tracing::info!(
            cycle = k,
            speed,
            "shutdown: the axis moves at {speed:.2} rad/s; braking on the host-side ramp ([trajectory].accel) under the running law before disabling"
        ),
        AxisEvent::ShutDown => {
            tracing::info!(cycle = k, "loop shut down: torque 0, drive disabled")
        }
    }
}
