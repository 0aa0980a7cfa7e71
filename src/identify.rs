//! Plant identification from a recorded move: J, B and optionally a Coulomb torque c of
//! `J θ'' + B θ' + c·sign θ' = M`, fitted by output error to a move record of the daemon.
//!
//! What it is for: a user with a new axis records a move (`fracaxis ctl identify`, or any move
//! with acceleration and cruise) and gets the `[plant]` table every other tool needs, with
//! standard errors. `fracaxis identify` is its command line; `ctl identify` calls [`identify`] on
//! the record it just made.
//!
//! The model, sample by sample (period `h`): the torque recorded at instant k, `M_k`, is held over
//! one period (zero-order hold) — over `[k h, (k+1) h)` when the drive applies it on receipt, over
//! `[(k+1) h, (k+2) h)` when it applies it at the next SYNC ([`TorqueApply`]). Between samples the
//! axis moves as `J θ'' + B θ' + c·sign θ' = M`, propagated exactly ([`AxisModel::step`]): the
//! closed-form ZOH solution of [`crate::plant`] while the speed keeps its sign, the instant the
//! speed reaches zero found in closed form, and stiction there — at rest the axis stays while
//! `|M| ≤ c`, and breaks away in the direction of M otherwise.
//!
//! The fit (output error): the model's θ is simulated from the recorded M and compared with the
//! recorded θ; `Σ (θ_sim − θ_rec)²` is minimised over (J, B[, c]) by Levenberg–Marquardt with
//! forward-difference sensitivities (the initial position's is exactly 1). Equation error — least
//! squares on J θ'' + B θ' + c sign θ' = M with θ'' and θ' taken from differences of the recorded θ —
//! is biased by the noise of those differences (a few % frictionless at half-count noise, tens of %
//! with friction) and only gives the starting guess.
//!
//! Long records (multiple shooting): the plant has a free integrator, so a simulation over many
//! seconds accumulates any model error (a disturbance, a stick-slip decided the other way) into a
//! drift that swamps the fit. The record is therefore cut into segments of
//! [`IdentifyOptions::segment`] seconds (1 s by default; the last piece joins the one before if
//! shorter than half of that); each segment is simulated from its own initial position and speed,
//! which are fitted too (two nuisance parameters per segment; the speed's starting value is the
//! slope of a quadratic fitted to the segment's first samples). J, B and c are common to all.
//! The torque recorded before a segment's first sample is known, so nothing else is lost.
//!
//! Standard errors: `σ² (Aᵀ A)⁻¹` at the optimum, A the Jacobian of the residuals over all
//! parameters (the segments' included), `σ² = Σ r² / (N − P)`. They assume white measurement noise
//! (quantisation, encoder noise); unmodelled effects make them optimistic.
//!
//! A record that does not excite the plant — too short, the axis at rest, a torque that never
//! changes, or parameters the record does not determine (relative standard error above
//! [`MAX_RELATIVE_STDERR`]) — is refused with an [`IdentifyError`] that says which move to make.
//!
//! Pure computation, offline: it allocates and may take a moment; it must never be called from
//! the real-time loop, never read or write files itself except through [`Record::read`], and never
//! guess a parameter it could not determine (it refuses instead).

use std::path::Path;

use thiserror::Error;

pub mod autotune;
pub mod frequency;

use crate::config::TorqueApply;
use crate::daemon::records::{COL_T, COL_THETA, COL_TORQUE, CSV_COLUMNS};
use crate::plant::{Plant, PlantState};

/// A recorded move: one row per control period, the columns identification uses.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Record {
    /// t, s (the daemon writes k·Ts).
    pub t: Vec<f64>,
    /// θ as measured, rad.
    pub theta: Vec<f64>,
    /// M as commanded (and sent to the drive), N·m.
    pub torque: Vec<f64>,
}

/// The fewest samples a record must have.
pub const MIN_SAMPLES: usize = 50;
/// Below this span of θ (rad) the axis is taken to be at rest (≈ 167 counts at 2²⁰/rev).
pub const MIN_THETA_SPAN: f64 = 1e-3;
/// A parameter whose standard error exceeds this fraction of its scale is not determined by the
/// record, which is then refused. The scales: J itself; |B| but at least J/(100 s); c but at least
/// 1 % of the record's largest |M|.
pub const MAX_RELATIVE_STDERR: f64 = 0.05;

