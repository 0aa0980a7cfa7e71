//! The plant beyond J and B from a measured frequency response: a transport delay
//! (`rigid-delay`) and a two-mass resonance (`two-mass`) fitted to the points `P(jω_i)` that
//! `fracaxis ctl bode` / `fracaxis bode --record` measure (their `bode.csv` / `measured.csv`),
//! weighted by each point's coherence (`fracaxis identify --frf`).
//!
//! What it is for: a resonance, a delay or a drive's current loop shows in a measured Bode plot
//! and nowhere else — a trapezoid move's spectrum falls as 1/ω² and barely reaches a 150 Hz shaft,
//! so the time-domain fit of [`super::identify`] determines J and B but not these. This fits
//! them where they show, in the frequency domain.
//!
//! # The model
//!
//! The plant as the loop sees it (what the estimator of [`crate::frf`] measures: the torque held
//! over a period, θ sampled at the cycle), exactly: the continuous plant of
//! [`crate::plant::dynamics`] — rigid `J θ'' + B θ' = M`, or two masses `J_m`, `J_l` behind a
//! shaft `k`, `d` (`J = J_m + J_l`, the encoder on the motor) — its torque delayed by `τ` and,
//! when the drive's current-loop bandwidth `f_c` is given, lagged by the first-order
//! `1/(1 + s/(2π f_c))`; discretised under the zero-order hold in state space:
//! `x_{k+1} = Φ x_k + Γ_b M_k + Γ_a M_{k−1}` for the fractional part δ of `τ = n T_s + δ`
//! (`Γ_b = Γ(T_s − δ)`, `Γ_a = Φ(T_s − δ) Γ(δ)`, one matrix exponential each), so
//! `P(ω) = z^{−n−d} c (zI − Φ)⁻¹ (Γ_b + Γ_a z⁻¹)`, `z = e^{jωT_s}`, `d` the whole periods of
//! `[drive].torque_apply`. Without the current loop and with `τ < T_s` it is the transfer
//! function of [`crate::plant::dynamics::DiscretePlant`] (another method: the unit tests hold
//! one to the other).
//!
//! The two-mass parameters are fitted as the figures the response shows: the anti-resonance
//! `ω_a = √(k/J_l)`, the resonance `ω_r = √(k (1/J_m + 1/J_l))` and the mode's damping ratio
//! `ζ_r = d (1/J_m + 1/J_l)/(2 ω_r)`; then `J_m = J ω_a²/ω_r²`, `J_l = J − J_m`, `k = J_l ω_a²`.
//!
//! # The fit
//!
//! Each point's residual is the complex logarithm of model over measurement, `ln(P_model/P_meas)`
//! (its real part the magnitude's error in nepers, its imaginary part the phase's in radians,
//! the principal value: no unwrapping), weighted by `√(γ²/(1 − γ²))` — the inverse standard
//! deviation of a log-FRF estimate of coherence γ² (1 − γ² floored at 10⁻⁴: no point is trusted
//! beyond 1 %, see `COHERENCE_FLOOR`). Points below
//! [`FrfOptions::min_coherence`] are left out. Levenberg–Marquardt with central-difference
//! sensitivities, in ln J, B, τ, ln ω_a, ln ω_r, ln ζ_r, in stages: J and τ of the rigid plant
//! from delays at fractions of the period; for two-mass, from a grid of ω_r across the measured
//! band and of ω_a/ω_r, the best fit refined; B held throughout, freed at the end only if its
//! standard error there says the response determines it. Standard errors `σ² (AᵀA)⁻¹` as in
//! [`super::identify`] (`σ² = Σ r²/(N − P)`), carried to J_l, k, d by their gradients.
//!
//! # What a response determines
//!
//! - J from the magnitude anywhere; B only where B/(J ω) shows in the phase — near ω = B/J, far
//!   below a servo's crossover — so a band above it does not determine B: it is then held, at
//!   the value given ([`FrfOptions::damping`]: `--damping`, or a move record's fit), or the fit is
//!   refused;
//! - τ from the phase's slope, determined when ω_max τ is some degrees;
//! - the resonance and anti-resonance only when the band holds them; a fit that puts either
//!   outside the measured band, or determines it worse than [`super::MAX_RELATIVE_STDERR`], is
//!   refused with the band to measure.
//!
//! **The current loop and the delay.** A first-order current loop of bandwidth f_c lags the
//! phase by atan(f/f_c) ≈ 2π f/(2π f_c): below f_c it is a delay of 1/(2π f_c) (0.16 ms at
//! 1 kHz). Without `current_bandwidth` the fitted τ is therefore the *effective* delay, the
//! transport delay plus that lag; with it, the transport delay alone
//! ([`FrfFit::effective_delay`] is τ + 1/(2π f_c) either way).
//!
//! Pure computation, offline (it allocates): never in the real-time step; no I/O but
//! [`FrfData::from_csv`] of a text the caller read.

use std::f64::consts::{LN_10, PI, TAU};

use num_complex::Complex64;

use super::{numeric_row, IdentifyError, MAX_RELATIVE_STDERR};
use crate::plant::dynamics::{continuous as rigid_or_two_mass, zoh, Mat, PlantDynamics};
use crate::plant::real_world::CompliantLoad;
use crate::plant::Plant;

/// A mode's damping ratio whose standard error exceeds this fraction of itself is not determined
/// (ζ shows only in the few points near the peak; the frequencies are held to
/// [`MAX_RELATIVE_STDERR`]).
pub const MAX_RELATIVE_STDERR_ZETA: f64 = 0.5;

/// The two-mass fit's starting damping ratios.
const ZETA_STARTS: [f64; 1] = [0.05];

