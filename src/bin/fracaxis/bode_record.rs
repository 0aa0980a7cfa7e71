//! `fracaxis bode --record` and `fracaxis ctl bode`: the measured frequency response of a
//! recorded excitation ([`fracaxis::frf`] estimates; this reads the record, prints and writes).
//! One path for both: `ctl bode` writes the live run's record as a move CSV and reads it here.

use std::path::Path;

use fracaxis::axis::excitation::Excite;
use fracaxis::config::Config;
use fracaxis::control::freq::log_space;
use fracaxis::control::SampledLoop;
use fracaxis::frf::{
    measure_reading, unwrap_deg, Excitation, FirstPhase, LoopMargins, MeasuredBode, MeasuredPoint,
    Reading, COHERENCE_MIN,
};
use fracaxis::plot::{Decor, Figure, PointMark, Series, SeriesStyle, Side};

use crate::output::{ensure_dir, write_csv, CliResult};

/// `W1:W2` (rad/s) as `--band` takes it.
pub fn parse_band(s: &str) -> Result<[f64; 2], String> {
    let bad = || format!("a band is W1:W2 in rad/s (say 2:60), not {s:?}");
    let (a, b) = s.split_once(':').ok_or_else(bad)?;
    let a: f64 = a.trim().parse().map_err(|_| bad())?;
    let b: f64 = b.trim().parse().map_err(|_| bad())?;
    Ok([a, b])
}

/// Run the measured mode on `record` under `config`'s law, the record excited as `reading`
/// says; with `out`, DIR/`stem`.csv and DIR/`stem`.svg.
pub fn run(
    record: &Path,
    config: &Config,
    reading: &Reading,
    json: bool,
    out: Option<(&Path, &str)>,
) -> CliResult {
    let text = std::fs::read_to_string(record)
        .map_err(|e| format!("cannot read {}: {e}", record.display()))?;
    let rec = Excitation::from_csv(&text).map_err(|e| format!("{}: {e}", record.display()))?;
    let m =
        measure_reading(config, &rec, reading).map_err(|e| format!("{}: {e}", record.display()))?;
    if let Some((dir, stem)) = out {
        write_outputs(config, &m, dir, stem, reading.excite)?;
    }
    if json {
        println!("{}", serde_json::to_string(&m)?);
        return Ok(());
    }
    println!(
        "measured from {} ({} excitation) under {} ({} sines over {:.4} … {:.4} rad/s; P = Θ/M as the loop sees it)",
        record.display(),
        reading.excite.word(),
        config.label(),
        m.points.len(),
        m.band[0],
        m.band[1]
    );
    println!(
        "{:>10} {:>9} {:>9} {:>11} {:>11} {:>9} {:>9} {:>8} {:>8} {:>10}",
        "ω rad/s",
        "|P| dB",
        "∠P deg",
        "model dB",
        "model deg",
        "|L| dB",
        "∠L deg",
        "|S| dB",
        "|T| dB",
        "coherence"
    );
    for p in &m.points {
        println!(
            "{:>10.4} {:>9.3} {:>9.2} {:>11.3} {:>11.2} {:>9.3} {:>9.2} {:>8.3} {:>8.3} {:>10.6}{}",
            p.w,
            p.p_db,
            p.p_deg,
            p.model_p_db,
            p.model_p_deg,
            p.l_db,
            p.l_deg,
            p.s_db,
            p.t_db,
            p.coherence,
            if p.coherence < COHERENCE_MIN {
                "  (low coherence: not used)"
            } else {
                ""
            }
        );
    }
    println!(
        "{:<10} {:>16} {:>9} {:>9} {:>9}",
        "", "crossover rad/s", "PM deg", "GM dB", "M_s"
    );
    let row = |name: &str, f: &LoopMargins, none: &str| {
        let o = |x: Option<f64>, d: usize| x.map_or(none.to_string(), |v| format!("{v:.d$}"));
        println!(
            "{name:<10} {:>16} {:>9} {:>9} {:>9}",
            o(f.crossover, 3),
            o(f.pm_deg, 2),
            o(f.gm_db, 2),
            o(f.ms, 3)
        );
    };
    row("measured", &m.measured, "outside");
    row("model", &m.model, "∞");
    println!(
        "(measured: across the points with coherence ≥ {COHERENCE_MIN}; \"outside\": its crossing, \
         or the peak of |S|, is not inside the measured band; model: [plant] with the loop as it \
         runs, up to π/T_s)"
    );
    if let Some((dir, stem)) = out {
        println!("wrote {}/{stem}.csv and {stem}.svg", dir.display());
    }
    Ok(())
}