/// Options of [`identify`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct IdentifyOptions {
    /// Sample period, s; `None`: the t column's spacing (which must be uniform).
    pub period: Option<f64>,
    /// When the drive applied each recorded torque.
    pub torque_apply: TorqueApply,
    /// Fit a Coulomb torque c (with stiction) as well as J and B.
    pub friction: bool,
    /// Length of the multiple-shooting segments, s (see the module documentation).
    pub segment: f64,
}

impl Default for IdentifyOptions {
    fn default() -> Self {
        Self {
            period: None,
            torque_apply: TorqueApply::OnReceipt,
            friction: false,
            segment: 1.0,
        }
    }
}

/// Standard errors of the identified parameters (same units).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StdErrors {
    /// Of J, kg·m².
    pub inertia: f64,
    /// Of B, N·m·s/rad.
    pub damping: f64,
    /// Of c, N·m (`None` without friction).
    pub coulomb: Option<f64>,
}

/// The identified model and how well it fits.
#[derive(Debug, Clone, PartialEq)]
pub struct Identified {
    /// J and B.
    pub plant: Plant,
    /// c, N·m (`None` unless asked for).
    pub coulomb: Option<f64>,
    /// Standard errors of J, B, c.
    pub stderr: StdErrors,
    /// Root-mean-square of θ_sim − θ_rec at the optimum, rad.
    pub rms_rad: f64,
    /// Number of residuals (recorded θ samples) used.
    pub samples: usize,
    /// The period used, s.
    pub period: f64,
    /// Multiple-shooting segments.
    pub segments: usize,
    /// Levenberg–Marquardt iterations.
    pub iterations: usize,
    /// The equation-error starting guess: J, B, c.
    pub start: (Plant, Option<f64>),
}

/// Why a record cannot be read or identified.
#[derive(Debug, Error, PartialEq)]
pub enum IdentifyError {
    /// The CSV lacks columns; names them.
    #[error("the record has no column {missing} (its header: {header}); a move record (the daemon's, or `fracaxis sim --out`'s) has {}", CSV_COLUMNS.join(","))]
    MissingColumns {
        /// The missing names, e.g. "`M`".
        missing: String,
        /// The header as found.
        header: String,
    },
    /// A cell is not a number, or the file is not a CSV.
    #[error("{0}")]
    Parse(String),
    /// t is not uniformly spaced.
    #[error("{0}")]
    NonUniform(String),
    /// The record cannot identify the plant; says what to record instead.
    #[error("{0}")]
    NotExciting(String),
    /// A bad option.
    #[error("{0}")]
    Options(String),
}

/// What to record instead, appended to refusals.
fn advice(cruise: f64) -> String {
    format!(
        "run `fracaxis ctl identify`, or record a move with an acceleration, a cruise of at least {} s and a deceleration",
        fmt_s(cruise)
    )
}

fn fmt_s(s: f64) -> String {
    if s >= 10.0 {
        format!("{s:.0}")
    } else {
        format!("{:.2}", s.max(0.01))
    }
}

impl Record {
    /// A record from its columns (all the same length).
    pub fn new(t: Vec<f64>, theta: Vec<f64>, torque: Vec<f64>) -> Self {
        Self { t, theta, torque }
    }

    /// Number of samples.
    pub fn len(&self) -> usize {
        self.t.len()
    }

    /// Whether it has no samples.
    pub fn is_empty(&self) -> bool {
        self.t.is_empty()
    }

    /// Parse a daemon move record (CSV with a header line). Columns are found by name
    /// (`t`, `theta`, `M`; others are ignored), so their order and extra columns do not matter.
    pub fn from_csv(text: &str) -> Result<Self, IdentifyError> {
        let mut lines = text
            .lines()
            .enumerate()
            .filter(|(_, l)| !l.trim().is_empty());
        let Some((_, header)) = lines.next() else {
            return Err(IdentifyError::Parse(
                "the record is empty (no header line)".into(),
            ));
        };
        let names: Vec<&str> = header.split(',').map(str::trim).collect();
        let find = |want: &str| names.iter().position(|n| *n == want);
        let wanted = [COL_T, COL_THETA, COL_TORQUE];
        let missing: Vec<String> = wanted
            .iter()
            .filter(|w| find(w).is_none())
            .map(|w| format!("`{w}`"))
            .collect();
        if !missing.is_empty() {
            return Err(IdentifyError::MissingColumns {
                missing: missing.join(", "),
                header: header.trim().to_string(),
            });
        }
        let idx: Vec<usize> = wanted.iter().map(|w| find(w).unwrap_or(0)).collect();
        let mut r = Record::default();
        for (i, line) in lines {
            let v: [f64; 3] = numeric_row(i, line, &idx, &wanted)?;
            r.t.push(v[0]);
            r.theta.push(v[1]);
            r.torque.push(v[2]);
        }
        Ok(r)
    }