/// The floor of 1 − γ² in a point's weight: at most √(1/10⁻⁴) = 100, a point trusted to 1 % in
/// magnitude (0.09 dB) and 0.57° in phase. Above that the coherence estimate speaks of the
/// measurement noise alone, while the model's own error (quantisation, friction, what the drive
/// does beyond the model) is about that large; with a floor of 10⁻⁶ the weights of points of
/// γ² = 0.99974 and 0.9999998 differed 16-fold and a vcan0 measurement whose figures differed
/// from the simulated rig's by hundredths of a dB fitted a two-mass J of ± 35 %.
const COHERENCE_FLOOR: f64 = 1e-4;

/// The plant model fitted.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Model {
    /// `J θ'' + B θ' = M` (the time-domain fit of [`super::identify`]; from a response: J, B).
    #[default]
    Rigid,
    /// Rigid with a transport delay τ of the torque.
    RigidDelay,
    /// Two masses behind a compliant shaft, with the delay.
    TwoMass,
}

impl Model {
    /// The name on the command line.
    pub fn word(self) -> &'static str {
        match self {
            Model::Rigid => "rigid",
            Model::RigidDelay => "rigid-delay",
            Model::TwoMass => "two-mass",
        }
    }

    /// From the command line's name.
    pub fn parse(s: &str) -> Result<Self, IdentifyError> {
        match s {
            "rigid" => Ok(Model::Rigid),
            "rigid-delay" => Ok(Model::RigidDelay),
            "two-mass" => Ok(Model::TwoMass),
            _ => Err(IdentifyError::Options(format!(
                "the model is rigid, rigid-delay or two-mass, not {s:?}"
            ))),
        }
    }

    fn has_delay(self) -> bool {
        self != Model::Rigid
    }
}

/// Measured points of the plant as the loop sees it.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct FrfData {
    /// ω, rad/s.
    pub w: Vec<f64>,
    /// P(jω) = Θ/M, rad/(N·m).
    pub p: Vec<Complex64>,
    /// γ² of each point.
    pub coherence: Vec<f64>,
}

impl FrfData {
    /// Points from their magnitude (dB), phase (degrees) and coherence.
    pub fn push(&mut self, w: f64, p_db: f64, p_deg: f64, coherence: f64) {
        self.w.push(w);
        self.p.push(Complex64::from_polar(
            10f64.powf(p_db / 20.0),
            p_deg.to_radians(),
        ));
        self.coherence.push(coherence);
    }

    /// Read the points of `ctl bode`'s DIR/bode.csv or `bode --record --out`'s measured.csv:
    /// the columns `w_rad_s` (or `w`), `p_db`, `p_deg`, `coherence`, found by name.
    pub fn from_csv(text: &str) -> Result<Self, IdentifyError> {
        let mut lines = text
            .lines()
            .enumerate()
            .filter(|(_, l)| !l.trim().is_empty());
        let Some((_, header)) = lines.next() else {
            return Err(IdentifyError::Parse(
                "the response is empty (no header line)".into(),
            ));
        };
        let names: Vec<&str> = header.split(',').map(str::trim).collect();
        let find = |want: &[&str]| names.iter().position(|n| want.contains(n));
        let cols = [
            find(&["w_rad_s", "w"]),
            find(&["p_db"]),
            find(&["p_deg"]),
            find(&["coherence"]),
        ];
        let wanted = ["w_rad_s", "p_db", "p_deg", "coherence"];
        let missing: Vec<String> = cols
            .iter()
            .zip(wanted)
            .filter(|(c, _)| c.is_none())
            .map(|(_, w)| format!("`{w}`"))
            .collect();
        if !missing.is_empty() {
            return Err(IdentifyError::MissingColumns {
                missing: missing.join(", "),
                header: format!(
                    "{} — a measured response (`ctl bode`'s bode.csv, `bode --record --out`'s measured.csv) has w_rad_s,p_db,p_deg,…,coherence",
                    header.trim()
                ),
            });
        }
        let idx: Vec<usize> = cols.iter().map(|c| c.unwrap_or(0)).collect();
        let mut d = FrfData::default();
        for (i, line) in lines {
            let v: [f64; 4] = numeric_row(i, line, &idx, &wanted)?;
            if v[0] <= 0.0 {
                return Err(IdentifyError::Parse(format!(
                    "line {}: ω must be > 0 rad/s, got {}",
                    i + 1,
                    v[0]
                )));
            }
            d.push(v[0], v[1], v[2], v[3]);
        }
        Ok(d)
    }

    /// Append another measurement's points (two bands, say).
    pub fn extend(&mut self, other: &FrfData) {
        self.w.extend(&other.w);
        self.p.extend(&other.p);
        self.coherence.extend(&other.coherence);
    }

    /// Number of points.
    pub fn len(&self) -> usize {
        self.w.len()
    }

    /// Whether it has no points.
    pub fn is_empty(&self) -> bool {
        self.w.is_empty()
    }
}

/// Options of [`fit_frf`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FrfOptions {
    /// The model.
    pub model: Model,
    /// The loop's period T_s, s.
    pub period: f64,
    /// Whole periods between the cycle's torque and the drive applying it (`[drive].torque_apply`:
    /// 0 on receipt, 1 at the next SYNC); the measured P includes them.
    pub whole_periods: u32,
    /// The drive's current-loop bandwidth, Hz, modelled as a first-order lag (`None`: not
    /// modelled; the fitted delay is then the effective one).
    pub current_bandwidth: Option<f64>,
    /// B held at this value, N·m·s/rad (`None`: fitted, refused if the band does not determine it).
    pub damping: Option<f64>,
    /// Points of lower coherence are left out.
    pub min_coherence: f64,
}

impl FrfOptions {
    /// The defaults for `model` at the period `period`.
    pub fn new(model: Model, period: f64) -> Self {
        Self {
            model,
            period,
            whole_periods: 0,
            current_bandwidth: None,
            damping: None,
            min_coherence: 0.5,
        }
    }
}

