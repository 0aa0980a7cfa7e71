//! SDO server: answers expedited and segmented upload and download requests from an
//! [`ObjectDictionary`].
//!
//! The server is a small state machine fed one request frame at a time
//! ([`SdoServer::on_frame`]); it returns the response frame, if any. Values up to 4 bytes go
//! expedited; longer ones (strings such as 0x1008) segmented, 7 bytes per segment, with the
//! toggle bit checked. A new initiate request always abandons an unfinished transfer, as CiA
//! 301 allows. Block transfer is not implemented: its command specifiers are answered with
//! [`SdoAbort::CommandSpecifier`]. The server holds one [`SDO_MAX_LEN`] buffer and never
//! allocates; it has no timer of its own (a client that goes silent leaves the transfer to be
//! abandoned by the next initiate or by [`SdoServer::reset`]).

use super::cobid::NodeId;
use super::frame::CanFrame;
use super::od::ObjectDictionary;
use super::sdo::*;

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum State {
    Idle,
    Upload {
        index: u16,
        sub: u8,
        offset: usize,
        toggle: bool,
    },
    Download {
        index: u16,
        sub: u8,
        toggle: bool,
        expected: Option<usize>,
    },
}

/// An SDO server for one node (receives on 0x600 + node, answers on 0x580 + node).
#[derive(Debug, Clone)]
pub struct SdoServer {
    node: NodeId,
    state: State,
    buf: [u8; SDO_MAX_LEN],
    len: usize,
}

impl SdoServer {
    /// A server for `node`.
    pub fn new(node: NodeId) -> Self {
        Self {
            node,
            state: State::Idle,
            buf: [0; SDO_MAX_LEN],
            len: 0,
        }
    }

    /// Abandon any transfer in progress (e.g. on an NMT reset).
    pub fn reset(&mut self) {
        self.state = State::Idle;
    }

    /// Is a segmented transfer in progress?
    pub fn is_busy(&self) -> bool {
        self.state != State::Idle
    }

