//! Trial gains: proposed gains (and torque filter) run for the length of one excitation, then
//! the running ones back — what `fracaxis ctl autotune` measures before it writes anything.
//!
//! `{"cmd":"trial","gains":{…},"filter":{…},"excite","amplitude","duration","band","axis"}` (the
//! keys of `identify` but `record`; `filter` as `[controller.filter]` is written, optional: the
//! running filter when absent) holds its connection for the whole trial and answers two lines:
//! 1. when the trial gains are in force and the excitation has been handed to the loop:
//!    `{"ok":true,"trial":{"gains","filter","running","running_filter","margins":{"ms",
//!    "pm_deg","gm_db","crossover","delay_periods"},"plan":{…the identify plan…}}}` (or
//!    `{"ok":false,"error"}`, nothing changed);
//! 2. when it ends and the running gains and filter are back in force:
//!    `{"ok":true,"trial_end":{"ended":"completed","restored":{…gains},"restored_filter"}}`, or
//!    `{"ok":false,"error","trial_end":{"ended":"fault"|"stopped"|"not-started"|"overran",
//!    "detail","restored","restored_filter"}}`.
//!
//! The rules, each a refusal before anything changes: the axis holds still; no review of the file
//! runs and no other trial runs on the axis; the law is the running one and PI^λD^μ keeps its
//! orders (the daemon changes neither live: a reload refuses them likewise); the gains pass the
//! daemon's gain gate with the running file's plant, period, memory, torque timing and
//! `[safety].max_sensitivity`, the trial's filter in the loop — the very check of start and
//! reload. Gains and filter change through the axis' tuning mailbox, together and bumplessly, as
//! a reload's do; the RT side gets nothing new. The running
//! gains come back when the excitation ends, when the axis faults, when the client disconnects
//! (the excitation is stopped first) or when the excitation overruns its plan. While a trial
//! runs, a reload's new gains for that axis are refused (the review names the trial), so the
//! restore never undoes a reload.
//!
//! It must not write files, touch the configuration, or block the services thread: the gate
//! runs on a blocking thread, every wait is a tokio sleep.

use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use serde_json::{json, Value};
use tokio::io::{AsyncRead, AsyncReadExt, AsyncWrite, AsyncWriteExt};

use crate::axis::excitation::IdentifySpec;
use crate::axis::service::{Axis, AxisCommand, AxisSet, AxisState};
use crate::config::Config;
use crate::control::{FilterSpec, Gains, LiveTuning};
use crate::daemon::protocol::error_reply;
use crate::daemon::reload::{Gate, GateMargins, ReloadStatus};

/// How often the trial looks at the axis.
const POLL: Duration = Duration::from_millis(10);

/// The trial's request, as [`crate::daemon::protocol::Request::Trial`] carries it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TrialSpec {
    /// The gains to try.
    pub gains: Gains,
    /// The torque filter to try with them (`None`: the running one).
    pub filter: Option<FilterSpec>,
    /// The excitation, as `identify` takes it (`record` unused: the client reads the samples).
    pub excitation: IdentifySpec,
}

/// What trials need of the running daemon: per axis (the [`AxisSet`]'s order) the running
/// configuration (plant, period, memory, torque timing, safety: none of them live, so fixed for
/// the daemon's life) and the gate of start and reload; which axes run a trial now.
pub struct Trials {
    configs: Vec<Config>,
    gate: Gate,
    active: Vec<AtomicBool>,
}

impl std::fmt::Debug for Trials {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Trials")
            .field("axes", &self.configs.len())
            .field("active", &self.active)
            .finish()
    }
}

/// Marks an axis' trial active; clears it when dropped (whatever way the trial ends).
struct Claim<'a>(&'a AtomicBool);

impl Drop for Claim<'_> {
    fn drop(&mut self) {
        self.0.store(false, Ordering::Release);
    }
}

