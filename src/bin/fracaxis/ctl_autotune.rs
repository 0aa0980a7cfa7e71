//! `fracaxis ctl autotune`: the axis tuned from a measurement of itself, confirmed by another.
//!
//! Identification move under the running gains (`ctl identify`'s excitation, captured as `ctl
//! bode` captures) → for `--model rigid-delay|two-mass` the plant's response under a torque
//! excitation → fit of the plant ([`fracaxis::identify::autotune`]: J, B from the move; J, the
//! delay and the shaft's resonance from the response) → design (`design`'s rule, [`crate::design::choose_rho`]) or, with `best`, `compare`'s search
//! for the running law under the limits → the daemon's gain gate on the proposed gains with the
//! fitted plant → measured Bode runs with the proposed gains (`{"cmd":"trial"}`: the daemon runs
//! them for one torque excitation and restores the running ones, [`fracaxis::daemon::trial`];
//! one around the crossover, one around the peak of |S| when it lies elsewhere) whose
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

use fracaxis::axis::excitation::{Excite, IdentifyPlan, DEFAULT_DURATION};
use fracaxis::compare::{
    optimise, optimise_at_orders, LawKind, Limits, Objective, Problem, Search,
};
use fracaxis::config::Config;
use fracaxis::control::design::{design_pid, DesignSpec};
use fracaxis::control::filter::FilterSpec;
use fracaxis::control::sampled::torque_delay;
use fracaxis::control::tuning::tune;
use fracaxis::control::{Criterion, Gains, LoopTiming, PidGains, SampledLoop, TuneSpec};
use fracaxis::daemon::protocol::Request;
use fracaxis::daemon::reload::gain_gate;
use fracaxis::frf::{measure_reading, Excitation, Reading};
use fracaxis::identify::autotune::{
    confirm, fit_move, fit_plant, plant_band, trial_bands, trial_margins, FittedPlant,
    CONFIRM_TOLERANCE,
};
use fracaxis::identify::frequency::{FrfData, Model};
use fracaxis::identify::Record;
use fracaxis::plant::dynamics::PlantDynamics;
use fracaxis::plant::Plant;
use fracaxis::sim::{simulate, SimSpec};
use serde_json::{json, Value};

use crate::compare::{parse_limit, Bound};
use crate::design::{choose_filter, filter_line, notch_line, NotchChoice};
use crate::output::{ensure_dir, gains_json, gains_line, CliResult};

/// The longest wait for the trial's first line (the gate runs first; long memories take seconds).
const TRIAL_BEGIN: Duration = Duration::from_secs(120);
/// How long a plain request waits for its reply (as `ctl bode`'s: a loaded machine's daemon
/// answers in seconds, not milliseconds).
const REPLY: Duration = Duration::from_secs(30);
/// How long `--apply` waits for the reload's verdict.
const RELOAD_WAIT: Duration = Duration::from_secs(120);

