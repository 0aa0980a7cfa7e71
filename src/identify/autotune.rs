//! The computational steps of `fracaxis ctl autotune` that need no daemon: the plant fitted from
//! its two measurements, the bands of its excitations, and the confirmation of a prediction by a
//! measurement. The command (`src/bin/fracaxis/ctl_autotune.rs`) runs the excitations over the
//! control socket and calls these; tests/identify_frf.rs calls them on the in-process rig.
//!
//! # The plant autotune designs on
//!
//! - **rigid**: J and B of `J θ'' + B θ' = M`, by the time-domain fit of [`super::identify`] on
//!   the identification move (a multisine of the reference around the running crossover); the
//!   file's `[plant].transport_delay` and `[plant.load]`, which nothing then measures, kept;
//! - **rigid-delay**, **two-mass**: then the plant's frequency response measured under a torque
//!   excitation over [`plant_band`] (`ctl bode --excite torque`'s), fitted by
//!   [`super::frequency::fit_frf`] with B held at the move's (a band above the crossover does
//!   not determine B): J, the delay and, for two-mass, the shaft's resonance. The delay is the
//!   *effective* one (no current loop modelled: `[plant]` has none, so the delay the offline
//!   tools and the gate should carry is the transport delay plus the current loop's lag). A
//!   two-mass fit the response refuses (no resonance inside the band, or one it does not
//!   determine) falls back to rigid-delay, the reason kept in [`FittedPlant::fallback`].
//!
//! Pure computation, offline (it allocates): never in the real-time step; no I/O.

use std::f64::consts::PI;

use crate::axis::excitation::BAND_TOP_SHARE;
use crate::config::{Config, TorqueApply};
use crate::control::SampledLoop;
use crate::daemon::reload::GateMargins;
use crate::frf::LoopMargins;
use crate::plant::dynamics::PlantDynamics;
use crate::plant::Plant;

use super::frequency::{fit_frf, FrfData, FrfFit, FrfOptions, Model};
use super::{identify, IdentifyOptions, Record};

/// The measured PM and M_s must lie within this fraction of the prediction.
pub const CONFIRM_TOLERANCE: f64 = 0.10;

/// The bottom of [`plant_band`] as a fraction of its top.
pub const PLANT_BAND_SPAN: f64 = 1.0 / 6.0;

/// The time-domain fit of the identification move.
#[derive(Debug, Clone, PartialEq)]
pub struct MoveFit {
    /// J, B.
    pub plant: Plant,
    /// Standard errors of J and B.
    pub stderr: (f64, f64),
    /// RMS of θ_sim − θ_rec, rad.
    pub rms_rad: f64,
}

/// The plant autotune designs on, and where each part came from.
#[derive(Debug, Clone, PartialEq)]
pub struct FittedPlant {
    /// The model asked for.
    pub asked: Model,
    /// The model fitted (rigid-delay when a two-mass fit fell back).
    pub model: Model,
    /// J and B (J from the response for rigid-delay and two-mass, B from the move).
    pub plant: Plant,
    /// `[plant]`'s delay and load.
    pub dynamics: PlantDynamics,
    /// The move's fit.
    pub move_fit: MoveFit,
    /// The response's fit (rigid-delay, two-mass).
    pub response: Option<FrfFit>,
    /// Why a two-mass fit fell back to rigid-delay.
    pub fallback: Option<String>,
}

impl FittedPlant {
    /// `config` with this plant in place of its `[plant]` (J, B, delay and load).
    pub fn into_config(&self, config: &Config) -> Config {
        let mut c = config.clone();
        c.plant = Some(self.plant);
        c.plant_dynamics = self.dynamics;
        c
    }
}

/// J and B from the identification move's record with `config`'s period and torque timing.
pub fn fit_move(rec: &Record, config: &Config) -> Result<MoveFit, String> {
    let opts = IdentifyOptions {
        period: Some(config.controller.period),
        torque_apply: config.drive.torque_apply,
        ..IdentifyOptions::default()
    };
    let id = identify(rec, &opts).map_err(|e| e.to_string())?;
    Ok(MoveFit {
        plant: id.plant,
        stderr: (id.stderr.inertia, id.stderr.damping),
        rms_rad: id.rms_rad,
    })
}

/// The torque excitation's band for the response fit, rad/s: from [`PLANT_BAND_SPAN`] of its top
/// to its top, [`BAND_TOP_SHARE`] of the Nyquist frequency (at 1 ms: 262 … 1571 rad/s, 42 …
/// 250 Hz). A resonance the loop can be tuned around lies there or above the Nyquist
/// frequency; the decade below is where J and the delay show.
pub fn plant_band(period: f64) -> [f64; 2] {
    let top = BAND_TOP_SHARE * PI / period;
    [PLANT_BAND_SPAN * top, top]
}

