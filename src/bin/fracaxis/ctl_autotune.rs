//! `fracaxis ctl autotune`: the axis tuned from a measurement of itself, confirmed by another.
//!
//! Identification move under the running gains (`ctl identify`'s excitation, captured as `ctl
//! bode` captures) → fit of the plant ([`FitModel`]: J, B by [`fracaxis::identify::identify`])
//! → design (`design`'s rule, [`crate::design::choose_rho`]) or, with `best`, `compare`'s search
//! for the running law under the limits → the daemon's gain gate on the proposed gains with the
//! fitted plant → a measured Bode run with the proposed gains (`{"cmd":"trial"}`: the daemon runs
//! them for one excitation and restores the running ones, [`fracaxis::daemon::trial`]) whose
//! measured PM and M_s must lie within 10 % of the gate's prediction → the configuration written
//! beside the running one; with `--apply` the running file's gains replaced atomically and the
//! daemon reloaded. Any step that fails stops it with its reason; the daemon's gains are the
//! running ones again after every step but a successful `--apply`.
//!
//! It must not write the running file without `--apply`, nor keep the running file replaced when
//! the daemon's reload refuses it (the original is put back).

use std::io::{BufRead, BufReader, Write};
use std::path::{Path, PathBuf};
use std::time::Duration;

use fracaxis::axis::excitation::{Excite, IdentifyPlan, BAND_TOP_SHARE, DEFAULT_DURATION};
use fracaxis::compare::{optimise, LawKind, Limits, Objective, Problem, Search};
use fracaxis::config::Config;
use fracaxis::control::design::{design_pid, DesignSpec};
use fracaxis::control::sampled::torque_delay;
use fracaxis::control::tuning::tune;
use fracaxis::control::{Criterion, Gains, LoopTiming, SampledLoop, TuneSpec};
use fracaxis::daemon::protocol::Request;
use fracaxis::daemon::reload::{gain_gate, GateMargins};
use fracaxis::frf::{measure_reading, Excitation, LoopMargins, Reading};
use fracaxis::identify::{identify, IdentifyOptions, Record};
use fracaxis::plant::Plant;
use fracaxis::sim::{simulate, SimSpec};
use serde_json::{json, Value};

use crate::compare::{parse_limit, Bound};
use crate::output::{ensure_dir, gains_json, gains_line, CliResult};

/// The measured PM and M_s must lie within this fraction of the prediction.
pub const CONFIRM_TOLERANCE: f64 = 0.10;
/// The longest wait for the trial's first line (the gate runs first; long memories take seconds).
const TRIAL_BEGIN: Duration = Duration::from_secs(120);
/// How long `--apply` waits for the reload's verdict.
const RELOAD_WAIT: Duration = Duration::from_secs(120);

/// Tune the axis from a measurement of it, and confirm the gains by another (needs --config, the
/// file the daemon runs).
///
/// Steps, each printing its figures; any that fails stops autotune with the reason, the axis
/// holding under its running gains:
///
/// 1. identify: `ctl identify`'s multisine around the current position under the running gains
///    (DIR/identify.csv);
///
/// 2. fit: J and B of J θ'' + B θ' = M from it (`fracaxis identify`'s output-error fit; the
///    file's [plant].transport_delay and [plant.load], if any, are kept);
///
/// 3. design: with --law pid or piidd, `fracaxis design`'s rule on the fitted plant (the fastest
///    crossover with 50° of phase margin whose M_s ≤ the ms limit, default
///    [safety].max_sensitivity, and whose C_H and C_L the gate admits: `design`'s PID; piidd:
///    the ρ rule's C_H from it); with best, `fracaxis compare`'s
///    search for the running law under --limit (m_max, e_c, ms; defaults +5 %, +5 %,
///    [safety].max_sensitivity), objective e_max;
///
/// 4. gate: the daemon's gain gate on the proposed gains with the fitted plant: its sampled PM
///    and M_s are the prediction;
///
/// 5. measure: the daemon runs the proposed gains for one `ctl bode` excitation (reference, 12 s,
///    over half the predicted crossover … twice the predicted peak of |S|) and then its running
///    gains again (DIR/bode/record.csv, bode.csv, bode.svg); the measured PM and
///    M_s must lie within 10 % of the prediction, else autotune stops with both figures;
///
/// 6. write: FILE (--out; default NAME.autotune.toml beside the running NAME.toml): the running
///    file with the fitted [plant] and the proposed gains, the figures in its header;
///
/// 7. with --apply: the running file's gains (nothing else: [plant] is not live) replaced by the
///    proposed ones atomically, the old file kept as NAME.toml.before-autotune, and the daemon
///    reloaded; a refused reload puts the old file back.
///
/// The daemon changes laws only by a restart (and PI^λD^μ's orders likewise), and what cannot
/// run cannot be measured: --law must be the running law (pid or piidd); best searches the
/// running law only. Files with [[axis]] tables are refused (their gains live in the axis tables).
#[derive(clap::Args, Debug)]
#[command(
    after_help = "Examples:\n  fracaxis ctl --config /etc/fracaxis/fracaxis.toml autotune\n  fracaxis ctl --config /etc/fracaxis/fracaxis.toml autotune --limit ms=1.4 --out tuned.toml\n  fracaxis ctl --config /etc/fracaxis/fracaxis.toml autotune --law best --limit m_max=+5% --apply"
)]
pub struct AutotuneArgs {
    /// pid, piidd (the design rule), best (compare's search), or pilambdadmu (refused: see
    /// above); default: the running law.
    #[arg(long, value_name = "LAW", value_parser = ["pid", "piidd", "pilambdadmu", "best"])]
    law: Option<String>,
    /// A limit NAME=VALUE[%]: ms for the design rule; m_max, e_c, ms for best (% relative to
    /// the running gains on the fitted plant).
    #[arg(long = "limit", value_name = "NAME=VALUE")]
    limits: Vec<String>,
    /// The configuration written (default: NAME.autotune.toml beside the running NAME.toml).
    #[arg(long, value_name = "FILE")]
    out: Option<PathBuf>,
    /// Replace the running file's gains and reload the daemon.
    #[arg(long)]
    apply: bool,
    /// Where the records and the Bode files go (default: FILE's name with .d instead of .toml).
    #[arg(long, value_name = "DIR")]
    dir: Option<PathBuf>,
}

