//! `fracaxis ctl scope` through a live control socket served over a stand-in axis whose ring a
//! thread fills as a loop would (one sample per millisecond of wall time, cycle index k, the
//! loop's Ts = 6 ms in `t`), with e_k = (k mod 200)·1 mrad and θ_k = −e_k.
//!
//! Independent figures: `error-above=0.15` fires first on a sample with k mod 200 = 151
//! (e = 0.151 rad, the first over 0.15); `--pre 0.1 --post 0.2` at 6 ms keep ⌊0.1/0.006⌋ = 16
//! samples before it and ⌊0.2/0.006⌋ = 33 after; a scope that waits does not hold up another
//! client; no trigger within the timeout is the error the protocol promises.

use std::process::Command;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::time::Duration;

use fracaxis::axis::handle::SampleRing;
use fracaxis::axis::service::{Axis, AxisCommand, AxisError, AxisSet, AxisStatus, SampleWindow};
use fracaxis::axis::CycleSample;
use fracaxis::control::{Gains, LiveTuning, PidGains};
use fracaxis::daemon::control_socket::ControlSocket;
use fracaxis::servo::ServoState;

const TS: f64 = 0.006;

struct Looping {
    ring: Mutex<SampleRing>,
    cycles: AtomicU64,
}

fn sample(k: u64) -> CycleSample {
    let e = (k % 200) as f64 * 1e-3;
    CycleSample {
        axis: 0,
        k,
        t: k as f64 * TS,
        reference: 0.0,
        position: -e,
        error: e,
        torque: 0.1,
        torque_law: 0.2,
        velocity_actual: f64::NAN,
        torque_actual: 0.05,
        latency_ns: 10_000,
        state: ServoState::Holding,
        move_id: 0,
        saturated: false,
        drive_limit: false,
        missed: false,
    }
}

impl Axis for Looping {
    fn status(&self) -> AxisStatus {
        AxisStatus::holding(
            Gains::Pid(PidGains {
                kp: 0.25,
                ki: 0.005,
                kd: 0.035,
            }),
            self.cycles.load(Ordering::Relaxed),
        )
    }
    fn command(&self, _: AxisCommand) -> Result<(), AxisError> {
        Ok(())
    }
    fn retune(&self, _: LiveTuning) -> Result<(), AxisError> {
        Ok(())
    }
    fn progressed(&self) -> u64 {
        self.cycles.load(Ordering::Relaxed)
    }
    fn samples(&self, since: u64, max: usize) -> Result<SampleWindow, AxisError> {
        Ok(self.ring.lock().unwrap().window(since, max, 0, TS))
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
fn scope_captures_around_its_trigger_through_the_socket() {
    let dir = std::env::temp_dir().join(format!("fracaxis-scope-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    let path = dir.join("ctl.sock");
    let axis = Arc::new(Looping {
        ring: Mutex::new(SampleRing::spanning(12.5, TS)),
        cycles: AtomicU64::new(0),
    });
    let stop = Arc::new(AtomicBool::new(false));
    let feeder = std::thread::spawn({
        let (axis, stop) = (axis.clone(), stop.clone());
        move || {
            let mut k = 0;
            while !stop.load(Ordering::Relaxed) {
                axis.ring.lock().unwrap().push(sample(k));
                axis.cycles.store(k, Ordering::Relaxed);
                k += 1;
                std::thread::sleep(Duration::from_millis(1));
            }
        }
    });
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
                Arc::new(AxisSet::single(axis)),
                Arc::default(),
                async move {
                    let _ = rx.await;
                },
            ))
        }
    });

    let out_dir = dir.join("e");
    let out_s = out_dir.to_str().unwrap();
    let (ok, out, err) = ctl(
        &path,
        &[
            "--json",
            "scope",
            "--trigger",
            "error-above=0.15",
            "--pre",
            "0.1",
            "--post",
            "0.2",
            "--channels",
            "e,theta,m_law,velocity_actual",
            "--out",
            out_s,
        ],
    );
    assert!(ok, "{err}");
    let v: serde_json::Value = serde_json::from_str(out.trim()).unwrap();
    assert_eq!(v["trigger"], "error-above=0.15");
    assert_eq!(v["samples"], 16 + 1 + 33);
    assert_eq!(v["dropped"], 0);
    let t_trigger = v["t_trigger"].as_f64().unwrap();
    let k_trigger = (t_trigger / TS).round() as u64;
    assert_eq!(k_trigger % 200, 151, "the first sample over 0.15 rad");

    let csv = std::fs::read_to_string(out_dir.join("scope.csv")).unwrap();
    let mut lines = csv.lines();
    assert_eq!(
        lines.next().unwrap(),
        "t [s],e [rad],theta [rad],m_law [N·m],velocity_actual [rad/s]"
    );
    let rows: Vec<Vec<&str>> = lines.map(|l| l.split(',').collect()).collect();
    assert_eq!(rows.len(), 50);
    let t: Vec<f64> = rows.iter().map(|r| r[0].parse().unwrap()).collect();
    assert_eq!(t.iter().filter(|&&x| x < t_trigger).count(), 16);
    assert_eq!(t.iter().filter(|&&x| x > t_trigger).count(), 33);
    // Row by row, each value is the stand-in's for that cycle; no velocity: empty cells.
    for r in &rows {
        let k = (r[0].parse::<f64>().unwrap() / TS).round() as u64;
        let e = (k % 200) as f64 * 1e-3;
        assert_eq!(r[1].parse::<f64>().unwrap(), e);
        assert_eq!(r[2].parse::<f64>().unwrap(), -e);
        assert_eq!(r[3].parse::<f64>().unwrap(), 0.2);
        assert_eq!(r[4], "");
    }
    let svg = std::fs::read_to_string(out_dir.join("scope.svg")).unwrap();
    assert!(svg.contains("<svg") && svg.contains("trigger"), "svg");

    // A scope that waits for a trigger that never comes (θ stays within [−0.199, 0]) does
    // not hold up another client; it ends with the protocol's error.
    let waiting = std::thread::spawn({
        let path = path.clone();
        let out = dir.join("never");
        move || {
            ctl(
                &path,
                &[
                    "scope",
                    "--trigger",
                    "position-cross=5",
                    "--timeout",
                    "1.5",
                    "--out",
                    out.to_str().unwrap(),
                ],
            )
        }
    });
    std::thread::sleep(Duration::from_millis(200));
    let (ok, out, err) = ctl(&path, &["status"]);
    assert!(ok && out.contains("state     holding"), "{out}{err}");
    let (ok, _, err) = waiting.join().unwrap();
    assert!(!ok && err.contains("no trigger within 1.5 s"), "{err}");
    assert!(!dir.join("never").exists());

    // A capture longer than the ring is sure to hold is refused up front.
    let (ok, _, err) = ctl(
        &path,
        &[
            "scope",
            "--trigger",
            "move",
            "--pre",
            "8",
            "--post",
            "3",
            "--out",
            out_s,
        ],
    );
    assert!(!ok && err.contains("at most 10 s"), "{err}");

    tx.send(()).unwrap();
    server.join().unwrap();
    stop.store(true, Ordering::Relaxed);
    feeder.join().unwrap();
    let _ = std::fs::remove_dir_all(&dir);
}
