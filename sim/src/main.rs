//! `virtual-rotor`: the stand-in CiA 402 drive on SocketCAN. It parses the command line, opens
//! the interface and runs [`fracaxis::rotor::run_loop`]; all node behaviour lives in the library
//! ([`fracaxis::rotor`]). Logs go to stderr; SIGTERM and SIGINT end it cleanly (exit 0).

use std::path::PathBuf;
use std::process::ExitCode;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;

use clap::Parser;
use fracaxis::bus::socketcan::SocketCanBus;
use fracaxis::canopen::NodeId;
use fracaxis::config::Config;
use fracaxis::rotor::{default_sync_timeout, run_loop, RotorNode, RotorSettings, Timing};

const ABOUT: &str = "The virtual rotor: a CiA 402 servo drive (cyclic synchronous torque) whose \
motor is the exact J·θ'' + B·θ' + c·sign θ' = M physics (stiction at rest while |M| ≤ c) of the \
configuration's [plant] and [rotor] tables, on a SocketCAN interface. It boots with a boot-up message, follows NMT, produces its heartbeat (0x1017), watches \
the host's heartbeat (0x1016), answers SDO, takes RPDO1 (0x6040 controlword + 0x6071 target \
torque, per mille of [drive].rated_torque) and sends TPDO1 (0x6041 statusword + 0x6064 position \
in counts) on every SYNC while Operational.";

const AFTER: &str = "Timing: by default the physics follows the wall clock, integrated exactly \
between frames. With --lockstep only SYNCs move time, each by exactly --period: at SYNC k the \
rotor advances one period under the torque in force and is then sampled; the first SYNC after \
entering Operation enabled restarts it at rest at θ = 0. Runs are then deterministic.

Faults: a host heartbeat timeout, or no SYNC for longer than the SYNC timeout once SYNCs were \
seen in Operation enabled, sends EMCY 0x8130 and puts the drive in Fault (torque off); \
--fault-at raises EMCY 0x2310. A fault reset (controlword bit 7 rising) clears it and sends \
EMCY 0x0000.

Logging: RUST_LOG (default info) on stderr. Exit status: 0 after SIGTERM/SIGINT, 1 on a bus \
failure, 2 on bad arguments or configuration.";

#[derive(Debug, Parser)]
#[command(name = "virtual-rotor", version, about = ABOUT, after_help = AFTER)]
struct Args {
    /// SocketCAN interface.
    #[arg(long, short = 'i', default_value = "vcan0", value_name = "IF")]
    interface: String,
    /// Node ID of the drive, 1..=127.
    #[arg(long, short = 'n', value_name = "N", value_parser = parse_node)]
    node_id: NodeId,
    /// Configuration file: [plant], [rotor] (inertia, damping: the rotor's own J and B over
    /// [plant]'s; coulomb: friction, N·m), [drive] (rated_torque, counts_per_rev, torque_apply)
    /// and [controller].period are used. The daemon reads the same file and ignores [rotor].
    #[arg(long, short = 'c', value_name = "FILE")]
    config: PathBuf,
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
    /// Nominal SYNC period, s (default: [controller].period of the configuration).
    #[arg(long, value_name = "SECONDS", value_parser = parse_positive)]
    period: Option<f64>,
    /// SYNC-loss timeout, ms; 0 = no SYNC watchdog (default: 3 periods; in lockstep the larger
    /// of 3 periods and 500 ms).
    #[arg(long, value_name = "MS")]
    sync_timeout_ms: Option<u64>,
    /// Drop this share (0..=1) of received frames, chosen by a generator seeded with --seed.
    #[arg(long, value_name = "P", default_value_t = 0.0, value_parser = parse_share)]
    drop_rate: f64,
    /// Seed of the fault-injection generator (drops, encoder noise).
    #[arg(long, value_name = "S", default_value_t = 1)]
    seed: u64,
    /// Delay every TPDO by this many µs after its SYNC.
    #[arg(long, value_name = "D", default_value_t = 0)]
    tpdo_delay_us: u64,
    /// Stop sending heartbeats T seconds after start.
    #[arg(long, value_name = "T", value_parser = parse_time)]
    stop_heartbeat_at: Option<f64>,
    /// Raise a drive fault (EMCY 0x2310, over-current) T seconds after start.
    #[arg(long, value_name = "T", value_parser = parse_time)]
    fault_at: Option<f64>,
    /// Add uniform noise of ±COUNTS to the reported position.
    #[arg(long, value_name = "COUNTS", default_value_t = 0)]
    encoder_noise: u32,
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

fn settings(args: &Args) -> Result<RotorSettings, String> {
    let cfg = Config::load(&args.config).map_err(|e| e.to_string())?;
    let timing = if args.lockstep {
        Timing::Lockstep
    } else {
        Timing::RealTime
    };
    let mut s =
        RotorSettings::from_config(&cfg, args.node_id, timing).map_err(|e| e.to_string())?;
    if let Some(p) = args.period {
        s.period = Duration::from_secs_f64(p);
    }
    s.sync_timeout = match args.sync_timeout_ms {
        Some(0) => None,
        Some(ms) => Some(Duration::from_millis(ms)),
        None => Some(default_sync_timeout(timing, s.period)),
    };
    s.heartbeat_ms = args.heartbeat_ms;
    s.consumer = args.host_node_id.map(|h| (h, args.host_heartbeat_ms));
    s.faults.drop_rate = args.drop_rate;
    s.faults.seed = args.seed;
    s.faults.tpdo_delay = Duration::from_micros(args.tpdo_delay_us);
    s.faults.stop_heartbeat_at = args.stop_heartbeat_at.map(Duration::from_secs_f64);
    s.faults.fault_at = args.fault_at.map(Duration::from_secs_f64);
    s.faults.encoder_noise = args.encoder_noise;
    s.validate().map_err(|e| e.to_string())?;
    Ok(s)
}

fn main() -> ExitCode {
    let args = Args::parse();
    if let Err(e) = fracaxis::daemon::logging::init("info") {
        eprintln!("virtual-rotor: {e}");
        return ExitCode::from(2);
    }
    let s = match settings(&args) {
        Ok(s) => s,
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
    let mut node = match RotorNode::new(s) {
        Ok(n) => n,
        Err(e) => {
            eprintln!("virtual-rotor: {e}");
            return ExitCode::from(2);
        }
    };
    tracing::info!(
        interface = %args.interface,
        node = args.node_id.get(),
        inertia = node.settings().plant.inertia,
        damping = node.settings().plant.damping,
        coulomb = node.settings().coulomb,
        timing = ?node.settings().timing,
        period_s = node.settings().period.as_secs_f64(),
        "virtual rotor up"
    );
    match run_loop(&mut bus, &mut node, &STOP) {
        Ok(stats) => {
            tracing::info!(?stats, "virtual rotor stopped");
            ExitCode::SUCCESS
        }
        Err(e) => {
            tracing::error!(error = %e, "virtual rotor bus failure");
            eprintln!("virtual-rotor: {e}");
            ExitCode::from(1)
        }
    }
}
