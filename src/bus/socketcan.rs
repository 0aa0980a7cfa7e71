//! SocketCAN implementation of [`CanBus`] (Linux raw CAN sockets, via the `socketcan` crate).
//!
//! [`SocketCanBus::open`] opens a raw socket on an interface (`can0`, `vcan0`), enables every
//! class of error frame, and accepts all identifiers until [`CanBus::set_filters`] narrows
//! them. The filters are applied twice: by the kernel (so that unwanted traffic is not queued) and
//! again on each frame read, because the kernel's filter does not reach frames the socket had
//! already queued under the earlier filter — without the second check, a frame received between
//! `open` and `set_filters` would still be delivered, as the in-memory bus never does.
//! Error frames are decoded by [`decode_error_frame`] into [`BusError`] events.
//! Receiving waits with `ppoll` (through nix; nanosecond timeout resolution), then reads one frame. Remote
//! and extended-identifier frames are skipped: CANopen here uses neither.
//!
//! On a kernel without CAN support, `open` fails with [`BusIoError::NoKernelSupport`] instead
//! of an obscure "no such device".

use std::os::fd::AsFd;

use nix::sys::time::TimeSpec;
use std::time::{Duration, Instant};

use socketcan::{CanFilter, CanSocket, EmbeddedFrame, Socket, SocketOptions, StandardId};

use super::{BusError, BusEvent, BusIoError, CanBus, CanFrame, IdFilter, MAX_FILTERS};

// Error classes (can_id bits of an error frame) and details, from <linux/can/error.h>.
const ERR_TX_TIMEOUT: u32 = 0x001;
const ERR_LOSTARB: u32 = 0x002;
const ERR_CRTL: u32 = 0x004;
const ERR_PROT: u32 = 0x008;
const ERR_TRX: u32 = 0x010;
const ERR_ACK: u32 = 0x020;
const ERR_BUSOFF: u32 = 0x040;
const ERR_BUSERROR: u32 = 0x080;
const ERR_RESTARTED: u32 = 0x100;
const ERR_CNT: u32 = 0x200;
const CRTL_RX_OVERFLOW: u8 = 0x01;
const CRTL_TX_OVERFLOW: u8 = 0x02;
const CRTL_RX_WARNING: u8 = 0x04;
const CRTL_TX_WARNING: u8 = 0x08;
const CRTL_RX_PASSIVE: u8 = 0x10;
const CRTL_TX_PASSIVE: u8 = 0x20;
const CRTL_ACTIVE: u8 = 0x40;
/// All error classes (CAN_ERR_MASK).
const ERR_MASK_ALL: u32 = 0x1FFF_FFFF;

/// Decode a SocketCAN error frame (`can_id` with `CAN_ERR_FLAG`, 8 data bytes) into a
/// [`BusError`]. Pure; used by [`SocketCanBus`] and testable without a CAN kernel.
pub fn decode_error_frame(can_id: u32, data: &[u8; 8]) -> BusError {
    let class = can_id & ERR_MASK_ALL;
    let ctrl = if class & ERR_CRTL != 0 { data[1] } else { 0 };
    BusError {
        bus_off: class & ERR_BUSOFF != 0,
        error_passive: ctrl & (CRTL_RX_PASSIVE | CRTL_TX_PASSIVE) != 0,
        error_warning: ctrl & (CRTL_RX_WARNING | CRTL_TX_WARNING) != 0,
        back_to_active: ctrl & CRTL_ACTIVE != 0,
        rx_overflow: ctrl & CRTL_RX_OVERFLOW != 0,
        tx_overflow: ctrl & CRTL_TX_OVERFLOW != 0,
        no_ack: class & ERR_ACK != 0,
        protocol_violation: class & (ERR_PROT | ERR_TRX) != 0,
        lost_arbitration: class & ERR_LOSTARB != 0,
        tx_timeout: class & ERR_TX_TIMEOUT != 0,
        restarted: class & ERR_RESTARTED != 0,
        bus_error: class & ERR_BUSERROR != 0,
        counters: (class & ERR_CNT != 0).then_some((data[6], data[7])),
    }
}

/// Does this kernel support AF_CAN sockets? `Err(NoKernelSupport)` if not.
pub fn probe_kernel_support() -> Result<(), BusIoError> {
    use nix::sys::socket::{socket, AddressFamily, SockFlag, SockProtocol, SockType};
    // The descriptor is an OwnedFd: closed when dropped, right away.
    match socket(
        AddressFamily::Can,
        SockType::Raw,
        SockFlag::empty(),
        SockProtocol::CanRaw,
    ) {
        Ok(_fd) => Ok(()),
        Err(nix::errno::Errno::EAFNOSUPPORT) => Err(BusIoError::NoKernelSupport),
        Err(e) => Err(BusIoError::Io(e.into())),
    }
}

/// A raw SocketCAN socket bound to one interface.
#[derive(Debug)]
pub struct SocketCanBus {
    sock: CanSocket,
    iface: String,
    /// `None`: no `set_filters` call yet, everything passes (as in the kernel).
    filters: Option<Vec<IdFilter>>,
}

impl SocketCanBus {
    /// Open `iface` (e.g. `"vcan0"`), with all error frames enabled and no ID filter.
    pub fn open(iface: &str) -> Result<Self, BusIoError> {
        probe_kernel_support()?;
        let sock = CanSocket::open(iface).map_err(|source| BusIoError::Open {
            iface: iface.to_string(),
            source,
        })?;
        sock.set_error_filter(ERR_MASK_ALL)?;
        Ok(Self {
            sock,
            iface: iface.to_string(),
            filters: None,
        })
    }

