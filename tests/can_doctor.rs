//! `fracaxis doctor --json` on the machine it runs on, each finding held to what that machine's
//! own tools say: the kernel's files and `uname -v` for PREEMPT_RT and the clock source,
//! iproute2's `ip -details -json link show` for the CAN interface, `id -u` for the privileges,
//! `cyclictest` (rt-tests) beside the measurement. `scripts/can-tests` runs these in the vcan VM
//! on the stock Debian kernel and (`FRACAXIS_VM_KERNEL=rt`) on the PREEMPT_RT one, so the pair
//! shows doctor right on both kernels; each test writes doctor's report to the log whole.
//!
//! Needs a CAN interface that is up (`vcan0`, or the one named by `FRACAXIS_CAN_IF`): ignored by a
//! plain `cargo test`. Nothing asserts a time: the VM's CPU is emulated, so the measurement's
//! figures are the emulator's; what is checked is that they were taken and judged as the help says.

use std::io::Write;
use std::path::PathBuf;
use std::process::Command;

use serde_json::Value;

/// The interface under test: `FRACAXIS_CAN_IF`, or `vcan0`.
fn iface() -> String {
    std::env::var("FRACAXIS_CAN_IF").unwrap_or_else(|_| "vcan0".to_string())
}

/// A configuration naming the interface under test (6 ms, SCHED_FIFO 80: the defaults).
fn config() -> PathBuf {
    let dir = std::env::var_os("FRACAXIS_VM_OUT")
        .or_else(|| std::env::var_os("TMPDIR"))
        .map_or_else(std::env::temp_dir, PathBuf::from);
    let path = dir.join(format!("can-doctor-{}.toml", std::process::id()));
    std::fs::write(
        &path,
        format!(
            "[controller]\nlaw = \"pid\"\nperiod = 0.006\nkp = 0.25\nki = 0.005\nkd = 0.035\n\n\
             [drive]\ninterface = \"{}\"\n",
            iface()
        ),
    )
    .unwrap();
    path
}

/// `fracaxis`: from `FRACAXIS_BIN_DIR` when it is set (scripts/can-tests sets it to the release
/// build, the binary a user runs), else the one cargo built for this test.
fn fracaxis_bin() -> PathBuf {
    match std::env::var_os("FRACAXIS_BIN_DIR") {
        Some(d) if !d.is_empty() => PathBuf::from(d).join("fracaxis"),
        _ => PathBuf::from(env!("CARGO_BIN_EXE_fracaxis")),
    }
}

/// Runs `fracaxis doctor --config … --json ARGS`, writes its report to the log (past libtest's
/// capture, so that CI's log shows it), and returns the report and the exit code.
fn doctor(args: &[&str]) -> (Value, i32) {
    let out = Command::new(fracaxis_bin())
        .arg("doctor")
        .arg("--config")
        .arg(config())
        .arg("--json")
        .args(args)
        .output()
        .expect("fracaxis runs");
    let text = String::from_utf8(out.stdout).expect("UTF-8");
    let mut log = std::io::stderr().lock();
    let _ = writeln!(
        log,
        "---- fracaxis doctor --json {} ----\n{text}",
        args.join(" ")
    );
    let report: Value = serde_json::from_str(&text).unwrap_or_else(|e| {
        panic!(
            "doctor's --json is not JSON ({e}); stderr: {}",
            String::from_utf8_lossy(&out.stderr)
        )
    });
    (report, out.status.code().expect("exited"))
}

/// The finding named `check`.
fn finding<'a>(report: &'a Value, check: &str) -> &'a Value {
    report["findings"]
        .as_array()
        .expect("findings")
        .iter()
        .find(|f| f["check"] == check)
        .unwrap_or_else(|| panic!("no finding {check} in {report}"))
}

fn verdict<'a>(report: &'a Value, check: &str) -> &'a str {
    finding(report, check)["verdict"].as_str().expect("verdict")
}

fn seen<'a>(report: &'a Value, check: &str) -> &'a str {
    finding(report, check)["seen"].as_str().expect("seen")
}

/// A command's standard output, trimmed.
fn output_of(program: &str, args: &[&str]) -> String {
    let out = Command::new(program)
        .args(args)
        .output()
        .unwrap_or_else(|e| panic!("{program}: {e}"));
    assert!(out.status.success(), "{program} {args:?} failed");
    String::from_utf8(out.stdout).unwrap().trim().to_string()
}

