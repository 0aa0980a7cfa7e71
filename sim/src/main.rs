//! `virtual-rotor`: the stand-in CiA 402 drive on SocketCAN — one node, or several nodes (each
//! with its own plant) on one interface from one process. It parses the command line, builds
//! every node's [`RotorSettings`] ([`rotor_settings`], the one place that does), opens the
//! interface and runs [`fracaxis::rotor::run_nodes`]; all node behaviour lives in the library
//! ([`fracaxis::rotor`]). It must not grow node behaviour of its own. Logs go to stderr; SIGTERM
//! and SIGINT end it cleanly (exit 0).

use std::path::PathBuf;
use std::process::ExitCode;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;

use clap::{CommandFactory, FromArgMatches, Parser};
use fracaxis::bus::socketcan::SocketCanBus;
use fracaxis::canopen::NodeId;
use fracaxis::config::{AxesConfig, Config};
use fracaxis::rotor::{
    check_nodes, default_sync_timeout, run_nodes, FaultInjection, HomingCompletion, RotorNode,
    RotorSettings, Timing, Trigger,
};
const ABOUT: &str = "The virtual rotor: a CiA 402 servo drive (cyclic synchronous torque) whose \
motor is the exact J·θ'' + B·θ' + c·sign θ' = M physics (stiction at rest while |M| ≤ c) of the \
configuration's [plant] and [rotor] tables — or, where [rotor] says so, a real-world axis (breakaway torque, a first-order current loop, a compliant load, a transport delay, encoder lines and noise) — on a SocketCAN interface. It boots with a boot-up message, follows NMT, produces its heartbeat (0x1017), watches \
the host's heartbeat (0x1016), answers SDO, takes RPDO1 (0x6040 controlword + 0x6071 target \
torque, per mille of [drive].rated_torque) and sends TPDO1 (0x6041 statusword + 0x6064 position \
in counts) and TPDO2 (0x606C velocity actual + 0x6077 torque actual + 0x6061 mode display by \
default; the host may remap it, as the daemon does with [drive].feedback) on every SYNC while \
Operational.";

const AFTER: &str = "Timing: by default the physics follows the wall clock, integrated exactly \
between frames. With --lockstep only SYNCs move time, each by exactly --period: at SYNC k the \
rotor advances one period under the torque in force and is then sampled; the first SYNC after \
entering Operation enabled restarts it at rest at θ = 0. Runs are then deterministic. In real time with [rt].slowdown = K the physics run K times slower than the wall clock, for a daemon whose loop runs every K periods (a machine too slow for the period).

Faults: a host heartbeat timeout, or no SYNC for longer than the SYNC timeout once SYNCs were \
seen in Operation enabled, sends EMCY 0x8130 and puts the drive in Fault (torque off); \
--fault-at raises EMCY 0x2310. A fault reset (controlword bit 7 rising) clears it and sends \
EMCY 0x0000.

When a fault comes (--stop-heartbeat-at, --fault-at, --ignore-target-at): T seconds after the \
rotor starts (40 or 40s), or at the N-th SYNC it receives (300sync: SYNC 1 is the first; counted \
whatever the NMT state and before --drop-rate drops it). A SYNC count is in the host's cycles \
(the daemon's cycle k sends SYNC k + 1), so a test that injects after the move has run k \
cycles does not depend on how long bring-up took on a loaded machine; the fault is raised as \
that SYNC is handled, before the TPDOs that answer it, which already report it.

Several nodes: --node-id 1,2,3 serves nodes 1, 2 and 3 from this one process on one interface, \
each with its own rotor (plant, drive state, object dictionary); every frame received reaches \
every node, so an NMT broadcast and the SYNC reach all. Give --config once or once per node, in the order \
of --node-id; any other count is refused. One file for all: a file of one axis gives every node \
its [plant], [rotor] and [drive]; a file with [[axis]] tables gives each node the axis whose \
node_id it is (virtual-rotor --node-id 1,2 --config config/two-axis.toml). The nodes answer one SYNC, so [controller].period must be the same in every \
file (unless --period sets it for all). The other options apply to every node, except that \
the fault-injection options ({FAULTS}) apply only to the nodes of --fault-node when it is given; \
node k of --node-id (from 0) seeds its generator with --seed + k. Node IDs must differ.

