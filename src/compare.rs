//! A fair comparison of the three laws (`fracaxis compare`): each tuned on the same plant, move,
//! period, memory and torque timing to minimise the same objective under the same limits.
//!
//! **The problem.** Minimise e_max, e_mean or the IAE (`Σ|e_k| T_s`) of the simulated move
//! ([`crate::sim`], the ideal DTS with `[drive].torque_apply`) subject to M_max ≤ limit,
//! E_c ≤ limit, a sampled loop ([`SampledLoop`]: the law as it runs, ZOH plant, torque delay)
//! that is stable with M_s ≤ limit. The search variables are the logarithms of the gains relative
//! to a reference PID (`scale`), and for PI^λD^μ the orders λ, μ themselves:
//! - PID: `ln(K_p/K_p⁰)`, `ln(K_i/K_i⁰)`, `ln(K_d/K_d⁰)`;
//! - PII½DD½: the same three and `ln(K_hi/√(K_p⁰K_i⁰))`, `ln(K_hd/√(K_p⁰K_d⁰))`;
//! - PI^λD^μ: `ln(K_p/K_p⁰)`, `ln(K_fi/(K_p⁰(K_i⁰/K_p⁰)^λ))`, `ln(K_fd/(K_p⁰(K_d⁰/K_p⁰)^μ))`, λ, μ
//!   (the normalisation makes λ = 1, μ = 1 the reference PID's integral and derivative); λ and μ
//!   are rounded to multiples of 1/20, the finest commensurate order Matignon's test (run by the
//!   gain gate on the continuous ideal) accepts.
//!
//! Each logarithm ranges over ±ln 10³ (the integral terms' over ±ln 10⁴), λ and μ over
//! [0.05, 1.95]. [`optimise_at_orders`] holds PI^λD^μ's orders where they are given (a running
//! loop's, which cannot change live) and searches its three gains only, by the same
//! normalisation, the orders as given (not rounded).
//!
//! **The search.** Differential evolution, current-to-pbest/1/bin (p = 10 %, F dithered in
//! [0.5, 0.8] per generation, CR = 0.9, bounce-back at the bounds), from a population seeded by a
//! splitmix64 generator (the reference point is one member), then a Nelder–Mead polish (run
//! twice, the second from where the first stopped) of the best. Constraints by Deb's feasibility
//! rules: a feasible candidate beats an infeasible one, two feasible ones compare by the
//! objective, two infeasible ones by their total violation (the relative excesses over the limits
//! summed; an unstable sampled loop counts 1). The polish minimises the objective with an extreme
//! barrier (infeasible points rank above every feasible one, by violation).
//!
//! **Restarts.** Evolution and polish run [`Search::restarts`] times (3 by default), each from its
//! own seed, sharing the evaluation cache; the best is kept and every restart's result is
//! reported. One run is not enough where the optimum sits on a limit: the population then creeps
//! along that limit, and on the paper's axis with the rated 3.4 N·m torque limit the PID's run from
//! seed 1 ended 5.3 % above the exhaustive grid's optimum (`tests/compare.rs`), seed 4's 12 %
//! above, while seeds 2, 3, 5, 6 and 7 reached it (one run each, measured on 2026-12-17; the test
//! checks the best of the default three). The same seed gives the same result.
//!
//! **The cost.** Each generation is simulated as one [`simulate_batch`] (LANES moves per loop);
//! the sampled loop (a winding count and the M_s scan, [`SampledLoop::stable_and_ms`]) is
//! analysed only for candidates within the cheaper M_max and E_c limits; every evaluation is
//! cached by its exact gains.
//!
//! Offline only: allocates freely.

use std::collections::HashMap;

use thiserror::Error;

use crate::control::sampled::{torque_delay, SampledLoop};
use crate::control::{Gains, PiLambdaDMuGains, PidGains, PiiddGains};
use crate::metrics::Metrics;
use crate::sim::{simulate, simulate_batch, SimError, SimSpec};

/// Why a comparison cannot run.
#[derive(Debug, Error)]
pub enum CompareError {
    /// The simulation refused the problem.
    #[error("{0}")]
    Sim(#[from] SimError),
    /// A limit or the reference is unusable.
    #[error("{0}")]
    Problem(String),
}

/// The three laws.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum LawKind {
    /// PID: K_p, K_i, K_d.
    Pid,
    /// PII½DD½: all five gains.
    Piidd,
    /// PI^λD^μ: K_p, K_fi, K_fd, λ, μ.
    PiLambdaDMu,
}

