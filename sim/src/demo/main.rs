//! `fracaxis-demo`: the end-to-end demonstration, run by `sim/demo`.
//!
//! For each of the paper's controllers (PID, PII½DD½ C_H, C_L) it starts the virtual rotor with
//! the paper's plant in lockstep on a CAN interface, starts the daemon (`fracaxis run`) on the same
//! configuration, waits until the axis holds, commands the paper's 80 rad trapezoidal move over the
//! control socket with a 2 s record, and stops both with SIGTERM. It then compares what the daemon
//! measured over CAN (its move record) with what the offline simulation predicts with the same delay
//! and quantisation model, prints a table, writes SVG plots like the paper's Fig. 13 (measured
//! solid, predicted dashed) and, with `--json`, one JSON object as its last line.
//!
//! Then a coordinated run of two axes on one bus (config/two-axis.toml: axis "a" the paper's rotor
//! with C_H on node 1, axis "b" twice its J and B with the doubled PID's C_H on node 2, one
//! virtual-rotor process serving both): `move a=80 b=40 --together`, begun on one cycle, the
//! shorter move slowed in time to end with the longer. Its prediction is the offline simulation of
//! each axis on the trapezoid slowed by the closed-form factor s = T_a / T_b (speed ÷ s,
//! acceleration ÷ s²), computed here, not by the daemon.
//!
//! Then the real-world runs: the three controllers again, on a virtual rotor that is not the
//! daemon's model (config/real-world.toml's `[rotor]`: friction with breakaway, current loop,
//! compliant load, transport delay, encoder lines and noise), in real time — the rotor's physics
//! follow the clock, not the SYNCs — printing measured against the as-driven prediction of the
//! same `[rotor]`, with the ideal prediction (the paper's rigid rotor) beside it. These differ
//! honestly: the bus, the host's latency and the emulated machine's stalls are in the measurement
//! and in no prediction. The daemon's overrun and missed-TPDO limits are raised for them (an
//! emulated VM cannot hold 6 ms), and what was missed is reported.
//!
//! Exit status 0 only when every lockstep run completed with no missed exchange and measured
//! e_max and e_mean within 1 % of predicted, the two coordinated moves reach their targets on the
//! same cycle. The real-world runs are reported, not judged: their differences from the
//! predictions are the point, and in real time on a loaded or emulated machine a run may even
//! fault (it is then shown with the fault).

mod process;

use std::io::{BufRead, BufReader, Write};
use std::os::unix::net::UnixStream;
use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::time::{Duration, Instant};

use clap::Parser;
use fracaxis::config::Config;
use fracaxis::metrics::Metrics;
use fracaxis::plot::{Figure, Series};
use fracaxis::sim::{simulate, Sample, SimSpec};
use serde_json::{json, Value};

use process::Child;

/// Close the loop over CAN against the virtual rotor on the paper's move, for the paper's three
/// controllers, and compare the measured metrics with the offline prediction.
#[derive(Parser, Debug)]
#[command(name = "fracaxis-demo", version)]
struct Args {
    /// CAN interface (must exist and be up).
    #[arg(long, default_value = "vcan0")]
    interface: String,
    /// Directory of the fracaxis and virtual-rotor binaries (default: this binary's).
    #[arg(long, value_name = "DIR")]
    bin_dir: Option<PathBuf>,
    /// Directory of the preset configurations.
    #[arg(long, value_name = "DIR", default_value = "config")]
    presets: PathBuf,
    /// Where to write the plots, the traces and the logs.
    #[arg(long, value_name = "DIR", default_value = "target/demo")]
    out: PathBuf,
    /// TPDO timeout after SYNC, µs. The demo's drive is in lockstep (`[drive].lockstep`), so this
    /// may exceed the period: generous by default, because the demo may run in an emulated VM.
    #[arg(long, default_value_t = 200_000)]
    tpdo_timeout_us: u64,
    /// Print one JSON object as the last line.
    #[arg(long)]
    json: bool,
    /// The real-world runs' `[rt].slowdown`: the loop runs every K periods of wall time and the
    /// rotor's physics K times slower than the clock, so that an emulated VM, which cannot hold
    /// 6 ms, still closes a real-time loop whose timing errors shrink K-fold. 1 on a machine
    /// that holds the period.
    #[arg(long, value_name = "K", default_value_t = 8)]
    slowdown: u32,
    /// Which runs: the lockstep runs on the paper's rotor (three controllers and the two-axis
    /// run), the real-world runs in real time, or all.
    #[arg(long, value_enum, default_value_t = Which::All)]
    runs: Which,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
enum Which {
    All,
    Lockstep,
    RealWorld,
}

const RUNS: [(&str, &str); 3] = [
    ("pid", "pid.toml"),
    ("piidd-h", "piidd-h.toml"),
    ("piidd-l", "piidd-l.toml"),
];

/// The preset whose `[rotor]` the real-world runs graft onto each controller.
const REAL_WORLD: &str = "real-world.toml";

/// Which virtual rotor a run closes the loop on.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Axis {
    /// The paper's rigid rotor in lockstep: exact, deterministic.
    Ideal,
    /// config/real-world.toml's `[rotor]`, in real time.
    RealWorld,
}

