//! The closed loop as it runs: the sampled law on the zero-order-hold plant, with the drive's
//! torque timing — its poles and its discrete frequency response.
//!
//! This is the loop that [`crate::sim`] simulates and the daemon closes over CAN, written as a
//! transfer function in `x = z⁻¹` (one period of delay):
//! - the law, as [`super::Law`] steps it (module doc there): `C(x) = K_p + K_d(1 − x)/T_s +
//!   Σ_{j<memory} f_j x^j + K_i T_s/(1 − x)`, where `f_j = K_fi T_s^λ w_j^{(−λ)} + K_fd T_s^{−μ}
//!   w_j^{(μ)}` are the fractional terms' Grünwald–Letnikov taps (none for a PID);
//! - the plant's exact ZOH step ([`crate::plant::ZohStep`]): `G(x) = x (g₁ + g₂ x) / ((1 − x)(1 − φ x))`
//!   with `φ = e^{−B T_s/J}`; with `[plant]`'s transport delay or compliant load
//!   ([`SampledLoop::with_dynamics`]) the exact ZOH transfer function `N_G/D_G` of
//!   [`crate::plant::dynamics::DiscretePlant`] instead (the rigid loop's figures unchanged);
//! - the torque filter after the law (`[controller.filter]`, [`super::filter`]): `F(x) = N_F/D_F`,
//!   a product of biquads, so the controller is `C(x)·F(x)`;
//! - `[drive].torque_apply`: on receipt (the torque computed at instant k acts from k) or at the
//!   next SYNC (`x^1`, one more period).
//!
//! `L(x) = C(x) G(x) x^d`; the closed-loop poles are the zeros of `P(z) = z^n Q(1/z)` where
//! `Q(x) = D_C D_G + x^d N_G N_C` (numerators and denominators of C and G). The torque limit is
//! not part of this linear loop (it can only turn an unstable loop into a limit cycle).
//!
//! # Exact at long memories, in O(n log n)
//!
//! With 4096 taps `P` has degree ≈ 4100 and its roots cluster near the unit circle: computing them
//! is ill-conditioned. Counting them is not: the number of roots outside a circle of radius r is
//! a winding number of `Q` (argument principle), computed from values of the polynomial on a
//! circle of radius ≤ 1, never from its roots. The values and their slopes come from two FFTs of
//! the coefficients; every phase step between neighbouring points is certified by a bound on the
//! polynomial's second derivative, and halved (Horner) where the bound does not yet exclude the
//! origin, so no encirclement can hide between grid points ([`count_inside`]). The verdict and
//! M_s cost O(n log n): 65 536 taps in a fraction of a second (BENCHMARKS.md). The spectral
//! radius is found by bisection on r over that count, about 40 counts: it is computed up to
//! [`SPECTRAL_RADIUS_MAX_TAPS`] and reported as not computed above. `tests/sampled_loop.rs` and
//! `tests/sampled_fast.rs` check the count against roots found directly (short memories), the
//! closed form of a P-only loop (Jury), and direct simulations of the loop's impulse
//! response (memories up to 4096 taps).
//!
//! The margins come from `L(e^{jωT_s})` on `0 < ω ≤ π/T_s` (the fractional taps' sum on the
//! uniform part of the grid by one FFT): gain crossover(s) and the phase
//! margin at each, phase crossovers and the gain margin, the delay margin (in periods) and
//! `M_s = max |1/(1 + L)|`. Margins are defined for a stable loop; for an unstable one they
//! are computed but mean nothing (callers say so).
//!
//! Pure computation: allocates while it builds and analyses, never used in the real-time step.

use std::f64::consts::PI;

use num_complex::Complex64;
use std::cell::RefCell;
use std::sync::Arc;

use rustfft::{Fft, FftPlanner};
use serde::Serialize;
use thiserror::Error;

use super::loop_input::LoopInputError;
use super::numeric::{bisect, golden_argmax};

use super::filter::{Filter, FilterError, FilterSpec};
use super::gains::Gains;
use super::gl::gl_weights;
use crate::config::TorqueApply;
use crate::plant::dynamics::{DiscretePlant, PlantDynamics};
use crate::plant::{Plant, PlantState};

/// Why the sampled loop cannot be analysed.
#[derive(Debug, Error, Clone, PartialEq)]
pub enum SampledError {
    /// The plant or a gain is not usable.
    #[error(transparent)]
    Input(#[from] LoopInputError),
    /// The period is not positive and finite, or the memory is 0.
    #[error("the loop needs a period > 0 and a memory ≥ 1 tap (got {period} s, {memory} taps)")]
    Timing {
        /// Ts
        period: f64,
        /// taps
        memory: usize,
    },
    /// The torque filter cannot be built at the loop's period.
    #[error("[controller.filter]: {0}")]
    Filter(#[from] FilterError),
    /// The configuration has no `[plant]`.
    #[error(
        "the sampled loop needs a [plant] table (inertia, damping); this configuration has none"
    )]
    NoPlant,
    /// The plant's transport delay is not in `[0, T_s)`.
    #[error("the plant's transport delay must lie in [0, T_s = {period} s), got {delay} s")]
    Delay {
        /// δ, s.
        delay: f64,
        /// T_s, s.
        period: f64,
    },
}

