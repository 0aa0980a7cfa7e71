//! The composition root: the one place where drives, servos, laws, rings and the cycle are wired
//! into a loop. `fracaxis run`, `fracaxis bench` and the hardware-free test rig all build their
//! loop here, so what they run is the same thing.
//!
//! [`bring_up`] brings every axis' drive up on the one bus (one after another, on `&mut bus`),
//! joins their cores in one [`HostCore`] with the bus' filters for all of them, waits for a
//! fresh heartbeat of every drive (the drives brought up first were not listened to while the
//! others were), and builds each axis' law and servo from its configuration and what its drive
//! reported. Not real-time: it blocks, allocates and logs.
//!
//! The assembly's life is in its types, brought up → operational → stopped:
//! - [`Assembly`] — brought up: the drives NMT Operational, not yet enabled; the cycle not yet
//!   run (its zeros may still be set). [`Assembly::start`] hands the cycle to the RT thread.
//! - [`Operational`] — the RT thread runs the cycle; [`Operational::handles`] gives the services
//!   their handles. Nothing can step the cycle or touch the bus from here: the thread owns them.
//!   [`Operational::join`] waits for the loop's end.
//! - [`Stopped`] — the loop has ended (the thread joined, or a caller that stepped the cycle
//!   itself is done: [`Stopped::stepped`]); it cannot be stepped. [`Stopped::shut_down`], the
//!   one teardown, takes the drives back and stops each safely.
//!
//! Time is an input: [`bring_up_on`] takes the clock (any [`Clock`]) that the bring-up reads,
//! that the cycle then reads, and on whose time line the bus waits — [`MonotonicClock`] with a
//! SocketCAN or memory bus ([`bring_up`]), or a [`crate::bus::sim::SimClock`] with its
//! simulated bus, where every wait of the bring-up and of the cycle is a step of the simulation.
//! Nothing here reads another clock or sleeps: a wait is a receive on the bus.

use std::sync::atomic::AtomicU64;
use std::sync::{Arc, Mutex};
use std::time::Duration;

use crate::axis::handle::{LoopGroup, SharedRequests};
use crate::axis::{AxisCycle, AxisHandle, AxisParts, CycleRequest, FaultPolicy, Retune, Telemetry};
use crate::bus::CanBus;
use crate::config::Config;
use crate::control::{Law, LiveTuning};
use crate::drive::{pump, BringUpError, Drive, DriveInfo, DriveSettings, HostCore};
use crate::limits::{AxisLimits, TorqueLimit, Travel};
use crate::rt::{
    self, Clock, Cycle, EventReceiver, MailboxWriter, MonotonicClock, RtConfig, RtError, RtHandle,
    RtReport, RtStartup, RtStats,
};
use crate::servo::{Servo, ServoConfig};

/// One axis to bring up: its name, its full configuration (law, plant, limits, drive) and the
/// settings its drive is driven with.
#[derive(Debug, Clone)]
pub struct AxisPlan {
    /// The axis' name (`ctl --axis`, records, logs).
    pub name: String,
    /// Its configuration.
    pub config: Config,
    /// How its drive is talked to.
    pub settings: DriveSettings,
}

impl AxisPlan {
    /// The plan of an axis as configured (drive settings from its `[drive]`).
    pub fn from_config(name: &str, config: &Config) -> Self {
        Self {
            name: name.into(),
            config: config.clone(),
            settings: DriveSettings::from_config(&config.drive, config.controller.period),
        }
    }
}

/// What the whole loop shares.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LoopPlan {
    /// Ts, s.
    pub period: f64,
    /// Overruns in a row that fault every axis.
    pub overrun_limit: u32,
    /// What a fault of one axis does to the others.
    pub policy: FaultPolicy,
}

/// Why the loop could not be built.
#[derive(Debug, thiserror::Error)]
pub enum ComposeError {
    /// A drive did not come up.
    #[error("axis {axis:?}: {source}")]
    BringUp {
        /// The axis.
        axis: String,
        /// Why.
        source: BringUpError,
    },
    /// The axes cannot share the loop, or a servo cannot be built.
    #[error("{0}")]
    Setup(String),
}