impl Trials {
    /// Trials on the axes whose running configurations are `configs`, gains checked by `gate`.
    pub fn new(configs: Vec<Config>, gate: Gate) -> Self {
        let active = configs.iter().map(|_| AtomicBool::new(false)).collect();
        Self {
            configs,
            gate,
            active,
        }
    }

    /// Whether a trial runs on axis `i` (a reload must not hand it gains meanwhile).
    pub fn is_active(&self, i: usize) -> bool {
        self.active
            .get(i)
            .is_some_and(|a| a.load(Ordering::Acquire))
    }

    fn claim(&self, i: usize) -> Option<Claim<'_>> {
        let a = self.active.get(i)?;
        a.compare_exchange(false, true, Ordering::AcqRel, Ordering::Acquire)
            .ok()
            .map(|_| Claim(a))
    }
}

/// The orders of PI^λD^μ (`None` for the other laws).
fn orders(g: &Gains) -> Option<(f64, f64)> {
    match g {
        Gains::PiLambdaDMu(x) => Some((x.lambda, x.mu)),
        _ => None,
    }
}

/// Why `gains` cannot be tried in place of `running` (law and orders), before the gate.
pub fn law_refusal(running: &Gains, gains: &Gains) -> Option<String> {
    if std::mem::discriminant(running) != std::mem::discriminant(gains) {
        return Some(format!(
            "the axis runs the {} law and the trial's gains are {}: the daemon changes laws only \
             by a restart, so a trial (and a reload) keeps the running law",
            running.law_name(),
            gains.law_name()
        ));
    }
    if orders(running) != orders(gains) {
        return Some(format!(
            "PI^λD^μ's orders size the law's weight tables and are not live: the axis runs λ, μ = \
             {:?}, the trial asks for {:?}",
            orders(running).unwrap_or_default(),
            orders(gains).unwrap_or_default()
        ));
    }
    None
}

/// How a trial's excitation ended.
#[derive(Debug, Clone, PartialEq)]
enum Ended {
    Completed,
    Fault(String),
    Stopped,
    NotStarted,
    Overran,
    ClientGone,
}

impl Ended {
    fn word(&self) -> &'static str {
        match self {
            Ended::Completed => "completed",
            Ended::Fault(_) => "fault",
            Ended::Stopped => "stopped",
            Ended::NotStarted => "not-started",
            Ended::Overran => "overran",
            Ended::ClientGone => "client-gone",
        }
    }

    fn detail(&self) -> String {
        match self {
            Ended::Completed => "the excitation ran to its end".into(),
            Ended::Fault(r) => format!("the axis faulted during the trial: {r}"),
            Ended::Stopped => "the excitation was stopped before its end (ctl stop)".into(),
            Ended::NotStarted => "the loop did not begin the excitation".into(),
            Ended::Overran => {
                "the excitation ran past its planned cycles (or the loop stalled); it was stopped"
                    .into()
            }
            Ended::ClientGone => "the client disconnected; the excitation was stopped".into(),
        }
    }
}

/// The longest wait for the loop to confirm a gain change: 2 s, or 200 periods on a slow loop.
fn confirm_wait(period: f64) -> Duration {
    Duration::from_secs_f64((200.0 * period).max(2.0))
}

/// Wait until the axis reports `tuning` in force (the loop's confirmation), at most `wait`.
async fn confirmed(axis: &dyn Axis, tuning: &LiveTuning, wait: Duration) -> bool {
    let start = Instant::now();
    loop {
        let s = axis.status();
        if s.gains == tuning.gains && s.filter == tuning.filter {
            return true;
        }
        if start.elapsed() > wait {
            return false;
        }
        tokio::time::sleep(POLL).await;
    }
}

async fn send(write: &mut (impl AsyncWrite + Unpin), v: &Value) -> std::io::Result<()> {
    let mut s = v.to_string();
    s.push('\n');
    write.write_all(s.as_bytes()).await?;
    write.flush().await
}

