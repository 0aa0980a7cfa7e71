//! The per-step rules of the three control laws, written once: the backward difference, the sum
//! of the terms, the conditional integration (anti-windup), the torque limit and the bumpless
//! re-seeding of the integral. [`Law::step`](super::Law::step) applies them to one law,
//! `sim::lanes_loop` to each of its lanes (one call per lane; inlined, the lanes' arrays stay as
//! they are), so a change of rule is made here and both follow it.
//!
//! The rules are stated in the module documentation of [`super::law`]. Every law has one shape
//! here, `M = kp e + Q + kd D¹e + kfi D^{−a}e + kfd D^{b}e` with `Q = Σ ki T_s e_j`: a PID is the
//! shape with no fractional gains, PI^λD^μ the one with no `ki`, `kd`.
//!
//! What this module must not do: hold state (the histories, `Q` and the fractional outputs
//! belong to the caller), compute a Grünwald–Letnikov sum (the caller's layout decides how:
//! [`super::gl`]'s ring buffers for a law, lane-major histories for the batch; both use
//! [`super::gl`]'s weights), allocate, or branch on the kind of law. Reordering an operation
//! changes results in the last bits: the tests that compare the batch with the law (to 1e-9) and
//! the law with the discretisation written out by hand (to 1e-11) say whether that is still
//! right.

use super::gains::Gains;

/// The gains of any law in the shape every law shares, per sample: `ki_ts = K_i·T_s`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct Coefs {
    pub kp: f64,
    pub ki_ts: f64,
    pub kd: f64,
    pub kfi: f64,
    pub kfd: f64,
}

impl Coefs {
    /// `g` at sampling period `period`, s.
    pub(crate) fn of(g: &Gains, period: f64) -> Self {
        let (kp, ki, kd, kfi, kfd) = match *g {
            Gains::Pid(g) => (g.kp, g.ki, g.kd, 0.0, 0.0),
            Gains::PiLambdaDMu(g) => (g.kp, 0.0, 0.0, g.kfi, g.kfd),
            Gains::Piidd(g) => (g.kp, g.ki, g.kd, g.khi, g.khd),
        };
        Self {
            kp,
            ki_ts: ki * period,
            kd,
            kfi,
            kfd,
        }
    }
}

/// The orders `(a, b)` of the fractional terms `D^{−a}`, `D^{b}`, if the law has them.
pub(crate) fn orders(g: &Gains) -> Option<(f64, f64)> {
    match *g {
        Gains::Pid(_) => None,
        Gains::PiLambdaDMu(g) => Some((g.lambda, g.mu)),
        Gains::Piidd(_) => Some((0.5, 0.5)),
    }
}

/// What one step's torque is made of.
#[derive(Debug, Clone, Copy)]
pub(crate) struct Terms {
    /// The error `e_k`, rad.
    pub e: f64,
    /// Its backward difference, [`difference`].
    pub d1: f64,
    /// The fractional derivative's output with `e_k` taken.
    pub fd: f64,
    /// `Q` before this step, N·m.
    pub q: f64,
    /// The fractional integral's last committed output.
    pub fi_out: f64,
    /// Its output if it takes `e_k`.
    pub fi_next: f64,
}

/// What one step decided.
#[derive(Debug, Clone, Copy)]
pub(crate) struct Outcome {
    /// The torque before the limit, N·m.
    pub u: f64,
    /// The torque after the limit, N·m.
    pub torque: f64,
    /// Whether the integrators took the sample (false: they hold, the fractional integral's
    /// history must not take `e_k`).
    pub take: bool,
    /// `Q` after the step.
    pub q: f64,
    /// The fractional integral's committed output after the step.
    pub fi_out: f64,
}

/// The derivative `(e_k − e_{k−1})/T_s`.
#[inline(always)]
pub(crate) fn difference(e: f64, e_prev: f64, period: f64) -> f64 {
    (e - e_prev) / period
}

