//! `fracaxis bode`: frequency responses of the controller and of the loop with `[plant]`
//! (the paper's Figs. 5 and 6) and the loop's crossover, phase margin and bandwidth.

use std::path::PathBuf;

use fracaxis::config::Config;
use fracaxis::control::freq::{
    closed_loop, controller_response, log_space, loop_figures, open_loop,
};
use fracaxis::plot::{Figure, Panel, Series};
use num_complex::Complex64;

use crate::output::{ensure_dir, load_all, name_of, write_csv, CliResult};

/// Continuous-time frequency response of the controller and of the closed loop with `[plant]`.
///
/// Without `[plant]` only the controller's C(jω) is given (controller.svg, the paper's Figs. 2, 9).
/// Prints the open loop's gain-crossover frequency (rad/s), its phase margin (degrees) and the
/// closed loop's −3 dB bandwidth (rad/s). The fractional terms are the exact s^±½ (the
/// discretised filters of the real loop differ from them near the Nyquist frequency π/Ts).
#[derive(clap::Args, Debug)]
#[command(
    after_help = "Example (the paper's Figs. 5 and 6):\n  fracaxis bode --config config/pid.toml --config config/piidd-h.toml --config config/piidd-l.toml --out target/bode"
)]
pub struct Args {
    /// Configuration file; repeat to compare controllers in one figure.
    #[arg(long = "config", value_name = "FILE", required = true)]
    configs: Vec<PathBuf>,
    /// Print JSON: one object for one config, {"runs":[…]} for several.
    #[arg(long)]
    json: bool,
    /// Write controller.svg, closed-loop.svg and one CSV per config into DIR.
    #[arg(long, value_name = "DIR")]
    out: Option<PathBuf>,
    /// Lowest frequency of the plots, rad/s.
    #[arg(long, default_value_t = 1e-4)]
    w_min: f64,
    /// Highest frequency of the plots, rad/s.
    #[arg(long, default_value_t = 1e4)]
    w_max: f64,
}

/// What a configuration without `[plant]` gets instead of the loop's figures.
const NO_PLANT: &str =
    "no [plant]: controller response only (the loop figures and closed-loop.svg need [plant])";

fn db(z: Complex64) -> f64 {
    20.0 * z.norm().log10()
}

/// Phase in degrees, unwrapped along the frequency axis.
fn unwrapped_phase(values: &[Complex64]) -> Vec<f64> {
    let mut out: Vec<f64> = Vec::with_capacity(values.len());
    for z in values {
        let mut p = z.arg().to_degrees();
        if let Some(&prev) = out.last() {
            while p - prev > 180.0 {
                p -= 360.0;
            }
            while p - prev < -180.0 {
                p += 360.0;
            }
        }
        out.push(p);
    }
    out
}