/// The plant of `model` from the move's fit and, for rigid-delay and two-mass, the measured
/// response `response` (required then), at `config`'s period and torque timing.
pub fn fit_plant(
    model: Model,
    move_fit: MoveFit,
    response: Option<&FrfData>,
    config: &Config,
) -> Result<FittedPlant, String> {
    if model == Model::Rigid {
        // J and B from the move; the file's delay and load, which nothing here measures, kept
        // (as the file autotune writes keeps them: the prediction is of that file's loop).
        return Ok(FittedPlant {
            asked: model,
            model: Model::Rigid,
            plant: move_fit.plant,
            dynamics: config.plant_dynamics,
            move_fit,
            response: None,
            fallback: None,
        });
    }
    let data = response.ok_or_else(|| {
        format!(
            "the {} model is fitted to a measured response: none was given",
            model.word()
        )
    })?;
    let period = config.controller.period;
    let opts = |m: Model| FrfOptions {
        whole_periods: match config.drive.torque_apply {
            TorqueApply::OnReceipt => 0,
            TorqueApply::NextSync => 1,
        },
        damping: Some(move_fit.plant.damping),
        ..FrfOptions::new(m, period)
    };
    let (fit, fallback) = match fit_frf(data, &opts(model)) {
        Ok(f) => (f, None),
        Err(e) if model == Model::TwoMass => {
            let why = format!("the two-mass fit is refused ({e})");
            let f = fit_frf(data, &opts(Model::RigidDelay)).map_err(|e2| {
                format!("{why}, and the rigid-delay fit too ({e2}): try --model rigid")
            })?;
            (f, Some(why))
        }
        Err(e) => return Err(format!("the {} fit is refused: {e}", model.word())),
    };
    let dynamics = fit.dynamics();
    if dynamics.transport_delay >= period {
        return Err(format!(
            "the fitted delay {:.4} ms is not below the period {} ms: [plant] cannot carry it \
             (a longer delay is whole periods of [drive].torque_apply plus the rest)",
            1e3 * dynamics.transport_delay,
            1e3 * period
        ));
    }
    Ok(FittedPlant {
        asked: model,
        model: fit.model,
        plant: fit.plant,
        dynamics,
        move_fit,
        response: Some(fit),
        fallback,
    })
}

/// The half-width of the band around the predicted peak of |S|, as a ratio: peak/1.2 … peak·1.2
/// (12 sines 3.4 % apart, fine enough for a lightly damped resonance's peak).
pub const PEAK_BAND_RATIO: f64 = 1.2;

/// The predicted peak of |S| of `config`'s sampled loop, (ω rad/s, M_s), on a grid of 2000
/// points per decade from `from` to the Nyquist frequency.
pub fn sensitivity_peak(config: &Config, from: f64) -> Result<(f64, f64), String> {
    let sampled = SampledLoop::of_config(config).map_err(|e| e.to_string())?;
    let (lo, hi) = (from, PI / config.controller.period);
    let n = (2000.0 * (hi / lo).log10()).ceil().max(2.0) as usize;
    Ok((0..=n)
        .map(|i| lo * (hi / lo).powf(i as f64 / n as f64))
        .map(|w| (w, 1.0 / (1.0 + sampled.open_loop(w)).norm()))
        .max_by(|a, b| a.1.total_cmp(&b.1))
        .unwrap_or((from, 1.0)))
}

/// The bands of the measured step, rad/s, one torque excitation each: half … twice the
/// predicted crossover `wc` (the phase margin is read there), and, when the predicted peak of
/// |S| lies outside that band (a resonance's, say), [`PEAK_BAND_RATIO`] around it (M_s is read
/// there: a multisine's 12 sines across a wide band step over a sharp peak). Each band within
/// what a `duration` s excitation resolves and under the excitation's top, half the Nyquist
/// frequency.
pub fn trial_bands(config: &Config, wc: f64, duration: f64) -> Result<Vec<[f64; 2]>, String> {
    let ts = config.controller.period;
    let top = BAND_TOP_SHARE * PI / ts;
    let fade = (duration / 8.0).min(1.0);
    let slowest = 4.0 * PI / (duration - 2.0 * fade);
    let (peak, _) = sensitivity_peak(config, wc / 10.0)?;
    let cannot = || {
        format!(
            "the predicted crossover {wc:.3} rad/s and peak of |S| at {peak:.3} rad/s do not both \
             lie inside what a {duration} s excitation at T_s = {ts} s can measure ({slowest:.3} … \
             {top:.3} rad/s)"
        )
    };
    let around = [(0.5 * wc).max(slowest), (2.0 * wc).min(top)];
    if around[0] >= around[1] || wc <= slowest || wc >= top {
        return Err(cannot());
    }
    // Inside, with a neighbour each side (the peak is read between three points).
    if peak > around[0] * 1.1 && peak < around[1] / 1.1 {
        return Ok(vec![around]);
    }
    let at = [
        (peak / PEAK_BAND_RATIO).max(slowest),
        (peak * PEAK_BAND_RATIO).min(top),
    ];
    if peak >= top / 1.05 || at[0] >= at[1] {
        return Err(cannot());
    }
    Ok(vec![around, at])
}

