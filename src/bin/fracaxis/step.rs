//! `fracaxis step`: the continuous-time unit-step responses of the closed loops (the paper's Fig. 7)
//! and their overshoot, rise, settling and peak times.

use std::path::PathBuf;

use fracaxis::config::Config;
use fracaxis::control::{StepFigures, StepResponse};
use fracaxis::plot::{Figure, Panel, Series};

use crate::output::{ensure_dir, gains_json, load_all, name_of, write_csv, AxisChoice, CliResult};

/// Continuous-time unit-step response of each closed loop, as in the paper's Fig. 7.
///
/// What is computed: y(t), the response of T(s) = C(s)P(s)/(1 + C(s)P(s)) to a unit step of the
/// position reference, with the controller C(s) of [controller] — its half-order terms the exact
/// s^±½ (s^−λ, s^μ for pilambdadmu), no sampling, no finite memory — and the plant
/// P(s) = 1/(J s² + B s) of [plant]. [controller].period, memory and torque_limit are not used:
/// this is the ideal continuous loop of the paper's Section 7.1, not the discrete one `sim` runs.
///
/// Method: y(t) is the inverse Laplace transform of T(s)/s, by the fixed Talbot method
/// (Abate & Whitt 2006, 24 nodes) at each t; the loop's complex poles (from Matignon's polynomial in
/// σ = s^½ or s^q, polished by Newton) are taken out by their residues first, so lightly damped loops are
/// exact too. Accuracy about 1e−9: the tests check it against the closed forms of PD and PID loops
/// (to 1e−6) and against a fine-step, full-memory Grünwald–Letnikov simulation of the paper's three
/// loops that has converged (halving the step changes it by < 0.2 %; it agrees within 1 % from
/// 10 ms on).
///
/// Figures, relative to the final value y∞ = T(0) (1 whenever C(0) ≠ 0): overshoot %, 10–90 % rise time,
/// 2 % settling time (the last time |y − y∞| = 0.02 y∞), and the time of the peak; located on a
/// grid of 2000 intervals over the horizon, then refined on y(t) itself.
///
/// Horizon: with --horizon, that; otherwise for each loop the first of 0.25, 0.5, 1, … 64 s over
/// which the response is within ±2 % for the whole second half, and all loops use the longest of
/// these (1 s for the paper's three controllers: the PID's slow integral tail sets it).
#[derive(clap::Args, Debug)]
#[command(
    after_help = "Example (the paper's Fig. 7):\n  fracaxis step --config config/pid.toml --config config/piidd-h.toml --config config/piidd-l.toml --out target/step"
)]
pub struct Args {
    /// Configuration file ([plant], [controller]); repeat to compare controllers in one figure.
    #[arg(long = "config", value_name = "FILE", required = true)]
    configs: Vec<PathBuf>,
    #[command(flatten)]
    axis: AxisChoice,
    /// Print JSON: one object for one config, {"runs":[…]} for several.
    #[arg(long)]
    json: bool,
    /// Write step.svg (every response in one figure) and step.csv (t and one y column per
    /// config) into DIR.
    #[arg(long, value_name = "DIR")]
    out: Option<PathBuf>,
    /// Time span of the responses and figures, s (default: chosen to settle, see above).
    #[arg(long, value_name = "S")]
    horizon: Option<f64>,
}

/// Points of the CSV and the plot.
const TRACE_POINTS: usize = 1000;

pub fn run(a: Args) -> CliResult {
    if let Some(h) = a.horizon {
        if !(h.is_finite() && h > 0.0) {
            return Err(format!("--horizon must be positive, got {h}").into());
        }
    }
    let configs: Vec<Config> = load_all(&a.configs, &a.axis)?;
    let mut responses = Vec::new();
    for c in &configs {
        let r = StepResponse::new(&c.controller.gains, &c.plant_for("fracaxis step")?)
            .map_err(|e| format!("{}: {e}", c.path.display()))?;
        responses.push(r);
    }
    let horizon = match a.horizon {
        Some(h) => h,
        None => {
            let mut h: f64 = 0.0;
            for (c, r) in configs.iter().zip(&responses) {
                h = h.max(
                    r.auto_horizon()
                        .map_err(|e| format!("{}: {e}", c.path.display()))?,
                );
            }
            h
        }
    };
    let mut figures: Vec<StepFigures> = Vec::new();
    for (c, r) in configs.iter().zip(&responses) {
        figures.push(
            r.figures(horizon)
                .map_err(|e| format!("{}: {e}", c.path.display()))?,
        );
    }

    if let Some(dir) = &a.out {
        ensure_dir(dir)?;
        let traces: Vec<Vec<(f64, f64)>> = responses
            .iter()
            .map(|r| r.sample(horizon, TRACE_POINTS))
            .collect();
        let mut header = vec!["t_s".to_string()];
        header.extend(configs.iter().map(|c| format!("y_{}", name_of(c))));
        let header: Vec<&str> = header.iter().map(String::as_str).collect();
        write_csv(
            &dir.join("step.csv"),
            &header,
            (0..=TRACE_POINTS).map(|k| {
                let mut row = vec![traces[0][k].0];
                row.extend(traces.iter().map(|t| t[k].1));
                row
            }),
        )?;
        // The reference first, so the responses are drawn over it where they settle.
        let mut series = vec![Series {
            label: "reference (unit step)".into(),
            points: vec![(0.0, 1.0), (horizon, 1.0)],
            color: 3,
            dashed: true,
        }];
        series.extend(
            configs
                .iter()
                .zip(traces)
                .enumerate()
                .map(|(i, (c, points))| Series {
                    label: c.label(),
                    points,
                    color: i,
                    dashed: false,
                }),
        );
        Figure {
            title: "Unit step response: continuous-time closed loop, exact s^½, inverse Laplace (Talbot)"
                .into(),
            x_label: "t (s)".into(),
            log_x: false,
            panels: vec![Panel {
                y_label: "θ (rad) for a 1 rad step".into(),
                series,
            }],
        }
        .write_svg(&dir.join("step.svg"))?;
    }

    if a.json {
        let objs: Vec<serde_json::Value> = configs
            .iter()
            .zip(&figures)
            .map(|(c, f)| {
                let mut v = serde_json::to_value(f).unwrap_or_default();
                v["label"] = c.label().into();
                v["config"] = c.path.display().to_string().into();
                v["gains"] = gains_json(&c.controller.gains);
                v
            })
            .collect();
        if objs.len() == 1 {
            println!("{}", objs[0]);
        } else {
            println!("{}", serde_json::json!({ "runs": objs }));
        }
    } else {
        let opt = |x: Option<f64>, scale: f64| match x {
            Some(v) => format!("{:.2}", v * scale),
            None => "—".into(),
        };
        println!(
            "{:<16} {:>12} {:>14} {:>16} {:>11}",
            "controller", "overshoot %", "rise 10–90 ms", "settling 2 % ms", "peak ms"
        );
        for (c, f) in configs.iter().zip(&figures) {
            println!(
                "{:<16} {:>12.2} {:>14} {:>16} {:>11}",
                c.label(),
                f.overshoot_pct,
                opt(f.rise_s, 1e3),
                opt(f.settling_s, 1e3),
                opt(f.peak_s, 1e3)
            );
        }
        println!("continuous-time loops over {horizon} s (Talbot inverse Laplace of T(s)/s)");
        if figures.iter().any(|f| f.settling_s.is_none()) {
            println!("— : not settled within the horizon (try a longer --horizon)");
        }
        if let Some(dir) = &a.out {
            println!("wrote {}/step.svg and step.csv", dir.display());
        }
    }
    Ok(())
}