    /// Read a record file ([`Record::from_csv`]); errors name the file.
    pub fn read(path: &Path) -> Result<Self, IdentifyError> {
        let text = std::fs::read_to_string(path)
            .map_err(|e| IdentifyError::Parse(format!("cannot read {}: {e}", path.display())))?;
        Self::from_csv(&text).map_err(|e| IdentifyError::Parse(format!("{}: {e}", path.display())))
    }

    /// The t column's spacing, checked uniform (within 10⁻⁶ of a period): a gap means the
    /// record misses samples, whose torque is unknown.
    pub fn period(&self) -> Result<f64, IdentifyError> {
        if self.t.len() < 2 {
            return Err(IdentifyError::NotExciting(format!(
                "the record has {} sample(s): too short; {}",
                self.t.len(),
                advice(1.0)
            )));
        }
        let n = self.t.len() - 1;
        let h = (self.t[n] - self.t[0]) / n as f64;
        if !(h.is_finite() && h > 0.0) {
            return Err(IdentifyError::NonUniform(format!(
                "the t column does not increase (from {} to {} s)",
                self.t[0], self.t[n]
            )));
        }
        // The reference spacing is the median step, not the mean: one gap moves the mean off
        // every step and would be reported at the first one.
        let mut steps: Vec<f64> = self.t.windows(2).map(|w| w[1] - w[0]).collect();
        steps.sort_by(f64::total_cmp);
        let median = steps[n / 2];
        for k in 0..n {
            let d = self.t[k + 1] - self.t[k];
            if (d - median).abs() > 1e-6 * median + 1e-12 * self.t[k + 1].abs() {
                return Err(IdentifyError::NonUniform(format!(
                    "the t column is not uniformly spaced: {d} s between data rows {} and {} (t = {} and {} s) where the record's spacing is {median} s \
                     (missing samples: the daemon's queue was full, see `missing` in moves.jsonl); record the move again",
                    k + 1,
                    k + 2,
                    self.t[k],
                    self.t[k + 1],
                )));
            }
        }
        Ok(h)
    }
}

/// `J θ'' + B θ' + c·sign θ' = M` with stiction at θ' = 0, stepped exactly over a period with the
/// torque held.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct AxisModel {
    /// J and B.
    pub plant: Plant,
    /// c ≥ 0, N·m.
    pub coulomb: f64,
}

impl AxisModel {
    /// One exact step of `h` s from `state` with `torque` held. At rest (speed exactly 0) the axis
    /// stays while `|torque| ≤ c`; a speed that reaches 0 within the step stops there and the rest
    /// of the step starts from rest.
    pub fn step(&self, state: PlantState, torque: f64, h: f64) -> PlantState {
        if self.coulomb == 0.0 {
            return self.plant.step(state, torque, h);
        }
        let mut s = state;
        let mut left = h;
        for _ in 0..4 {
            let dir = if s.speed != 0.0 {
                s.speed.signum()
            } else if torque.abs() <= self.coulomb {
                return s; // stuck for the rest of the step
            } else {
                torque.signum()
            };
            let v = torque - self.coulomb * dir;
            let end = self.plant.step(s, v, left);
            if end.speed * dir > 0.0 || v * dir >= 0.0 {
                return end;
            }
            // The speed reaches 0 within the step: when, in closed form.
            let t0 = self.time_to_rest(s.speed, v).min(left);
            let at = self.plant.step(s, v, t0);
            s = PlantState {
                position: at.position,
                speed: 0.0,
            };
            left -= t0;
            if left <= 0.0 {
                return s;
            }
        }
        s
    }

    /// Time for speed `w` to reach 0 under the constant net torque `v` (opposed to `w`).
    fn time_to_rest(&self, w: f64, v: f64) -> f64 {
        let j = self.plant.inertia;
        let b = self.plant.damping;
        // ω(t) = ω e^{−bt/j} + (v/b)(1 − e^{−bt/j}) = 0  ⇔  t = (j/b) ln(1 − ω b / v).
        let x = -w * b / v;
        if x.abs() < 1e-12 {
            -w * j / v
        } else {
            (j / b) * x.ln_1p()
        }
    }
}

