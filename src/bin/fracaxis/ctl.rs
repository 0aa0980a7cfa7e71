//! `fracaxis ctl`: talk to the running daemon over its control socket.

use std::io::{BufRead, BufReader, Write};
use std::os::unix::net::UnixStream;
use std::path::{Path, PathBuf};
use std::time::Duration;

use fracaxis::axis::excitation::IdentifyPlan;
use fracaxis::axis::service::{AxisState, AxisStatus};
use fracaxis::config::{Config, DEFAULT_SOCKET};
use fracaxis::control::{FilterSpec, Gains};
use fracaxis::daemon::protocol::Request;
use serde_json::Value;

use crate::design::filter_line;
use crate::output::{gains_line, CliResult};

/// Query and command the running daemon (`fracaxis run`) through its control socket.
///
/// The socket is `--socket PATH`, else `[daemon].socket` of `--config FILE`, else
/// /run/fracaxis/fracaxis.sock. It is mode 0660: run as root or as a member of its group.
#[derive(clap::Args, Debug)]
#[command(
    after_help = "Examples:\n  fracaxis ctl status\n  fracaxis ctl --config /etc/fracaxis/fracaxis.toml move 80\n  fracaxis ctl stop --json\n  fracaxis ctl identify --amplitude 1 --duration 12\n  fracaxis ctl --config /etc/fracaxis/fracaxis.toml bode --excite torque --out bode\n  fracaxis ctl --config /etc/fracaxis/fracaxis.toml autotune   identify, response, fit, design, gate, measure, write\n  fracaxis ctl reload          review the edited file, wait for the verdict\n\nSeveral axes ([[axis]] tables): name one with --axis NAME; status, stop and fault-reset without\n--axis act on every axis. Moves of several axes begin on the same cycle:\n  fracaxis ctl move a=10 b=20             each at its own pace\n  fracaxis ctl move a=10 b=20 --together  slowed in time so that all end together\n\nA triggered capture of the last cycles (CSV and SVG):\n  fracaxis ctl scope --trigger move --pre 0.5 --post 3 --out scope-move"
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
    /// The axis, by its [[axis]] name (needed for move, gains and identify when the daemon
    /// drives several).
    #[arg(long, global = true, value_name = "NAME")]
    axis: Option<String>,
    #[command(subcommand)]
    action: Action,
}

#[derive(clap::Subcommand, Debug)]
enum Action {
    /// State, position, gains, cycle count, the host torque limit in force (and where it came
    /// from), the cycles spent at it and at the drive's internal limit, and loop latency.
    Status,
    /// Move to an absolute position, rad: `move 80`, or several axes on the same cycle:
    /// `move a=10 b=20 [--together]`.
    Move {
        /// Target, rad; or NAME=RAD for each axis to move together.
        #[arg(allow_negative_numbers = true, required = true, num_args = 1..)]
        targets: Vec<String>,
        /// With NAME=RAD targets: slow each move in time so that all end when the longest does.
        #[arg(long)]
        together: bool,
        /// Keep recording for at least SECONDS from the start of the move (so the record covers
        /// the settling too, like the paper's 2 s metrics).
        #[arg(long, value_name = "SECONDS")]
        record: Option<f64>,
    },
    /// Stop the current move and hold.
    Stop,
    /// Take the current position as zero: from then on positions, move targets, records and
    /// the soft limits [safety].min_position / max_position count from it. Refused unless the
    /// axis holds still. The zero is kept in [daemon].state (one file per axis) and applies
    /// again after a restart of the daemon, as long as the drive keeps its position (0x6064).
    Home,
    /// Clear a drive fault.
    FaultReset,
    /// The gains in force.
    Gains,
    /// Review the configuration file as SIGHUP does (`systemctl reload fracaxis`) and wait for
    /// the verdict: per axis "applied" (new gains handed to the loop, bumplessly), "unchanged"
    /// or "refused" with the reason (the running gains are kept), and the new gains' sampled
    /// margins from the gain gate (PM, GM, M_s, crossover). Exits 1 if any axis was refused.
    /// Always the whole file: every axis is reviewed. SIGHUP returns at once and leaves the
    /// verdict to the journal; use this when a person or a script needs the answer.
    Reload,
    /// A live view in the terminal: per axis θ_ref and θ, e, and M (commanded, and the drive's
    /// torque actual where mapped) over the last --window seconds, beside the state, law and
    /// gains, their sampled margins (PM, GM, M_s: the daemon's when it reports them, else those of
    /// --config FILE's [plant] and timing), latency p50/p99/max, missed exchanges, cycles at
    /// the torque limits and dropped samples; every axis side by side, or only --axis NAME.
    ///
    /// Keys: q quit · m move (type a target in rad, enter) · s stop · h home · tab or ←/→
    /// pick the axis the keys act on. Needs a terminal: for scripts use `ctl status --json`,
    /// for a capture `ctl scope`.
    #[command(
        after_help = "Examples:\n  fracaxis ctl watch\n  fracaxis ctl --config /etc/fracaxis/fracaxis.toml watch --axis a --window 10"
    )]
    Watch {
        /// Seconds of history shown.
        #[arg(long, value_name = "S", default_value_t = 5.0)]
        window: f64,
    },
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
    /// A triggered capture of the axis' last cycles (move, fault, error-above=X,
    /// position-cross=X), with pre-trigger: DIR/scope.csv and DIR/scope.svg.
    Scope(crate::ctl_scope::ScopeArgs),
    // Its help is the doc of `BodeArgs`.
    Bode(crate::ctl_bode::BodeArgs),
    // Its help is the doc of `AutotuneArgs`.
    Autotune(crate::ctl_autotune::AutotuneArgs),
}