/// The two-mass figures.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Resonance {
    /// f_a = ω_a/2π, Hz.
    pub anti_hz: f64,
    /// f_r = ω_r/2π, Hz.
    pub resonance_hz: f64,
    /// ζ_r.
    pub zeta: f64,
    /// The load: J_l, k, d.
    pub load: CompliantLoad,
}

/// Standard errors of a response fit (same units; `None` where not fitted).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct FrfStdErrors {
    /// J, kg·m².
    pub inertia: f64,
    /// B (`None`: held).
    pub damping: Option<f64>,
    /// τ, s.
    pub delay: Option<f64>,
    /// f_a, Hz.
    pub anti_hz: Option<f64>,
    /// f_r, Hz.
    pub resonance_hz: Option<f64>,
    /// ζ_r.
    pub zeta: Option<f64>,
    /// J_l, kg·m².
    pub load_inertia: Option<f64>,
    /// k, N·m/rad.
    pub stiffness: Option<f64>,
    /// d, N·m·s/rad.
    pub shaft_damping: Option<f64>,
}

/// A fitted response model.
#[derive(Debug, Clone, PartialEq)]
pub struct FrfFit {
    /// The model.
    pub model: Model,
    /// J (the whole axis) and B.
    pub plant: Plant,
    /// Whether B was held (not fitted).
    pub damping_held: bool,
    /// τ, s (0 for rigid): the transport delay, or the effective one without a current loop.
    pub delay: f64,
    /// τ + 1/(2π f_c) (τ without a current loop): the delay a plant without a current loop
    /// (`[plant]`'s) should carry.
    pub effective_delay: f64,
    /// The current loop modelled, Hz.
    pub current_bandwidth: Option<f64>,
    /// The two-mass figures (two-mass only).
    pub resonance: Option<Resonance>,
    /// Standard errors.
    pub stderr: FrfStdErrors,
    /// Points used.
    pub points: usize,
    /// The measured band of the points used, rad/s.
    pub band: [f64; 2],
    /// rms magnitude misfit over the points used (unweighted), dB.
    pub rms_db: f64,
    /// rms phase misfit, degrees.
    pub rms_deg: f64,
    /// Levenberg–Marquardt iterations of the last refinement (after the starts).
    pub iterations: usize,
}

impl FrfFit {
    /// `[plant]`'s optional parts for the offline tools (delay `effective_delay`, valid only
    /// below the period; the load for two-mass).
    pub fn dynamics(&self) -> PlantDynamics {
        PlantDynamics {
            transport_delay: self.effective_delay,
            load: self.resonance.map(|r| r.load),
        }
    }
}

/// The parameter vector: ln J, B, τ, ln ω_a, ln ω_r, ln ζ.
const NP: usize = 6;

#[derive(Debug, Clone, Copy)]
struct Params([f64; NP]);

impl Params {
    fn j(&self) -> f64 {
        self.0[0].exp()
    }
    fn load(&self, model: Model) -> Option<CompliantLoad> {
        if model != Model::TwoMass {
            return None;
        }
        let j = self.j();
        let (wa, wr, zeta) = (self.0[3].exp(), self.0[4].exp(), self.0[5].exp());
        let jm = j * (wa / wr).powi(2);
        let jl = j - jm;
        Some(CompliantLoad {
            inertia: jl,
            stiffness: jl * wa * wa,
            damping: 2.0 * zeta * wr / (1.0 / jm + 1.0 / jl),
        })
    }
}

/// The discretised plant: Φ, Γ_b, Γ_a and the whole periods of delay.
struct Discrete {
    phi: Mat,
    gb: Vec<f64>,
    ga: Vec<f64>,
    whole: u32,
    ts: f64,
}

/// The continuous state matrix and input vector: (θ_m, ω_m[, θ_m − θ_l, ω_l][, i]).
fn continuous(
    plant: &Plant,
    load: Option<CompliantLoad>,
    current_hz: Option<f64>,
) -> (Mat, Vec<f64>) {
    // The plant's own (plant::dynamics), the current loop's state appended.
    let (mut a, mut input) = rigid_or_two_mass(plant, load);
    if let Some(f) = current_hz {
        // i' = ω_c (u − i); the motor's torque is i.
        let wc = TAU * f;
        let n = a.len();
        for (row, g) in a.iter_mut().zip(&input) {
            row.push(*g);
        }
        let mut last = vec![0.0; n + 1];
        last[n] = -wc;
        a.push(last);
        input = vec![0.0; n + 1];
        input[n] = wc;
    }
    (a, input)
}

impl Discrete {
    fn new(
        plant: &Plant,
        load: Option<CompliantLoad>,
        delay: f64,
        current_hz: Option<f64>,
        ts: f64,
        whole: u32,
    ) -> Self {
        let (a, b) = continuous(plant, load, current_hz);
        let tau = delay.max(0.0);
        let n = (tau / ts).floor();
        let delta = (tau - n * ts).clamp(0.0, ts);
        let (phi, _) = zoh(&a, &b, ts);
        let (phi_late, gb) = zoh(&a, &b, ts - delta);
        let ga = if delta > 0.0 {
            let (_, g_early) = zoh(&a, &b, delta);
            phi_late
                .iter()
                .map(|r| r.iter().zip(&g_early).map(|(x, y)| x * y).sum())
                .collect()
        } else {
            vec![0.0; a.len()]
        };
        Self {
            phi,
            gb,
            ga,
            whole: whole + n as u32,
            ts,
        }
    }

