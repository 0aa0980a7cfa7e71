//! The closed loop as it runs: the sampled law on the zero-order-hold plant, with the drive's
//! torque timing — its poles and its discrete frequency response.
//!
//! This is the loop that [`crate::sim`] simulates and the daemon closes over CAN, written as a
//! transfer function in `x = z⁻¹` (one period of delay):
//! - the law, as [`super::Law`] steps it (module doc there): `C(x) = K_p + K_d(1 − x)/T_s +
//!   Σ_{j<memory} f_j x^j + K_i T_s/(1 − x)`, where `f_j = K_fi T_s^λ w_j^{(−λ)} + K_fd T_s^{−μ}
//!   w_j^{(μ)}` are the fractional terms' Grünwald–Letnikov taps (none for a PID);
//! - the plant's exact ZOH step ([`crate::plant::ZohStep`]): `G(x) = x (g₁ + g₂ x) / ((1 − x)(1 − φ x))`
//!   with `φ = e^{−B T_s/J}`;
//! - `[drive].torque_apply`: on receipt (the torque computed at instant k acts from k) or at the
//!   next SYNC (`x^1`, one more period).
//!
//! `L(x) = C(x) G(x) x^d`; the closed-loop poles are the zeros of `P(z) = z^n Q(1/z)` where
//! `Q(x) = D_C D_G + x^d N_G N_C` (numerators and denominators of C and G). The torque limit is
//! not part of this linear loop (it can only turn an unstable loop into a limit cycle).
//!
//! # Exact at long memories
//!
//! With 4096 taps `P` has degree ≈ 4100 and its roots cluster near the unit circle: computing them
//! is ill-conditioned. Counting them is not: the number of roots outside a circle of radius r is
//! a winding number of `Q` (argument principle), computed from values of the polynomial on a
//! circle of radius ≤ 1 (an FFT of the coefficients, then adaptive refinement wherever the phase
//! turns fast), never from its roots. The spectral radius is found by bisection on r over that
//! count. `tests/sampled_loop.rs` checks both against roots found directly (short memories) and
//! against direct simulations of the loop's impulse response (memories up to 4096 taps).
//!
//! The margins come from `L(e^{jωT_s})` on `0 < ω ≤ π/T_s`: gain crossover(s) and the phase
//! margin at each, phase crossovers and the gain margin, the delay margin (in periods) and
//! `M_s = max |1/(1 + L)|`. Margins are defined for a stable loop; for an unstable one they
//! are computed but mean nothing (callers say so).
//!
//! Pure computation: allocates while it builds and analyses, never used in the real-time step.

use std::f64::consts::PI;

use num_complex::Complex64;
use rustfft::FftPlanner;
use serde::Serialize;
use thiserror::Error;

use super::loop_input::LoopInputError;
use super::numeric::{bisect, golden_argmax};

use super::gains::Gains;
use super::gl::gl_weights;
use crate::config::TorqueApply;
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
    /// The configuration has no `[plant]`.
    #[error(
        "the sampled loop needs a [plant] table (inertia, damping); this configuration has none"
    )]
    NoPlant,
}

/// The sampled loop's verdict and figures (module documentation).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct SampledReport {
    /// Every closed-loop pole strictly inside the unit circle.
    pub stable: bool,
    /// The largest modulus of the closed-loop poles (≥ 1: not stable).
    pub spectral_radius: f64,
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

/// The sampled closed loop of one law, plant, period, memory and torque timing.
#[derive(Debug, Clone)]
pub struct SampledLoop {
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

/// A root lies on (numerically on) the circle being counted over.
#[derive(Debug, Clone, Copy, PartialEq)]
struct OnCircle;

/// The number of roots of `Σ c_i x^i` (ascending, `c_0 ≠ 0` not required) strictly inside
/// `|x| < r`, `0 < r ≤ 1`, by the argument principle: the winding number of the polynomial
/// along the circle, from an FFT of `c_i r^i` and bisection of every step whose phase turns by
/// more than π/4.
fn count_inside(c: &[f64], r: f64, fft: &mut FftPlanner<f64>) -> Result<usize, OnCircle> {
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
    fft.plan_fft_inverse(k).process(&mut buf);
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
        total += turn(&at, ta, fa, ta + dtheta, fb, tiny, 40)?;
    }
    let w = total / (2.0 * PI);
    let rounded = w.round();
    if (w - rounded).abs() > 0.2 || rounded < 0.0 {
        return Err(OnCircle);
    }
    Ok(rounded as usize)
}