pub fn run(a: Args) -> CliResult {
    if !(a.w_min > 0.0 && a.w_max > a.w_min) {
        return Err(format!(
            "need 0 < --w-min < --w-max, got {} and {}",
            a.w_min, a.w_max
        )
        .into());
    }
    let configs: Vec<Config> = load_all(&a.configs)?;
    let mut figures = Vec::new();
    // A configuration without [plant] gives the controller's response only.
    for c in &configs {
        let f = match &c.plant {
            Some(p) => Some(
                loop_figures(&c.controller.gains, p)
                    .map_err(|e| format!("{}: {e}", c.path.display()))?,
            ),
            None => None,
        };
        figures.push(f);
    }
    let any_plant = figures.iter().any(Option::is_some);

    if let Some(dir) = &a.out {
        ensure_dir(dir)?;
        let w = log_space(a.w_min, a.w_max, 600);
        let mut ctrl_mag = Vec::new();
        let mut ctrl_ph = Vec::new();
        let mut cl_mag = Vec::new();
        let mut cl_ph = Vec::new();
        for (i, c) in configs.iter().enumerate() {
            let g = &c.controller.gains;
            let ctrl: Vec<Complex64> = w.iter().map(|&w| controller_response(g, w)).collect();
            let p_ctrl = unwrapped_phase(&ctrl);
            let series = |ys: Vec<f64>| Series {
                label: c.label(),
                points: w.iter().copied().zip(ys).collect(),
                color: i,
                dashed: false,
            };
            ctrl_mag.push(series(ctrl.iter().map(|z| db(*z)).collect()));
            let csv = dir.join(format!("{}-bode.csv", name_of(c)));
            let Some(plant) = c.plant else {
                write_csv(
                    &csv,
                    &["w_rad_s", "controller_db", "controller_deg"],
                    (0..w.len()).map(|k| vec![w[k], db(ctrl[k]), p_ctrl[k]]),
                )?;
                ctrl_ph.push(series(p_ctrl));
                continue;
            };
            let ol: Vec<Complex64> = w.iter().map(|&w| open_loop(g, &plant, w)).collect();
            let cl: Vec<Complex64> = w.iter().map(|&w| closed_loop(g, &plant, w)).collect();
            let (p_ol, p_cl) = (unwrapped_phase(&ol), unwrapped_phase(&cl));
            write_csv(
                &csv,
                &[
                    "w_rad_s",
                    "controller_db",
                    "controller_deg",
                    "open_loop_db",
                    "open_loop_deg",
                    "closed_loop_db",
                    "closed_loop_deg",
                ],
                (0..w.len()).map(|k| {
                    vec![
                        w[k],
                        db(ctrl[k]),
                        p_ctrl[k],
                        db(ol[k]),
                        p_ol[k],
                        db(cl[k]),
                        p_cl[k],
                    ]
                }),
            )?;
            ctrl_ph.push(series(p_ctrl));
            cl_mag.push(series(cl.iter().map(|z| db(*z)).collect()));
            cl_ph.push(series(p_cl));
        }
        let figure = |title: &str, mag, ph| Figure {
            title: title.into(),
            x_label: "ω (rad/s)".into(),
            log_x: true,
            panels: vec![
                Panel {
                    y_label: "magnitude (dB)".into(),
                    series: mag,
                },
                Panel {
                    y_label: "phase (deg)".into(),
                    series: ph,
                },
            ],
        };
        figure(
            "Controller C(jω), continuous time, exact s^±½",
            ctrl_mag,
            ctrl_ph,
        )
        .write_svg(&dir.join("controller.svg"))?;
        if any_plant {
            let plants: Vec<_> = configs.iter().filter_map(|c| c.plant).collect();
            let plant = if plants.iter().all(|p| *p == plants[0]) {
                format!(
                    "J = {:e} kg·m², B = {:e} N·m·s/rad",
                    plants[0].inertia, plants[0].damping
                )
            } else {
                "of each config".into()
            };
            figure(
                &format!("Closed loop C·P/(1 + C·P), continuous time, plant {plant}"),
                cl_mag,
                cl_ph,
            )
            .write_svg(&dir.join("closed-loop.svg"))?;
        }
    }

    // Without [plant] the loop's figures are null and "note" says why.
    let json_of = |f: &Option<fracaxis::control::freq::LoopFigures>| match f {
        Some(f) => serde_json::to_value(f).unwrap_or_default(),
        None => serde_json::json!({
            "crossover": null, "phase_margin": null, "bandwidth": null,
            "note": NO_PLANT,
        }),
    };
    if a.json {
        if configs.len() == 1 {
            println!("{}", json_of(&figures[0]));
        } else {
            let runs: Vec<_> = configs
                .iter()
                .zip(&figures)
                .map(|(c, f)| {
                    let mut v = json_of(f);
                    v["config"] = c.path.display().to_string().into();
                    v
                })
                .collect();
            println!("{}", serde_json::json!({ "runs": runs }));
        }
    } else {
        println!(
            "{:<16} {:>16} {:>18} {:>16}",
            "controller", "crossover rad/s", "phase margin deg", "bandwidth rad/s"
        );
        for (c, f) in configs.iter().zip(&figures) {
            let Some(f) = f else {
                println!("{:<16} {NO_PLANT}", name_of(c));
                continue;
            };
            println!(
                "{:<16} {:>16.3} {:>18.2} {:>16.3}",
                name_of(c),
                f.crossover,
                f.phase_margin,
                f.bandwidth
            );
        }
        if let Some(dir) = &a.out {
            if any_plant {
                println!(
                    "wrote {}/controller.svg, closed-loop.svg and one CSV per controller",
                    dir.display()
                );
            } else {
                println!(
                    "wrote {}/controller.svg and one CSV per controller (closed-loop.svg needs [plant])",
                    dir.display()
                );
            }
        }
    }
    Ok(())
}
