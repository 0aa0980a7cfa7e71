//! `fracaxis ctl autotune` over a real SocketCAN interface (vcan0; name from `FRACAXIS_CAN_IF`) on
//! config/real-world.toml's rotor at a 1 ms period (Nyquist 500 Hz): the daemon (`fracaxis run`)
//! under the paper's PID against the virtual rotor with its 150 Hz shaft, 0.5 ms transport delay,
//! 1 kHz current loop, friction and encoder noise — a rotor that is not the daemon's `[plant]`
//! (rigid J, B) and not the model autotune fits either. Issue 22's "must show", in one daemon
//! run with `--apply` (the VM's time is dear), checked against figures from elsewhere:
//! - the fitted resonance, computed here from the written `[plant]` and `[plant.load]` (J, J_l,
//!   k), within 5 % of the rotor's closed form √(k(1/J_m + 1/J_l))/2π; the fitted delay (written
//!   `[plant].transport_delay`: the effective one, no current loop modelled) within 20 % of
//!   0.5 ms + 1/(2π·1 kHz) = 0.659 ms, the transport delay plus the current loop's lag;
//! - the measured PM and M_s, read from the header of the file autotune writes, within 10 % of
//!   the gate's prediction *on the fitted model* (computed here from the figures, not taken from
//!   its verdict): off-model, since the rotor is not the model — the 10 % holds the fit and the
//!   gate to the axis, not the code to itself;
//! - the file written is admitted by `fracaxis stability --check` (the daemon's gate as another
//!   command runs it) and carries the proposed gains and the fitted plant;
//! - the notch `design`'s rule gives for the fitted resonance is in the file's
//!   `[controller.filter]`, centred within 5 % of the rotor's closed-form f_r, and the gains were
//!   designed, gated and measured with it (the trials hand the filter to the loop with the gains);
//! - the trial gave the running gains and filter back (the daemon's log says so) and `--apply`
//!   reloaded the proposed ones, notch included: `ctl status` shows them; the old file is kept
//!   beside the running one;
//! - the notch lowers the measured M_s under the paper's gains: the first file again with the
//!   notch added, reloaded live (`ctl reload`, the review a SIGHUP runs: the paper's gains and
//!   the notch in force together), and `ctl bode --excite torque` over autotune's plant band gives a lower
//!   peak of |S| = |1/(1 + C·P)| over its coherent points than autotune's own response under the
//!   same gains without it (step 2, `DIR/response/bode.csv`) — two closed-loop measurements of
//!   the rotor, C the running law and filter each time.
//!
//! The emulated VM cannot hold a 1 ms loop: the rotor runs in lockstep (its physics advance one
//! period per SYNC, so the wall clock's stalls cost time, not physics) and `[rt].slowdown = 6`
//! runs the loop every 6 ms of wall time. `--duration 4`: each of autotune's four excitations
//! (the move, the response, two trials), and the `ctl bode` after, lasts 4 s of the loop's
//! time. The in-process twin of these steps, deterministic on simulated time, is
//! tests/identify_frf.rs's.
//!
//! A second test tunes a PI^λD^μ axis at its running orders (λ and μ change only by a restart):
//! plumbing on the ideal rotor, said in its doc.
//!
//! Run through `scripts/can-tests`, which builds the binaries and boots a VM with vcan where the
//! kernel has no CAN.

use std::f64::consts::TAU;
use std::path::Path;
use std::process::Command;
use std::time::{Duration, Instant};

use fracaxis::config::Config;
use fracaxis::control::Gains;
use fracaxis::identify::autotune::plant_band;

#[path = "support/procs.rs"]
mod procs;
#[path = "support/rig.rs"]
mod rig;

use procs::{fracaxis_bin, iface, serial, socket_path};
use rig::{Rig, HB_FACTOR, HB_MS, TPDO_LIMIT, TPDO_TIMEOUT_US};

/// The rotor's figures from config/real-world.toml's `[plant]` and `[rotor]`.
const J: f64 = 1.04e-3;
const J_L: f64 = 0.74e-3;
const K: f64 = 190.0;
const DELAY: f64 = 0.5e-3;
const CURRENT_HZ: f64 = 1000.0;