    /// P(ω): motor position per torque.
    fn at(&self, w: f64) -> Complex64 {
        let n = self.phi.len();
        let z = Complex64::from_polar(1.0, w * self.ts);
        let zi = z.inv();
        // (zI − Φ) x = Γ_b + Γ_a z⁻¹, by Gaussian elimination with partial pivoting.
        let mut m: Vec<Vec<Complex64>> = (0..n)
            .map(|i| {
                let mut row: Vec<Complex64> = (0..n)
                    .map(|j| {
                        let d = if i == j { z } else { Complex64::new(0.0, 0.0) };
                        d - self.phi[i][j]
                    })
                    .collect();
                row.push(self.gb[i] + self.ga[i] * zi);
                row
            })
            .collect();
        for c in 0..n {
            let p = (c..n)
                .max_by(|&a, &b| m[a][c].norm().total_cmp(&m[b][c].norm()))
                .unwrap_or(c);
            m.swap(c, p);
            let d = m[c][c];
            let (top, rest) = m.split_at_mut(c + 1);
            let pivot = &top[c];
            for row in rest.iter_mut() {
                let f = row[c] / d;
                if f != Complex64::new(0.0, 0.0) {
                    for (x, &v) in row[c..].iter_mut().zip(&pivot[c..]) {
                        *x -= f * v;
                    }
                }
            }
        }
        let mut x = vec![Complex64::new(0.0, 0.0); n];
        for r in (0..n).rev() {
            let mut s = m[r][n];
            for k in r + 1..n {
                s -= m[r][k] * x[k];
            }
            x[r] = s / m[r][r];
        }
        x[0] * zi.powu(self.whole)
    }
}

/// The plant as the loop sees it at `w`, rad/s (module documentation): `plant` with `load`, the
/// torque delayed `delay` s (any length) and lagged by a current loop of `current_hz`, at the
/// period `ts` with `whole` more periods of `[drive].torque_apply`.
pub fn model_response(
    plant: &Plant,
    load: Option<CompliantLoad>,
    delay: f64,
    current_hz: Option<f64>,
    ts: f64,
    whole: u32,
    w: f64,
) -> Complex64 {
    Discrete::new(plant, load, delay, current_hz, ts, whole).at(w)
}

/// The fitting problem over the points kept.
struct Problem<'a> {
    w: Vec<f64>,
    p: Vec<Complex64>,
    weight: Vec<f64>,
    opts: &'a FrfOptions,
    /// Which of the NP parameters are free.
    free: Vec<usize>,
}

impl Problem<'_> {
    fn plant(&self, q: &Params) -> Plant {
        Plant {
            inertia: q.j(),
            damping: q.0[1],
        }
    }

    fn valid(&self, q: &Params) -> bool {
        q.0.iter().all(|x| x.is_finite())
            && q.0[1] >= 0.0
            && q.0[2] >= 0.0
            && (self.opts.model != Model::TwoMass || q.0[4] > q.0[3] + 1e-9)
    }

    fn residuals(&self, q: &Params, out: &mut Vec<f64>) {
        out.clear();
        let d = Discrete::new(
            &self.plant(q),
            q.load(self.opts.model),
            if self.opts.model.has_delay() {
                q.0[2]
            } else {
                0.0
            },
            self.opts.current_bandwidth,
            self.opts.period,
            self.opts.whole_periods,
        );
        for ((&w, &p), &g) in self.w.iter().zip(&self.p).zip(&self.weight) {
            let e = (d.at(w) / p).ln();
            out.push(g * e.re);
            out.push(g * e.im);
        }
    }

    fn ssr(&self, q: &Params) -> f64 {
        let mut r = Vec::new();
        self.residuals(q, &mut r);
        r.iter().map(|x| x * x).sum()
    }

    fn step_of(&self, q: &Params, i: usize) -> f64 {
        match i {
            1 => 1e-4 * q.0[1].abs().max(q.j() * 1e-2),
            2 => 1e-4 * self.opts.period,
            _ => 1e-5,
        }
    }

    /// The Jacobian of the residuals over the free parameters (central differences), row-major.
    fn jacobian(&self, q: &Params, rows: usize) -> Vec<f64> {
        let nf = self.free.len();
        let mut jac = vec![0.0; rows * nf];
        let (mut rp, mut rm) = (Vec::new(), Vec::new());
        for (c, &i) in self.free.iter().enumerate() {
            let h = self.step_of(q, i);
            let mut up = *q;
            let mut dn = *q;
            up.0[i] += h;
            dn.0[i] -= h;
            // One-sided at a bound (B, τ ≥ 0).
            let (dn, span) = if (i == 1 || i == 2) && dn.0[i] < 0.0 {
                (*q, h)
            } else {
                (dn, 2.0 * h)
            };
            self.residuals(&up, &mut rp);
            self.residuals(&dn, &mut rm);
            for r in 0..rows {
                jac[r * nf + c] = (rp[r] - rm[r]) / span;
            }
        }
        jac
    }

    /// Levenberg–Marquardt from `q`: the optimum, its SSR and the iterations.
    fn solve(&self, mut q: Params, max_iter: usize) -> (Params, f64, usize) {
        let nf = self.free.len();
        let mut r = Vec::new();
        self.residuals(&q, &mut r);
        let rows = r.len();
        let mut ssr: f64 = r.iter().map(|x| x * x).sum();
        let mut lambda = 1e-3;
        let mut it = 0;
        while it < max_iter {
            it += 1;
            let jac = self.jacobian(&q, rows);
            let (a, g) = normal(&jac, &r, rows, nf);
            let d: Vec<f64> = (0..nf).map(|i| a[i * nf + i].sqrt().max(1e-300)).collect();
            let mut improved = false;
            let mut converged = false;
            while lambda < 1e12 {
                let mut m = vec![0.0; nf * nf];
                for i in 0..nf {
                    for j in 0..nf {
                        m[i * nf + j] = a[i * nf + j] / (d[i] * d[j]);
                    }
                    m[i * nf + i] += lambda;
                }
                let mut step: Vec<f64> = (0..nf).map(|i| -g[i] / d[i]).collect();
                if !super::cholesky(&mut m, nf) {
                    lambda *= 10.0;
                    continue;
                }
                super::cholesky_solve(&m, nf, &mut step);
                let mut t = q;
                for (c, &i) in self.free.iter().enumerate() {
                    t.0[i] += step[c] / d[c];
                }
                // B and τ projected onto ≥ 0.
                t.0[1] = t.0[1].max(0.0);
                t.0[2] = t.0[2].max(0.0);
                if !self.valid(&t) {
                    lambda *= 10.0;
                    continue;
                }
                let s = self.ssr(&t);
                if s.is_finite() && s <= ssr {
                    converged = (ssr - s) <= 1e-12 * ssr.max(1e-300)
                        || (0..nf).all(|c| (step[c] / d[c]).abs() < 1e-10);
                    q = t;
                    ssr = s;
                    self.residuals(&q, &mut r);
                    lambda = (lambda / 10.0).max(1e-12);
                    improved = true;
                    break;
                }
                lambda *= 10.0;
            }
            if !improved || converged {
                break;
            }
        }
        (q, ssr, it)
    }
}