struct Run {
    controller: String,
    /// Axes on the bus in this run (1, or 2 for the two-axis move).
    axes: usize,
    axis: Axis,
    measured: Metrics,
    /// The as-driven prediction (of the run's own rotor).
    predicted: Metrics,
    /// The ideal prediction (the paper's rigid rotor) of a real-world run.
    ideal: Option<Metrics>,
    /// How the move ended ("completed" for every lockstep run).
    outcome: String,
    trace: Vec<Sample>,
    predicted_trace: Vec<Sample>,
    loop_report: Value,
    exit_ok: bool,
}

fn main() -> ExitCode {
    let mut args = Args::parse();
    // The daemons run in their own directories under --out: a relative path (the defaults are)
    // would name another place for them — their records were written under
    // target/demo/pid/target/demo/pid/ while the demo waited for them under target/demo/pid/.
    for p in [&mut args.out, &mut args.presets] {
        match std::path::absolute(&*p) {
            Ok(a) => *p = a,
            Err(e) => {
                eprintln!("fracaxis-demo: error: {}: {e}", p.display());
                return ExitCode::from(2);
            }
        }
    }
    if let Some(d) = &mut args.bin_dir {
        match std::path::absolute(&*d) {
            Ok(a) => *d = a,
            Err(e) => {
                eprintln!("fracaxis-demo: error: {}: {e}", d.display());
                return ExitCode::from(2);
            }
        }
    }
    match demo(&args) {
        Ok(true) => ExitCode::SUCCESS,
        Ok(false) => ExitCode::from(1),
        Err(e) => {
            eprintln!("fracaxis-demo: error: {e}");
            ExitCode::from(2)
        }
    }
}

type Res<T> = Result<T, Box<dyn std::error::Error>>;

fn demo(args: &Args) -> Res<bool> {
    let bin_dir = match &args.bin_dir {
        Some(d) => d.clone(),
        None => std::env::current_exe()?
            .parent()
            .ok_or("no binary directory")?
            .to_path_buf(),
    };
    for b in ["fracaxis", "virtual-rotor"] {
        if !bin_dir.join(b).exists() {
            return Err(format!(
                "{} not found in {}: build the workspace first (cargo build --release --workspace)",
                b,
                bin_dir.display()
            )
            .into());
        }
    }
    std::fs::create_dir_all(&args.out)?;
    let mut runs = Vec::new();
    let mut ends = None;
    let single = |axis: Axis| -> Res<Vec<Run>> {
        RUNS.into_iter()
            .map(|(controller, preset)| {
                eprintln!(
                    "== {controller}{}: virtual rotor + fracaxis run on {} ==",
                    match axis {
                        Axis::Ideal => "".to_string(),
                        Axis::RealWorld =>
                            format!(" on the real-world rotor ({REAL_WORLD}'s [rotor]), real time"),
                    },
                    args.interface
                );
                one_run(args, &bin_dir, controller, &args.presets.join(preset), axis)
            })
            .collect()
    };
    if args.runs != Which::RealWorld {
        runs.extend(single(Axis::Ideal)?);
        eprintln!(
            "== two axes on one bus: one virtual-rotor for nodes 1 and 2 + fracaxis run on {} ==",
            args.interface
        );
        let (two, e) = two_axis_run(args, &bin_dir, &args.presets.join("two-axis.toml"))?;
        runs.extend(two);
        ends = Some(e);
    }
    if args.runs != Which::Lockstep {
        runs.extend(single(Axis::RealWorld)?);
    }
    report(args, &runs, ends)
}

