//! Every offline subcommand whose reader goes away (`fracaxis … | head`) ends quietly: killed by
//! SIGPIPE (status 141 in a shell) or exit 0, never the standard library's "failed printing to
//! stdout" panic (exit 101).

use std::io::Read;
use std::os::unix::process::ExitStatusExt;
use std::path::PathBuf;
use std::process::{Command, Stdio};

fn repo(p: &str) -> String {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join(p)
        .to_string_lossy()
        .into_owned()
}

/// Run `args` with stdout a pipe whose reader reads `keep` bytes and then closes it; the status
/// and stderr.
fn cut(args: &[&str], keep: usize) -> (std::process::ExitStatus, String) {
    let mut child = Command::new(env!("CARGO_BIN_EXE_fracaxis"))
        .args(args)
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let mut stdout = child.stdout.take().unwrap();
    let mut buf = vec![0u8; keep];
    let _ = stdout.read(&mut buf);
    drop(stdout);
    let mut err = String::new();
    child
        .stderr
        .take()
        .unwrap()
        .read_to_string(&mut err)
        .unwrap();
    (child.wait().unwrap(), err)
}

#[test]
fn a_closed_pipe_ends_every_offline_command_quietly() {
    let pid = repo("config/pid.toml");
    let h = repo("config/piidd-h.toml");
    // Long outputs: a ρ family, the Bode tables, three simulations, the design table.
    let runs: Vec<Vec<&str>> = vec![
        vec![
            "tune",
            "--kp",
            "0.25",
            "--ki",
            "0.005",
            "--kd",
            "0.035",
            "--rho",
            "1.5,2,2.5,3,3.5,4,5,6,8,10",
        ],
        vec!["sim", "--config", &pid, "--config", &h],
        vec!["bode", "--config", &pid, "--config", &h],
        vec!["stability", "--config", &h],
        vec!["step", "--config", &pid],
        vec![
            "design",
            "--config",
            &pid,
            "--crossover",
            "35",
            "--phase-margin",
            "60",
        ],
        vec!["--help"],
    ];
    for args in &runs {
        // Close at once (before the first line) and after a few bytes.
        for keep in [0, 16] {
            let (status, err) = cut(args, keep);
            assert!(
                !err.contains("panicked") && !err.contains("Broken pipe"),
                "{args:?}: {err}"
            );
            assert!(
                status.success() || status.signal() == Some(libc::SIGPIPE),
                "{args:?}: {status:?} {err}"
            );
        }
    }
}