/// config/real-world.toml at 1 ms under the paper's PID (its `[controller.tune]`'s PID as the
/// law: PII½DD½'s ρ rule with 6 taps admits no design on this rotor at 1 ms), with the rig's
/// `[drive]`, `[daemon]`, `[safety]` settings (those of `rig::config_text`, whose presets end
/// with `[drive]`; this one ends with `[rotor.load]`) and `[rt].slowdown`.
fn config(dir: &Path) -> String {
    let text = rig::preset("real-world.toml");
    let fast = text.replace("period = 0.006 ", "period = 0.001 ");
    assert_ne!(fast, text, "real-world.toml's period line");
    let pid = fast.replace("law = \"piidd\"", "law = \"pid\"");
    assert_ne!(pid, fast, "real-world.toml's law line");
    let pid: String = pid
        .lines()
        .filter(|l| {
            !(l.starts_with("[controller.tune]")
                || l.starts_with("rho =")
                || l.starts_with("criterion ="))
        })
        .map(|l| format!("{l}\n"))
        .collect();
    let at = pid.find("\n[rotor]").expect("real-world.toml's [rotor]");
    let (head, rotor) = pid.split_at(at);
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

fn within(x: f64, want: f64, share: f64) -> bool {
    (x - want).abs() <= share * want.abs()
}

fn gains_close(a: &Gains, b: &Gains) -> bool {
    a.law_name() == b.law_name()
        && a.named()
            .zip(b.named())
            .all(|((_, x), (_, y))| within(x, y, 1e-12))
}

/// The number after `word` in `line`.
fn after_word(line: &str, word: &str) -> f64 {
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
}

#[test]
#[ignore = "needs vcan0: run through scripts/with-vcan"]
fn autotune_on_the_real_world_rotor_at_1ms_fits_the_shaft_notches_it_confirms_writes_and_applies() {
    let _g = serial();
    let jm = J - J_L;
    let fr = (K * (1.0 / jm + 1.0 / J_L)).sqrt() / TAU;
    let effective = DELAY + 1.0 / (TAU * CURRENT_HZ);
    let dir = rig::fresh_dir();
    let text = config(&dir);
    let mut rig = holding(dir, &text);
    eprintln!(
        "holding {:.1} s after the rotor started",
        rig.rotor_started.elapsed().as_secs_f64()
    );
    let held = rig.status();
    let before = held.gains;
    assert_eq!(
        held.filter.notches().count(),
        0,
        "real-world.toml runs no notch"
    );
    let source = std::fs::read_to_string(&rig.config).unwrap();
    let out_file = rig.dir.join("tuned.toml");
    // Text output, for people (printed: the transcript of docs/tuning.md); its figures are
    // checked from the file it writes, whose header and tables carry them.
    let text = autotune(&rig, &["--duration", "4", "--apply"], &out_file);
    assert!(text.contains("8 applied"), "{text}");

    // The fit, from the file written: the shaft and the delay against the rotor's own figures.
    let written = Config::load(&out_file).unwrap();
    let plant = written.plant.unwrap();
    let load = written
        .plant_dynamics
        .load
        .unwrap_or_else(|| panic!("no [plant.load] in {}", written_text(&out_file)));
    let got_fr =
        (load.stiffness * (1.0 / (plant.inertia - load.inertia) + 1.0 / load.inertia)).sqrt() / TAU;
    let got_delay = written.plant_dynamics.transport_delay;
    eprintln!(
        "fitted f_r {got_fr:.3} Hz (rotor {fr:.3} Hz), τ {:.4} ms (effective {:.4} ms), J {:.4e} (rotor {J:.4e})",
        1e3 * got_delay,
        1e3 * effective,
        plant.inertia
    );
    assert!(within(got_fr, fr, 0.05), "f_r {got_fr} vs {fr}");
    assert!(
        within(got_delay, effective, 0.20),
        "τ {got_delay} vs {effective}"
    );

    // The notch for it, in the file written: the filter the proposal was designed and measured with.
    let notches: Vec<_> = written.controller.filter.notches().copied().collect();
    assert_eq!(notches.len(), 1, "{}", written_text(&out_file));
    eprintln!(
        "notch {:.3} Hz, {:.2} dB, {:.3} Hz wide",
        notches[0].frequency,
        notches[0].depth_db,
        notches[0].width_hz()
    );
    assert!(
        within(notches[0].frequency, fr, 0.05),
        "notch at {} Hz vs the rotor's {fr} Hz",
        notches[0].frequency
    );

    // The prediction (on the fitted model) against the measurement.
    let header = written_text(&out_file);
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

    // The trials handed the running gains back before --apply reloaded the new ones.
    let back = rig.wait_log(
        "trial: the excitation ran to its end",
        1,
        Duration::from_secs(10),
    );
    assert!(
        back.iter()
            .all(|l| l.contains("running gains handed back, with their filter")),
        "{back:?}"
    );
    let in_force = rig.status();
    let after = in_force.gains;
    assert!(gains_close(&after, &proposed), "{after:?} vs {proposed:?}");
    assert_eq!(
        in_force.filter, written.controller.filter,
        "the filter in force after --apply"
    );
    let kept = rig.config.with_file_name("fracaxis.toml.before-autotune");
    assert_eq!(std::fs::read_to_string(kept).unwrap(), source);
    let running = Config::load(&rig.config).unwrap();
    assert!(gains_close(&running.controller.gains, &proposed));
    assert_eq!(running.controller.filter, written.controller.filter);

    // The notch alone: the paper's gains back with it, live, and the plant band measured again.
    let without = peak_sensitivity_csv(&rig.dir.join("tuned.d/response/bode.csv"));
    let n = notches[0];
    std::fs::write(
        &rig.config,
        format!(
            "{source}\n[controller.filter]\nnotch = [{{ frequency = {}, depth = {}, width = {} }}]\n",
            n.frequency,
            n.depth_db,
            n.width_hz()
        ),
    )
    .unwrap();
    let reload = Command::new(fracaxis_bin())
        .args(["ctl", "--config"])
        .arg(&rig.config)
        .arg("reload")
        .output()
        .unwrap();
    let said = String::from_utf8_lossy(&reload.stdout).into_owned();
    if !reload.status.success() || !said.contains("applied") {
        rig.fail(&format!(
            "ctl reload of the paper's gains with the notch: {reload:?}"
        ));
    }
    let t0 = Instant::now();
    let in_force = loop {
        let st = rig.status();
        if gains_close(&st.gains, &before) || t0.elapsed() > Duration::from_secs(10) {
            break st;
        }
        std::thread::sleep(Duration::from_millis(50));
    };
    assert!(
        gains_close(&in_force.gains, &before),
        "{:?}",
        in_force.gains
    );
    assert_eq!(in_force.filter, written.controller.filter);
    let [lo, hi] = plant_band(0.001);
    let bode_dir = rig.dir.join("notched");
    let out = Command::new(fracaxis_bin())
        .args(["ctl", "--config"])
        .arg(&rig.config)
        .args(["bode", "--excite", "torque", "--duration", "4", "--band"])
        .arg(format!("{lo}:{hi}"))
        .arg("--out")
        .arg(&bode_dir)
        .output()
        .unwrap();
    if !out.status.success() {
        rig.fail(&format!("ctl bode with the notch: {out:?}"));
    }
    let with = peak_sensitivity_csv(&bode_dir.join("bode.csv"));
    eprintln!(
        "measured peak |S| over {lo:.2} … {hi:.2} rad/s under the paper's gains: {without:.4} without the notch, {with:.4} with it"
    );
    assert!(
        with < without,
        "the notch did not lower the measured M_s: {with} against {without}"
    );
    assert!(rig.daemon.alive());
}

/// `ctl autotune` on a PI^λD^μ axis: config/pid.toml's ideal rotor at 6 ms with the law
/// PI^λD^μ at λ = 0.8, μ = 0.9 (the paper's PID carried to those orders), `--model rigid`:
/// compare's search over K_p, K_fi, K_fd at the running orders (they change only by a restart),
/// the proposed gains trialled at them, confirmed and written with them. On the ideal rotor the
/// model is the rotor, so the confirmation is plumbing — a fractional law's gains searched,
/// trialled and written at held orders — not a check of control.
#[test]
#[ignore = "needs vcan0: run through scripts/with-vcan"]
fn autotune_of_a_pilambdadmu_axis_searches_at_its_running_orders() {
    let _g = serial();
    let dir = rig::fresh_dir();
    let pid = rig::config_text(&dir, "pid.toml", "", "", "");
    let text: String = pid
        .lines()
        .map(|l| {
            if l.starts_with("law = \"pid\"") {
                "law = \"pilambdadmu\"".to_string()
            } else if l.starts_with("ki = ") {
                "kfi = 0.0109\nlambda = 0.8".to_string()
            } else if l.starts_with("kd = ") {
                "kfd = 0.0427\nmu = 0.9".to_string()
            } else {
                l.to_string()
            }
        })
        .map(|l| format!("{l}\n"))
        .collect();
    assert_ne!(text, pid, "pid.toml's [controller] lines");
    let mut rig = holding(dir, &text);
    let before = rig.status().gains;
    assert_eq!(before.law_name(), "pilambdadmu");
    let out_file = rig.dir.join("tuned.toml");
    let said = autotune(&rig, &["--model", "rigid", "--duration", "4"], &out_file);
    assert!(
        said.contains("at the running orders λ = 0.8, μ = 0.9"),
        "{said}"
    );
    let written = Config::load(&out_file).unwrap();
    let Gains::PiLambdaDMu(g) = written.controller.gains else {
        panic!("{:?}", written.controller.gains)
    };
    assert_eq!((g.lambda, g.mu), (0.8, 0.9));
    assert!(
        !gains_close(&written.controller.gains, &before),
        "autotune proposed the running gains"
    );
    // Nothing applied: the running gains are still the file's.
    assert!(gains_close(&rig.status().gains, &before));
    assert!(rig.daemon.alive());
}

/// The lockstep rotor (node 1) and the daemon on `text` in `dir`, once the daemon holds.
fn holding(dir: std::path::PathBuf, text: &str) -> Rig {
    let sync_timeout = (HB_MS * HB_FACTOR).to_string();
    let mut rig = Rig::spawn(
        dir,
        text,
        &[1],
        &["--sync-timeout-ms", &sync_timeout, "--lockstep"],
    );
    rig.wait_state("holding", procs::PROCESS_START);
    rig
}

/// `fracaxis ctl --config RUNNING autotune ARGS --out OUT` against the rig's daemon: its text
/// output, printed; the rig fails unless it succeeds and says the prediction was confirmed.
fn autotune(rig: &Rig, args: &[&str], out_file: &Path) -> String {
    let t0 = Instant::now();
    let out = Command::new(fracaxis_bin())
        .args(["ctl", "--config"])
        .arg(&rig.config)
        .arg("autotune")
        .args(args)
        .arg("--out")
        .arg(out_file)
        .output()
        .unwrap();
    let text = String::from_utf8_lossy(&out.stdout).into_owned();
    eprintln!(
        "--- ctl autotune {} ({:.1} s) ---\n{text}---",
        args.join(" "),
        t0.elapsed().as_secs_f64()
    );
    if !out.status.success() {
        rig.fail(&format!("ctl autotune {}: {out:?}", args.join(" ")));
    }
    if !text.contains("confirmed: PM and M_s within ±10 %") {
        rig.fail(&format!(
            "ctl autotune {}: not confirmed:\n{text}",
            args.join(" ")
        ));
    }
    text
}

/// The largest measured |S| over the points of a bode.csv (`ctl bode`'s, `bode --record`'s)
/// whose coherence is at least 0.95.
fn peak_sensitivity_csv(path: &Path) -> f64 {
    let text = std::fs::read_to_string(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    let mut lines = text.lines();
    let head: Vec<&str> = lines.next().unwrap().split(',').collect();
    let col = |name: &str| {
        head.iter()
            .position(|h| *h == name)
            .unwrap_or_else(|| panic!("no {name} in {}", path.display()))
    };
    let (s_db, coherence) = (col("s_db"), col("coherence"));
    let peak = lines
        .map(|l| {
            l.split(',')
                .map(|x| x.parse::<f64>().unwrap_or(f64::NAN))
                .collect::<Vec<_>>()
        })
        .filter(|r| r[coherence] >= 0.95)
        .map(|r| 10f64.powf(r[s_db] / 20.0))
        .fold(f64::NAN, f64::max);
    assert!(peak.is_finite(), "no coherent point in {}", path.display());
    peak
}

fn written_text(p: &Path) -> String {
    std::fs::read_to_string(p).unwrap()
}
