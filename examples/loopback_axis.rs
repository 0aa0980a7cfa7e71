//! The first thing to run: two axes closing their loops over CANopen with no hardware and no
//! kernel CAN — the daemon's own cycle (`fracaxis::compose`, as `fracaxis run` builds it) on the
//! in-memory bus, against the virtual rotor's nodes in a thread, in lockstep (each SYNC advances
//! the physics by exactly one period, so the run is the same on any machine).
//!
//! ```sh
//! cargo run --example loopback_axis
//! ```
//!
//! It brings both drives up (SDO, PDO mapping, NMT), enables them through CiA 402, moves axis
//! "a" by 2 rad and axis "b" by 6 rad begun on the same cycle and time-scaled to end together,
//! and prints what each axis did, from the telemetry the services would record. Read it beside
//! `src/compose.rs` and `src/axis/cycle.rs`.

use std::path::Path;
use std::time::Duration;

use fracaxis::axis::{AxisEvent, CycleRequest, MoveEnd, MoveSet, SetMove, Telemetry, MAX_AXES};
use fracaxis::bus::memory::MemoryHub;
use fracaxis::canopen::NodeId;
use fracaxis::compose::{self, AxisPlan, LoopPlan};
use fracaxis::config::Config;
use fracaxis::drive::DriveSettings;
use fracaxis::rotor::{spawn_many_on_bus, RotorSettings, Timing};
use fracaxis::rt::{monotonic, CycleControl, CycleInfo};

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let paper = Config::load(&Path::new(env!("CARGO_MANIFEST_DIR")).join("config/piidd-h.toml"))?;
    let period = paper.controller.period;
    // Axis "a" is the paper's rotor on node 1; axis "b" the same on node 2 (a real file would
    // say so with [[axis]] tables: see config/two-axis.toml).
    let mut plans = Vec::new();
    let mut rotors = Vec::new();
    for (name, node) in [("a", 1u8), ("b", 2)] {
        let mut c = paper.clone();
        c.drive.node_id = node;
        let id = NodeId::new(node).expect("a node ID");
        rotors.push(RotorSettings::from_config(&c, id, Timing::Lockstep)?);
        let settings = DriveSettings {
            // Lockstep: the rotor answers each SYNC when its thread runs; give it time.
            tpdo_timeout: Duration::from_millis(200),
            ..DriveSettings::from_config(&c.drive, c.controller.period)
        };
        plans.push(AxisPlan {
            name: name.into(),
            config: c,
            settings,
        });
    }
    let (host_side, drive_side) = MemoryHub::pair(256);
    let rotor = spawn_many_on_bus(drive_side, rotors)?;
    let plan = LoopPlan {
        period,
        overrun_limit: u32::MAX,
        policy: Default::default(),
    };
    let compose::Assembly {
        mut cycle,
        mut ends,
    } = compose::bring_up(host_side, &plans, plan)?;
    println!("both drives up: {:?}", ends.drives);

    // Step the cycle as the RT thread would (here without SCHED_FIFO: lockstep makes timing moot).
    let mut step = |k: u64| {
        let now = monotonic().as_nanos() as u64;
        cycle.step(&CycleInfo::on_time(k, now, (period * 1e9) as u64))
    };
    let mut enabled = 0;
    let mut ended = [None; 2];
    let mut peak_error = [0.0f64; 2];
    for k in 0..2000u64 {
        if step(k) == CycleControl::Stop {
            break;
        }
        for t in ends.telemetry.drain() {
            match t {
                Telemetry::Event {
                    axis,
                    event: AxisEvent::Enabled,
                    ..
                } => {
                    println!("cycle {k}: axis {axis} enabled, holding");
                    enabled += 1;
                    if enabled == 2 {
                        let mut moves = [None; MAX_AXES];
                        moves[0] = Some(SetMove {
                            target: 2.0,
                            id: 1,
                            record_samples: 0,
                        });
                        moves[1] = Some(SetMove {
                            target: 6.0,
                            id: 2,
                            record_samples: 0,
                        });
                        let set = MoveSet {
                            moves,
                            together: true,
                        };
                        ends.requests
                            .lock()
                            .expect("the request ring")
                            .push(CycleRequest::Moves(set));
                    }
                }
                Telemetry::Event {
                    axis,
                    k,
                    event: AxisEvent::MoveEnded { end, .. },
                } => {
                    println!("cycle {k}: axis {axis} move ended: {end:?}");
                    if end == MoveEnd::Completed {
                        ended[usize::from(axis)] = Some(k);
                    }
                }
                Telemetry::Sample(s) if s.move_id != 0 => {
                    let e = &mut peak_error[usize::from(s.axis)];
                    *e = e.max(s.error.abs());
                }
                _ => {}
            }
        }
        if ended.iter().all(Option::is_some) {
            break;
        }
    }
    for (i, name) in ["a", "b"].iter().enumerate() {
        println!(
            "axis {name}: move completed at cycle {:?}, peak |e| {:.5} rad",
            ended[i], peak_error[i]
        );
    }
    let stats = rotor.stop()?;
    println!(
        "the rotor nodes saw {} and {} SYNCs",
        stats[0].syncs, stats[1].syncs
    );
    Ok(())
}