Logging: RUST_LOG (default info) on stderr. Exit status: 0 after SIGTERM/SIGINT, 1 on a bus \
failure, 2 on bad arguments or configuration.";

/// The heading of the options that `--fault-node` restricts: the after-help lists them from it.
const FAULT_HEADING: &str = "Fault injection";

/// The command line with its after-help, whose list of fault-injection options is read from the
/// options under [`FAULT_HEADING`], so it cannot drift from them.
fn command() -> clap::Command {
    let cmd = Args::command();
    let faults: Vec<String> = cmd
        .get_arguments()
        .filter(|a| a.get_help_heading() == Some(FAULT_HEADING))
        .filter_map(|a| a.get_long().map(|l| format!("--{l}")))
        .collect();
    let after = AFTER.replace("{FAULTS}", &faults.join(", "));
    cmd.after_help(after)
}

#[derive(Debug, Parser)]
#[command(name = "virtual-rotor", version, about = ABOUT, allow_negative_numbers = true)]
struct Args {
    /// SocketCAN interface.
    #[arg(long, short = 'i', default_value = "vcan0", value_name = "IF")]
    interface: String,
    /// Node ID of the drive, 1..=127; several, comma-separated, serve several drives from this
    /// process (each its own rotor).
    #[arg(long, short = 'n', value_name = "N[,N...]", value_parser = parse_node,
          value_delimiter = ',', required = true)]
    node_id: Vec<NodeId>,
    /// Configuration file: [plant], [rotor] (inertia, damping: the rotor's own J and B over
    /// [plant]'s; coulomb, stiction: friction, N·m; current_bandwidth Hz; transport_delay s;
    /// encoder_resolution lines/rev; encoder_noise Gaussian σ, counts; seed; [rotor.load] inertia,
    /// stiffness, damping: a compliant load — see config/real-world.toml), [drive]
    /// (rated_torque, counts_per_rev, torque_apply), [rt].slowdown and [controller].period are
    /// used. The daemon reads the same file and ignores [rotor].
    /// Once for all nodes, or once per node in the order of --node-id.
    #[arg(long, short = 'c', value_name = "FILE", required = true)]
    config: Vec<PathBuf>,
    /// Host node ID whose heartbeat to watch from the start (0x1016 sub 1); the host may also
    /// write 0x1016 itself.
    #[arg(long, value_name = "N", value_parser = parse_node)]
    host_node_id: Option<NodeId>,
    /// Heartbeat consumer time for --host-node-id, ms.
    #[arg(long, value_name = "MS", default_value_t = 500)]
    host_heartbeat_ms: u16,
    /// Heartbeat producer time (initial 0x1017), ms; 0 = none.
    #[arg(long, value_name = "MS", default_value_t = 100)]
    heartbeat_ms: u16,
    /// Lockstep: each SYNC advances the physics by exactly one --period.
    #[arg(long)]
    lockstep: bool,
    /// Nominal SYNC period, s, of every node (default: [controller].period of the
    /// configuration).
    #[arg(long, value_name = "SECONDS", value_parser = parse_positive)]
    period: Option<f64>,
    /// SYNC-loss timeout, ms; 0 = no SYNC watchdog (default: 3 periods; in lockstep the larger
    /// of 3 periods and 500 ms).
    #[arg(long, value_name = "MS")]
    sync_timeout_ms: Option<u64>,
    /// Restrict the fault-injection options (listed under "Fault injection") to these nodes of
    /// --node-id (default: all of them).
    #[arg(long, value_name = "N[,N...]", value_parser = parse_node, value_delimiter = ',')]
    fault_node: Vec<NodeId>,
    /// Drop this share (0..=1) of received frames, chosen by a generator seeded with --seed.
    #[arg(help_heading = FAULT_HEADING)]
    #[arg(long, value_name = "P", default_value_t = 0.0, value_parser = parse_share)]
    drop_rate: f64,
    /// Seed of the fault-injection generator (drops, encoder noise); node k of --node-id (from
    /// 0) uses S + k.
    #[arg(long, value_name = "S", default_value_t = 1)]
    seed: u64,
    /// Delay every TPDO by this many µs after its SYNC.
    #[arg(help_heading = FAULT_HEADING)]
    #[arg(long, value_name = "D", default_value_t = 0)]
    tpdo_delay_us: u64,
    /// Stop sending heartbeats T seconds after start, or from the N-th SYNC received (Nsync,
    /// e.g. 300sync).
    #[arg(help_heading = FAULT_HEADING)]
    #[arg(long, value_name = "T|Nsync", value_parser = parse_trigger)]
    stop_heartbeat_at: Option<Trigger>,
    /// Raise a drive fault (EMCY 0x2310, over-current) T seconds after start, or at the N-th
    /// SYNC received (Nsync, e.g. 300sync).
    #[arg(help_heading = FAULT_HEADING)]
    #[arg(long, value_name = "T|Nsync", value_parser = parse_trigger)]
    fault_at: Option<Trigger>,
    /// Add uniform noise of ±COUNTS to the reported position (not [rotor].encoder_noise, the
    /// Gaussian σ of the real-world axis model).
    #[arg(help_heading = FAULT_HEADING)]
    #[arg(long, value_name = "COUNTS", default_value_t = 0)]
    encoder_jitter: u32,
    /// Ignore the target torque from T seconds after start, or from the N-th SYNC received
    /// (Nsync): apply none and clear statusword bit 12 (target used) in cyclic synchronous
    /// torque.
    #[arg(help_heading = FAULT_HEADING)]
    #[arg(long, value_name = "T|Nsync", value_parser = parse_trigger)]
    ignore_target_at: Option<Trigger>,
    /// Limit the applied torque inside the drive to PM per mille of the rated torque, below
    /// 0x6072 (as a drive's current limit does), with statusword bit 11 set while the target
    /// exceeds it.
    #[arg(help_heading = FAULT_HEADING)]
    #[arg(long, value_name = "PM")]
    internal_limit: Option<u16>,
}

