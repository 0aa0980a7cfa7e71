//! The `virtual-rotor` binary on a real SocketCAN interface (vcan0; name from
//! `FRACAXIS_CAN_IF`). Every test needs the interface: run them with `scripts/can-tests`, which
//! boots a VM with vcan where the kernel has no CAN. Each test starts its own rotor on its own
//! node ID, so the tests may run in parallel on one interface — except the two that send SYNCs
//! (every node counts them: the lockstep rotor advances on them, a fault injected at a SYNC count
//! fires on them), which take [`SYNC_LOCK`].
//!
//! Expected values come from `sim/virtual-rotor-od.md` and the closed form of the rotor's
//! response to a constant torque, never from the rotor's earlier output.

use std::os::unix::process::ExitStatusExt;
use std::path::Path;
use std::process::Stdio;
use std::time::{Duration, Instant};

use fracaxis::bus::socketcan::SocketCanBus;
use fracaxis::bus::{BusEvent, CanBus};
use fracaxis::canopen::{CanFrame, Emcy, NmtCommand, NodeId, SdoAbort};

#[path = "../../tests/support/sdo_probe.rs"]
mod probe;
#[path = "support/procs.rs"]
mod procs;
#[path = "support/raw_can.rs"]
mod raw_can;
#[path = "support/rig.rs"]
mod rig;

use procs::{iface, OnDrop, Proc};

/// A rotor process serving `nodes` with config/pid.toml and `extra` options, its log on the
/// test's stderr; SIGTERM and reap on drop.
fn start_rotor(nodes: &[u8], extra: &[&str]) -> Proc {
    let config = concat!(env!("CARGO_MANIFEST_DIR"), "/../config/pid.toml");
    Proc::new(
        rig::rotor_command(nodes, Path::new(config))
            .args(extra)
            .stderr(Stdio::inherit())
            .spawn()
            .expect("start virtual-rotor"),
        OnDrop::Terminate(Duration::from_secs(10)),
    )
}

/// Held by the tests that send SYNCs, one at a time (see the module docs).
static SYNC_LOCK: std::sync::Mutex<()> = std::sync::Mutex::new(());

fn sync_lock() -> std::sync::MutexGuard<'static, ()> {
    SYNC_LOCK.lock().unwrap_or_else(|p| p.into_inner())
}

/// How long a rotor may take to exit on SIGTERM.
const EXIT: Duration = Duration::from_secs(10);

fn open() -> SocketCanBus {
    SocketCanBus::open(&iface()).unwrap_or_else(|e| panic!("open {}: {e}", iface()))
}

fn frame(id: u16, data: &[u8]) -> CanFrame {
    CanFrame::new(id, data).unwrap()
}

/// The next frame with identifier `id`, within `timeout` (the VM is slow: be generous).
fn wait_for(bus: &mut SocketCanBus, id: u16, timeout: Duration) -> Option<CanFrame> {
    let t0 = Instant::now();
    while t0.elapsed() < timeout {
        if let Some(BusEvent::Frame(f)) = bus.recv(Duration::from_millis(50)).unwrap() {
            if f.id == id {
                return Some(f);
            }
        }
    }
    None
}

/// Upload `index:sub` from `node`, its bytes.
fn read(bus: &mut SocketCanBus, node: NodeId, index: u16, sub: u8) -> Result<Vec<u8>, SdoAbort> {
    probe::read(bus, node, index, sub).map(|d| d.as_slice().to_vec())
}