/// One multiple-shooting segment: samples `start .. start + len`.
#[derive(Debug, Clone, Copy)]
struct Segment {
    start: usize,
    len: usize,
}

/// The fitting problem: the recorded θ, the torque applied over each interval, the segments.
struct Problem<'a> {
    theta: &'a [f64],
    /// `applied[k]`: the torque over `[k h, (k+1) h)`.
    applied: Vec<f64>,
    h: f64,
    segments: Vec<Segment>,
    friction: bool,
}

impl Problem<'_> {
    /// Global parameters: J, B[, c].
    fn globals(&self) -> usize {
        if self.friction {
            3
        } else {
            2
        }
    }

    fn params(&self) -> usize {
        self.globals() + 2 * self.segments.len()
    }

    fn model(&self, p: &[f64]) -> AxisModel {
        AxisModel {
            plant: Plant {
                inertia: p[0],
                damping: p[1],
            },
            coulomb: if self.friction { p[2] } else { 0.0 },
        }
    }

    /// θ_sim − θ_rec over one segment into `out` (len of the segment).
    fn segment_residuals(&self, m: &AxisModel, seg: Segment, x0: (f64, f64), out: &mut [f64]) {
        let zoh = (m.coulomb == 0.0).then(|| m.plant.zoh(self.h));
        let mut s = PlantState {
            position: x0.0,
            speed: x0.1,
        };
        for (i, o) in out.iter_mut().enumerate().take(seg.len) {
            let k = seg.start + i;
            *o = s.position - self.theta[k];
            if i + 1 < seg.len {
                let u = self.applied[k];
                s = match &zoh {
                    Some(z) => z.apply(s, u),
                    None => m.step(s, u, self.h),
                };
            }
        }
    }

    fn residuals(&self, p: &[f64], out: &mut [f64]) {
        let m = self.model(p);
        let g = self.globals();
        let mut off = 0;
        for (i, seg) in self.segments.iter().enumerate() {
            let x0 = (p[g + 2 * i], p[g + 2 * i + 1]);
            self.segment_residuals(&m, *seg, x0, &mut out[off..off + seg.len]);
            off += seg.len;
        }
    }

    /// Normal matrix AᵀA and gradient Aᵀr at `p` (r given), A by forward differences.
    fn normal(&self, p: &[f64], r: &[f64], steps: &[f64]) -> (Vec<f64>, Vec<f64>) {
        let np = self.params();
        let g = self.globals();
        let n = r.len();
        // Columns of the global parameters, dense.
        let mut cols = vec![vec![0.0; n]; g];
        let mut q = p.to_vec();
        for (j, col) in cols.iter_mut().enumerate() {
            q[j] = p[j] + steps[j];
            self.residuals(&q, col);
            for (c, ri) in col.iter_mut().zip(r) {
                *c = (*c - ri) / steps[j];
            }
            q[j] = p[j];
        }
        // Each segment's speed column (its position column is 1 on the segment).
        let m = self.model(p);
        let mut wcol = vec![0.0; n];
        let mut off = 0;
        for (i, seg) in self.segments.iter().enumerate() {
            let jw = g + 2 * i + 1;
            let x0 = (p[jw - 1], p[jw] + steps[jw]);
            let out = &mut wcol[off..off + seg.len];
            self.segment_residuals(&m, *seg, x0, out);
            for (c, ri) in out.iter_mut().zip(&r[off..off + seg.len]) {
                *c = (*c - ri) / steps[jw];
            }
            off += seg.len;
        }
        let mut a = vec![0.0; np * np];
        let mut b = vec![0.0; np];
        let mut row = vec![0.0; g + 2];
        let mut idx = vec![0usize; g + 2];
        off = 0;
        for (i, seg) in self.segments.iter().enumerate() {
            for k in off..off + seg.len {
                for j in 0..g {
                    row[j] = cols[j][k];
                    idx[j] = j;
                }
                row[g] = 1.0;
                idx[g] = g + 2 * i;
                row[g + 1] = wcol[k];
                idx[g + 1] = g + 2 * i + 1;
                for (x, &ix) in idx.iter().enumerate() {
                    b[ix] += row[x] * r[k];
                    for (y, &iy) in idx.iter().enumerate() {
                        a[ix * np + iy] += row[x] * row[y];
                    }
                }
            }
            off += seg.len;
        }
        (a, b)
    }
}

