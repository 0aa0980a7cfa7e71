//! Child processes of the demo: started with their output in a log file, ended with SIGTERM (then
//! SIGKILL), and never left behind — a `Child` kills its process when dropped.

use std::fs::File;
use std::path::{Path, PathBuf};
use std::process::{Command, ExitStatus, Stdio};
use std::time::{Duration, Instant};

use nix::sys::signal::{kill, Signal};
use nix::unistd::Pid;

/// A started program.
pub struct Child {
    /// What it is, for messages.
    pub name: &'static str,
    /// Its stdout and stderr.
    pub log: PathBuf,
    child: std::process::Child,
    status: Option<ExitStatus>,
}

impl Child {
    /// Start `program` with `args`, output to `log`.
    pub fn spawn(
        name: &'static str,
        program: &Path,
        args: &[&str],
        log: &Path,
    ) -> std::io::Result<Self> {
        let out = File::create(log)?;
        let child = Command::new(program)
            .args(args)
            .stdin(Stdio::null())
            .stdout(out.try_clone()?)
            .stderr(out)
            .spawn()
            .map_err(|e| {
                std::io::Error::new(e.kind(), format!("cannot start {}: {e}", program.display()))
            })?;
        Ok(Self {
            name,
            log: log.to_owned(),
            child,
            status: None,
        })
    }

    /// The exit status, if it has exited.
    pub fn exited(&mut self) -> Option<ExitStatus> {
        if self.status.is_none() {
            self.status = self.child.try_wait().ok().flatten();
        }
        self.status
    }

    /// SIGTERM, wait up to `grace`, then SIGKILL; the exit code (None if killed by a signal).
    pub fn terminate(&mut self, grace: Duration) -> std::io::Result<Option<i32>> {
        if self.exited().is_none() {
            let _ = kill(Pid::from_raw(self.child.id() as i32), Signal::SIGTERM);
            let start = Instant::now();
            while self.exited().is_none() && start.elapsed() < grace {
                std::thread::sleep(Duration::from_millis(20));
            }
            if self.exited().is_none() {
                let _ = self.child.kill();
                self.status = Some(self.child.wait()?);
            }
        }
        Ok(self.status.and_then(|s| s.code()))
    }
}

impl Drop for Child {
    fn drop(&mut self) {
        if self.exited().is_none() {
            let _ = self.child.kill();
            let _ = self.child.wait();
        }
    }
}