/// Tune the axis from a measurement of it, and confirm the gains by another (needs --config, the
/// file the daemon runs).
///
/// Steps, each printing its figures; any that fails stops autotune with the reason, the axis
/// holding under its running gains:
///
/// 1. identify: `ctl identify`'s multisine of the reference around the current position under
///    the running gains, --duration s (DIR/identify.csv);
///
/// 2. response (rigid-delay, two-mass): the plant's frequency response under a torque excitation
///    of --duration s over --band (default: a sixth of half the Nyquist frequency to half of it,
///    262 … 1571 rad/s at 1 ms: where a shaft's resonance and the delay show), as `ctl bode
///    --excite torque` measures it (DIR/response/record.csv, bode.csv, bode.svg);
///
/// 3. fit: J and B of J θ'' + B θ' = M from the move (`fracaxis identify`'s output-error fit);
///    with --model rigid-delay or two-mass, J, the delay and the shaft's resonance from the
///    response (`identify --frf`'s fit, B held at the move's; the delay is the effective one, the
///    transport delay and the current loop's lag: [plant] has no current loop). A two-mass fit the
///    response refuses (no resonance inside the band) falls back to rigid-delay, saying why.
///    rigid keeps the file's [plant].transport_delay and [plant.load], if any;
///
/// 4. design: with --law pid or piidd, `fracaxis design`'s rule on the fitted plant (the fastest
///    crossover with 50° of phase margin whose M_s ≤ the ms limit, default
///    [safety].max_sensitivity, and whose C_H and C_L the gate admits: `design`'s PID; piidd:
///    the ρ rule's C_H from it); with best, `fracaxis compare`'s search for the running law
///    under --limit (m_max, e_c, ms; defaults +5 %, +5 %, [safety].max_sensitivity), objective
///    e_max; with pilambdadmu (or best on a PI^λD^μ axis) that search over K_p, K_fi, K_fd, λ
///    and μ held at the running orders, from the running gains. The filter designed with is the
///    running [controller.filter] and, for a fitted resonance, `design`'s notch for it (centre
///    f_r, as deep as the resonance lifts the plant, 4ζ_r f_r wide; none where the running
///    filter already covers f_r or holds 4 notches, or with --no-notch): the gains, the gate,
///    the measurement and FILE all have it;
///
/// 5. gate: the daemon's gain gate on the proposed gains with the fitted plant: its sampled PM
///    and M_s are the prediction;
///
/// 6. measure: the daemon runs the proposed gains and filter for a torque excitation of
///    --duration s over half … twice the predicted crossover, and (when the predicted peak of |S|
///    lies elsewhere, at a resonance say) for another over peak/1.2 … peak·1.2, the running gains
///    and filter back after each
///    (DIR/bode/record-N.csv, bode-N.csv, bode-N.svg); the measured PM (from the first) and M_s
///    (the larger) must lie within 10 % of the prediction, else autotune stops with both figures;
///
/// 7. write: FILE (--out; default NAME.autotune.toml beside the running NAME.toml): the running
///    file with the fitted [plant] (with rigid-delay and two-mass its transport_delay and
///    [plant.load] too), the proposed gains and filter, the figures in its header;
///
/// 8. with --apply: the running file's gains and filter (nothing else: [plant] is not live)
///    replaced by the proposed ones atomically, the old file kept as NAME.toml.before-autotune, and the daemon
///    reloaded; a refused reload puts the old file back.
///
/// The default model is two-mass: a real axis has a delay and, often, a shaft's resonance, and
/// only a measured response shows them (a rigid fit designs as if neither were there, and its
/// prediction fails wherever they matter); it costs the one torque excitation of step 2, and
/// falls back to rigid-delay where no resonance shows. --model rigid skips step 2 (the paper's
/// rigid axis, or a period too long for the response to show anything).
///
/// The daemon changes laws only by a restart (and PI^λD^μ's orders likewise), and what cannot
/// run cannot be measured: --law must be the running law; best searches the running law only;
/// pilambdadmu (design has no rule for it) is compare's search over K_p, K_fi, K_fd with λ and
/// μ held at the running orders. Files with [[axis]] tables are refused (their gains live in the axis tables).
#[derive(clap::Args, Debug)]
#[command(
    after_help = "Examples:\n  fracaxis ctl --config /etc/fracaxis/fracaxis.toml autotune\n  fracaxis ctl --config /etc/fracaxis/fracaxis.toml autotune --limit ms=1.4 --out tuned.toml\n  fracaxis ctl --config /etc/fracaxis/fracaxis.toml autotune --law best --limit m_max=+5% --apply\n  fracaxis ctl --config /etc/fracaxis/fracaxis.toml autotune --model rigid   (no response measured: J and B only)\n  fracaxis ctl --config axis-1ms.toml autotune --duration 4 --band 250:1500"
)]
pub struct AutotuneArgs {
    /// pid, piidd (the design rule), best (compare's search), or pilambdadmu (compare's search
    /// at the running orders); default: the running law.
    #[arg(long, value_name = "LAW", value_parser = ["pid", "piidd", "pilambdadmu", "best"])]
    law: Option<String>,
    /// A limit NAME=VALUE[%]: ms for the design rule; m_max, e_c, ms for best (% relative to
    /// the running gains on the fitted plant).
    #[arg(long = "limit", value_name = "NAME=VALUE")]
    limits: Vec<String>,
    /// The configuration written (default: NAME.autotune.toml beside the running NAME.toml).
    #[arg(long, value_name = "FILE")]
    out: Option<PathBuf>,
    /// Replace the running file's gains (and [controller.filter], where a notch was added) and
    /// reload the daemon.
    #[arg(long)]
    apply: bool,
    /// Add no notch for a fitted resonance: design, measure and write with the running
    /// [controller.filter] as it is.
    #[arg(long)]
    no_notch: bool,
    /// Where the records and the Bode files go (default: FILE's name with .d instead of .toml).
    #[arg(long, value_name = "DIR")]
    dir: Option<PathBuf>,
    /// The plant fitted: rigid (J, B from the move), rigid-delay (and the delay from the
    /// response), two-mass (and the shaft's resonance; falls back to rigid-delay where none
    /// shows). Default two-mass (see above).
    #[arg(long, value_name = "MODEL", value_parser = ["rigid", "rigid-delay", "two-mass"], default_value = "two-mass")]
    model: String,
    /// Each excitation's length, s (2 … 600; default 12).
    #[arg(long, value_name = "S", default_value_t = DEFAULT_DURATION)]
    duration: f64,
    /// The torque excitation's band of step 2, rad/s (default: a sixth of half the Nyquist
    /// frequency … half of it).
    #[arg(long, value_name = "W1:W2", value_parser = crate::bode::record::parse_band)]
    band: Option<[f64; 2]>,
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
        (_, Gains::Piidd(_)) => Method::Compare(LawKind::Piidd),
        // design has no PI^λD^μ rule: compare's search, the running orders held.
        (_, Gains::PiLambdaDMu(_)) => Method::Compare(LawKind::PiLambdaDMu),
    })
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
            // A PID needs no ρ rule: where none keeps it applicable (a delay and a shaft at 6
            // taps, say) the PID is designed without that bound, and says so.
            let (d, unbound) = match design_pid(&plant, c.period, delay, &spec) {
                Ok(d) => (d, None),
                Err(e) if method == Method::DesignPid => {
                    let free = DesignSpec { rho: None, ..spec };
                    (design_pid(&plant, c.period, delay, &free)?, Some(e))
                }
                Err(e) => return Err(e.into()),
            };
            let placed = format!(
                "design's rule: the sampled loop crosses 0 dB at {:.4} rad/s with {}° phase \
                 margin, K_i = K_p·ω_c/{}, M_s ≤ {ms}{}",
                d.crossover,
                d.phase_margin_deg,
                spec.corner_ratio,
                unbound.map_or(String::new(), |e| format!(
                    "; without the bound that keeps the ρ rule applicable ({e})"
                ))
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
                // The PID whose gains, carried to the running orders, are the running ones:
                // the search's reference point is then the running loop.
                (Gains::PiLambdaDMu(g), _) => PidGains {
                    kp: g.kp,
                    ki: g.kp * (g.kfi / g.kp).powf(1.0 / g.lambda),
                    kd: g.kp * (g.kfd / g.kp).powf(1.0 / g.mu),
                },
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
            let (out, held) = match running {
                Gains::PiLambdaDMu(g) => (
                    optimise_at_orders(&problem, g.lambda, g.mu, &Search::default())?,
                    format!(
                        " at the running orders λ = {}, μ = {} (the law and its orders change \
                         only by a restart: the only ones that can be measured live)",
                        g.lambda, g.mu
                    ),
                ),
                _ => (
                    optimise(&problem, law, &Search::default())?,
                    " (the running law: the only one that can be measured live)".into(),
                ),
            };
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
                    "compare's search for {}{held}, e_max {:.5} rad under M_max ≤ {:.5} N·m, \
                     E_c ≤ {:.5} N²m²s, M_s ≤ {:.3}",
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

/// The default --out: NAME.autotune.toml beside the running NAME.toml.
pub fn default_out(running: &Path) -> PathBuf {
    let stem = running
        .file_stem()
        .map_or("fracaxis".into(), |s| s.to_string_lossy().into_owned());
    running.with_file_name(format!("{stem}.autotune.toml"))
}

/// `source` (a one-axis file) with `[controller]`'s law and gains replaced by `gains` and,
/// with `plant`, `[plant]`'s inertia and damping by its J and B; with `dynamics` too,
/// `[plant].transport_delay` and `[plant.load]` by its delay and load (a delay of 0 and no load
/// remove them); headed by `header` comments. Everything else, the user's comments and layout
/// among it, is kept as written (what `--apply` writes over the running file).
pub fn rewrite(
    source: &str,
    gains: &Gains,
    filter: Option<&FilterSpec>,
    plant: Option<&Plant>,
    dynamics: Option<&PlantDynamics>,
    header: &[String],
) -> Result<String, Box<dyn std::error::Error>> {
    let mut doc: toml_edit::DocumentMut = source.parse()?;
    if doc.contains_key("axis") {
        return Err("autotune writes files of one axis; this one has [[axis]] tables".into());
    }
    let c = crate::configs::set_gains(&mut doc, gains)?;
    if let Some(f) = filter {
        crate::configs::set_filter(c, f);
    }
    if let Some(p) = plant {
        use crate::configs::set_value;
        let t = crate::configs::table_mut(doc.as_table_mut(), "plant")?;
        set_value(t, "inertia", p.inertia);
        set_value(t, "damping", p.damping);
        if let Some(d) = dynamics {
            if d.transport_delay > 0.0 {
                set_value(t, "transport_delay", d.transport_delay);
            } else {
                t.remove("transport_delay");
            }
            match d.load {
                Some(l) => {
                    let load = crate::configs::table_mut(t, "load")?;
                    set_value(load, "inertia", l.inertia);
                    set_value(load, "stiffness", l.stiffness);
                    set_value(load, "damping", l.damping);
                }
                None => {
                    t.remove("load");
                }
            }
        }
    }
    Ok(crate::configs::headed(header, &doc))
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

/// Start the daemon's identification excitation of `duration` s (`excite`, `band`: as `ctl
/// identify`'s and `ctl bode`'s): the ring's next sample index before it, and the daemon's plan.
fn start_excitation(
    socket: &Path,
    axis: Option<&str>,
    duration: f64,
    excite: Option<Excite>,
    band: Option<[f64; 2]>,
) -> Result<(u64, IdentifyPlan), String> {
    let since = ring_next(socket, axis)?;
    let reply = ask(
        socket,
        Request::Identify {
            amplitude: None,
            duration: Some(duration),
            record: None,
            excite,
            band,
            axis: axis.map(str::to_owned),
        },
        REPLY,
    )?;
    let plan = serde_json::from_value(reply["identify"].clone())
        .map_err(|e| format!("unexpected plan from the daemon ({e}): {reply}"))?;
    Ok((since, plan))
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
    fig_in(x, d, "")
}

/// `x` to `d` decimals followed by its unit, or "—" (no unit) where there is none.
fn fig_in(x: Option<f64>, d: usize, unit: &str) -> String {
    x.map_or("—".into(), |v| format!("{v:.d$}{unit}"))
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

    // 0. The running law and filter and the method, before the axis moves.
    let in_force = ask(socket, Request::Gains { axis: axis.clone() }, REPLY)?;
    let running: Gains = serde_json::from_value(in_force["gains"].clone())
        .map_err(|e| format!("unexpected gains from the daemon: {e}"))?;
    let running_filter: FilterSpec = serde_json::from_value(in_force["filter"].clone())
        .map_err(|e| format!("unexpected filter from the daemon: {e}"))?;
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
    live.controller.filter = running_filter;
    let period = live.controller.period;
    ensure_dir(&dir)?;

    // 1. Identification move under the running gains.
    let (since, id_plan) = start_excitation(socket, axis.as_deref(), a.duration, None, None)?;
    crate::output::quiet_on_closed_stdout();
    say(format!(
        "1 identify: {} under the running {}",
        plan_line(&id_plan),
        gains_line(&running)
    ));
    let id_path = dir.join("identify.csv");
    let id_csv = capture_to(socket, axis.as_deref(), since, &id_plan, period, &id_path)?;

    let model = Model::parse(&a.model).map_err(|e| e.to_string())?;

    // 2. The plant's response under a torque excitation (rigid-delay, two-mass).
    let mut response = None;
    if model == Model::Rigid {
        say("2 response: none measured (--model rigid)".into());
    } else {
        let band = a.band.unwrap_or_else(|| plant_band(period));
        let resp_dir = dir.join("response");
        ensure_dir(&resp_dir)?;
        let (since, plan) = start_excitation(
            socket,
            axis.as_deref(),
            a.duration,
            Some(Excite::Torque),
            Some(band),
        )?;
        say(format!(
            "2 response: {} under the running gains",
            plan_line(&plan)
        ));
        let path = resp_dir.join("record.csv");
        let csv = capture_to(socket, axis.as_deref(), since, &plan, period, &path)?;
        let reading = Reading {
            excite: Excite::Torque,
            band: Some(band),
        };
        let exc = Excitation::from_csv(&csv).map_err(|e| format!("{}: {e}", path.display()))?;
        let m = measure_reading(&live, &exc, &reading)
            .map_err(|e| format!("{}: {e}", path.display()))?;
        crate::bode::record::write_outputs(&live, &m, &resp_dir, "bode", Excite::Torque)?;
        let mut d = FrfData::default();
        for p in &m.points {
            d.push(p.w, p.p_db, p.p_deg, p.coherence);
        }
        say(format!(
            "  {} points over {:.2} … {:.2} rad/s, least coherence {:.4} ({})",
            m.points.len(),
            m.band[0],
            m.band[1],
            m.points.iter().map(|p| p.coherence).fold(1.0, f64::min),
            resp_dir.join("bode.csv").display()
        ));
        response = Some(d);
    }

    // 3. Fit.
    let rec = Record::from_csv(&id_csv).map_err(|e| format!("{}: {e}", id_path.display()))?;
    let move_fit =
        fit_move(&rec, &live).map_err(|e| format!("fit of {}: {e}", id_path.display()))?;
    say(format!(
        "3 fit: the move: J = {:.6e} kg·m² ± {:.2e}, B = {:.6e} N·m·s/rad ± {:.2e}, rms {:.3e} rad (the file's [plant]: J = {}, B = {})",
        move_fit.plant.inertia,
        move_fit.stderr.0,
        move_fit.plant.damping,
        move_fit.stderr.1,
        move_fit.rms_rad,
        fig(running_config.plant.map(|p| p.inertia), 6),
        fig(running_config.plant.map(|p| p.damping), 6),
    ));
    let fitted =
        fit_plant(model, move_fit, response.as_ref(), &live).map_err(|e| format!("3 fit: {e}"))?;
    if let Some(why) = &fitted.fallback {
        say(format!("  {why}: rigid-delay fitted instead"));
    }
    for line in fit_lines(&fitted) {
        say(format!("  {line}"));
    }
    let mut model_config = fitted.into_config(&live);
    // The filter designed with: the running one, plus design's notch for a fitted resonance.
    let (filter, notch) = choose_filter(&model_config, &fitted.plant, a.no_notch)?;
    let notch_said = notch_text(&notch, &filter);
    say(format!("  {notch_said}"));
    model_config.controller.filter = filter;
    let new_filter = (filter != running_filter).then_some(&filter);

    // 4. Design or compare.
    let proposal = propose(method, &model_config, &running, &a.limits)?;
    say(format!(
        "4 design: {}  ({})",
        gains_line(&proposal.gains),
        proposal.how
    ));

    // 5. The gate, with the fitted plant.
    let predicted = gain_gate(&proposal.gains, &fitted.plant, &model_config)
        .map_err(|e| format!("5 gate: the proposed gains are refused by the gain gate: {e}"))?;
    say(format!(
        "5 gate: admitted; predicted PM {}, M_s {}, GM {}, crossover {} (on the fitted plant)",
        fig_in(predicted.pm_deg, 2, "°"),
        fig(predicted.ms, 4),
        fig_in(predicted.gm_db, 2, " dB"),
        fig_in(predicted.crossover, 3, " rad/s")
    ));

    // 6. The proposed gains measured live, one torque excitation per band.
    model_config.controller.gains = proposal.gains;
    let wc = predicted
        .crossover
        .ok_or("5 gate: the proposed loop has no gain crossover to measure its margin at")?;
    let bands =
        trial_bands(&model_config, wc, a.duration).map_err(|e| format!("6 measure: {e}"))?;
    let bode_dir = dir.join("bode");
    ensure_dir(&bode_dir)?;
    let mut parts = Vec::new();
    let mut records = Vec::new();
    for (i, band) in bands.iter().enumerate() {
        let n = i + 1;
        let (m, record) = trial(
            socket,
            axis.as_deref(),
            &proposal.gains,
            &filter,
            *band,
            a.duration,
            period,
            &bode_dir.join(format!("record-{n}.csv")),
            &|plan| {
                say(format!(
                    "6 measure ({n}/{}): the proposed gains (and filter) in force for one excitation: {}",
                    bands.len(),
                    plan_line(plan)
                ))
            },
        )?;
        let mb = measure_reading(
            &model_config,
            &m,
            &Reading {
                excite: Excite::Torque,
                band: Some(*band),
            },
        )
        .map_err(|e| format!("{}: {e}", record.display()))?;
        crate::bode::record::write_outputs(
            &model_config,
            &mb,
            &bode_dir,
            &format!("bode-{n}"),
            Excite::Torque,
        )?;
        say(format!(
            "  the running gains and filter are back: {}; measured PM {}, M_s {}, crossover {} over {:.2} … {:.2} rad/s",
            gains_line(&running),
            fig_in(mb.measured.pm_deg, 2, "°"),
            fig(mb.measured.ms, 4),
            fig_in(mb.measured.crossover, 3, " rad/s"),
            band[0],
            band[1]
        ));
        parts.push(mb.measured);
        records.push(record);
    }
    let m = trial_margins(&parts);
    say(format!(
        "  measured PM {} (predicted {}), M_s {} (predicted {}), crossover {} (predicted {})",
        fig_in(m.pm_deg, 2, "°"),
        fig_in(predicted.pm_deg, 2, "°"),
        fig(m.ms, 4),
        fig(predicted.ms, 4),
        fig_in(m.crossover, 3, " rad/s"),
        fig_in(predicted.crossover, 3, " rad/s")
    ));
    confirm(&predicted, &m)?;
    say(format!(
        "  confirmed: PM and M_s within ±{:.0} % of the prediction",
        100.0 * CONFIRM_TOLERANCE
    ));

    // 7. Write.
    let mut header = vec![
        format!(
            "written by `fracaxis ctl autotune` from {}: {}",
            config_path
                .file_name()
                .map_or(String::new(), |f| f.to_string_lossy().into_owned()),
            proposal.how
        ),
        format!(
            "fit ({}): J = {:e} kg·m², B = {:e} N·m·s/rad (record {})",
            fitted.model.word(),
            fitted.plant.inertia,
            fitted.plant.damping,
            id_path.display()
        ),
    ];
    header.extend(fit_lines(&fitted).into_iter().skip(1));
    header.push(notch_said.clone());
    header.push(format!(
        "gate: admitted, predicted PM {}, M_s {}; measured PM {}, M_s {} ({})",
        fig_in(predicted.pm_deg, 2, "°"),
        fig(predicted.ms, 4),
        fig_in(m.pm_deg, 2, "°"),
        fig(m.ms, 4),
        records
            .iter()
            .map(|r| r.display().to_string())
            .collect::<Vec<_>>()
            .join(", ")
    ));
    let dynamics = (fitted.model != Model::Rigid).then_some(&fitted.dynamics);
    let text = rewrite(
        &source,
        &proposal.gains,
        new_filter,
        Some(&fitted.plant),
        dynamics,
        &header,
    )?;
    write_atomic(&out, &text)?;
    let written = Config::load(&out)?;
    let plant = written.plant_for("the written file's gate")?;
    let again = gain_gate(&written.controller.gains, &plant, &written)
        .map_err(|e| format!("{}: the gate refuses the file written: {e}", out.display()))?;
    if written.plant_dynamics != fitted.dynamics || again.ms != predicted.ms {
        return Err(format!(
            "{}: the file as read back is not the plant and loop predicted (M_s {} against {})",
            out.display(),
            fig(again.ms, 4),
            fig(predicted.ms, 4)
        )
        .into());
    }
    say(format!(
        "7 wrote {} (the gate admits it as read back)",
        out.display()
    ));

    // 8. Apply.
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
        let live_text = rewrite(&source, &proposal.gains, new_filter, None, None, &header)?;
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
                    "8 applied: {} replaced (the old one is {}), the daemon reloaded: {}",
                    config_path.display(),
                    backup.display(),
                    r["axes"][0]["verdict"].as_str().unwrap_or("?")
                ));
                applied = Some(r);
            }
            Err(e) => {
                write_atomic(config_path, &source)?;
                return Err(format!(
                    "8 apply: {e}; {} is put back as it was, the running gains are in force",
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
                "fit": fit_json(&fitted),
                "notch": match &notch {
                    NotchChoice::Added(p) => json!({"added": true, "frequency": p.notch.frequency, "depth_db": p.notch.depth_db, "width_hz": p.notch.width_hz()}),
                    NotchChoice::NotAdded(why) => json!({"added": false, "why": why}),
                },
                "filter": filter,
                "bands": bands,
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

/// The fit's figures, one line each: the model and J, B; the delay; the resonance.
fn fit_lines(f: &FittedPlant) -> Vec<String> {
    let mut out = vec![format!(
        "the plant ({}): J = {:.6e} kg·m², B = {:.6e} N·m·s/rad{}",
        f.model.word(),
        f.plant.inertia,
        f.plant.damping,
        if f.model == Model::Rigid {
            String::new()
        } else {
            " (B held at the move's)".into()
        }
    )];
    if let Some(r) = &f.response {
        out.push(format!(
            "delay τ = {:.4} ms ± {:.4} (effective: transport and the current loop's lag), over {} points {:.2} … {:.2} rad/s, rms {:.3} dB {:.2}°",
            1e3 * r.delay,
            1e3 * r.stderr.delay.unwrap_or(f64::NAN),
            r.points,
            r.band[0],
            r.band[1],
            r.rms_db,
            r.rms_deg
        ));
        if let Some(z) = &r.resonance {
            out.push(format!(
                "resonance f_r = {:.3} Hz ± {:.3}, anti-resonance f_a = {:.3} Hz, ζ_r = {:.4}; [plant.load] J_l = {:.4e} kg·m², k = {:.4} N·m/rad, d = {:.4e} N·m·s/rad",
                z.resonance_hz,
                r.stderr.resonance_hz.unwrap_or(f64::NAN),
                z.anti_hz,
                z.zeta,
                z.load.inertia,
                z.load.stiffness,
                z.load.damping
            ));
        }
    }
    out
}

fn fit_json(f: &FittedPlant) -> Value {
    let r = f.response.as_ref();
    let z = r.and_then(|r| r.resonance);
    json!({
        "model": f.model.word(),
        "asked": f.asked.word(),
        "fallback": f.fallback,
        "inertia": f.plant.inertia,
        "damping": f.plant.damping,
        "move": {"inertia": f.move_fit.plant.inertia, "damping": f.move_fit.plant.damping,
                 "stderr": {"inertia": f.move_fit.stderr.0, "damping": f.move_fit.stderr.1},
                 "rms_rad": f.move_fit.rms_rad},
        "transport_delay": f.dynamics.transport_delay,
        "resonance_hz": z.map(|z| z.resonance_hz),
        "anti_resonance_hz": z.map(|z| z.anti_hz),
        "zeta": z.map(|z| z.zeta),
        "load": f.dynamics.load.map(|l| json!({"inertia": l.inertia, "stiffness": l.stiffness, "damping": l.damping})),
        "stderr": r.map(|r| json!({"inertia": r.stderr.inertia, "delay": r.stderr.delay, "resonance_hz": r.stderr.resonance_hz})),
        "rms_db": r.map(|r| r.rms_db),
        "rms_deg": r.map(|r| r.rms_deg),
    })
}

/// What autotune says of the notch `design`'s rule gave (or not) and the filter designed with.
fn notch_text(choice: &NotchChoice, filter: &FilterSpec) -> String {
    match choice {
        NotchChoice::Added(p) => {
            let only = filter.notches().count() == 1 && filter.lowpass().is_none();
            let with = if only {
                "it alone".to_string()
            } else {
                format!("the running filter and it: {}", filter_line(filter))
            };
            format!(
                "notch for the fitted resonance (design's rule: ω_r = {:.2} rad/s, {:.2} dB above the rigid plant): {}; [controller.filter] designed, measured and written with {with}",
                p.resonance,
                p.peak_db,
                notch_line(&p.notch),
            )
        }
        NotchChoice::NotAdded(why) => format!(
            "no notch added ({why}); [controller.filter]: {}",
            filter_line(filter)
        ),
    }
}

/// One trial: the proposed `gains` and `filter` for a torque excitation over `band`, captured
/// to `path`; `begun` is told the plan. The record and its path once the running ones are back.
#[allow(clippy::too_many_arguments)]
fn trial(
    socket: &Path,
    axis: Option<&str>,
    gains: &Gains,
    filter: &FilterSpec,
    band: [f64; 2],
    duration: f64,
    period: f64,
    path: &Path,
    begun: &dyn Fn(&IdentifyPlan),
) -> Result<(Excitation, PathBuf), Box<dyn std::error::Error>> {
    let since = ring_next(socket, axis)?;
    let stream = crate::ctl::connect(socket)?;
    let io = |e: std::io::Error| format!("talking to the daemon on {}: {e}", socket.display());
    stream.set_read_timeout(Some(TRIAL_BEGIN)).map_err(io)?;
    let request = Request::Trial {
        gains: *gains,
        filter: Some(*filter),
        amplitude: None,
        duration: Some(duration),
        excite: Some(Excite::Torque),
        band: Some(band),
        axis: axis.map(str::to_string),
    };
    (&stream)
        .write_all(request.to_line().as_bytes())
        .map_err(io)?;
    let mut reader = BufReader::new(&stream);
    let first = read_reply(&mut reader, socket)?;
    let plan: IdentifyPlan = serde_json::from_value(first["trial"]["plan"].clone())
        .map_err(|e| format!("unexpected trial plan from the daemon ({e}): {first}"))?;
    begun(&plan);
    let captured = capture_to(socket, axis, since, &plan, period, path);
    stream
        .set_read_timeout(Some(Duration::from_secs_f64(plan.duration + 60.0)))
        .map_err(io)?;
    let end = read_reply(&mut reader, socket)?;
    let csv = captured?;
    if end["trial_end"]["ended"].as_str() != Some("completed") {
        return Err(format!("the trial did not complete: {end}").into());
    }
    let exc = Excitation::from_csv(&csv).map_err(|e| format!("{}: {e}", path.display()))?;
    Ok((exc, path.to_path_buf()))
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
        assert!(e.contains("runs pid") && e.contains("restart"), "{e}");
        let frac = Gains::PiLambdaDMu(fracaxis::control::PiLambdaDMuGains {
            kp: 0.25,
            kfi: 0.02,
            kfd: 0.05,
            lambda: 0.5,
            mu: 0.7,
        });
        for law in [None, Some("pilambdadmu"), Some("best")] {
            assert_eq!(
                method_for(law, &frac),
                Ok(Method::Compare(LawKind::PiLambdaDMu)),
                "{law:?}"
            );
        }
        assert!(method_for(Some("pid"), &frac).is_err());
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
        let text = rewrite(source, &PID, None, Some(&plant), None, &["a header".into()]).unwrap();
        assert!(text.starts_with("# a header\n"), "{text}");
        let c = Config::parse(&text, Path::new("w.toml")).unwrap();
        assert_eq!(c.controller.gains, PID);
        assert_eq!(c.controller.memory, 256);
        assert_eq!(c.safety.max_sensitivity, 1.7);
        assert_eq!(c.plant, Some(plant));
        assert_eq!(c.plant_dynamics.transport_delay, 0.001);
        assert!(c.controller.tune.is_none());
        // Without the plant: only the gains change (what --apply writes).
        let live = rewrite(source, &PID, None, None, None, &[]).unwrap();
        let c = Config::parse(&live, Path::new("w.toml")).unwrap();
        assert_eq!(
            c.plant,
            Some(Plant {
                inertia: 1.0e-3,
                damping: 1.0e-3
            })
        );
        // With the fitted dynamics: the delay and the load written, read back as given.
        let dynamics = PlantDynamics {
            transport_delay: 6.5e-4,
            load: Some(fracaxis::plant::real_world::CompliantLoad {
                inertia: 0.7e-3,
                stiffness: 190.0,
                damping: 0.02,
            }),
        };
        let text = rewrite(source, &PID, None, Some(&plant), Some(&dynamics), &[]).unwrap();
        let c = Config::parse(&text, Path::new("w.toml")).unwrap();
        assert_eq!(c.plant_dynamics, dynamics);
        let rigid = rewrite(
            &text,
            &PID,
            None,
            Some(&plant),
            Some(&PlantDynamics::RIGID),
            &[],
        )
        .unwrap();
        let c = Config::parse(&rigid, Path::new("w.toml")).unwrap();
        assert_eq!(c.plant_dynamics, PlantDynamics::RIGID);
        assert!(
            rewrite("[[axis]]\nname = \"a\"\n", &PID, None, None, None, &[])
                .unwrap_err()
                .to_string()
                .contains("[[axis]]")
        );
    }

    /// What `--apply` writes over a user's file: every comment and every line that is not a
    /// gain as the user wrote it; the gain lines' own comments kept; the old law's other gains gone.
    #[test]
    fn the_running_files_comments_and_layout_are_kept() {
        let source = "# axis 1 of the test bench, tuned by hand on 2026-12-01\n\
                      [plant]\n\
                      inertia = 1.04e-3   # from the motor's datasheet\n\
                      damping = 1.45e-3\n\n\
                      # the law\n\
                      [controller]\n\
                      law = \"piidd\"\n\
                      period = 0.006 # s\n\
                      # proportional gain, N·m/rad\n\
                      kp = 0.25\n\
                      khi = 0.1\n\
                      ki = 0.005\n\
                      khd = 0.2\n\
                      kd = 0.035\n\n\
                      [safety]\n\
                      max_sensitivity = 1.7 # kept\n";
        let text = rewrite(source, &PID, None, None, None, &[]).unwrap();
        let c = Config::parse(&text, Path::new("w.toml")).unwrap();
        assert_eq!(c.controller.gains, PID);
        let gain_line = |l: &str| {
            ["law", "kp", "ki", "kd", "khi", "khd"]
                .iter()
                .any(|k| l.starts_with(&format!("{k} ")))
        };
        let kept: Vec<&str> = source.lines().filter(|l| !gain_line(l)).collect();
        let now: Vec<&str> = text.lines().filter(|l| !gain_line(l)).collect();
        assert_eq!(now, kept, "{text}");
        assert!(
            text.contains("# proportional gain, N·m/rad\nkp = "),
            "{text}"
        );
        assert!(!text.contains("khi") && !text.contains("khd"), "{text}");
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