/// A loop brought up, ready to be started ([`Assembly::start`]), and the services' ends of its
/// rings. A caller that steps the cycle itself (the hardware-free rig, a replay) takes the
/// fields apart and ends with [`Stopped::stepped`].
pub struct Assembly<B: CanBus, C: Clock = MonotonicClock> {
    /// The cycle, not yet run.
    pub cycle: AxisCycle<B, C>,
    /// The services' ends.
    pub ends: LoopEnds,
}

impl<B: CanBus + Send + 'static, C: Clock + Send + 'static> Assembly<B, C> {
    /// Start the RT thread ([`rt::spawn`] with `config`) on the cycle: the loop is operational.
    pub fn start(self, config: RtConfig) -> Result<Operational<B, C>, RtError> {
        self.start_as(config, |cycle| cycle)
    }

    /// [`Assembly::start`] with the cycle inside `wrap` (a benchmark's count of cycles), which
    /// gives it back when the loop ends.
    pub fn start_as<W>(
        self,
        config: RtConfig,
        wrap: impl FnOnce(AxisCycle<B, C>) -> W,
    ) -> Result<Operational<B, C, W>, RtError>
    where
        W: Cycle + Send + 'static,
        AxisCycle<B, C>: From<W>,
    {
        Ok(Operational {
            rt: rt::spawn(config, wrap(self.cycle))?,
            ends: self.ends,
            cycle: std::marker::PhantomData,
        })
    }
}

/// A loop running on its RT thread (as `W`, the cycle or a wrapper of it), and the services'
/// ends of its rings.
pub struct Operational<B: CanBus, C: Clock = MonotonicClock, W = AxisCycle<B, C>> {
    rt: RtHandle<W>,
    /// The services' ends.
    pub ends: LoopEnds,
    cycle: std::marker::PhantomData<fn() -> AxisCycle<B, C>>,
}

impl<B: CanBus, C: Clock, W> Operational<B, C, W>
where
    AxisCycle<B, C>: From<W>,
{
    /// How the RT thread was set up, with the warnings to report.
    pub fn startup(&self) -> &RtStartup {
        self.rt.startup()
    }

    /// The RT thread's live statistics.
    pub fn stats(&self) -> &Arc<RtStats> {
        self.rt.stats()
    }

    /// The services' handles on the running loop ([`LoopEnds::handles`]). Call once: the tuning
    /// mailboxes' writers move into the handles.
    pub fn handles(&mut self) -> Handles {
        let stats = self.rt.stats().clone();
        self.ends.handles(&stats)
    }

    /// Has the loop ended (its cycle returned [`rt::CycleControl::Stop`], or it failed)?
    pub fn is_finished(&self) -> bool {
        self.rt.is_finished()
    }

    /// Ask the loop to end after its current cycle (without the cycle's graceful shutdown:
    /// that is a [`CycleRequest::Shutdown`]).
    pub fn stop(&self) {
        self.rt.stop()
    }

    /// Wait for the loop to end: its report, the stopped loop (to shut down) and the services'
    /// ends (the telemetry still to drain).
    pub fn join(self) -> Result<(RtReport, Stopped<B, C>, LoopEnds), RtError> {
        let (report, cycle) = self.rt.join()?;
        Ok((
            report,
            Stopped {
                cycle: cycle.into(),
            },
            self.ends,
        ))
    }
}

/// A loop that has ended: it cannot be stepped; [`Stopped::shut_down`] takes the drives back.
pub struct Stopped<B: CanBus, C: Clock = MonotonicClock> {
    cycle: AxisCycle<B, C>,
}

impl<B: CanBus, C: Clock + Clone> Stopped<B, C> {
    /// The loop of a caller that stepped `cycle` itself (no RT thread), once it is done with it.
    pub fn stepped(cycle: AxisCycle<B, C>) -> Self {
        Self { cycle }
    }

    /// The one teardown: take the drives back and stop each safely ([`Drive::safe_stop`]:
    /// torque 0 with Quick stop, Disable voltage, the drive's consumer of the host heartbeat
    /// disarmed, NMT pre-operational), in cycles of `period` on the cycle's own clock. Every
    /// drive is stopped even when one fails; the result of each, in the axes' order.
    pub fn shut_down(self, period: Duration) -> Vec<Result<(), BringUpError>> {
        let clock = self.cycle.clock().clone();
        let now = || Duration::from_nanos(clock.now_ns());
        let (mut bus, host) = self.cycle.into_parts();
        host.into_drives()
            .into_iter()
            .map(|core| Drive::from_core(core, &mut bus).safe_stop(now, period))
            .collect()
    }
}

