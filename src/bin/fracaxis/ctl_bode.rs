//! `fracaxis ctl bode`: the axis' frequency response measured live. The daemon plans and runs
//! the excitation (`{"cmd":"identify"}` with its `excite` and `band`, [`fracaxis::axis::excitation`])
//! and records it like any move; this client follows the move's cycles through the `samples`
//! request, writes them as DIR/record.csv in the move-record format and measures that file
//! exactly as `fracaxis bode --record` does ([`crate::bode::record`]: one path for both), under
//! the law the daemon runs — the configuration's `[controller]` with the gains in force.

use std::io::{BufRead, BufReader, Write};
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use fracaxis::axis::excitation::{Excite, IdentifyPlan};
use fracaxis::config::Config;
use fracaxis::control::Gains;
use fracaxis::daemon::protocol::{Request, WireSample, WireState};
use fracaxis::daemon::records::CSV_COLUMNS;
use fracaxis::frf::Reading;
use serde_json::Value;

use crate::output::{ensure_dir, CliResult};
use crate::watch::sample::{parse_reply, request_line};

/// Seconds without a new cycle from the daemon before the capture gives up.
const STALL: Duration = Duration::from_secs(20);
/// Pause between two `samples` requests.
const POLL: Duration = Duration::from_millis(100);
/// The longest wait for one reply (a slow machine serialising a window of samples).
const REPLY: Duration = Duration::from_secs(30);
/// Samples asked for per request.
const PER_REQUEST: usize = 1000;

/// The axis' frequency response measured live (needs --config): measured P, L and margins
/// beside the model's.
///
/// A multisine added to the position reference (default, the identification move of `ctl
/// identify`) or to the torque command, under the running law; from the record the plant
/// P = Θ/M, L = C·P, S, T with a coherence per line, and the measured crossover, PM, GM and M_s
/// beside the model's.
///
/// --excite reference: the identification multisine around the current position (amplitude in
/// rad, the same guards as `ctl identify`: the model torque J θ'' + B θ' within 50 % of the
/// torque limit, the speed within half of [safety].max_speed, the soft travel limits).
/// --excite torque: the reference held, the multisine added to the torque command after the
/// law (after [controller.filter] and the law's own limit, before the host torque limit, so the
/// recorded M is what the drive applies); amplitude in N·m, at most 50 % of the torque limit
/// (default 25 %), the speed it drives by [plant] and the loop within half of
/// [safety].max_speed, the excursion off the held reference (its following error) within half
/// of [safety].following_error_limit. Either: the band around the loop's crossover unless --band W1:W2
/// (rad/s, up to half the Nyquist frequency), 12 sines, 12 s by default; the axis must hold.
///
/// Needs --config FILE, the file the daemon runs (its [controller] gives C, its [plant] the
/// model's curves; the gains are those the daemon reports in force). Writes DIR/record.csv
/// (the run, in the move-record format: `fracaxis bode --record DIR/record.csv --config FILE
/// [--excite torque] [--band W1:W2]` reads it again), DIR/bode.csv (a line per sine: ω, P, the
/// model's P, L, S, T, coherence) and DIR/bode.svg (measured points, faded where the coherence
/// is below 0.95, over the model's curves). --json prints {"band", "points": [{"w", "p_db",
/// "p_deg", "l_db", "l_deg", "coherence"}], "measured": {"crossover", "pm_deg", "gm_db",
/// "ms"}, "model": {…}}; null where the crossing is outside the measured band.
#[derive(clap::Args, Debug)]
#[command(
    after_help = "Examples:\n  fracaxis ctl --config /etc/fracaxis/fracaxis.toml bode --out bode-ref\n  fracaxis ctl --config /etc/fracaxis/fracaxis.toml bode --excite torque --amplitude 0.3 --out bode-torque\n  fracaxis ctl --config axes.toml --axis b bode --band 5:120 --duration 20 --out b --json\n\nThen, offline, the same figures from the record:\n  fracaxis bode --record bode-torque/record.csv --config /etc/fracaxis/fracaxis.toml --excite torque"
)]
pub struct BodeArgs {
    /// Where the multisine goes: `reference` (rad) or `torque` (N·m).
    #[arg(long, value_name = "HOW", default_value = "reference")]
    excite: Excite,
    /// The band W1:W2, rad/s (default: around the loop's crossover, as `ctl identify`).
    #[arg(long, value_name = "W1:W2", value_parser = crate::bode::record::parse_band)]
    band: Option<[f64; 2]>,
    /// Peak amplitude: rad for the reference, N·m for the torque (default: the plan's).
    #[arg(long, value_name = "A")]
    amplitude: Option<f64>,
    /// Duration, s (default 12).
    #[arg(long, value_name = "SECONDS")]
    duration: Option<f64>,
    /// The directory for record.csv, bode.csv and bode.svg (created if missing).
    #[arg(long, value_name = "DIR")]
    out: PathBuf,
}