fn margins_json(m: &GateMargins) -> Value {
    json!(m)
}

/// Serve one trial on its connection: the checks, the trial gains, the excitation, the wait for
/// its end (or the client's going), the running gains back; both reply lines written to `write`.
/// `read` is the connection's reading side: its end (or an error) is the client gone.
pub async fn serve(
    axes: &AxisSet,
    reload: &ReloadStatus,
    spec: TrialSpec,
    axis_name: Option<&str>,
    read: &mut (impl AsyncRead + Unpin),
    write: &mut (impl AsyncWrite + Unpin),
) -> std::io::Result<()> {
    let axis = match axes.pick(axis_name) {
        Ok(a) => a,
        Err(e) => return send(write, &error_reply(&e.to_string())).await,
    };
    let started = match begin(axes, reload, &spec, axis_name).await {
        Ok(s) => s,
        Err(e) => return send(write, &error_reply(&e)).await,
    };
    let Started {
        index,
        claim,
        running,
        first,
        deadline,
        period,
    } = started;
    if let Err(e) = send(write, &first).await {
        // Nobody to measure for: end it now.
        let _ = axis.command(AxisCommand::Stop);
        restore(axis, &running, period).await;
        drop(claim);
        return Err(e);
    }
    let ended = watch(axis, read, deadline, period).await;
    if matches!(ended, Ended::ClientGone | Ended::Overran) {
        let _ = axis.command(AxisCommand::Stop);
    }
    let back = restore(axis, &running, period).await;
    drop(claim);
    tracing::info!(axis = index, ended = ended.word(), restored = back, gains = ?running.gains, filter = ?running.filter, "trial: {}; the running gains handed back, with their filter", ended.detail());
    if ended == Ended::ClientGone {
        return Ok(());
    }
    let end = json!({"ended": ended.word(), "detail": ended.detail(), "restored": running.gains, "restored_filter": running.filter});
    let reply = match (&ended, back) {
        (Ended::Completed, true) => json!({"ok": true, "trial_end": end}),
        (_, true) => {
            json!({"ok": false, "error": format!("trial ended early: {}; the running gains are back in force", ended.detail()), "trial_end": end})
        }
        (_, false) => {
            json!({"ok": false, "error": format!("trial: {}; the running gains were handed back but the loop did not confirm them within {} s (see `fracaxis ctl status`)", ended.detail(), confirm_wait(period).as_secs_f64()), "trial_end": end})
        }
    };
    send(write, &reply).await
}

struct Started<'a> {
    index: usize,
    claim: Claim<'a>,
    running: LiveTuning,
    first: Value,
    deadline: Deadline,
    period: f64,
}

/// The excitation's allowance in the loop's cycles ([`Axis::progressed`]) from `start`.
#[derive(Debug, Clone, Copy)]
struct Deadline {
    start: u64,
    cycles: u64,
}

/// Wall time without a single cycle after which the loop is taken as stalled.
const STALL: Duration = Duration::from_secs(10);

