//! Determinism on the simulated rig, shared by its test files: a case run `SIM_RUNS` times
//! (default 2) must give the first run's figures every time, and a fingerprint of every frame of
//! a run's log to put among those figures. Tests only: panics on a run that differs.
#![allow(dead_code)]

use std::collections::hash_map::DefaultHasher;
use std::hash::{Hash, Hasher};

use fracaxis::bus::sim::{Direction, Logged};

/// How many times each case runs: `SIM_RUNS`, else 2.
pub fn runs() -> usize {
    std::env::var("SIM_RUNS")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(2)
}

/// Run `case` [`runs`] times; every run's figures must equal the first's, which are returned.
pub fn repeat<F: std::fmt::Debug + PartialEq>(name: &str, case: impl Fn() -> F) -> F {
    let first = case();
    let n = runs();
    for i in 1..n {
        assert_eq!(case(), first, "{name}: run {i} differs from run 0");
    }
    println!("{name}: {n} runs identical: {first:?}");
    first
}

/// A hash of every frame of the log: time, direction, lost or not, identifier and data.
pub fn fingerprint(log: &[Logged]) -> u64 {
    let mut h = DefaultHasher::new();
    for l in log {
        (l.at_ns, l.direction == Direction::ToHost, l.dropped).hash(&mut h);
        (l.frame.id, l.frame.len, l.frame.data).hash(&mut h);
    }
    h.finish()
}
