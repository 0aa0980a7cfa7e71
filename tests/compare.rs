//! `fracaxis compare` on the paper's axis: the search's PID optimum, and its PI^λD^μ optimum at
//! held orders (`ctl autotune` on a PI^λD^μ axis), each against an exhaustive grid of the three
//! gains, and the written configurations re-simulated by `fracaxis sim`.

use std::path::PathBuf;
use std::process::Command;

use fracaxis::compare::{
    optimise, optimise_at_orders, pilambdadmu_at, Evaluator, LawKind, Limits, Objective, Problem,
    Search,
};
use fracaxis::config::Config;
use fracaxis::control::{Gains, SampledLoop};
use fracaxis::sim::{simulate, SimSpec};

fn preset(name: &str) -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("config")
        .join(name)
}

/// The paper's axis (its ideal DTS, with the torque limit `fracaxis compare` assumes: the rated
/// 3.4 N·m) with the issue's limits: M_max and E_c within +5 % of the paper's PID, sampled
/// M_s ≤ 1.6.
fn paper_problem() -> (Problem, f64) {
    let config = Config::load(&preset("pid.toml")).unwrap();
    let spec = SimSpec::ideal(&config).unwrap();
    assert_eq!(spec.controller.torque_limit, Some(3.4));
    let own = simulate(&spec, false).unwrap().metrics;
    let Gains::Pid(scale) = config.controller.gains else {
        panic!("pid.toml is a PID")
    };
    let problem = Problem {
        spec,
        limits: Limits {
            m_max: own.m_max * 1.05,
            e_c: own.e_c * 1.05,
            ms: 1.6,
        },
        objective: Objective::EMax,
        scale,
    };
    (problem, own.e_max)
}

/// The box of [`grid_optimum`] for the PID: K_p/K_p⁰ in [1, 40], K_i/K_i⁰ in [1, 3000],
/// K_d/K_d⁰ in [0.3, 8], as logarithms.
fn pid_box() -> [(f64, f64); 3] {
    [
        (0.0, 40f64.ln()),
        (0.0, 3000f64.ln()),
        (0.3f64.ln(), 8f64.ln()),
    ]
}

/// An exhaustive grid of three log-gains (21 values each over `start`; `gains_at` makes a law's
/// gains of them), then finer grids (7 values over the best point's two neighbouring cells, each
/// level a third of the last) around its best point, within the search's box. Returns the
/// optimum, its gains, the points evaluated and whether the first grid's best lay inside
/// `start` (not on an edge).
fn grid_optimum(
    problem: &Problem,
    start: [(f64, f64); 3],
    gains_at: &dyn Fn(&[f64]) -> Gains,
) -> (f64, Gains, usize, bool) {
    let mut ev = Evaluator::new(problem);
    let bounds = LawKind::Pid.bounds();
    let mut lo: Vec<f64> = start.iter().map(|b| b.0).collect();
    let mut hi: Vec<f64> = start.iter().map(|b| b.1).collect();
    let mut n = 21;
    let mut best: Option<(f64, Vec<f64>)> = None;
    let mut points = 0;
    let mut interior = false;
    for level in 0..8 {
        let axis = |j: usize| -> Vec<f64> {
            (0..n)
                .map(|i| lo[j] + (hi[j] - lo[j]) * i as f64 / (n - 1) as f64)
                .collect()
        };
        let (a0, a1, a2) = (axis(0), axis(1), axis(2));
        let mut xs = Vec::new();
        for &x0 in &a0 {
            for &x1 in &a1 {
                for &x2 in &a2 {
                    xs.push(vec![x0, x1, x2]);
                }
            }
        }
        points += xs.len();
        let gains: Vec<Gains> = xs.iter().map(|x| gains_at(x)).collect();
        for (x, c) in xs.iter().zip(ev.evaluate(&gains).unwrap()) {
            if c.feasible() && best.as_ref().is_none_or(|(v, _)| c.value < *v) {
                best = Some((c.value, x.clone()));
            }
        }
        let (_, bx) = best.clone().expect("a feasible grid point");
        if level == 0 {
            interior = (0..3).all(|j| bx[j] > lo[j] && bx[j] < hi[j]);
        }
        for j in 0..3 {
            let cell = (hi[j] - lo[j]) / (n - 1) as f64;
            lo[j] = (bx[j] - cell).max(bounds[j].0);
            hi[j] = (bx[j] + cell).min(bounds[j].1);
        }
        n = 7;
    }
    let (v, x) = best.unwrap();
    (v, gains_at(&x), points, interior)
}

