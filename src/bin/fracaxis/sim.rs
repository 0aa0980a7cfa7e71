//! `fracaxis sim`: the discrete-time simulation of a move (the paper's DTS, Table 2, Fig. 10).

use std::path::PathBuf;

use fracaxis::config::Config;
use fracaxis::control::sampled::torque_delay;
use fracaxis::control::SampledLoop;
use fracaxis::metrics::Metrics;
use fracaxis::plot::{Figure, Series};
use fracaxis::sim::{simulate, write_record_csv, SimSpec};

use crate::output::{ensure_dir, gains_json, gains_line, load_all, name_of, AxisChoice, CliResult};

/// Simulate the `[trajectory]` move in discrete time and print the paper's Table 2 figures.
///
/// At each period k the law sees the error e_k = θ_ref(k·Ts) − θ(k·Ts) and its torque M_k is held
/// over the next period on the exact model J θ'' + B θ' = M of `[plant]`, for `[sim].horizon`
/// seconds. Figures: e_max = max|e_k| (rad), e_mean = mean|e_k| (rad), M_max = max|M_k| (N·m),
/// E_c = Σ M_k² Ts (N²·m²·s). Give several --config files to compare controllers in one figure.
#[derive(clap::Args, Debug)]
#[command(
    after_help = "Examples:\n  fracaxis sim --config config/pid.toml --config config/piidd-h.toml --config config/piidd-l.toml --out target/sim\n      # the paper's Table 2 (DTS rows) and Fig. 10\n  fracaxis identify --record target/sim/pid.csv\n      # config/pid.toml's [plant] found again from its simulated move"
)]
pub struct Args {
    /// Configuration file; repeat to compare controllers.
    #[arg(long = "config", value_name = "FILE", required = true)]
    configs: Vec<PathBuf>,
    #[command(flatten)]
    axis: AxisChoice,
    /// Model the drive as the daemon drives it: `[drive].torque_apply` timing and the quantisation
    /// of position (counts) and torque (per mille of rated torque) — and, where the config has a
    /// `[rotor]` table, the virtual rotor's axis: its J and B, friction with breakaway, current
    /// loop, compliant load, transport delay, encoder lines and noise (as the rotor in lockstep).
    /// Without it, the paper's ideal DTS on `[plant]`.
    #[arg(long)]
    as_driven: bool,
    /// Print JSON: one object for one config, {"runs":[…]} for several.
    #[arg(long)]
    json: bool,
    /// Write `sim.svg` (θ, e, M) and per config NAME.csv into DIR: the move as a daemon move
    /// record (t,theta_ref,theta,e,M,… — `fracaxis identify --record` reads it).
    #[arg(long, value_name = "DIR")]
    out: Option<PathBuf>,
}

pub fn run(a: Args) -> CliResult {
    let configs = load_all(&a.configs, &a.axis)?;
    let mut runs = Vec::new();
    for c in &configs {
        let spec = if a.as_driven {
            SimSpec::as_driven(c)
        } else {
            SimSpec::ideal(c)
        }
        .map_err(|e| format!("{}: {e}", c.path.display()))?;
        let run =
            simulate(&spec, a.out.is_some()).map_err(|e| format!("{}: {e}", c.path.display()))?;
        check_divergence(c, &spec, &run.metrics)?;
        runs.push((c, run));
    }

    if let Some(dir) = &a.out {
        ensure_dir(dir)?;
        for (c, run) in &runs {
            let path = dir.join(format!("{}.csv", name_of(c)));
            write_record_csv(&run.trace, &path)
                .map_err(|e| format!("cannot write {}: {e}", path.display()))?;
        }
        let series = |f: fn(&fracaxis::sim::Sample) -> f64| -> Vec<Series> {
            runs.iter()
                .enumerate()
                .map(|(i, (c, run))| Series {
                    label: c.label(),
                    points: run.trace.iter().map(|s| (s.t, f(s))).collect(),
                    color: i,
                    dashed: false,
                })
                .collect()
        };
        let mut theta = series(|s| s.theta);
        if let Some((_, first)) = runs.first() {
            theta.push(Series {
                label: "set-point".into(),
                points: first.trace.iter().map(|s| (s.t, s.theta_ref)).collect(),
                color: 3,
                dashed: true,
            });
        }
        let fig = Figure::time_history(
            sim_title(&configs, a.as_driven),
            theta,
            series(|s| s.error),
            series(|s| s.torque),
        );
        fig.write_svg(&dir.join("sim.svg"))?;
    }

    if a.json {
        let objs: Vec<serde_json::Value> = runs
            .iter()
            .map(|(c, run)| {
                let m = run.metrics;
                let mut v = serde_json::json!({
                    "config": c.path.display().to_string(),
                    "label": c.label(),
                    "e_max": m.e_max, "e_mean": m.e_mean, "m_max": m.m_max, "e_c": m.e_c,
                    "gains": gains_json(&c.controller.gains),
                });
                if !std::ptr::eq(*c, runs[0].0) {
                    let d = change_pct(&runs[0].1.metrics, &m);
                    v["change_pct"] = serde_json::json!({
                        "e_max": d[0], "e_mean": d[1], "m_max": d[2], "e_c": d[3],
                    });
                }
                v
            })
            .collect();
        if objs.len() == 1 {
            println!("{}", objs[0]);
        } else {
            println!("{}", serde_json::json!({ "runs": objs }));
        }
    } else {
        println!(
            "{:<16} {:>10} {:>10} {:>10} {:>12}",
            "controller", "e_max rad", "e_mean rad", "M_max N·m", "E_c N²m²s"
        );
        for (c, run) in &runs {
            let m = run.metrics;
            println!(
                "{:<16} {:>10.4} {:>10.4} {:>10.4} {:>12.5}",
                c.label(),
                m.e_max,
                m.e_mean,
                m.m_max,
                m.e_c
            );
        }
        if runs.len() > 1 {
            // As the paper's Table 2: each figure's change against the first configuration.
            println!("change against {}:", runs[0].0.label());
            for (c, run) in &runs[1..] {
                let d = change_pct(&runs[0].1.metrics, &run.metrics);
                println!(
                    "{:<16} {:>+9.1}% {:>+9.1}% {:>+9.1}% {:>+11.1}%",
                    c.label(),
                    d[0],
                    d[1],
                    d[2],
                    d[3]
                );
            }
        }
        for (c, _) in &runs {
            println!("  {}: {}", c.label(), gains_line(&c.controller.gains));
        }
        if let Some(dir) = &a.out {
            let csvs: Vec<String> = runs
                .iter()
                .map(|(c, _)| format!("{}/{}.csv", dir.display(), name_of(c)))
                .collect();
            println!(
                "wrote {}/sim.svg and {} (move records: fracaxis identify --record reads them)",
                dir.display(),
                csvs.join(", ")
            );
        }
    }
    Ok(())
}