/// The longest memory (taps per fractional term) for which [`SampledLoop::report`] computes the
/// spectral radius: about 40 pole counts of O(n log n) each (the quick count, whose refinements
/// grow near the clustered poles of long memories; BENCHMARKS.md §10). The verdict and the margins are computed at every memory.
pub const SPECTRAL_RADIUS_MAX_TAPS: usize = 1024;

/// The sampled loop's verdict and figures (module documentation).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct SampledReport {
    /// Every closed-loop pole strictly inside the unit circle.
    pub stable: bool,
    /// The largest modulus of the closed-loop poles (≥ 1: not stable), computed (by bisection
    /// over pole counts) only while the loop has at most [`SPECTRAL_RADIUS_MAX_TAPS`] taps; `None`
    /// (JSON `null`) above that: not computed, and the verdict does not need it.
    pub spectral_radius: Option<f64>,
    /// Closed-loop poles on or outside the unit circle (0: stable).
    pub unstable_poles: usize,
    /// Peak sensitivity `max |1/(1 + L)|` over `0 < ω ≤ π/T_s`.
    pub ms: f64,
    /// Gain margin, dB: how much the loop gain may rise before a phase crossover reaches −1
    /// (the smallest over the phase crossovers where |L| < 1); `None` if there is none.
    pub gain_margin_db: Option<f64>,
    /// Phase margin, degrees, at the gain crossover where it is smallest; `None` if |L| never
    /// crosses 1 below the Nyquist frequency.
    pub phase_margin_deg: Option<f64>,
    /// Delay margin, periods: the extra delay that would bring a gain crossover's phase to −180°
    /// (the smallest over the crossovers); `None` without a crossover.
    pub delay_periods: Option<f64>,
    /// The gain crossover (rad/s) of the phase margin reported.
    pub crossover: Option<f64>,
    /// The Nyquist frequency π/T_s, rad/s.
    pub nyquist: f64,
    /// T_s, s.
    pub period: f64,
    /// Taps per fractional term (as the law runs them; irrelevant for a PID).
    pub memory: usize,
    /// Periods of delay before the drive applies a torque: 0 on receipt, 1 at the next SYNC.
    pub torque_delay: usize,
    /// Closed-loop poles (degree of the characteristic polynomial).
    pub poles: usize,
}

impl SampledReport {
    /// "spectral radius 0.987654", or "spectral radius not computed (memory above 1024 taps)".
    pub fn spectral_radius_text(&self) -> String {
        match self.spectral_radius {
            Some(r) => format!("spectral radius {r:.6}"),
            None => format!(
                "spectral radius not computed (memory above {SPECTRAL_RADIUS_MAX_TAPS} taps)"
            ),
        }
    }
}

/// The sampled closed loop of one law, plant, period, memory and torque timing.
#[derive(Debug, Clone)]
pub struct SampledLoop {
    gains: Gains,
    plant: Plant,
    /// The torque filter after the law (`[controller.filter]`; the identity without one).
    filter: Filter,
    /// `[plant]`'s transport delay and compliant load ([`PlantDynamics::RIGID`]: none).
    dynamics: PlantDynamics,
    /// With dynamics: the plant's `N_G/D_G` ([`DiscretePlant`]); `None`: the rigid closed form.
    plant_tf: Option<DiscretePlant>,
    period: f64,
    memory: usize,
    delay: usize,
    kp: f64,
    ki: f64,
    kd: f64,
    /// The fractional terms' taps `f_j`, j < memory (empty for a PID).
    taps: Vec<f64>,
    g1: f64,
    g2: f64,
    phi: f64,
    /// `Q(x)`, ascending powers of `x = z⁻¹`, trailing zeros trimmed (so `P(0) ≠ 0`).
    q: Vec<f64>,
}

/// Polynomial product, ascending coefficients.
fn mul(a: &[f64], b: &[f64]) -> Vec<f64> {
    let mut out = vec![0.0; a.len() + b.len() - 1];
    for (i, &x) in a.iter().enumerate() {
        if x == 0.0 {
            continue;
        }
        for (j, &y) in b.iter().enumerate() {
            out[i + j] += x * y;
        }
    }
    out
}

fn add_into(acc: &mut Vec<f64>, b: &[f64]) {
    if acc.len() < b.len() {
        acc.resize(b.len(), 0.0);
    }
    for (a, &y) in acc.iter_mut().zip(b) {
        *a += y;
    }
}

/// `Σ c_i z^i` by Horner.
fn horner(c: &[f64], z: Complex64) -> Complex64 {
    c.iter()
        .rev()
        .fold(Complex64::new(0.0, 0.0), |acc, &a| acc * z + a)
}

