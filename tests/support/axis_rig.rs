//! A hardware-free axis: the real drive driver and AxisCycle on the in-memory bus, against the
//! virtual rotor's node in its own thread, in lockstep (one nominal period per SYNC), stepped by
//! the test instead of the RT thread.
#![allow(dead_code)]

use std::path::Path;
use std::time::Duration;

use fracaxis::axis::handle::SharedRequests;
use fracaxis::axis::{AxisCycle, AxisRequest, CycleRequest, Telemetry};
use fracaxis::bus::memory::{MemoryEndpoint, MemoryHub};
use fracaxis::canopen::{Cia402State, NodeId};
use fracaxis::compose::{self, AxisPlan, LoopPlan};
use fracaxis::config::Config;
use fracaxis::control::Gains;
use fracaxis::drive::DriveSettings;
use fracaxis::rotor::{spawn_on_bus, FaultInjection, RotorHandle, RotorSettings, Timing};
use fracaxis::rt::{
    monotonic, CycleControl, CycleInfo, EventReceiver, MailboxWriter, MonotonicClock,
};

pub fn preset(name: &str) -> Config {
    Config::load(
        &Path::new(env!("CARGO_MANIFEST_DIR"))
            .join("config")
            .join(name),
    )
    .unwrap()
}

/// The rig's end of the request ring: requests to its one axis.
pub struct Requests(pub SharedRequests);

impl Requests {
    /// A request to the axis.
    pub fn push(&mut self, request: AxisRequest) -> bool {
        self.push_cycle(CycleRequest::Axis { axis: 0, request })
    }

    /// A request to the cycle.
    pub fn push_cycle(&mut self, r: CycleRequest) -> bool {
        self.0.lock().unwrap().push(r)
    }
}

pub struct Rig {
    pub cycle: AxisCycle<MemoryEndpoint, MonotonicClock>,
    pub requests: Requests,
    pub gains: MailboxWriter<Gains>,
    pub telemetry: EventReceiver<Telemetry>,
    pub rotor: RotorHandle,
    pub k: u64,
    pub period_ns: u64,
}

/// Bring up the preset's axis with `faults` injected into the rotor and `following_error_limit`,
/// through the daemon's composition root.
pub fn rig(config: &Config, faults: FaultInjection, following_error_limit: f64) -> Rig {
    let node = NodeId::new(1).unwrap();
    let (host, drive_side) = MemoryHub::pair(256);
    let mut rs = RotorSettings::from_config(config, node, Timing::Lockstep).unwrap();
    rs.faults = faults;
    let rotor = spawn_on_bus(drive_side, rs).unwrap();
    let mut config = config.clone();
    config.safety.following_error_limit = following_error_limit;
    let settings = DriveSettings {
        // Generous: the rotor thread shares two loaded cores with the whole test suite.
        tpdo_timeout: Duration::from_millis(200),
        ..DriveSettings::from_config(&config.drive, config.controller.period)
    };
    let c = &config.controller;
    let plan = LoopPlan {
        period: c.period,
        overrun_limit: config.safety.overrun_limit,
        policy: Default::default(),
    };
    let plans = [AxisPlan {
        name: "axis".into(),
        config: config.clone(),
        settings,
    }];
    let compose::Assembly { cycle, mut ends } =
        compose::bring_up(host, &plans, plan).expect("bring-up against the virtual rotor");
    let gains = ends.take_gain_writers().remove(0);
    let telemetry = std::mem::replace(&mut ends.telemetry, fracaxis::rt::event_queue(1).1);
    Rig {
        cycle,
        requests: Requests(ends.requests.clone()),
        gains,
        telemetry,
        rotor,
        k: 0,
        period_ns: (c.period * 1e9) as u64,
    }
}

impl Rig {
    /// Run one cycle as the RT thread would (on time, no missed phases).
    pub fn step(&mut self) -> CycleControl {
        let info = CycleInfo::on_time(self.k, monotonic().as_nanos() as u64, self.period_ns);
        self.k += 1;
        self.cycle.step(&info)
    }

    /// Run one cycle that woke `missed` whole periods late, as the RT thread reports an overrun:
    /// the cycle index skips the missed phases.
    pub fn step_late(&mut self, missed: u32) -> CycleControl {
        let now = monotonic().as_nanos() as u64;
        self.k += u64::from(missed);
        let info = CycleInfo {
            index: self.k,
            deadline_ns: now,
            wake_ns: now,
            latency_ns: u64::from(missed) * self.period_ns,
            missed_phases: missed.into(),
            period_ns: self.period_ns,
        };
        self.k += 1;
        self.cycle.step(&info)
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

    /// What the host knows of the drive after the last cycle: the CiA 402 state of the last
    /// statusword, the controlword and the torque (per mille) of the last RPDO1.
    pub fn host_view(&self) -> (Option<Cia402State>, u16, i16) {
        let d = self.cycle.drive(0);
        (
            d.state(),
            d.last_controlword(),
            self.cycle.last_torque_per_mille(0),
        )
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
}