/// Cholesky factorisation of a symmetric positive-definite `n × n` matrix, in place (lower).
fn cholesky(a: &mut [f64], n: usize) -> bool {
    for j in 0..n {
        let mut d = a[j * n + j];
        for k in 0..j {
            d -= a[j * n + k] * a[j * n + k];
        }
        if !(d > 0.0 && d.is_finite()) {
            return false;
        }
        let d = d.sqrt();
        a[j * n + j] = d;
        for i in j + 1..n {
            let mut s = a[i * n + j];
            for k in 0..j {
                s -= a[i * n + k] * a[j * n + k];
            }
            a[i * n + j] = s / d;
        }
    }
    true
}

fn cholesky_solve(l: &[f64], n: usize, b: &mut [f64]) {
    for i in 0..n {
        let mut s = b[i];
        for k in 0..i {
            s -= l[i * n + k] * b[k];
        }
        b[i] = s / l[i * n + i];
    }
    for i in (0..n).rev() {
        let mut s = b[i];
        for k in i + 1..n {
            s -= l[k * n + i] * b[k];
        }
        b[i] = s / l[i * n + i];
    }
}

/// The equation-error starting guess: least squares on
/// `J θ''_k + B θ'_k + c sign θ'_k = (u_{k−1} + u_k)/2`, θ'' and θ' by central differences of the
/// recorded θ, samples near rest left out of the friction term's regression.
fn equation_error(p: &Problem, friction: bool) -> Option<(f64, f64, f64)> {
    let h = p.h;
    let th = p.theta;
    let g = if friction { 3 } else { 2 };
    let mut a = vec![0.0; g * g];
    let mut b = vec![0.0; g];
    let mut rows = 0;
    for seg in &p.segments {
        for k in seg.start + 1..seg.start + seg.len - 1 {
            let acc = (th[k + 1] - 2.0 * th[k] + th[k - 1]) / (h * h);
            let w = (th[k + 1] - th[k - 1]) / (2.0 * h);
            let m = 0.5 * (p.applied[k - 1] + p.applied[k]);
            let mut x = vec![acc, w];
            if friction {
                // Only where the axis clearly moves over both periods.
                let d1 = th[k] - th[k - 1];
                let d2 = th[k + 1] - th[k];
                if d1 * d2 <= 0.0 {
                    continue;
                }
                x.push(w.signum());
            }
            for i in 0..g {
                b[i] += x[i] * m;
                for j in 0..g {
                    a[i * g + j] += x[i] * x[j];
                }
            }
            rows += 1;
        }
    }
    if rows < 2 * g {
        return None;
    }
    // Scale to unit diagonal before factorising.
    let d: Vec<f64> = (0..g).map(|i| a[i * g + i].sqrt()).collect();
    if d.iter().any(|x| x.is_nan() || *x <= 0.0) {
        return None;
    }
    for i in 0..g {
        b[i] /= d[i];
        for j in 0..g {
            a[i * g + j] /= d[i] * d[j];
        }
    }
    if !cholesky(&mut a, g) {
        return None;
    }
    cholesky_solve(&a, g, &mut b);
    let x: Vec<f64> = (0..g).map(|i| b[i] / d[i]).collect();
    Some((x[0], x[1], if friction { x[2] } else { 0.0 }))
}

/// Initial position and speed of a segment: a quadratic fitted to its first samples.
fn initial_state(theta: &[f64], seg: Segment, h: f64) -> (f64, f64) {
    let m = seg.len.min(12);
    // Least squares θ ≈ a + b t + c t² over t = 0, h, …
    let mut s = [[0.0; 3]; 3];
    let mut y = [0.0; 3];
    for i in 0..m {
        let t = i as f64; // in periods
        let v = [1.0, t, t * t];
        for r in 0..3 {
            y[r] += v[r] * theta[seg.start + i];
            for c in 0..3 {
                s[r][c] += v[r] * v[c];
            }
        }
    }
    let mut a: Vec<f64> = s.iter().flatten().copied().collect();
    if m >= 3 && cholesky(&mut a, 3) {
        cholesky_solve(&a, 3, &mut y);
        (y[0], y[1] / h)
    } else {
        (theta[seg.start], 0.0)
    }
}