/// The law autotune proposes, settled before the axis moves.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Method {
    /// `design`'s PID.
    DesignPid,
    /// `design`'s PID, then the ρ rule's C_H.
    DesignPiidd,
    /// `compare`'s search for this law.
    Compare(LawKind),
}

/// The method for `law` (None: the running one) on an axis running `running`, or why not.
pub fn method_for(law: Option<&str>, running: &Gains) -> Result<Method, String> {
    let name = law.unwrap_or(running.law_name());
    let not_live = |what: &str| {
        format!(
            "autotune measures the proposed gains on the running loop before anything is written, \
             and {what}: run the law first (set it in the file and restart the daemon), then autotune"
        )
    };
    if name == "pilambdadmu" || (name == "best" && running.law_name() == "pilambdadmu") {
        return Err(not_live(
            "the daemon changes PI^λD^μ's orders only by a restart (design proposes no PI^λD^μ; \
             compare's optimum moves λ and μ): tune it offline with `fracaxis compare`",
        ));
    }
    if name != "best" && name != running.law_name() {
        return Err(not_live(&format!(
            "the daemon runs {} and changes laws only by a restart, so --law {name} cannot be \
             measured",
            running.law_name()
        )));
    }
    Ok(match (name, running) {
        ("pid", _) => Method::DesignPid,
        ("piidd", _) => Method::DesignPiidd,
        (_, Gains::Pid(_)) => Method::Compare(LawKind::Pid),
        _ => Method::Compare(LawKind::Piidd),
    })
}

/// The plant model the fit step fits. Only the rigid J θ'' + B θ' = M today; a richer model of
/// `identify --model` is one more variant here, its fit and its [plant] keys.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum FitModel {
    /// J and B.
    Rigid,
}

/// A fitted plant and how well.
#[derive(Debug, Clone, PartialEq)]
pub struct Fitted {
    /// J, B.
    pub plant: Plant,
    /// Standard errors of J and B.
    pub stderr: (f64, f64),
    /// RMS of θ_sim − θ_rec, rad.
    pub rms_rad: f64,
}

impl FitModel {
    /// Fit the record's text (move-record CSV) with `config`'s period and torque timing.
    pub fn fit(self, csv: &str, config: &Config) -> Result<Fitted, String> {
        let rec = Record::from_csv(csv).map_err(|e| e.to_string())?;
        let opts = IdentifyOptions {
            period: Some(config.controller.period),
            torque_apply: config.drive.torque_apply,
            ..IdentifyOptions::default()
        };
        match self {
            FitModel::Rigid => {
                let id = identify(&rec, &opts).map_err(|e| e.to_string())?;
                Ok(Fitted {
                    plant: id.plant,
                    stderr: (id.stderr.inertia, id.stderr.damping),
                    rms_rad: id.rms_rad,
                })
            }
        }
    }

    /// `config` with the fitted plant in place of its J and B (the rest of [plant] kept).
    pub fn into_config(self, fitted: &Fitted, config: &Config) -> Config {
        let mut c = config.clone();
        c.plant = Some(fitted.plant);
        c
    }
}

/// The ms limit of the design rule: `--limit ms=X` (absolute), else `default`.
pub fn design_ms(limits: &[String], default: f64) -> Result<f64, String> {
    let mut ms = default;
    for l in limits {
        match parse_limit(l)? {
            (n, Bound::Absolute(x)) if n == "ms" => ms = x,
            (n, _) if n == "ms" => {
                return Err(format!(
                    "--limit {l}: the design rule takes an absolute ms (say ms=1.5)"
                ))
            }
            (n, _) => {
                return Err(format!(
                    "--limit {l}: the design rule (--law pid or piidd) takes only ms; {n} is a \
                     limit of --law best"
                ))
            }
        }
    }
    Ok(ms)
}

/// Proposed gains and how they were found.
#[derive(Debug, Clone, PartialEq)]
pub struct Proposal {
    /// The gains.
    pub gains: Gains,
    /// One line for people.
    pub how: String,
}

