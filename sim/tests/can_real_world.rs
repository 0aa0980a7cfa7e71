//! config/real-world.toml's rotor measured over a real SocketCAN interface (vcan0; name from
//! `FRACAXIS_CAN_IF`): the daemon (`fracaxis run`) at a 1 ms period against the virtual rotor
//! with its 150 Hz shaft, 0.5 ms transport delay and 1 kHz current loop, `fracaxis ctl bode
//! --excite torque` over 250 … 1500 rad/s (40 … 240 Hz; the plan's top is half the Nyquist
//! frequency, 1571 rad/s), then `fracaxis identify --model two-mass --frf DIR/bode.csv`: issue
//! 22's "must show" — the resonance within 5 % of the rotor's closed form
//! √(k(1/J_m + 1/J_l))/2π, the delay within 20 % (of the transport delay with the current loop
//! modelled; the fit without it, against the effective delay 0.5 ms + 1/(2π·1 kHz), is
//! tests/identify_frf.rs's, in process: each fit takes minutes of the emulated CPU). Run through
//! `scripts/can-tests`, which builds both binaries and boots a VM with vcan where the kernel has
//! no CAN.
//!
//! The emulated VM cannot hold a 1 ms loop: the rotor runs in lockstep (its physics advance one
//! period per SYNC, so the wall clock's stalls cost time, not physics) and `[rt].slowdown = 6`
//! runs the loop every 6 ms of wall time, as the other CAN tests' 6 ms period. One daemon start,
//! one 6 s excitation. The figures it is held to are the rotor's `[rotor]`, never the code's.

use std::f64::consts::TAU;
use std::path::Path;
use std::process::Command;
use std::time::Instant;

use serde_json::Value;

#[path = "support/procs.rs"]
mod procs;
#[path = "support/rig.rs"]
mod rig;

use procs::{fracaxis_bin, iface, serial, socket_path};
use rig::{Rig, HB_FACTOR, HB_MS, TPDO_LIMIT, TPDO_TIMEOUT_US};

/// The rotor's figures from config/real-world.toml's `[plant]` and `[rotor]`.
const J: f64 = 1.04e-3;
const B: f64 = 1.45e-3;
const J_L: f64 = 0.74e-3;
const K: f64 = 190.0;
const DELAY: f64 = 0.5e-3;
const CURRENT_HZ: f64 = 1000.0;

/// config/real-world.toml at 1 ms with the rig's `[drive]`, `[daemon]`, `[safety]` settings (those
/// of `rig::config_text`, whose presets end with `[drive]`; this one ends with `[rotor.load]`) and
/// `[rt].slowdown`.
fn config(dir: &Path) -> String {
    let text = rig::preset("real-world.toml");
    let fast = text.replace("period = 0.006 ", "period = 0.001 ");
    assert_ne!(fast, text, "real-world.toml's period line");
    let at = fast.find("\n[rotor]").expect("real-world.toml's [rotor]");
    let (head, rotor) = fast.split_at(at);
    assert!(
        head.rfind("[drive]") > head.rfind("[sim]"),
        "[drive] before [rotor]"
    );
    format!(
        "{head}\ninterface = {:?}\nlockstep = true\ntpdo_timeout_us = {TPDO_TIMEOUT_US}\n\
         boot_timeout_ms = 30000\nheartbeat_ms = {HB_MS}\nhost_heartbeat_ms = {HB_MS}\n\
         heartbeat_timeout_factor = {HB_FACTOR}\ntpdo_missing_limit = {TPDO_LIMIT}\n\n\
         [daemon]\nsocket = {:?}\nrecords = {:?}\nstate = {:?}\nlog_level = \"info\"\n\n\
         [safety]\noverrun_limit = 1000\n\n\
         # The emulated VM cannot hold 1 ms: the loop every 6 ms of wall time.\n[rt]\nslowdown = 6\n{rotor}",
        iface(),
        socket_path(dir).display().to_string(),
        dir.join("records").display().to_string(),
        dir.join("state").display().to_string(),
    )
}