/// When each coordinated move's reference reached its target, s from the move's start.
#[derive(Debug, Clone, Copy)]
struct Ends {
    a: f64,
    b: f64,
    period: f64,
}

/// The trapezoid's duration at `accel`, `speed` over `distance`, s (closed form).
fn trapezoid_duration(distance: f64, accel: f64, speed: f64) -> f64 {
    if distance >= speed * speed / accel {
        distance / speed + speed / accel
    } else {
        2.0 * (distance / accel).sqrt()
    }
}

/// A fresh run directory `args.out/name` holding the demo's configuration made from `preset`.
fn fresh_run_dir(args: &Args, name: &str, preset: &Path, axis: Axis) -> Res<(PathBuf, PathBuf)> {
    let dir = args.out.join(name);
    if dir.exists() {
        std::fs::remove_dir_all(&dir)?;
    }
    std::fs::create_dir_all(&dir)?;
    let config_path = demo_config(preset, &dir, args, axis)?;
    Ok((dir, config_path))
}

/// The virtual rotor for `nodes` (e.g. "1" or "1,2"), in lockstep for [`Axis::Ideal`], and then
/// the daemon, both on `config`, logging into `dir`.
fn start_rotor_and_daemon(
    args: &Args,
    bin_dir: &Path,
    dir: &Path,
    config: &Path,
    nodes: &str,
    axis: Axis,
) -> Res<(Child, Child)> {
    let cfg = config.display().to_string();
    let mut rotor_args = vec![
        "--interface",
        &args.interface,
        "--node-id",
        nodes,
        "--config",
        &cfg,
        // Its SYNC watchdog at 5 s, for the emulated VM's stalls.
        "--sync-timeout-ms",
        "5000",
    ];
    if axis == Axis::Ideal {
        rotor_args.push("--lockstep");
    }
    let rotor = Child::spawn(
        "virtual-rotor",
        &bin_dir.join("virtual-rotor"),
        &rotor_args,
        &dir.join("virtual-rotor.log"),
    )?;
    std::thread::sleep(Duration::from_millis(200));
    let daemon = Child::spawn(
        "fracaxis run",
        &bin_dir.join("fracaxis"),
        &["run", "--config", &cfg],
        &dir.join("fracaxis.log"),
    )?;
    Ok((rotor, daemon))
}