/// Design or search the gains on `config` (the fitted plant) by `method` under `limits`;
/// `running` gives compare's relative limits and its reference PID.
pub fn propose(
    method: Method,
    config: &Config,
    running: &Gains,
    limits: &[String],
) -> Result<Proposal, Box<dyn std::error::Error>> {
    let plant = config.plant_for("autotune's design")?;
    let c = &config.controller;
    let delay = torque_delay(config.drive.torque_apply);
    let timing = LoopTiming {
        period: c.period,
        memory: c.memory,
        torque_delay: delay,
        filter: c.filter,
        dynamics: config.plant_dynamics,
    };
    match method {
        Method::DesignPid | Method::DesignPiidd => {
            let ms = design_ms(limits, config.safety.max_sensitivity)?;
            // `design`'s spec: the crossover keeps the ρ rule applicable (without it the fastest
            // crossover within M_s is a near-pure D law, K_p ≈ 0: no position stiffness).
            let spec = DesignSpec {
                max_sensitivity: ms,
                rho: Some(crate::design::PAPER_RHO),
                memory: c.memory,
                rho_fallback: true,
                dynamics: config.plant_dynamics,
                filter: c.filter,
                ..DesignSpec::default()
            };
            let d = design_pid(&plant, c.period, delay, &spec)?;
            let placed = format!(
                "design's rule: the sampled loop crosses 0 dB at {:.4} rad/s with {}° phase \
                 margin, K_i = K_p·ω_c/{}, M_s ≤ {ms}",
                d.crossover, d.phase_margin_deg, spec.corner_ratio
            );
            if method == Method::DesignPid {
                return Ok(Proposal {
                    gains: Gains::Pid(d.gains),
                    how: placed,
                });
            }
            let (rho, note) = crate::design::choose_rho(&d.gains, None, &plant, timing, ms);
            let g = tune(&TuneSpec {
                pid: d.gains,
                rho,
                criterion: Criterion::High,
            })
            .map_err(|e| format!("the ρ rule does not apply to the designed PID: {e}"))?;
            Ok(Proposal {
                gains: Gains::Piidd(g),
                how: format!(
                    "{placed}; the ρ rule's C_H at ρ = {rho}{}",
                    note.map_or(String::new(), |n| format!(" ({n})"))
                ),
            })
        }
        Method::Compare(law) => {
            let mut spec = SimSpec::ideal(config)?;
            spec.torque_apply = config.drive.torque_apply;
            spec.controller.gains = *running;
            let own = simulate(&spec, false)?.metrics;
            let own_ms = SampledLoop::new(running, &plant, c.period, c.memory, delay)?
                .with_filter(&c.filter)?
                .with_dynamics(&config.plant_dynamics)?
                .report()
                .ms;
            let mut given = [
                ("m_max".to_string(), Bound::Relative(5.0)),
                ("e_c".to_string(), Bound::Relative(5.0)),
                (
                    "ms".to_string(),
                    Bound::Absolute(config.safety.max_sensitivity),
                ),
            ];
            for l in limits {
                let (name, b) = parse_limit(l)?;
                if let Some(slot) = given.iter_mut().find(|(n, _)| *n == name) {
                    slot.1 = b;
                }
            }
            let resolve = |name: &str, own_value: f64| match given
                .iter()
                .find(|(n, _)| n == name)
                .map(|(_, b)| *b)
            {
                Some(Bound::Absolute(x)) => x,
                Some(Bound::Relative(p)) => own_value * (1.0 + p / 100.0),
                None => f64::INFINITY,
            };
            let lim = Limits {
                m_max: resolve("m_max", own.m_max),
                e_c: resolve("e_c", own.e_c),
                ms: resolve("ms", own_ms),
            };
            let scale = match (running, &c.tune) {
                (Gains::Pid(g), _) => *g,
                (_, Some(t)) => t.pid,
                _ => {
                    let d = design_pid(
                        &plant,
                        c.period,
                        delay,
                        &DesignSpec {
                            max_sensitivity: lim.ms,
                            filter: c.filter,
                            dynamics: config.plant_dynamics,
                            ..DesignSpec::default()
                        },
                    )?;
                    d.gains
                }
            };
            let problem = Problem {
                spec,
                limits: lim,
                objective: Objective::EMax,
                scale,
            };
            let out = optimise(&problem, law, &Search::default())?;
            if !out.best.feasible() {
                return Err(format!(
                    "compare found no {} within the limits (M_max ≤ {:.5} N·m, E_c ≤ {:.5} N²m²s, \
                     M_s ≤ {:.3}) on the fitted plant: loosen --limit",
                    law.label(),
                    lim.m_max,
                    lim.e_c,
                    lim.ms
                )
                .into());
            }
            Ok(Proposal {
                gains: out.best.gains,
                how: format!(
                    "compare's search for {} (the running law: the only one that can be measured \
                     live), e_max {:.5} rad under M_max ≤ {:.5} N·m, E_c ≤ {:.5} N²m²s, M_s ≤ {:.3}",
                    law.label(),
                    out.best.metrics.e_max,
                    lim.m_max,
                    lim.e_c,
                    lim.ms
                ),
            })
        }
    }
}

/// The measured figures against the predicted: both within [`CONFIRM_TOLERANCE`] of the
/// prediction, or why not (with both figures).
pub fn confirm(predicted: &GateMargins, measured: &LoopMargins) -> Result<(), String> {
    let mut wrong = Vec::new();
    for (name, p, m) in [
        ("PM", predicted.pm_deg, measured.pm_deg),
        ("M_s", predicted.ms, measured.ms),
    ] {
        match (p, m) {
            (Some(p), Some(m)) if (m - p).abs() <= CONFIRM_TOLERANCE * p.abs() => {}
            (Some(p), Some(m)) => wrong.push(format!(
                "{name} measured {m:.4}, predicted {p:.4} ({:+.1} %, beyond ±{:.0} %)",
                100.0 * (m - p) / p,
                100.0 * CONFIRM_TOLERANCE
            )),
            (Some(p), None) => wrong.push(format!(
                "{name} predicted {p:.4}, not measured (its crossing or peak is outside the \
                 measured band, or the coherence too low)"
            )),
            (None, _) => wrong.push(format!("{name}: the gate predicts none")),
        }
    }
    if wrong.is_empty() {
        Ok(())
    } else {
        Err(format!(
            "the measurement does not confirm the prediction: {}; nothing written, the running \
             gains are in force",
            wrong.join("; ")
        ))
    }
}

