//! The paper's Table 2, DTS rows, reproduced by the discrete-time simulation of the three presets.
//!
//! Independent figures: the values printed in the paper (Bruzzone et al. 2021, Table 2, DTS rows).
//! Tolerances are the issue's: e_max and e_mean within 2 %, M_max and E_c within
//! 12 % (the paper does not describe its Simulink model well enough to pin the torque figures down).

use std::path::Path;

use fracaxis::config::{Config, TorqueApply};
use fracaxis::sim::{simulate, SimSpec};

fn preset(name: &str) -> Config {
    Config::load(
        &Path::new(env!("CARGO_MANIFEST_DIR"))
            .join("config")
            .join(name),
    )
    .expect("preset loads")
}

fn within(got: f64, want: f64, tol: f64) -> bool {
    ((got - want) / want).abs() <= tol
}

fn check(name: &str, want: [f64; 4]) {
    let run = simulate(&SimSpec::ideal(&preset(name)).unwrap(), false).unwrap();
    let m = run.metrics;
    let got = [m.e_max, m.e_mean, m.m_max, m.e_c];
    let tol = [0.02, 0.02, 0.12, 0.12];
    for (i, label) in ["e_max", "e_mean", "M_max", "E_c"].iter().enumerate() {
        assert!(
            within(got[i], want[i], tol[i]),
            "{name}: {label} = {:.4} against the paper's {:.4} (±{} %)",
            got[i],
            want[i],
            tol[i] * 100.0
        );
    }
}

#[test]
fn pid_dts_row() {
    check("pid.toml", [1.903, 0.532, 0.693, 0.1400]);
}

#[test]
fn piidd_ch_dts_row() {
    check("piidd-h.toml", [0.556, 0.126, 0.759, 0.1437]);
}

#[test]
fn piidd_cl_dts_row() {
    check("piidd-l.toml", [1.266, 0.284, 0.753, 0.1545]);
}

#[test]
fn fractional_controllers_cut_the_error_as_the_paper_says() {
    // The paper's headline: C_H cuts e_max by about 71 % and e_mean by about 76 % against the PID.
    let e = |n| {
        simulate(&SimSpec::ideal(&preset(n)).unwrap(), false)
            .unwrap()
            .metrics
    };
    let (pid, h) = (e("pid.toml"), e("piidd-h.toml"));
    let cut_max = 1.0 - h.e_max / pid.e_max;
    let cut_mean = 1.0 - h.e_mean / pid.e_mean;
    assert!((cut_max - 0.708).abs() < 0.02, "e_max cut {cut_max}");
    assert!((cut_mean - 0.763).abs() < 0.02, "e_mean cut {cut_mean}");
}

#[test]
fn next_sync_delay_costs_accuracy_and_quantisation_costs_almost_nothing() {
    // One period of torque delay is a real phase loss: the error must grow. Quantising to 2^20
    // counts/rev and per mille of 3.4 N·m must change e_mean by well under 1 %.
    let c = preset("pid.toml");
    let ideal = simulate(&SimSpec::ideal(&c).unwrap(), false)
        .unwrap()
        .metrics;
    let mut driven = SimSpec::as_driven(&c).unwrap();
    assert_eq!(driven.torque_apply, TorqueApply::OnReceipt);
    let quantised = simulate(&driven, false).unwrap().metrics;
    assert!(
        within(quantised.e_mean, ideal.e_mean, 0.01),
        "{} vs {}",
        quantised.e_mean,
        ideal.e_mean
    );
    driven.torque_apply = TorqueApply::NextSync;
    let delayed = simulate(&driven, false).unwrap().metrics;
    assert!(
        delayed.e_max > ideal.e_max * 1.01,
        "{} vs {}",
        delayed.e_max,
        ideal.e_max
    );
}
