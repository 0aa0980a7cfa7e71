//! Each move beside its prediction: what the offline model says the move should have measured,
//! and a warning when the axis keeps leaving that model.
//!
//! # What is predicted
//!
//! When a move's record closes, [`Predictor::predict`] simulates the same move with
//! [`crate::sim::simulate_from`] — the loop of `fracaxis sim`, stepping the same
//! [`crate::control::Law`] — on the model the daemon knows (`[plant]`'s J and B, not `[rotor]`'s:
//! those are the virtual rotor's), with the loop's period, GL memory and torque limit, the
//! drive's torque timing (`[drive].torque_apply`) and the quantisation at the CANopen boundary
//! (encoder counts, per mille of the rated torque). The prediction follows:
//! - **the same reference**: θ_ref of every cycle of the move as the loop computed it (the
//!   record's `theta_ref`), so no trajectory is planned a second time; a cycle whose sample was
//!   lost keeps the reference of the one before and is left out of the figures, as the
//!   measurement leaves it out;
//! - **from the state the move began in**: θ of the move's first cycle as measured; ω from the
//!   two cycles before it through the model's exact zero-order-hold step (the difference of
//!   two readings less what the torque applied between them accounts for; the encoder's count
//!   is the error, 2π/counts_per_rev per period), else the drive's own velocity actual of the
//!   first cycle (`[drive].feedback`), else 0 (the axis held: the record says which,
//!   `"omega_from"`); with `torque_apply = "next-sync"`, the torque of the cycle before, which
//!   the drive applies over the first period;
//! - **with the law's memory**: a shadow [`Law`] here is stepped with every cycle's error
//!   exactly as the RT side steps its own (the drive's limit flag included, reset where the
//!   servo faults, given the gains the loop reports it installed), so at the move's first cycle
//!   it holds the same integral and GL history as the loop's. If telemetry was lost since the
//!   last reset, the shadow lacks those errors: `"memory_exact": false` says so.
//!
//! The figures are [`MetricsAccumulator`]'s over the same cycles as the measured ones.
//!
//! A move cut short (stopped, faulted, interrupted) is predicted over the cycles it recorded,
//! on the reference those cycles followed (a stop's braking ramp included). A fault's own cycle
//! commands 0 N·m, which no model predicts: faulted and interrupted moves get their prediction
//! in the record but do not count toward the drift warning, and do not break a streak.
//!
//! # The deviation
//!
//! `deviation_pct` = 100 · max over F ∈ {e_max, m_max} of |F − F̂| / max(F̂, F_floor), with F̂ the
//! prediction and the floors [`E_FLOOR_COUNTS`] encoder counts and [`M_FLOOR_PER_MILLE`] per mille
//! of the rated torque (a move that barely moves has F̂ near 0; the floors keep a one-count
//! difference from reading as a model error). These two figures because they are what gains are
//! sized on — the following error against its limit, the torque against the drive's — and because
//! they answer to the model directly: a wrong J shows in m_max (M ≈ J·θ̈ on the ramps) and in
//! e_max. `e_c` (Σ M² Ts) only squares what m_max already says, and `e_mean` is dominated by the
//! count rounding of a move's hold; both are recorded, predicted, and named in the warning.
//!
//! # The warning
//!
//! [`DriftWatch`] counts the moves in a row whose deviation exceeds `[daemon].model_drift_pct`.
//! The third such move, and every third after it while the streak lasts, yields a
//! [`DriftEvent`] whose [`std::fmt::Display`] is the WARN line: each figure measured against
//! predicted, and "the axis no longer matches its model, re-identify (`fracaxis ctl identify`)".
//!
//! # Cost, and what it must not do
//!
//! Services side only: it allocates (the trace of one move) and is never called from the RT
//! thread. The shadow law costs what the loop's law costs per cycle; a prediction costs one law
//! step and one plant step per cycle of the move, once, when the move ends. The loop does that
//! law work within every period in real time, so a prediction takes a small fraction of the
//! move's own duration: bounded by the move, never by anything else.

