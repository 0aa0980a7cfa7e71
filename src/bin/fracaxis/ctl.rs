//! `fracaxis ctl`: talk to the running daemon over its control socket.

use std::io::{BufRead, BufReader, Write};
use std::os::unix::net::UnixStream;
use std::path::{Path, PathBuf};
use std::time::Duration;

use fracaxis::config::{Config, DEFAULT_SOCKET};
use fracaxis::control::Gains;
use fracaxis::daemon::axis::{AxisState, AxisStatus};
use fracaxis::daemon::excitation::IdentifyPlan;
use fracaxis::daemon::protocol::Request;
use serde_json::Value;

use crate::output::{gains_line, CliResult};

/// Query and command the running daemon (`fracaxis run`) through its control socket.
///
/// The socket is `--socket PATH`, else `[daemon].socket` of `--config FILE`, else
/// /run/fracaxis/fracaxis.sock. It is mode 0660: run as root or as a member of its group.
#[derive(clap::Args, Debug)]
#[command(
    after_help = "Examples:\n  fracaxis ctl status\n  fracaxis ctl --config /etc/fracaxis/fracaxis.toml move 80\n  fracaxis ctl stop --json\n  fracaxis ctl identify --amplitude 1 --duration 12"
)]
pub struct Args {
    /// The control socket.
    #[arg(long, conflicts_with = "config", global = true)]
    socket: Option<PathBuf>,
    /// Take the socket path from this configuration's [daemon] section.
    #[arg(long, global = true)]
    config: Option<PathBuf>,
    /// Print the daemon's JSON reply instead of a summary.
    #[arg(long, global = true)]
    json: bool,
    #[command(subcommand)]
    action: Action,
}

#[derive(clap::Subcommand, Debug)]
enum Action {
    /// State, position, gains, cycle count and loop latency.
    Status,
    /// Move to an absolute position, rad.
    Move {
        /// Target, rad.
        #[arg(allow_negative_numbers = true)]
        target: f64,
        /// Keep recording for at least SECONDS from the start of the move (so the record covers
        /// the settling too, like the paper's 2 s metrics).
        #[arg(long, value_name = "SECONDS")]
        record: Option<f64>,
    },
    /// Stop the current move and hold.
    Stop,
    /// Clear a drive fault.
    FaultReset,
    /// The gains in force.
    Gains,
    /// An identification move: a multisine position reference around the current position
    /// under the running law, recorded like a move (for `fracaxis identify --record`).
    ///
    /// The band is placed around the loop's gain crossover (with [plant] and the gains in
    /// force) and well below it; the amplitude (default: the largest that keeps the model's
    /// torque J θ'' + B θ' within 25 % of the torque limit, at most 2 rad) is refused if that
    /// torque would exceed 50 % of it. The axis must be holding.
    Identify {
        /// Peak excursion around the current position, rad.
        #[arg(long, value_name = "RAD")]
        amplitude: Option<f64>,
        /// Duration, s (default 12).
        #[arg(long, value_name = "SECONDS")]
        duration: Option<f64>,
        /// Keep recording for at least SECONDS from the start (default: the duration).
        #[arg(long, value_name = "SECONDS")]
        record: Option<f64>,
    },
}

fn socket_path(a: &Args) -> Result<PathBuf, Box<dyn std::error::Error>> {
    Ok(match (&a.socket, &a.config) {
        (Some(p), _) => p.clone(),
        (None, Some(c)) => Config::load(c)?.daemon.socket,
        (None, None) => PathBuf::from(DEFAULT_SOCKET),
    })
}

fn connect(path: &Path) -> Result<UnixStream, String> {
    UnixStream::connect(path).map_err(|e| {
        let p = path.display();
        match e.kind() {
            std::io::ErrorKind::NotFound => format!(
                "the fracaxis daemon is not running: no control socket at {p} (start it with `systemctl start fracaxis` or `fracaxis run`; see --socket/--config)"
            ),
            std::io::ErrorKind::ConnectionRefused => {
                format!("the fracaxis daemon is not running: nothing listens on {p} (a stale socket)")
            }
            std::io::ErrorKind::PermissionDenied => format!(
                "permission denied on {p}: the socket is mode 0660; run as root or as a member of its group"
            ),
            _ => format!("cannot connect to {p}: {e}"),
        }
    })
}

