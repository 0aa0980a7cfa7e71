//! `fracaxis bode`: frequency responses of the controller and of the loop with `[plant]`
//! (the paper's Figs. 5 and 6) and the loop's crossover, phase margin and bandwidth.

use std::path::PathBuf;

use fracaxis::config::Config;
use fracaxis::control::freq::{
    closed_loop, controller_response, log_space, loop_figures, open_loop,
};
use fracaxis::frf::{unwrap_deg, FirstPhase};
use fracaxis::plot::{Figure, Series};
use num_complex::Complex64;

use fracaxis::control::sampled::SampledReport;
use fracaxis::control::SampledLoop;

use crate::output::{ensure_dir, load_all, name_of, write_csv, AxisChoice, CliResult};

#[path = "bode_record.rs"]
pub(crate) mod record;

/// Frequency responses of the controller and of the loop with `[plant]`, the continuous ideal
/// beside the loop as it runs.
///
/// Continuous ideal: C(jω) with the exact s^±½ (s^−λ, s^μ) and P(jω) = 1/(J (jω)² + B jω):
/// the open loop's gain crossover (rad/s), its phase margin (degrees) and the closed loop's
/// −3 dB bandwidth (rad/s). The loop as it runs, for each config with [plant]: L(e^{jωTs}) of
/// the law as discretised ([controller].period, memory), the zero-order-hold plant (with
/// [plant].transport_delay and [plant.load]'s shaft where given) and
/// [drive].torque_apply, and the torque filter [controller.filter] (notches, low-pass) after the
/// law, on 0 < ω ≤ π/Ts: its crossover, phase margin, gain margin, peak
/// sensitivity M_s and delay margin in periods — or UNSTABLE as sampled with its spectral radius
/// (where computed), where margins mean nothing. The figures controller.svg and closed-loop.svg
/// (the paper's Figs. 5 and 6; controller.svg alone, Figs. 2 and 9) are the continuous ideal;
/// sampled.svg (--sampled) is the loop as it runs, filter included (the continuous ideal is
/// the law alone). Without [plant] only the controller's C(jω) is given. The stability verdicts and the
/// daemon's gate are `fracaxis stability`'s.
///
/// Measured (--record CSV, one --config: the configuration the move ran with): from the move
/// record of `fracaxis ctl identify` (its multisine reference, the frequencies its plan gives for
/// the config's law, [plant] and period), the plant P = Θ/M as the loop sees it by the indirect
/// closed-loop method, with a coherence per frequency; L = C·P with the law's discrete response,
/// S and T; the measured crossover, PM, GM and M_s beside the model's (not measured where the
/// crossing lies outside the measured band). --out DIR writes measured.csv and measured.svg.
#[derive(clap::Args, Debug)]
#[command(
    after_help = "Examples:\n  fracaxis bode --config config/pid.toml --config config/piidd-h.toml --config config/piidd-l.toml --out target/bode\n      (the paper's Figs. 5 and 6)\n  fracaxis ctl identify\n      (on the axis: the identification move, recorded as a move CSV)\n  fracaxis bode --record move.csv --config axis.toml --out target/measured\n      (its measured response under axis.toml's law, the configuration the move ran with)"
)]
pub struct Args {
    /// Configuration file; repeat to compare controllers in one figure.
    #[arg(long = "config", value_name = "FILE", required = true)]
    configs: Vec<PathBuf>,
    #[command(flatten)]
    axis: AxisChoice,
    /// Print JSON: one object {"crossover", "phase_margin", "bandwidth" (continuous ideal),
    /// "sampled": {…} (the loop as it runs, as in `stability --json`)} for one config,
    /// {"runs":[…, "config"]} for several.
    #[arg(long)]
    json: bool,
    /// Write controller.svg, closed-loop.svg (continuous ideal) and one <name>-bode.csv per config
    /// into DIR.
    #[arg(long, value_name = "DIR")]
    out: Option<PathBuf>,
    /// Lowest frequency of controller.svg, closed-loop.svg and their CSVs, rad/s (sampled.svg
    /// always spans π·10⁻⁵/Ts to π/Ts).
    #[arg(long, default_value_t = 1e-4)]
    w_min: f64,
    /// Highest frequency of controller.svg, closed-loop.svg and their CSVs, rad/s.
    #[arg(long, default_value_t = 1e4)]
    w_max: f64,
    /// With --out: also write sampled.svg, the open loop as it runs, L(e^{jωTs}) for
    /// 0 < ω ≤ π/Ts (ZOH plant, the law's discretisation and memory, [drive].torque_apply),
    /// beside the continuous ideal, and one <name>-sampled.csv per config.
    #[arg(long)]
    sampled: bool,
    /// A move record (the daemon's CSV) of a `ctl identify` move: print the measured frequency
    /// response under the one --config's law instead. With --json: {"band", "points": [{"w",
    /// "p_db", "p_deg", "l_db", "l_deg", "coherence"}], "measured": {"crossover", "pm_deg",
    /// "gm_db", "ms"}, "model": {…}} (null where not measurable); with --out DIR: measured.csv
    /// and measured.svg.
    #[arg(long, value_name = "CSV")]
    record: Option<PathBuf>,
    /// With --record: how the move was excited — `reference` (`ctl identify`, `ctl bode`'s
    /// default) or `torque` (`ctl bode --excite torque`: the reference held, the record that
    /// excitation alone, as `ctl bode` writes DIR/record.csv).
    #[arg(
        long,
        value_name = "HOW",
        default_value = "reference",
        requires = "record"
    )]
    excite: fracaxis::axis::excitation::Excite,
    /// With --record: the band W1:W2 (rad/s) the move was excited over, when `ctl bode --band`
    /// gave one (default: the plan's rule for the config).
    #[arg(long, value_name = "W1:W2", value_parser = record::parse_band, requires = "record")]
    band: Option<[f64; 2]>,
}