/// `fracaxis identify --model two-mass --frf bode --config config --damping B [extra] --json`.
fn identify(rig: &Rig, bode: &Path, extra: &[&str]) -> Value {
    let out = Command::new(fracaxis_bin())
        .args(["identify", "--model", "two-mass", "--frf"])
        .arg(bode)
        .arg("--config")
        .arg(&rig.config)
        .args(["--damping", &B.to_string(), "--json"])
        .args(extra)
        .output()
        .unwrap();
    if !out.status.success() {
        rig.fail(&format!("identify {extra:?}: {out:?}"));
    }
    serde_json::from_slice(&out.stdout)
        .unwrap_or_else(|e| rig.fail(&format!("identify's JSON: {e}: {out:?}")))
}

#[test]
#[ignore = "needs vcan0: run through scripts/with-vcan"]
fn ctl_bode_and_identify_find_the_real_world_rotors_shaft_and_delay() {
    let _g = serial();
    let jm = J - J_L;
    let fr = (K * (1.0 / jm + 1.0 / J_L)).sqrt() / TAU;
    let dir = rig::fresh_dir();
    let text = config(&dir);
    let sync_timeout = (HB_MS * HB_FACTOR).to_string();
    let mut rig = Rig::spawn(
        dir,
        &text,
        &[1],
        &["--sync-timeout-ms", &sync_timeout, "--lockstep"],
    );
    rig.wait_state("holding", procs::PROCESS_START);
    let t0 = Instant::now();
    eprintln!(
        "holding {:.1} s after the rotor started",
        rig.rotor_started.elapsed().as_secs_f64()
    );
    let out_dir = rig.dir.join("bode-shaft");
    let out = Command::new(fracaxis_bin())
        .args(["ctl", "--config"])
        .arg(&rig.config)
        .args([
            "bode",
            "--excite",
            "torque",
            "--band",
            "250:1500",
            "--duration",
            "6",
            "--json",
            "--out",
        ])
        .arg(&out_dir)
        .output()
        .unwrap();
    if !out.status.success() {
        rig.fail(&format!("ctl bode: {out:?}"));
    }
    let m: Value = serde_json::from_slice(&out.stdout)
        .unwrap_or_else(|e| rig.fail(&format!("ctl bode's JSON: {e}: {out:?}")));
    for p in m["points"].as_array().unwrap() {
        eprintln!(
            "ω {:8.2}  |P| {:8.3} dB  ∠P {:8.2}°  γ² {:.5}",
            p["w"].as_f64().unwrap(),
            p["p_db"].as_f64().unwrap(),
            p["p_deg"].as_f64().unwrap(),
            p["coherence"].as_f64().unwrap()
        );
    }
    let bode = out_dir.join("bode.csv");
    eprintln!("ctl bode took {:.1} s", t0.elapsed().as_secs_f64());
    assert!(rig.daemon.alive());

    // The current loop modelled: the transport delay.
    let v = identify(
        &rig,
        &bode,
        &["--current-bandwidth", &CURRENT_HZ.to_string()],
    );
    eprintln!(
        "identify, current loop modelled ({:.1} s after holding): {v}",
        t0.elapsed().as_secs_f64()
    );
    let got_fr = v["resonance_hz"].as_f64().unwrap();
    let got_delay = v["transport_delay"].as_f64().unwrap();
    eprintln!(
        "f_r {got_fr:.3} Hz (rotor {fr:.3} Hz), τ {:.4} ms (rotor {:.4} ms)",
        1e3 * got_delay,
        1e3 * DELAY
    );
    assert!((got_fr / fr - 1.0).abs() < 0.05, "{got_fr} vs {fr}");
    assert!(
        (got_delay / DELAY - 1.0).abs() < 0.2,
        "{got_delay} vs {DELAY}"
    );

    assert!(rig.daemon.alive());
}
