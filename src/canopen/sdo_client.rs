//! SDO client: a state machine for one transfer at a time to one server.
//!
//! Start a transfer with [`SdoClient::start_upload`] or [`SdoClient::start_download`] (each
//! returns the first request frame to send), feed every received frame to
//! [`SdoClient::on_frame`], and call [`SdoClient::poll`] regularly so a silent server times out.
//! Both return an [`SdoStep`]: maybe a frame to send, maybe the transfer's [`SdoOutcome`].
//! Values of 1–4 bytes go expedited, others segmented (up to [`SDO_MAX_LEN`] bytes); uploads
//! accept either form from the server. Time is passed in; nothing here reads a clock, and
//! nothing allocates.

use std::time::Duration;

use super::cobid::NodeId;
use super::frame::CanFrame;
use super::sdo::*;

/// Who aborted a transfer.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum AbortOrigin {
    /// The server sent an abort frame.
    Server,
    /// This client aborted (timeout, protocol error) and sent an abort frame to the server.
    Client,
}

/// How a transfer ended.
// The upload variant carries its value inline (SDO_MAX_LEN bytes) so nothing allocates.
#[allow(clippy::large_enum_variant)]
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum SdoOutcome {
    /// Upload finished with the value read.
    Uploaded {
        /// Index.
        index: u16,
        /// Sub-index.
        sub: u8,
        /// The value.
        data: SdoBytes,
    },
    /// Download finished: the server accepted the value.
    Downloaded {
        /// Index.
        index: u16,
        /// Sub-index.
        sub: u8,
    },
    /// The transfer was aborted.
    Aborted {
        /// Index.
        index: u16,
        /// Sub-index.
        sub: u8,
        /// Why.
        abort: SdoAbort,
        /// By whom.
        origin: AbortOrigin,
    },
}

/// What the client wants done after a frame or a poll.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct SdoStep {
    /// A frame to send now.
    pub send: Option<CanFrame>,
    /// The finished transfer, if it just finished.
    pub outcome: Option<SdoOutcome>,
}

/// Why a transfer could not be started.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
pub enum SdoClientError {
    /// Another transfer is in progress.
    #[error("an SDO transfer is already in progress")]
    Busy,
    /// The value is longer than [`SDO_MAX_LEN`].
    #[error("SDO value of {0} bytes exceeds the {SDO_MAX_LEN}-byte limit")]
    TooLong(usize),
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum State {
    Idle,
    UploadInit,
    UploadSegment {
        toggle: bool,
        expected: Option<usize>,
    },
    DownloadInit {
        segmented: bool,
    },
    DownloadSegment {
        toggle: bool,
        offset: usize,
        last: bool,
    },
}

/// SDO client for one server node (sends on 0x600 + node, listens on 0x580 + node).
#[derive(Debug, Clone)]
pub struct SdoClient {
    node: NodeId,
    timeout: Duration,
    state: State,
    index: u16,
    sub: u8,
    deadline: Duration,
    data: SdoBytes,
}

impl SdoClient {
    /// A client for `node`, aborting a transfer when the server is silent for `timeout`.
    pub fn new(node: NodeId, timeout: Duration) -> Self {
        Self {
            node,
            timeout,
            state: State::Idle,
            index: 0,
            sub: 0,
            deadline: Duration::ZERO,
            data: SdoBytes::default(),
        }
    }

    /// The server node.
    pub fn node(&self) -> NodeId {
        self.node
    }

    /// No transfer in progress?
    pub fn is_idle(&self) -> bool {
        self.state == State::Idle
    }

    /// Begin reading (index, sub); returns the request to send.
    pub fn start_upload(
        &mut self,
        index: u16,
        sub: u8,
        now: Duration,
    ) -> Result<CanFrame, SdoClientError> {
        self.begin(index, sub, now)?;
        self.data.clear();
        self.state = State::UploadInit;
        Ok(sdo_frame(
            self.node.sdo_rx(),
            CCS_INITIATE_UPLOAD << 5,
            index,
            sub,
            [0; 4],
        ))
    }

