//! The three control laws as discrete-time steps: error (rad) in, torque (N·m) out, with a torque
//! limit, anti-windup and bumpless gain changes.
//!
//! # Discretisation (DESIGN.md)
//!
//! At instant k the law has seen `e_0 … e_k` (with `e_{−1} = 0` and earlier samples 0):
//! - integral `T_s·Σ_{j≤k} e_j` (full memory, a running sum);
//! - derivative `(e_k − e_{k−1})/T_s`;
//! - each fractional term `T_s^{−α}·Σ_{j<memory} w_j e_{k−j}` ([`Differintegrator`]); PI^λD^μ uses
//!   it for both `D^{−λ}` and `D^{μ}`, PII^½DD^½ for `D^{−½}` and `D^{½}`.
//!
//! The integer integral is kept in torque units, `Q = Σ K_i T_s e_j` (integration after the gain),
//! which is what makes gain changes bumpless (below).
//!
//! # Anti-windup: conditional integration
//!
//! The *integrating* terms are the running integral `Q` and the fractional integral (`D^{−½}` or
//! `D^{−λ}`). Each step first computes the torque `u` with them updated by `e_k`; call `Δ` the
//! change that update makes to the torque, `Δ = K_i T_s e_k + K_fi (y⁺ − y)` where `y` is the
//! fractional integral's last committed output and `y⁺` its output with `e_k` taken. If a torque
//! limit `L` is set, `|u| > L` and `Δ·u > 0` (integrating would push the torque further beyond
//! the limit), the integrators **hold**: `Q` is not incremented, and the fractional integral does
//! not take the sample at all — its history is frozen, so its output stays exactly `y`, and when
//! it resumes the frozen history simply continues. The torque is then `u − Δ`, clipped to `±L`.
//! Feeding the half-integral zeros instead would make it leak to 0 within `memory` steps, and
//! feeding it the sample that keeps its output constant is an IIR recursion whose poles lie on or
//! inside the unit circle (Eneström–Kakeya), so it can ring; freezing has neither problem.
//! Derivative terms always advance. The same hold applies when the drive reports that it clamps
//! the torque itself (CiA 402 statusword bit 11, internal limit active): [`Law::step_limited`]
//! with `external_limit` holds the integrators whenever `Δ·u > 0`, whatever `L`.
//!
//! # Bumpless gain changes
//!
//! [`Law::set_gains`] takes effect at the next [`Law::step`]. That step's torque is computed with
//! the old gains (it equals exactly what the old law would have given for that error, limit and
//! anti-windup included); then the new gains are installed and `Q` is re-seeded so that the new
//! law, applied to the same state, gives that same pre-limit torque:
//! `Q_new = u_old − (new gains × the current non-integral and fractional terms)`. From the step
//! after, the new law runs from that state, so the torque moves on continuously. A changed λ or μ
//! rewrites that operator's weights in place at the switch (one pass over the memory, and the
//! tail's sums for a split one); the error history is kept. For PI^λD^μ, which has
//! no integer integrator, `Q` is a constant transfer offset (0 until the first gain change); a
//! law whose new `K_i` is 0 keeps the re-seeded `Q` likewise. [`Law::reset`] clears it.
//! Changing the kind of law (say PID → PII^½DD^½) is refused with [`LawError::KindChange`]:
//! the fractional histories a new kind would need do not exist; build a new [`Law`] instead.
//!
//! # The torque filter
//!
//! [`Law::with_filter`] puts `[controller.filter]`'s notches and low-pass ([`super::filter`])
//! between the sum of the terms `u` and the limit: the limit clips the filtered torque, and the
//! conditional integration above judges the filtered torque — the filter's output this step is
//! affine in `u`, `v = g·u + c`, so the hold rule reads `|v| > L` and `g·Δ·v > 0`, and the filter
//! then takes the `u` chosen (`u` or `u − Δ`). A gain change re-seeds `Q` on `u`, before the
//! filter, so the filter's input stays continuous too. Without a filter `(g, c) = (1, 0)` and
//! every rule above is unchanged to the bit.
//!
//! [`Law::set_filter`] changes the filter live, as a gain change does: the next step's torque is
//! the old filter's, and at its end the new filter takes over settled at the torque the old one
//! last gave (its state that of a constant input held there for ever,
//! [`super::filter::Filter::settle`]). Notches and the low-pass pass DC unchanged, so the new
//! filter's first output is exactly `v + g·(u − v)`, where `v` is that torque, `u` the step's
//! unfiltered torque and `g` the product of the sections' first coefficients (the `g` above):
//! `u − v`, what the old filter was holding back, is all that steps, scaled by `g` (close to 1
//! for narrow notches, small for a low-pass).
//!
//! # What a step must never do
//!
//! Allocate, lock, log, block or panic. Only [`Law::new`] allocates: it makes every table any
//! gain set of the law's kind can need at its memory (the weight tables are rewritten in place
//! when an order changes). [`Law::set_gains`] only validates and stores the gains, and
//! [`Law::set_filter`] computes a filter's coefficients into fixed arrays, so they cannot
//! allocate either; `step`, `set_gains`, `set_filter` and `reset` read and write buffers made by
//! `new` (`tests/alloc_free.rs` and `tests/set_gains_alloc_free.rs` count allocations).
//!
//! The rules of a step (difference, sum of the terms, conditional integration, limit, re-seeding)
//! are in the private module `control::rules`, shared with the batched simulation.

