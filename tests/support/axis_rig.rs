//! A hardware-free axis: the real drive driver and AxisCycle, brought up through the daemon's
//! composition root with the daemon's own timeouts, on the simulated bus and clock
//! (`fracaxis::bus::sim`) against the virtual rotor's node, stepped by the test as the RT thread
//! would step it: each cycle sleeps on the simulated clock to the next deadline of a
//! `PeriodicTimer` (the rotor runs up to it meanwhile), then runs. One thread, no wall clock:
//! every run of a test is the same run, to the nanosecond.
#![allow(dead_code)]

use std::path::Path;
use std::time::Duration;

use fracaxis::axis::handle::SharedRequests;
use fracaxis::axis::Retune;
use fracaxis::axis::{
    AxisCycle, AxisEvent, AxisRequest, CycleRequest, CycleSample, FaultPolicy, MoveEnd, Telemetry,
};
use fracaxis::bus::sim::{Sim, SimBus, SimClock};
use fracaxis::canopen::{Cia402State, NodeId};
use fracaxis::compose::{self, AxisPlan, ComposeError, LoopPlan};
use fracaxis::config::Config;
use fracaxis::drive::DriveSettings;
use fracaxis::rotor::{default_sync_timeout, FaultInjection, RotorSettings, Timing};
use fracaxis::rt::{CycleControl, CycleInfo, EventReceiver, MailboxWriter, PeriodicTimer};

/// Is this the event of an axis reaching Operation enabled? (For `Rig::run_until`.)
pub fn is_enabled(t: &Telemetry) -> bool {
    matches!(
        t,
        Telemetry::Event {
            event: AxisEvent::Enabled,
            ..
        }
    )
}

pub fn preset(name: &str) -> Config {
    Config::load(
        &Path::new(env!("CARGO_MANIFEST_DIR"))
            .join("config")
            .join(name),
    )
    .unwrap()
}

/// The rig's end of the request ring.
pub struct Requests(pub SharedRequests);

impl Requests {
    /// A request to axis 0.
    pub fn push(&mut self, request: AxisRequest) -> bool {
        self.push_cycle(CycleRequest::Axis { axis: 0, request })
    }

    /// A request to axis `axis`.
    pub fn push_to(&mut self, axis: u8, request: AxisRequest) -> bool {
        self.push_cycle(CycleRequest::Axis { axis, request })
    }

    /// A request to the cycle.
    pub fn push_cycle(&mut self, r: CycleRequest) -> bool {
        self.0.lock().unwrap().push(r)
    }
}

pub struct Rig {
    pub cycle: AxisCycle<SimBus, SimClock>,
    pub requests: Requests,
    /// Axis 0's tuning mailbox.
    pub gains: MailboxWriter<Retune>,
    /// Every axis' tuning mailbox, in order.
    pub all_gains: Vec<MailboxWriter<Retune>>,
    pub telemetry: EventReceiver<Telemetry>,
    /// The simulation: its clock, its rotors (node i is axis i), its wire rules.
    pub sim: Sim,
    timer: PeriodicTimer<SimClock>,
    /// Cycles run (the RT thread's index: skipped phases do not count).
    pub k: u64,
    /// Each axis' limits as the composition root decided them at bring-up (what the daemon's
    /// handles are given: the status' torque limit, the refusal of moves beyond the travel).
    pub limits: Vec<fracaxis::limits::AxisLimits>,
    pub period_ns: u64,
}

/// One axis of a rig: its configuration and what its rotor does.
#[derive(Clone)]
pub struct AxisSpec {
    pub config: Config,
    pub faults: FaultInjection,
    pub timing: Timing,
}

impl AxisSpec {
    /// The configuration's axis, its rotor in lockstep with `faults`.
    pub fn new(config: &Config, faults: FaultInjection) -> Self {
        Self {
            config: config.clone(),
            faults,
            timing: Timing::Lockstep,
        }
    }
}

/// The rotor of axis `i` of `spec`: from its configuration, node `i + 1`, with the SYNC watchdog a
/// real-time drive has (3 nominal periods): time is exact here, nothing needs the lockstep's
/// 500 ms of room.
pub fn rotor_settings(spec: &AxisSpec, node: NodeId) -> RotorSettings {
    let mut rs = RotorSettings::from_config(&spec.config, node, spec.timing).unwrap();
    rs.faults = spec.faults.clone();
    rs.sync_timeout = Some(default_sync_timeout(
        Timing::RealTime,
        rs.period * rs.slowdown,
    ));
    rs
}

/// Bring up the preset's axis with `faults` injected into the rotor and `following_error_limit`,
/// through the daemon's composition root, on a fresh simulation.
pub fn rig(config: &Config, faults: FaultInjection, following_error_limit: f64) -> Rig {
    let mut config = config.clone();
    config.safety.following_error_limit = following_error_limit;
    rig_on(
        Sim::new(),
        &[AxisSpec::new(&config, faults)],
        FaultPolicy::default(),
    )
    .expect("bring-up against the virtual rotor")
}