#[test]
#[ignore = "needs vcan0: run through scripts/with-vcan"]
fn boots_and_serves_sdo_then_exits_on_sigterm() {
    let node = NodeId::new(11).unwrap();
    let mut bus = open();
    let mut rotor = start_rotor(&[11], &[]);
    let boot = wait_for(&mut bus, node.heartbeat(), procs::PROCESS_START).expect("boot-up");
    assert_eq!(boot, frame(0x70B, &[0x00]));
    assert_eq!(
        read(&mut bus, node, 0x1000, 0),
        Ok(0x0002_0192u32.to_le_bytes().to_vec())
    );
    assert_eq!(
        read(&mut bus, node, 0x1008, 0),
        Ok(b"fracaxis virtual rotor".to_vec())
    );
    probe::write(&mut bus, node, 0x6072, 0, &500u16.to_le_bytes()).unwrap();
    assert_eq!(
        read(&mut bus, node, 0x6072, 0),
        Ok(500u16.to_le_bytes().to_vec())
    );
    assert_eq!(
        read(&mut bus, node, 0x2000, 0),
        Err(SdoAbort::ObjectDoesNotExist)
    );
    assert_eq!(
        probe::write(&mut bus, node, 0x1000, 0, &[0; 4]),
        Err(SdoAbort::ReadOnly)
    );
    let st = rotor.terminate(EXIT);
    assert!(st.success(), "exit {st:?} (signal {:?})", st.signal());
}

#[test]
#[ignore = "needs vcan0: run through scripts/with-vcan"]
fn emcy_on_host_heartbeat_loss() {
    let node = NodeId::new(12).unwrap();
    let mut bus = open();
    let _rotor = start_rotor(
        &[12],
        &["--host-node-id", "1", "--host-heartbeat-ms", "300"],
    );
    wait_for(&mut bus, node.heartbeat(), procs::PROCESS_START).expect("boot-up");
    for _ in 0..3 {
        bus.send(&frame(0x701, &[0x05])).unwrap();
        std::thread::sleep(Duration::from_millis(100));
    }
    // The host falls silent: EMCY 0x8130 within the timeout (plus the VM's slowness).
    let f = wait_for(&mut bus, node.emcy(), Duration::from_secs(10)).expect("EMCY");
    let (from, e) = Emcy::decode(&f).unwrap();
    assert_eq!(from, node);
    assert_eq!(e.code, 0x8130);
    assert_eq!(e.register, 0x11);
    // The drive is in Fault: statusword 0x6041 = Fault pattern (x0xx 1000) with remote.
    let sw = read(&mut bus, node, 0x6041, 0).unwrap();
    assert_eq!(u16::from_le_bytes([sw[0], sw[1]]) & 0x004F, 0x0008);
}