use thiserror::Error;

use super::filter::{Filter, FilterError, FilterSpec};
use super::gains::Gains;
use super::gl::{Differintegrator, GlError};
use super::rules::{self, orders, Coefs, Terms};

/// Why a law cannot be built or its gains changed.
#[derive(Debug, Error, Clone, PartialEq)]
pub enum LawError {
    /// The period, memory or an order was refused by the differintegrator.
    #[error(transparent)]
    Gl(#[from] GlError),
    /// The sampling period is not positive and finite.
    #[error("the sampling period must be positive and finite, got {0} s")]
    Period(f64),
    /// A gain or order is not finite, or an order is not positive.
    #[error("gain {name} = {value} is not allowed: {why}")]
    Gain {
        /// kp, ki, …, lambda, mu
        name: &'static str,
        /// the value given
        value: f64,
        /// what it must be
        why: &'static str,
    },
    /// The torque limit is not positive and finite.
    #[error("the torque limit must be positive and finite, got {0} N·m")]
    TorqueLimit(f64),
    /// The torque filter cannot be built at the law's period.
    #[error("[controller.filter]: {0}")]
    Filter(#[from] FilterError),
    /// `set_gains` was asked to change the kind of law.
    #[error("cannot change the law from {from} to {to} while running: build a new law instead")]
    KindChange {
        /// the running law
        from: &'static str,
        /// the law asked for
        to: &'static str,
    },
}

fn validate(g: &Gains) -> Result<(), LawError> {
    for (name, value) in g.named() {
        if !value.is_finite() {
            return Err(LawError::Gain {
                name,
                value,
                why: "it must be finite",
            });
        }
    }
    if let Gains::PiLambdaDMu(p) = g {
        for (name, value) in [("lambda", p.lambda), ("mu", p.mu)] {
            if value <= 0.0 {
                return Err(LawError::Gain {
                    name,
                    value,
                    why: "a fractional order must be positive",
                });
            }
        }
    }
    Ok(())
}

/// A running control law. See the module documentation for the exact rules.
#[derive(Debug, Clone)]
pub struct Law {
    gains: Gains,
    /// `gains` in the shape every law shares (kept with them by `install`).
    coefs: Coefs,
    period: f64,
    memory: usize,
    limit: Option<f64>,
    e_prev: f64,
    /// Q, the integer integral in torque units, N·m.
    integral: f64,
    /// D^{−½} or D^{−λ}.
    frac_int: Option<Differintegrator>,
    /// Its output at the last step it took a sample.
    frac_int_out: f64,
    /// Steps before the fractional integral's window again holds the same samples as the
    /// derivative's (set to `memory` when the integral holds, counted down as it takes samples);
    /// at 0 one pass over the derivative's history gives both terms.
    int_lag: usize,
    /// D^{½} or D^{μ}.
    frac_der: Option<Differintegrator>,
    saturated: bool,
    /// The last step's torque before the limit (`u`), N·m.
    demand: f64,
    /// Gains to install at the next step.
    pending: Option<Gains>,
    /// A torque filter to install at the next step ([`Law::set_filter`]).
    pending_filter: Option<Filter>,
    /// The torque filter between the terms and the limit (the identity unless
    /// [`Law::with_filter`]).
    filter: Filter,
}

impl Law {
    /// A law with `gains`, sampling period `period` (s), `memory` taps per fractional term
    /// (1 ..= 65536, checked for every law) and an optional symmetric torque limit (N·m).
    pub fn new(
        gains: Gains,
        period: f64,
        memory: usize,
        torque_limit: Option<f64>,
    ) -> Result<Law, LawError> {
        if !(period.is_finite() && period > 0.0) {
            return Err(LawError::Period(period));
        }
        if let Some(l) = torque_limit {
            if !(l.is_finite() && l > 0.0) {
                return Err(LawError::TorqueLimit(l));
            }
        }
        validate(&gains)?;
        // Checks memory for every law, PID included, so a configuration error shows either way.
        Differintegrator::new(0.0, period, memory)?;
        let (frac_int, frac_der) = match orders(&gains) {
            None => (None, None),
            Some((a, b)) => (
                Some(Differintegrator::new(-a, period, memory)?),
                Some(Differintegrator::new(b, period, memory)?),
            ),
        };
        Ok(Law {
            gains,
            coefs: Coefs::of(&gains, period),
            period,
            memory,
            limit: torque_limit,
            e_prev: 0.0,
            integral: 0.0,
            frac_int,
            frac_int_out: 0.0,
            int_lag: 0,
            frac_der,
            saturated: false,
            demand: 0.0,
            pending: None,
            pending_filter: None,
            filter: Filter::identity(),
        })
    }

    /// This law with the torque filter `spec` (`[controller.filter]`) between its terms and its
    /// limit, discretised at the law's period ([`super::filter`]). Allocates nothing: the
    /// filter's sections are fixed arrays.
    pub fn with_filter(mut self, spec: &FilterSpec) -> Result<Law, LawError> {
        self.filter = Filter::new(spec, self.period)?;
        Ok(self)
    }

    /// The law of a validated `[controller]`: its gains, memory and filter, at sampling period
    /// `period` with torque limit `torque_limit`.
    pub fn of_controller(
        c: &crate::config::ControllerConfig,
        period: f64,
        torque_limit: Option<f64>,
    ) -> Result<Law, LawError> {
        Law::new(c.gains, period, c.memory, torque_limit)?.with_filter(&c.filter)
    }

    /// Take the error `e_k` (rad) and return the torque `M_k` (N·m), after the limit.
    #[inline]
    pub fn step(&mut self, error: f64) -> f64 {
        self.step_limited(error, false)
    }

    /// [`Law::step`] told whether a limit outside the law clamps the torque: with
    /// `external_limit` (the drive reports statusword bit 11, internal limit active) the
    /// integrators hold exactly as at the law's own limit — `Q` is not incremented and the
    /// fractional integral does not take `e_k` — whenever integrating would push the torque
    /// further the way it points (`Δ·u > 0`, module documentation); derivative terms advance.
    /// [`Law::saturated`] reports the law's own limit only.
    #[inline]
    pub fn step_limited(&mut self, error: f64, external_limit: bool) -> f64 {
        let e = error;
        let d1 = rules::difference(e, self.e_prev, self.period);
        self.int_lag = self.int_lag.saturating_sub(1);
        let (fd, fi_next) = match (&mut self.frac_der, &mut self.frac_int) {
            (Some(d), Some(i)) => d.step_and_peek(e, i, self.int_lag == 0),
            _ => (0.0, 0.0),
        };
        let t = Terms {
            e,
            d1,
            fd,
            q: self.integral,
            fi_out: self.frac_int_out,
            fi_next,
        };
        let (o, filtered) = rules::step_through(
            &self.coefs,
            self.limit,
            external_limit,
            &t,
            self.filter.peek(),
        );
        self.filter.step(o.u);
        if o.take {
            if let Some(d) = &mut self.frac_int {
                d.push(e);
            }
        } else {
            self.int_lag = self.memory;
        }
        self.integral = o.q;
        self.frac_int_out = o.fi_out;
        if let Some(new) = self.pending.take() {
            let fd = if self.install(new) {
                self.frac_der.as_ref().map_or(fd, Differintegrator::output)
            } else {
                fd
            };
            let t = Terms {
                fd,
                fi_out: self.frac_int_out,
                ..t
            };
            self.integral = rules::reseed(&self.coefs, o.u, &t);
        }
        if let Some(mut f) = self.pending_filter.take() {
            f.settle(filtered);
            self.filter = f;
        }
        self.e_prev = e;
        self.saturated = o.torque != filtered;
        self.demand = filtered;
        o.torque
    }

    /// Make `new` the running gains. A changed order rewrites that operator's weights in place
    /// (its history kept); a changed integral order refreshes the fractional integral's committed
    /// output under the new weights. Returns whether the derivative's order changed. Never
    /// allocates: the operators' tables were all made by [`Law::new`].
    fn install(&mut self, new: Gains) -> bool {
        let (old_orders, new_orders) = (orders(&self.gains), orders(&new));
        self.gains = new;
        self.coefs = Coefs::of(&new, self.period);
        let (Some((a0, b0)), Some((a1, b1))) = (old_orders, new_orders) else {
            return false;
        };
        // The orders were validated by `set_gains` (finite), so `set_order` cannot refuse them.
        if a0 != a1 {
            if let Some(d) = &mut self.frac_int {
                if d.set_order(-a1).is_ok() {
                    self.frac_int_out = d.output();
                }
            }
        }
        if b0 != b1 {
            if let Some(d) = &mut self.frac_der {
                return d.set_order(b1).is_ok();
            }
        }
        false
    }

    /// Change the gains bumplessly (module documentation): the change takes effect at the next
    /// step, whose torque is what the old gains give. The kind of law cannot change. Only checks
    /// and stores the gains: never allocates or frees, so the real-time loop may call it.
    pub fn set_gains(&mut self, gains: Gains) -> Result<(), LawError> {
        if std::mem::discriminant(&gains) != std::mem::discriminant(&self.gains) {
            return Err(LawError::KindChange {
                from: self.gains.law_name(),
                to: gains.law_name(),
            });
        }
        validate(&gains)?;
        self.pending = Some(gains);
        Ok(())
    }

    /// Change the torque filter bumplessly (module documentation): `spec` discretised at the
    /// law's period, in force from the step after the next, the next step's torque being what
    /// the old filter gives. Builds the filter's fixed arrays in place (arithmetic only): never
    /// allocates or frees, so the real-time loop may call it.
    pub fn set_filter(&mut self, spec: &FilterSpec) -> Result<(), LawError> {
        self.pending_filter = Some(Filter::new(spec, self.period)?);
        Ok(())
    }

    /// [`Law::set_gains`] and [`Law::set_filter`] together, both or neither: a refused filter
    /// leaves the gains as they were, and refused gains the filter.
    pub fn retune(&mut self, gains: Gains, filter: &FilterSpec) -> Result<(), LawError> {
        let f = Filter::new(filter, self.period)?;
        self.set_gains(gains)?;
        self.pending_filter = Some(f);
        Ok(())
    }

    /// Forget all history (errors, integrals, transfer offset) as if newly built with the latest
    /// gains and filter given. Never allocates or frees.
    pub fn reset(&mut self) {
        if let Some(new) = self.pending.take() {
            self.install(new);
        }
        if let Some(f) = self.pending_filter.take() {
            self.filter = f;
        }
        self.e_prev = 0.0;
        self.integral = 0.0;
        self.frac_int_out = 0.0;
        self.int_lag = 0;
        self.saturated = false;
        self.demand = 0.0;
        self.filter.reset();
        for d in [&mut self.frac_int, &mut self.frac_der]
            .into_iter()
            .flatten()
        {
            d.reset();
        }
    }

    /// The latest gains given (a change made by `set_gains` shows here at once, although it takes
    /// effect at the next step).
    pub fn gains(&self) -> Gains {
        self.pending.unwrap_or(self.gains)
    }

    /// The last step's torque before the law's limit, N·m (what the terms asked for, through the
    /// torque filter if there is one; equal to the returned torque unless [`Law::saturated`]).
    pub fn demand(&self) -> f64 {
        self.demand
    }

    /// Whether the last step's torque was clipped by the limit.
    pub fn saturated(&self) -> bool {
        self.saturated
    }

    /// The sampling period, s.
    pub fn period(&self) -> f64 {
        self.period
    }

    /// Taps per fractional term.
    pub fn memory(&self) -> usize {
        self.memory
    }

    /// The torque limit, N·m, if any.
    pub fn torque_limit(&self) -> Option<f64> {
        self.limit
    }

    /// The torque filter between the terms and the limit.
    pub fn filter(&self) -> &Filter {
        &self.filter
    }
}