use std::collections::VecDeque;

use crate::axis::CycleSample;
use crate::config::{Config, TorqueApply};
use crate::control::{Law, LiveTuning};
use crate::metrics::{Metrics, MetricsAccumulator};
use crate::plant::real_world::RealWorld;
use crate::plant::PlantState;
use crate::servo::ServoState;
use crate::sim::{self, SimError, SimSpec, Start};
use crate::units;

/// The moves in a row beyond `[daemon].model_drift_pct` that make a warning.
pub const DRIFT_MOVES: u32 = 3;
/// e_max's floor in the deviation, encoder counts.
pub const E_FLOOR_COUNTS: f64 = 10.0;
/// m_max's floor in the deviation, per mille of the rated torque.
pub const M_FLOOR_PER_MILLE: f64 = 10.0;

/// Where the start speed came from.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum OmegaFrom {
    /// The two cycles before the move, through the model's ZOH step.
    Positions,
    /// The drive's velocity actual (0x606C) of the move's first cycle.
    VelocityActual,
    /// Nothing before the move: the axis held, ω = 0.
    Rest,
}

impl OmegaFrom {
    /// As the record writes it.
    pub fn text(self) -> &'static str {
        match self {
            OmegaFrom::Positions => "positions",
            OmegaFrom::VelocityActual => "velocity_actual",
            OmegaFrom::Rest => "rest",
        }
    }
}

/// The state a move began in, as the prediction starts from it.
#[derive(Debug, Clone)]
pub struct MoveStart {
    /// θ of the move's first cycle, rad (as measured).
    pub theta: f64,
    /// ω there, rad/s.
    pub omega: f64,
    /// Where ω came from.
    pub omega_from: OmegaFrom,
    /// The torque commanded the cycle before, N·m (applied over the first period with
    /// `torque_apply = "next-sync"`).
    pub pending: f64,
    /// The law as it stood before the move's first cycle.
    pub law: Law,
    /// The law saw every cycle since its last reset.
    pub memory_exact: bool,
}

/// One cycle the services saw, as much of it as the start state needs.
#[derive(Debug, Clone, Copy)]
struct Past {
    k: u64,
    theta: f64,
    torque: f64,
}

/// A move's prediction.
#[derive(Debug, Clone)]
pub struct Prediction {
    /// The figures over the cycles the measurement has.
    pub metrics: Metrics,
    /// θ predicted, one per cycle of the move from its first (rad).
    pub theta: Vec<f64>,
    /// M predicted (N·m), as `theta`.
    pub torque: Vec<f64>,
}

/// One figure measured and predicted.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Figure {
    /// `e_max`, `e_mean`, `m_max` or `e_c`.
    pub name: &'static str,
    /// Its unit.
    pub unit: &'static str,
    /// Measured.
    pub measured: f64,
    /// Predicted.
    pub predicted: f64,
}

impl Figure {
    /// The four figures of `measured` against `predicted`.
    pub fn all(measured: &Metrics, predicted: &Metrics) -> [Figure; 4] {
        let f = |name, unit, m: f64, p: f64| Figure {
            name,
            unit,
            measured: m,
            predicted: p,
        };
        [
            f("e_max", "rad", measured.e_max, predicted.e_max),
            f("e_mean", "rad", measured.e_mean, predicted.e_mean),
            f("m_max", "N·m", measured.m_max, predicted.m_max),
            f("e_c", "N²·m²·s", measured.e_c, predicted.e_c),
        ]
    }

    /// (measured − predicted)/predicted, % (signed; ±∞ where the prediction is 0).
    pub fn relative_pct(&self) -> f64 {
        100.0 * (self.measured - self.predicted) / self.predicted.abs()
    }
}