fn two_axis_run(args: &Args, bin_dir: &Path, preset: &Path) -> Res<(Vec<Run>, Ends)> {
    let (dir, config_path) = fresh_run_dir(args, "two-axis", preset, Axis::Ideal)?;
    let axes = fracaxis::config::AxesConfig::load(&config_path)?;
    let socket = axes.axes[0].config.daemon.socket.clone();
    let (mut rotor, mut daemon) =
        start_rotor_and_daemon(args, bin_dir, &dir, &config_path, "1,2", Axis::Ideal)?;
    let holding = |socket: &Path| {
        request(socket, &json!({"cmd": "status"})).ok().filter(|s| {
            ["a", "b"]
                .iter()
                .all(|n| s["axes"][n]["state"] == "holding")
        })
    };
    wait_for(
        "both axes to hold",
        Duration::from_secs(90),
        || holding(&socket),
        &mut [&mut daemon, &mut rotor],
    )?;
    let (ta, tb) = (80.0, 40.0);
    let horizon = axes.axes[0].config.horizon;
    let reply = request(
        &socket,
        &json!({"cmd": "move", "targets": {"a": ta, "b": tb}, "together": true, "record": horizon}),
    )?;
    if reply["ok"] != true {
        return Err(format!("the daemon refused the moves: {reply}").into());
    }
    let record = |name: &str| -> Res<Value> {
        let moves = dir.join("records").join(name).join("moves.jsonl");
        wait_for(
            "the move records",
            Duration::from_secs(120),
            || {
                std::fs::read_to_string(&moves)
                    .ok()
                    .and_then(|s| s.lines().next().map(str::to_owned))
                    .and_then(|l| serde_json::from_str(&l).ok())
            },
            &mut [],
        )
    };
    let lines = [record("a")?, record("b")?];
    let code = daemon.terminate(Duration::from_secs(20))?;
    let _ = rotor.terminate(Duration::from_secs(10));
    let exit_ok = code == Some(0);
    let loop_report: Value = std::fs::read_to_string(dir.join("records").join("loop.json"))
        .ok()
        .and_then(|s| serde_json::from_str(&s).ok())
        .unwrap_or(Value::Null);
    // The closed-form time scale of the shorter move: both last as long as the longer.
    let t = |c: &Config| c.trajectory.ok_or("two-axis.toml has no [trajectory]");
    let (ca, cb) = (&axes.axes[0].config, &axes.axes[1].config);
    let (pa, pb) = (t(ca)?, t(cb)?);
    let da = trapezoid_duration(ta, pa.accel, pa.speed);
    let db = trapezoid_duration(tb, pb.accel, pb.speed);
    let longest = da.max(db);
    let mut runs = Vec::new();
    let mut reached = [f64::NAN; 2];
    for (i, ((name, target, own, c), line)) in [("a", ta, da, ca), ("b", tb, db, cb)]
        .into_iter()
        .zip(&lines)
        .enumerate()
    {
        let outcome = line["outcome"].as_str().unwrap_or("?");
        if outcome != "completed" {
            return Err(format!("axis {name}: the move ended with \"{outcome}\"").into());
        }
        let s = longest / own;
        let mut scaled = c.clone();
        let tr = t(c)?;
        scaled.trajectory = Some(fracaxis::config::TrajectoryConfig {
            accel: tr.accel / (s * s),
            speed: tr.speed / s,
            distance: target,
        });
        let spec = SimSpec::as_driven(&scaled)?;
        let predicted = simulate(&spec, true)?;
        let f = |k: &str| line[k].as_f64().unwrap_or(f64::NAN);
        let csv = dir
            .join("records")
            .join(name)
            .join(line["csv"].as_str().ok_or("the record names no CSV")?);
        let trace = read_trace(&csv)?;
        reached[i] = trace
            .iter()
            .find(|p| (p.theta_ref - target).abs() < 1e-9)
            .map_or(f64::NAN, |p| p.t);
        runs.push(Run {
            controller: format!("2-axis {name}"),
            axes: 2,
            axis: Axis::Ideal,
            ideal: None,
            outcome: outcome.to_string(),
            measured: Metrics {
                e_max: f("e_max"),
                e_mean: f("e_mean"),
                m_max: f("m_max"),
                e_c: f("e_c"),
            },
            predicted: predicted.metrics,
            trace,
            predicted_trace: predicted.trace,
            loop_report: loop_report.clone(),
            exit_ok,
        });
    }
    let ends = Ends {
        a: reached[0],
        b: reached[1],
        period: ca.controller.period,
    };
    Ok((runs, ends))
}

/// A TOML file as a table.
fn toml_table(path: &Path) -> Res<toml::Table> {
    let text = std::fs::read_to_string(path).map_err(|e| format!("{}: {e}", path.display()))?;
    Ok(text
        .parse()
        .map_err(|e| format!("{}: {e}", path.display()))?)
}