/// Send one request, return the reply line.
fn exchange(path: &Path, request: Request) -> Result<String, String> {
    let stream = connect(path)?;
    let timeout = Some(Duration::from_secs(5));
    let io = |e: std::io::Error| format!("talking to the daemon on {}: {e}", path.display());
    stream.set_read_timeout(timeout).map_err(io)?;
    stream.set_write_timeout(timeout).map_err(io)?;
    (&stream)
        .write_all(request.to_line().as_bytes())
        .map_err(io)?;
    let mut reply = String::new();
    BufReader::new(&stream).read_line(&mut reply).map_err(io)?;
    if reply.is_empty() {
        return Err(format!(
            "the daemon on {} closed the connection without a reply",
            path.display()
        ));
    }
    Ok(reply.trim_end().to_string())
}

fn print_status(s: &AxisStatus) {
    match &s.state {
        AxisState::Fault { reason } => println!("state     fault: {reason}"),
        other => println!("state     {}", other.word()),
    }
    println!("position  {:.6} rad", s.position);
    match s.target {
        Some(t) => println!("target    {t:.6} rad"),
        None => println!("target    none"),
    }
    println!("gains     {}", gains_line(&s.gains));
    println!("cycles    {}   faults {}", s.cycles, s.faults);
    println!(
        "latency   p50 {:.1} µs   p99 {:.1} µs   max {:.1} µs",
        s.latency.p50_us, s.latency.p99_us, s.latency.max_us
    );
}

pub fn run(a: Args) -> CliResult {
    let path = socket_path(&a)?;
    let request = match a.action {
        Action::Status => Request::Status,
        Action::Move { target, record } => {
            if !target.is_finite() {
                return Err(format!("move target must be finite, got {target}").into());
            }
            Request::Move { target, record }
        }
        Action::Stop => Request::Stop,
        Action::FaultReset => Request::FaultReset,
        Action::Gains => Request::Gains,
        Action::Identify {
            amplitude,
            duration,
            record,
        } => Request::Identify {
            amplitude,
            duration,
            record,
        },
    };
    let line = exchange(&path, request)?;
    let reply: Value = serde_json::from_str(&line)
        .map_err(|e| format!("the daemon's reply is not JSON ({e}): {line}"))?;
    if reply["ok"] != Value::Bool(true) {
        let why = reply["error"].as_str().unwrap_or("no reason given");
        return Err(format!("the daemon refused: {why}").into());
    }
    if a.json {
        println!("{line}");
        return Ok(());
    }
    match request {
        Request::Status => {
            let s: AxisStatus = serde_json::from_value(reply["status"].clone())
                .map_err(|e| format!("unexpected status from the daemon ({e}): {line}"))?;
            print_status(&s);
        }
        Request::Gains => {
            let g: Gains = serde_json::from_value(reply["gains"].clone())
                .map_err(|e| format!("unexpected gains from the daemon ({e}): {line}"))?;
            println!("{}", gains_line(&g));
        }
        Request::Move { target, .. } => println!("moving to {target} rad"),
        Request::Stop => println!("stopping"),
        Request::FaultReset => println!("fault reset sent"),
        Request::Identify { .. } => {
            let p: IdentifyPlan = serde_json::from_value(reply["identify"].clone())
                .map_err(|e| format!("unexpected plan from the daemon ({e}): {line}"))?;
            println!(
                "identification move: ±{:.4} rad for {} s (fades {} s), {} sines over {:.3} … {:.3} rad/s (crossover {:.3} rad/s)",
                p.amplitude, p.duration, p.fade, p.components, p.band[0], p.band[1], p.crossover
            );
            println!(
                "model torque peak {:.4} N·m of the {} N·m limit, peak speed {:.3} rad/s; the record lands in [daemon].records",
                p.peak_torque, p.torque_limit, p.peak_speed
            );
        }
    }
    Ok(())
}