fn parse_node(s: &str) -> Result<NodeId, String> {
    let v: u8 = s
        .parse()
        .map_err(|_| format!("{s:?} is not a node ID (1..=127)"))?;
    NodeId::new(v).ok_or_else(|| format!("node ID {v} outside 1..=127"))
}

fn parse_f64(s: &str) -> Result<f64, String> {
    let v: f64 = s.parse().map_err(|_| format!("{s:?} is not a number"))?;
    if v.is_finite() {
        Ok(v)
    } else {
        Err(format!("{s:?} is not a finite number"))
    }
}

fn parse_positive(s: &str) -> Result<f64, String> {
    let v = parse_f64(s)?;
    if v > 0.0 && v <= 10.0 {
        Ok(v)
    } else {
        Err(format!("{v} is not within (0, 10] seconds"))
    }
}

fn parse_time(s: &str) -> Result<f64, String> {
    let v = parse_f64(s)?;
    if (0.0..=1e6).contains(&v) {
        Ok(v)
    } else {
        Err(format!("{v} is not within 0..=1e6 seconds"))
    }
}

/// When a fault comes: `T` or `Ts` seconds after the start, or `Nsync`, the N-th SYNC (N ≥ 1).
fn parse_trigger(s: &str) -> Result<Trigger, String> {
    let t = s.trim();
    let lower = t.to_ascii_lowercase();
    if let Some(n) = lower.strip_suffix("sync") {
        let n: u64 = n.trim().parse().map_err(|_| {
            format!("{s:?}: a SYNC count is a whole number before \"sync\" (300sync)")
        })?;
        if n == 0 {
            return Err(format!(
                "{s:?}: SYNC counts start at 1 (1sync is the first SYNC received)"
            ));
        }
        return Ok(Trigger::Sync(n));
    }
    let secs = lower.strip_suffix('s').unwrap_or(&lower).trim();
    parse_time(secs)
        .map(|v| Trigger::At(Duration::from_secs_f64(v)))
        .map_err(|e| format!("{e} (give seconds, 40 or 40s, or a SYNC count, 300sync)"))
}