/// One request and its reply line on a connection of its own.
fn ask(path: &Path, request: Request) -> Result<Value, String> {
    let what = request.to_line();
    let line = crate::ctl::exchange(path, request, REPLY)
        .map_err(|e| format!("{e} (asking {})", what.trim_end()))?;
    let v: Value = serde_json::from_str(&line)
        .map_err(|e| format!("the daemon's reply is not JSON ({e}): {line}"))?;
    if v["ok"] != Value::Bool(true) {
        let why = v["error"].as_str().unwrap_or("no reason given");
        return Err(format!("the daemon refused: {why}"));
    }
    Ok(v)
}

/// Run `ctl bode` against the daemon on `socket`.
pub fn run(
    socket: &Path,
    config: Option<&Path>,
    axis: Option<String>,
    json: bool,
    a: &BodeArgs,
) -> CliResult {
    let Some(config_path) = config else {
        return Err(
            "ctl bode needs --config FILE, the file the daemon runs: its [controller] is \
                    the C of L = C·P and its [plant] the model drawn beside the measurement"
                .into(),
        );
    };
    let mut config = Config::load_axis(config_path, axis.as_deref())?;
    let gains: Gains = serde_json::from_value(
        ask(socket, Request::Gains { axis: axis.clone() })?["gains"].clone(),
    )
    .map_err(|e| format!("unexpected gains from the daemon: {e}"))?;
    if std::mem::discriminant(&gains) != std::mem::discriminant(&config.controller.gains) {
        return Err(format!(
            "the daemon runs a {} law, {} gives {}: give the file the daemon runs",
            gains.law_name(),
            config_path.display(),
            config.controller.gains.law_name()
        )
        .into());
    }
    config.controller.gains = gains;
    ensure_dir(&a.out)?;
    // Where the ring stands before the request: the move's cycles come after it.
    let since = crate::watch::sample::parse_reply(&exchange_line(
        socket,
        &request_line(axis.as_deref(), u64::MAX, 1),
    )?)?
    .next;
    let reply = ask(
        socket,
        Request::Identify {
            amplitude: a.amplitude,
            duration: a.duration,
            record: None,
            excite: Some(a.excite),
            band: a.band,
            axis: axis.clone(),
        },
    )?;
    let plan: IdentifyPlan = serde_json::from_value(reply["identify"].clone())
        .map_err(|e| format!("unexpected plan from the daemon ({e}): {reply}"))?;
    crate::output::quiet_on_closed_stdout();
    let unit = match plan.excite {
        Excite::Reference => "rad",
        Excite::Torque => "N·m",
    };
    if !json {
        println!(
            "{} excitation: {:.4} {unit} peak for {} s (fades {} s), {} sines over {:.3} … {:.3} rad/s (crossover {:.3} rad/s); peak torque {:.4} of {} N·m, peak speed {:.3} rad/s, excursion ±{:.4} rad",
            plan.excite.word(),
            plan.amplitude,
            plan.duration,
            plan.fade,
            plan.components,
            plan.band[0],
            plan.band[1],
            plan.crossover,
            plan.peak_torque,
            plan.torque_limit,
            plan.peak_speed,
            plan.excursion
        );
    }
    let ts = config.controller.period;
    let n = (plan.duration / ts).round() as usize;
    let samples = capture(socket, axis.as_deref(), since, n)?;
    let record = a.out.join("record.csv");
    write_record(&record, &samples)?;
    let reading = Reading {
        excite: plan.excite,
        band: a.band,
    };
    crate::bode::record::run(&record, &config, &reading, json, Some((&a.out, "bode")))
}