/// `p(z) = Σ c_i z^i` and `dp/dθ` at `z = e^{jθ}` (`= j z p'(z)`), by Horner.
fn horner_with_turn(c: &[f64], z: Complex64) -> (Complex64, Complex64) {
    let zero = Complex64::new(0.0, 0.0);
    let (mut p, mut d) = (zero, zero);
    for &a in c.iter().rev() {
        d = d * z + p;
        p = p * z + a;
    }
    (p, Complex64::new(0.0, 1.0) * z * d)
}

thread_local! {
    /// FFT plans by size, kept for the thread (a plan of 2¹⁹ points costs as much to build as to
    /// run; every count and grid of one analysis uses the same size).
    static PLANNER: RefCell<FftPlanner<f64>> = RefCell::new(FftPlanner::new());
}

/// The inverse (e^{+j}, unnormalised) FFT of `k` points.
fn inverse_fft(k: usize) -> Arc<dyn Fft<f64>> {
    PLANNER.with(|p| p.borrow_mut().plan_fft_inverse(k))
}

/// A root lies on (numerically on) the circle being counted over.
#[derive(Debug, Clone, Copy, PartialEq)]
struct OnCircle;

/// The number of roots of `Σ c_i x^i` (ascending, `c_0 ≠ 0` not required) strictly inside
/// `|x| < r`, `0 < r ≤ 1`, by the argument principle: the winding number of `f(θ) = Σ c_i r^i
/// e^{jiθ}` along the circle.
///
/// `f` and `f'` come from two FFTs of `4(n + 1)` to `8(n + 1)` points (O(n log n)). The winding is the
/// sum of the phase steps between neighbouring points, and each step is *certified*: with
/// `M₂ = Σ i² |c_i| r^i ≥ max |f''|`, on the half of a step of length h next to a point θ_a the
/// curve stays within `|f'(θ_a)| h/2 + M₂ h²/8` of `f(θ_a)`; when that radius is smaller than
/// `|f(θ_a)|` at both ends, the two discs miss the origin, they overlap (both hold the value at
/// the middle), and the curve turns by exactly the principal angle from `f(θ_a)` to `f(θ_b)`. A
/// step that fails is halved (values and slopes at the new point by Horner, O(n)) until it
/// passes; wherever `|f|` is within rounding of 0 (10⁻¹² of `Σ |c_i| r^i`) the root is taken to
/// be on the circle. No encirclement can be missed between grid points, however long the memory.
fn count_inside(c: &[f64], r: f64) -> Result<usize, OnCircle> {
    let n = c.len() - 1;
    let k = (4 * (n + 1)).max(256).next_power_of_two();
    let mut scaled = Vec::with_capacity(c.len());
    let mut rp = 1.0;
    for &a in c {
        scaled.push(a * rp);
        rp *= r;
    }
    let scale: f64 = scaled.iter().map(|a| a.abs()).sum();
    let m2: f64 = scaled
        .iter()
        .enumerate()
        .map(|(i, a)| (i * i) as f64 * a.abs())
        .sum();
    let tiny = scale * 1e-12;
    let zero = Complex64::new(0.0, 0.0);
    let mut f: Vec<Complex64> = scaled.iter().map(|&a| Complex64::new(a, 0.0)).collect();
    f.resize(k, zero);
    let mut d: Vec<Complex64> = scaled
        .iter()
        .enumerate()
        .map(|(i, &a)| Complex64::new(0.0, i as f64 * a))
        .collect();
    d.resize(k, zero);
    // Inverse transforms (e^{+j}), unnormalised: f[m] = Σ c_i r^i e^{j 2π i m / k}, d = df/dθ.
    let plan = inverse_fft(k);
    plan.process(&mut f);
    plan.process(&mut d);
    let grid = Grid {
        c: &scaled,
        m2,
        tiny,
    };
    let dtheta = 2.0 * PI / k as f64;
    let mut total = 0.0;
    for m in 0..k {
        let a = Sample {
            theta: m as f64 * dtheta,
            f: f[m],
            d: d[m],
        };
        let b = Sample {
            theta: (m + 1) as f64 * dtheta,
            f: f[(m + 1) % k],
            d: d[(m + 1) % k],
        };
        total += grid.turn(a, b, 48)?;
    }
    let w = total / (2.0 * PI);
    let rounded = w.round();
    // Every step is certified, so the sum is an integer up to rounding.
    if (w - rounded).abs() > 1e-3 || rounded < 0.0 {
        return Err(OnCircle);
    }
    Ok(rounded as usize)
}

/// A value of the polynomial on the circle and its slope in θ.
#[derive(Debug, Clone, Copy)]
struct Sample {
    theta: f64,
    f: Complex64,
    d: Complex64,
}

/// What a certified phase step needs (see [`count_inside`]).
struct Grid<'a> {
    c: &'a [f64],
    m2: f64,
    tiny: f64,
}