/// `AᵀA` and `Aᵀr`.
fn normal(jac: &[f64], r: &[f64], rows: usize, nf: usize) -> (Vec<f64>, Vec<f64>) {
    let mut a = vec![0.0; nf * nf];
    let mut g = vec![0.0; nf];
    for k in 0..rows {
        let row = &jac[k * nf..(k + 1) * nf];
        for i in 0..nf {
            g[i] += row[i] * r[k];
            for j in 0..nf {
                a[i * nf + j] += row[i] * row[j];
            }
        }
    }
    (a, g)
}

fn hz(w: f64) -> f64 {
    w / TAU
}

/// What to measure instead, appended to refusals.
fn measure_advice(ts: f64) -> String {
    format!(
        "measure with `fracaxis ctl bode --excite torque --band W1:W2 --out DIR` over a band that holds the anti-resonance and the resonance (up to {:.0} rad/s at T_s = {ts} s; two bands may be given as two --frf)",
        crate::axis::excitation::BAND_TOP_SHARE * PI / ts
    )
}

/// `σ² (AᵀA)⁻¹` of the free parameters at `q` (row-major, and their number); `None` when the
/// normal matrix is singular.
fn covariance(problem: &Problem, q: &Params, ssr: f64) -> Option<(Vec<f64>, usize)> {
    let nf = problem.free.len();
    let mut r = Vec::new();
    problem.residuals(q, &mut r);
    let rows = r.len();
    let jac = problem.jacobian(q, rows);
    let (a, _) = normal(&jac, &r, rows, nf);
    let d: Vec<f64> = (0..nf).map(|i| a[i * nf + i].sqrt()).collect();
    if d.iter().any(|x| !(*x > 0.0 && x.is_finite())) {
        return None;
    }
    let mut m = vec![0.0; nf * nf];
    for i in 0..nf {
        for j in 0..nf {
            m[i * nf + j] = a[i * nf + j] / (d[i] * d[j]);
        }
    }
    if !super::cholesky(&mut m, nf) {
        return None;
    }
    let sigma2 = ssr / (rows as f64 - nf as f64).max(1.0);
    let mut cov = vec![0.0; nf * nf];
    for c in 0..nf {
        let mut e = vec![0.0; nf];
        e[c] = 1.0;
        super::cholesky_solve(&m, nf, &mut e);
        for k in 0..nf {
            cov[k * nf + c] = sigma2 * e[k] / (d[k] * d[c]);
        }
    }
    Some((cov, nf))
}