fn parse_share(s: &str) -> Result<f64, String> {
    let v = parse_f64(s)?;
    if (0.0..=1.0).contains(&v) {
        Ok(v)
    } else {
        Err(format!("{v} is not within 0..=1"))
    }
}

static STOP: AtomicBool = AtomicBool::new(false);

extern "C" fn on_signal(_: std::os::raw::c_int) {
    STOP.store(true, Ordering::Relaxed);
}

fn install_signals() -> Result<(), String> {
    use nix::sys::signal::{sigaction, SaFlags, SigAction, SigHandler, SigSet, Signal};
    // No SA_RESTART: the bus wait (ppoll) returns at once and the loop sees the flag.
    let act = SigAction::new(
        SigHandler::Handler(on_signal),
        SaFlags::empty(),
        SigSet::empty(),
    );
    for sig in [Signal::SIGTERM, Signal::SIGINT] {
        // SAFETY: the handler only stores to an atomic, which is async-signal-safe.
        unsafe { sigaction(sig, &act) }
            .map_err(|e| format!("cannot install {sig} handler: {e}"))?;
    }
    Ok(())
}

/// One node to serve: its ID and the configuration its rotor is built from. Today from
/// --node-id and --config ([`node_sources`]); a multi-axis configuration can give the same list.
#[derive(Debug, Clone, Copy)]
struct NodeSource<'a> {
    node: NodeId,
    config: &'a Config,
}

/// What the command line sets for the nodes beyond their configurations: shared timing,
/// heartbeats and watchdog, and the faults with the nodes they apply to.
#[derive(Debug, Clone, PartialEq)]
struct Common {
    timing: Timing,
    /// Overrides every configuration's [controller].period, s.
    period: Option<f64>,
    /// `Some(0)`: no SYNC watchdog; `None`: the default.
    sync_timeout_ms: Option<u64>,
    heartbeat_ms: u16,
    consumer: Option<(NodeId, u16)>,
    /// The injected faults; `seed` is node 0's (node k uses seed + k).
    faults: FaultInjection,
    /// The nodes the faults apply to; empty: all.
    fault_nodes: Vec<NodeId>,
}

impl Common {
    fn from_args(args: &Args) -> Self {
        Self {
            timing: if args.lockstep {
                Timing::Lockstep
            } else {
                Timing::RealTime
            },
            period: args.period,
            sync_timeout_ms: args.sync_timeout_ms,
            heartbeat_ms: args.heartbeat_ms,
            consumer: args.host_node_id.map(|h| (h, args.host_heartbeat_ms)),
            faults: FaultInjection {
                drop_rate: args.drop_rate,
                sync_drop_rate: 0.0,
                seed: args.seed,
                tpdo_delay: Duration::from_micros(args.tpdo_delay_us),
                stop_heartbeat_at: args.stop_heartbeat_at,
                fault_at: args.fault_at,
                encoder_noise: args.encoder_jitter,
                ignore_target_at: args.ignore_target_at,
                internal_limit: args.internal_limit,
                homing: HomingCompletion::default(),
            },
            fault_nodes: args.fault_node.clone(),
        }
    }
}