impl Grid<'_> {
    /// The phase change of the polynomial from `a` to `b`, each step certified (halved until it is).
    fn turn(&self, a: Sample, b: Sample, depth: u32) -> Result<f64, OnCircle> {
        // Moduli as √(re² + im²): the values are far from overflow, and hypot is slow.
        let (na, nb) = (a.f.norm_sqr().sqrt(), b.f.norm_sqr().sqrt());
        if na <= self.tiny || nb <= self.tiny {
            return Err(OnCircle);
        }
        let h = b.theta - a.theta;
        let reach =
            |s: &Sample| s.d.norm_sqr().sqrt() * h / 2.0 + self.m2 * h * h / 8.0 + self.tiny;
        if reach(&a) < na && reach(&b) < nb {
            return Ok((b.f / a.f).arg());
        }
        if depth == 0 {
            return Err(OnCircle);
        }
        let theta = 0.5 * (a.theta + b.theta);
        let (f, d) = horner_with_turn(self.c, Complex64::from_polar(1.0, theta));
        let m = Sample { theta, f, d };
        Ok(self.turn(a, m, depth - 1)? + self.turn(m, b, depth - 1)?)
    }
}

fn count_inside_quick(c: &[f64], r: f64) -> Result<usize, OnCircle> {
    let n = c.len() - 1;
    let k = (8 * (n + 1)).max(256).next_power_of_two();
    let mut scaled = Vec::with_capacity(c.len());
    let mut rp = 1.0;
    for &a in c {
        scaled.push(a * rp);
        rp *= r;
    }
    let scale: f64 = scaled.iter().map(|a| a.abs()).sum();
    let tiny = scale * 1e-13;
    let mut buf: Vec<Complex64> = scaled.iter().map(|&a| Complex64::new(a, 0.0)).collect();
    buf.resize(k, Complex64::new(0.0, 0.0));
    // Inverse transform (e^{+j}), unnormalised: buf[m] = Σ c_i r^i e^{j 2π i m / k}.
    inverse_fft(k).process(&mut buf);
    let at = |theta: f64| horner(&scaled, Complex64::from_polar(1.0, theta));
    let dtheta = 2.0 * PI / k as f64;
    let mut total = 0.0;
    for m in 0..k {
        let fa = buf[m];
        let fb = buf[(m + 1) % k];
        if fa.norm() <= tiny {
            return Err(OnCircle);
        }
        let ta = m as f64 * dtheta;
        total += quick_turn(&at, ta, fa, ta + dtheta, fb, tiny, 40)?;
    }
    let w = total / (2.0 * PI);
    let rounded = w.round();
    if (w - rounded).abs() > 0.2 || rounded < 0.0 {
        return Err(OnCircle);
    }
    Ok(rounded as usize)
}

/// The phase change of `f` from `ta` to `tb`, refined until every step turns by < π/4.
fn quick_turn(
    f: &impl Fn(f64) -> Complex64,
    ta: f64,
    fa: Complex64,
    tb: f64,
    fb: Complex64,
    tiny: f64,
    depth: u32,
) -> Result<f64, OnCircle> {
    if fb.norm() <= tiny {
        return Err(OnCircle);
    }
    let d = (fb / fa).arg();
    if d.abs() < PI / 4.0 {
        return Ok(d);
    }
    if depth == 0 {
        return Err(OnCircle);
    }
    let tm = 0.5 * (ta + tb);
    let fm = f(tm);
    Ok(quick_turn(f, ta, fa, tm, fm, tiny, depth - 1)?
        + quick_turn(f, tm, fm, tb, fb, tiny, depth - 1)?)
}

impl SampledLoop {
    /// The loop of `gains` on `plant`, sampled every `period` s with `memory` taps per fractional
    /// term and `torque_delay` periods (0 or 1) before the drive applies a torque.
    pub fn new(
        gains: &Gains,
        plant: &Plant,
        period: f64,
        memory: usize,
        torque_delay: usize,
    ) -> Result<Self, SampledError> {
        Self::build(
            gains,
            plant,
            period,
            memory,
            torque_delay,
            Filter::identity(),
            PlantDynamics::RIGID,
        )
    }

    /// This loop with the torque filter `spec` after the law (module documentation): the
    /// controller becomes `C(x)·F(x)`, its numerator and denominator multiplied by the filter's.
    pub fn with_filter(self, spec: &FilterSpec) -> Result<Self, SampledError> {
        let filter = Filter::new(spec, self.period)?;
        Self::build(
            &self.gains,
            &self.plant,
            self.period,
            self.memory,
            self.delay,
            filter,
            self.dynamics,
        )
    }

    /// This loop on the plant with `[plant]`'s transport delay and compliant load: `G(x)` becomes
    /// the exact ZOH transfer function of [`DiscretePlant`] (the rigid closed form when
    /// `dynamics` is [`PlantDynamics::RIGID`]).
    pub fn with_dynamics(self, dynamics: &PlantDynamics) -> Result<Self, SampledError> {
        Self::build(
            &self.gains,
            &self.plant,
            self.period,
            self.memory,
            self.delay,
            self.filter,
            *dynamics,
        )
    }