/// The default --out: NAME.autotune.toml beside the running NAME.toml.
pub fn default_out(running: &Path) -> PathBuf {
    let stem = running
        .file_stem()
        .map_or("fracaxis".into(), |s| s.to_string_lossy().into_owned());
    running.with_file_name(format!("{stem}.autotune.toml"))
}

/// `source` (a one-axis file) with `[controller]`'s law and gains replaced by `gains` and,
/// with `plant`, `[plant]`'s inertia and damping by its J and B; headed by `header` comments.
pub fn rewrite(
    source: &str,
    gains: &Gains,
    plant: Option<&Plant>,
    header: &[String],
) -> Result<String, Box<dyn std::error::Error>> {
    let mut table: toml::Table = toml::from_str(source)?;
    if table.contains_key("axis") {
        return Err("autotune writes files of one axis; this one has [[axis]] tables".into());
    }
    crate::configs::set_gains(&mut table, gains)?;
    if let Some(p) = plant {
        let t = table
            .entry("plant")
            .or_insert_with(|| toml::Value::Table(toml::Table::new()));
        let toml::Value::Table(t) = t else {
            return Err("[plant] is not a table".into());
        };
        t.insert("inertia".into(), toml::Value::Float(p.inertia));
        t.insert("damping".into(), toml::Value::Float(p.damping));
    }
    let mut text: String = header.iter().map(|l| format!("# {l}\n")).collect();
    text.push('\n');
    let (plain, tables): (toml::Table, toml::Table) = table
        .into_iter()
        .partition(|(_, v)| !matches!(v, toml::Value::Table(_)));
    text.push_str(&toml::to_string(&plain)?);
    text.push('\n');
    text.push_str(&toml::to_string(&tables)?);
    Ok(text)
}

/// The measured step's band, rad/s: from half the predicted crossover `wc` (at least what a
/// `duration` s excitation resolves) to twice the frequency of the predicted peak of |S| (at
/// most the excitation's top, half the Nyquist frequency), so that both figures confirmed — the
/// phase margin at the crossover, M_s at the peak — lie inside the measured points. (The rule of
/// `ctl bode` stops at 1.5 ω_c, often below the peak.)
pub fn trial_band(config: &Config, wc: f64, duration: f64) -> Result<[f64; 2], String> {
    let sampled = SampledLoop::of_config(config).map_err(|e| e.to_string())?;
    let ts = config.controller.period;
    let top = BAND_TOP_SHARE * std::f64::consts::PI / ts;
    let fade = (duration / 8.0).min(1.0);
    let slowest = 4.0 * std::f64::consts::PI / (duration - 2.0 * fade);
    // |S| on a grid of 2000 points per decade from wc/10 to the Nyquist frequency.
    let (lo, hi) = (wc / 10.0, std::f64::consts::PI / ts);
    let n = (2000.0 * (hi / lo).log10()).ceil().max(2.0) as usize;
    let peak = (0..=n)
        .map(|i| lo * (hi / lo).powf(i as f64 / n as f64))
        .map(|w| (w, 1.0 / (1.0 + sampled.open_loop(w)).norm()))
        .max_by(|a, b| a.1.total_cmp(&b.1))
        .map_or(wc, |(w, _)| w);
    let band = [(0.5 * wc).max(slowest), (2.0 * peak).min(top)];
    if band[0] >= band[1] || peak >= top || wc <= slowest {
        return Err(format!(
            "the predicted crossover {wc:.3} rad/s and peak of |S| at {peak:.3} rad/s do not both              lie inside what a {duration} s excitation at T_s = {ts} s can measure ({slowest:.3} …              {top:.3} rad/s)"
        ));
    }
    Ok(band)
}

/// Write `text` to `path` atomically: a temporary file beside it, synced, renamed over it.
pub fn write_atomic(path: &Path, text: &str) -> Result<(), String> {
    let name = path
        .file_name()
        .map_or("config".into(), |n| n.to_string_lossy().into_owned());
    let tmp = path.with_file_name(format!(".{name}.autotune-tmp"));
    let io = |what: &str, e: std::io::Error| format!("cannot {what} {}: {e}", tmp.display());
    let mut f = std::fs::File::create(&tmp).map_err(|e| io("create", e))?;
    f.write_all(text.as_bytes()).map_err(|e| io("write", e))?;
    f.sync_all().map_err(|e| io("sync", e))?;
    drop(f);
    std::fs::rename(&tmp, path).map_err(|e| {
        let _ = std::fs::remove_file(&tmp);
        format!("cannot replace {}: {e}", path.display())
    })
}

