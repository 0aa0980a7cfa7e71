//! `fracaxis ctl` against a live control socket served over a fake axis.

use std::process::Command;
use std::sync::{Arc, Mutex};

use fracaxis::axis::service::{
    Axis, AxisCommand, AxisError, AxisState, AxisStatus, LatencySummary,
};
use fracaxis::control::{Gains, LiveTuning, PiiddGains};
use fracaxis::daemon::control_socket::ControlSocket;

struct Fake {
    commands: Mutex<Vec<AxisCommand>>,
}

impl Axis for Fake {
    fn status(&self) -> AxisStatus {
        AxisStatus {
            state: AxisState::Fault {
                reason: "drive error 0x7500".into(),
            },
            position: -1.25,
            target: Some(80.0),
            gains: Gains::Piidd(PiiddGains {
                kp: 0.5,
                ki: 0.005,
                khi: 0.1,
                kd: 0.035,
                khd: 0.2,
            }),
            filter: fracaxis::control::FilterSpec::new(
                &[fracaxis::control::filter::Notch {
                    frequency: 150.0,
                    depth_db: -20.0,
                    width: fracaxis::control::filter::Width::Hz(30.0),
                }],
                None,
            )
            .unwrap(),
            cycles: 1234,
            faults: 1,
            missed: 0,
            feedback_missed: 0,
            zero: 0.0,
            latency: LatencySummary {
                p50_us: 8.0,
                p99_us: 21.5,
                max_us: 60.0,
            },
            torque_limit: Some(fracaxis::limits::TorqueLimit {
                value: 1.7,
                source: fracaxis::limits::TorqueLimitSource::DriveMaxTorque,
            }),
            saturated_cycles: 12,
            drive_limit_cycles: 3,
        }
    }
    fn command(&self, cmd: AxisCommand) -> Result<(), AxisError> {
        if let AxisCommand::Move { .. } = cmd {
            return Err(AxisError::WrongState {
                state: "fault".into(),
                detail: "reset the fault first".into(),
            });
        }
        self.commands.lock().unwrap().push(cmd);
        Ok(())
    }
    fn retune(&self, _: LiveTuning) -> Result<(), AxisError> {
        Ok(())
    }
    fn progressed(&self) -> u64 {
        1234
    }
}

fn ctl(socket: &std::path::Path, args: &[&str]) -> (bool, String, String) {
    let out = Command::new(env!("CARGO_BIN_EXE_fracaxis"))
        .arg("ctl")
        .arg("--socket")
        .arg(socket)
        .args(args)
        .output()
        .unwrap();
    (
        out.status.success(),
        String::from_utf8(out.stdout).unwrap(),
        String::from_utf8(out.stderr).unwrap(),
    )
}

#[test]
fn ctl_talks_to_the_daemon_and_reports_refusals() {
    let dir = std::env::temp_dir().join(format!("fracaxis-ctl-{}", std::process::id()));
    let path = dir.join("ctl.sock");
    let axis = Arc::new(Fake {
        commands: Mutex::new(Vec::new()),
    });

    // Not running yet: a clear error.
    let (ok, _, err) = ctl(&path, &["status"]);
    assert!(!ok && err.contains("not running"), "{err}");

    let rt = tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()
        .unwrap();
    let (tx, rx) = tokio::sync::oneshot::channel::<()>();
    let socket = rt.block_on(async { ControlSocket::bind(&path) }).unwrap();
    let server = std::thread::spawn({
        let axis = axis.clone();
        move || {
            rt.block_on(socket.serve(
                std::sync::Arc::new(fracaxis::axis::service::AxisSet::single(axis)),
                Arc::default(),
                async move {
                    let _ = rx.await;
                },
            ))
        }
    });

    let (ok, out, err) = ctl(&path, &["status"]);
    assert!(ok, "{err}");
    assert!(out.contains("fault: drive error 0x7500"), "{out}");
    assert!(
        out.contains("-1.250000 rad")
            && out.contains("p99 21.5 µs")
            && out.contains("limit ±1.7 N·m (the drive's max torque 0x6072)")
            && out
                .contains("12 cycles at the host torque limit, 3 with the drive's internal limit"),
        "{out}"
    );
    assert!(
        out.contains("piidd:") && out.contains("khd=2.0000e-1"),
        "{out}"
    );

    assert!(
        out.contains("filter    notch 150.000 Hz, depth -20.00 dB, width 30.000 Hz"),
        "{out}"
    );

    let (ok, out, _) = ctl(&path, &["gains", "--json"]);
    assert!(ok);
    let v: serde_json::Value = serde_json::from_str(out.trim()).unwrap();
    assert_eq!(v["gains"]["khi"], 0.1);
    assert_eq!(v["filter"]["notch"][0]["frequency"], 150.0);
    let (ok, out, _) = ctl(&path, &["gains"]);
    assert!(ok);
    assert!(
        out.contains("khd=2.0000e-1") && out.contains("filter: notch 150.000 Hz, depth -20.00 dB"),
        "{out}"
    );

    let (ok, _, err) = ctl(&path, &["move", "-3.5"]);
    assert!(!ok && err.contains("reset the fault first"), "{err}");
    let (ok, out, _) = ctl(&path, &["fault-reset"]);
    assert!(ok && out.contains("fault reset"), "{out}");
    let (ok, _, _) = ctl(&path, &["stop"]);
    assert!(ok);
    assert_eq!(
        axis.commands.lock().unwrap()[..],
        [AxisCommand::FaultReset, AxisCommand::Stop]
    );

    tx.send(()).unwrap();
    server.join().unwrap();
    assert!(!path.exists());
    let _ = std::fs::remove_dir_all(&dir);
}