    /// The plant's delay and load in this loop.
    pub fn dynamics(&self) -> &PlantDynamics {
        &self.dynamics
    }

    /// The torque filter after the law.
    pub fn filter(&self) -> &Filter {
        &self.filter
    }

    fn build(
        gains: &Gains,
        plant: &Plant,
        period: f64,
        memory: usize,
        torque_delay: usize,
        filter: Filter,
        dynamics: PlantDynamics,
    ) -> Result<Self, SampledError> {
        super::loop_input::check(gains, plant)?;
        if !(dynamics.transport_delay >= 0.0 && dynamics.transport_delay < period) {
            return Err(SampledError::Delay {
                delay: dynamics.transport_delay,
                period,
            });
        }
        let ts = period;
        let (kp, ki, kd, frac) = match *gains {
            Gains::Pid(g) => (g.kp, g.ki, g.kd, None),
            Gains::Piidd(g) => (g.kp, g.ki, g.kd, Some((g.khi, 0.5, g.khd, 0.5))),
            Gains::PiLambdaDMu(g) => (g.kp, 0.0, 0.0, Some((g.kfi, g.lambda, g.kfd, g.mu))),
        };
        let taps = match frac {
            None => Vec::new(),
            Some((kfi, lambda, kfd, mu)) => {
                let wi = gl_weights(-lambda, memory);
                let wd = gl_weights(mu, memory);
                let (si, sd) = (kfi * ts.powf(lambda), kfd * ts.powf(-mu));
                wi.iter().zip(&wd).map(|(a, b)| si * a + sd * b).collect()
            }
        };
        // The plant's ZOH step read off the one model every part of the project steps.
        let zoh = plant.zoh(ts);
        let free = zoh.apply(
            PlantState {
                position: 0.0,
                speed: 1.0,
            },
            0.0,
        );
        let forced = zoh.apply(PlantState::default(), 1.0);
        let (a, phi) = (free.position, free.speed);
        let (gp, gs) = (forced.position, forced.speed);
        let (g1, g2) = (gp, a * gs - gp * phi);

        // A(x) = kp + kd/Ts (1 − x) + Σ f_j x^j.
        let mut poly_a = vec![kp + kd / ts, -kd / ts];
        add_into(&mut poly_a, &taps);
        let (nc, dc) = if ki != 0.0 {
            let mut nc = mul(&poly_a, &[1.0, -1.0]);
            nc[0] += ki * ts;
            (nc, vec![1.0, -1.0])
        } else {
            (poly_a, vec![1.0])
        };
        let (nf, df) = filter.polynomials();
        let (nc, dc) = (mul(&nc, &nf), mul(&dc, &df));
        let plant_tf = (!dynamics.is_rigid()).then(|| DiscretePlant::new(plant, &dynamics, ts));
        let (dg, ng) = match &plant_tf {
            None => {
                let mut ng = vec![0.0; 1 + torque_delay];
                ng.extend([g1, g2]);
                (vec![1.0, -(1.0 + phi), phi], ng)
            }
            Some(tf) => {
                let mut ng = vec![0.0; torque_delay];
                ng.extend(&tf.numerator);
                (tf.denominator.clone(), ng)
            }
        };
        let mut q = mul(&dc, &dg);
        add_into(&mut q, &mul(&ng, &nc));
        while q.len() > 1 && q.last() == Some(&0.0) {
            q.pop();
        }
        Ok(Self {
            gains: *gains,
            plant: *plant,
            filter,
            dynamics,
            plant_tf,
            period,
            memory,
            delay: torque_delay,
            kp,
            ki,
            kd,
            taps,
            g1,
            g2,
            phi,
            q,
        })
    }

    /// The timing `config` runs its loop with: `[controller].period`, `memory`,
    /// `[drive].torque_apply`.
    pub fn timing_of(config: &crate::config::Config) -> super::gate::LoopTiming {
        super::gate::LoopTiming {
            period: config.controller.period,
            memory: config.controller.memory,
            torque_delay: torque_delay(config.drive.torque_apply),
            filter: config.controller.filter,
            dynamics: config.plant_dynamics,
        }
    }

    /// The loop as `config` runs it: its gains, `[plant]`, `[controller].period` and `memory`,
    /// and `[drive].torque_apply`.
    pub fn of_config(config: &crate::config::Config) -> Result<Self, SampledError> {
        let c = &config.controller;
        Self::new(
            &c.gains,
            &config.plant.ok_or(SampledError::NoPlant)?,
            c.period,
            c.memory,
            torque_delay(config.drive.torque_apply),
        )?
        .with_filter(&c.filter)?
        .with_dynamics(&config.plant_dynamics)
    }