/// One request and its reply (ok, else the daemon's reason as the error).
fn ask(socket: &Path, request: Request, wait: Duration) -> Result<Value, String> {
    let line = crate::ctl::exchange(socket, request, wait)?;
    let v: Value = serde_json::from_str(&line)
        .map_err(|e| format!("the daemon's reply is not JSON ({e}): {line}"))?;
    if v["ok"] != Value::Bool(true) {
        return Err(format!(
            "the daemon refused: {}",
            v["error"].as_str().unwrap_or("no reason given")
        ));
    }
    Ok(v)
}

/// The ring's next cycle index now (the excitation's cycles come after it).
fn ring_next(socket: &Path, axis: Option<&str>) -> Result<u64, String> {
    let line = crate::ctl_bode::exchange_line(
        socket,
        &crate::watch::sample::request_line(axis, u64::MAX, 1),
    )?;
    Ok(crate::watch::sample::parse_reply(&line)
        .map_err(|e| e.to_string())?
        .next)
}

/// Capture the `plan`'s cycles after `since` into `path` (move-record CSV); its text.
fn capture_to(
    socket: &Path,
    axis: Option<&str>,
    since: u64,
    plan: &IdentifyPlan,
    period: f64,
    path: &Path,
) -> Result<String, Box<dyn std::error::Error>> {
    let n = (plan.duration / period).round() as usize;
    let samples = crate::ctl_bode::capture(socket, axis, since, n)?;
    crate::ctl_bode::write_record(path, &samples)?;
    Ok(std::fs::read_to_string(path)?)
}

fn plan_line(p: &IdentifyPlan) -> String {
    format!(
        "{:.4} {} peak for {} s, {} sines over {:.3} … {:.3} rad/s (crossover {:.3} rad/s), peak torque {:.4} of {} N·m",
        p.amplitude,
        match p.excite {
            Excite::Reference => "rad",
            Excite::Torque => "N·m",
        },
        p.duration,
        p.components,
        p.band[0],
        p.band[1],
        p.crossover,
        p.peak_torque,
        p.torque_limit
    )
}

fn fig(x: Option<f64>, d: usize) -> String {
    x.map_or("—".into(), |v| format!("{v:.d$}"))
}