/// The preset with the daemon's files in `dir` and the demo's interface and TPDO timeout; for
/// [`Axis::RealWorld`] with config/real-world.toml's `[rotor]` and the real-time settings.
fn demo_config(preset: &Path, dir: &Path, args: &Args, axis: Axis) -> Res<PathBuf> {
    let mut table = toml_table(preset)?;
    if axis == Axis::RealWorld {
        let real = toml_table(&args.presets.join(REAL_WORLD))?;
        let rotor = real
            .get("rotor")
            .ok_or(format!("{REAL_WORLD} has no [rotor] table"))?;
        table.insert("rotor".into(), rotor.clone());
        let rt = table
            .entry("rt")
            .or_insert(toml::Value::Table(Default::default()));
        let rt = rt.as_table_mut().ok_or("[rt] is not a table")?;
        rt.insert(
            "slowdown".into(),
            toml::Value::Integer(i64::from(args.slowdown)),
        );
    }
    let period = table
        .get("controller")
        .and_then(|c| c.get("period"))
        .and_then(toml::Value::as_float)
        .ok_or("the preset has no [controller].period")?;
    let drive = table
        .entry("drive")
        .or_insert(toml::Value::Table(Default::default()));
    let drive = drive.as_table_mut().ok_or("[drive] is not a table")?;
    drive.insert("interface".into(), args.interface.clone().into());
    match axis {
        Axis::Ideal => {
            drive.insert(
                "tpdo_timeout_us".into(),
                toml::Value::Integer(args.tpdo_timeout_us as i64),
            );
            // The rotor runs in lockstep: the daemon may wait for each TPDO past the period (an
            // emulated VM is slower than the 6 ms loop), and the physics, hence the comparison,
            // stay exact.
            drive.insert("lockstep".into(), true.into());
        }
        Axis::RealWorld => {
            // Real time: the TPDO within 80 % of the loop's (slowed-down) period.
            let window = (period * f64::from(args.slowdown) * 0.8 * 1e6) as i64;
            drive.insert("tpdo_timeout_us".into(), toml::Value::Integer(window));
        }
    }
    // A cold VM may take seconds to load the rotor's binary: wait for its boot-up. And its
    // scheduling stalls reach a few hundred ms: heartbeats (both ways) lost only after 1 s.
    drive.insert("boot_timeout_ms".into(), toml::Value::Integer(30_000));
    drive.insert("heartbeat_ms".into(), toml::Value::Integer(250));
    drive.insert("host_heartbeat_ms".into(), toml::Value::Integer(250));
    drive.insert("heartbeat_timeout_factor".into(), toml::Value::Integer(4));
    // A Unix socket cannot live on the VM's shared (9p) directories: keep it in /tmp.
    // (TMPDIR points at one inside the VM, so name /tmp itself.)
    let name = dir.file_name().and_then(|n| n.to_str()).unwrap_or("run");
    let socket =
        PathBuf::from("/tmp").join(format!("fracaxis-demo-{}-{name}.sock", std::process::id()));
    let mut daemon = toml::Table::new();
    daemon.insert("socket".into(), socket.display().to_string().into());
    daemon.insert(
        "records".into(),
        dir.join("records").display().to_string().into(),
    );
    table.insert("daemon".into(), toml::Value::Table(daemon));
    let path = dir.join("demo.toml");
    std::fs::write(&path, toml::to_string(&table)?)?;
    // Validate as the daemon will, so a mistake shows here with its line.
    Config::load(&path)?;
    Ok(path)
}

fn request(socket: &Path, line: &Value) -> Res<Value> {
    let mut s = UnixStream::connect(socket)?;
    s.set_read_timeout(Some(Duration::from_secs(10)))?;
    writeln!(s, "{line}")?;
    let mut reply = String::new();
    BufReader::new(&s).read_line(&mut reply)?;
    Ok(serde_json::from_str(&reply)?)
}

fn wait_for<T>(
    what: &str,
    timeout: Duration,
    mut f: impl FnMut() -> Option<T>,
    watch: &mut [&mut Child],
) -> Res<T> {
    let start = Instant::now();
    loop {
        if let Some(v) = f() {
            return Ok(v);
        }
        for c in watch.iter_mut() {
            if let Some(status) = c.exited() {
                return Err(format!(
                    "{} exited ({status}) while waiting for {what}; its log: {}",
                    c.name,
                    c.log.display()
                )
                .into());
            }
        }
        if start.elapsed() > timeout {
            return Err(format!("timed out after {timeout:?} waiting for {what}").into());
        }
        std::thread::sleep(Duration::from_millis(50));
    }
}