/// The argument checks that need no file: no node ID twice, one --config or one per node, the
/// --fault-node IDs among --node-id.
fn check_args(args: &Args) -> Result<(), String> {
    for (k, n) in args.node_id.iter().enumerate() {
        if args.node_id[..k].contains(n) {
            return Err(format!(
                "--node-id: node ID {} is given twice; every node on the bus needs its own",
                n.get()
            ));
        }
    }
    let (nodes, files) = (args.node_id.len(), args.config.len());
    if files != 1 && files != nodes {
        return Err(format!(
            "--config is given {files} times for {nodes} node IDs: give it once (for all nodes) \
             or once per node, in the order of --node-id"
        ));
    }
    if let Some(n) = args.fault_node.iter().find(|n| !args.node_id.contains(n)) {
        return Err(format!(
            "--fault-node {} is not one of the --node-id nodes ({})",
            n.get(),
            list(&args.node_id)
        ));
    }
    Ok(())
}

fn list(nodes: &[NodeId]) -> String {
    let v: Vec<String> = nodes.iter().map(|n| n.get().to_string()).collect();
    v.join(",")
}

/// Pair the --node-id nodes with their configurations (`configs`: one for all, or one per node,
/// as [`check_args`] ensured).
fn node_sources<'a>(nodes: &[NodeId], configs: &'a [Config]) -> Vec<NodeSource<'a>> {
    nodes
        .iter()
        .enumerate()
        .map(|(k, &node)| NodeSource {
            node,
            config: &configs[if configs.len() == 1 { 0 } else { k }],
        })
        .collect()
}

/// Every node's settings, in the order of `nodes`: the rotor of its configuration
/// ([`RotorSettings::from_config`]) with what `common` sets. Refuses configurations whose
/// [controller].period differ (without `common.period`), and any set [`check_nodes`] refuses.
fn rotor_settings(nodes: &[NodeSource], common: &Common) -> Result<Vec<RotorSettings>, String> {
    if common.period.is_none() {
        if let Some(first) = nodes.first() {
            let p0 = first.config.controller.period;
            if let Some(other) = nodes.iter().find(|n| n.config.controller.period != p0) {
                return Err(format!(
                    "the nodes answer one SYNC, so [controller].period must be the same for all: \
                     {} gives {} s (node {}), {} gives {} s (node {}); make them equal or give \
                     --period",
                    first.config.path.display(),
                    p0,
                    first.node.get(),
                    other.config.path.display(),
                    other.config.controller.period,
                    other.node.get()
                ));
            }
        }
    }
    let mut out = Vec::with_capacity(nodes.len());
    for (k, n) in nodes.iter().enumerate() {
        let mut s = RotorSettings::from_config(n.config, n.node, common.timing)
            .map_err(|e| e.to_string())?;
        if let Some(p) = common.period {
            s.period = Duration::from_secs_f64(p);
        }
        s.sync_timeout = match common.sync_timeout_ms {
            Some(0) => None,
            Some(ms) => Some(Duration::from_millis(ms)),
            None => Some(default_sync_timeout(common.timing, s.period)),
        };
        s.heartbeat_ms = common.heartbeat_ms;
        s.consumer = common.consumer;
        let seed = common.faults.seed.wrapping_add(k as u64);
        s.faults = if common.fault_nodes.is_empty() || common.fault_nodes.contains(&n.node) {
            FaultInjection {
                seed,
                ..common.faults.clone()
            }
        } else {
            FaultInjection {
                seed,
                ..FaultInjection::default()
            }
        };
        out.push(s);
    }
    check_nodes(&out).map_err(|e| e.to_string())?;
    Ok(out)
}