impl LawKind {
    /// The three, in the order reported.
    pub const ALL: [LawKind; 3] = [LawKind::Pid, LawKind::Piidd, LawKind::PiLambdaDMu];

    /// The name as `[controller].law` writes it.
    pub fn name(self) -> &'static str {
        match self {
            LawKind::Pid => "pid",
            LawKind::Piidd => "piidd",
            LawKind::PiLambdaDMu => "pilambdadmu",
        }
    }

    /// The name for people.
    pub fn label(self) -> &'static str {
        match self {
            LawKind::Pid => "PID",
            LawKind::Piidd => "PII½DD½",
            LawKind::PiLambdaDMu => "PI^λD^μ",
        }
    }

    /// Number of search variables.
    pub fn dim(self) -> usize {
        match self {
            LawKind::Pid => 3,
            _ => 5,
        }
    }

    /// The search box, per variable (module documentation).
    pub fn bounds(self) -> Vec<(f64, f64)> {
        let g = (-1e3f64.ln(), 1e3f64.ln());
        let i = (-1e4f64.ln(), 1e4f64.ln());
        match self {
            LawKind::Pid => vec![g, i, g],
            LawKind::Piidd => vec![g, i, i, g, g],
            LawKind::PiLambdaDMu => vec![g, i, g, (0.05, 1.95), (0.05, 1.95)],
        }
    }

    /// The gains at search point `x` around the reference PID `s`.
    pub fn gains(self, s: &PidGains, x: &[f64]) -> Gains {
        match self {
            LawKind::Pid => Gains::Pid(PidGains {
                kp: s.kp * x[0].exp(),
                ki: s.ki * x[1].exp(),
                kd: s.kd * x[2].exp(),
            }),
            LawKind::Piidd => Gains::Piidd(PiiddGains {
                kp: s.kp * x[0].exp(),
                ki: s.ki * x[1].exp(),
                khi: (s.kp * s.ki).sqrt() * x[2].exp(),
                kd: s.kd * x[3].exp(),
                khd: (s.kp * s.kd).sqrt() * x[4].exp(),
            }),
            LawKind::PiLambdaDMu => {
                // Orders on multiples of 1/20, so that Matignon's test (which the gain gate runs
                // on the continuous ideal) applies: it needs a commensurate order 1/n, n ≤ 20.
                let (lambda, mu) = ((x[3] * 20.0).round() / 20.0, (x[4] * 20.0).round() / 20.0);
                pilambdadmu_at(s, x, lambda, mu)
            }
        }
    }
}

/// PI^λD^μ's gains at the first three search variables `x` around the reference PID `s`, at the
/// orders `lambda`, `mu` (module documentation: the normalisation).
pub fn pilambdadmu_at(s: &PidGains, x: &[f64], lambda: f64, mu: f64) -> Gains {
    Gains::PiLambdaDMu(PiLambdaDMuGains {
        kp: s.kp * x[0].exp(),
        kfi: s.kp * (s.ki / s.kp).powf(lambda) * x[1].exp(),
        kfd: s.kp * (s.kd / s.kp).powf(mu) * x[2].exp(),
        lambda,
        mu,
    })
}

/// What is minimised.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Objective {
    /// max |e_k|, rad.
    EMax,
    /// mean |e_k|, rad.
    EMean,
    /// Σ |e_k| T_s, rad·s (e_mean times the move's duration: the same ranking).
    Iae,
}

impl Objective {
    /// The name on the command line.
    pub fn name(self) -> &'static str {
        match self {
            Objective::EMax => "e_max",
            Objective::EMean => "e_mean",
            Objective::Iae => "iae",
        }
    }

    /// Its value for a move of `samples` samples `period` apart.
    pub fn of(self, m: &Metrics, samples: usize, period: f64) -> f64 {
        match self {
            Objective::EMax => m.e_max,
            Objective::EMean => m.e_mean,
            Objective::Iae => m.e_mean * samples as f64 * period,
        }
    }
}

/// The limits every law is held to, absolute.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Limits {
    /// M_max, N·m.
    pub m_max: f64,
    /// E_c, N²·m²·s.
    pub e_c: f64,
    /// The sampled loop's M_s.
    pub ms: f64,
}

