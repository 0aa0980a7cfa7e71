//! `fracaxis compare`: every law tuned under the same limits on the same axis and move.

use std::path::PathBuf;
use std::time::Instant;

use fracaxis::compare::{optimise, LawKind, Limits, Objective, Outcome, Problem, Search};
use fracaxis::config::Config;
use fracaxis::control::design::{design_pid, DesignSpec};
use fracaxis::control::sampled::torque_delay;
use fracaxis::control::{judge, Gains, SampledLoop, SampledReport};
use fracaxis::metrics::Metrics;
use fracaxis::plot::{Figure, Series};
use fracaxis::sim::{simulate, SimSpec};

use crate::configs::write_with_gains;
use crate::output::{ensure_dir, gains_json, gains_line, AxisChoice, CliResult};

/// Tune PID, PII½DD½ (all five gains) and PI^λD^μ (K_p, K_fi, K_fd, λ, μ) on the configuration's
/// plant, move, period, memory and `[drive].torque_apply`, each to minimise the same objective
/// under the same limits, and say which law wins and by how much.
///
/// Limits: M_max and E_c of the move, the sampled loop's peak sensitivity M_s (and its stability,
/// always). A value with a % suffix is relative to the configuration's own gains (`m_max=+5%`:
/// at most 5 % above the M_max they give); without, absolute (N·m, N²·m²·s). Defaults:
/// m_max=+5%, e_c=+5%, ms = `[safety].max_sensitivity`.
///
/// The search: seeded differential evolution in the logarithms of the gains around a reference
/// PID (the configuration's PID, or the PID its ρ rule starts from, else a PID placed on the
/// sampled loop by `fracaxis design`'s rule: 50° of phase margin, K_i = K_p·ω_c/10, the fastest
/// crossover within the M_s limit), then a Nelder–Mead polish; constraints by feasibility rules; --restarts independent
/// runs per law, the best kept. Same seed, same result.
///
/// With --out DIR: pid.toml, piidd.toml, pilambdadmu.toml (the input's other tables kept) that
/// `fracaxis sim` re-simulates to the same figures, and compare.svg (θ, e, M of the three optima).
#[derive(clap::Args, Debug)]
#[command(
    after_help = "Example (the paper's axis):\n  fracaxis compare --config config/pid.toml --limit m_max=+5% --limit e_c=+5% --limit ms=1.6 --out target/compare"
)]
pub struct Args {
    /// Configuration: plant, move, period, memory, torque timing; its gains set relative limits.
    #[arg(long, value_name = "FILE")]
    config: PathBuf,
    #[command(flatten)]
    axis: AxisChoice,
    /// A limit NAME=VALUE[%]: m_max, e_c or ms; repeat for several.
    #[arg(long = "limit", value_name = "NAME=VALUE")]
    limits: Vec<String>,
    /// What to minimise: e_max (rad), e_mean (rad) or iae (Σ|e|·T_s, rad·s).
    #[arg(long, value_parser = ["e_max", "e_mean", "iae"], default_value = "e_max")]
    objective: String,
    /// The search's seed.
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// Generations of differential evolution per law and restart (fewer: a quicker, rougher
    /// search).
    #[arg(long, default_value_t = Search::default().generations)]
    generations: usize,
    /// Independent runs of the search per law, each from its own seed; the best is kept and the
    /// spread of their results is printed (a wide one says one run would not have been enough).
    #[arg(long, value_name = "N", default_value_t = Search::default().restarts as u32,
          value_parser = clap::value_parser!(u32).range(1..=100))]
    restarts: u32,
    /// Print JSON (one object, the last line).
    #[arg(long)]
    json: bool,
    /// Write the three configurations and compare.svg into DIR.
    #[arg(long, value_name = "DIR")]
    out: Option<PathBuf>,
}

/// A limit as given: absolute, or relative (percent) to the configuration's own figure.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) enum Bound {
    Absolute(f64),
    Relative(f64),
}

pub(crate) fn parse_limit(s: &str) -> Result<(String, Bound), String> {
    let (name, value) = s
        .split_once('=')
        .ok_or_else(|| format!("--limit {s}: expected NAME=VALUE, e.g. m_max=+5% or ms=1.6"))?;
    let name = name.trim().to_string();
    if !["m_max", "e_c", "ms"].contains(&name.as_str()) {
        return Err(format!("--limit {s}: NAME must be m_max, e_c or ms"));
    }
    let v = value.trim();
    let bound = if let Some(p) = v.strip_suffix('%') {
        let pct: f64 = p
            .parse()
            .map_err(|_| format!("--limit {s}: {p} is not a number"))?;
        Bound::Relative(pct)
    } else {
        let x: f64 = v
            .parse()
            .map_err(|_| format!("--limit {s}: {v} is not a number"))?;
        if !(x.is_finite() && x > 0.0) {
            return Err(format!("--limit {s}: an absolute limit must be positive"));
        }
        Bound::Absolute(x)
    };
    Ok((name, bound))
}