/// What a configuration without `[plant]` gets instead of the loop's figures.
const NO_PLANT: &str =
    "no [plant]: controller response only (the loop figures and closed-loop.svg need [plant])";

fn db(z: Complex64) -> f64 {
    20.0 * z.norm().log10()
}

pub fn run(a: Args) -> CliResult {
    if !(a.w_min > 0.0 && a.w_max > a.w_min) {
        return Err(format!(
            "need 0 < --w-min < --w-max, got {} and {}",
            a.w_min, a.w_max
        )
        .into());
    }
    let configs: Vec<Config> = load_all(&a.configs, &a.axis)?;
    if let Some(rec) = &a.record {
        if configs.len() != 1 || a.sampled {
            return Err(
                "--record reads one move under one law: give exactly one --config, no --sampled"
                    .into(),
            );
        }
        let reading = fracaxis::frf::Reading {
            excite: a.excite,
            band: a.band,
        };
        return record::run(
            rec,
            &configs[0],
            &reading,
            a.json,
            a.out.as_deref().map(|d| (d, "measured")),
        );
    }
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
    // The loop as it runs, for every config with a plant.
    let mut sampled = Vec::new();
    for c in &configs {
        sampled.push(match c.plant {
            Some(_) => {
                Some(SampledLoop::of_config(c).map_err(|e| format!("{}: {e}", c.path.display()))?)
            }
            None => None,
        });
    }
    let reports: Vec<Option<SampledReport>> = sampled
        .iter()
        .map(|l| l.as_ref().map(SampledLoop::report))
        .collect();
    if a.sampled && a.out.is_none() {
        return Err("--sampled draws a figure: give --out DIR too".into());
    }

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
            let p_ctrl = unwrap_deg(ctrl.iter().copied(), FirstPhase::Principal);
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
            let p_ol = unwrap_deg(ol.iter().copied(), FirstPhase::Lagging);
            let p_cl = unwrap_deg(cl.iter().copied(), FirstPhase::Principal);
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
        let figure = |title: &str, mag, ph| Figure::bode(title, mag, ph);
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

    if let (true, Some(dir)) = (a.sampled, &a.out) {
        write_sampled(&configs, &sampled, dir)?;
    }

    // Without [plant] the loop's figures are null and "note" says why.
    let json_of = |f: &Option<fracaxis::control::freq::LoopFigures>, s: &Option<SampledReport>| {
        let mut v = match f {
            Some(f) => serde_json::to_value(f).unwrap_or_default(),
            None => serde_json::json!({
                "crossover": null, "phase_margin": null, "bandwidth": null,
                "note": NO_PLANT,
            }),
        };
        if let Some(s) = s {
            v["sampled"] = serde_json::to_value(s).unwrap_or_default();
        }
        v
    };
    if a.json {
        if configs.len() == 1 {
            println!("{}", json_of(&figures[0], &reports[0]));
        } else {
            let runs: Vec<_> = configs
                .iter()
                .zip(figures.iter().zip(&reports))
                .map(|(c, (f, s))| {
                    let mut v = json_of(f, s);
                    v["config"] = c.path.display().to_string().into();
                    v
                })
                .collect();
            println!("{}", serde_json::json!({ "runs": runs }));
        }
    } else {
        println!(
            "{:<16} {:>36}   the loop as it runs (T_s, memory, torque_apply)",
            "", "continuous ideal (exact s^±½)"
        );
        println!(
            "{:<16} {:>11} {:>10} {:>13}   {:>11} {:>10} {:>8} {:>7} {:>8}",
            "controller",
            "crossover",
            "PM deg",
            "bandwidth",
            "crossover",
            "PM deg",
            "GM dB",
            "M_s",
            "delay T_s"
        );
        let opt = |x: Option<f64>, d: usize| x.map_or("—".to_string(), |v| format!("{v:.d$}"));
        for ((c, f), s) in configs.iter().zip(&figures).zip(&reports) {
            let Some(f) = f else {
                println!("{:<16} {NO_PLANT}", c.label());
                continue;
            };
            let cont = format!(
                "{:>11.3} {:>10.2} {:>13.3}",
                f.crossover, f.phase_margin, f.bandwidth
            );
            match s {
                Some(s) if s.stable => println!(
                    "{:<16} {cont}   {:>11} {:>10} {:>8} {:>7.3} {:>8}",
                    c.label(),
                    opt(s.crossover, 3),
                    opt(s.phase_margin_deg, 2),
                    opt(s.gain_margin_db, 1).replace('—', "∞"),
                    s.ms,
                    opt(s.delay_periods, 2),
                ),
                Some(s) => println!(
                    "{:<16} {cont}   UNSTABLE as sampled ({}): its margins mean nothing",
                    c.label(),
                    s.spectral_radius_text()
                ),
                None => println!("{:<16} {cont}", c.label()),
            }
        }
        println!("(rad/s; PM phase margin, GM gain margin, delay margin in periods T_s)");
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

/// How far below the lowest point of the continuous curves sampled.svg draws |L|, dB.
const SAMPLED_FLOOR_BELOW_DB: f64 = 40.0;

/// Draw the sampled magnitudes no lower than [`SAMPLED_FLOOR_BELOW_DB`] under the continuous
/// curves' lowest point (the dashed series): a filter's zero on the unit circle (a low-pass's
/// bilinear zero at π/T_s) sends |L| towards −∞ dB there, which would squash every other curve
/// into the top of the panel. Returns the floor if any point was raised to it.
fn clip_magnitudes(mag: &mut [Series]) -> Option<f64> {
    let lowest = mag
        .iter()
        .filter(|s| s.dashed)
        .flat_map(|s| s.points.iter().map(|p| p.1))
        .filter(|y| y.is_finite())
        .fold(f64::INFINITY, f64::min);
    if !lowest.is_finite() {
        return None;
    }
    let floor = lowest - SAMPLED_FLOOR_BELOW_DB;
    let mut clipped = false;
    for s in mag.iter_mut() {
        for p in &mut s.points {
            if p.1.is_nan() || p.1 < floor {
                p.1 = floor;
                clipped = true;
            }
        }
    }
    clipped.then_some(floor)
}

/// sampled.svg and one CSV per config: |L| and ∠L of the loop as it runs on 0 < ω ≤ π/T_s, with
/// the continuous ideal dashed over the same range.
fn write_sampled(
    configs: &[Config],
    loops: &[Option<SampledLoop>],
    dir: &std::path::Path,
) -> CliResult {
    ensure_dir(dir)?;
    let mut mag = Vec::new();
    let mut ph = Vec::new();
    let mut periods = Vec::new();
    for (i, (c, l)) in configs.iter().zip(loops).enumerate() {
        let (Some(l), Some(plant)) = (l, c.plant) else {
            continue;
        };
        let nyquist = std::f64::consts::PI / c.controller.period;
        periods.push(c.controller.period);
        let w = log_space(nyquist * 1e-5, nyquist, 800);
        let ls: Vec<Complex64> = w.iter().map(|&w| l.open_loop(w)).collect();
        let lc: Vec<Complex64> = w
            .iter()
            .map(|&w| open_loop(&c.controller.gains, &plant, w))
            .collect();
        let ps = unwrap_deg(ls.iter().copied(), FirstPhase::Lagging);
        let pc = unwrap_deg(lc.iter().copied(), FirstPhase::Lagging);
        write_csv(
            &dir.join(format!("{}-sampled.csv", name_of(c))),
            &[
                "w_rad_s",
                "sampled_open_loop_db",
                "sampled_open_loop_deg",
                "continuous_open_loop_db",
                "continuous_open_loop_deg",
            ],
            (0..w.len()).map(|k| vec![w[k], db(ls[k]), ps[k], db(lc[k]), pc[k]]),
        )?;
        let series = |label: String, ys: Vec<f64>, dashed: bool| Series {
            label,
            points: w.iter().copied().zip(ys).collect(),
            color: i,
            dashed,
        };
        mag.push(series(
            format!("{} as it runs", c.label()),
            ls.iter().map(|z| db(*z)).collect(),
            false,
        ));
        mag.push(series(
            format!("{} continuous", c.label()),
            lc.iter().map(|z| db(*z)).collect(),
            true,
        ));
        ph.push(series(format!("{} as it runs", c.label()), ps, false));
        ph.push(series(format!("{} continuous", c.label()), pc, true));
    }
    if mag.is_empty() {
        return Err("--sampled needs a config with [plant]".into());
    }
    let clipped = clip_magnitudes(&mut mag);
    let ts = if periods.iter().all(|p| *p == periods[0]) {
        format!("T_s = {} ms", periods[0] * 1e3)
    } else {
        "each config's T_s".into()
    };
    let clip_note = clipped.map_or(String::new(), |floor| {
        format!("; |L| drawn down to {floor:.0} dB (the CSVs hold every value)")
    });
    Figure::bode(format!(
            "Open loop L(e^jωTs) as it runs ({ts}, ZOH plant, GL memory, torque_apply) up to π/T_s; continuous ideal dashed{clip_note}"
        ), mag, ph)
    .write_svg(&dir.join("sampled.svg"))?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn series(ys: &[f64], dashed: bool) -> Series {
        Series {
            label: String::new(),
            points: ys.iter().enumerate().map(|(i, &y)| (i as f64, y)).collect(),
            color: 0,
            dashed,
        }
    }

    #[test]
    fn sampled_magnitudes_are_drawn_down_to_forty_db_under_the_continuous_curves() {
        let mut mag = [
            series(&[10.0, -20.0, -400.0, f64::NEG_INFINITY], false),
            series(&[10.0, -20.0, -25.0, -30.0], true),
        ];
        assert_eq!(clip_magnitudes(&mut mag), Some(-70.0));
        let ys: Vec<f64> = mag[0].points.iter().map(|p| p.1).collect();
        assert_eq!(ys, [10.0, -20.0, -70.0, -70.0]);
        let ys: Vec<f64> = mag[1].points.iter().map(|p| p.1).collect();
        assert_eq!(ys, [10.0, -20.0, -25.0, -30.0]);
        // Nothing under the floor: nothing changes, and no note.
        let mut mag = [series(&[0.0, -60.0], false), series(&[0.0, -30.0], true)];
        assert_eq!(clip_magnitudes(&mut mag), None);
        assert_eq!(mag[0].points[1].1, -60.0);
    }
}
