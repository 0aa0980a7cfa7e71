//! The control socket: a Unix stream listener that answers [`protocol`] lines
//! from any number of clients through the [`Axis`](crate::axis::service::Axis), and says while
//! a review of the file runs ([`ReloadStatus`]).
//!
//! The socket file is created mode 0660 (set explicitly, whatever the umask), a stale file left by
//! a crashed daemon is removed at start only if nothing answers on it, and the file is removed
//! again when the listener is dropped. A client that misbehaves (overlong lines, invalid JSON,
//! vanishing mid-reply) costs only its own connection task, never the others or the loop.

use std::io;
use std::os::unix::fs::{FileTypeExt, PermissionsExt};
use std::path::{Path, PathBuf};
use std::sync::Arc;

use tokio::io::{AsyncBufReadExt, AsyncRead, AsyncReadExt, AsyncWrite, AsyncWriteExt, BufReader};
use tokio::net::UnixListener;

use super::protocol::{self, MAX_LINE};
use crate::axis::service::AxisSet;
use crate::daemon::reload::ReloadStatus;

/// The mode of the socket file: owner and group may connect.
pub const SOCKET_MODE: u32 = 0o660;

/// A bound control socket; dropping it removes the socket file.
#[derive(Debug)]
pub struct ControlSocket {
    listener: UnixListener,
    path: PathBuf,
}

/// Prepare `path` for binding: refuse if a daemon answers there or it is not a socket; remove a
/// stale socket file; create the parent directory if missing.
fn clear_stale(path: &Path) -> io::Result<()> {
    match std::fs::symlink_metadata(path) {
        Err(e) if e.kind() == io::ErrorKind::NotFound => {
            if let Some(parent) = path.parent().filter(|p| !p.as_os_str().is_empty()) {
                std::fs::create_dir_all(parent).map_err(|e| {
                    io::Error::new(e.kind(), format!("cannot create {}: {e}", parent.display()))
                })?;
            }
            Ok(())
        }
        Err(e) => Err(e),
        Ok(meta) if !meta.file_type().is_socket() => Err(io::Error::new(
            io::ErrorKind::AlreadyExists,
            format!(
                "{} exists and is not a socket; not touching it",
                path.display()
            ),
        )),
        Ok(_) => match std::os::unix::net::UnixStream::connect(path) {
            Ok(_) => Err(io::Error::new(
                io::ErrorKind::AddrInUse,
                format!("another daemon is listening on {}", path.display()),
            )),
            Err(e) if e.kind() == io::ErrorKind::ConnectionRefused => {
                tracing::info!(path = %path.display(), "removing stale control socket");
                std::fs::remove_file(path)
            }
            Err(e) => Err(io::Error::new(
                e.kind(),
                format!("cannot probe existing socket {}: {e}", path.display()),
            )),
        },
    }
}

impl ControlSocket {
    /// Bind the control socket at `path`, mode 0660. Must be called inside a tokio runtime.
    pub fn bind(path: &Path) -> io::Result<Self> {
        clear_stale(path)?;
        let listener = UnixListener::bind(path).map_err(|e| {
            io::Error::new(e.kind(), format!("cannot bind {}: {e}", path.display()))
        })?;
        let socket = Self {
            listener,
            path: path.to_owned(),
        };
        std::fs::set_permissions(path, std::fs::Permissions::from_mode(SOCKET_MODE))?;
        Ok(socket)
    }

    /// Where it listens.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// Accept clients until `shutdown` completes, each served by its own task; then stop
    /// accepting and remove the socket file (connections already open finish their line).
    /// `reload` is reported in the replies that depend on it.
    pub async fn serve(
        self,
        axes: Arc<AxisSet>,
        reload: Arc<ReloadStatus>,
        shutdown: impl std::future::Future<Output = ()>,
    ) {
        tokio::pin!(shutdown);
        loop {
            tokio::select! {
                _ = &mut shutdown => break,
                accepted = self.listener.accept() => match accepted {
                    Ok((stream, _)) => {
                        let (axes, reload) = (axes.clone(), reload.clone());
                        tokio::spawn(async move {
                            let (read, write) = stream.into_split();
                            if let Err(e) = serve_client(axes.as_ref(), &reload, read, write).await {
                                tracing::debug!("control client gone: {e}");
                            }
                        });
                    }
                    Err(e) => {
                        // EMFILE and the like: log, breathe, keep serving.
                        tracing::warn!("control socket accept failed: {e}");
                        tokio::time::sleep(std::time::Duration::from_millis(100)).await;
                    }
                },
            }
        }
        drop(self);
    }
}