/// The sum of the terms with the integrators as they are (not updated by `e_k`).
#[inline(always)]
pub(crate) fn held(c: &Coefs, t: &Terms) -> f64 {
    c.kp * t.e + c.kd * t.d1 + c.kfd * t.fd + t.q + c.kfi * t.fi_out
}

/// Whether the integrators must hold: the tentative torque `u` is beyond a limit — the law's own
/// (`limit`, when set) or one the drive reports it is clamping at (`external`, CiA 402
/// statusword bit 11) — and `delta`, the change integrating makes, pushes it further out.
#[inline(always)]
pub(crate) fn must_hold(limit: Option<f64>, external: bool, u: f64, delta: f64) -> bool {
    let beyond = external
        || match limit {
            Some(l) => u.abs() > l,
            None => false,
        };
    beyond && delta * u > 0.0
}

/// `u` clipped to `±limit`.
#[inline(always)]
pub(crate) fn clip(limit: Option<f64>, u: f64) -> f64 {
    match limit {
        Some(l) => u.clamp(-l, l),
        None => u,
    }
}

/// One step: the terms summed with the integrators updated by `e_k`, the conditional
/// integration, the limit.
#[inline(always)]
pub(crate) fn step(c: &Coefs, limit: Option<f64>, t: &Terms) -> Outcome {
    step_limited(c, limit, false, t)
}

/// [`step`] where `external` says a limit outside the law (the drive's internal limit,
/// statusword bit 11) clamps the torque: the integrators hold as they do at the law's own limit
/// whenever integrating would push the torque further the way it already points.
#[inline(always)]
pub(crate) fn step_limited(c: &Coefs, limit: Option<f64>, external: bool, t: &Terms) -> Outcome {
    let increment = c.ki_ts * t.e;
    let held = held(c, t);
    let delta = increment + c.kfi * (t.fi_next - t.fi_out);
    let tentative = held + delta;
    let take = !must_hold(limit, external, tentative, delta);
    let u = if take { tentative } else { held };
    Outcome {
        u,
        torque: clip(limit, u),
        take,
        q: if take { t.q + increment } else { t.q },
        fi_out: if take { t.fi_next } else { t.fi_out },
    }
}

/// [`step_limited`] with a filter between the terms and the limit whose output this step is
/// `g·u + c` ([`super::filter::Filter::peek`]): the hold is judged on the filtered torque (beyond
/// the limit, and integrating pushes it further: `g·Δ·v > 0`), and the limit clips the filtered
/// torque. `Outcome::u` is the law's torque before the filter (what the filter must take);
/// the second value returned is the filtered torque before the limit. With `(g, c) = (1, 0)`
/// it is [`step_limited`] to the bit.
#[inline(always)]
pub(crate) fn step_through(
    c: &Coefs,
    limit: Option<f64>,
    external: bool,
    t: &Terms,
    (g, off): (f64, f64),
) -> (Outcome, f64) {
    let increment = c.ki_ts * t.e;
    let held = held(c, t);
    let delta = increment + c.kfi * (t.fi_next - t.fi_out);
    let tentative = held + delta;
    let v = g * tentative + off;
    let take = !must_hold(limit, external, v, g * delta);
    let u = if take { tentative } else { held };
    let filtered = if take { v } else { g * held + off };
    (
        Outcome {
            u,
            torque: clip(limit, filtered),
            take,
            q: if take { t.q + increment } else { t.q },
            fi_out: if take { t.fi_next } else { t.fi_out },
        },
        filtered,
    )
}

/// The `Q` with which the coefficients `c` give the pre-limit torque `u` from the state `t`
/// (its `q` ignored): a bumpless change of gains.
#[inline(always)]
pub(crate) fn reseed(c: &Coefs, u: f64, t: &Terms) -> f64 {
    u - held(c, &Terms { q: 0.0, ..*t })
}