#[test]
#[ignore = "needs vcan0: run through scripts/with-vcan"]
fn two_nodes_from_one_process_boot_serve_sdo_and_fault_alone() {
    // No NMT broadcast here: the other tests' rotors share the interface. The SYNCs this test
    // sends are its own while it holds the lock.
    let _sync = sync_lock();
    let (a, b) = (NodeId::new(14).unwrap(), NodeId::new(15).unwrap());
    let mut bus = open();
    let mut rotor = start_rotor(&[14, 15], &["--fault-node", "15", "--fault-at", "3sync"]);
    let mut boots = [false; 2];
    let t0 = Instant::now();
    while boots != [true, true] && t0.elapsed() < procs::PROCESS_START {
        if let Some(BusEvent::Frame(f)) = bus.recv(Duration::from_millis(50)).unwrap() {
            for (k, n) in [a, b].into_iter().enumerate() {
                boots[k] |= f == frame(n.heartbeat(), &[0x00]);
            }
        }
    }
    assert_eq!(boots, [true, true], "boot-ups of nodes 14 and 15");
    for n in [a, b] {
        // Each node's own dictionary: COB-ID EMCY = $NODEID + 0x80.
        let cob = 0x80 + u32::from(n.get());
        assert_eq!(read(&mut bus, n, 0x1014, 0), Ok(cob.to_le_bytes().to_vec()));
    }
    // An NMT command to node 14 only: 14 reports Stopped, 15 still Pre-operational.
    bus.send(&NmtCommand::Stop.encode(Some(a))).unwrap();
    let hb = |bus: &mut SocketCanBus, n: NodeId| {
        let f = wait_for(bus, n.heartbeat(), Duration::from_secs(10)).expect("heartbeat");
        let f = if f.data[0] == 0x7F && n == a {
            // Possibly sent before the command arrived.
            wait_for(bus, n.heartbeat(), Duration::from_secs(10)).expect("heartbeat")
        } else {
            f
        };
        f.data[0]
    };
    assert_eq!(hb(&mut bus, a), 0x04);
    assert_eq!(hb(&mut bus, b), 0x7F);
    bus.send(&NmtCommand::EnterPreOperational.encode(Some(a)))
        .unwrap();
    // --fault-at 3sync --fault-node 15: after two SYNCs neither node is faulted; the third puts
    // node 15 in Fault (its EMCY 0x2310, 0x603F = 0x2310) and not 14. The SYNC count is the
    // test's, whenever the rotor's process got going on a loaded, emulated VM.
    let error_code = |bus: &mut SocketCanBus, n: NodeId| {
        let v = read(bus, n, 0x603F, 0).unwrap();
        u16::from_le_bytes([v[0], v[1]])
    };
    let sync = frame(0x080, &[]);
    for _ in 0..2 {
        bus.send(&sync).unwrap();
    }
    assert_eq!((error_code(&mut bus, a), error_code(&mut bus, b)), (0, 0));
    bus.send(&sync).unwrap();
    let f = wait_for(&mut bus, b.emcy(), Duration::from_secs(10)).expect("node 15's EMCY");
    let (_, e) = Emcy::decode(&f).unwrap();
    assert_eq!(e.code, 0x2310);
    let statusword = |bus: &mut SocketCanBus, n: NodeId| {
        let v = read(bus, n, 0x6041, 0).unwrap();
        u16::from_le_bytes([v[0], v[1]])
    };
    assert_eq!(error_code(&mut bus, b), 0x2310);
    assert_eq!(statusword(&mut bus, b) & 0x004F, 0x0008);
    assert_eq!(error_code(&mut bus, a), 0x0000);
    assert_eq!(statusword(&mut bus, a) & 0x004F, 0x0040);
    let st = rotor.terminate(EXIT);
    assert!(st.success(), "exit {st:?} (signal {:?})", st.signal());
}

/// A raw CAN_RAW socket that sees everything on the interface, to check frames as they are.
struct RawListener(libc::c_int);

impl RawListener {
    fn open(ifname: &str) -> Self {
        Self(raw_can::open(ifname, 50_000))
    }

    /// The raw (can_id, dlc) of the next frame, if one arrives within 50 ms.
    fn next(&self) -> Option<(u32, u8)> {
        let mut f: libc::can_frame = unsafe { std::mem::zeroed() };
        // SAFETY: reading at most one can_frame into a buffer of that size.
        let n = unsafe {
            libc::read(
                self.0,
                &mut f as *mut libc::can_frame as *mut libc::c_void,
                std::mem::size_of::<libc::can_frame>(),
            )
        };
        (n == std::mem::size_of::<libc::can_frame>() as isize).then_some((f.can_id, f.can_dlc))
    }
}

impl Drop for RawListener {
    fn drop(&mut self) {
        // SAFETY: closing our own descriptor.
        unsafe { libc::close(self.0) };
    }
}

/// θ(t) from rest under constant M: θ = (M/B)(t − (J/B)(1 − e^{−Bt/J})).
fn closed_form(j: f64, b: f64, m: f64, t: f64) -> f64 {
    let tau = j / b;
    (m / b) * (t - tau * (1.0 - (-t / tau).exp()))
}