/// Bring up one axis per spec (node IDs 1, 2, …, axis names "a0", "a1", …) on `sim` (whose wire
/// rules the test may have set), through the daemon's composition root with the daemon's own
/// drive settings: the period, overrun limit and host settings of the first spec.
pub fn rig_on(sim: Sim, specs: &[AxisSpec], policy: FaultPolicy) -> Result<Rig, ComposeError> {
    let mut plans = Vec::new();
    for (i, spec) in specs.iter().enumerate() {
        let node = NodeId::new(i as u8 + 1).unwrap();
        sim.add_rotor(rotor_settings(spec, node)).unwrap();
        let mut config = spec.config.clone();
        config.drive.node_id = node.get();
        let settings = DriveSettings::from_config(&config.drive, config.controller.period);
        plans.push(AxisPlan {
            name: format!("a{i}"),
            config,
            settings,
        });
    }
    let c = &specs[0].config;
    let plan = LoopPlan {
        period: c.controller.period,
        overrun_limit: c.safety.overrun_limit,
        policy,
    };
    let compose::Assembly { cycle, mut ends } =
        compose::bring_up_on(sim.bus(), sim.clock(), &plans, plan)?;
    let all_gains = ends.take_tuning_writers();
    let limits = ends.limits.clone();
    let telemetry = std::mem::replace(&mut ends.telemetry, fracaxis::rt::event_queue(1).1);
    let period = Duration::from_secs_f64(c.controller.period);
    let timer = PeriodicTimer::with_clock(sim.clock(), period).unwrap();
    let mut all_gains = all_gains;
    let gains = all_gains.remove(0);
    Ok(Rig {
        cycle,
        requests: Requests(ends.requests.clone()),
        gains,
        all_gains,
        telemetry,
        sim,
        timer,
        k: 0,
        limits,
        period_ns: period.as_nanos() as u64,
    })
}

impl Rig {
    /// Sleep on the simulated clock to the next deadline (the rotors run meanwhile), then run one
    /// cycle with what the timer found, as the RT thread does.
    pub fn step(&mut self) -> CycleControl {
        let wake = self.timer.wait_next().unwrap();
        let info = CycleInfo {
            index: self.k,
            deadline_ns: wake.deadline_ns,
            wake_ns: wake.wake_ns,
            latency_ns: wake.latency_ns,
            missed_phases: wake.missed_phases,
            period_ns: self.period_ns,
        };
        self.k += 1;
        self.cycle.step(&info)
    }

    /// The previous cycle computed for `missed` periods and a half more (the rotors run
    /// meanwhile), so the next wake skips exactly `missed` deadlines; then that cycle.
    pub fn step_late(&mut self, missed: u32) -> CycleControl {
        self.sim.advance(Duration::from_nanos(
            u64::from(missed) * self.period_ns + self.period_ns / 2,
        ));
        self.step()
    }

    /// The simulated time, ns.
    pub fn now_ns(&self) -> u64 {
        self.sim.now_ns()
    }

    /// The deadline the next [`step`](Self::step) wakes at, ns.
    pub fn next_deadline_ns(&self) -> u64 {
        self.timer.next_deadline_ns()
    }

    /// Two more cycles, after which the host must have made the drive safe: the last RPDO1 is
    /// Disable voltage (controlword 0) with torque 0, and the drive is out of Operation enabled.
    pub fn assert_safe_within_two_cycles(&mut self) {
        self.step();
        self.step();
        let (state, cw, torque) = self.host_view();
        assert_eq!((cw, torque), (0x0000, 0));
        assert!(
            !matches!(state, Some(Cia402State::OperationEnabled)),
            "{state:?}"
        );
    }

    /// What the host knows of drive 0 after the last cycle: the CiA 402 state of the last
    /// statusword, the controlword and the torque (per mille) of the last RPDO1.
    pub fn host_view(&self) -> (Option<Cia402State>, u16, i16) {
        self.host_view_of(0)
    }

    /// [`host_view`](Self::host_view) of drive `i`.
    pub fn host_view_of(&self, i: usize) -> (Option<Cia402State>, u16, i16) {
        let d = self.cycle.drive(i);
        (
            d.state(),
            d.last_controlword(),
            self.cycle.last_torque_per_mille(i),
        )
    }

    /// The rotor of axis `i`'s own CiA 402 state.
    pub fn rotor_state(&self, i: usize) -> Cia402State {
        self.sim.node(i, |n| n.drive_state())
    }

    /// Step until `pred` holds for a telemetry item, at most `limit` cycles; the items seen.
    pub fn run_until(
        &mut self,
        limit: usize,
        mut pred: impl FnMut(&Telemetry) -> bool,
    ) -> (bool, Vec<Telemetry>) {
        let mut seen = Vec::new();
        for _ in 0..limit {
            self.step();
            let mut hit = false;
            for t in self.telemetry.drain() {
                hit |= pred(&t);
                seen.push(t);
            }
            if hit {
                return (true, seen);
            }
        }
        (false, seen)
    }

    /// Step until excitation move `id` (lasting `duration` s) completes; its record as the daemon
    /// writes it (t, θ_ref, θ, M per cycle). Panics if it does not complete within 100 cycles
    /// more than its duration.
    #[allow(dead_code)] // not every test binary records excitations
    pub fn excitation_of_move(&mut self, id: u64, duration: f64) -> fracaxis::frf::Excitation {
        let limit = (duration / (self.period_ns as f64 * 1e-9)) as usize + 100;
        let mut rec = fracaxis::frf::Excitation::default();
        for s in self.samples_of_move(id, limit) {
            rec.t.push(s.t);
            rec.reference.push(s.reference);
            rec.theta.push(s.position);
            rec.torque.push(s.torque);
        }
        rec
    }

    /// Step until move `id` completes, within `limit` cycles; its samples. Panics if it does
    /// not complete.
    pub fn samples_of_move(&mut self, id: u64, limit: usize) -> Vec<CycleSample> {
        let (done, seen) = self.run_until(limit, |t| {
            matches!(
                t,
                Telemetry::Event {
                    event: AxisEvent::MoveEnded {
                        id: i,
                        end: MoveEnd::Completed,
                    },
                    ..
                } if *i == id
            )
        });
        assert!(done, "move {id} did not complete within {limit} cycles");
        seen.into_iter()
            .filter_map(|t| match t {
                Telemetry::Sample(s) if s.move_id == id => Some(s),
                _ => None,
            })
            .collect()
    }
}