/// Fit `opts.model` to the measured points (module documentation).
pub fn fit_frf(data: &FrfData, opts: &FrfOptions) -> Result<FrfFit, IdentifyError> {
    let ts = opts.period;
    if !(ts.is_finite() && ts > 0.0) {
        return Err(IdentifyError::Options(format!(
            "the period must be positive, got {ts} s"
        )));
    }
    if let Some(f) = opts.current_bandwidth {
        if !(f.is_finite() && f > 0.0) {
            return Err(IdentifyError::Options(format!(
                "the current-loop bandwidth must be positive, got {f} Hz"
            )));
        }
    }
    if let Some(b) = opts.damping {
        if !(b.is_finite() && b >= 0.0) {
            return Err(IdentifyError::Options(format!(
                "the damping held must be ≥ 0, got {b} N·m·s/rad"
            )));
        }
    }
    if !(0.0..1.0).contains(&opts.min_coherence) {
        return Err(IdentifyError::Options(format!(
            "the least coherence of a point used must be 0 … 1 (excluded), got {}",
            opts.min_coherence
        )));
    }
    let nyquist = PI / ts;
    let keep: Vec<usize> = (0..data.len())
        .filter(|&i| data.coherence[i] >= opts.min_coherence && data.w[i] < nyquist)
        .collect();
    let free: Vec<usize> = match opts.model {
        Model::Rigid => vec![0, 1],
        Model::RigidDelay => vec![0, 1, 2],
        Model::TwoMass => vec![0, 1, 2, 3, 4, 5],
    }
    .into_iter()
    .filter(|&i| !(i == 1 && opts.damping.is_some()))
    .collect();
    // Two residuals a point; at least two points more than the parameters.
    if keep.len() < free.len() / 2 + 2 || keep.len() < 3 {
        return Err(IdentifyError::NotExciting(format!(
            "{} of {} measured points have coherence ≥ {} below the Nyquist frequency: too few for the {} model's {} parameters; {}",
            keep.len(),
            data.len(),
            opts.min_coherence,
            opts.model.word(),
            free.len(),
            measure_advice(ts)
        )));
    }
    let problem = Problem {
        w: keep.iter().map(|&i| data.w[i]).collect(),
        p: keep.iter().map(|&i| data.p[i]).collect(),
        weight: keep
            .iter()
            .map(|&i| {
                let g = data.coherence[i].min(1.0);
                (g / (1.0 - g).max(COHERENCE_FLOOR)).sqrt()
            })
            .collect(),
        opts,
        free,
    };
    let (w_lo, w_hi) = problem
        .w
        .iter()
        .fold((f64::INFINITY, 0.0_f64), |(a, b), &w| (a.min(w), b.max(w)));

    // J from the magnitude (1/(|P| ω²), the median), B held or 0, τ from several starts.
    let mut js: Vec<f64> = problem
        .w
        .iter()
        .zip(&problem.p)
        .map(|(w, p)| 1.0 / (p.norm() * w * w))
        .collect();
    js.sort_by(f64::total_cmp);
    let j0 = js[js.len() / 2];
    let b0 = opts.damping.unwrap_or(0.0);
    let with_free = |free: Vec<usize>| Problem {
        free,
        opts,
        w: problem.w.clone(),
        p: problem.p.clone(),
        weight: problem.weight.clone(),
    };
    // Stage 1: J and τ, B held at its value or 0, the rigid plant (with the delay, when fitted).
    let rigid_opts = FrfOptions {
        model: if opts.model == Model::Rigid {
            Model::Rigid
        } else {
            Model::RigidDelay
        },
        ..*opts
    };
    let rigid = Problem {
        opts: &rigid_opts,
        ..with_free(if opts.model.has_delay() {
            vec![0, 2]
        } else {
            vec![0]
        })
    };
    let delays: &[f64] = if opts.model.has_delay() {
        &[0.0, 0.25, 0.5, 1.0, 2.0]
    } else {
        &[0.0]
    };
    let mut best: Option<(Params, f64, usize)> = None;
    for &f in delays {
        let start = Params([j0.ln(), b0, f * ts, 0.0, 0.0, 0.0]);
        let got = rigid.solve(start, 100);
        if best.as_ref().is_none_or(|b| got.1 < b.1) {
            best = Some(got);
        }
    }
    let (mut q, mut ssr, mut iterations) = best.unwrap_or((Params([0.0; NP]), f64::INFINITY, 0));
    // Stage 2 (two-mass): a grid of starts, ω_r across the band, ω_a/ω_r, ζ; B still held.
    let held: Vec<usize> = problem.free.iter().copied().filter(|&i| i != 1).collect();
    if opts.model == Model::TwoMass {
        let stage = with_free(held.clone());
        let mut best: Option<(Params, f64, usize)> = None;
        let grid = 16;
        for g in 0..grid {
            let wr = w_lo * (w_hi / w_lo).powf(g as f64 / (grid - 1) as f64);
            for ratio in [0.4, 0.7, 0.9] {
                for zeta in ZETA_STARTS {
                    let start = Params([
                        q.0[0],
                        q.0[1],
                        q.0[2],
                        (ratio * wr).ln(),
                        wr.ln(),
                        f64::ln(zeta),
                    ]);
                    let got = stage.solve(start, 40);
                    if best.as_ref().is_none_or(|b| got.1 < b.1) {
                        best = Some(got);
                    }
                }
            }
        }
        if let Some(b) = best {
            (q, ssr, iterations) = stage.solve(b.0, 300);
        }
    } else {
        (q, ssr, iterations) = with_free(held).solve(q, 300);
    }
    // Stage 3: B freed only if the response determines it (its standard error at this fit,
    // with every other parameter free too).
    if opts.damping.is_none() {
        let j = q.j();
        let scale = q.0[1].abs().max(j / 100.0);
        let se = covariance(&problem, &q, ssr).map(|(cov, nf)| {
            let c = problem.free.iter().position(|&i| i == 1).unwrap_or(0);
            cov[c * nf + c].max(0.0).sqrt()
        });
        match se {
            Some(se) if se <= MAX_RELATIVE_STDERR * scale => {
                (q, ssr, iterations) = problem.solve(q, 300);
            }
            _ => {
                return Err(IdentifyError::NotExciting(format!(
                    "the measured band {w_lo:.1} … {w_hi:.1} rad/s does not determine the damping B ({}; it shows in the phase \
                     only near ω = B/J, far below a servo's band): hold it with --damping B, or give the move record it was \
                     identified from with --record (its time-domain fit determines B)",
                    se.map_or("no information".into(), |se| format!("± {se:.1e} N·m·s/rad at B = {:.2e}", q.0[1]))
                )));
            }
        }
    }

    // Standard errors.
    let nf = problem.free.len();
    let ill = || {
        IdentifyError::NotExciting(format!(
            "the measured response does not tell the {} model's parameters apart (ill-conditioned normal matrix); {}",
            opts.model.word(),
            measure_advice(ts)
        ))
    };
    let (cov, _) = covariance(&problem, &q, ssr).ok_or_else(ill)?;
    // The standard error of a derived figure by its gradient over the free parameters.
    let se_of = |f: &dyn Fn(&Params) -> f64| -> f64 {
        let g: Vec<f64> = problem
            .free
            .iter()
            .map(|&i| {
                let h = problem.step_of(&q, i);
                let (mut up, mut dn) = (q, q);
                up.0[i] += h;
                dn.0[i] -= h;
                (f(&up) - f(&dn)) / (2.0 * h)
            })
            .collect();
        let mut s = 0.0;
        for i in 0..nf {
            for j in 0..nf {
                s += g[i] * cov[i * nf + j] * g[j];
            }
        }
        s.max(0.0).sqrt()
    };
    let j = q.j();
    let b = q.0[1];
    let se_j = se_of(&|p| p.j());
    if se_j > MAX_RELATIVE_STDERR * j {
        return Err(IdentifyError::NotExciting(format!(
            "the measured response does not determine the inertia: J = {j:.4e} ± {se_j:.1e} kg·m²; {}",
            measure_advice(ts)
        )));
    }
    let se_b = opts.damping.is_none().then(|| se_of(&|p| p.0[1]));
    let tau = if opts.model.has_delay() { q.0[2] } else { 0.0 };
    let se_tau = opts.model.has_delay().then(|| se_of(&|p| p.0[2]));
    if let Some(se) = se_tau {
        let scale = tau.max(0.1 * ts);
        if se > MAX_RELATIVE_STDERR * scale {
            return Err(IdentifyError::NotExciting(format!(
                "the measured band {w_lo:.1} … {w_hi:.1} rad/s does not determine the delay: τ = {:.4} ± {:.1e} ms (its phase ω τ is too small over the band, or the points too few or noisy); measure higher: {}",
                1e3 * tau,
                1e3 * se,
                measure_advice(ts)
            )));
        }
    }
    let mut stderr = FrfStdErrors {
        inertia: se_j,
        damping: se_b,
        delay: se_tau,
        ..Default::default()
    };
    let resonance = match q.load(opts.model) {
        None => None,
        Some(load) => {
            let (wa, wr, zeta) = (q.0[3].exp(), q.0[4].exp(), q.0[5].exp());
            let (se_a, se_r, se_z) = (
                wa * se_of(&|p| p.0[3]),
                wr * se_of(&|p| p.0[4]),
                zeta * se_of(&|p| p.0[5]),
            );
            let inside = |x: f64| x >= w_lo / 1.05 && x <= w_hi * 1.05;
            if !inside(wa) || !inside(wr) {
                return Err(IdentifyError::NotExciting(format!(
                    "the fit puts the anti-resonance at {:.2} Hz and the resonance at {:.2} Hz, not both inside the measured band {:.2} … {:.2} Hz: the response does not determine them; {}",
                    hz(wa),
                    hz(wr),
                    hz(w_lo),
                    hz(w_hi),
                    measure_advice(ts)
                )));
            }
            if se_a > MAX_RELATIVE_STDERR * wa || se_r > MAX_RELATIVE_STDERR * wr {
                return Err(IdentifyError::NotExciting(format!(
                    "the measured response does not determine the shaft's frequencies: anti-resonance {:.2} ± {:.2} Hz, resonance {:.2} ± {:.2} Hz; {}",
                    hz(wa),
                    hz(se_a),
                    hz(wr),
                    hz(se_r),
                    measure_advice(ts)
                )));
            }
            if se_z > MAX_RELATIVE_STDERR_ZETA * zeta {
                return Err(IdentifyError::NotExciting(format!(
                    "the measured response does not determine the mode's damping: ζ = {zeta:.4} ± {se_z:.1e}; measure more points near the resonance ({:.2} Hz): a narrower --band around it, given as a second --frf",
                    hz(wr)
                )));
            }
            stderr.anti_hz = Some(hz(se_a));
            stderr.resonance_hz = Some(hz(se_r));
            stderr.zeta = Some(se_z);
            let model = opts.model;
            stderr.load_inertia = Some(se_of(&|p| p.load(model).map_or(0.0, |l| l.inertia)));
            stderr.stiffness = Some(se_of(&|p| p.load(model).map_or(0.0, |l| l.stiffness)));
            stderr.shaft_damping = Some(se_of(&|p| p.load(model).map_or(0.0, |l| l.damping)));
            Some(Resonance {
                anti_hz: hz(wa),
                resonance_hz: hz(wr),
                zeta,
                load,
            })
        }
    };
    // The unweighted misfit, dB and degrees.
    let disc = Discrete::new(
        &problem.plant(&q),
        q.load(opts.model),
        tau,
        opts.current_bandwidth,
        ts,
        opts.whole_periods,
    );
    let (mut sdb, mut sdeg) = (0.0, 0.0);
    for (&w, &p) in problem.w.iter().zip(&problem.p) {
        let e = (disc.at(w) / p).ln();
        sdb += (20.0 / LN_10 * e.re).powi(2);
        sdeg += e.im.to_degrees().powi(2);
    }
    let n = problem.w.len() as f64;
    Ok(FrfFit {
        model: opts.model,
        plant: Plant {
            inertia: j,
            damping: b,
        },
        damping_held: opts.damping.is_some(),
        delay: tau,
        effective_delay: tau + opts.current_bandwidth.map_or(0.0, |f| 1.0 / (TAU * f)),
        current_bandwidth: opts.current_bandwidth,
        resonance,
        stderr,
        points: problem.w.len(),
        band: [w_lo, w_hi],
        rms_db: (sdb / n).sqrt(),
        rms_deg: (sdeg / n).sqrt(),
        iterations,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::plant::dynamics::DiscretePlant;

    fn poly(c: &[f64], x: Complex64) -> Complex64 {
        c.iter()
            .rev()
            .fold(Complex64::new(0.0, 0.0), |s, &a| s * x + a)
    }

    /// The resolvent here against the transfer function of `DiscretePlant` (Faddeev–LeVerrier).
    #[test]
    fn the_resolvent_is_the_discrete_plants_transfer_function() {
        let plant = Plant {
            inertia: 1.04e-3,
            damping: 1.45e-3,
        };
        let load = CompliantLoad {
            inertia: 0.74e-3,
            stiffness: 190.0,
            damping: 0.02,
        };
        let ts = 1e-3;
        for (load, delay) in [
            (None, 0.0),
            (None, 0.4e-3),
            (Some(load), 0.0),
            (Some(load), 0.5e-3),
        ] {
            let dp = DiscretePlant::new(
                &plant,
                &PlantDynamics {
                    transport_delay: delay,
                    load,
                },
                ts,
            );
            for w in [3.0, 100.0, 507.0, 942.0, 2000.0, 3000.0] {
                let x = Complex64::from_polar(1.0, -w * ts);
                let want = poly(&dp.numerator, x) / poly(&dp.denominator, x);
                let got = model_response(&plant, load, delay, None, ts, 0, w);
                assert!(
                    (got / want - 1.0).norm() < 1e-9,
                    "{got} vs {want} at {w} ({load:?}, {delay})"
                );
                // A delay of a whole period more is one more x.
                let late = model_response(&plant, load, delay + ts, None, ts, 0, w);
                assert!((late / (want * x) - 1.0).norm() < 1e-9);
            }
        }
    }

    /// A fast current loop changes nothing; a 1 kHz one adds atan(f/f_c) of lag where the hold's
    /// and the sampling's effects are small (ω T_s ≪ 1).
    #[test]
    fn the_current_loop_is_a_first_order_lag() {
        let plant = Plant {
            inertia: 1.04e-3,
            damping: 1.45e-3,
        };
        let ts = 1e-4;
        for w in [20.0, 200.0, 600.0] {
            let p = model_response(&plant, None, 0.0, None, ts, 0, w);
            let fast = model_response(&plant, None, 0.0, Some(1e7), ts, 0, w);
            assert!((fast / p - 1.0).norm() < 1e-5);
            let lag = model_response(&plant, None, 0.0, Some(1000.0), ts, 0, w);
            let want = Complex64::new(1.0, w / (TAU * 1000.0)).inv();
            assert!(
                (lag / p / want - 1.0).norm() < 0.05 * w * ts + 1e-6,
                "{} vs {want}",
                lag / p
            );
        }
    }

    /// A deterministic noise in [−1, 1] (a hash of the index).
    fn noise(i: usize) -> f64 {
        let mut x = (i as u64 + 1).wrapping_mul(0x9E37_79B9_7F4A_7C15);
        x ^= x >> 31;
        x = x.wrapping_mul(0xBF58_476D_1CE4_E5B9);
        x ^= x >> 29;
        2.0 * (x >> 11) as f64 / (1u64 << 53) as f64 - 1.0
    }

    /// `DiscretePlant`'s response (the other method) at 12 log-spaced points of `lo … hi` rad/s,
    /// with ±0.05 dB and ±0.3° of noise.
    fn measured(dp: &DiscretePlant, ts: f64, lo: f64, hi: f64) -> FrfData {
        let mut data = FrfData::default();
        for i in 0..12 {
            let w = lo * (hi / lo).powf(i as f64 / 11.0);
            let x = Complex64::from_polar(1.0, -w * ts);
            let p = poly(&dp.numerator, x) / poly(&dp.denominator, x);
            data.push(
                w,
                20.0 * p.norm().log10() + 0.05 * noise(2 * i),
                p.arg().to_degrees() + 0.3 * noise(2 * i + 1),
                0.99,
            );
        }
        data
    }

    /// Noisy points of `DiscretePlant` give back its parameters within four standard errors
    /// (and the standard errors are those of the noise: a few per mille).
    #[test]
    fn a_two_mass_response_gives_back_its_plant() {
        let plant = Plant {
            inertia: 1.04e-3,
            damping: 1.45e-3,
        };
        let load = CompliantLoad {
            inertia: 0.74e-3,
            stiffness: 190.0,
            damping: 0.02,
        };
        let ts = 1e-3;
        let delay = 0.5e-3;
        let dynamics = PlantDynamics {
            transport_delay: delay,
            load: Some(load),
        };
        let dp = DiscretePlant::new(&plant, &dynamics, ts);
        let data = measured(&dp, ts, 300.0, 1500.0);
        let mut opts = FrfOptions::new(Model::TwoMass, ts);
        // B does not show above 300 rad/s: refused, then held.
        let e = fit_frf(&data, &opts).unwrap_err();
        assert!(e.to_string().contains("--damping"), "{e}");
        opts.damping = Some(plant.damping);
        let f = fit_frf(&data, &opts).unwrap();
        let r = f.resonance.unwrap();
        let se = f.stderr;
        let (wa, wr) = dynamics.resonances(plant.inertia).unwrap();
        let close = |got: f64, want: f64, se: f64, what: &str| {
            eprintln!("{what}: {got:.6e} ± {se:.2e}, true {want:.6e}");
            assert!(
                (got - want).abs() < 4.0 * se,
                "{what}: {got} vs {want} ± {se}"
            );
            assert!(se < 0.01 * want, "{what}: ± {se}");
        };
        close(r.anti_hz, hz(wa), se.anti_hz.unwrap(), "f_a");
        close(r.resonance_hz, hz(wr), se.resonance_hz.unwrap(), "f_r");
        close(f.delay, delay, se.delay.unwrap(), "τ");
        close(f.plant.inertia, plant.inertia, se.inertia, "J");
        close(r.load.stiffness, load.stiffness, se.stiffness.unwrap(), "k");
        close(
            r.load.inertia,
            load.inertia,
            se.load_inertia.unwrap(),
            "J_l",
        );
        assert!((r.load.damping - load.damping).abs() < 4.0 * se.shaft_damping.unwrap());
        assert!(
            f.rms_db < 0.1 && f.rms_deg < 0.5,
            "{} dB {}°",
            f.rms_db,
            f.rms_deg
        );
        // The rigid model with its delay cannot fit the resonance: its misfit is tens of dB.
        // (refused as not determined, or a misfit of several dB).
        let rigid = fit_frf(
            &data,
            &FrfOptions {
                model: Model::RigidDelay,
                ..opts
            },
        );
        if let Ok(rigid) = rigid {
            assert!(rigid.rms_db > 3.0, "{}", rigid.rms_db);
        }
        // A band below the anti-resonance does not determine the shaft.
        let low = measured(&dp, ts, 30.0, 300.0);
        let e = fit_frf(&low, &opts).unwrap_err();
        assert!(e.to_string().contains("--band"), "{e}");
    }

    #[test]
    fn the_csv_of_ctl_bode_is_read_by_name() {
        let d = FrfData::from_csv("w_rad_s,p_db,p_deg,model_p_db,model_p_deg,l_db,l_deg,s_db,t_db,coherence\n10,-20,-180,0,0,0,0,0,0,0.99\n").unwrap();
        assert_eq!(d.w, vec![10.0]);
        assert!((d.p[0] - Complex64::new(-0.1, 0.0)).norm() < 1e-12);
        assert_eq!(d.coherence, vec![0.99]);
        let e = FrfData::from_csv("w,p_db\n1,2\n").unwrap_err();
        assert!(e.to_string().contains("`p_deg`, `coherence`"), "{e}");
    }
}