/// Builds predictions and keeps the shadow of the loop's law.
#[derive(Debug, Clone)]
pub struct Predictor {
    spec: SimSpec,
    shadow: Law,
    exact: bool,
    last_k: Option<u64>,
    /// The last three cycles seen.
    past: VecDeque<Past>,
    e_floor: f64,
    m_floor: f64,
}

impl Predictor {
    /// The prediction of `config`'s axis: its `[plant]`, law, gains, period, memory, torque
    /// limit, torque timing and quantisation. Errors if the configuration has no `[plant]` (or
    /// no `[trajectory]`, which the daemon needs anyway).
    pub fn of_config(config: &Config) -> Result<Self, SimError> {
        let mut spec = SimSpec::as_driven(config)?;
        spec.plant = config.plant.ok_or(SimError::NoPlant)?;
        spec.real_world = RealWorld::default();
        let c = &spec.controller;
        let shadow = Law::of_controller(c, c.period, c.torque_limit)?;
        Ok(Self {
            shadow,
            exact: true,
            last_k: None,
            past: VecDeque::with_capacity(3),
            e_floor: E_FLOOR_COUNTS * units::rad_per_count(config.drive.counts_per_rev),
            m_floor: M_FLOOR_PER_MILLE / 1000.0 * config.drive.rated_torque,
            spec,
        })
    }

    /// The simulation the predictions run (trajectory and horizon unused).
    pub fn spec(&self) -> &SimSpec {
        &self.spec
    }

    /// The loop installed `tuning` (its `TuningApplied`): the shadow law takes it as the loop's
    /// did, at its next step.
    pub fn tuning_applied(&mut self, tuning: LiveTuning) {
        // The loop's law accepted them; the same check cannot refuse them here.
        let _ = self.shadow.retune(tuning.gains, &tuning.filter);
        self.spec.controller.gains = tuning.gains;
        self.spec.controller.filter = tuning.filter;
    }

    /// One cycle of the loop, in order (every cycle, in a move or not): the shadow law steps
    /// as the servo's does.
    pub fn observe(&mut self, s: &CycleSample) {
        if self.last_k.is_some_and(|k| s.k != k + 1) {
            self.exact = false;
        }
        self.last_k = Some(s.k);
        if matches!(s.state, ServoState::Fault { .. }) {
            // The servo resets its law on a fault and commands 0 until a fault reset.
            self.shadow.reset();
            self.exact = true;
        } else {
            self.shadow.step_limited(s.error, s.drive_limit);
        }
        if self.past.len() == 3 {
            self.past.pop_front();
        }
        self.past.push_back(Past {
            k: s.k,
            theta: s.position,
            torque: s.torque,
        });
    }

    /// The state a move whose first cycle is `first` begins in; call before [`Self::observe`]
    /// takes that cycle.
    pub fn start_of(&self, first: &CycleSample) -> MoveStart {
        let at = |k: u64| self.past.iter().rev().find(|p| p.k == k);
        let next_sync = self.spec.torque_apply == TorqueApply::NextSync;
        let before = first.k.checked_sub(1).and_then(at);
        let before2 = first.k.checked_sub(2).and_then(at);
        // The torque acting between the cycle before and the first: that cycle's own, or with
        // next-sync the one before it.
        let between = if next_sync {
            before2.map(|p| p.torque)
        } else {
            before.map(|p| p.torque)
        };
        let (omega, omega_from) = match (before, between) {
            (Some(b), Some(m)) => (
                self.speed_after(first.position - b.theta, m),
                OmegaFrom::Positions,
            ),
            _ if first.velocity_actual.is_finite() => {
                (first.velocity_actual, OmegaFrom::VelocityActual)
            }
            _ => (0.0, OmegaFrom::Rest),
        };
        MoveStart {
            theta: first.position,
            omega,
            omega_from,
            pending: before.map_or(0.0, |p| p.torque),
            law: self.shadow.clone(),
            memory_exact: self.exact,
        }
    }