/// One comparison's setting.
#[derive(Debug, Clone)]
pub struct Problem {
    /// The move, plant, period, memory, torque limit and torque timing (no quantisation); its
    /// gains are replaced by each candidate's.
    pub spec: SimSpec,
    /// The limits.
    pub limits: Limits,
    /// The objective.
    pub objective: Objective,
    /// The reference PID at the centre of the search box.
    pub scale: PidGains,
}

/// One evaluated gain set.
#[derive(Debug, Clone, PartialEq)]
pub struct Candidate {
    /// The gains.
    pub gains: Gains,
    /// The Table 2 figures of its move.
    pub metrics: Metrics,
    /// Its sampled loop's stability and M_s, if it was analysed (within the cheaper limits).
    pub sampled: Option<(bool, f64)>,
    /// Total violation of the limits (0: feasible).
    pub violation: f64,
    /// The objective.
    pub value: f64,
}

impl Candidate {
    /// Within every limit, sampled loop stable.
    pub fn feasible(&self) -> bool {
        self.violation == 0.0
    }

    /// Deb's rules (module documentation).
    pub fn better_than(&self, other: &Candidate) -> bool {
        match (self.feasible(), other.feasible()) {
            (true, true) => self.value < other.value,
            (true, false) => true,
            (false, true) => false,
            (false, false) => self.violation < other.violation,
        }
    }

    /// The polish's extreme-barrier rank: the objective if feasible, above every feasible value
    /// (by violation) if not.
    fn rank(&self) -> f64 {
        if self.feasible() {
            self.value
        } else {
            1e12 * (1.0 + self.violation)
        }
    }
}

/// The search's settings.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Search {
    /// The generator's seed.
    pub seed: u64,
    /// Population per search variable.
    pub population_per_dim: usize,
    /// Generations of differential evolution.
    pub generations: usize,
    /// Evaluations of each Nelder–Mead run of the polish.
    pub polish_evals: usize,
    /// Independent runs of evolution and polish, each from its own seed (the first from `seed`
    /// itself); the best is kept, and their spread is reported ([`Outcome::restarts`]).
    pub restarts: usize,
}

impl Default for Search {
    fn default() -> Self {
        Self {
            seed: 1,
            population_per_dim: 12,
            generations: 300,
            polish_evals: 600,
            restarts: 3,
        }
    }
}

/// A law's optimum.
#[derive(Debug, Clone)]
pub struct Outcome {
    /// The law.
    pub law: LawKind,
    /// The best candidate found.
    pub best: Candidate,
    /// Its search point (three variables where PI^λD^μ's orders were held).
    pub x: Vec<f64>,
    /// Candidates evaluated (cache hits not counted).
    pub evaluations: usize,
    /// Sampled loops analysed.
    pub analysed: usize,
    /// The objective each restart ended on, in order, `None` where it found nothing feasible: a
    /// wide spread says the search is not reliable on this problem.
    pub restarts: Vec<Option<f64>>,
}

/// Evaluates candidates for one problem: batched simulation, the sampled loop only within the
/// cheaper limits, a cache.
pub struct Evaluator<'a> {
    problem: &'a Problem,
    cache: HashMap<Vec<u64>, Candidate>,
    /// Moves simulated.
    pub simulated: usize,
    /// Sampled loops analysed.
    pub analysed: usize,
}

fn key(g: &Gains) -> Vec<u64> {
    let mut k = vec![match g {
        Gains::Pid(_) => 0,
        Gains::Piidd(_) => 1,
        Gains::PiLambdaDMu(_) => 2,
    }];
    k.extend(g.named().map(|(_, v)| v.to_bits()));
    k
}

impl<'a> Evaluator<'a> {
    /// An empty cache for `problem`.
    pub fn new(problem: &'a Problem) -> Self {
        Self {
            problem,
            cache: HashMap::new(),
            simulated: 0,
            analysed: 0,
        }
    }