    /// Begin writing `data` to (index, sub); returns the request to send.
    pub fn start_download(
        &mut self,
        index: u16,
        sub: u8,
        data: &[u8],
        now: Duration,
    ) -> Result<CanFrame, SdoClientError> {
        if data.len() > SDO_MAX_LEN {
            return Err(SdoClientError::TooLong(data.len()));
        }
        self.begin(index, sub, now)?;
        self.data = SdoBytes::from_slice(data).ok_or(SdoClientError::TooLong(data.len()))?;
        let n = data.len();
        let rx = self.node.sdo_rx();
        if (1..=4).contains(&n) {
            let mut d = [0u8; 4];
            d[..n].copy_from_slice(data);
            self.state = State::DownloadInit { segmented: false };
            let c = (CCS_INITIATE_DOWNLOAD << 5) | (((4 - n) as u8) << 2) | 0x03;
            Ok(sdo_frame(rx, c, index, sub, d))
        } else {
            self.state = State::DownloadInit { segmented: true };
            let c = (CCS_INITIATE_DOWNLOAD << 5) | 0x01;
            Ok(sdo_frame(rx, c, index, sub, (n as u32).to_le_bytes()))
        }
    }

    /// Abort the transfer in progress (if any) from this side; returns the abort frame to send.
    pub fn cancel(&mut self, abort: SdoAbort) -> Option<CanFrame> {
        if self.is_idle() {
            return None;
        }
        self.state = State::Idle;
        Some(abort_frame(self.node.sdo_rx(), self.index, self.sub, abort))
    }

    /// Check for a timeout at `now`: a transfer whose server has been silent for longer than
    /// the timeout is aborted with [`SdoAbort::Timeout`] (abort frame to send + outcome).
    pub fn poll(&mut self, now: Duration) -> SdoStep {
        if self.is_idle() || now < self.deadline {
            return SdoStep::default();
        }
        self.fail(SdoAbort::Timeout)
    }

    /// Feed any received frame. Frames that are not this server's responses are ignored, and so
    /// are responses arriving while idle (late answers to an aborted transfer).
    pub fn on_frame(&mut self, frame: &CanFrame, now: Duration) -> SdoStep {
        if frame.id != self.node.sdo_tx() || self.is_idle() {
            return SdoStep::default();
        }
        if frame.len != 8 {
            return self.fail(SdoAbort::CommandSpecifier);
        }
        let cmd = frame.data[0];
        let scs = cmd >> 5;
        if scs == CS_ABORT {
            let code =
                u32::from_le_bytes([frame.data[4], frame.data[5], frame.data[6], frame.data[7]]);
            self.state = State::Idle;
            return self.done(SdoOutcome::Aborted {
                index: self.index,
                sub: self.sub,
                abort: SdoAbort::from_code(code),
                origin: AbortOrigin::Server,
            });
        }
        self.deadline = now + self.timeout;
        match self.state {
            State::Idle => SdoStep::default(),
            State::UploadInit => {
                if scs != SCS_INITIATE_UPLOAD {
                    return self.fail(SdoAbort::CommandSpecifier);
                }
                if mux(frame) != (self.index, self.sub) {
                    return self.fail(SdoAbort::General);
                }
                let sized = cmd & 0x01 != 0;
                if cmd & 0x02 != 0 {
                    let n = if sized {
                        4 - usize::from((cmd >> 2) & 0x03)
                    } else {
                        4
                    };
                    self.data.clear();
                    self.data.extend(&frame.data[4..4 + n]);
                    self.state = State::Idle;
                    return self.done(SdoOutcome::Uploaded {
                        index: self.index,
                        sub: self.sub,
                        data: self.data,
                    });
                }
                let expected = sized.then(|| {
                    u32::from_le_bytes([frame.data[4], frame.data[5], frame.data[6], frame.data[7]])
                        as usize
                });
                if expected.is_some_and(|n| n > SDO_MAX_LEN) {
                    return self.fail(SdoAbort::OutOfMemory);
                }
                self.state = State::UploadSegment {
                    toggle: false,
                    expected,
                };
                self.send(upload_segment_request(self.node, false))
            }
            State::UploadSegment { toggle, expected } => {
                if scs != SCS_UPLOAD_SEGMENT {
                    return self.fail(SdoAbort::CommandSpecifier);
                }
                if (cmd & 0x10 != 0) != toggle {
                    return self.fail(SdoAbort::ToggleBit);
                }
                let n = 7 - usize::from((cmd >> 1) & 0x07);
                if !self.data.extend(&frame.data[1..1 + n]) {
                    return self.fail(SdoAbort::OutOfMemory);
                }
                if cmd & 0x01 == 0 {
                    if expected.is_some_and(|e| self.data.len() > e) {
                        return self.fail(SdoAbort::LengthTooHigh);
                    }
                    self.state = State::UploadSegment {
                        toggle: !toggle,
                        expected,
                    };
                    return self.send(upload_segment_request(self.node, !toggle));
                }
                if expected.is_some_and(|e| e != self.data.len()) {
                    return self.fail(SdoAbort::LengthMismatch);
                }
                self.state = State::Idle;
                self.done(SdoOutcome::Uploaded {
                    index: self.index,
                    sub: self.sub,
                    data: self.data,
                })
            }
            State::DownloadInit { segmented } => {
                if scs != SCS_INITIATE_DOWNLOAD {
                    return self.fail(SdoAbort::CommandSpecifier);
                }
                if mux(frame) != (self.index, self.sub) {
                    return self.fail(SdoAbort::General);
                }
                if !segmented {
                    self.state = State::Idle;
                    return self.done(SdoOutcome::Downloaded {
                        index: self.index,
                        sub: self.sub,
                    });
                }
                self.next_segment(false, 0)
            }
            State::DownloadSegment {
                toggle,
                offset,
                last,
            } => {
                if scs != SCS_DOWNLOAD_SEGMENT {
                    return self.fail(SdoAbort::CommandSpecifier);
                }
                if (cmd & 0x10 != 0) != toggle {
                    return self.fail(SdoAbort::ToggleBit);
                }
                if last {
                    self.state = State::Idle;
                    return self.done(SdoOutcome::Downloaded {
                        index: self.index,
                        sub: self.sub,
                    });
                }
                self.next_segment(!toggle, offset)
            }
        }
    }