#[test]
fn the_searched_pid_comes_within_1_percent_of_the_grid_optimum_and_beats_the_issues_figure() {
    let (problem, paper_e_max) = paper_problem();
    let found = optimise(&problem, LawKind::Pid, &Search::default()).unwrap();
    let (grid, grid_gains, points, interior) = grid_optimum(&problem, pid_box(), &|x| {
        LawKind::Pid.gains(&problem.scale, x)
    });
    assert!(
        interior,
        "the grid's box must hold its optimum: {grid_gains:?}"
    );
    let b = &found.best;
    eprintln!(
        "search: e_max {:.6} {:?} ({} moves, restarts {:?}); grid: {grid:.6} {grid_gains:?} ({points} points)",
        b.value, b.gains, found.evaluations, found.restarts
    );
    assert!(b.feasible());
    // The best of the restarts is the one kept (with the torque limit, one run from seed 1 alone
    // ends 5 % above the grid: the population creeps along the E_c limit).
    assert_eq!(found.restarts.len(), Search::default().restarts);
    let best_restart = found
        .restarts
        .iter()
        .flatten()
        .copied()
        .fold(f64::INFINITY, f64::min);
    assert_eq!(best_restart, b.value);
    // Within 1 % of the grid's optimum (and not beaten by it by more).
    assert!(
        (b.value - grid).abs() <= 0.01 * grid,
        "search {} grid {grid}",
        b.value
    );
    // The issue's independent simulation: the retuned PID reaches −84.8 % against the paper's.
    let change = 100.0 * (b.value - paper_e_max) / paper_e_max;
    assert!(change <= -84.8, "e_max change {change:.2} %");
    // Within the limits on the project's own full report too.
    let c = &problem.spec.controller;
    let report = SampledLoop::new(&b.gains, &problem.spec.plant, c.period, c.memory, 0)
        .unwrap()
        .report();
    assert!(report.stable && report.ms <= 1.6 + 1e-12, "{report:?}");
    assert!(b.metrics.m_max <= problem.limits.m_max && b.metrics.e_c <= problem.limits.e_c);
}

/// PI^λD^μ with its orders held (λ = 0.8, μ = 0.9): the search over the three gains keeps the
/// orders exactly and is not beaten by more than 1 % by an exhaustive grid over the search's
/// whole box of those gains at those orders (a grid around the paper's PID ends in a worse
/// local optimum: this law's best K_p lies at the box's floor).
#[test]
fn the_search_at_held_orders_keeps_them_and_is_not_beaten_by_a_grid_of_its_box() {
    let (problem, _) = paper_problem();
    let (lambda, mu) = (0.8, 0.9);
    let found = optimise_at_orders(&problem, lambda, mu, &Search::default()).unwrap();
    let b = &found.best;
    let Gains::PiLambdaDMu(g) = b.gains else {
        panic!("{:?}", b.gains)
    };
    assert_eq!((g.lambda, g.mu), (lambda, mu));
    assert_eq!(found.x.len(), 3);
    assert!(b.feasible());
    let at = |x: &[f64]| pilambdadmu_at(&problem.scale, x, lambda, mu);
    let whole = LawKind::PiLambdaDMu.bounds();
    let (grid, grid_gains, points, _) = grid_optimum(&problem, [whole[0], whole[1], whole[2]], &at);
    eprintln!(
        "search: e_max {:.6} {:?}; grid: {grid:.6} {grid_gains:?} ({points} points)",
        b.value, b.gains
    );
    assert!(b.value <= 1.01 * grid, "search {} grid {grid}", b.value);
    // Its figures, re-simulated and re-analysed outside the search's evaluator.
    let mut spec = problem.spec.clone();
    spec.controller.gains = b.gains;
    let m = simulate(&spec, false).unwrap().metrics;
    // (The search simulates in batches: the same arithmetic in another order.)
    assert!(
        (m.e_max - b.value).abs() <= 1e-9 * b.value,
        "{} vs {}",
        m.e_max,
        b.value
    );
    // On a limit, as the optimum is: within rounding of it.
    let l = problem.limits;
    assert!(
        m.m_max <= l.m_max * (1.0 + 1e-9) && m.e_c <= l.e_c * (1.0 + 1e-9),
        "{m:?} against {l:?}"
    );
    let c = &problem.spec.controller;
    let report = SampledLoop::new(&b.gains, &problem.spec.plant, c.period, c.memory, 0)
        .unwrap()
        .report();
    assert!(report.stable && report.ms <= 1.6 + 1e-12, "{report:?}");
    assert!(optimise_at_orders(&problem, 2.0, mu, &Search::default()).is_err());
}

