//! What `[plant]` may add to the rigid `J θ'' + B θ' = M` for the offline analysis: a transport
//! delay of the torque and a load behind a compliant shaft (two masses, one resonance) — and the
//! exact discrete transfer function of that plant under a zero-order hold.
//!
//! The mechanics are those of [`super::real_world`] (the encoder reads the motor):
//! `J_m θ_m'' = M(t − δ) − B θ_m' − k(θ_m − θ_l) − d(θ_m' − θ_l')`,
//! `J_l θ_l'' = k(θ_m − θ_l) + d(θ_m' − θ_l')`, `J_m = J − J_l`, with the delay `0 ≤ δ < T_s`.
//! Written in the states `(θ_m, θ_m', θ_m − θ_l, θ_l')` (rigid: `(θ, θ')`) the state matrix has a
//! zero first column, so the rigid mode's integrator stays exact: `Φ = e^{AT_s}` is
//! `[[1, r], [0, S]]` and `det(zI − Φ) = (z − 1)·det(zI − S)`.
//!
//! Over one period the torque `M_{k−1}` acts for `δ`, then `M_k` for `T_s − δ`:
//! `x_{k+1} = Φ x_k + Γ_b M_k + Γ_a M_{k−1}`, `Γ_b = Γ(T_s − δ)`, `Γ_a = Φ(T_s − δ) Γ(δ)`
//! (`Φ(h)`, `Γ(h)` from one matrix exponential of the augmented `[[A, b], [0, 0]]`). In
//! `x = z⁻¹`: `G(x) = N(x)/D(x)` with `D(x) = (1 − x)·Σ a_k x^k` (the coefficients of
//! `det(zI − S)`) and `N(x) = x[γ₀ Σ a_k x^k + Σ_k (r B_k γ_r) x^{k+1}]` for each `Γ`, the second
//! one more period late, where `B_k` are the Faddeev–LeVerrier matrices of the adjugate of
//! `zI − S`. The rigid plant without delay gives `x(g₁ + g₂x)/((1 − x)(1 − φx))`, the closed
//! form of [`crate::control::sampled`]; `tests/plant_dynamics.rs` checks the delayed rigid
//! plant against its modified z-transform and the two-mass plant against the impulse response
//! of [`super::real_world::AxisModel`] (Runge–Kutta, another method).
//!
//! Pure computation, offline (it allocates): never in the real-time step.

use super::real_world::CompliantLoad;
use super::Plant;

/// The optional parts of `[plant]` beyond J and B.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct PlantDynamics {
    /// δ, s: the time from the torque's application to its effect on the motor (0 ≤ δ < T_s).
    pub transport_delay: f64,
    /// A load behind a compliant shaft (`None`: the rigid rotor).
    pub load: Option<CompliantLoad>,
}

impl PlantDynamics {
    /// The rigid rotor without delay: the paper's plant.
    pub const RIGID: Self = Self {
        transport_delay: 0.0,
        load: None,
    };

    /// No delay and no load?
    pub fn is_rigid(&self) -> bool {
        self.transport_delay == 0.0 && self.load.is_none()
    }

    /// The shaft's anti-resonance `√(k/J_l)` and resonance `√(k J/(J_m J_l))`, rad/s, for the
    /// axis of total inertia `inertia`; `None` without a load.
    pub fn resonances(&self, inertia: f64) -> Option<(f64, f64)> {
        self.load.map(|l| {
            let jm = inertia - l.inertia;
            (
                (l.stiffness / l.inertia).sqrt(),
                (l.stiffness * inertia / (jm * l.inertia)).sqrt(),
            )
        })
    }
}

pub(crate) type Mat = Vec<Vec<f64>>;

fn mat_mul(a: &Mat, b: &Mat) -> Mat {
    let n = a.len();
    let m = b[0].len();
    let mut c = vec![vec![0.0; m]; n];
    for i in 0..n {
        for k in 0..b.len() {
            let x = a[i][k];
            if x == 0.0 {
                continue;
            }
            for j in 0..m {
                c[i][j] += x * b[k][j];
            }
        }
    }
    c
}