fn one_run(
    args: &Args,
    bin_dir: &Path,
    controller: &'static str,
    preset: &Path,
    axis: Axis,
) -> Res<Run> {
    let controller_name = match axis {
        Axis::Ideal => controller.to_string(),
        Axis::RealWorld => format!("real {controller}"),
    };
    let name = match axis {
        Axis::Ideal => controller.to_string(),
        Axis::RealWorld => format!("real-world-{controller}"),
    };
    let (dir, config_path) = fresh_run_dir(args, &name, preset, axis)?;
    let config = Config::load(&config_path)?;
    let socket = config.daemon.socket.clone();
    let (mut rotor, mut daemon) =
        start_rotor_and_daemon(args, bin_dir, &dir, &config_path, "1", axis)?;

    let status = |socket: &Path| request(socket, &json!({"cmd": "status"})).ok();
    wait_for(
        "the axis to hold",
        Duration::from_secs(60),
        || status(&socket).filter(|s| s["status"]["state"] == "holding"),
        &mut [&mut daemon, &mut rotor],
    )?;

    let t = config.trajectory.ok_or("the preset has no [trajectory]")?;
    let spec = SimSpec::as_driven(&config)?;
    let reply = request(
        &socket,
        &json!({"cmd": "move", "target": t.distance, "record": config.horizon}),
    )?;
    if reply["ok"] != true {
        return Err(format!("the daemon refused the move: {reply}").into());
    }
    let moves = dir.join("records").join("moves.jsonl");
    let line: Value = wait_for(
        "the move record",
        Duration::from_secs(120),
        || {
            std::fs::read_to_string(&moves)
                .ok()
                .and_then(|s| s.lines().next().map(str::to_owned))
                .and_then(|l| serde_json::from_str(&l).ok())
        },
        &mut [&mut daemon, &mut rotor],
    )?;
    let status_after = status(&socket).unwrap_or(Value::Null);

    let code = daemon.terminate(Duration::from_secs(20))?;
    let _ = rotor.terminate(Duration::from_secs(10));
    let exit_ok = code == Some(0);
    if !exit_ok {
        eprintln!(
            "  fracaxis run exited with {code:?} after SIGTERM (log: {})",
            daemon.log.display()
        );
    }

    let outcome = line["outcome"].as_str().unwrap_or("?").to_string();
    if outcome != "completed" && axis == Axis::Ideal {
        return Err(format!(
            "{controller}: the move ended with \"{outcome}\" (log: {})",
            daemon.log.display()
        )
        .into());
    }
    let f = |k: &str| line[k].as_f64().unwrap_or(f64::NAN);
    let measured = Metrics {
        e_max: f("e_max"),
        e_mean: f("e_mean"),
        m_max: f("m_max"),
        e_c: f("e_c"),
    };
    let csv = dir
        .join("records")
        .join(line["csv"].as_str().ok_or("the record names no CSV")?);
    let trace = read_trace(&csv)?;
    let predicted_run = simulate(&spec, true)?;
    let mut loop_report: Value = std::fs::read_to_string(dir.join("records").join("loop.json"))
        .ok()
        .and_then(|s| serde_json::from_str(&s).ok())
        .unwrap_or(Value::Null);
    if loop_report.is_null() {
        loop_report = json!({"cycles": status_after["status"]["cycles"], "missed": status_after["status"]["missed"]});
    }
    if line["samples"].as_u64() != Some(spec.samples() as u64) {
        eprintln!(
            "  warning: the record has {} samples, the prediction {}",
            line["samples"],
            spec.samples()
        );
    }
    let ideal = match axis {
        Axis::Ideal => None,
        Axis::RealWorld => Some(simulate(&SimSpec::ideal(&config)?, false)?.metrics),
    };
    Ok(Run {
        controller: controller_name,
        axes: 1,
        axis,
        ideal,
        outcome,
        measured,
        predicted: predicted_run.metrics,
        trace,
        predicted_trace: predicted_run.trace,
        loop_report,
        exit_ok,
    })
}

/// The move CSV of the daemon's records, as samples with t from the move's start.
fn read_trace(path: &Path) -> Res<Vec<Sample>> {
    let text = std::fs::read_to_string(path).map_err(|e| format!("{}: {e}", path.display()))?;
    let mut lines = text.lines();
    let header: Vec<&str> = lines.next().ok_or("empty trace")?.split(',').collect();
    let col = |name: &str| {
        header
            .iter()
            .position(|h| h.trim() == name)
            .ok_or(format!("no column {name} in {}", path.display()))
    };
    let (ct, cr, cp, ce, cm) = (
        col("t")?,
        col("theta_ref")?,
        col("theta")?,
        col("e")?,
        col("M")?,
    );
    let mut out = Vec::new();
    for l in lines {
        let v: Vec<f64> = l
            .split(',')
            .map(|x| x.trim().parse().unwrap_or(f64::NAN))
            .collect();
        if v.len() == header.len() {
            out.push(Sample {
                t: v[ct],
                theta_ref: v[cr],
                theta: v[cp],
                error: v[ce],
                torque: v[cm],
            });
        }
    }
    if let Some(t0) = out.first().map(|s| s.t) {
        out.iter_mut().for_each(|s| s.t -= t0);
    }
    Ok(out)
}