#[test]
fn the_same_seed_gives_the_same_optimum() {
    let (problem, _) = paper_problem();
    let search = Search {
        generations: 15,
        polish_evals: 50,
        ..Search::default()
    };
    let a = optimise(&problem, LawKind::PiLambdaDMu, &search).unwrap();
    let b = optimise(&problem, LawKind::PiLambdaDMu, &search).unwrap();
    assert_eq!(a.best, b.best);
    let other = optimise(
        &problem,
        LawKind::PiLambdaDMu,
        &Search { seed: 7, ..search },
    )
    .unwrap();
    assert_ne!(a.x, other.x);
}

#[test]
fn compare_writes_configs_that_sim_resimulates_to_the_same_figures() {
    let dir = PathBuf::from(env!("CARGO_TARGET_TMPDIR")).join("compare-out");
    let _ = std::fs::remove_dir_all(&dir);
    let bin = env!("CARGO_BIN_EXE_fracaxis");
    let out = Command::new(bin)
        .args(["compare", "--config"])
        .arg(preset("pid.toml"))
        .args([
            "--limit",
            "m_max=+5%",
            "--limit",
            "e_c=0.14",
            "--limit",
            "ms=1.6",
        ])
        .args(["--generations", "12", "--json", "--out"])
        .arg(&dir)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let text = String::from_utf8(out.stdout).unwrap();
    let v: serde_json::Value = serde_json::from_str(text.lines().last().unwrap()).unwrap();
    assert_eq!(v["limits"]["m_max"], "+5%");
    assert_eq!(v["limits"]["e_c"], "0.14");
    assert_eq!(v["limits"]["ms"], "1.6");
    let runs = v["runs"].as_array().unwrap();
    let laws: Vec<&str> = runs.iter().map(|r| r["law"].as_str().unwrap()).collect();
    assert_eq!(laws, ["pid", "piidd", "pilambdadmu"]);
    let keys = |r: &serde_json::Value| -> Vec<String> {
        r["gains"].as_object().unwrap().keys().cloned().collect()
    };
    assert_eq!(keys(&runs[0]), ["kd", "ki", "kp"]);
    assert_eq!(keys(&runs[1]), ["kd", "khd", "khi", "ki", "kp"]);
    assert_eq!(keys(&runs[2]), ["kfd", "kfi", "kp", "lambda", "mu"]);
    let winner = v["winner"].as_str().unwrap();
    assert!(laws.contains(&winner));
    assert!(dir.join("compare.svg").exists());
    for r in runs {
        let law = r["law"].as_str().unwrap();
        assert!(r["ms"].as_f64().unwrap() <= 1.6 + 1e-12);
        assert!(r["e_c"].as_f64().unwrap() <= 0.14);
        let sim = Command::new(bin)
            .args(["sim", "--json", "--config"])
            .arg(dir.join(format!("{law}.toml")))
            .output()
            .unwrap();
        assert!(
            sim.status.success(),
            "{}",
            String::from_utf8_lossy(&sim.stderr)
        );
        let s: serde_json::Value = serde_json::from_slice(&sim.stdout).unwrap();
        for k in ["e_max", "e_mean", "m_max", "e_c"] {
            let (a, b) = (r[k].as_f64().unwrap(), s[k].as_f64().unwrap());
            assert!(
                (a - b).abs() <= 1e-9 * a.abs(),
                "{law} {k}: compare {a} sim {b}"
            );
        }
        for (k, g) in r["gains"].as_object().unwrap() {
            assert_eq!(s["gains"][k], *g, "{law} {k}");
        }
    }
}