/// The settings of the command line: [`check_args`], the files, [`rotor_settings`].
fn settings(args: &Args) -> Result<Vec<RotorSettings>, String> {
    check_args(args)?;
    let configs = if let [one] = &args.config[..] {
        // One file for all nodes: a daemon configuration with [[axis]] tables gives each node the
        // axis configured on it (its [plant], [rotor], [drive]).
        let axes = AxesConfig::load(one).map_err(|e| e.to_string())?;
        if axes.is_single() {
            vec![axes.axes[0].config.clone()]
        } else {
            args.node_id
                .iter()
                .map(|n| {
                    axes.axes
                        .iter()
                        .find(|a| a.config.drive.node_id == n.get())
                        .map(|a| a.config.clone())
                        .ok_or_else(|| {
                            format!(
                                "{}: no [[axis]] has node_id = {} (the axes are on nodes {})",
                                one.display(),
                                n.get(),
                                axes.axes
                                    .iter()
                                    .map(|a| a.config.drive.node_id.to_string())
                                    .collect::<Vec<_>>()
                                    .join(", ")
                            )
                        })
                })
                .collect::<Result<Vec<_>, _>>()?
        }
    } else {
        args.config
            .iter()
            .map(|p| Config::load(p).map_err(|e| e.to_string()))
            .collect::<Result<Vec<_>, _>>()?
    };
    rotor_settings(
        &node_sources(&args.node_id, &configs),
        &Common::from_args(args),
    )
}