/// The services' ends of an assembled loop.
pub struct LoopEnds {
    /// What each drive reported at bring-up, in the axes' order.
    pub drives: Vec<DriveInfo>,
    /// Each axis' limits as decided at bring-up (host torque limit, soft travel limits).
    pub limits: Vec<AxisLimits>,
    /// The telemetry of all axes, in order.
    pub telemetry: EventReceiver<Telemetry>,
    /// The request ring into the cycle.
    pub requests: SharedRequests,
    tunings: Vec<(MailboxWriter<Retune>, LiveTuning)>,
    period: f64,
    names: Arc<[String]>,
}

/// The services' side of an assembled loop.
pub struct Handles {
    /// One per axis, in order.
    pub axes: Vec<Arc<AxisHandle>>,
    /// Moves of several axes in one cycle.
    pub group: Arc<LoopGroup>,
}

impl LoopEnds {
    /// The tuning mailboxes' writers, in the axes' order, for a caller that steps the cycle
    /// itself (the test rig) instead of running [`LoopEnds::handles`].
    pub fn take_tuning_writers(&mut self) -> Vec<MailboxWriter<Retune>> {
        std::mem::take(&mut self.tunings)
            .into_iter()
            .map(|(w, _)| w)
            .collect()
    }

    /// The handles on the running loop (`stats` of its RT thread). Call once: the tuning
    /// mailboxes' writers move into the handles.
    pub fn handles(&mut self, stats: &Arc<RtStats>) -> Handles {
        let ids = Arc::new(AtomicU64::new(1));
        let axes: Vec<Arc<AxisHandle>> = std::mem::take(&mut self.tunings)
            .into_iter()
            .enumerate()
            .map(|(i, (writer, tuning))| {
                let h = AxisHandle::new(
                    i as u8,
                    self.requests.clone(),
                    writer,
                    stats.clone(),
                    tuning,
                    self.period,
                    ids.clone(),
                );
                let h = h.with_axis_names(self.names.clone());
                if let Some(l) = self.limits.get(i) {
                    h.set_limits(*l);
                }
                Arc::new(h)
            })
            .collect();
        let group = Arc::new(LoopGroup::new(axes.clone(), self.requests.clone()));
        Handles { axes, group }
    }
}

/// The servo of an axis from its configuration and what its drive reported: its law limited to
/// the host torque limit [`TorqueLimit::at_bring_up`] (never none), which is returned too.
pub fn servo_for(
    config: &Config,
    period: f64,
    info: &DriveInfo,
) -> Result<(Servo, TorqueLimit), String> {
    let c = &config.controller;
    let limit = TorqueLimit::at_bring_up(config, info);
    let servo = ServoConfig::for_axis_limited(
        config,
        period,
        info.rated_torque,
        info.counts_per_rad,
        limit.value,
    )?;
    let law = Law::of_controller(c, period, Some(limit.value))
        .map_err(|e| format!("control law: {e}"))?;
    Ok((Servo::new(servo, law), limit))
}

/// Bring up every axis of `plans` on `bus` and build the loop (see the module docs) on
/// [`MonotonicClock`], the clock of the daemon and the benchmarks.
pub fn bring_up<B: CanBus>(
    bus: B,
    plans: &[AxisPlan],
    plan: LoopPlan,
) -> Result<Assembly<B>, ComposeError> {
    bring_up_on(bus, MonotonicClock, plans, plan)
}