fn rel(a: f64, b: f64) -> f64 {
    (a - b) / b
}

fn report(args: &Args, runs: &[Run], ends: Option<Ends>) -> Res<bool> {
    let mut ok = true;
    println!();
    println!(
        "{:<9} {:>21} {:>21} {:>21} {:>23}   {:>7} {:>6}  latency µs p50/p99/max",
        "", "e_max rad", "e_mean rad", "M_max N·m", "E_c N²m²s", "cycles", "missed"
    );
    println!(
        "{:<9} {:>21} {:>21} {:>21} {:>23}",
        "", "meas / pred", "meas / pred", "meas / pred", "meas / pred"
    );
    for r in runs.iter().filter(|r| r.axis == Axis::Ideal) {
        let (m, p) = (r.measured, r.predicted);
        let l = &r.loop_report;
        let lat = &l["latency_us"];
        println!(
            "{:<9} {:>9.4} / {:<9.4} {:>9.4} / {:<9.4} {:>9.4} / {:<9.4} {:>10.5} / {:<10.5}   {:>7} {:>6}  {}/{}/{}",
            r.controller, m.e_max, p.e_max, m.e_mean, p.e_mean, m.m_max, p.m_max, m.e_c, p.e_c, l["cycles"], l["missed"],
            fmt_us(&lat["p50"]), fmt_us(&lat["p99"]), fmt_us(&lat["max"])
        );
        let close = rel(m.e_max, p.e_max).abs() <= 0.01 && rel(m.e_mean, p.e_mean).abs() <= 0.01;
        let missed = l["missed"].as_u64().unwrap_or(u64::MAX);
        if !close {
            println!(
                "  {}: measured e_max/e_mean differ from predicted by more than 1 %",
                r.controller
            );
        }
        if missed != 0 {
            println!("  {}: {missed} missed exchanges", r.controller);
        }
        ok &= close && missed == 0 && r.exit_ok;
    }
    if let Some(e) = ends {
        let together = (e.a - e.b).abs() <= 0.5 * e.period;
        println!(
            "two axes, move a=80 b=40 --together: references at their targets {:.3} s and {:.3} s after the start ({})",
            e.a,
            e.b,
            if together { "the same cycle" } else { "NOT together" }
        );
        ok &= together;
    }
    let real: Vec<&Run> = runs.iter().filter(|r| r.axis == Axis::RealWorld).collect();
    if !real.is_empty() {
        println!();
        println!("real-world rotor ({REAL_WORLD}'s [rotor]) in real time, slowed down {}-fold ([rt].slowdown): measured / as-driven prediction / ideal prediction, and measured against each", args.slowdown);
        println!(
            "{:<13} {:>38} {:>38} {:>38}   {:>7} {:>6}  latency µs p50/p99/max",
            "", "e_max rad", "e_mean rad", "M_max N·m", "cycles", "missed"
        );
        for r in &real {
            let (m, p) = (r.measured, r.predicted);
            let i = r.ideal.unwrap_or(p);
            let cell = |a: f64, b: f64, c: f64| {
                format!(
                    "{a:.4} / {b:.4} / {c:.4} ({:+.1} %, {:+.1} %)",
                    100.0 * rel(a, b),
                    100.0 * rel(a, c)
                )
            };
            let l = &r.loop_report;
            let lat = &l["latency_us"];
            println!(
                "{:<13} {:>38} {:>38} {:>38}   {:>7} {:>6}  {}/{}/{}{}",
                r.controller,
                cell(m.e_max, p.e_max, i.e_max),
                cell(m.e_mean, p.e_mean, i.e_mean),
                cell(m.m_max, p.m_max, i.m_max),
                l["cycles"],
                l["missed"],
                fmt_us(&lat["p50"]),
                fmt_us(&lat["p99"]),
                fmt_us(&lat["max"]),
                if r.outcome == "completed" {
                    String::new()
                } else {
                    format!("  (the move ended with \"{}\")", r.outcome)
                }
            );
        }
        let done = real.iter().filter(|r| r.outcome == "completed").count();
        println!(
            "real-world runs: {done} of {} completed (in real time on this machine; reported, not judged)",
            real.len()
        );
        plot(
            &args.out.join("real-world.svg"),
            "Real-world rotor in real time over CAN: measured (solid) and as-driven prediction (dashed)",
            &real,
        )?;
    }
    let single: Vec<&Run> = runs
        .iter()
        .filter(|r| r.axis == Axis::Ideal && r.axes == 1)
        .collect();
    if !single.is_empty() {
        plot(
            &args.out.join("fig13.svg"),
            "Trapezoidal move over CAN against the virtual rotor: measured (solid) and predicted (dashed)",
            &single,
        )?;
    }
    let two: Vec<&Run> = runs.iter().filter(|r| r.axes == 2).collect();
    if !two.is_empty() {
        plot(
            &args.out.join("two-axis.svg"),
            "Two axes on one bus, move a=80 b=40 --together: measured (solid) and predicted (dashed)",
            &two,
        )?;
    }
    println!("plots: {0}/fig13.svg, {0}/two-axis.svg and {0}/real-world.svg (measured solid, predicted dashed); traces and logs in {0}/<controller>/, {0}/two-axis/ and {0}/real-world-<controller>/", args.out.display());
    println!(
        "demo: {}",
        if ok {
            "PASS (lockstep runs: measured within 1 % of predicted, no missed exchange)"
        } else {
            "FAIL"
        }
    );
    if args.json {
        let m = |x: &Metrics| json!({"e_max": x.e_max, "e_mean": x.e_mean, "m_max": x.m_max, "e_c": x.e_c});
        let runs: Vec<Value> = runs
            .iter()
            .map(|r| {
                let l = &r.loop_report;
                json!({
                    "controller": r.controller,
                    "axes": r.axes,
                    "plant": match r.axis { Axis::Ideal => "ideal", Axis::RealWorld => "real-world" },
                    "lockstep": r.axis == Axis::Ideal,
                    "outcome": r.outcome,
                    "measured": m(&r.measured),
                    "predicted": m(&r.predicted),
                    "predicted_ideal": r.ideal.as_ref().map(m),
                    "loop": {"cycles": l["cycles"], "missed": l["missed"], "latency_us": {"p50": l["latency_us"]["p50"], "p99": l["latency_us"]["p99"], "max": l["latency_us"]["max"]}},
                })
            })
            .collect();
        let together = ends.map(
            |e| json!({"a_s": e.a, "b_s": e.b, "same_cycle": (e.a - e.b).abs() <= 0.5 * e.period}),
        );
        println!("{}", json!({ "runs": runs, "together": together }));
    }
    Ok(ok)
}