/// Identify J, B (and c) from a recorded move; see the module documentation for the model, the
/// method and the refusals.
pub fn identify(record: &Record, opts: &IdentifyOptions) -> Result<Identified, IdentifyError> {
    let n = record.len();
    if record.theta.len() != n || record.torque.len() != n {
        return Err(IdentifyError::Parse(
            "the record's columns differ in length".into(),
        ));
    }
    if !(opts.segment.is_finite() && opts.segment > 0.0) {
        return Err(IdentifyError::Options(format!(
            "the segment length must be positive, got {} s",
            opts.segment
        )));
    }
    let spacing = record.period()?;
    let h = match opts.period {
        Some(p) if p.is_finite() && p > 0.0 => p,
        Some(p) => {
            return Err(IdentifyError::Options(format!(
                "--period must be positive, got {p}"
            )))
        }
        None => spacing,
    };
    let delay = match opts.torque_apply {
        TorqueApply::OnReceipt => 0,
        TorqueApply::NextSync => 1,
    };
    let used = n.saturating_sub(delay);
    if used < MIN_SAMPLES {
        return Err(IdentifyError::NotExciting(format!(
            "the record has {n} samples ({} s): too short, identification needs at least {MIN_SAMPLES}; {}",
            fmt_s(n as f64 * h),
            advice(1.0)
        )));
    }
    let (lo, hi) = record
        .theta
        .iter()
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), &x| {
            (a.min(x), b.max(x))
        });
    if hi - lo < MIN_THETA_SPAN {
        return Err(IdentifyError::NotExciting(format!(
            "the axis is at rest in this record (θ spans {:.3e} rad, less than {MIN_THETA_SPAN} rad): nothing to identify; {}",
            hi - lo,
            advice(1.0)
        )));
    }
    let (mlo, mhi) = record.torque[..n - 1 - delay]
        .iter()
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), &x| {
            (a.min(x), b.max(x))
        });
    if mhi == mlo {
        return Err(IdentifyError::NotExciting(format!(
            "the torque never changes in this record (M = {mlo} N·m throughout): J and B cannot be told apart; {}",
            advice(1.0)
        )));
    }

    // The torque over [k h, (k+1) h): M_k on receipt, M_{k−1} at the next SYNC. With a delay the
    // first interval's torque predates the record, so the fit starts one sample later.
    let mut applied = vec![0.0; n];
    for (k, a) in applied.iter_mut().enumerate().take(n - 1).skip(delay) {
        *a = record.torque[k - delay];
    }
    let per_seg = ((opts.segment / h).round() as usize).max(MIN_SAMPLES / 2);
    let mut segments = Vec::new();
    let mut start = delay;
    while start < n {
        let mut len = per_seg.min(n - start);
        if n - (start + len) < per_seg / 2 {
            len = n - start;
        }
        segments.push(Segment { start, len });
        start += len;
    }
    let problem = Problem {
        theta: &record.theta,
        applied,
        h,
        segments,
        friction: opts.friction,
    };
    let g = problem.globals();
    let np = problem.params();
    let duration = used as f64 * h;

    // Starting guess by equation error; a pure inertia from the peak acceleration if it fails.
    let (j0, b0, c0) = equation_error(&problem, opts.friction).unwrap_or((f64::NAN, 0.0, 0.0));
    let j0 = if j0.is_finite() && j0 > 0.0 {
        j0
    } else {
        return Err(IdentifyError::NotExciting(format!(
            "the record does not determine the inertia (its equation-error estimate is {j0:.3e} kg·m²); {}",
            advice(1.0)
        )));
    };
    let b0 = if b0.is_finite() { b0.max(0.0) } else { 0.0 };
    let c0 = if c0.is_finite() { c0.max(0.0) } else { 0.0 };
    let mut p = vec![0.0; np];
    p[0] = j0;
    p[1] = b0;
    if opts.friction {
        p[2] = c0;
    }
    for (i, seg) in problem.segments.iter().enumerate() {
        let (t0, w0) = initial_state(&record.theta, *seg, h);
        p[g + 2 * i] = t0;
        p[g + 2 * i + 1] = w0;
    }
    let m_scale = record
        .torque
        .iter()
        .fold(0.0_f64, |a, &x| a.max(x.abs()))
        .max(1e-12);
    let w_scale = (hi - lo) / duration;

    // Levenberg–Marquardt on the scaled normal equations.
    let mut r = vec![0.0; used];
    problem.residuals(&p, &mut r);
    let mut ssr: f64 = r.iter().map(|x| x * x).sum();
    let mut lambda = 1e-3;
    let mut trial = vec![0.0; used];
    let mut iterations = 0;
    let steps = |p: &[f64]| -> Vec<f64> {
        let mut s = vec![0.0; np];
        s[0] = 1e-6 * p[0];
        s[1] = 1e-6 * p[1].abs().max(p[0] / duration);
        if opts.friction {
            s[2] = 1e-6 * p[2].abs().max(1e-3 * m_scale);
        }
        for i in 0..problem.segments.len() {
            s[g + 2 * i] = 1.0; // unused: the position's sensitivity is exact
            s[g + 2 * i + 1] = 1e-6 * p[g + 2 * i + 1].abs().max(w_scale);
        }
        s
    };
    let mut normal = problem.normal(&p, &r, &steps(&p));
    for _ in 0..200 {
        iterations += 1;
        let (a, grad) = &normal;
        let d: Vec<f64> = (0..np).map(|i| a[i * np + i].sqrt().max(1e-300)).collect();
        let mut improved = false;
        let mut small_step = false;
        while lambda < 1e12 {
            let mut m = vec![0.0; np * np];
            for i in 0..np {
                for j in 0..np {
                    m[i * np + j] = a[i * np + j] / (d[i] * d[j]);
                }
                m[i * np + i] += lambda;
            }
            let mut step: Vec<f64> = (0..np).map(|i| -grad[i] / d[i]).collect();
            if !cholesky(&mut m, np) {
                lambda *= 10.0;
                continue;
            }
            cholesky_solve(&m, np, &mut step);
            let q: Vec<f64> = (0..np).map(|i| p[i] + step[i] / d[i]).collect();
            if q[0].is_nan()
                || q[0] <= 0.0
                || (opts.friction && q[2] < 0.0)
                || q.iter().any(|x| !x.is_finite())
            {
                lambda *= 10.0;
                continue;
            }
            problem.residuals(&q, &mut trial);
            let s: f64 = trial.iter().map(|x| x * x).sum();
            if s.is_finite() && s <= ssr {
                let rel = (ssr - s) / ssr.max(1e-300);
                small_step = rel < 1e-10
                    || (0..np).all(|i| (step[i] / d[i]).abs() <= 1e-10 * p[i].abs().max(1e-300));
                p = q;
                std::mem::swap(&mut r, &mut trial);
                ssr = s;
                lambda = (lambda / 10.0).max(1e-12);
                improved = true;
                break;
            }
            lambda *= 10.0;
        }
        if !improved {
            break;
        }
        normal = problem.normal(&p, &r, &steps(&p));
        if small_step {
            break;
        }
    }

    // Standard errors from the normal matrix at the optimum.
    let (a, _) = &normal;
    let d: Vec<f64> = (0..np).map(|i| a[i * np + i].sqrt()).collect();
    let tau = if p[1] > 0.0 {
        p[0] / p[1]
    } else {
        f64::INFINITY
    };
    let cruise = tau.clamp(0.5, 10.0);
    let ill = || {
        IdentifyError::NotExciting(format!(
            "the record does not excite the plant enough to tell its parameters apart (ill-conditioned normal matrix); {}",
            advice(cruise)
        ))
    };
    if d.iter().any(|x| !(*x > 0.0 && x.is_finite())) {
        return Err(ill());
    }
    let mut m = vec![0.0; np * np];
    for i in 0..np {
        for j in 0..np {
            m[i * np + j] = a[i * np + j] / (d[i] * d[j]);
        }
    }
    if !cholesky(&mut m, np) {
        return Err(ill());
    }
    let dof = (used as f64 - np as f64).max(1.0);
    let sigma2 = ssr / dof;
    let mut se = vec![0.0; g];
    for (i, s) in se.iter_mut().enumerate() {
        let mut e = vec![0.0; np];
        e[i] = 1.0;
        cholesky_solve(&m, np, &mut e);
        *s = (sigma2 * e[i]).sqrt() / d[i];
    }
    let (j, b) = (p[0], p[1]);
    if se[0] > MAX_RELATIVE_STDERR * j {
        return Err(IdentifyError::NotExciting(format!(
            "the record does not determine the inertia: J = {j:.4e} ± {:.1e} kg·m² ({:.0} %); {}",
            se[0],
            100.0 * se[0] / j,
            advice(cruise)
        )));
    }
    // B relative to itself, down to J/(100 s): a time constant above 100 s counts as B = 0.
    let b_scale = b.abs().max(j / 100.0);
    if se[1] > MAX_RELATIVE_STDERR * b_scale {
        return Err(IdentifyError::NotExciting(format!(
            "the record does not determine the damping: B = {b:.4e} ± {:.1e} N·m·s/rad (the move is too short or too slow for B to show); {}",
            se[1],
            advice(cruise)
        )));
    }
    if opts.friction {
        let c_scale = p[2].max(0.01 * m_scale);
        if se[2] > MAX_RELATIVE_STDERR * c_scale {
            return Err(IdentifyError::NotExciting(format!(
                "the record does not determine the Coulomb torque: c = {:.4e} ± {:.1e} N·m (the speed must change sign, or stay one way long enough); {}",
                p[2],
                se[2],
                advice(cruise)
            )));
        }
    }
    Ok(Identified {
        plant: Plant {
            inertia: j,
            damping: b,
        },
        coulomb: opts.friction.then_some(p[2]),
        stderr: StdErrors {
            inertia: se[0],
            damping: se[1],
            coulomb: opts.friction.then(|| se[2]),
        },
        rms_rad: (ssr / used as f64).sqrt(),
        samples: used,
        period: h,
        segments: problem.segments.len(),
        iterations,
        start: (
            Plant {
                inertia: j0,
                damping: b0,
            },
            opts.friction.then_some(c0),
        ),
    })
}