/// Exit status 1 exactly when a finding fails, as `doctor --help` says.
fn assert_exit_follows_findings(report: &Value, code: i32) {
    let any_fail = report["findings"]
        .as_array()
        .unwrap()
        .iter()
        .any(|f| f["verdict"] == "fail");
    assert_eq!(
        code,
        i32::from(any_fail),
        "exit status against the findings"
    );
}

#[test]
#[ignore = "needs vcan0: run through scripts/can-tests"]
fn doctor_reports_this_kernel_and_interface_as_their_own_tools_do() {
    let (report, code) = doctor(&["--quick"]);
    assert!(report["measurement"].is_null(), "--quick measures nothing");
    assert_exit_follows_findings(&report, code);

    // PREEMPT_RT: the kernel's own flag and its version string.
    let realtime = std::fs::read_to_string("/sys/kernel/realtime").is_ok_and(|s| s.trim() == "1");
    let uname_v = output_of("uname", &["-v"]);
    assert_eq!(
        realtime,
        uname_v.contains("PREEMPT_RT"),
        "/sys/kernel/realtime and uname -v ({uname_v}) disagree: the check below means nothing"
    );
    let rt = verdict(&report, "kernel.preempt_rt");
    assert_eq!(
        rt == "pass",
        realtime,
        "kernel.preempt_rt {rt} on {uname_v}"
    );
    assert!(
        seen(&report, "kernel.preempt_rt").contains(&uname_v),
        "the finding quotes uname -v ({uname_v})"
    );

    // The clock source the kernel reports.
    let clock =
        std::fs::read_to_string("/sys/devices/system/clocksource/clocksource0/current_clocksource")
            .unwrap();
    assert!(
        seen(&report, "kernel.clocksource").starts_with(clock.trim()),
        "kernel.clocksource names {}",
        clock.trim()
    );

    // The interface, as iproute2 describes it: a vcan, up.
    let name = iface();
    let ip: Value = serde_json::from_str(&output_of(
        "ip",
        &["-details", "-json", "link", "show", &name],
    ))
    .unwrap();
    let link = &ip[0];
    assert_eq!(link["link_type"], "can", "ip: {link}");
    let up = link["flags"].as_array().unwrap().iter().any(|f| f == "UP");
    assert!(up, "the tests' interface is up (ip: {link})");
    let kind = link["linkinfo"]["info_kind"].as_str().unwrap_or("can");
    assert_eq!(verdict(&report, "can.interface"), "pass");
    assert!(
        seen(&report, "can.interface").starts_with(&format!("{name}: {kind}, up")),
        "can.interface: {}",
        seen(&report, "can.interface")
    );
    if kind == "vcan" {
        assert_eq!(verdict(&report, "can.irq_thread"), "pass", "no interrupt");
    }

    // Root in the VM: SCHED_FIFO and memory locking are allowed.
    if output_of("id", &["-u"]) == "0" {
        assert_eq!(verdict(&report, "privileges.rtprio"), "pass");
        assert_eq!(verdict(&report, "privileges.memlock"), "pass");
    }
}

#[test]
#[ignore = "needs vcan0: run through scripts/can-tests"]
fn doctor_measures_the_loop_timer_beside_cyclictest() {
    let (report, code) = doctor(&[]);
    assert_exit_follows_findings(&report, code);
    let m = &report["measurement"];
    assert_eq!(m["period_us"], 6000.0, "at [controller].period");
    let ours = &m["fracaxis"];
    assert!(ours.is_object(), "the loop's timer ran: {m}");
    let (p50, p99, max) = (
        ours["p50_us"].as_f64().unwrap(),
        ours["p99_us"].as_f64().unwrap(),
        ours["max_us"].as_f64().unwrap(),
    );
    assert!(0.0 <= p50 && p50 <= p99 && p99 <= max, "{ours}");
    let cyclictest_installed = Command::new("sh")
        .args(["-c", "command -v cyclictest"])
        .output()
        .is_ok_and(|o| o.status.success());
    assert_eq!(
        m["cyclictest"].is_object(),
        cyclictest_installed,
        "cyclictest measured beside the loop exactly when it is installed: {m}"
    );
    // The verdict is the help's: FAIL for a wake-up a whole period late or a phase missed.
    let late = max >= 6000.0 || m["missed_phases"].as_u64().unwrap() > 0;
    assert_eq!(verdict(&report, "measure.timer") == "fail", late, "{m}");
}