fn socket_path(a: &Args) -> Result<PathBuf, Box<dyn std::error::Error>> {
    Ok(match (&a.socket, &a.config) {
        (Some(p), _) => p.clone(),
        (None, Some(c)) => Config::load(c)?.daemon.socket,
        (None, None) => PathBuf::from(DEFAULT_SOCKET),
    })
}

pub(crate) fn connect(path: &Path) -> Result<UnixStream, String> {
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

/// How long `ctl reload` waits for the review's verdict.
const RELOAD_WAIT: Duration = Duration::from_secs(120);

/// Send one request, return the reply line (waiting at most `wait` for it).
pub(crate) fn exchange(path: &Path, request: Request, wait: Duration) -> Result<String, String> {
    let stream = connect(path)?;
    let timeout = Some(wait);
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
    println!("filter    {}", filter_line(&s.filter));
    println!(
        "zero      {:.6} rad of the drive's position (ctl home)",
        s.zero
    );
    println!(
        "cycles    {}   faults {}   TPDO1 missed {}   TPDO2 missed {}",
        s.cycles, s.faults, s.missed, s.feedback_missed
    );
    if let Some(l) = s.torque_limit {
        println!("torque    limit ±{} N·m ({})", l.value, l.source.describe());
    }
    println!(
        "limited   {} cycles at the host torque limit, {} with the drive's internal limit (bit 11)",
        s.saturated_cycles, s.drive_limit_cycles
    );
    println!(
        "latency   p50 {:.1} µs   p99 {:.1} µs   max {:.1} µs",
        s.latency.p50_us, s.latency.p99_us, s.latency.max_us
    );
}

/// A review's verdict, an axis a line: its verdict, the gains in force, the margins or why not.
fn print_reload(r: &Value) {
    let fig = |v: &Value, unit: &str| {
        v.as_f64()
            .map_or("—".to_string(), |x| format!("{x:.3}{unit}"))
    };
    for a in r["axes"].as_array().into_iter().flatten() {
        let name = a["axis"].as_str().unwrap_or("?");
        let verdict = a["verdict"].as_str().unwrap_or("?");
        let gains = serde_json::from_value::<Gains>(a["gains"].clone())
            .map_or_else(|_| a["gains"].to_string(), |g| gains_line(&g));
        println!("axis {name}: {verdict}   {gains}");
        if let Some(why) = a["reason"].as_str() {
            println!("  refused: {why}");
        }
        let m = &a["margins"];
        if m.is_object() {
            println!(
                "  sampled loop: PM {}   GM {}   M_s {}   crossover {}",
                fig(&m["pm_deg"], "°"),
                fig(&m["gm_db"], " dB"),
                fig(&m["ms"], ""),
                fig(&m["crossover"], " rad/s")
            );
        }
    }
}

/// The last fault's flight record, where the status has one.
fn print_flight(status: &Value) {
    if let Some(f) = status["flight_record"].as_str() {
        println!("flight    {f} (the last fault's record, in the records directory)");
    }
}

/// `move 80` (one axis) or `move a=10 b=20` (several, on the same cycle).
fn move_request(
    targets: &[String],
    together: bool,
    record: Option<f64>,
    axis: Option<String>,
) -> Result<Request, String> {
    let number = |s: &str| -> Result<f64, String> {
        let v: f64 = s
            .parse()
            .map_err(|_| format!("{s:?} is not a number of radians"))?;
        if v.is_finite() {
            Ok(v)
        } else {
            Err(format!("move target must be finite, got {s}"))
        }
    };
    if let [one] = targets {
        if !one.contains('=') {
            if together {
                return Err("--together moves several axes: give NAME=RAD targets".into());
            }
            return Ok(Request::Move {
                target: Some(number(one)?),
                targets: None,
                together: false,
                record,
                axis,
            });
        }
    }
    if axis.is_some() {
        return Err("NAME=RAD targets name their axes: leave out --axis".into());
    }
    let mut map = std::collections::BTreeMap::new();
    for t in targets {
        let (name, v) = t
            .split_once('=')
            .ok_or_else(|| format!("{t:?}: several targets are given as NAME=RAD"))?;
        if map.insert(name.to_string(), number(v)?).is_some() {
            return Err(format!("axis {name:?} is given two targets"));
        }
    }
    Ok(Request::Move {
        target: None,
        targets: Some(map),
        together,
        record,
        axis: None,
    })
}

pub fn run(a: Args) -> CliResult {
    let path = socket_path(&a)?;
    let axis = a.axis.clone();
    let request = match a.action {
        Action::Status => Request::Status { axis },
        Action::Move {
            targets,
            together,
            record,
        } => move_request(&targets, together, record, axis)?,
        Action::Stop => Request::Stop { axis },
        Action::Home => Request::Home { axis },
        Action::FaultReset => Request::FaultReset { axis },
        Action::Gains => Request::Gains { axis },
        Action::Reload if axis.is_some() => {
            return Err("reload reviews the whole file, every axis: leave out --axis".into())
        }
        Action::Reload => Request::Reload {},
        Action::Watch { window } => {
            if a.json {
                return Err(
                    "ctl watch draws a live view: it has no --json (see `ctl status --json`)"
                        .into(),
                );
            }
            return Ok(crate::watch::run(
                &path,
                || connect(&path),
                a.config.as_deref(),
                axis,
                window,
            )?);
        }
        Action::Scope(s) => return crate::ctl_scope::run(&path, axis, a.json, &s),
        Action::Bode(b) => {
            return crate::ctl_bode::run(&path, a.config.as_deref(), axis, a.json, &b)
        }
        Action::Autotune(t) => {
            return crate::ctl_autotune::run(&path, a.config.as_deref(), axis, a.json, &t)
        }
        Action::Identify {
            amplitude,
            duration,
            record,
        } => Request::Identify {
            amplitude,
            duration,
            record,
            excite: None,
            band: None,
            axis,
        },
    };
    // A review's gate takes well under a second, longer on a slow machine or with a long memory.
    let wait = if matches!(request, Request::Reload {}) {
        RELOAD_WAIT
    } else {
        Duration::from_secs(5)
    };
    let line = exchange(&path, request.clone(), wait)?;
    // The daemon has answered: from here on only stdout is written (`ctl status | head`).
    crate::output::quiet_on_closed_stdout();
    let reply: Value = serde_json::from_str(&line)
        .map_err(|e| format!("the daemon's reply is not JSON ({e}): {line}"))?;
    if reply["ok"] != Value::Bool(true) {
        let why = reply["error"].as_str().unwrap_or("no reason given");
        return Err(format!("the daemon refused: {why}").into());
    }
    let refused = reply["reload"]["applied"] == Value::Bool(false);
    if a.json {
        println!("{line}");
        return if refused {
            Err("the reload was refused (see the reply)".into())
        } else {
            Ok(())
        };
    }
    // A review of the file runs (SIGHUP): the gains shown may change when it ends.
    let reload = reply["reload"].as_str().map(str::to_string);
    let status = matches!(request, Request::Status { .. });
    match request {
        Request::Status { .. } if reply.get("axes").is_some() => {
            let axes = reply["axes"].as_object().cloned().unwrap_or_default();
            for (i, (name, v)) in axes.iter().enumerate() {
                let s: AxisStatus = serde_json::from_value(v.clone())
                    .map_err(|e| format!("unexpected status from the daemon ({e}): {line}"))?;
                if i > 0 {
                    println!();
                }
                println!("axis      {name}");
                print_status(&s);
                print_flight(v);
            }
        }
        Request::Status { .. } => {
            let s: AxisStatus = serde_json::from_value(reply["status"].clone())
                .map_err(|e| format!("unexpected status from the daemon ({e}): {line}"))?;
            print_status(&s);
            print_flight(&reply["status"]);
        }
        Request::Home { .. } => println!(
            "zero requested: the loop takes the current position as zero if the axis holds (see `ctl status`)"
        ),
        Request::Gains { .. } => {
            let g: Gains = serde_json::from_value(reply["gains"].clone())
                .map_err(|e| format!("unexpected gains from the daemon ({e}): {line}"))?;
            println!("{}", gains_line(&g));
            let f: FilterSpec = serde_json::from_value(reply["filter"].clone())
                .map_err(|e| format!("unexpected filter from the daemon ({e}): {line}"))?;
            println!("filter: {}", filter_line(&f));
        }
        Request::Move {
            target: Some(target),
            ..
        } => println!("moving to {target} rad"),
        Request::Move {
            targets: Some(t),
            together,
            ..
        } => {
            let list: Vec<String> = t.iter().map(|(n, v)| format!("{n} to {v} rad")).collect();
            println!(
                "moving {}{}",
                list.join(", "),
                if together { ", ending together" } else { "" }
            )
        }
        Request::Move { .. } => {}
        // Not one of ctl's actions (clients such as `ctl watch` ask for it themselves).
        Request::Samples { .. } | Request::Scope { .. } | Request::Trial { .. } => {}
        Request::Stop { .. } => println!("stopping"),
        Request::Reload {} => {
            print_reload(&reply["reload"]);
            if refused {
                return Err("the reload was refused: the running gains are kept".into());
            }
        }
        Request::FaultReset { .. } => println!("fault reset sent"),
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
    match reload {
        Some(r) if status => println!("reload    {r}"),
        Some(r) => eprintln!("reload {r}: the gains may change when it ends"),
        None => {}
    }
    Ok(())
}