/// The phase change of `f` from `ta` to `tb`, refined until every step turns by < π/4.
fn turn(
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
    Ok(turn(f, ta, fa, tm, fm, tiny, depth - 1)? + turn(f, tm, fm, tb, fb, tiny, depth - 1)?)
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
        super::loop_input::check(gains, plant)?;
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
        let dg = [1.0, -(1.0 + phi), phi];
        let mut ng = vec![0.0; 1 + torque_delay];
        ng.extend([g1, g2]);
        let mut q = mul(&dc, &dg);
        add_into(&mut q, &mul(&ng, &nc));
        while q.len() > 1 && q.last() == Some(&0.0) {
            q.pop();
        }
        Ok(Self {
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
        )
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
        self.controller_at(Complex64::from_polar(1.0, -w * self.period))
    }

    /// The controller at `x = z⁻¹`.
    fn controller_at(&self, x: Complex64) -> Complex64 {
        let ts = self.period;
        let mut c = self.kp + self.kd * (1.0 - x) / ts + horner(&self.taps, x);
        if self.ki != 0.0 {
            c += self.ki * ts / (1.0 - x);
        }
        c
    }

    /// The open loop `L(e^{jωT_s})` (controller, ZOH plant, torque delay).
    pub fn open_loop(&self, w: f64) -> Complex64 {
        let x = Complex64::from_polar(1.0, -w * self.period);
        let g = x * (self.g1 + self.g2 * x) / ((1.0 - x) * (1.0 - self.phi * x));
        self.controller_at(x) * g * x.powu(self.delay as u32)
    }

    /// How many closed-loop poles lie outside `|z| > r` (argument principle, module doc).
    fn poles_outside(&self, r: f64, fft: &mut FftPlanner<f64>) -> Result<usize, OnCircle> {
        let n = self.poles();
        if r >= 1.0 {
            // |z| > r  ⇔  |x| < 1/r for the roots x of Q.
            count_inside(&self.q, 1.0 / r, fft)
        } else {
            // P(z) = Σ q_{n−i} z^i: poles inside |z| < r counted directly.
            let p: Vec<f64> = self.q.iter().rev().copied().collect();
            Ok(n - count_inside(&p, r, fft)?)
        }
    }

    /// The number of closed-loop poles on or outside the unit circle, and whether one lies on it.
    pub fn unstable_poles(&self) -> (usize, bool) {
        let mut fft = FftPlanner::new();
        match self.poles_outside(1.0, &mut fft) {
            Ok(n) => (n, false),
            // On the circle: count those strictly outside a slightly larger one, plus the marginal.
            Err(OnCircle) => (
                self.poles_outside(1.0 + 1e-9, &mut fft).unwrap_or(0).max(1),
                true,
            ),
        }
    }

    /// The largest modulus of the closed-loop poles, to a relative 10⁻¹².
    pub fn spectral_radius(&self) -> f64 {
        let mut fft = FftPlanner::new();
        let mut count = |r: f64| -> usize {
            // A root on the circle: the count just outside it (nudged) is as good for bisection.
            let mut r = r;
            for _ in 0..8 {
                match self.poles_outside(r, &mut fft) {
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
        let grid = self.grid();
        let l: Vec<Complex64> = grid.iter().map(|&w| self.open_loop(w)).collect();
        (outside == 0 && !on_circle, self.peak_sensitivity(&grid, &l))
    }

    /// The verdict and the margins (module documentation).
    pub fn report(&self) -> SampledReport {
        let (outside, on_circle) = self.unstable_poles();
        let spectral_radius = self.spectral_radius();
        let stable = outside == 0 && !on_circle;
        let nyquist = PI / self.period;
        let m = self.margins();
        SampledReport {
            stable,
            spectral_radius: if stable {
                spectral_radius.min(1.0 - f64::EPSILON)
            } else {
                spectral_radius.max(1.0)
            },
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

    /// The frequency grid of the margins: log-spaced up to π/(100 T_s), then uniform up to
    /// π/T_s finely enough to resolve the ripple of a long memory (8 points per 2π/(memory·T_s)).
    fn grid(&self) -> Vec<f64> {
        let wn = PI / self.period;
        let low = 600;
        let mut g: Vec<f64> = (0..low)
            .map(|i| wn * 1e-7 * (1e5f64).powf(i as f64 / low as f64))
            .collect();
        let uniform = (8 * self.memory.max(64)).max(2000);
        let start = wn * 1e-2;
        g.extend((0..=uniform).map(|i| start + (wn - start) * i as f64 / uniform as f64));
        g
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
        let grid = self.grid();
        let l: Vec<Complex64> = grid.iter().map(|&w| self.open_loop(w)).collect();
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
        let mut best_pm: Option<(f64, f64)> = None; // (pm rad, crossover)
        let mut delay: Option<f64> = None;
        let mut gm: Option<f64> = None;
        for i in 0..grid.len() - 1 {
            let (a, b) = (l[i].norm().ln(), l[i + 1].norm().ln());
            if (a >= 0.0) != (b >= 0.0) {
                let wc = bisect(|w| self.open_loop(w).norm().ln(), grid[i], grid[i + 1]);
                // Phase at the crossover on the unwrapped branch of the grid point.
                let mut p = self.open_loop(wc).arg();
                while p - phase[i] > PI {
                    p -= 2.0 * PI;
                }
                while p - phase[i] < -PI {
                    p += 2.0 * PI;
                }
                let mut pm = PI + p;
                while pm > PI {
                    pm -= 2.0 * PI;
                }
                while pm <= -PI {
                    pm += 2.0 * PI;
                }
                if best_pm.is_none_or(|(q, _)| pm < q) {
                    best_pm = Some((pm, wc));
                }
                let d = pm / (wc * ts);
                if delay.is_none_or(|x| d < x) {
                    delay = Some(d);
                }
            }
            // A phase crossover: L crosses the negative real axis.
            let (ia, ib) = (l[i].im, l[i + 1].im);
            if (ia >= 0.0) != (ib >= 0.0) && (l[i].re < 0.0 || l[i + 1].re < 0.0) {
                let wp = bisect(|w| self.open_loop(w).im, grid[i], grid[i + 1]);
                let z = self.open_loop(wp);
                if z.re < 0.0 && z.norm() < 1.0 {
                    let g = -20.0 * z.norm().log10();
                    if gm.is_none_or(|x| g < x) {
                        gm = Some(g);
                    }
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
        let mut fft = FftPlanner::new();
        assert_eq!(count_inside(&c, 1.0, &mut fft), Ok(3));
        assert_eq!(count_inside(&c, 0.6, &mut fft), Ok(1));
        assert_eq!(count_inside(&c, 0.3, &mut fft), Ok(0));
        assert_eq!(count_inside(&c, 0.95, &mut fft), Ok(3));
        assert_eq!(count_inside(&c, 0.9, &mut fft), Err(OnCircle));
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