/// `stem`.csv (the points) and `stem`.svg (measured P and L over the model's curves).
pub(crate) fn write_outputs(
    config: &Config,
    m: &MeasuredBode,
    dir: &Path,
    stem: &str,
    excite: Excite,
) -> CliResult {
    ensure_dir(dir)?;
    write_csv(
        &dir.join(format!("{stem}.csv")),
        &[
            "w_rad_s",
            "p_db",
            "p_deg",
            "model_p_db",
            "model_p_deg",
            "l_db",
            "l_deg",
            "s_db",
            "t_db",
            "coherence",
        ],
        m.points.iter().map(|p| {
            vec![
                p.w,
                p.p_db,
                p.p_deg,
                p.model_p_db,
                p.model_p_deg,
                p.l_db,
                p.l_deg,
                p.s_db,
                p.t_db,
                p.coherence,
            ]
        }),
    )?;
    let sampled = SampledLoop::of_config(config)?;
    let nyquist = std::f64::consts::PI / config.controller.period;
    let w = log_space(m.band[0] / 2.0, (m.band[1] * 2.0).min(nyquist), 400);
    let model_p: Vec<_> = w
        .iter()
        .map(|&w| sampled.open_loop(w) / sampled.controller(w))
        .collect();
    let model_l: Vec<_> = w.iter().map(|&w| sampled.open_loop(w)).collect();
    let db = |z: &num_complex::Complex64| 20.0 * z.norm().log10();
    // The model's phases on the branch of the measured ones at the lowest point.
    let branch = |ph: Vec<f64>, at: f64, want: f64| -> Vec<f64> {
        let i = w.iter().position(|&x| x >= at).unwrap_or(0);
        let shift = 360.0 * ((want - ph[i]) / 360.0).round();
        ph.into_iter().map(|p| p + shift).collect()
    };
    let first = &m.points[0];
    let mp = branch(
        unwrap_deg(model_p.iter().copied(), FirstPhase::Lagging),
        first.w,
        first.p_deg,
    );
    let ml = branch(
        unwrap_deg(model_l.iter().copied(), FirstPhase::Lagging),
        first.w,
        first.l_deg,
    );
    let curve = |label: &str, ys: Vec<f64>, color: usize, dashed: bool| Series {
        label: label.into(),
        points: w.iter().copied().zip(ys).collect(),
        color,
        dashed,
    };
    let good: Vec<_> = m
        .points
        .iter()
        .filter(|p| p.coherence >= COHERENCE_MIN)
        .collect();
    let pts = |label: &str, f: &dyn Fn(&MeasuredPoint) -> f64, all: bool, color| Series {
        label: label.into(),
        points: if all {
            m.points.iter().map(|p| (p.w, f(p))).collect()
        } else {
            good.iter().map(|p| (p.w, f(p))).collect()
        },
        color,
        dashed: false,
    };
    // One panel: the model's P and L, then the measured P and L at every point and at the
    // coherent ones; `of` picks a point's (P, L) value of the panel.
    let panel = |model_p: Vec<f64>, model_l: Vec<f64>, of: &dyn Fn(&MeasuredPoint) -> [f64; 2]| {
        let mut v = vec![
            curve("model P", model_p, 0, true),
            curve("model L", model_l, 1, true),
        ];
        for (all, which) in [
            (true, "every point".to_string()),
            (false, format!("γ² ≥ {COHERENCE_MIN}")),
        ] {
            for (k, name) in ["P", "L"].into_iter().enumerate() {
                v.push(pts(
                    &format!("measured {name}, {which}"),
                    &|p| of(p)[k],
                    all,
                    k,
                ));
            }
        }
        v
    };
    let mag = panel(
        model_p.iter().map(db).collect(),
        model_l.iter().map(db).collect(),
        &|p| [p.p_db, p.l_db],
    );
    let ph = panel(mp, ml, &|p| [p.p_deg, p.l_deg]);
    // Every measured point faded, the coherent ones drawn over them with a dot at each.
    let mut decor = Decor::default();
    for p in &good {
        for (panel, color, y) in [
            (0, 0, p.p_db),
            (0, 1, p.l_db),
            (1, 0, p.p_deg),
            (1, 1, p.l_deg),
        ] {
            decor.points.push(PointMark {
                panel,
                x: p.w,
                y,
                label: String::new(),
                color,
                side: Side::Right,
            });
        }
    }
    for panel in 0..2 {
        for series in [2, 3] {
            decor.styles.push(SeriesStyle {
                panel,
                series,
                width: 5.0,
                dash: None,
                opacity: 0.25,
            });
        }
        for series in [4, 5] {
            decor.styles.push(SeriesStyle {
                panel,
                series,
                width: 2.5,
                dash: None,
                opacity: 1.0,
            });
        }
    }
    let fmt = |x: Option<f64>, d: usize, unit: &str, none: &str| {
        x.map_or(none.to_string(), |v| format!("{v:.d$}{unit}"))
    };
    let out = "outside the band";
    decor.notes.push(format!(
        "measured: crossover {}, PM {}, GM {}, M_s {}",
        fmt(m.measured.crossover, 2, " rad/s", out),
        fmt(m.measured.pm_deg, 1, "°", out),
        fmt(m.measured.gm_db, 1, " dB", out),
        fmt(m.measured.ms, 3, "", out)
    ));
    decor.notes.push(format!(
        "model ([plant], up to π/T_s): crossover {}, PM {}, GM {}, M_s {}",
        fmt(m.model.crossover, 2, " rad/s", "none"),
        fmt(m.model.pm_deg, 1, "°", "none"),
        fmt(m.model.gm_db, 1, " dB", "∞"),
        fmt(m.model.ms, 3, "", "none")
    ));
    Figure::bode(
        format!(
            "Measured P = Θ/M and L = C·P of {} ({} excitation; faded: every point; solid: γ² ≥ {COHERENCE_MIN}) over the model's, dashed",
            config.label(),
            excite.word()
        ),
        mag,
        ph,
    )
    .write_svg_decorated(&dir.join(format!("{stem}.svg")), &decor)?;
    Ok(())
}