/// The cells `idx` of CSV line `i` (0-based, the header being line 0) as finite numbers, named
/// `wanted` in the errors: a move record's rows and a measured response's alike.
pub(crate) fn numeric_row<const N: usize>(
    i: usize,
    line: &str,
    idx: &[usize],
    wanted: &[&str; N],
) -> Result<[f64; N], IdentifyError> {
    let cells: Vec<&str> = line.split(',').map(str::trim).collect();
    let mut v = [0.0; N];
    for (slot, (&j, name)) in v.iter_mut().zip(idx.iter().zip(wanted)) {
        let cell = cells.get(j).ok_or_else(|| {
            IdentifyError::Parse(format!(
                "line {}: {} cells, no column `{name}`",
                i + 1,
                cells.len()
            ))
        })?;
        *slot = cell
            .parse::<f64>()
            .ok()
            .filter(|x| x.is_finite())
            .ok_or_else(|| {
                IdentifyError::Parse(format!(
                    "line {}: column `{name}` is not a number: {cell:?}",
                    i + 1
                ))
            })?;
    }
    Ok(v)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn friction_step_stops_and_sticks() {
        let m = AxisModel {
            plant: Plant {
                inertia: 1e-3,
                damping: 1e-3,
            },
            coulomb: 0.02,
        };
        // Moving at 1 rad/s, no torque: decelerates at ≈ 20 rad/s² and stops after ≈ 0.05 s.
        let mut s = PlantState {
            position: 0.0,
            speed: 1.0,
        };
        for _ in 0..100 {
            s = m.step(s, 0.0, 1e-3);
        }
        assert_eq!(s.speed, 0.0);
        let tau: f64 = 1.0;
        let stop = tau * (1.0 + 1.0 * 1e-3 / 0.02_f64).ln();
        assert!((stop - 0.04879).abs() < 1e-4);
        // Position at rest: ∫ω = (ω0 − ω∞·...)… check against the closed form.
        let winf = -0.02 / 1e-3;
        let want = winf * stop + (1.0 - winf) * tau * (1.0 - (-stop / tau).exp());
        assert!(
            (s.position - want).abs() < 1e-12,
            "{} vs {want}",
            s.position
        );
        // A torque within c keeps it; a larger one breaks away.
        assert_eq!(m.step(s, 0.019, 1e-3), s);
        assert!(m.step(s, -0.021, 1e-3).speed < 0.0);
    }

    #[test]
    fn csv_is_read_by_header_name() {
        let r = Record::from_csv("M,x,theta,t\n1,9,0.5,0\n2,9,0.25,0.001\n").unwrap();
        assert_eq!(r.t, vec![0.0, 0.001]);
        assert_eq!(r.theta, vec![0.5, 0.25]);
        assert_eq!(r.torque, vec![1.0, 2.0]);
        let e = Record::from_csv("t,theta_ref,e\n0,1,1\n").unwrap_err();
        assert!(e.to_string().contains("`theta`, `M`"), "{e}");
    }
}