    /// Feed any frame; SDO requests to this node are served from `od` and answered. Frames for
    /// other COB-IDs give `None`, and so does a client's abort.
    pub fn on_frame<D: ObjectDictionary + ?Sized>(
        &mut self,
        frame: &CanFrame,
        od: &mut D,
    ) -> Option<CanFrame> {
        if frame.id != self.node.sdo_rx() {
            return None;
        }
        let tx = self.node.sdo_tx();
        if frame.len != 8 {
            self.state = State::Idle;
            let (index, sub) = if frame.len >= 4 { mux(frame) } else { (0, 0) };
            return Some(abort_frame(tx, index, sub, SdoAbort::CommandSpecifier));
        }
        let cmd = frame.data[0];
        let (index, sub) = mux(frame);
        let abort = |s: &mut Self, i: u16, sb: u8, a: SdoAbort| {
            s.state = State::Idle;
            Some(abort_frame(tx, i, sb, a))
        };
        match cmd >> 5 {
            CCS_INITIATE_DOWNLOAD => {
                let expedited = cmd & 0x02 != 0;
                let sized = cmd & 0x01 != 0;
                if expedited {
                    let n = if sized {
                        4 - usize::from((cmd >> 2) & 0x03)
                    } else {
                        4
                    };
                    self.state = State::Idle;
                    match od.write(index, sub, &frame.data[4..4 + n]) {
                        Ok(()) => Some(sdo_frame(
                            tx,
                            SCS_INITIATE_DOWNLOAD << 5,
                            index,
                            sub,
                            [0; 4],
                        )),
                        Err(a) => abort(self, index, sub, a),
                    }
                } else {
                    let expected = sized.then(|| {
                        u32::from_le_bytes([
                            frame.data[4],
                            frame.data[5],
                            frame.data[6],
                            frame.data[7],
                        ]) as usize
                    });
                    if expected.is_some_and(|n| n > SDO_MAX_LEN) {
                        return abort(self, index, sub, SdoAbort::OutOfMemory);
                    }
                    self.len = 0;
                    self.state = State::Download {
                        index,
                        sub,
                        toggle: false,
                        expected,
                    };
                    Some(sdo_frame(
                        tx,
                        SCS_INITIATE_DOWNLOAD << 5,
                        index,
                        sub,
                        [0; 4],
                    ))
                }
            }
            CCS_DOWNLOAD_SEGMENT => {
                let State::Download {
                    index,
                    sub,
                    toggle,
                    expected,
                } = self.state
                else {
                    return abort(self, index, sub, SdoAbort::CommandSpecifier);
                };
                let t = cmd & 0x10 != 0;
                if t != toggle {
                    return abort(self, index, sub, SdoAbort::ToggleBit);
                }
                let n = 7 - usize::from((cmd >> 1) & 0x07);
                if self.len + n > SDO_MAX_LEN {
                    return abort(self, index, sub, SdoAbort::OutOfMemory);
                }
                self.buf[self.len..self.len + n].copy_from_slice(&frame.data[1..1 + n]);
                self.len += n;
                let ack = CanFrame {
                    id: tx,
                    len: 8,
                    data: [
                        (SCS_DOWNLOAD_SEGMENT << 5) | (u8::from(t) << 4),
                        0,
                        0,
                        0,
                        0,
                        0,
                        0,
                        0,
                    ],
                };
                if cmd & 0x01 == 0 {
                    if expected.is_some_and(|e| self.len > e) {
                        return abort(self, index, sub, SdoAbort::LengthTooHigh);
                    }
                    self.state = State::Download {
                        index,
                        sub,
                        toggle: !toggle,
                        expected,
                    };
                    return Some(ack);
                }
                self.state = State::Idle;
                if expected.is_some_and(|e| e != self.len) {
                    return abort(self, index, sub, SdoAbort::LengthMismatch);
                }
                match od.write(index, sub, &self.buf[..self.len]) {
                    Ok(()) => Some(ack),
                    Err(a) => abort(self, index, sub, a),
                }
            }
            CCS_INITIATE_UPLOAD => {
                self.state = State::Idle;
                let n = match od.read(index, sub, &mut self.buf) {
                    Ok(n) => n.min(SDO_MAX_LEN),
                    Err(a) => return abort(self, index, sub, a),
                };
                if (1..=4).contains(&n) {
                    let mut d = [0u8; 4];
                    d[..n].copy_from_slice(&self.buf[..n]);
                    let c = (SCS_INITIATE_UPLOAD << 5) | (((4 - n) as u8) << 2) | 0x03;
                    Some(sdo_frame(tx, c, index, sub, d))
                } else {
                    self.len = n;
                    self.state = State::Upload {
                        index,
                        sub,
                        offset: 0,
                        toggle: false,
                    };
                    let c = (SCS_INITIATE_UPLOAD << 5) | 0x01;
                    Some(sdo_frame(tx, c, index, sub, (n as u32).to_le_bytes()))
                }
            }
            CCS_UPLOAD_SEGMENT => {
                let State::Upload {
                    index,
                    sub,
                    offset,
                    toggle,
                } = self.state
                else {
                    return abort(self, index, sub, SdoAbort::CommandSpecifier);
                };
                let t = cmd & 0x10 != 0;
                if t != toggle {
                    return abort(self, index, sub, SdoAbort::ToggleBit);
                }
                let chunk = (self.len - offset).min(7);
                let last = offset + chunk == self.len;
                let mut data = [0u8; 8];
                data[0] = (SCS_UPLOAD_SEGMENT << 5)
                    | (u8::from(t) << 4)
                    | (((7 - chunk) as u8) << 1)
                    | u8::from(last);
                data[1..1 + chunk].copy_from_slice(&self.buf[offset..offset + chunk]);
                self.state = if last {
                    State::Idle
                } else {
                    State::Upload {
                        index,
                        sub,
                        offset: offset + chunk,
                        toggle: !toggle,
                    }
                };
                Some(CanFrame {
                    id: tx,
                    len: 8,
                    data,
                })
            }
            CS_ABORT => {
                self.state = State::Idle;
                None
            }
            _ => abort(self, index, sub, SdoAbort::CommandSpecifier),
        }
    }
}