/// What was simulated: the move, the period, the plant and the model of the drive.
fn sim_title(configs: &[fracaxis::config::Config], as_driven: bool) -> String {
    let c = &configs[0];
    let same =
        |f: &dyn Fn(&fracaxis::config::Config) -> String| configs.iter().all(|o| f(o) == f(c));
    let mv = |c: &fracaxis::config::Config| {
        c.trajectory
            .map(|t| {
                format!(
                    "{} rad at {} rad/s, {} rad/s²",
                    t.distance, t.speed, t.accel
                )
            })
            .unwrap_or_default()
    };
    let ts = |c: &fracaxis::config::Config| format!("Ts = {} ms", c.controller.period * 1e3);
    let plant = |c: &fracaxis::config::Config| {
        let p = if as_driven {
            c.rotor_plant("the simulation").ok()
        } else {
            c.plant
        };
        p.map(|p| format!("J = {:e} kg·m², B = {:e} N·m·s/rad", p.inertia, p.damping))
            .unwrap_or_default()
    };
    let part = |f: &dyn Fn(&fracaxis::config::Config) -> String, each: &str| {
        if same(f) {
            f(c)
        } else {
            each.to_string()
        }
    };
    format!(
        "Trapezoidal move {}: discrete-time simulation{}, {}, plant {}",
        part(&mv, "(per config)"),
        match (
            as_driven,
            configs.iter().any(|c| !c.rotor.real_world.is_ideal())
        ) {
            (true, true) => " as driven (drive timing, quantisation, [rotor] real-world axis)",
            (true, false) => " as driven (drive timing, quantisation)",
            (false, _) => "",
        },
        part(&ts, "Ts per config"),
        part(&plant, "per config"),
    )
}

/// Each Table 2 figure of `m` against `base`, percent: e_max, e_mean, M_max, E_c.
fn change_pct(base: &Metrics, m: &Metrics) -> [f64; 4] {
    let pct = |a: f64, b: f64| 100.0 * (b - a) / a;
    [
        pct(base.e_max, m.e_max),
        pct(base.e_mean, m.e_mean),
        pct(base.m_max, m.m_max),
        pct(base.e_c, m.e_c),
    ]
}

/// A simulated move whose figures overflow or run away (|e| a thousand times the move) is an
/// error naming the sampled loop's spectral radius, never a table of runaway numbers; a loop
/// unstable as sampled that the torque limit keeps bounded is simulated but flagged on stderr.
fn check_divergence(c: &Config, spec: &SimSpec, m: &Metrics) -> Result<(), String> {
    let distance = spec.trajectory.distance.abs().max(1.0);
    let runaway = ![m.e_max, m.e_mean, m.m_max, m.e_c]
        .iter()
        .all(|v| v.is_finite())
        || m.e_max > 1e3 * distance;
    let plant = spec.plant;
    let cc = &spec.controller;
    let delay = torque_delay(spec.torque_apply);
    let report = SampledLoop::new(&cc.gains, &plant, cc.period, cc.memory, delay)
        .and_then(|l| l.with_filter(&cc.filter))
        .and_then(|l| l.with_dynamics(&spec.plant_dynamics()))
        .map_err(|e| format!("{}: {e}", c.path.display()))?
        .report();
    let timing = format!(
        "T_s = {} ms, memory {}, torque delay {} period(s)",
        cc.period * 1e3,
        cc.memory,
        delay
    );
    if runaway {
        return Err(if report.stable {
            format!(
                "{}: the simulated move runs away (e_max = {:.3e} rad) although the sampled loop is stable ({}, {timing}): the torque limit or the move drives it out of its linear range",
                c.path.display(),
                m.e_max,
                report.spectral_radius_text()
            )
        } else {
            format!(
                "{}: the simulated move diverges (e_max = {:.3e} rad): the loop as it runs is unstable, {} pole(s) on or outside the unit circle, {} ({timing}); see fracaxis stability --config {}",
                c.path.display(),
                m.e_max,
                report.unstable_poles.max(1),
                report.spectral_radius_text(),
                c.path.display()
            )
        });
    }
    if !report.stable {
        eprintln!(
            "fracaxis: warning: {}: the loop as it runs is unstable ({}, {timing}); the figures are those of a limit cycle held by the torque limit",
            c.path.display(),
            report.spectral_radius_text()
        );
    }
    Ok(())
}