/// `e^{M}` by scaling and squaring with a Taylor series (the matrices here are at most 5×5).
pub(crate) fn expm(m: &Mat) -> Mat {
    let n = m.len();
    let norm = m
        .iter()
        .map(|r| r.iter().map(|x| x.abs()).sum::<f64>())
        .fold(0.0, f64::max);
    let mut s = 0u32;
    while norm * 0.5f64.powi(s as i32) > 0.25 && s < 200 {
        s += 1;
    }
    let scale = 0.5f64.powi(s as i32);
    let a: Mat = m
        .iter()
        .map(|r| r.iter().map(|x| x * scale).collect())
        .collect();
    let mut out: Mat = (0..n)
        .map(|i| (0..n).map(|j| f64::from(u8::from(i == j))).collect())
        .collect();
    let mut term = out.clone();
    for k in 1..=24 {
        term = mat_mul(&term, &a);
        let inv = 1.0 / k as f64;
        for row in term.iter_mut() {
            for x in row.iter_mut() {
                *x *= inv;
            }
        }
        for (o, t) in out.iter_mut().zip(&term) {
            for (x, y) in o.iter_mut().zip(t) {
                *x += y;
            }
        }
    }
    for _ in 0..s {
        out = mat_mul(&out, &out);
    }
    out
}

/// The continuous state matrix and input vector in the states of the module documentation.
pub(crate) fn continuous(plant: &Plant, load: Option<CompliantLoad>) -> (Mat, Vec<f64>) {
    let (j, b) = (plant.inertia, plant.damping);
    match load {
        None => (vec![vec![0.0, 1.0], vec![0.0, -b / j]], vec![0.0, 1.0 / j]),
        Some(l) => {
            let jm = j - l.inertia;
            let (k, d, jl) = (l.stiffness, l.damping, l.inertia);
            // (θ_m, ω_m, φ = θ_m − θ_l, ω_l)
            (
                vec![
                    vec![0.0, 1.0, 0.0, 0.0],
                    vec![0.0, -(b + d) / jm, -k / jm, d / jm],
                    vec![0.0, 1.0, 0.0, -1.0],
                    vec![0.0, d / jl, k / jl, -d / jl],
                ],
                vec![0.0, 1.0 / jm, 0.0, 0.0],
            )
        }
    }
}

/// `Φ(h)` and `Γ(h) = ∫₀ʰ e^{As} ds b` from the exponential of the augmented matrix.
pub(crate) fn zoh(a: &Mat, b: &[f64], h: f64) -> (Mat, Vec<f64>) {
    let n = a.len();
    let mut m = vec![vec![0.0; n + 1]; n + 1];
    for i in 0..n {
        for j in 0..n {
            m[i][j] = a[i][j] * h;
        }
        m[i][n] = b[i] * h;
    }
    let e = expm(&m);
    let phi = e[..n].iter().map(|r| r[..n].to_vec()).collect();
    let gamma = e[..n].iter().map(|r| r[n]).collect();
    (phi, gamma)
}

/// The ZOH plant's `G(x) = N(x)/D(x)`, `x = z⁻¹`, ascending coefficients (module documentation):
/// motor position per torque, the transport delay and the load included.
#[derive(Debug, Clone, PartialEq)]
pub struct DiscretePlant {
    /// `N(x)`; `N(0) = 0` (at least one period from torque to position).
    pub numerator: Vec<f64>,
    /// `D(x)`, `D(0) = 1`, with the factor `(1 − x)` of the rigid mode.
    pub denominator: Vec<f64>,
}

