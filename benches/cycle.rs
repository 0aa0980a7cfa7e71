//! Cost of one cycle of the daemon's `AxisCycle` for 1, 2, 4 and 8 axes on one bus, without the
//! wait for the drives: the cost per axis that `fracaxis bench cycle` cannot show, because its
//! cycle time includes the virtual rotor's answer time and this machine's scheduling.
//!
//! The bus here is [`InlineDrives`]: the virtual rotor's nodes run in the benchmark's own thread,
//! in lockstep, and answer each frame inside `send` — a SYNC's TPDO1s are queued before the host
//! starts to wait, so the host never waits. One iteration of `cycle/N` is then one SYNC, N
//! TPDO1s received, N laws (the paper's PII½DD½ C_H, 6 taps), N RPDO1s — plus the N nodes' own
//! work on those frames. `drives/N` is that node work alone (a SYNC and N RPDO1s handed to the
//! same nodes), so `cycle/N − drives/N` is the host's share.
//!
//! `cargo bench --bench cycle -- --warm-up-time 1 --measurement-time 2`
use std::collections::VecDeque;
use std::path::Path;
use std::time::{Duration, Instant};

use criterion::{criterion_group, criterion_main, BenchmarkId, Criterion};
use fracaxis::axis::AxisCycle;
use fracaxis::bus::{BusEvent, BusIoError, CanBus, CanFrame, IdFilter};
use fracaxis::canopen::{Cia402State, NodeId};
use fracaxis::compose::{self, AxisPlan, LoopPlan};
use fracaxis::config::Config;
use fracaxis::drive::DriveSettings;
use fracaxis::rotor::{RotorNode, RotorSettings, Timing};
use fracaxis::rt::{monotonic, CycleInfo, MonotonicClock};

/// Virtual-rotor nodes answering inside `send`, in the caller's thread.
struct InlineDrives {
    nodes: Vec<RotorNode>,
    queue: VecDeque<BusEvent>,
    origin: Instant,
    filters: Option<Vec<IdFilter>>,
}

impl InlineDrives {
    fn new(nodes: Vec<RotorNode>) -> Self {
        let mut d = Self {
            nodes,
            queue: VecDeque::with_capacity(1024),
            origin: Instant::now(),
            filters: None,
        };
        d.poll();
        d
    }

    fn poll(&mut self) {
        let now = self.origin.elapsed();
        for n in &mut self.nodes {
            for f in &n.poll(now) {
                self.queue.push_back(BusEvent::Frame(*f));
            }
        }
    }

    /// Hand `f` to every node; what they answer is queued.
    fn deliver(&mut self, f: &CanFrame) {
        let now = self.origin.elapsed();
        for n in &mut self.nodes {
            for out in &n.on_frame(f, now) {
                self.queue.push_back(BusEvent::Frame(*out));
            }
        }
    }

    fn passes(&self, ev: &BusEvent) -> bool {
        match (ev, &self.filters) {
            (BusEvent::Frame(f), Some(fs)) => fs.iter().any(|x| x.matches(f.id)),
            _ => true,
        }
    }
}

impl CanBus for InlineDrives {
    fn send(&mut self, frame: &CanFrame) -> Result<(), BusIoError> {
        self.deliver(frame);
        Ok(())
    }

    fn recv(&mut self, timeout: Duration) -> Result<Option<BusEvent>, BusIoError> {
        let until = Instant::now() + timeout;
        loop {
            while let Some(ev) = self.queue.pop_front() {
                if self.passes(&ev) {
                    return Ok(Some(ev));
                }
            }
            self.poll();
            if !self.queue.is_empty() {
                continue;
            }
            let now = Instant::now();
            if now >= until {
                return Ok(None);
            }
            std::thread::sleep((until - now).min(Duration::from_micros(200)));
        }
    }

    fn set_filters(&mut self, filters: &[IdFilter]) -> Result<(), BusIoError> {
        self.filters = Some(filters.to_vec());
        Ok(())
    }
}

fn config() -> Config {
    Config::load(&Path::new(env!("CARGO_MANIFEST_DIR")).join("config/piidd-h.toml"))
        .expect("config/piidd-h.toml")
}

/// `n` axes brought up through the composition root and enabled; the cycle and its next index.
fn enabled_cycle(n: usize) -> (AxisCycle<InlineDrives, MonotonicClock>, u64, u64) {
    let base = config();
    let mut nodes = Vec::new();
    let mut plans = Vec::new();
    for i in 0..n {
        let mut c = base.clone();
        c.drive.node_id = i as u8 + 1;
        let node = NodeId::new(c.drive.node_id).expect("node IDs 1…8");
        let rs = RotorSettings::from_config(&c, node, Timing::Lockstep).expect("rotor settings");
        nodes.push(RotorNode::new(rs).expect("rotor node"));
        plans.push(AxisPlan {
            name: format!("axis{}", i + 1),
            settings: DriveSettings::from_config(&c.drive, c.controller.period),
            config: c,
        });
    }
    let plan = LoopPlan {
        period: base.controller.period,
        overrun_limit: base.safety.overrun_limit,
        policy: Default::default(),
    };
    let assembly =
        compose::bring_up(InlineDrives::new(nodes), &plans, plan).expect("bring-up inline");
    let mut cycle = assembly.cycle;
    // The rings' other ends stay alive for the benchmark's length (the cycle's telemetry ring
    // fills and then counts drops, without allocating).
    std::mem::forget(assembly.ends);
    let period_ns = (base.controller.period * 1e9) as u64;
    let mut k = 0;
    while (0..n).any(|i| cycle.drive(i).state() != Some(Cia402State::OperationEnabled)) {
        cycle.step(&CycleInfo::on_time(
            k,
            monotonic().as_nanos() as u64,
            period_ns,
        ));
        k += 1;
        assert!(k < 200, "the axes did not enable within 200 cycles");
    }
    (cycle, k, period_ns)
}

fn cycle(c: &mut Criterion) {
    let mut group = c.benchmark_group("cycle");
    for n in [1usize, 2, 4, 8] {
        let (mut cycle, mut k, period_ns) = enabled_cycle(n);
        group.bench_with_input(BenchmarkId::from_parameter(n), &n, |b, _| {
            b.iter(|| {
                cycle.step(&CycleInfo::on_time(
                    k,
                    monotonic().as_nanos() as u64,
                    period_ns,
                ));
                k += 1;
            })
        });
        assert!(
            (0..n).all(|i| cycle.drive(i).state() == Some(Cia402State::OperationEnabled)),
            "an axis left Operation enabled while measured"
        );
    }
    group.finish();

    let mut group = c.benchmark_group("drives");
    for n in [1usize, 2, 4, 8] {
        let (cycle, _, _) = enabled_cycle(n);
        let rpdos: Vec<CanFrame> = (0..n)
            .map(|i| {
                let d = cycle.drive(i);
                let cw = d.last_controlword().to_le_bytes();
                let tq = d.last_torque().to_le_bytes();
                CanFrame::new(d.rpdo_id(), &[cw[0], cw[1], tq[0], tq[1]]).expect("an RPDO1 frame")
            })
            .collect();
        let (mut bus, _) = cycle.into_parts();
        let sync = CanFrame::new(0x080, &[]).expect("SYNC");
        group.bench_with_input(BenchmarkId::from_parameter(n), &n, |b, _| {
            b.iter(|| {
                bus.deliver(&sync);
                for f in &rpdos {
                    bus.deliver(f);
                }
                bus.queue.clear();
            })
        });
    }
    group.finish();
}

criterion_group!(benches, cycle);
criterion_main!(benches);