    /// `Q(x)`, ascending powers of `x = z⁻¹` (module documentation): `Q(0) = 1`.
    pub fn characteristic(&self) -> &[f64] {
        &self.q
    }

    /// The number of closed-loop poles.
    pub fn poles(&self) -> usize {
        self.q.len() - 1
    }

    /// The controller `C(e^{jωT_s})`.
    pub fn controller(&self, w: f64) -> Complex64 {
        let x = Complex64::from_polar(1.0, -w * self.period);
        self.controller_with(x, horner(&self.taps, x))
    }

    /// The controller at `x = z⁻¹` whose fractional taps sum to `fir = Σ f_j x^j`.
    fn controller_with(&self, x: Complex64, fir: Complex64) -> Complex64 {
        let ts = self.period;
        let mut c = self.kp + self.kd * (1.0 - x) / ts + fir;
        if self.ki != 0.0 {
            c += self.ki * ts / (1.0 - x);
        }
        c * self.filter.at(x)
    }

    /// The open loop `L(e^{jωT_s})` (controller, ZOH plant, torque delay).
    pub fn open_loop(&self, w: f64) -> Complex64 {
        let x = Complex64::from_polar(1.0, -w * self.period);
        self.open_loop_with(x, horner(&self.taps, x))
    }

    /// The open loop at `x = z⁻¹` with the fractional taps' sum `fir` given.
    fn open_loop_with(&self, x: Complex64, fir: Complex64) -> Complex64 {
        let g = match &self.plant_tf {
            None => x * (self.g1 + self.g2 * x) / ((1.0 - x) * (1.0 - self.phi * x)),
            Some(tf) => horner(&tf.numerator, x) / horner(&tf.denominator, x),
        };
        self.controller_with(x, fir) * g * x.powu(self.delay as u32)
    }

    /// How many closed-loop poles lie outside `|z| > r` (argument principle, module doc): the
    /// certified count, or the quick one for the spectral radius's bisection.
    fn poles_outside(&self, r: f64, quick: bool) -> Result<usize, OnCircle> {
        let count = if quick {
            count_inside_quick
        } else {
            count_inside
        };
        let n = self.poles();
        if r >= 1.0 {
            // |z| > r  ⇔  |x| < 1/r for the roots x of Q.
            count(&self.q, 1.0 / r)
        } else {
            // P(z) = Σ q_{n−i} z^i: poles inside |z| < r counted directly.
            let p: Vec<f64> = self.q.iter().rev().copied().collect();
            Ok(n - count(&p, r)?)
        }
    }

    /// The number of closed-loop poles on or outside the unit circle, and whether one lies on it
    /// (the certified count).
    pub fn unstable_poles(&self) -> (usize, bool) {
        match self.poles_outside(1.0, false) {
            Ok(n) => (n, false),
            // On the circle: count those strictly outside a slightly larger one, plus the marginal.
            Err(OnCircle) => (
                self.poles_outside(1.0 + 1e-9, false).unwrap_or(0).max(1),
                true,
            ),
        }
    }

    /// The largest modulus of the closed-loop poles, to a relative 10⁻¹², by bisection over the
    /// quick count ([`count_inside_quick`]); O(n log n) per count, about 40 counts.
    pub fn spectral_radius(&self) -> f64 {
        let count = |r: f64| -> usize {
            // A root on the circle: the count just outside it (nudged) is as good for bisection.
            let mut r = r;
            for _ in 0..8 {
                match self.poles_outside(r, true) {
                    Ok(n) => return n,
                    Err(OnCircle) => r *= 1.0 + 1e-11,
                }
            }
            0
        };
        let (mut lo, mut hi) = (0.0, 1.0);
        if count(1.0) > 0 {
            lo = 1.0;
            hi = 2.0;
            while count(hi) > 0 && hi < 1e300 {
                lo = hi;
                hi *= 2.0;
            }
        }
        while hi - lo > 1e-12 * hi {
            let mid = 0.5 * (lo + hi);
            if count(mid) > 0 {
                lo = mid;
            } else {
                hi = mid;
            }
        }
        hi
    }

    /// The cheap part of [`Self::report`]: whether every pole lies inside the unit circle
    /// (one winding count, no spectral radius) and the peak sensitivity M_s, the same figures the
    /// report gives. For searches that judge many gain sets.
    pub fn stable_and_ms(&self) -> (bool, f64) {
        let (outside, on_circle) = self.unstable_poles();
        let (grid, l) = self.response_on_grid();
        (outside == 0 && !on_circle, self.peak_sensitivity(&grid, &l))
    }

