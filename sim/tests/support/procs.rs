//! What the daemon-and-rotor CAN tests share beside the bus: the interface's name, the lock that
//! runs them one at a time, where `fracaxis` is, where a rig's control socket goes, child
//! processes that are stopped and reaped on drop, and the wait for a started rotor to be heard. Tests only: panics on what a test cannot go on
//! without.
#![allow(dead_code)]

use std::path::{Path, PathBuf};
use std::process::{Child, ExitStatus};
use std::sync::{Mutex, MutexGuard};
use std::time::{Duration, Instant};

use fracaxis::bus::socketcan::SocketCanBus;
use fracaxis::bus::{BusEvent, CanBus, IdFilter};

/// The longest a test waits for a process it started to show itself. Starting a binary in the
/// emulated VM takes seconds (a 100 MB debug build longer than the release one); on the
/// PREEMPT_RT kernel, with several tests starting theirs at once, it was seen to take over 20 s
/// (a rotor's first system call 10 s after the test had opened its socket, under strace). A
/// guess of how long a start takes made the drive bring-up's own timeout fail for the wrong
/// reason; the wait ends at the first sign of life, so this bound costs nothing when all is well.
pub const PROCESS_START: Duration = Duration::from_secs(180);

/// Wait until node `node` is heard on the bus: its boot-up or a heartbeat (COB-ID 0x700 +
/// node; the rotor's heartbeat producer runs from boot, every 100 ms by default), so that a
/// bring-up after it sees the drive within its own timeout. Panics after [`PROCESS_START`].
pub fn await_heard(node: u8) {
    let mut bus = SocketCanBus::open(&iface()).unwrap_or_else(|e| panic!("open {}: {e}", iface()));
    bus.set_filters(&[IdFilter::exact(0x700 + u16::from(node))])
        .expect("filter");
    let t0 = Instant::now();
    while t0.elapsed() < PROCESS_START {
        if let Some(BusEvent::Frame(_)) = bus.recv(Duration::from_millis(100)).expect("recv") {
            return;
        }
    }
    panic!("node {node} was not heard within {PROCESS_START:?} of starting its process");
}

/// The CAN interface under test: `FRACAXIS_CAN_IF`, else vcan0.
pub fn iface() -> String {
    std::env::var("FRACAXIS_CAN_IF").unwrap_or_else(|_| "vcan0".into())
}

/// A process-wide lock: tests that share the interface and its node IDs run one at a time (a
/// lockstep rotor advances on every SYNC on the wire, whoever sent it).
pub fn serial() -> MutexGuard<'static, ()> {
    static LOCK: Mutex<()> = Mutex::new(());
    LOCK.lock().unwrap_or_else(|p| p.into_inner())
}

/// Where the workspace's binaries the tests start are: `FRACAXIS_BIN_DIR` when it is set
/// (scripts/can-tests sets it to the release build's directory: the binaries a user runs, and
/// in the emulated VM an optimized daemon is many times faster than a debug one), else the
/// directory cargo built this test's `virtual-rotor` in.
pub fn bin_dir() -> PathBuf {
    match std::env::var_os("FRACAXIS_BIN_DIR") {
        Some(d) if !d.is_empty() => PathBuf::from(d),
        _ => Path::new(env!("CARGO_BIN_EXE_virtual-rotor"))
            .parent()
            .unwrap()
            .to_path_buf(),
    }
}

/// The workspace's binary `name` (`fracaxis`, `virtual-rotor`) in [`bin_dir`].
pub fn workspace_bin(name: &str) -> PathBuf {
    let p = bin_dir().join(name);
    assert!(
        p.is_file(),
        "{} is missing: build the workspace's binaries (scripts/can-tests does)",
        p.display()
    );
    p
}

/// `fracaxis`, from [`bin_dir`].
pub fn fracaxis_bin() -> PathBuf {
    workspace_bin("fracaxis")
}

/// The control socket of a rig whose files are in `dir`. Inside with-vcan's VM, `$TMPDIR` is a
/// shared folder on which a Unix socket cannot be bound (ENXIO); the guest's own /tmp (an
/// overlay) can.
pub fn socket_path(dir: &Path) -> PathBuf {
    let name = format!("{}.sock", dir.file_name().unwrap().to_string_lossy());
    if std::env::var_os("FRACAXIS_IN_VM").is_some() {
        Path::new("/tmp").join(name)
    } else {
        dir.join(name)
    }
}

/// How a [`Proc`] still running is stopped on drop.
#[derive(Debug, Clone, Copy)]
pub enum OnDrop {
    /// SIGTERM, then SIGKILL if it has not exited within this long.
    Terminate(Duration),
    /// SIGKILL at once.
    Kill,
}

/// A child process, stopped as `on_drop` says and reaped on drop if still running.
pub struct Proc {
    child: Child,
    on_drop: OnDrop,
}

impl Proc {
    pub fn new(child: Child, on_drop: OnDrop) -> Self {
        Self { child, on_drop }
    }

    pub fn signal(&self, sig: libc::c_int) {
        // SAFETY: kill(2) on our own child's pid.
        unsafe { libc::kill(self.child.id() as libc::pid_t, sig) };
    }

    /// Its exit status, if it has exited.
    pub fn exited(&mut self) -> Option<ExitStatus> {
        self.child.try_wait().expect("wait")
    }

    pub fn alive(&mut self) -> bool {
        self.exited().is_none()
    }

    /// SIGTERM, then the exit status within `grace`; panics (after a SIGKILL) if it has not
    /// exited by then.
    pub fn terminate(&mut self, grace: Duration) -> ExitStatus {
        self.signal(libc::SIGTERM);
        match self.wait(grace) {
            Some(st) => st,
            None => {
                let _ = self.child.kill();
                panic!(
                    "process {} did not exit within {grace:?} of SIGTERM",
                    self.child.id()
                )
            }
        }
    }

    /// The exit status within `timeout`.
    pub fn wait(&mut self, timeout: Duration) -> Option<ExitStatus> {
        let t0 = Instant::now();
        loop {
            if let Some(st) = self.exited() {
                return Some(st);
            }
            if t0.elapsed() > timeout {
                return None;
            }
            std::thread::sleep(Duration::from_millis(10));
        }
    }
}

impl Drop for Proc {
    fn drop(&mut self) {
        if !matches!(self.child.try_wait(), Ok(None)) {
            return;
        }
        if let OnDrop::Terminate(grace) = self.on_drop {
            self.signal(libc::SIGTERM);
            if self.wait(grace).is_some() {
                return;
            }
        }
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}