/// One raw request line and its reply line.
pub(crate) fn exchange_line(path: &Path, line: &str) -> Result<String, String> {
    let stream = crate::ctl::connect(path)?;
    let io = |e: std::io::Error| {
        format!(
            "talking to the daemon on {} (asking {}): {e}",
            path.display(),
            line.trim_end()
        )
    };
    stream.set_read_timeout(Some(REPLY)).map_err(io)?;
    (&stream).write_all(line.as_bytes()).map_err(io)?;
    let mut reply = String::new();
    BufReader::new(&stream).read_line(&mut reply).map_err(io)?;
    Ok(reply)
}

/// The `n` cycles of the move that starts after cycle `since`: from its first sample in
/// `moving`, consecutive, every one of them moving.
pub(crate) fn capture(
    socket: &Path,
    axis: Option<&str>,
    mut since: u64,
    n: usize,
) -> Result<Vec<WireSample>, String> {
    let mut out: Vec<WireSample> = Vec::with_capacity(n);
    let mut last_new = Instant::now();
    while out.len() < n {
        let r = parse_reply(&exchange_line(
            socket,
            &request_line(axis, since, PER_REQUEST),
        )?)
        .map_err(|e| e.to_string())?;
        if r.oldest > since && since > 0 {
            return Err(format!(
                "the daemon's ring no longer holds cycle {since} (its oldest is {}): this client \
                 fell behind; try again on a less loaded machine",
                r.oldest
            ));
        }
        let got = r.samples.len();
        if got > 0 {
            last_new = Instant::now();
        }
        for s in r.samples {
            if out.len() == n {
                break;
            }
            match (out.last(), s.state) {
                (None, WireState::Moving) => out.push(s),
                (None, _) => {}
                (Some(prev), WireState::Moving) if s.k == prev.k + 1 => out.push(s),
                (Some(prev), WireState::Moving) => {
                    return Err(format!(
                        "cycles {} … {} of the excitation are missing from the daemon's samples",
                        prev.k + 1,
                        s.k - 1
                    ))
                }
                (Some(_), state) => {
                    return Err(format!(
                        "the excitation ended after {} of its {n} cycles: the axis is {} (see `fracaxis ctl status`)",
                        out.len(),
                        state.word()
                    ))
                }
            }
        }
        since = r.next;
        if last_new.elapsed() > STALL {
            return Err(format!(
                "no new cycle from the daemon for {} s ({} of the excitation's {n} cycles received)",
                STALL.as_secs(),
                out.len()
            ));
        }
        // A full window: more are waiting, ask again at once.
        if out.len() < n && got < PER_REQUEST {
            std::thread::sleep(POLL);
        }
    }
    Ok(out)
}

/// The samples as a move record (the daemon's columns, t from the move's first cycle).
pub(crate) fn write_record(path: &Path, samples: &[WireSample]) -> CliResult {
    let t0 = samples.first().map_or(0.0, |s| s.t);
    let opt = |x: Option<f64>| x.map_or(String::new(), |v| v.to_string());
    let mut text = CSV_COLUMNS.join(",");
    text.push('\n');
    for s in samples {
        let row = [
            (s.t - t0).to_string(),
            s.theta_ref.to_string(),
            s.theta.to_string(),
            s.e.to_string(),
            s.m.to_string(),
            s.latency_us.to_string(),
            u8::from(s.saturated).to_string(),
            u8::from(s.drive_limit).to_string(),
            opt(s.velocity_actual),
            opt(s.torque_actual),
        ];
        text.push_str(&row.join(","));
        text.push('\n');
    }
    std::fs::write(path, text).map_err(|e| format!("cannot write {}: {e}", path.display()))?;
    Ok(())
}