    /// ω at the end of one period over which the position changed by `dtheta` under torque
    /// `torque`, on the model's exact ZOH step (θ⁺ − θ = a·ω + b·M, ω⁺ = φ·ω + c·M).
    fn speed_after(&self, dtheta: f64, torque: f64) -> f64 {
        let zoh = self.spec.plant.zoh(self.spec.controller.period);
        let unit = zoh.apply(
            PlantState {
                position: 0.0,
                speed: 1.0,
            },
            0.0,
        );
        let forced = zoh.apply(PlantState::default(), torque);
        let omega_before = (dtheta - forced.position) / unit.position;
        unit.speed * omega_before + forced.speed
    }

    /// The prediction of a move begun in `start` that followed `reference` (θ_ref of each cycle
    /// from its first); `measured[i]` false where cycle i's sample was lost (left out of the
    /// figures).
    pub fn predict(
        &self,
        start: &MoveStart,
        reference: &[f64],
        measured: &[bool],
    ) -> Result<Prediction, SimError> {
        let run = sim::simulate_from(
            &self.spec,
            start.law.clone(),
            Start {
                state: PlantState {
                    position: start.theta,
                    speed: start.omega,
                },
                pending: start.pending,
            },
            reference,
            true,
        )?;
        let mut acc = MetricsAccumulator::new(self.spec.controller.period);
        for (s, _) in run
            .trace
            .iter()
            .zip(measured.iter().chain(std::iter::repeat(&true)))
            .filter(|(_, m)| **m)
        {
            acc.add(s.error, s.torque);
        }
        Ok(Prediction {
            metrics: acc.metrics(),
            theta: run.trace.iter().map(|s| s.theta).collect(),
            torque: run.trace.iter().map(|s| s.torque).collect(),
        })
    }

    /// The deviation of `measured` from `predicted`, % (module documentation).
    pub fn deviation_pct(&self, measured: &Metrics, predicted: &Metrics) -> f64 {
        let rel = |m: f64, p: f64, floor: f64| (m - p).abs() / p.abs().max(floor);
        100.0
            * rel(measured.e_max, predicted.e_max, self.e_floor).max(rel(
                measured.m_max,
                predicted.m_max,
                self.m_floor,
            ))
    }
}

/// The axis left its model: [`DRIFT_MOVES`] (or a multiple) moves in a row beyond the limit.
#[derive(Debug, Clone, PartialEq)]
pub struct DriftEvent {
    /// The moves of the streak so far, oldest first (the last [`DRIFT_MOVES`]).
    pub moves: Vec<u64>,
    /// Their deviations, %, in the same order.
    pub deviations_pct: Vec<f64>,
    /// The limit, %.
    pub limit_pct: f64,
    /// The last move's figures, measured against predicted.
    pub figures: [Figure; 4],
}

impl std::fmt::Display for DriftEvent {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let moves: Vec<String> = self
            .moves
            .iter()
            .zip(&self.deviations_pct)
            .map(|(m, d)| format!("{m} ({d:.1} %)"))
            .collect();
        write!(
            f,
            "{} moves in a row deviate from their prediction beyond {} % (moves {}); last move: ",
            self.moves.len(),
            self.limit_pct,
            moves.join(", ")
        )?;
        for (i, x) in self.figures.iter().enumerate() {
            let sep = if i == 0 { "" } else { ", " };
            write!(
                f,
                "{sep}{} {:.4e} {} measured vs {:.4e} predicted ({:+.1} %)",
                x.name,
                x.measured,
                x.unit,
                x.predicted,
                x.relative_pct()
            )?;
        }
        write!(
            f,
            ": the axis no longer matches its model, re-identify (`fracaxis ctl identify`)"
        )
    }
}

/// Counts moves in a row beyond `[daemon].model_drift_pct`.
#[derive(Debug, Clone)]
pub struct DriftWatch {
    limit_pct: f64,
    streak: Vec<(u64, f64)>,
}

impl DriftWatch {
    /// Warn beyond `limit_pct` %.
    pub fn new(limit_pct: f64) -> Self {
        Self {
            limit_pct,
            streak: Vec::new(),
        }
    }