impl DiscretePlant {
    /// The exact ZOH transfer function of `plant` with `dynamics` at the period `ts`.
    /// `dynamics.transport_delay` must lie in `[0, ts)` (the configuration checks it).
    pub fn new(plant: &Plant, dynamics: &PlantDynamics, ts: f64) -> Self {
        let (a, b) = continuous(plant, dynamics.load);
        let n = a.len();
        let delta = dynamics.transport_delay.clamp(0.0, ts);
        let (phi, _) = zoh(&a, &b, ts);
        let (phi_late, gamma_late) = zoh(&a, &b, ts - delta);
        let gamma_b = gamma_late;
        let gamma_a: Vec<f64> = if delta > 0.0 {
            let (_, g_early) = zoh(&a, &b, delta);
            phi_late
                .iter()
                .map(|r| r.iter().zip(&g_early).map(|(x, y)| x * y).sum())
                .collect()
        } else {
            vec![0.0; n]
        };
        // Φ = [[1, r], [0, S]]: S the lower-right block, r the first row's rest.
        let m = n - 1;
        let s: Mat = phi[1..].iter().map(|row| row[1..].to_vec()).collect();
        let r: Vec<f64> = phi[0][1..].to_vec();
        // Faddeev–LeVerrier: B_0 = I, a_k = −tr(S B_{k−1})/k, B_k = S B_{k−1} + a_k I.
        let mut coeffs = vec![1.0];
        let mut bk: Mat = (0..m)
            .map(|i| (0..m).map(|j| f64::from(u8::from(i == j))).collect())
            .collect();
        let mut adj = vec![bk.clone()];
        for k in 1..=m {
            let sb = mat_mul(&s, &bk);
            let ak = -(0..m).map(|i| sb[i][i]).sum::<f64>() / k as f64;
            coeffs.push(ak);
            if k < m {
                bk = sb;
                for (i, row) in bk.iter_mut().enumerate() {
                    row[i] += ak;
                }
                adj.push(bk.clone());
            }
        }
        let mut numerator = vec![0.0; m + 3];
        for (gamma, late) in [(&gamma_b, 0usize), (&gamma_a, 1)] {
            if gamma.iter().all(|&g| g == 0.0) {
                continue;
            }
            for (k, &ak) in coeffs.iter().enumerate() {
                numerator[1 + late + k] += gamma[0] * ak;
            }
            for (k, bk) in adj.iter().enumerate() {
                let v: f64 = (0..m)
                    .map(|i| r[i] * (0..m).map(|j| bk[i][j] * gamma[1 + j]).sum::<f64>())
                    .sum();
                numerator[2 + late + k] += v;
            }
        }
        while numerator.len() > 2 && numerator.last() == Some(&0.0) {
            numerator.pop();
        }
        let mut denominator = vec![0.0; coeffs.len() + 1];
        for (k, &c) in coeffs.iter().enumerate() {
            denominator[k] += c;
            denominator[k + 1] -= c;
        }
        Self {
            numerator,
            denominator,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_matrix_exponential_of_a_rotation_is_cos_and_sin() {
        let w = 3.7;
        let e = expm(&vec![vec![0.0, w], vec![-w, 0.0]]);
        assert!((e[0][0] - w.cos()).abs() < 1e-13 && (e[0][1] - w.sin()).abs() < 1e-13);
        assert!((e[1][0] + w.sin()).abs() < 1e-13 && (e[1][1] - w.cos()).abs() < 1e-13);
    }

    #[test]
    fn the_rigid_plant_without_delay_is_the_zoh_steps_closed_form() {
        let p = Plant {
            inertia: 1.04e-3,
            damping: 1.45e-3,
        };
        let ts = 0.006;
        let d = DiscretePlant::new(&p, &PlantDynamics::RIGID, ts);
        let a = p.damping / p.inertia;
        let phi = (-a * ts).exp();
        // θ after one held unit torque from rest, then the free motion's coefficients.
        let g1 = (ts / a - (1.0 - phi) / (a * a)) / p.inertia;
        let tau = (1.0 - phi) / a;
        let g2 = tau * (1.0 - phi) / (a * p.inertia) - g1 * phi;
        let want_d = [1.0, -(1.0 + phi), phi];
        assert_eq!(d.denominator.len(), 3);
        for (x, y) in d.denominator.iter().zip(want_d) {
            assert!((x - y).abs() < 1e-13, "{:?}", d.denominator);
        }
        assert!(d.numerator[0] == 0.0);
        assert!(
            (d.numerator[1] - g1).abs() < 1e-12 * g1,
            "{:?}",
            d.numerator
        );
        assert!(
            (d.numerator[2] - g2).abs() < 1e-12 * g1,
            "{:?}",
            d.numerator
        );
    }
}