/// The measured figures of the trial's excitations over [`trial_bands`] (in that order): the
/// crossover and PM of the first (around the crossover), M_s the largest of any, GM the
/// smallest found.
pub fn trial_margins(parts: &[LoopMargins]) -> LoopMargins {
    let first = parts.first().copied().unwrap_or_default();
    let fold = |f: fn(&LoopMargins) -> Option<f64>, pick: fn(f64, f64) -> f64| {
        parts.iter().filter_map(f).reduce(pick)
    };
    LoopMargins {
        crossover: first.crossover,
        pm_deg: first.pm_deg,
        gm_db: fold(|m| m.gm_db, f64::min),
        ms: fold(|m| m.ms, f64::max),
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

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_plant_band_is_a_sixth_of_half_nyquist_to_half_nyquist() {
        let [lo, hi] = plant_band(0.001);
        assert!((hi - 500.0 * PI).abs() < 1e-9, "{hi}");
        assert!((lo - 500.0 * PI / 6.0).abs() < 1e-9, "{lo}");
    }

    #[test]
    fn the_trial_margins_take_pm_from_the_first_band_and_the_worst_of_the_rest() {
        let a = LoopMargins {
            crossover: Some(60.0),
            pm_deg: Some(50.0),
            gm_db: Some(9.0),
            ms: Some(1.3),
        };
        let b = LoopMargins {
            crossover: None,
            pm_deg: None,
            gm_db: Some(8.0),
            ms: Some(1.9),
        };
        let m = trial_margins(&[a, b]);
        assert_eq!((m.crossover, m.pm_deg), (Some(60.0), Some(50.0)));
        assert_eq!((m.gm_db, m.ms), (Some(8.0), Some(1.9)));
        assert_eq!(trial_margins(&[a]), a);
    }

    /// The bands hold the crossover and the peak of |S|, each found here on its own: the
    /// crossover from the gate, the peak by a coarse scan of |1 + L| (another grid).
    #[test]
    fn the_trial_bands_hold_the_crossover_and_the_peak_of_s() {
        for name in ["pid.toml", "two-mass.toml"] {
            let c = Config::load(
                &std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
                    .join("config")
                    .join(name),
            )
            .unwrap();
            let m = crate::daemon::reload::gain_gate(&c.controller.gains, &c.plant.unwrap(), &c)
                .unwrap();
            let wc = m.crossover.unwrap();
            let bands = trial_bands(&c, wc, 12.0).unwrap();
            let s = SampledLoop::of_config(&c).unwrap();
            let (w_peak, ms) = (1..600)
                .map(|i| 1.0 * 1.015f64.powi(i))
                .filter(|w| *w < PI / c.controller.period)
                .map(|w| (w, 1.0 / (1.0 + s.open_loop(w)).norm()))
                .max_by(|a, b| a.1.total_cmp(&b.1))
                .unwrap();
            assert!(
                (ms - m.ms.unwrap()).abs() < 0.02 * ms,
                "{name}: {ms} vs {:?}",
                m.ms
            );
            assert!(
                bands[0][0] < wc && wc < bands[0][1],
                "{name}: {bands:?} {wc}"
            );
            assert!(
                bands
                    .iter()
                    .any(|b| b[0] < w_peak / 1.015 && w_peak * 1.015 < b[1]),
                "{name}: {bands:?} {w_peak}"
            );
            for b in &bands {
                assert!(b[1] <= 0.5 * PI / c.controller.period, "{name}: {b:?}");
            }
            eprintln!("{name}: ω_c {wc:.3}, peak of |S| at {w_peak:.3}: {bands:?}");
        }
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
    fn a_response_model_without_a_response_is_refused() {
        let c = Config::load(std::path::Path::new(concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/config/pid.toml"
        )))
        .unwrap();
        let mv = MoveFit {
            plant: c.plant.unwrap(),
            stderr: (0.0, 0.0),
            rms_rad: 0.0,
        };
        let e = fit_plant(Model::TwoMass, mv.clone(), None, &c).unwrap_err();
        assert!(e.contains("measured response"), "{e}");
        let r = fit_plant(Model::Rigid, mv.clone(), None, &c).unwrap();
        assert_eq!(r.dynamics, PlantDynamics::RIGID);
        assert_eq!(r.model, Model::Rigid);
        // A file with a delay and a shaft: rigid fits J and B and keeps them, as the file
        // autotune writes for it keeps them (its read-back check compares the two).
        let shaft = Config::load(std::path::Path::new(concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/config/two-mass.toml"
        )))
        .unwrap();
        assert_ne!(shaft.plant_dynamics, PlantDynamics::RIGID);
        let r = fit_plant(Model::Rigid, mv, None, &shaft).unwrap();
        assert_eq!(r.dynamics, shaft.plant_dynamics);
        assert_eq!(r.plant, c.plant.unwrap());
    }
}