    /// Evaluate `gains` (module documentation), in order.
    pub fn evaluate(&mut self, gains: &[Gains]) -> Result<Vec<Candidate>, CompareError> {
        let p = self.problem;
        let mut todo: Vec<Gains> = Vec::new();
        let mut seen = std::collections::HashSet::new();
        for g in gains {
            let k = key(g);
            if !self.cache.contains_key(&k) && seen.insert(k) {
                todo.push(*g);
            }
        }
        let specs: Vec<SimSpec> = todo
            .iter()
            .map(|g| {
                let mut s = p.spec.clone();
                s.controller.gains = *g;
                s
            })
            .collect();
        let metrics = if specs.len() == 1 {
            vec![simulate(&specs[0], false)?.metrics]
        } else {
            simulate_batch(&specs)?
        };
        self.simulated += specs.len();
        let c = &p.spec.controller;
        let delay = torque_delay(p.spec.torque_apply);
        let samples = p.spec.samples();
        for (g, m) in todo.into_iter().zip(metrics) {
            let l = &p.limits;
            let finite = [m.e_max, m.e_mean, m.m_max, m.e_c]
                .iter()
                .all(|v| v.is_finite());
            let mut violation = if finite {
                (m.m_max / l.m_max - 1.0).max(0.0) + (m.e_c / l.e_c - 1.0).max(0.0)
            } else {
                1e6
            };
            let mut sampled = None;
            if violation == 0.0 {
                self.analysed += 1;
                match SampledLoop::new(&g, &p.spec.plant, c.period, c.memory, delay)
                    .and_then(|l| l.with_filter(&c.filter))
                    .and_then(|l| l.with_dynamics(&p.spec.plant_dynamics()))
                {
                    Ok(lp) => {
                        let (stable, ms) = lp.stable_and_ms();
                        sampled = Some((stable, ms));
                        violation += if stable {
                            (ms / l.ms - 1.0).max(0.0)
                        } else {
                            1.0
                        };
                    }
                    Err(_) => violation = 1e6,
                }
            }
            let value = if finite {
                p.objective.of(&m, samples, c.period)
            } else {
                f64::INFINITY
            };
            self.cache.insert(
                key(&g),
                Candidate {
                    gains: g,
                    metrics: m,
                    sampled,
                    violation,
                    value,
                },
            );
        }
        Ok(gains.iter().map(|g| self.cache[&key(g)].clone()).collect())
    }
}

/// splitmix64: small, seeded, reproducible everywhere.
struct Rng(u64);

impl Rng {
    fn next(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }

    /// Uniform in [0, 1).
    fn uniform(&mut self) -> f64 {
        (self.next() >> 11) as f64 / (1u64 << 53) as f64
    }

    /// Uniform in 0..n.
    fn below(&mut self, n: usize) -> usize {
        (self.uniform() * n as f64) as usize % n
    }
}

/// Where one search runs: a law's variables, their box and the gains at a point.
#[derive(Debug, Clone, Copy)]
struct Space {
    law: LawKind,
    /// PI^λD^μ's orders held at (λ, μ): only the three gains are searched.
    orders: Option<(f64, f64)>,
}

impl Space {
    fn dim(self) -> usize {
        match self.orders {
            Some(_) => 3,
            None => self.law.dim(),
        }
    }

    fn bounds(self) -> Vec<(f64, f64)> {
        let mut b = self.law.bounds();
        b.truncate(self.dim());
        b
    }

    fn gains(self, s: &PidGains, x: &[f64]) -> Gains {
        match self.orders {
            Some((lambda, mu)) => pilambdadmu_at(s, x, lambda, mu),
            None => self.law.gains(s, x),
        }
    }
}

/// The optimum of one law (module documentation).
pub fn optimise(problem: &Problem, law: LawKind, search: &Search) -> Result<Outcome, CompareError> {
    optimise_in(problem, Space { law, orders: None }, search)
}

/// PI^λD^μ's optimum with its orders held at `lambda` and `mu` (module documentation): what a
/// running loop can take live.
pub fn optimise_at_orders(
    problem: &Problem,
    lambda: f64,
    mu: f64,
    search: &Search,
) -> Result<Outcome, CompareError> {
    for (name, v) in [("λ", lambda), ("μ", mu)] {
        if !(v.is_finite() && v > 0.0 && v < 2.0) {
            return Err(CompareError::Problem(format!(
                "PI^λD^μ's order {name} must lie in (0, 2), got {v}"
            )));
        }
    }
    let space = Space {
        law: LawKind::PiLambdaDMu,
        orders: Some((lambda, mu)),
    };
    optimise_in(problem, space, search)
}