    /// The verdict and the margins (module documentation).
    pub fn report(&self) -> SampledReport {
        let (outside, on_circle) = self.unstable_poles();
        let stable = outside == 0 && !on_circle;
        let spectral_radius = (self.taps.len() <= SPECTRAL_RADIUS_MAX_TAPS).then(|| {
            let r = self.spectral_radius();
            if stable {
                r.min(1.0 - f64::EPSILON)
            } else {
                r.max(1.0)
            }
        });
        let nyquist = PI / self.period;
        let m = self.margins();
        SampledReport {
            stable,
            spectral_radius,
            unstable_poles: outside,
            ms: m.ms,
            gain_margin_db: m.gain_margin_db,
            phase_margin_deg: m.phase_margin_deg,
            delay_periods: m.delay_periods,
            crossover: m.crossover,
            nyquist,
            period: self.period,
            memory: self.memory,
            torque_delay: self.delay,
            poles: self.poles(),
        }
    }

    /// The frequency grid of the margins and `L` on it: uniform at `θ = ωT_s = π m/h`,
    /// `1 ≤ m ≤ h`, `h ≥ 4·memory` (≥ 2048, a power of two: 8 points per period 2π/memory of the
    /// ripple of a long memory), the fractional taps' sum `Σ f_j e^{−jθ_m j}` from one FFT of 2h
    /// points (O(n log n)); below `π/h`, 60 points a decade down to `θ = π·10⁻⁷` (Horner).
    fn response_on_grid(&self) -> (Vec<f64>, Vec<Complex64>) {
        let ts = self.period;
        let half = (4 * self.memory.max(self.taps.len()))
            .max(2048)
            .next_power_of_two();
        let (lo, hi) = (PI * 1e-7, PI / half as f64);
        let low = ((hi / lo).log10() * 60.0).ceil() as usize;
        let mut grid: Vec<f64> = (0..low)
            .map(|i| lo * (hi / lo).powf(i as f64 / low as f64) / ts)
            .collect();
        let mut l: Vec<Complex64> = grid.iter().map(|&w| self.open_loop(w)).collect();
        let mut fir = vec![Complex64::new(0.0, 0.0); 2 * half];
        for (b, &f) in fir.iter_mut().zip(&self.taps) {
            b.re = f;
        }
        // The inverse transform of real taps is the conjugate of the forward one:
        // conj(fir[m]) = Σ f_j e^{−j 2π j m /(2h)} = Σ f_j x^j at θ = πm/h.
        inverse_fft(2 * half).process(&mut fir);
        grid.reserve(half);
        l.reserve(half);
        for (m, &value) in fir.iter().enumerate().take(half + 1).skip(1) {
            let theta = PI * m as f64 / half as f64;
            grid.push(theta / ts);
            l.push(self.open_loop_with(Complex64::from_polar(1.0, -theta), value.conj()));
        }
        (grid, l)
    }

    /// M_s: the largest 1/|1 + L| over `grid` (where the open loop is `l`), refined by golden
    /// section between the grid point's neighbours.
    fn peak_sensitivity(&self, grid: &[f64], l: &[Complex64]) -> f64 {
        let s = |w: f64| 1.0 / (1.0 + self.open_loop(w)).norm();
        // The smallest |1 + L|² is the largest 1/|1 + L| (no square root or division per point).
        let (imax, _) = l.iter().map(|z| (1.0 + z).norm_sqr()).enumerate().fold(
            (0, f64::INFINITY),
            |best, (i, v)| {
                if v < best.1 {
                    (i, v)
                } else {
                    best
                }
            },
        );
        let lo = grid[imax.saturating_sub(1)];
        let hi = grid[(imax + 1).min(grid.len() - 1)];
        s(golden_argmax(s, lo, hi)).max(s(grid[imax]))
    }