    /// Move `id` deviated by `deviation_pct` with these figures; the event on the
    /// [`DRIFT_MOVES`]th move in a row beyond the limit (and every [`DRIFT_MOVES`]th after).
    pub fn observe(
        &mut self,
        id: u64,
        deviation_pct: f64,
        figures: [Figure; 4],
    ) -> Option<DriftEvent> {
        if deviation_pct.is_nan() || deviation_pct <= self.limit_pct {
            self.streak.clear();
            return None;
        }
        self.streak.push((id, deviation_pct));
        if self.streak.len() % DRIFT_MOVES as usize != 0 {
            return None;
        }
        let last = &self.streak[self.streak.len() - DRIFT_MOVES as usize..];
        Some(DriftEvent {
            moves: last.iter().map(|(m, _)| *m).collect(),
            deviations_pct: last.iter().map(|(_, d)| *d).collect(),
            limit_pct: self.limit_pct,
            figures,
        })
    }

    /// Moves in a row beyond the limit so far.
    pub fn streak(&self) -> usize {
        self.streak.len()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn figures(m: f64, p: f64) -> [Figure; 4] {
        Figure::all(
            &Metrics {
                e_max: m,
                e_mean: m,
                m_max: m,
                e_c: m,
            },
            &Metrics {
                e_max: p,
                e_mean: p,
                m_max: p,
                e_c: p,
            },
        )
    }

    #[test]
    fn the_third_move_in_a_row_beyond_the_limit_warns_and_a_good_one_resets() {
        let mut w = DriftWatch::new(20.0);
        assert!(w.observe(1, 25.0, figures(1.25, 1.0)).is_none());
        assert!(w.observe(2, 30.0, figures(1.3, 1.0)).is_none());
        // A move within the limit breaks the streak (20 % exactly is within).
        assert!(w.observe(3, 20.0, figures(1.2, 1.0)).is_none());
        assert!(w.observe(4, 21.0, figures(1.21, 1.0)).is_none());
        assert!(w.observe(5, 40.0, figures(1.4, 1.0)).is_none());
        let e = w.observe(6, 50.0, figures(1.5, 1.0)).unwrap();
        assert_eq!(e.moves, vec![4, 5, 6]);
        assert_eq!(e.deviations_pct, vec![21.0, 40.0, 50.0]);
        let text = e.to_string();
        assert!(text.contains("m_max 1.5000e0 N·m measured vs 1.0000e0 predicted (+50.0 %)"));
        assert!(text.ends_with("re-identify (`fracaxis ctl identify`)"));
        assert!(w.observe(7, 50.0, figures(1.5, 1.0)).is_none());
        assert!(w.observe(8, 50.0, figures(1.5, 1.0)).is_none());
        assert_eq!(
            w.observe(9, 50.0, figures(1.5, 1.0)).unwrap().moves,
            [7, 8, 9]
        );
    }

    #[test]
    fn the_deviation_is_the_larger_of_e_max_and_m_max_over_their_floors() {
        let c = crate::config::Config::load(
            &std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("config/pid.toml"),
        )
        .unwrap();
        let p = Predictor::of_config(&c).unwrap();
        let m = |e, t| Metrics {
            e_max: e,
            e_mean: 0.0,
            m_max: t,
            e_c: 0.0,
        };
        // e_max 10 % off, m_max 30 % off: 30 %.
        let d = p.deviation_pct(&m(1.1e-2, 1.3), &m(1.0e-2, 1.0));
        assert!((d - 30.0).abs() < 1e-9, "{d}");
        // A prediction below the floor: relative to the floor (10 counts of 2²⁰ per turn).
        let floor = 10.0 * std::f64::consts::TAU / 1048576.0;
        let d = p.deviation_pct(&m(floor, 1.0), &m(0.0, 1.0));
        assert!((d - 100.0).abs() < 1e-9, "{d}");
    }
}