/// Bring up every axis of `plans` on `bus` and build the loop (see the module docs), timed by
/// `clock`: the bring-up reads it, and the cycle it returns owns it.
pub fn bring_up_on<B: CanBus, C: Clock>(
    mut bus: B,
    clock: C,
    plans: &[AxisPlan],
    plan: LoopPlan,
) -> Result<Assembly<B, C>, ComposeError> {
    let now = || Duration::from_nanos(clock.now_ns());
    if plans.is_empty() {
        return Err(ComposeError::Setup("no axis to bring up".into()));
    }
    let mut cores = Vec::with_capacity(plans.len());
    for p in plans {
        let drive =
            Drive::bring_up(&mut bus, p.settings, now).map_err(|source| ComposeError::BringUp {
                axis: p.name.clone(),
                source,
            })?;
        drive.warn_if_config_differs(p.config.drive.rated_torque, p.config.drive.counts_per_rev);
        cores.push(drive.into_core().0);
    }
    let first = plans[0].settings;
    let mut host = HostCore::new(cores, first.host_node_id, first.host_heartbeat_ms)
        .map_err(|e| ComposeError::Setup(e.to_string()))?;
    bus.set_filters(&host.filters())
        .map_err(|e| ComposeError::Setup(format!("CAN filters: {e}")))?;
    if plans.len() > 1 {
        fresh_heartbeats(&mut bus, &mut host, plans, now)?;
    }
    let drives: Vec<DriveInfo> = host.drives().iter().map(|d| *d.info()).collect();

    let (req_tx, req_rx) = rt::event_queue::<CycleRequest>(64);
    let (tel_tx, tel_rx) = rt::event_queue(1 << 15);
    let mut parts = Vec::with_capacity(plans.len());
    let mut tunings = Vec::with_capacity(plans.len());
    let mut limits = Vec::with_capacity(plans.len());
    for (p, info) in plans.iter().zip(&drives) {
        let (servo, torque) = servo_for(&p.config, plan.period, info)
            .map_err(|e| ComposeError::Setup(format!("axis {:?}: {e}", p.name)))?;
        tracing::info!(
            axis = %p.name,
            torque_limit_nm = torque.value,
            source = torque.source.describe(),
            "host torque limit ±{} N·m, from {}",
            torque.value,
            torque.source.describe()
        );
        limits.push(AxisLimits {
            torque,
            travel: Travel::of(&p.config),
        });
        let tuning = LiveTuning {
            gains: p.config.controller.gains,
            filter: p.config.controller.filter,
        };
        let (writer, reader) = rt::mailbox(Retune { seq: 0, tuning });
        parts.push(AxisParts {
            servo,
            tuning: reader,
        });
        tunings.push((writer, tuning));
    }
    let cycle = AxisCycle::new(
        bus,
        host,
        clock,
        parts,
        req_rx,
        tel_tx,
        plan.period,
        plan.overrun_limit,
        plan.policy,
    )
    .map_err(ComposeError::Setup)?;
    Ok(Assembly {
        cycle,
        ends: LoopEnds {
            drives,
            limits,
            telemetry: tel_rx,
            requests: Arc::new(Mutex::new(req_tx)),
            tunings,
            period: plan.period,
            names: plans.iter().map(|p| p.name.clone()).collect(),
        },
    })
}

/// Listen until every drive's heartbeat was heard again (within each one's boot timeout): a
/// drive brought up early was not listened to while the others were, and its consumer on the
/// host would otherwise time out at the first cycle. (The host's own heartbeat starts with the
/// first cycle, as for one drive: the drives' consumers arm on its first frame.)
fn fresh_heartbeats<B: CanBus>(
    bus: &mut B,
    host: &mut HostCore,
    plans: &[AxisPlan],
    mut clock: impl FnMut() -> Duration,
) -> Result<(), ComposeError> {
    let since = clock();
    let wait = plans
        .iter()
        .map(|p| p.settings.boot_timeout)
        .max()
        .unwrap_or(Duration::from_secs(1));
    loop {
        let now = clock();
        pump::drain(bus, host, now);
        let stale: Vec<&str> = host
            .drives()
            .iter()
            .zip(plans)
            .filter(|(d, _)| d.last_heartbeat().is_none_or(|t| t < since))
            .map(|(_, p)| p.name.as_str())
            .collect();
        if stale.is_empty() {
            return Ok(());
        }
        if now >= since + wait {
            return Err(ComposeError::Setup(format!(
                "no heartbeat from axis {} within {wait:?} after bring-up",
                stale.join(", ")
            )));
        }
        pump::idle_until(bus, host, &mut clock, now + Duration::from_millis(5));
    }
}