/// The checks, the gains handed and confirmed, the excitation handed: the first reply line.
async fn begin<'a>(
    axes: &AxisSet,
    reload: &'a ReloadStatus,
    spec: &TrialSpec,
    axis_name: Option<&str>,
) -> Result<Started<'a>, String> {
    let trials = reload
        .trials()
        .ok_or("trial: this daemon runs no trials of gains")?;
    let axis = axes.pick(axis_name).map_err(|e| e.to_string())?;
    let index = match axis_name {
        Some(n) => axes.index(n).map_err(|e| e.to_string())?,
        None => 0,
    };
    let config = trials
        .configs
        .get(index)
        .ok_or("trial: the daemon has no configuration for this axis")?;
    let claim = trials
        .claim(index)
        .ok_or("trial refused: another trial runs on this axis")?;
    if let Some(r) = reload.describe() {
        return Err(format!(
            "trial refused: a review of the configuration file is {r}; try again when it ends"
        ));
    }
    let status = axis.status();
    if status.state != AxisState::Holding {
        return Err(format!(
            "trial refused: the axis is {}; a trial starts from holding",
            status.state.word()
        ));
    }
    let running = LiveTuning {
        gains: status.gains,
        filter: status.filter,
    };
    if let Some(why) = law_refusal(&running.gains, &spec.gains) {
        return Err(format!("trial refused: {why}"));
    }
    let trial = LiveTuning {
        gains: spec.gains,
        filter: spec.filter.unwrap_or(running.filter),
    };
    let period = config.controller.period;
    trial
        .filter
        .check(period)
        .map_err(|e| format!("trial refused: the filter: [controller.filter]: {e}"))?;
    let plant = config.plant.ok_or(
        "trial refused: the running file has no [plant], which the gain gate needs".to_string(),
    )?;
    let (gate, gains, mut cfg) = (trials.gate.clone(), spec.gains, config.clone());
    cfg.controller.filter = trial.filter;
    let margins = tokio::task::spawn_blocking(move || gate(&gains, &plant, &cfg))
        .await
        .map_err(|e| format!("trial: the gain gate did not finish: {e}"))?
        .map_err(|e| format!("trial refused: new gains refused by the gain gate: {e}"))?;
    axis.retune(trial)
        .map_err(|e| format!("trial refused: {e}"))?;
    if !confirmed(axis, &trial, confirm_wait(period)).await {
        let back = restore(axis, &running, period).await;
        return Err(format!(
            "trial: the loop did not confirm the trial gains within {} s; the running gains {}",
            confirm_wait(period).as_secs_f64(),
            if back {
                "are back in force"
            } else {
                "were handed back (unconfirmed)"
            }
        ));
    }
    tracing::info!(axis = index, gains = ?spec.gains, filter = ?trial.filter, ms = margins.ms, pm_deg = margins.pm_deg, "trial: gains in force for one excitation (bumpless), the running ones restored when it ends");
    let excitation = IdentifySpec {
        record: None,
        ..spec.excitation
    };
    let plan = match axis.identify(excitation) {
        Ok(p) => p,
        Err(e) => {
            restore(axis, &running, period).await;
            return Err(format!(
                "trial: the excitation was refused ({e}); the running gains are back in force"
            ));
        }
    };
    // In the loop's cycles, not wall time: a lockstep rotor on a slow machine runs the loop's
    // 12 s in more than 12 s of wall time.
    let planned = (plan.duration / period).ceil() as u64;
    let deadline = Deadline {
        start: axis.progressed(),
        cycles: planned + planned / 10 + 200,
    };
    let first = json!({
        "ok": true,
        "trial": {
            "gains": trial.gains,
            "filter": trial.filter,
            "running": running.gains,
            "running_filter": running.filter,
            "margins": margins_json(&margins),
            "plan": plan,
        }
    });
    Ok(Started {
        index,
        claim,
        running,
        first,
        deadline,
        period,
    })
}

/// Wait for the excitation to begin and end (or the axis to fault, the client to go, the
/// deadline to pass).
async fn watch(
    axis: &dyn Axis,
    read: &mut (impl AsyncRead + Unpin),
    deadline: Deadline,
    period: f64,
) -> Ended {
    let begin_by = Instant::now() + confirm_wait(period);
    let (mut last_cycle, mut last_progress) = (axis.progressed(), Instant::now());
    let (mut seen_moving, mut seen_stopping) = (false, false);
    let mut buf = [0u8; 256];
    loop {
        tokio::select! {
            r = read.read(&mut buf) => match r {
                // Bytes sent meanwhile are not requests: the connection is the trial's.
                Ok(n) if n > 0 => {}
                _ => return Ended::ClientGone,
            },
            _ = tokio::time::sleep(POLL) => {
                match axis.status().state {
                    AxisState::Fault { reason } => return Ended::Fault(reason),
                    AxisState::Idle => return Ended::Fault("the drive is no longer enabled".into()),
                    AxisState::Moving => seen_moving = true,
                    AxisState::Stopping => seen_stopping = true,
                    AxisState::Holding if seen_stopping => return Ended::Stopped,
                    AxisState::Holding if seen_moving => return Ended::Completed,
                    AxisState::Holding if Instant::now() > begin_by => return Ended::NotStarted,
                    AxisState::Holding => {}
                }
                let cycle = axis.progressed();
                if cycle != last_cycle {
                    (last_cycle, last_progress) = (cycle, Instant::now());
                }
                if cycle.saturating_sub(deadline.start) > deadline.cycles
                    || last_progress.elapsed() > STALL
                {
                    return Ended::Overran;
                }
            }
        }
    }
}