/// Run `ctl autotune` against the daemon on `socket`.
pub fn run(
    socket: &Path,
    config: Option<&Path>,
    axis: Option<String>,
    json: bool,
    a: &AutotuneArgs,
) -> CliResult {
    let Some(config_path) = config else {
        return Err(
            "ctl autotune needs --config FILE, the file the daemon runs: its [controller] \
                    is the law measured and its other tables are kept in the file written"
                .into(),
        );
    };
    let source = std::fs::read_to_string(config_path)
        .map_err(|e| format!("cannot read {}: {e}", config_path.display()))?;
    if toml::from_str::<toml::Table>(&source).is_ok_and(|t| t.contains_key("axis")) {
        return Err(format!(
            "{} has [[axis]] tables: autotune writes files of one axis (tune each axis with its \
             own one-axis file, or edit the [[axis]] table's gains from autotune's --out)",
            config_path.display()
        )
        .into());
    }
    let running_config = Config::load_axis(config_path, axis.as_deref())?;
    let out = a.out.clone().unwrap_or_else(|| default_out(config_path));
    if !a.apply && same_file(&out, config_path) {
        return Err(format!(
            "--out {} is the running file: autotune replaces it only with --apply",
            out.display()
        )
        .into());
    }
    let dir = a.dir.clone().unwrap_or_else(|| out.with_extension("d"));
    let say = |s: String| {
        if !json {
            println!("{s}");
        }
    };

    // 0. The running law and the method, before the axis moves.
    let running: Gains = serde_json::from_value(
        ask(
            socket,
            Request::Gains { axis: axis.clone() },
            Duration::from_secs(5),
        )?["gains"]
            .clone(),
    )
    .map_err(|e| format!("unexpected gains from the daemon: {e}"))?;
    if std::mem::discriminant(&running) != std::mem::discriminant(&running_config.controller.gains)
    {
        return Err(format!(
            "the daemon runs a {} law, {} gives {}: give the file the daemon runs",
            running.law_name(),
            config_path.display(),
            running_config.controller.gains.law_name()
        )
        .into());
    }
    let method = method_for(a.law.as_deref(), &running)?;
    if let Method::DesignPid | Method::DesignPiidd = method {
        design_ms(&a.limits, running_config.safety.max_sensitivity)?;
    } else {
        for l in &a.limits {
            parse_limit(l)?;
        }
    }
    let mut live = running_config.clone();
    live.controller.gains = running;
    let period = live.controller.period;
    ensure_dir(&dir)?;

    // 1. Identification move under the running gains.
    let since = ring_next(socket, axis.as_deref())?;
    let reply = ask(
        socket,
        Request::Identify {
            amplitude: None,
            duration: None,
            record: None,
            excite: None,
            band: None,
            axis: axis.clone(),
        },
        Duration::from_secs(5),
    )?;
    let id_plan: IdentifyPlan = serde_json::from_value(reply["identify"].clone())
        .map_err(|e| format!("unexpected plan from the daemon ({e}): {reply}"))?;
    crate::output::quiet_on_closed_stdout();
    say(format!(
        "1 identify: {} under the running {}",
        plan_line(&id_plan),
        gains_line(&running)
    ));
    let id_path = dir.join("identify.csv");
    let id_csv = capture_to(socket, axis.as_deref(), since, &id_plan, period, &id_path)?;

    // 2. Fit.
    let model = FitModel::Rigid;
    let fitted = model
        .fit(&id_csv, &live)
        .map_err(|e| format!("fit of {}: {e}", id_path.display()))?;
    say(format!(
        "2 fit: J = {:.6e} kg·m² ± {:.2e}, B = {:.6e} N·m·s/rad ± {:.2e}, rms {:.3e} rad (the file's [plant]: J = {}, B = {})",
        fitted.plant.inertia,
        fitted.stderr.0,
        fitted.plant.damping,
        fitted.stderr.1,
        fitted.rms_rad,
        fig(running_config.plant.map(|p| p.inertia), 6),
        fig(running_config.plant.map(|p| p.damping), 6),
    ));
    let mut model_config = model.into_config(&fitted, &live);

    // 3. Design or compare.
    let proposal = propose(method, &model_config, &running, &a.limits)?;
    say(format!(
        "3 design: {}  ({})",
        gains_line(&proposal.gains),
        proposal.how
    ));

    // 4. The gate, with the fitted plant.
    let predicted = gain_gate(&proposal.gains, &fitted.plant, &model_config)
        .map_err(|e| format!("4 gate: the proposed gains are refused by the gain gate: {e}"))?;
    say(format!(
        "4 gate: admitted; predicted PM {}°, M_s {}, GM {} dB, crossover {} rad/s",
        fig(predicted.pm_deg, 2),
        fig(predicted.ms, 4),
        fig(predicted.gm_db, 2),
        fig(predicted.crossover, 3)
    ));

    // 5. The proposed gains measured live.
    model_config.controller.gains = proposal.gains;
    let wc = predicted
        .crossover
        .ok_or("4 gate: the proposed loop has no gain crossover to measure its margin at")?;
    let band = trial_band(&model_config, wc, DEFAULT_DURATION)?;
    let bode_dir = dir.join("bode");
    ensure_dir(&bode_dir)?;
    let since = ring_next(socket, axis.as_deref())?;
    let stream = crate::ctl::connect(socket)?;
    let io = |e: std::io::Error| format!("talking to the daemon on {}: {e}", socket.display());
    stream.set_read_timeout(Some(TRIAL_BEGIN)).map_err(io)?;
    let request = Request::Trial {
        gains: proposal.gains,
        amplitude: None,
        duration: Some(DEFAULT_DURATION),
        excite: Some(Excite::Reference),
        band: Some(band),
        axis: axis.clone(),
    };
    (&stream)
        .write_all(request.to_line().as_bytes())
        .map_err(io)?;
    let mut reader = BufReader::new(&stream);
    let first = read_reply(&mut reader, socket)?;
    let plan: IdentifyPlan = serde_json::from_value(first["trial"]["plan"].clone())
        .map_err(|e| format!("unexpected trial plan from the daemon ({e}): {first}"))?;
    say(format!(
        "5 measure: the proposed gains in force for one excitation: {}",
        plan_line(&plan)
    ));
    let record = bode_dir.join("record.csv");
    let captured = capture_to(socket, axis.as_deref(), since, &plan, period, &record);
    stream
        .set_read_timeout(Some(Duration::from_secs_f64(plan.duration + 60.0)))
        .map_err(io)?;
    let end = read_reply(&mut reader, socket)?;
    let csv = captured?;
    say(format!(
        "  the excitation {}; the running gains are back: {}",
        end["trial_end"]["ended"].as_str().unwrap_or("ended"),
        gains_line(&running)
    ));
    let reading = Reading {
        excite: plan.excite,
        band: Some(band),
    };
    let exc = Excitation::from_csv(&csv).map_err(|e| format!("{}: {e}", record.display()))?;
    let measured = measure_reading(&model_config, &exc, &reading)
        .map_err(|e| format!("{}: {e}", record.display()))?;
    if !json {
        crate::bode::record::run(
            &record,
            &model_config,
            &reading,
            false,
            Some((&bode_dir, "bode")),
        )?;
    }
    let m = measured.measured;
    say(format!(
        "  measured PM {}° (predicted {}), M_s {} (predicted {}), crossover {} rad/s (predicted {})",
        fig(m.pm_deg, 2),
        fig(predicted.pm_deg, 2),
        fig(m.ms, 4),
        fig(predicted.ms, 4),
        fig(m.crossover, 3),
        fig(predicted.crossover, 3)
    ));
    confirm(&predicted, &m)?;
    say(format!(
        "  confirmed: PM and M_s within ±{:.0} % of the prediction",
        100.0 * CONFIRM_TOLERANCE
    ));

    // 6. Write.
    let header = vec![
        format!(
            "written by `fracaxis ctl autotune` from {}: {}",
            config_path
                .file_name()
                .map_or(String::new(), |f| f.to_string_lossy().into_owned()),
            proposal.how
        ),
        format!(
            "fit: J = {:e} kg·m², B = {:e} N·m·s/rad (record {})",
            fitted.plant.inertia,
            fitted.plant.damping,
            id_path.display()
        ),
        format!(
            "gate: admitted, predicted PM {}°, M_s {}; measured PM {}°, M_s {} ({})",
            fig(predicted.pm_deg, 2),
            fig(predicted.ms, 4),
            fig(m.pm_deg, 2),
            fig(m.ms, 4),
            record.display()
        ),
    ];
    let text = rewrite(&source, &proposal.gains, Some(&fitted.plant), &header)?;
    write_atomic(&out, &text)?;
    let written = Config::load(&out)?;
    let plant = written.plant_for("the written file's gate")?;
    gain_gate(&written.controller.gains, &plant, &written)
        .map_err(|e| format!("{}: the gate refuses the file written: {e}", out.display()))?;
    say(format!(
        "6 wrote {} (the gate admits it as read back)",
        out.display()
    ));

    // 7. Apply.
    let mut applied = None;
    if a.apply {
        let backup = config_path.with_file_name(format!(
            "{}.before-autotune",
            config_path
                .file_name()
                .map_or("config".into(), |f| f.to_string_lossy().into_owned())
        ));
        std::fs::write(&backup, &source)
            .map_err(|e| format!("cannot keep the old file as {}: {e}", backup.display()))?;
        let header = vec![format!(
            "gains by `fracaxis ctl autotune` (the fitted [plant] is in {}; [plant] changes with a restart); the file before: {}",
            out.display(),
            backup.display()
        )];
        let live_text = rewrite(&source, &proposal.gains, None, &header)?;
        write_atomic(config_path, &live_text)?;
        let verdict = ask(socket, Request::Reload {}, RELOAD_WAIT).and_then(|v| {
            let r = &v["reload"];
            if r["applied"] == Value::Bool(true) {
                Ok(r.clone())
            } else {
                Err(format!("the reload was refused: {r}"))
            }
        });
        match verdict {
            Ok(r) => {
                say(format!(
                    "7 applied: {} replaced (the old one is {}), the daemon reloaded: {}",
                    config_path.display(),
                    backup.display(),
                    r["axes"][0]["verdict"].as_str().unwrap_or("?")
                ));
                applied = Some(r);
            }
            Err(e) => {
                write_atomic(config_path, &source)?;
                return Err(format!(
                    "7 apply: {e}; {} is put back as it was, the running gains are in force",
                    config_path.display()
                )
                .into());
            }
        }
    }
    if json {
        println!(
            "{}",
            json!({
                "identify": id_plan,
                "fit": {"model": "rigid", "inertia": fitted.plant.inertia, "damping": fitted.plant.damping,
                        "stderr": {"inertia": fitted.stderr.0, "damping": fitted.stderr.1}, "rms_rad": fitted.rms_rad},
                "design": {"law": proposal.gains.law_name(), "gains": gains_json(&proposal.gains), "how": proposal.how},
                "predicted": predicted,
                "measured": m,
                "tolerance": CONFIRM_TOLERANCE,
                "written": out.display().to_string(),
                "records": dir.display().to_string(),
                "applied": applied,
            })
        );
    }
    Ok(())
}

