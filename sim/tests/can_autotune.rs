//! `fracaxis ctl autotune` over a real SocketCAN interface (vcan0; name from `FRACAXIS_CAN_IF`),
//! the daemon (`fracaxis run`) against the virtual rotor in lockstep on config/pid.toml, whose
//! rotor is its `[plant]` exactly (J = 1.04e-3 kg·m², B = 1.45e-3 N·m·s/rad).
//!
//! One run with `--apply` (the VM's time is dear), checked against figures from elsewhere:
//! - the fit finds the preset's J and B (within 1 %: the rotor is the model);
//! - the measured PM and M_s, read from the header of the file autotune writes, lie within 10 %
//!   of the gate's prediction (computed here from the figures, not taken from its verdict);
//! - the file written is admitted by `fracaxis stability --check` (the daemon's gate as another
//!   command runs it) and carries the proposed gains and the fitted plant;
//! - the trial gave the running gains back (the daemon's log says so) and `--apply` reloaded
//!   the proposed ones: `ctl status` shows them; the old file is kept beside the running one.
//!
//! Run through `scripts/can-tests`, which builds the binaries and boots a VM with vcan where the
//! kernel has no CAN.

use std::process::Command;
use std::time::Duration;

use fracaxis::config::Config;
use fracaxis::control::Gains;

#[path = "support/procs.rs"]
mod procs;
#[path = "support/rig.rs"]
mod rig;

use procs::{fracaxis_bin, serial};
use rig::{Rig, HB_FACTOR, HB_MS};

/// The rotor of config/pid.toml.
const J: f64 = 1.04e-3;
const B: f64 = 1.45e-3;

/// The rotor (node 1, lockstep) and the daemon on the preset `base`; wait until it holds.
fn start(base: &str) -> Rig {
    let dir = rig::fresh_dir();
    let config = rig::config_text(&dir, base, "", "", "");
    let sync_timeout = (HB_MS * HB_FACTOR).to_string();
    let mut rig = Rig::spawn(
        dir,
        &config,
        &[1],
        &["--lockstep", "--sync-timeout-ms", sync_timeout.as_str()],
    );
    rig.wait_state("holding", procs::PROCESS_START);
    rig
}

fn within(x: f64, want: f64, share: f64) -> bool {
    (x - want).abs() <= share * want.abs()
}

fn gains_close(a: &Gains, b: &Gains) -> bool {
    a.law_name() == b.law_name()
        && a.named()
            .zip(b.named())
            .all(|((_, x), (_, y))| within(x, y, 1e-12))
}

#[test]
#[ignore = "needs vcan0: run through scripts/with-vcan"]
fn autotune_on_the_ideal_rotor_confirms_its_prediction_writes_and_applies() {
    let _g = serial();
    let mut rig = start("pid.toml");
    let before = rig.status().gains;
    let source = std::fs::read_to_string(&rig.config).unwrap();
    let out_file = rig.dir.join("tuned.toml");
    // Text output, for people (printed: the transcript of docs/tuning.md); its figures are
    // checked from the file it writes, whose header carries them.
    let out = Command::new(fracaxis_bin())
        .args(["ctl", "--config"])
        .arg(&rig.config)
        .args(["autotune", "--apply", "--out"])
        .arg(&out_file)
        .output()
        .unwrap();
    let text = String::from_utf8_lossy(&out.stdout).into_owned();
    eprintln!("--- ctl autotune --apply ---\n{text}---");
    if !out.status.success() {
        rig.fail(&format!("ctl autotune --apply: {out:?}"));
    }
    assert!(
        text.contains("confirmed: PM and M_s within ±10 %"),
        "{text}"
    );
    assert!(text.contains("7 applied"), "{text}");
    let header = std::fs::read_to_string(&out_file).unwrap();
    // "# gate: admitted, predicted PM 50.00°, M_s 1.3000; measured PM 49.80°, M_s 1.3100 (…)"
    let after_word = |line: &str, word: &str| -> f64 {
        let rest = &line[line
            .find(word)
            .unwrap_or_else(|| panic!("{word} in {line}"))
            + word.len()..];
        let num: String = rest
            .trim_start()
            .chars()
            .take_while(|c| c.is_ascii_digit() || *c == '.' || *c == '-')
            .collect();
        num.parse()
            .unwrap_or_else(|e| panic!("{num:?} after {word} in {line}: {e}"))
    };
    let gate = header
        .lines()
        .find(|l| l.starts_with("# gate: admitted"))
        .unwrap_or_else(|| panic!("no gate line in {header}"));
    let (predicted, measured) = gate.split_once("; measured").unwrap();
    let (pm_p, ms_p) = (after_word(predicted, "PM"), after_word(predicted, "M_s"));
    let (pm_m, ms_m) = (after_word(measured, "PM"), after_word(measured, "M_s"));
    assert!(
        within(pm_m, pm_p, 0.10),
        "PM measured {pm_m}, predicted {pm_p}"
    );
    assert!(
        within(ms_m, ms_p, 0.10),
        "M_s measured {ms_m}, predicted {ms_p}"
    );

    let written = Config::load(&out_file).unwrap();
    let plant = written.plant.unwrap();
    let (j, b) = (plant.inertia, plant.damping);
    assert!(within(j, J, 0.01) && within(b, B, 0.01), "fit J {j}, B {b}");
    let proposed = written.controller.gains;
    assert!(
        !gains_close(&proposed, &before),
        "autotune proposed the running gains"
    );

    // The file written: the gate admits it (another command's run of it).
    let check = Command::new(fracaxis_bin())
        .args(["stability", "--check", "--config"])
        .arg(&out_file)
        .output()
        .unwrap();
    assert!(check.status.success(), "stability --check: {check:?}");

    // The trial handed the running gains back before --apply reloaded the new ones.
    let back = rig.wait_log(
        "trial: the excitation ran to its end",
        1,
        Duration::from_secs(10),
    );
    assert!(back[0].contains("running gains handed back"), "{back:?}");
    let after = rig.status().gains;
    assert!(gains_close(&after, &proposed), "{after:?} vs {proposed:?}");
    let kept = rig.config.with_file_name("fracaxis.toml.before-autotune");
    assert_eq!(std::fs::read_to_string(kept).unwrap(), source);
    let running = Config::load(&rig.config).unwrap();
    assert!(gains_close(&running.controller.gains, &proposed));
    assert!(rig.daemon.alive());
}