    /// The interface name.
    pub fn iface(&self) -> &str {
        &self.iface
    }

    /// Do the filters in force pass `id`? (The kernel's check, repeated for frames it queued
    /// before the last `set_filters`.)
    fn passes(&self, id: u16) -> bool {
        match &self.filters {
            None => true,
            Some(list) => list.iter().any(|f| f.matches(id)),
        }
    }

    /// Wait until readable or `timeout`; `Ok(false)` on timeout or signal.
    fn wait_readable(&self, timeout: Duration) -> Result<bool, BusIoError> {
        use nix::poll::{ppoll, PollFd, PollFlags};
        let mut pfd = [PollFd::new(self.sock.as_fd(), PollFlags::POLLIN)];
        match ppoll(&mut pfd, Some(TimeSpec::from_duration(timeout)), None) {
            Ok(n) => Ok(n > 0),
            Err(nix::errno::Errno::EINTR) => Ok(false),
            Err(e) => Err(BusIoError::Io(e.into())),
        }
    }
}

impl CanBus for SocketCanBus {
    fn send(&mut self, frame: &CanFrame) -> Result<(), BusIoError> {
        let id = StandardId::new(frame.id).ok_or(BusIoError::Rejected("identifier above 0x7FF"))?;
        let f = socketcan::CanFrame::new(id, frame.payload())
            .ok_or(BusIoError::Rejected("more than 8 data bytes"))?;
        self.sock.write_frame(&f)?;
        Ok(())
    }

    fn recv(&mut self, timeout: Duration) -> Result<Option<BusEvent>, BusIoError> {
        let deadline = Instant::now() + timeout;
        loop {
            let left = deadline.saturating_duration_since(Instant::now());
            if !self.wait_readable(left)? {
                return Ok(None);
            }
            let raw = self.sock.read_raw_frame()?;
            let id = raw.can_id;
            if id & libc::CAN_ERR_FLAG != 0 {
                return Ok(Some(BusEvent::Error(decode_error_frame(id, &raw.data))));
            }
            if id & (libc::CAN_RTR_FLAG | libc::CAN_EFF_FLAG) != 0
                || !self.passes((id & 0x7FF) as u16)
            {
                if Instant::now() >= deadline {
                    return Ok(None);
                }
                continue;
            }
            let len = raw.can_dlc.min(8);
            let mut data = [0u8; 8];
            data[..usize::from(len)].copy_from_slice(&raw.data[..usize::from(len)]);
            return Ok(Some(BusEvent::Frame(CanFrame {
                id: (id & 0x7FF) as u16,
                len,
                data,
            })));
        }
    }

    fn set_filters(&mut self, filters: &[IdFilter]) -> Result<(), BusIoError> {
        // The kernel refuses more than CAN_RAW_FILTER_MAX with EINVAL: say so as the memory bus does.
        if filters.len() > MAX_FILTERS {
            return Err(BusIoError::TooManyFilters {
                given: filters.len(),
                max: MAX_FILTERS,
            });
        }
        if filters.is_empty() {
            self.sock.set_filter_drop_all()?;
        } else {
            // Match standard data frames only: compare the EFF and RTR flags too.
            let flags = libc::CAN_EFF_FLAG | libc::CAN_RTR_FLAG;
            let f: Vec<CanFilter> = filters
                .iter()
                .map(|x| CanFilter::new(u32::from(x.id & 0x7FF), u32::from(x.mask & 0x7FF) | flags))
                .collect();
            self.sock.set_filters(&f)?;
        }
        // A set-up call: it may allocate (once, when the list grows).
        let kept = self.filters.get_or_insert_with(Vec::new);
        kept.clear();
        kept.extend_from_slice(filters);
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn error_frames_decode() {
        // Controller problem: TX passive + RX warning, counters tx=130 rx=97.
        let e = decode_error_frame(
            libc::CAN_ERR_FLAG | ERR_CRTL | ERR_CNT,
            &[0, 0x20 | 0x04, 0, 0, 0, 0, 130, 97],
        );
        assert!(e.error_passive && e.error_warning && !e.bus_off);
        assert_eq!(e.counters, Some((130, 97)));
        let e = decode_error_frame(libc::CAN_ERR_FLAG | ERR_BUSOFF, &[0; 8]);
        assert!(e.is_fatal());
        assert_eq!(e.to_string(), "bus-off");
        // CRTL details are ignored when the CRTL class bit is absent.
        let e = decode_error_frame(ERR_ACK, &[0, 0xFF, 0, 0, 0, 0, 0, 0]);
        assert!(e.no_ack && !e.error_passive && e.counters.is_none());
    }

    #[test]
    fn open_reports_missing_kernel_support_clearly() {
        match SocketCanBus::open("vcan0") {
            Ok(_) => {} // a kernel with CAN and vcan0
            Err(BusIoError::NoKernelSupport) => {
                assert!(BusIoError::NoKernelSupport
                    .to_string()
                    .contains("EAFNOSUPPORT"));
            }
            Err(BusIoError::Open { iface, .. }) => assert_eq!(iface, "vcan0"),
            Err(e) => panic!("unexpected error: {e}"),
        }
    }
}