#[test]
#[ignore = "needs vcan0: run through scripts/with-vcan"]
fn lockstep_constant_torque_matches_the_closed_form_and_frames_are_well_formed() {
    let _sync = sync_lock();
    let node = NodeId::new(13).unwrap();
    let raw = RawListener::open(&iface());
    let listener = std::thread::spawn(move || {
        // Every frame on the wire while the test runs: (can_id, dlc).
        let mut seen = Vec::new();
        let t0 = Instant::now();
        while t0.elapsed() < Duration::from_secs(120) {
            match raw.next() {
                Some(x) => seen.push(x),
                None if STOP.load(std::sync::atomic::Ordering::Relaxed) => break,
                None => {}
            }
        }
        seen
    });
    let mut bus = open();
    let rotor = start_rotor(&[13], &["--lockstep"]);
    wait_for(&mut bus, node.heartbeat(), procs::PROCESS_START).expect("boot-up");
    bus.send(&NmtCommand::Start.encode(Some(node))).unwrap();
    let tpdo = node.tpdo(1).unwrap();
    let rpdo = node.rpdo(1).unwrap();
    let pm: i16 = 100; // 0.34 N·m of 3.4
    let rpdo_frame = |cw: u16| {
        let mut d = [0u8; 4];
        d[..2].copy_from_slice(&cw.to_le_bytes());
        d[2..].copy_from_slice(&pm.to_le_bytes());
        frame(rpdo, &d)
    };
    // Enable: Shutdown, Switch on, Enable operation, each acknowledged through TPDO1. The SYNC
    // that acknowledges Enable operation is the first after entering it: θ = 0 there (k = 0).
    let mut last_pos = None;
    for (cw, want) in [(0x0006u16, 0x0021u16), (0x0007, 0x0023), (0x000F, 0x0027)] {
        bus.send(&rpdo_frame(cw)).unwrap();
        bus.send(&frame(0x080, &[])).unwrap();
        let f = wait_for(&mut bus, tpdo, Duration::from_secs(5)).expect("TPDO1");
        let sw = u16::from_le_bytes([f.data[0], f.data[1]]);
        assert_eq!(sw & 0x006F, want, "statusword {sw:#06x} after {cw:#06x}");
        last_pos = Some(i32::from_le_bytes([
            f.data[2], f.data[3], f.data[4], f.data[5],
        ]));
    }
    assert_eq!(last_pos, Some(0));
    // SYNC k samples θ(k·Ts).
    let (j, b, m, ts) = (1.04e-3, 1.45e-3, 0.34, 0.006);
    let rad_per_count = std::f64::consts::TAU / 1_048_576.0;
    for k in 1..=100u32 {
        bus.send(&frame(0x080, &[])).unwrap();
        let f = wait_for(&mut bus, tpdo, Duration::from_secs(5)).expect("TPDO1");
        let c = i32::from_le_bytes([f.data[2], f.data[3], f.data[4], f.data[5]]);
        let theta = f64::from(c) * rad_per_count;
        let expect = closed_form(j, b, m, f64::from(k) * ts);
        // The lockstep rotor integrates exactly and rounds θ to the nearest count: within half
        // a count of the closed form (a J, B or torque off by 0.1 % is several counts off).
        let counts = (theta - expect).abs() / rad_per_count;
        assert!(
            counts <= 0.5 + 1e-6,
            "k={k}: θ = {theta} rad, closed form {expect} rad, {counts:.3} counts apart"
        );
    }
    drop(rotor);
    STOP.store(true, std::sync::atomic::Ordering::Relaxed);
    let seen = listener.join().unwrap();
    assert!(seen.len() > 200, "only {} frames captured", seen.len());
    for (id, dlc) in seen {
        assert_eq!(
            id & (libc::CAN_EFF_FLAG | libc::CAN_RTR_FLAG | libc::CAN_ERR_FLAG),
            0,
            "not a standard data frame: {id:#x}"
        );
        assert!(id <= 0x7FF, "identifier {id:#x}");
        assert!(dlc <= 8, "dlc {dlc}");
    }
}

static STOP: std::sync::atomic::AtomicBool = std::sync::atomic::AtomicBool::new(false);
