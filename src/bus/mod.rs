//! The CAN bus seen by fracaxis: the [`CanBus`] trait, a SocketCAN implementation
//! ([`socketcan::SocketCanBus`]), an in-memory bus for hardware-free tests and benchmarks
//! ([`memory::MemoryHub`]), and a simulated bus and clock for tests whose time must be exact
//! ([`sim::Sim`]: in-process virtual rotors stepped on a simulated clock, never sleeping).
//!
//! Protocol code ([`crate::canopen`]) never sees this module's types beyond
//! [`CanFrame`]; the drive driver and the virtual rotor own a `CanBus` and shuttle frames
//! between it and the sans-I/O state machines. Bus error conditions (bus-off, error passive,
//! controller problems) arrive in band, as [`BusEvent::Error`], in the order they happened
//! relative to frames; failures of the interface itself are `Err(BusIoError)`.
//!
//! `send` and `recv` never allocate; `set_filters` may (it is a set-up call).

pub mod load;
pub mod memory;
pub mod sim;
pub mod socketcan;

use std::fmt;
use std::time::Duration;

pub use crate::canopen::CanFrame;

/// Bus error conditions reported by the controller (one error frame may report several).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct BusError {
    /// The controller went bus-off (TX error counter > 255): it no longer takes part in traffic.
    pub bus_off: bool,
    /// Error passive reached (RX or TX counter ≥ 128).
    pub error_passive: bool,
    /// Error warning level reached (RX or TX counter ≥ 96).
    pub error_warning: bool,
    /// The controller is back to error active.
    pub back_to_active: bool,
    /// A receive buffer overflowed: frames were lost.
    pub rx_overflow: bool,
    /// A transmit buffer overflowed.
    pub tx_overflow: bool,
    /// A frame was not acknowledged (no other node on the bus?).
    pub no_ack: bool,
    /// A protocol violation (bit, form, stuff error …) was seen.
    pub protocol_violation: bool,
    /// Arbitration was lost.
    pub lost_arbitration: bool,
    /// The driver's transmit timed out.
    pub tx_timeout: bool,
    /// The controller was restarted after bus-off.
    pub restarted: bool,
    /// A bus error (an error frame on the wire) was detected.
    pub bus_error: bool,
    /// TX and RX error counters, when reported.
    pub counters: Option<(u8, u8)>,
}

impl BusError {
    /// Does this condition stop communication (bus-off)?
    pub fn is_fatal(&self) -> bool {
        self.bus_off
    }
}

impl fmt::Display for BusError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let names = [
            (self.bus_off, "bus-off"),
            (self.error_passive, "error passive"),
            (self.error_warning, "error warning"),
            (self.back_to_active, "back to error active"),
            (self.rx_overflow, "rx overflow"),
            (self.tx_overflow, "tx overflow"),
            (self.no_ack, "no ack"),
            (self.protocol_violation, "protocol violation"),
            (self.lost_arbitration, "lost arbitration"),
            (self.tx_timeout, "tx timeout"),
            (self.restarted, "controller restarted"),
            (self.bus_error, "bus error"),
        ];
        let mut first = true;
        for (on, name) in names {
            if on {
                if !first {
                    f.write_str(", ")?;
                }
                f.write_str(name)?;
                first = false;
            }
        }
        if first {
            f.write_str("unspecified bus error")?;
        }
        if let Some((tx, rx)) = self.counters {
            write!(f, " (tx errors {tx}, rx errors {rx})")?;
        }
        Ok(())
    }
}

/// One thing received from the bus.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum BusEvent {
    /// A data frame.
    Frame(CanFrame),
    /// A bus error condition.
    Error(BusError),
}

/// A failure of the interface itself (not of the bus).
#[derive(Debug, thiserror::Error)]
pub enum BusIoError {
    /// The kernel has no SocketCAN (socket(AF_CAN) fails with EAFNOSUPPORT).
    #[error(
        "this kernel has no SocketCAN support: socket(AF_CAN) failed with EAFNOSUPPORT \
         (use a kernel with CONFIG_CAN and the can-raw/vcan modules, or the in-memory bus)"
    )]
    NoKernelSupport,
    /// The named interface could not be opened.
    #[error("cannot open CAN interface {iface:?}: {source}")]
    Open {
        /// Interface name.
        iface: String,
        /// The OS error.
        source: std::io::Error,
    },
    /// Any other I/O error of the interface.
    #[error("CAN I/O error: {0}")]
    Io(#[from] std::io::Error),
    /// The frame cannot be sent (the in-memory bus' peer queue is full and the bus models a
    /// full transmit queue, or the frame is malformed).
    #[error("CAN frame rejected: {0}")]
    Rejected(&'static str),
    /// Too many filters for this implementation.
    #[error("{given} CAN filters given, at most {max} supported")]
    TooManyFilters {
        /// Filters given.
        given: usize,
        /// The maximum.
        max: usize,
    },
}

/// The most acceptance filters a bus takes: the kernel's `CAN_RAW_FILTER_MAX` (512, in
/// `<linux/can/raw.h>`), so that the in-memory bus and a SocketCAN socket accept the same
/// filter lists and refuse longer ones with the same [`BusIoError::TooManyFilters`].
pub const MAX_FILTERS: usize = libc::CAN_RAW_FILTER_MAX as usize;

/// An acceptance filter: a frame passes when `frame.id & mask == id & mask`. An empty filter
/// list passes nothing; the default (no `set_filters` call) passes everything.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct IdFilter {
    /// Identifier to match.
    pub id: u16,
    /// Bits of the identifier that must match (0x7FF = exact).
    pub mask: u16,
}

impl IdFilter {
    /// Exactly this identifier.
    pub const fn exact(id: u16) -> Self {
        Self { id, mask: 0x7FF }
    }

    /// Does `id` pass?
    pub const fn matches(&self, id: u16) -> bool {
        id & self.mask & 0x7FF == self.id & self.mask & 0x7FF
    }
}

/// A CAN interface: send frames, receive frames and error events.
pub trait CanBus {
    /// Queue a frame for transmission. Does not wait for the bus.
    fn send(&mut self, frame: &CanFrame) -> Result<(), BusIoError>;

    /// Wait up to `timeout` for the next frame or error event; `Ok(None)` on timeout. A zero
    /// timeout polls.
    fn recv(&mut self, timeout: Duration) -> Result<Option<BusEvent>, BusIoError>;

    /// Replace the acceptance filters for data frames (error events always pass). From the
    /// call on, `recv` delivers only frames the new filters pass, including frames that arrived
    /// before the call and were still waiting.
    fn set_filters(&mut self, filters: &[IdFilter]) -> Result<(), BusIoError>;
}

/// A borrowed bus is a bus: several drives are brought up one after another on the one bus the
/// cycle will own (`Drive::bring_up(&mut bus, …)`).
impl<B: CanBus + ?Sized> CanBus for &mut B {
    fn send(&mut self, frame: &CanFrame) -> Result<(), BusIoError> {
        (**self).send(frame)
    }

    fn recv(&mut self, timeout: Duration) -> Result<Option<BusEvent>, BusIoError> {
        (**self).recv(timeout)
    }

    fn set_filters(&mut self, filters: &[IdFilter]) -> Result<(), BusIoError> {
        (**self).set_filters(filters)
    }
}