    fn begin(&mut self, index: u16, sub: u8, now: Duration) -> Result<(), SdoClientError> {
        if !self.is_idle() {
            return Err(SdoClientError::Busy);
        }
        self.index = index;
        self.sub = sub;
        self.deadline = now + self.timeout;
        Ok(())
    }

    fn next_segment(&mut self, toggle: bool, offset: usize) -> SdoStep {
        let all = self.data.as_slice();
        let chunk = (all.len() - offset).min(7);
        let last = offset + chunk == all.len();
        let mut d = [0u8; 8];
        d[0] = (CCS_DOWNLOAD_SEGMENT << 5)
            | (u8::from(toggle) << 4)
            | (((7 - chunk) as u8) << 1)
            | u8::from(last);
        d[1..1 + chunk].copy_from_slice(&all[offset..offset + chunk]);
        self.state = State::DownloadSegment {
            toggle,
            offset: offset + chunk,
            last,
        };
        self.send(CanFrame {
            id: self.node.sdo_rx(),
            len: 8,
            data: d,
        })
    }

    fn send(&self, f: CanFrame) -> SdoStep {
        SdoStep {
            send: Some(f),
            outcome: None,
        }
    }

    fn done(&self, o: SdoOutcome) -> SdoStep {
        SdoStep {
            send: None,
            outcome: Some(o),
        }
    }

    fn fail(&mut self, abort: SdoAbort) -> SdoStep {
        self.state = State::Idle;
        SdoStep {
            send: Some(abort_frame(self.node.sdo_rx(), self.index, self.sub, abort)),
            outcome: Some(SdoOutcome::Aborted {
                index: self.index,
                sub: self.sub,
                abort,
                origin: AbortOrigin::Client,
            }),
        }
    }
}

fn upload_segment_request(node: NodeId, toggle: bool) -> CanFrame {
    CanFrame {
        id: node.sdo_rx(),
        len: 8,
        data: [
            (CCS_UPLOAD_SEGMENT << 5) | (u8::from(toggle) << 4),
            0,
            0,
            0,
            0,
            0,
            0,
            0,
        ],
    }
}