    fn margins(&self) -> Margins {
        let (grid, l) = self.response_on_grid();
        let ts = self.period;
        let ms = self.peak_sensitivity(&grid, &l);

        // Unwrapped phase, starting in (−360°, 0] at the lowest frequency.
        let mut phase = Vec::with_capacity(l.len());
        for z in &l {
            let mut p = z.arg();
            match phase.last() {
                None => {
                    if p > 0.0 {
                        p -= 2.0 * PI;
                    }
                }
                Some(&prev) => {
                    while p - prev > PI {
                        p -= 2.0 * PI;
                    }
                    while p - prev < -PI {
                        p += 2.0 * PI;
                    }
                }
            }
            phase.push(p);
        }
        // Crossings between grid points, ranked by their values interpolated on the grid; only
        // the few that can decide a margin are refined (bisection, Horner): a long memory's ripple
        // can cross many times, and each refinement is O(n).
        let mut gains: Vec<(f64, usize)> = Vec::new(); // (interpolated phase margin, i)
        let mut phases: Vec<(f64, usize)> = Vec::new(); // (−interpolated |L|, i)
        for i in 0..grid.len() - 1 {
            let (a, b) = (l[i].norm().ln(), l[i + 1].norm().ln());
            if (a >= 0.0) != (b >= 0.0) {
                let t = a / (a - b);
                let p = phase[i] + t * (phase[i + 1] - phase[i]);
                gains.push((wrap(PI + p), i));
            }
            // A phase crossover: L crosses the negative real axis.
            let (ia, ib) = (l[i].im, l[i + 1].im);
            if (ia >= 0.0) != (ib >= 0.0)
                && (l[i].re < 0.0 || l[i + 1].re < 0.0)
                && l[i].norm().min(l[i + 1].norm()) < 1.0
            {
                phases.push((-l[i].norm().max(l[i + 1].norm()), i));
            }
        }
        const REFINED: usize = 16;
        let keep = |v: &mut Vec<(f64, usize)>| {
            v.sort_by(|x, y| x.0.total_cmp(&y.0));
            v.truncate(REFINED);
        };
        // The delay margin's smallest may sit at another crossover than the phase margin's.
        let mut by_delay: Vec<(f64, usize)> = gains
            .iter()
            .map(|&(pm, i)| (pm / (grid[i] * ts), i))
            .collect();
        keep(&mut gains);
        keep(&mut by_delay);
        keep(&mut phases);
        let mut crossings: Vec<usize> = gains.iter().chain(&by_delay).map(|&(_, i)| i).collect();
        crossings.sort_unstable();
        crossings.dedup();
        let mut best_pm: Option<(f64, f64)> = None; // (pm rad, crossover)
        let mut delay: Option<f64> = None;
        let mut gm: Option<f64> = None;
        for i in crossings {
            let wc = bisect(|w| self.open_loop(w).norm().ln(), grid[i], grid[i + 1]);
            // Phase at the crossover on the unwrapped branch of the grid point.
            let mut p = self.open_loop(wc).arg();
            while p - phase[i] > PI {
                p -= 2.0 * PI;
            }
            while p - phase[i] < -PI {
                p += 2.0 * PI;
            }
            let pm = wrap(PI + p);
            if best_pm.is_none_or(|(q, _)| pm < q) {
                best_pm = Some((pm, wc));
            }
            let d = pm / (wc * ts);
            if delay.is_none_or(|x| d < x) {
                delay = Some(d);
            }
        }
        for (_, i) in phases {
            let wp = bisect(|w| self.open_loop(w).im, grid[i], grid[i + 1]);
            let z = self.open_loop(wp);
            if z.re < 0.0 && z.norm() < 1.0 {
                let g = -20.0 * z.norm().log10();
                if gm.is_none_or(|x| g < x) {
                    gm = Some(g);
                }
            }
        }
        Margins {
            ms,
            gain_margin_db: gm,
            phase_margin_deg: best_pm.map(|(p, _)| p.to_degrees()),
            delay_periods: delay,
            crossover: best_pm.map(|(_, w)| w),
        }
    }
}

/// An angle brought into (−π, π].
fn wrap(mut a: f64) -> f64 {
    while a > PI {
        a -= 2.0 * PI;
    }
    while a <= -PI {
        a += 2.0 * PI;
    }
    a
}

struct Margins {
    ms: f64,
    gain_margin_db: Option<f64>,
    phase_margin_deg: Option<f64>,
    delay_periods: Option<f64>,
    crossover: Option<f64>,
}

/// The delay in periods of a torque timing.
pub fn torque_delay(t: TorqueApply) -> usize {
    match t {
        TorqueApply::OnReceipt => 0,
        TorqueApply::NextSync => 1,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::control::PidGains;

    #[test]
    fn counts_known_roots() {
        // (x − 0.5)(x − 2)(x² + 0.81): roots 0.5, 2, ±0.9j.
        let c = mul(&mul(&[-0.5, 1.0], &[-2.0, 1.0]), &[0.81, 0.0, 1.0]);
        for count in [count_inside, count_inside_quick] {
            assert_eq!(count(&c, 1.0), Ok(3));
            assert_eq!(count(&c, 0.6), Ok(1));
            assert_eq!(count(&c, 0.3), Ok(0));
            assert_eq!(count(&c, 0.95), Ok(3));
            assert_eq!(count(&c, 0.9), Err(OnCircle));
        }
    }

    #[test]
    fn a_pure_gain_on_the_zoh_plant_has_the_closed_form_poles() {
        // P: z² − (1 + φ − g1 K) z + (φ + g2 K): the spectral radius is its largest root.
        let plant = Plant {
            inertia: 1.04e-3,
            damping: 1.45e-3,
        };
        let k = 0.5;
        let l = SampledLoop::new(
            &Gains::Pid(PidGains {
                kp: k,
                ki: 0.0,
                kd: 0.0,
            }),
            &plant,
            0.006,
            6,
            0,
        )
        .unwrap();
        let (b, c) = (-(1.0 + l.phi - l.g1 * k), l.phi + l.g2 * k);
        let disc = Complex64::new(b * b - 4.0 * c, 0.0).sqrt();
        let r1 = ((-b + disc) / 2.0).norm();
        let r2 = ((-b - disc) / 2.0).norm();
        let want = r1.max(r2);
        assert!((l.spectral_radius() - want).abs() < 1e-10 * want);
    }
}