fn main() -> ExitCode {
    let args = Args::from_arg_matches(&command().get_matches()).unwrap_or_else(|e| e.exit());
    if let Err(e) = fracaxis::daemon::logging::init("info") {
        eprintln!("virtual-rotor: {e}");
        return ExitCode::from(2);
    }
    let settings = match settings(&args) {
        Ok(s) => s,
        Err(e) => {
            eprintln!("virtual-rotor: {e}");
            return ExitCode::from(2);
        }
    };
    let nodes: Result<Vec<RotorNode>, _> = settings.into_iter().map(RotorNode::new).collect();
    let mut nodes = match nodes {
        Ok(n) => n,
        Err(e) => {
            eprintln!("virtual-rotor: {e}");
            return ExitCode::from(2);
        }
    };
    if let Err(e) = install_signals() {
        eprintln!("virtual-rotor: {e}");
        return ExitCode::from(1);
    }
    let mut bus = match SocketCanBus::open(&args.interface) {
        Ok(b) => b,
        Err(e) => {
            eprintln!("virtual-rotor: {e}");
            return ExitCode::from(1);
        }
    };
    for node in &nodes {
        let s = node.settings();
        tracing::info!(
            interface = %args.interface,
            node = s.node.get(),
            inertia = s.plant.inertia,
            damping = s.plant.damping,
            real_world = ?s.real_world,
            timing = ?s.timing,
            period_s = s.period.as_secs_f64(),
            "virtual rotor up"
        );
    }
    match run_nodes(&mut bus, &mut nodes, &STOP) {
        Ok(()) => {
            for node in &nodes {
                let stats = node.stats();
                tracing::info!(
                    node = node.settings().node.get(),
                    ?stats,
                    "virtual rotor stopped"
                );
            }
            ExitCode::SUCCESS
        }
        Err(e) => {
            tracing::error!(error = %e, "virtual rotor bus failure");
            eprintln!("virtual-rotor: {e}");
            ExitCode::from(1)
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::path::Path;

    fn config(inertia: f64, period: f64, name: &str) -> Config {
        let text = format!(
            "[plant]\ninertia = {inertia:e}\ndamping = 2.0e-3\n\n[controller]\nlaw = \"pid\"\n\
             period = {period}\nkp = 0.25\nki = 0.005\nkd = 0.035\n"
        );
        Config::parse(&text, Path::new(name)).unwrap()
    }

    fn args(line: &[&str]) -> Args {
        Args::try_parse_from(std::iter::once("virtual-rotor").chain(line.iter().copied())).unwrap()
    }

    fn ids(v: &[u8]) -> Vec<NodeId> {
        v.iter().map(|&n| NodeId::new(n).unwrap()).collect()
    }

    /// The options under "Fault injection" are exactly those that set the injected faults
    /// (what --fault-node restricts), and the after-help lists them all: a new option must be
    /// given a value here, and lands in the list by its heading.
    #[test]
    fn the_fault_heading_holds_the_fault_options() {
        let value = |long: &str| -> Option<&str> {
            Some(match long {
                "interface" => "vcan1",
                "node-id" => "2",
                "config" => "b.toml",
                "host-node-id" => "5",
                "host-heartbeat-ms" => "300",
                "heartbeat-ms" => "50",
                "period" => "0.002",
                "sync-timeout-ms" => "9",
                "fault-node" => "1",
                "drop-rate" => "0.5",
                "seed" => "7",
                "tpdo-delay-us" => "10",
                "stop-heartbeat-at" => "1",
                "fault-at" => "1",
                "encoder-jitter" => "3",
                "ignore-target-at" => "1",
                "internal-limit" => "500",
                "lockstep" => return None,
                other => panic!("--{other}: give it a test value here"),
            })
        };
        let base = ["-n", "1", "-c", "a.toml"];
        let plain = Common::from_args(&args(&base)).faults;
        let cmd = command();
        let after = cmd.get_after_help().unwrap().to_string();
        let mut faults = 0;
        for a in cmd.get_arguments() {
            let Some(long) = a.get_long() else { continue };
            if matches!(long, "help" | "version") {
                continue;
            }
            let flag = format!("--{long}");
            let mut line: Vec<&str> = base.to_vec();
            line.push(&flag);
            if let Some(v) = value(long) {
                line.push(v);
            }
            let faults_set = Common::from_args(&args(&line)).faults != plain;
            let under = a.get_help_heading() == Some(FAULT_HEADING);
            // --seed seeds the generator of every node, faults or not: not a fault to restrict.
            if long != "seed" {
                assert_eq!(under, faults_set, "{flag}: heading vs. what it sets");
            }
            assert_eq!(
                under,
                after.contains(&format!("{flag},")) || after.contains(&format!("{flag})")),
                "{flag} in the after-help"
            );
            faults += usize::from(under);
        }
        assert!(faults >= 7, "{faults}");
    }

    /// The fault triggers: seconds (bare or with `s`), or a SYNC count with `sync`; a count
    /// of 0, a fraction of a SYNC and a negative time are refused with the forms to give.
    #[test]
    fn fault_triggers_are_seconds_or_a_sync_count() {
        let ms = |m| Trigger::At(Duration::from_millis(m));
        assert_eq!(parse_trigger("40"), Ok(ms(40_000)));
        assert_eq!(parse_trigger("2.5s"), Ok(ms(2_500)));
        assert_eq!(parse_trigger("0"), Ok(ms(0)));
        assert_eq!(parse_trigger("300sync"), Ok(Trigger::Sync(300)));
        assert_eq!(parse_trigger("1SYNC"), Ok(Trigger::Sync(1)));
        let e = parse_trigger("0sync").unwrap_err();
        assert!(e.contains("start at 1"), "{e}");
        let e = parse_trigger("2.5sync").unwrap_err();
        assert!(e.contains("whole number"), "{e}");
        let e = parse_trigger("-1").unwrap_err();
        assert!(e.contains("300sync") && e.contains("40s"), "{e}");
        let e = parse_trigger("soon").unwrap_err();
        assert!(e.contains("300sync"), "{e}");
        let a = args(&["-n", "1", "-c", "a.toml", "--fault-at", "300sync"]);
        assert_eq!(
            Common::from_args(&a).faults.fault_at,
            Some(Trigger::Sync(300))
        );
        let a = args(&["-n", "1", "-c", "a.toml", "--stop-heartbeat-at", "40"]);
        assert_eq!(
            Common::from_args(&a).faults.stop_heartbeat_at,
            Some(ms(40_000))
        );
    }

    #[test]
    fn node_ids_are_one_or_a_comma_separated_list() {
        assert_eq!(args(&["-n", "4", "-c", "a.toml"]).node_id, ids(&[4]));
        let a = args(&["--node-id", "1,2,3", "--config", "a.toml"]);
        assert_eq!(a.node_id, ids(&[1, 2, 3]));
        assert!(check_args(&a).is_ok());
        let a = args(&[
            "-n",
            "1,2",
            "-c",
            "a.toml",
            "-c",
            "b.toml",
            "--fault-node",
            "2",
        ]);
        assert_eq!(a.fault_node, ids(&[2]));
        assert!(check_args(&a).is_ok());
        let bad = Args::try_parse_from(["virtual-rotor", "-n", "1,x", "-c", "a.toml"]);
        assert!(bad.is_err());
        let bad = Args::try_parse_from(["virtual-rotor", "-n", "1,128", "-c", "a.toml"]);
        assert!(bad.is_err());
    }

    #[test]
    fn argument_errors_say_what_is_wrong() {
        let e = check_args(&args(&["-n", "1,2,3", "-c", "a", "-c", "b"])).unwrap_err();
        assert!(
            e.contains("--config is given 2 times for 3 node IDs"),
            "{e}"
        );
        let e = check_args(&args(&["-n", "1,2,1", "-c", "a"])).unwrap_err();
        assert!(e.contains("node ID 1 is given twice"), "{e}");
        let e = check_args(&args(&["-n", "1,2", "-c", "a", "--fault-node", "3"])).unwrap_err();
        assert!(e.contains("--fault-node 3") && e.contains("(1,2)"), "{e}");
    }

    #[test]
    fn one_config_per_node_gives_each_node_its_plant_and_faults_go_where_told() {
        let configs = [
            config(1.0e-3, 0.006, "a.toml"),
            config(3.0e-3, 0.006, "b.toml"),
        ];
        let nodes = node_sources(&ids(&[1, 2]), &configs);
        let mut common = Common::from_args(&args(&["-n", "1,2", "-c", "a", "-c", "b"]));
        common.faults.fault_at = Some(Trigger::Sync(300));
        common.faults.drop_rate = 0.1;
        common.fault_nodes = ids(&[2]);
        let s = rotor_settings(&nodes, &common).unwrap();
        assert_eq!(s.len(), 2);
        assert_eq!((s[0].node.get(), s[1].node.get()), (1, 2));
        assert_eq!((s[0].plant.inertia, s[1].plant.inertia), (1.0e-3, 3.0e-3));
        assert_eq!(s[0].faults.fault_at, None);
        assert_eq!(s[0].faults.drop_rate, 0.0);
        assert_eq!(s[1].faults.fault_at, Some(Trigger::Sync(300)));
        assert_eq!(s[1].faults.drop_rate, 0.1);
        assert_eq!((s[0].faults.seed, s[1].faults.seed), (1, 2));
        // Without --fault-node the faults reach every node.
        common.fault_nodes.clear();
        let s = rotor_settings(&nodes, &common).unwrap();
        assert!(s
            .iter()
            .all(|s| s.faults.fault_at == Some(Trigger::Sync(300))));
        // One file for all: the same plant, own node IDs.
        let one = [config(2.0e-3, 0.006, "a.toml")];
        let s = rotor_settings(&node_sources(&ids(&[5, 6, 7]), &one), &common).unwrap();
        assert!(s.iter().all(|s| s.plant.inertia == 2.0e-3));
        assert_eq!(s[2].node.get(), 7);
    }

    #[test]
    fn different_periods_are_refused_with_the_figures_unless_period_is_given() {
        let configs = [
            config(1.0e-3, 0.006, "a.toml"),
            config(1.0e-3, 0.004, "b.toml"),
        ];
        let nodes = node_sources(&ids(&[1, 2]), &configs);
        let mut common = Common::from_args(&args(&["-n", "1,2", "-c", "a", "-c", "b"]));
        let e = rotor_settings(&nodes, &common).unwrap_err();
        assert!(e.contains("[controller].period"), "{e}");
        assert!(e.contains("a.toml gives 0.006 s (node 1)"), "{e}");
        assert!(e.contains("b.toml gives 0.004 s (node 2)"), "{e}");
        common.period = Some(0.005);
        let s = rotor_settings(&nodes, &common).unwrap();
        assert!(s.iter().all(|s| s.period == Duration::from_millis(5)));
    }
}