fn bound_text(b: Bound) -> String {
    match b {
        Bound::Absolute(x) => format!("{x}"),
        Bound::Relative(p) => format!("{p:+}%"),
    }
}

/// A law's optimum with its full sampled report and its change against the config's own gains.
struct Row {
    outcome: Outcome,
    report: SampledReport,
    /// The gain gate's verdict (`fracaxis run` and SIGHUP): None if admitted, else why not.
    gate: Option<String>,
}

fn gate_verdict(config: &Config, g: &Gains) -> Option<String> {
    let plant = config.plant?;
    judge(g, &plant, SampledLoop::timing_of(config))
        .and_then(|v| v.admit(config.safety.max_sensitivity))
        .err()
        .map(|e| e.to_string())
}

pub fn run(a: Args) -> CliResult {
    let started = Instant::now();
    let config = a.axis.load(&a.config)?;
    let plant = config.plant_for("compare")?;
    let mut spec = SimSpec::ideal(&config)?;
    spec.torque_apply = config.drive.torque_apply;
    let c = &config.controller;
    let delay = torque_delay(config.drive.torque_apply);
    let own = simulate(&spec, false)?.metrics;
    let own_report = SampledLoop::new(&c.gains, &plant, c.period, c.memory, delay)?
        .with_filter(&c.filter)?
        .with_dynamics(&config.plant_dynamics)?
        .report();

    let mut given: Vec<(String, Bound)> = vec![
        ("m_max".into(), Bound::Relative(5.0)),
        ("e_c".into(), Bound::Relative(5.0)),
        ("ms".into(), Bound::Absolute(config.safety.max_sensitivity)),
    ];
    for l in &a.limits {
        let (name, b) = parse_limit(l)?;
        if let Some(slot) = given.iter_mut().find(|(n, _)| *n == name) {
            slot.1 = b;
        }
    }
    let resolve = |name: &str, own_value: f64| -> f64 {
        match given.iter().find(|(n, _)| n == name).map(|(_, b)| *b) {
            Some(Bound::Absolute(x)) => x,
            Some(Bound::Relative(p)) => own_value * (1.0 + p / 100.0),
            None => f64::INFINITY,
        }
    };
    let limits = Limits {
        m_max: resolve("m_max", own.m_max),
        e_c: resolve("e_c", own.e_c),
        ms: resolve("ms", own_report.ms),
    };
    let objective = match a.objective.as_str() {
        "e_mean" => Objective::EMean,
        "iae" => Objective::Iae,
        _ => Objective::EMax,
    };
    let (scale, scale_from) = match (&c.gains, &c.tune) {
        (Gains::Pid(g), _) => (*g, "the configuration's PID".to_string()),
        (_, Some(t)) => (t.pid, "the PID of the configuration's ρ rule".to_string()),
        _ => {
            let spec = DesignSpec {
                max_sensitivity: limits.ms,
                filter: c.filter,
                dynamics: config.plant_dynamics,
                ..DesignSpec::default()
            };
            let d = design_pid(&plant, c.period, delay, &spec)?;
            (
                d.gains,
                format!(
                    "a PID placed by `fracaxis design`'s rule ({}°, r = {})",
                    spec.phase_margin_deg, spec.corner_ratio
                ),
            )
        }
    };
    let problem = Problem {
        spec: spec.clone(),
        limits,
        objective,
        scale,
    };
    let search = Search {
        seed: a.seed,
        generations: a.generations,
        restarts: a.restarts as usize,
        ..Search::default()
    };
    let mut rows = Vec::new();
    for law in LawKind::ALL {
        let outcome = optimise(&problem, law, &search)?;
        let report = SampledLoop::new(&outcome.best.gains, &plant, c.period, c.memory, delay)?
            .with_filter(&c.filter)?
            .with_dynamics(&config.plant_dynamics)?
            .report();
        let gate = gate_verdict(&config, &outcome.best.gains);
        rows.push(Row {
            outcome,
            report,
            gate,
        });
    }
    let elapsed = started.elapsed().as_secs_f64();

    let samples = spec.samples();
    let value = |m: &Metrics| objective.of(m, samples, c.period);
    let feasible: Vec<&Row> = rows.iter().filter(|r| r.outcome.best.feasible()).collect();
    let mut ranked = feasible.clone();
    ranked.sort_by(|x, y| x.outcome.best.value.total_cmp(&y.outcome.best.value));
    let winner = ranked.first().map(|r| r.outcome.law);
    let margin_pct = match (ranked.first(), ranked.get(1)) {
        (Some(w), Some(r)) => {
            Some(100.0 * (r.outcome.best.value - w.outcome.best.value) / r.outcome.best.value)
        }
        _ => None,
    };

    if let Some(dir) = &a.out {
        ensure_dir(dir)?;
        let limit_line = given
            .iter()
            .map(|(n, b)| format!("{n}={}", bound_text(*b)))
            .collect::<Vec<_>>()
            .join(", ");
        let mut traces = Vec::new();
        for r in &rows {
            let law = r.outcome.law;
            let name = format!("{} (compare)", law.label());
            let header = vec![
                format!(
                    "{name}: written by `fracaxis compare` from {}",
                    a.config
                        .file_name()
                        .map(|f| f.to_string_lossy().into_owned())
                        .unwrap_or_default()
                ),
                format!(
                    "minimises {} under {limit_line}; e_max {:.6} rad, e_mean {:.6} rad, M_max {:.6} N·m, E_c {:.6} N²m²s, sampled M_s {:.4}",
                    objective.name(),
                    r.outcome.best.metrics.e_max,
                    r.outcome.best.metrics.e_mean,
                    r.outcome.best.metrics.m_max,
                    r.outcome.best.metrics.e_c,
                    r.report.ms
                ),
            ];
            let path = dir.join(format!("{}.toml", law.name()));
            write_with_gains(&config, &r.outcome.best.gains, &name, &header, &path)?;
            let mut s = spec.clone();
            s.controller.gains = r.outcome.best.gains;
            traces.push((law, simulate(&s, true)?.trace));
        }
        let series = |f: fn(&fracaxis::sim::Sample) -> f64| -> Vec<Series> {
            traces
                .iter()
                .enumerate()
                .map(|(i, (law, t))| Series {
                    label: law.label().into(),
                    points: t.iter().map(|s| (s.t, f(s))).collect(),
                    color: i,
                    dashed: false,
                })
                .collect()
        };
        let mut theta = series(|s| s.theta);
        theta.push(Series {
            label: "set-point".into(),
            points: traces[0].1.iter().map(|s| (s.t, s.theta_ref)).collect(),
            color: 3,
            dashed: true,
        });
        Figure::time_history(
            format!(
                "The three laws at their optima: minimum {} under {limit_line}",
                objective.name()
            ),
            theta,
            series(|s| s.error),
            series(|s| s.torque),
        )
        .write_svg(&dir.join("compare.svg"))?;
    }

    let pct = |x: f64, base: f64| 100.0 * (x - base) / base;
    if !a.json {
        println!(
            "limits: M_max ≤ {:.5} N·m, E_c ≤ {:.5} N²m²s, sampled M_s ≤ {:.3}, sampled loop stable; minimise {}",
            limits.m_max,
            limits.e_c,
            limits.ms,
            objective.name()
        );
        println!(
            "(against {}: {}; search box around {scale_from})",
            config.label(),
            gains_line(&c.gains)
        );
        println!(
            "{:<12} {:>9} {:>9} {:>9} {:>9} {:>7} {:>7} {:>9} {:>8}  gains",
            "law", "e_max", "e_mean", "M_max", "E_c", "M_s", "PM deg", "Δe_max %", "feasible"
        );
        let line = |label: &str, m: &Metrics, r: &SampledReport, ok: &str, g: &Gains| {
            println!(
                "{:<12} {:>9.4} {:>9.4} {:>9.4} {:>9.5} {:>7.3} {:>7} {:>+9.1} {:>8}  {}",
                label,
                m.e_max,
                m.e_mean,
                m.m_max,
                m.e_c,
                r.ms,
                r.phase_margin_deg.map_or("-".into(), |p| format!("{p:.1}")),
                pct(m.e_max, own.e_max),
                ok,
                gains_line(g)
            );
        };
        line("config", &own, &own_report, "-", &c.gains);
        for r in &rows {
            let b = &r.outcome.best;
            line(
                r.outcome.law.label(),
                &b.metrics,
                &r.report,
                if b.feasible() { "yes" } else { "NO" },
                &b.gains,
            );
        }
        println!("(e in rad, M_max N·m, E_c N²m²s; M_s and PM of the sampled loop; Δ against the config's own gains)");
        for r in &rows {
            let law = r.outcome.law;
            let names: Vec<&str> = r.outcome.best.gains.named().map(|(n, _)| n).collect();
            for (j, (&x, &(lo, hi))) in r.outcome.x.iter().zip(&law.bounds()).enumerate() {
                if (x - lo).abs() < 1e-3 * (hi - lo) || (hi - x).abs() < 1e-3 * (hi - lo) {
                    println!(
                        "  note: {}'s optimum lies on the search box's edge in {} (the objective is flat there or wants more)",
                        law.label(),
                        names.get(j).copied().unwrap_or("?")
                    );
                }
            }
        }
        for r in &rows {
            println!(
                "  {}: {}",
                r.outcome.law.label(),
                restarts_line(&r.outcome.restarts, objective.name())
            );
        }
        for r in &rows {
            match &r.gate {
                None => println!(
                    "  {}: the gain gate admits it (continuous and sampled stable, M_s ≤ {})",
                    r.outcome.law.label(),
                    config.safety.max_sensitivity
                ),
                Some(why) => println!(
                    "  {}: the gain gate refuses it: {why}",
                    r.outcome.law.label()
                ),
            }
        }
        match (winner, margin_pct, ranked.get(1)) {
            (Some(w), Some(m), Some(second)) => println!(
                "winner: {} — {} {:.4} against {:.4} for {} ({m:.1} % lower), {:+.1} % against the config's own gains",
                w.label(),
                objective.name(),
                ranked[0].outcome.best.value,
                second.outcome.best.value,
                second.outcome.law.label(),
                pct(ranked[0].outcome.best.value, value(&own))
            ),
            (Some(w), _, _) => println!("winner: {} (the only law within the limits)", w.label()),
            _ => println!("no law found gains within the limits"),
        }
        let evals: usize = rows.iter().map(|r| r.outcome.evaluations).sum();
        let analysed: usize = rows.iter().map(|r| r.outcome.analysed).sum();
        println!(
            "search: seed {}, {} restart(s) per law, {evals} moves simulated, {analysed} sampled loops analysed, {elapsed:.1} s",
            a.seed, a.restarts
        );
        if let Some(dir) = &a.out {
            println!(
                "wrote {0}/pid.toml, {0}/piidd.toml, {0}/pilambdadmu.toml and {0}/compare.svg",
                dir.display()
            );
        }
        return Ok(());
    }
    let mut lim = serde_json::Map::new();
    for (n, b) in &given {
        lim.insert(n.clone(), bound_text(*b).into());
    }
    let runs: Vec<serde_json::Value> = rows
        .iter()
        .map(|r| {
            let b = &r.outcome.best;
            let mut g = gains_json(&b.gains);
            if let Some(m) = g.as_object_mut() {
                m.remove("law");
            }
            serde_json::json!({
                "law": r.outcome.law.name(), "gains": g,
                "e_max": b.metrics.e_max, "e_mean": b.metrics.e_mean,
                "m_max": b.metrics.m_max, "e_c": b.metrics.e_c, "ms": r.report.ms,
                "phase_margin": r.report.phase_margin_deg, "stable": r.report.stable,
                "feasible": b.feasible(), "objective": b.value,
                "evaluations": r.outcome.evaluations,
                "restarts": r.outcome.restarts,
                "gate": r.gate.is_none(), "gate_refusal": r.gate,
            })
        })
        .collect();
    println!(
        "{}",
        serde_json::json!({
            "limits": lim,
            "limits_resolved": {"m_max": limits.m_max, "e_c": limits.e_c, "ms": limits.ms},
            "objective": objective.name(),
            "reference": {"gains": gains_json(&c.gains), "e_max": own.e_max, "e_mean": own.e_mean,
                          "m_max": own.m_max, "e_c": own.e_c, "ms": own_report.ms},
            "runs": runs,
            "winner": winner.map(|w| w.name()),
            "winner_margin_pct": margin_pct,
            "seconds": elapsed,
        })
    );
    Ok(())
}

/// What the restarts of one law ended on: each objective, and the worst's excess over the best.
fn restarts_line(restarts: &[Option<f64>], objective: &str) -> String {
    let each: Vec<String> = restarts
        .iter()
        .map(|v| v.map_or("none feasible".into(), |v| format!("{v:.4}")))
        .collect();
    let feasible: Vec<f64> = restarts.iter().flatten().copied().collect();
    let best = feasible.iter().copied().fold(f64::INFINITY, f64::min);
    let worst = feasible.iter().copied().fold(f64::NEG_INFINITY, f64::max);
    let spread = if feasible.len() > 1 && best > 0.0 {
        format!(
            ", worst {:+.1} % above the best",
            100.0 * (worst - best) / best
        )
    } else {
        String::new()
    };
    format!(
        "{} restart{}, {objective} {}{spread}",
        restarts.len(),
        if restarts.len() == 1 { "" } else { "s" },
        each.join(" / ")
    )
}