fn optimise_in(problem: &Problem, space: Space, search: &Search) -> Result<Outcome, CompareError> {
    let law = space.law;
    for (name, v) in [
        ("kp", problem.scale.kp),
        ("ki", problem.scale.ki),
        ("kd", problem.scale.kd),
    ] {
        if !(v.is_finite() && v > 0.0) {
            return Err(CompareError::Problem(format!(
                "the reference PID's {name} must be positive, got {v}"
            )));
        }
    }
    if search.restarts == 0 {
        return Err(CompareError::Problem(
            "the search needs at least one restart".into(),
        ));
    }
    let mut ev = Evaluator::new(problem);
    let mut best: Option<(Vec<f64>, Candidate)> = None;
    let mut restarts = Vec::with_capacity(search.restarts);
    for r in 0..search.restarts {
        // Restart 0 is the seed itself; the others are spread by a golden-ratio multiple.
        let seed = search.seed ^ (r as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15);
        let (x, c) = evolve_and_polish(&mut ev, space, search, seed)?;
        restarts.push(c.feasible().then_some(c.value));
        if best.as_ref().is_none_or(|(_, b)| c.better_than(b)) {
            best = Some((x, c));
        }
    }
    let (x, best) = best.expect("at least one restart ran");
    Ok(Outcome {
        law,
        best,
        x,
        evaluations: ev.simulated,
        analysed: ev.analysed,
        restarts,
    })
}

/// One run of differential evolution from `seed`, then its polish: the best point and candidate.
fn evolve_and_polish(
    ev: &mut Evaluator,
    space: Space,
    search: &Search,
    seed: u64,
) -> Result<(Vec<f64>, Candidate), CompareError> {
    let problem = ev.problem;
    let bounds = space.bounds();
    let dim = space.dim();
    let np = (search.population_per_dim * dim).max(8);
    let mut rng = Rng(seed ^ (space.law as u64).wrapping_mul(0xA076_1D64_78BD_642F));
    let s = problem.scale;
    let to_gains =
        |xs: &[Vec<f64>]| -> Vec<Gains> { xs.iter().map(|x| space.gains(&s, x)).collect() };

    // The reference point (λ = μ = 1 for PI^λD^μ: the reference PID; with its orders held, the
    // reference PID's gains carried to them) and uniform draws.
    let mut pop: Vec<Vec<f64>> = Vec::with_capacity(np);
    pop.push(
        bounds
            .iter()
            .map(|&(lo, hi)| if lo <= 0.0 && hi >= 0.0 { 0.0 } else { 1.0 })
            .collect(),
    );
    while pop.len() < np {
        pop.push(
            bounds
                .iter()
                .map(|&(lo, hi)| lo + (hi - lo) * rng.uniform())
                .collect(),
        );
    }
    let mut cands = ev.evaluate(&to_gains(&pop))?;
    let pbest = (np / 10).max(2);
    for _ in 0..search.generations {
        let f = 0.5 + 0.3 * rng.uniform();
        let cr = 0.9;
        let mut order: Vec<usize> = (0..np).collect();
        order.sort_by(|&a, &b| {
            if cands[a].better_than(&cands[b]) {
                std::cmp::Ordering::Less
            } else if cands[b].better_than(&cands[a]) {
                std::cmp::Ordering::Greater
            } else {
                std::cmp::Ordering::Equal
            }
        });
        let mut trials = Vec::with_capacity(np);
        for i in 0..np {
            let b = order[rng.below(pbest)];
            let mut r1 = rng.below(np);
            while r1 == i {
                r1 = rng.below(np);
            }
            let mut r2 = rng.below(np);
            while r2 == i || r2 == r1 {
                r2 = rng.below(np);
            }
            let jrand = rng.below(dim);
            let t: Vec<f64> = (0..dim)
                .map(|j| {
                    let xi = pop[i][j];
                    if j != jrand && rng.uniform() >= cr {
                        return xi;
                    }
                    let v = xi + f * (pop[b][j] - xi) + f * (pop[r1][j] - pop[r2][j]);
                    let (lo, hi) = bounds[j];
                    if v < lo {
                        lo + rng.uniform() * (xi - lo)
                    } else if v > hi {
                        hi - rng.uniform() * (hi - xi)
                    } else {
                        v
                    }
                })
                .collect();
            trials.push(t);
        }
        let tc = ev.evaluate(&to_gains(&trials))?;
        for (i, (t, c)) in trials.into_iter().zip(tc).enumerate() {
            if !cands[i].better_than(&c) {
                pop[i] = t;
                cands[i] = c;
            }
        }
    }
    let mut bi = 0;
    for i in 1..np {
        if cands[i].better_than(&cands[bi]) {
            bi = i;
        }
    }
    let (mut x, mut best) = (pop[bi].clone(), cands[bi].clone());

    // Polish: Nelder–Mead, then once more from where it stopped with a smaller simplex.
    for step in [0.05, 0.01] {
        let (nx, nc) = nelder_mead(ev, space, &bounds, &x, step, search.polish_evals)?;
        if nc.better_than(&best) {
            x = nx;
            best = nc;
        }
    }
    Ok((x, best))
}