impl Drop for ControlSocket {
    fn drop(&mut self) {
        if let Err(e) = std::fs::remove_file(&self.path) {
            if e.kind() != io::ErrorKind::NotFound {
                tracing::warn!(path = %self.path.display(), "cannot remove control socket: {e}");
            }
        }
    }
}

/// Answer the lines of one client until it closes its side.
pub async fn serve_client(
    axis: &AxisSet,
    reload: &ReloadStatus,
    read: impl AsyncRead + Unpin,
    mut write: impl AsyncWrite + Unpin,
) -> io::Result<()> {
    let mut reader = BufReader::new(read);
    let mut line = Vec::with_capacity(256);
    loop {
        line.clear();
        let n = (&mut reader)
            .take(MAX_LINE as u64 + 1)
            .read_until(b'\n', &mut line)
            .await?;
        if n == 0 {
            return Ok(());
        }
        let complete = line.last() == Some(&b'\n');
        if complete {
            line.pop();
        }
        let overlong = !complete && line.len() > MAX_LINE;
        // A trial holds the connection and writes its own two lines.
        if !overlong {
            if let Some((spec, name)) = protocol::parse_request(&line)
                .ok()
                .as_ref()
                .and_then(protocol::Request::trial)
            {
                crate::daemon::trial::serve(axis, reload, spec, name, &mut reader, &mut write)
                    .await?;
                continue;
            }
        }
        let reply = if complete {
            protocol::reply(axis, reload, &line).await
        } else if overlong {
            // Skip the rest of the overlong line, then answer it.
            let mut rest = Vec::new();
            loop {
                rest.clear();
                let m = (&mut reader)
                    .take(MAX_LINE as u64)
                    .read_until(b'\n', &mut rest)
                    .await?;
                if m == 0 || rest.last() == Some(&b'\n') {
                    break;
                }
            }
            let mut s =
                protocol::error_reply(&format!("request longer than {MAX_LINE} bytes")).to_string();
            s.push('\n');
            s
        } else {
            // The client closed without a final newline: answer what it sent.
            protocol::reply(axis, reload, &line).await
        };
        write.write_all(reply.as_bytes()).await?;
        write.flush().await?;
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::axis::service::fake::FakeAxis;
    use crate::axis::service::AxisCommand;
    use serde_json::Value;
    use tokio::io::{AsyncBufReadExt, AsyncWriteExt};
    use tokio::net::UnixStream;

    fn temp_socket(name: &str) -> PathBuf {
        let dir = std::env::temp_dir().join(format!("fracaxis-test-{}-{name}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        dir.join("ctl.sock")
    }

    async fn ask(stream: &mut BufReader<UnixStream>, line: &[u8]) -> Value {
        stream.get_mut().write_all(line).await.unwrap();
        let mut reply = String::new();
        stream.read_line(&mut reply).await.unwrap();
        serde_json::from_str(&reply).unwrap()
    }

    #[tokio::test]
    async fn many_clients_mode_stale_file_and_cleanup() {
        let path = temp_socket("many");
        // A stale socket file: bound once, listener gone, file left behind.
        std::fs::create_dir_all(path.parent().unwrap()).unwrap();
        drop(std::os::unix::net::UnixListener::bind(&path).unwrap());
        assert!(path.exists());

        let axis = Arc::new(FakeAxis::new());
        let socket = ControlSocket::bind(&path).unwrap();
        let mode = std::fs::metadata(&path).unwrap().permissions().mode() & 0o777;
        assert_eq!(mode, 0o660);
        // A second daemon on the same path is refused while the first listens.
        let second = ControlSocket::bind(&path).unwrap_err();
        assert_eq!(second.kind(), io::ErrorKind::AddrInUse, "{second}");

        let (stop_tx, stop_rx) = tokio::sync::oneshot::channel::<()>();
        let server = tokio::spawn(socket.serve(
            Arc::new(AxisSet::single(axis.clone())),
            Arc::default(),
            async move {
                let _ = stop_rx.await;
            },
        ));

        let mut a = BufReader::new(UnixStream::connect(&path).await.unwrap());
        let mut b = BufReader::new(UnixStream::connect(&path).await.unwrap());
        assert_eq!(
            ask(&mut a, b"{\"cmd\":\"status\"}\n").await["status"]["state"],
            "holding"
        );
        let bad = ask(&mut b, b"{oops\n").await;
        assert_eq!(bad["ok"], false);
        // The same connection still works after a malformed line.
        assert_eq!(
            ask(&mut b, b"{\"cmd\":\"move\",\"target\":3.0}\n").await["ok"],
            true
        );
        assert_eq!(
            ask(&mut a, b"{\"cmd\":\"status\"}\n").await["status"]["target"],
            3.0
        );
        // An overlong line is answered, and the connection goes on.
        let mut long = vec![b' '; MAX_LINE + 10];
        long.push(b'\n');
        let r = ask(&mut a, &long).await;
        assert!(r["error"].as_str().unwrap().contains("longer than"), "{r}");
        assert_eq!(ask(&mut a, b"{\"cmd\":\"stop\"}\n").await["ok"], true);
        assert_eq!(
            axis.commands.lock().unwrap()[..],
            [
                AxisCommand::Move {
                    target: 3.0,
                    record: None
                },
                AxisCommand::Stop
            ]
        );

        stop_tx.send(()).unwrap();
        server.await.unwrap();
        assert!(!path.exists(), "socket file removed at exit");
        let _ = std::fs::remove_dir_all(path.parent().unwrap());
    }

    #[tokio::test]
    async fn a_regular_file_in_the_way_is_not_removed() {
        let path = temp_socket("file");
        std::fs::create_dir_all(path.parent().unwrap()).unwrap();
        std::fs::write(&path, "precious").unwrap();
        let e = ControlSocket::bind(&path).unwrap_err();
        assert!(e.to_string().contains("not a socket"), "{e}");
        assert_eq!(std::fs::read_to_string(&path).unwrap(), "precious");
        let _ = std::fs::remove_dir_all(path.parent().unwrap());
    }

    #[tokio::test]
    async fn a_last_line_without_newline_is_answered() {
        let axis = AxisSet::single(Arc::new(FakeAxis::new()));
        let mut out = Vec::new();
        serve_client(
            &axis,
            &ReloadStatus::default(),
            &b"{\"cmd\":\"gains\"}\n{\"cmd\":\"stop\"}"[..],
            &mut out,
        )
        .await
        .unwrap();
        let text = String::from_utf8(out).unwrap();
        let lines: Vec<Value> = text
            .lines()
            .map(|l| serde_json::from_str(l).unwrap())
            .collect();
        assert_eq!(lines.len(), 2);
        assert_eq!(lines[0]["gains"]["kp"], 0.25);
        assert_eq!(lines[1]["ok"], true);
    }

    /// A trial line goes to the trial's own server on the connection (not the one-line
    /// protocol): here the axis takes the gains but runs no excitation, so the trial is refused
    /// and the running gains are back, and the connection answers the next request as usual.
    #[tokio::test]
    async fn a_trial_line_is_served_on_its_connection_and_the_gains_come_back() {
        use crate::control::{Gains, PidGains};
        let fake = Arc::new(FakeAxis::new());
        let axis = AxisSet::single(fake.clone());
        let running = fake.status.lock().unwrap().gains;
        let reload = ReloadStatus::default();
        let config = crate::config::Config::parse(
            "[plant]\ninertia = 1.04e-3\ndamping = 1.45e-3\n[controller]\nlaw = \"pid\"\nkp = 0.25\nki = 0.005\nkd = 0.035\nperiod = 0.006\n",
            Path::new("t.toml"),
        )
        .unwrap();
        reload.set_trials(Arc::new(crate::daemon::trial::Trials::new(
            vec![config],
            Arc::new(crate::daemon::reload::gain_gate),
        )));
        let tried = Gains::Pid(PidGains {
            kp: 0.3,
            ki: 0.006,
            kd: 0.04,
        });
        let line = format!(
            "{}{{\"cmd\":\"gains\"}}\n",
            protocol::Request::Trial {
                gains: tried,
                filter: None,
                amplitude: None,
                duration: None,
                excite: None,
                band: None,
                axis: None,
            }
            .to_line()
        );
        let mut out = Vec::new();
        serve_client(&axis, &reload, line.as_bytes(), &mut out)
            .await
            .unwrap();
        let lines: Vec<Value> = String::from_utf8(out)
            .unwrap()
            .lines()
            .map(|l| serde_json::from_str(l).unwrap())
            .collect();
        assert_eq!(lines.len(), 2, "{lines:?}");
        assert_eq!(lines[0]["ok"], false);
        let e = lines[0]["error"].as_str().unwrap();
        assert!(
            e.contains("excitation was refused") && e.contains("back in force"),
            "{e}"
        );
        assert_eq!(fake.status.lock().unwrap().gains, running);
        assert_eq!(lines[1]["gains"]["kp"], 0.25);
    }
}