/// The running gains and filter back, confirmed by the loop (false: handed, not confirmed in
/// time).
async fn restore(axis: &dyn Axis, running: &LiveTuning, period: f64) -> bool {
    if let Err(e) = axis.retune(*running) {
        tracing::error!("trial: the running gains could not be handed back: {e}");
        return false;
    }
    confirmed(axis, running, confirm_wait(period)).await
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::axis::excitation::{Excite, IdentifyPlan};
    use crate::axis::service::{AxisError, AxisStatus};
    use crate::control::PidGains;
    use std::sync::{Arc, Mutex};

    const RUNNING: Gains = Gains::Pid(PidGains {
        kp: 0.25,
        ki: 0.005,
        kd: 0.035,
    });
    const TRIED: Gains = Gains::Pid(PidGains {
        kp: 0.3,
        ki: 0.006,
        kd: 0.04,
    });

    /// An axis whose excitation lasts `moving_polls` status reads; it records the gains
    /// handed, and may fault mid-excitation.
    struct Scripted {
        status: Mutex<AxisStatus>,
        handed: Mutex<Vec<Gains>>,
        reads_left: Mutex<Option<u32>>,
        fault_at: Option<u32>,
        stops: Mutex<u32>,
        gains_during_excitation: Mutex<Vec<Gains>>,
    }

    impl Scripted {
        fn new(fault_at: Option<u32>) -> Arc<Self> {
            Arc::new(Self {
                status: Mutex::new(AxisStatus::holding(RUNNING, 0)),
                handed: Mutex::new(Vec::new()),
                reads_left: Mutex::new(None),
                fault_at,
                stops: Mutex::new(0),
                gains_during_excitation: Mutex::new(Vec::new()),
            })
        }
    }

    impl Axis for Scripted {
        fn status(&self) -> AxisStatus {
            let mut s = self.status.lock().unwrap();
            let mut left = self.reads_left.lock().unwrap();
            if let Some(n) = *left {
                if self.fault_at == Some(n) {
                    s.state = AxisState::Fault {
                        reason: "following error".into(),
                    };
                    *left = None;
                } else if n == 0 {
                    s.state = AxisState::Holding;
                    *left = None;
                } else {
                    self.gains_during_excitation.lock().unwrap().push(s.gains);
                    *left = Some(n - 1);
                }
            }
            s.clone()
        }
        fn command(&self, cmd: AxisCommand) -> Result<(), AxisError> {
            if cmd == AxisCommand::Stop {
                *self.stops.lock().unwrap() += 1;
                let mut s = self.status.lock().unwrap();
                if s.state == AxisState::Moving {
                    s.state = AxisState::Holding;
                }
                *self.reads_left.lock().unwrap() = None;
            }
            Ok(())
        }
        fn retune(&self, t: LiveTuning) -> Result<(), AxisError> {
            self.handed.lock().unwrap().push(t.gains);
            let mut s = self.status.lock().unwrap();
            s.gains = t.gains;
            s.filter = t.filter;
            Ok(())
        }
        fn identify(&self, spec: IdentifySpec) -> Result<IdentifyPlan, AxisError> {
            assert_eq!(spec.record, None);
            self.status.lock().unwrap().state = AxisState::Moving;
            *self.reads_left.lock().unwrap() = Some(20);
            Ok(IdentifyPlan {
                amplitude: 0.5,
                duration: 0.2,
                fade: 0.02,
                band: [1.0, 10.0],
                components: 12,
                crossover: 30.0,
                peak_torque: 0.1,
                torque_limit: 1.0,
                peak_speed: 1.0,
                excite: Excite::Reference,
                excursion: 0.5,
            })
        }
        fn progressed(&self) -> u64 {
            0
        }
    }

    fn config() -> Config {
        Config::parse(
            "[plant]\ninertia = 1.04e-3\ndamping = 1.45e-3\n[controller]\nlaw = \"pid\"\nkp = 0.25\nki = 0.005\nkd = 0.035\nperiod = 0.006\n",
            std::path::Path::new("trial.toml"),
        )
        .unwrap()
    }

    fn status_with(gate: Gate) -> ReloadStatus {
        let s = ReloadStatus::default();
        s.set_trials(Arc::new(Trials::new(vec![config()], gate)));
        s
    }

    fn passes() -> Gate {
        Arc::new(|_: &Gains, _: &crate::plant::Plant, _: &Config| {
            Ok(GateMargins {
                ms: Some(1.3),
                pm_deg: Some(60.0),
                ..GateMargins::default()
            })
        })
    }

    fn spec(gains: Gains) -> TrialSpec {
        TrialSpec {
            gains,
            filter: None,
            excitation: IdentifySpec::default(),
        }
    }

    /// Runs a trial with the client's reading side `client` (bytes, then its end): the
    /// reply lines.
    async fn run(axis: &Arc<Scripted>, reload: &ReloadStatus, s: TrialSpec) -> Vec<Value> {
        let set = AxisSet::single(axis.clone());
        // A reading side that stays open while the trial runs.
        let (mut client, mut server) = tokio::io::duplex(64);
        let mut out = Vec::new();
        serve(&set, reload, s, None, &mut server, &mut out)
            .await
            .unwrap();
        client.shutdown().await.unwrap();
        String::from_utf8(out)
            .unwrap()
            .lines()
            .map(|l| serde_json::from_str(l).unwrap())
            .collect()
    }

    #[tokio::test]
    async fn the_trial_gains_run_the_excitation_and_the_running_ones_come_back() {
        let axis = Scripted::new(None);
        let lines = run(&axis, &status_with(passes()), spec(TRIED)).await;
        assert_eq!(lines.len(), 2, "{lines:?}");
        assert_eq!(lines[0]["ok"], true, "{lines:?}");
        assert_eq!(lines[0]["trial"]["margins"]["ms"], 1.3);
        assert_eq!(lines[0]["trial"]["plan"]["components"], 12);
        assert_eq!(lines[1]["ok"], true, "{lines:?}");
        assert_eq!(lines[1]["trial_end"]["ended"], "completed");
        assert_eq!(axis.handed.lock().unwrap()[..], [TRIED, RUNNING]);
        let during = axis.gains_during_excitation.lock().unwrap();
        assert!(!during.is_empty() && during.iter().all(|g| *g == TRIED));
        assert_eq!(axis.status().gains, RUNNING);
    }

    #[tokio::test]
    async fn a_fault_ends_the_trial_with_the_running_gains_back() {
        let axis = Scripted::new(Some(10));
        let lines = run(&axis, &status_with(passes()), spec(TRIED)).await;
        assert_eq!(lines[1]["ok"], false, "{lines:?}");
        assert_eq!(lines[1]["trial_end"]["ended"], "fault");
        assert!(lines[1]["error"]
            .as_str()
            .unwrap()
            .contains("following error"));
        assert_eq!(axis.handed.lock().unwrap()[..], [TRIED, RUNNING]);
    }

    #[tokio::test]
    async fn a_client_that_goes_stops_the_excitation_and_gets_the_gains_back() {
        let axis = Scripted::new(None);
        let reload = status_with(passes());
        let set = AxisSet::single(axis.clone());
        let (client, mut server) = tokio::io::duplex(64);
        let mut out = Vec::new();
        let trial = serve(&set, &reload, spec(TRIED), None, &mut server, &mut out);
        let leave = async {
            // Gone once the excitation runs.
            while axis.status.lock().unwrap().state != AxisState::Moving {
                tokio::time::sleep(Duration::from_millis(1)).await;
            }
            drop(client);
        };
        let (r, ()) = tokio::join!(trial, leave);
        r.unwrap();
        assert_eq!(*axis.stops.lock().unwrap(), 1);
        assert_eq!(axis.handed.lock().unwrap()[..], [TRIED, RUNNING]);
        assert_eq!(String::from_utf8(out).unwrap().lines().count(), 1);
        assert!(
            !reload.trials().unwrap().is_active(0),
            "the claim is released"
        );
    }

    #[tokio::test]
    async fn refusals_change_nothing() {
        // The gate refuses.
        let axis = Scripted::new(None);
        let refuse: Gate =
            Arc::new(|_: &Gains, _: &crate::plant::Plant, _: &Config| Err("M_s 2.1 > 1.6".into()));
        let lines = run(&axis, &status_with(refuse), spec(TRIED)).await;
        assert_eq!(lines.len(), 1);
        let e = lines[0]["error"].as_str().unwrap();
        assert!(e.contains("gain gate") && e.contains("M_s 2.1"), "{e}");
        assert!(axis.handed.lock().unwrap().is_empty());

        // Another law.
        let other = Gains::Piidd(crate::control::PiiddGains {
            kp: 0.3,
            ki: 0.005,
            khi: 0.09,
            kd: 0.035,
            khd: 0.2,
        });
        let lines = run(&axis, &status_with(passes()), spec(other)).await;
        let e = lines[0]["error"].as_str().unwrap();
        assert!(
            e.contains("runs the pid law") && e.contains("restart"),
            "{e}"
        );

        // Not holding.
        axis.status.lock().unwrap().state = AxisState::Moving;
        let lines = run(&axis, &status_with(passes()), spec(TRIED)).await;
        assert!(lines[0]["error"].as_str().unwrap().contains("is moving"));
        axis.status.lock().unwrap().state = AxisState::Holding;

        // A review runs.
        let reload = status_with(passes());
        reload.set(crate::daemon::reload::REVIEWING);
        let lines = run(&axis, &reload, spec(TRIED)).await;
        assert!(lines[0]["error"].as_str().unwrap().contains("review"));

        // A trial runs already.
        let reload = status_with(passes());
        let _held = reload.trials().unwrap().claim(0).unwrap();
        let lines = run(&axis, &reload, spec(TRIED)).await;
        assert!(lines[0]["error"]
            .as_str()
            .unwrap()
            .contains("another trial"));

        // No trials here.
        let lines = run(&axis, &ReloadStatus::default(), spec(TRIED)).await;
        assert!(lines[0]["error"].as_str().unwrap().contains("no trials"));
        assert!(axis.handed.lock().unwrap().is_empty(), "nothing handed");
    }

    #[test]
    fn pilambdadmu_orders_are_not_tried() {
        let g = |lambda, mu| {
            Gains::PiLambdaDMu(crate::control::PiLambdaDMuGains {
                kp: 1.0,
                kfi: 0.1,
                kfd: 0.1,
                lambda,
                mu,
            })
        };
        assert!(law_refusal(&g(0.5, 0.5), &g(0.5, 0.5)).is_none());
        assert!(law_refusal(&g(0.5, 0.5), &g(0.6, 0.5))
            .unwrap()
            .contains("not live"));
    }
}