/// Nelder–Mead (standard coefficients) on the extreme-barrier rank, inside the box.
fn nelder_mead(
    ev: &mut Evaluator,
    space: Space,
    bounds: &[(f64, f64)],
    x0: &[f64],
    step: f64,
    max_evals: usize,
) -> Result<(Vec<f64>, Candidate), CompareError> {
    let s = ev.problem.scale;
    let dim = x0.len();
    let clamp = |x: Vec<f64>| -> Vec<f64> {
        x.into_iter()
            .zip(bounds)
            .map(|(v, &(lo, hi))| v.clamp(lo, hi))
            .collect()
    };
    let evals = std::cell::Cell::new(0usize);
    let eval = |ev: &mut Evaluator, x: &[f64]| -> Result<Candidate, CompareError> {
        evals.set(evals.get() + 1);
        Ok(ev.evaluate(&[space.gains(&s, x)])?.remove(0))
    };
    let mut simplex: Vec<(Vec<f64>, Candidate)> = Vec::with_capacity(dim + 1);
    let c0 = eval(ev, x0)?;
    simplex.push((x0.to_vec(), c0));
    for j in 0..dim {
        let mut x = x0.to_vec();
        let (lo, hi) = bounds[j];
        let d = step * (hi - lo).min(4.0);
        x[j] = if x[j] + d <= hi { x[j] + d } else { x[j] - d };
        let c = eval(ev, &x)?;
        simplex.push((x, c));
    }
    while evals.get() < max_evals {
        simplex.sort_by(|a, b| a.1.rank().total_cmp(&b.1.rank()));
        let spread = simplex
            .iter()
            .map(|(x, _)| {
                x.iter()
                    .zip(&simplex[0].0)
                    .map(|(a, b)| (a - b).abs())
                    .fold(0.0, f64::max)
            })
            .fold(0.0, f64::max);
        if spread < 1e-9 {
            break;
        }
        let n = dim;
        let centroid: Vec<f64> = (0..dim)
            .map(|j| simplex[..n].iter().map(|(x, _)| x[j]).sum::<f64>() / n as f64)
            .collect();
        let worst = simplex[n].clone();
        let along = |t: f64| -> Vec<f64> {
            clamp(
                centroid
                    .iter()
                    .zip(&worst.0)
                    .map(|(c, w)| c + t * (w - c))
                    .collect(),
            )
        };
        let xr = along(-1.0);
        let cr = eval(ev, &xr)?;
        if cr.rank() < simplex[0].1.rank() {
            let xe = along(-2.0);
            let ce = eval(ev, &xe)?;
            simplex[n] = if ce.rank() < cr.rank() {
                (xe, ce)
            } else {
                (xr, cr)
            };
        } else if cr.rank() < simplex[n - 1].1.rank() {
            simplex[n] = (xr, cr);
        } else {
            let (xc, cc) = if cr.rank() < worst.1.rank() {
                let x = along(-0.5);
                let c = eval(ev, &x)?;
                (x, c)
            } else {
                let x = along(0.5);
                let c = eval(ev, &x)?;
                (x, c)
            };
            if cc.rank() < worst.1.rank().min(cr.rank()) {
                simplex[n] = (xc, cc);
            } else {
                let best = simplex[0].0.clone();
                for item in simplex.iter_mut().skip(1) {
                    let x: Vec<f64> = best
                        .iter()
                        .zip(&item.0)
                        .map(|(b, v)| b + 0.5 * (v - b))
                        .collect();
                    let c = eval(ev, &x)?;
                    *item = (x, c);
                }
            }
        }
    }
    simplex.sort_by(|a, b| a.1.rank().total_cmp(&b.1.rank()));
    Ok(simplex.swap_remove(0))
}