fn fmt_us(v: &Value) -> String {
    v.as_f64()
        .map(|x| format!("{x:.0}"))
        .unwrap_or_else(|| "?".into())
}

/// θ, e and M of `runs` against time, measured solid and predicted dashed, with the set-point of
/// each run whose reference differs from the first's, into the SVG file `path`.
fn plot(path: &Path, title: &str, runs: &[&Run]) -> Res<()> {
    let mut panels = [Vec::new(), Vec::new(), Vec::new()];
    for (i, r) in runs.iter().enumerate() {
        for (trace, dashed, what) in [
            (&r.trace, false, "measured"),
            (&r.predicted_trace, true, "predicted"),
        ] {
            let fields: [fn(&Sample) -> f64; 3] = [|s| s.theta, |s| s.error, |s| s.torque];
            for (panel, f) in panels.iter_mut().zip(fields) {
                panel.push(Series {
                    label: format!("{} {what}", r.controller),
                    points: trace.iter().map(|s| (s.t, f(s))).collect(),
                    color: i,
                    dashed,
                });
            }
        }
    }
    // One set-point for runs of one reference (the three controllers), one per run otherwise.
    let end = |r: &Run| r.predicted_trace.last().map(|s| s.theta_ref);
    let distinct = runs
        .iter()
        .any(|r| end(r) != runs.first().and_then(|f| end(f)));
    for (i, r) in runs
        .iter()
        .enumerate()
        .take(if distinct { runs.len() } else { 1 })
    {
        panels[0].push(Series {
            label: if distinct {
                format!("{} set-point", r.controller)
            } else {
                "set-point".into()
            },
            points: r
                .predicted_trace
                .iter()
                .map(|s| (s.t, s.theta_ref))
                .collect(),
            color: runs.len() + i,
            dashed: false,
        });
    }
    let [theta, error, torque] = panels;
    Figure::time_history(title, theta, error, torque).write_svg(path)?;
    Ok(())
}