/// One reply line of the trial connection: ok, else the daemon's reason as the error.
fn read_reply(reader: &mut impl BufRead, socket: &Path) -> Result<Value, String> {
    let mut line = String::new();
    reader
        .read_line(&mut line)
        .map_err(|e| format!("waiting for the daemon on {}: {e}", socket.display()))?;
    if line.is_empty() {
        return Err(format!(
            "the daemon on {} closed the trial's connection",
            socket.display()
        ));
    }
    let v: Value = serde_json::from_str(&line)
        .map_err(|e| format!("the daemon's reply is not JSON ({e}): {line}"))?;
    if v["ok"] != Value::Bool(true) {
        return Err(format!(
            "the daemon: {}",
            v["error"].as_str().unwrap_or("no reason given")
        ));
    }
    Ok(v)
}

fn same_file(a: &Path, b: &Path) -> bool {
    match (a.canonicalize(), b.canonicalize()) {
        (Ok(x), Ok(y)) => x == y,
        _ => a == b,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use fracaxis::control::PidGains;

    const PID: Gains = Gains::Pid(PidGains {
        kp: 0.25,
        ki: 0.005,
        kd: 0.035,
    });

    #[test]
    fn the_law_is_the_running_one_or_refused_before_the_axis_moves() {
        assert_eq!(method_for(None, &PID), Ok(Method::DesignPid));
        assert_eq!(method_for(Some("pid"), &PID), Ok(Method::DesignPid));
        assert_eq!(
            method_for(Some("best"), &PID),
            Ok(Method::Compare(LawKind::Pid))
        );
        let e = method_for(Some("piidd"), &PID).unwrap_err();
        assert!(e.contains("runs pid") && e.contains("restart"), "{e}");
        let e = method_for(Some("pilambdadmu"), &PID).unwrap_err();
        assert!(e.contains("orders"), "{e}");
    }

    #[test]
    fn ten_percent_confirms_and_beyond_stops_with_both_figures() {
        let p = GateMargins {
            pm_deg: Some(60.0),
            ms: Some(1.30),
            ..GateMargins::default()
        };
        let m = |pm, ms| LoopMargins {
            pm_deg: pm,
            ms,
            ..LoopMargins::default()
        };
        assert!(confirm(&p, &m(Some(54.1), Some(1.43))).is_ok());
        assert!(confirm(&p, &m(Some(65.9), Some(1.17 + 1e-9))).is_ok());
        let e = confirm(&p, &m(Some(53.0), Some(1.30))).unwrap_err();
        assert!(
            e.contains("PM measured 53.0000, predicted 60.0000") && e.contains("-11.7 %"),
            "{e}"
        );
        let e = confirm(&p, &m(Some(60.0), Some(1.5))).unwrap_err();
        assert!(e.contains("M_s measured 1.5000"), "{e}");
        let e = confirm(&p, &m(None, Some(1.3))).unwrap_err();
        assert!(e.contains("not measured"), "{e}");
    }

    #[test]
    fn limits_of_the_design_rule() {
        assert_eq!(design_ms(&[], 1.6), Ok(1.6));
        assert_eq!(design_ms(&["ms=1.4".into()], 1.6), Ok(1.4));
        assert!(design_ms(&["m_max=+5%".into()], 1.6)
            .unwrap_err()
            .contains("only ms"));
        assert!(design_ms(&["ms=+5%".into()], 1.6)
            .unwrap_err()
            .contains("absolute"));
    }

    #[test]
    fn the_written_file_has_the_gains_and_the_fitted_plant_and_keeps_the_rest() {
        let source = "name = \"x\"\n[plant]\ninertia = 1.0e-3\ndamping = 1.0e-3\ntransport_delay = 0.001\n\n[controller]\nlaw = \"piidd\"\nperiod = 0.006\nmemory = 256\n\n[controller.tune]\nkp = 0.25\nki = 0.005\nkd = 0.035\nrho = 4.0\n\n[safety]\nmax_sensitivity = 1.7\n";
        let plant = Plant {
            inertia: 1.04e-3,
            damping: 1.45e-3,
        };
        let text = rewrite(source, &PID, Some(&plant), &["a header".into()]).unwrap();
        assert!(text.starts_with("# a header\n"), "{text}");
        let c = Config::parse(&text, Path::new("w.toml")).unwrap();
        assert_eq!(c.controller.gains, PID);
        assert_eq!(c.controller.memory, 256);
        assert_eq!(c.safety.max_sensitivity, 1.7);
        assert_eq!(c.plant, Some(plant));
        assert_eq!(c.plant_dynamics.transport_delay, 0.001);
        assert!(c.controller.tune.is_none());
        // Without the plant: only the gains change (what --apply writes).
        let live = rewrite(source, &PID, None, &[]).unwrap();
        let c = Config::parse(&live, Path::new("w.toml")).unwrap();
        assert_eq!(
            c.plant,
            Some(Plant {
                inertia: 1.0e-3,
                damping: 1.0e-3
            })
        );
        assert!(rewrite("[[axis]]\nname = \"a\"\n", &PID, None, &[])
            .unwrap_err()
            .to_string()
            .contains("[[axis]]"));
    }

    /// The band holds the crossover and the peak of |S| of the loop, each found here on its
    /// own: the crossover from the gate, the peak by a coarse scan of |1 + L|.
    #[test]
    fn the_trial_band_holds_the_crossover_and_the_peak_of_s() {
        let c = Config::load(Path::new(concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/config/pid.toml"
        )))
        .unwrap();
        let m = gain_gate(&c.controller.gains, &c.plant.unwrap(), &c).unwrap();
        let wc = m.crossover.unwrap();
        let band = trial_band(&c, wc, 12.0).unwrap();
        let s = SampledLoop::of_config(&c).unwrap();
        let (w_peak, ms) = (1..400)
            .map(|i| 1.0 * 1.02f64.powi(i))
            .map(|w| (w, 1.0 / (1.0 + s.open_loop(w)).norm()))
            .max_by(|a, b| a.1.total_cmp(&b.1))
            .unwrap();
        assert!((ms - m.ms.unwrap()).abs() < 0.01 * ms, "{ms} vs {:?}", m.ms);
        assert!(band[0] < wc && wc < band[1], "{band:?} {wc}");
        assert!(
            band[0] < w_peak / 1.02 && w_peak * 1.02 < band[1],
            "{band:?} {w_peak}"
        );
        assert!(band[1] <= 0.5 * std::f64::consts::PI / c.controller.period);
    }

    #[test]
    fn atomic_writes_replace_and_leave_no_temporary() {
        let dir = std::env::temp_dir().join(format!("fracaxis-autotune-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).unwrap();
        let f = dir.join("axis.toml");
        std::fs::write(&f, "old").unwrap();
        write_atomic(&f, "new").unwrap();
        assert_eq!(std::fs::read_to_string(&f).unwrap(), "new");
        assert_eq!(std::fs::read_dir(&dir).unwrap().count(), 1);
        assert_eq!(default_out(&f), dir.join("axis.autotune.toml"));
        let _ = std::fs::remove_dir_all(&dir);
    }

    /// The design step on the paper's rotor: the PID the `design` command gives (the same
    /// library rule), admitted by the gate.
    #[test]
    fn the_design_step_is_designs_rule() {
        let c = Config::load(Path::new(concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/config/pid.toml"
        )))
        .unwrap();
        let p = propose(Method::DesignPid, &c, &c.controller.gains, &[]).unwrap();
        let plant = c.plant.unwrap();
        let spec = DesignSpec {
            max_sensitivity: c.safety.max_sensitivity,
            rho: Some(4.0),
            rho_fallback: true,
            memory: c.controller.memory,
            dynamics: c.plant_dynamics,
            filter: c.controller.filter,
            ..DesignSpec::default()
        };
        let d = design_pid(
            &plant,
            c.controller.period,
            torque_delay(c.drive.torque_apply),
            &spec,
        )
        .unwrap();
        assert_eq!(p.gains, Gains::Pid(d.gains));
        let m = gain_gate(&p.gains, &plant, &c).unwrap();
        let pm = m.pm_deg.unwrap();
        assert!((pm - 50.0).abs() < 0.5, "design places 50°: {pm}");
    }
}
