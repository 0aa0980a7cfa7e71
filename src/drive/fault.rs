//! What can go wrong with a drive: faults of the cyclic exchange ([`DriveFault`], small and
//! `Copy` so the real-time thread can hand them on without allocating) and failures of bring-up
//! ([`BringUpError`], which names the step, the object and the SDO abort code).

use std::fmt;
use std::time::Duration;

use crate::bus::{BusError, BusIoError};
use crate::canopen::{AbortOrigin, Cia402State, Emcy, NmtState, SdoAbort};
use crate::servo::FaultKind;

/// A failure of the CAN interface itself, reduced to `Copy` data (no allocation on the RT path).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct IoFailure {
    /// The OS error number, when the interface reported one.
    pub errno: Option<i32>,
    /// What failed, in words.
    pub what: &'static str,
}

impl IoFailure {
    /// Reduce a [`BusIoError`] (drops the heap part of the rare non-OS errors).
    pub fn from_bus(e: &BusIoError) -> Self {
        match e {
            BusIoError::Io(io) => Self {
                errno: io.raw_os_error(),
                what: "CAN I/O error",
            },
            BusIoError::Open { source, .. } => Self {
                errno: source.raw_os_error(),
                what: "CAN interface cannot be opened",
            },
            BusIoError::NoKernelSupport => Self {
                errno: None,
                what: "no SocketCAN in this kernel",
            },
            BusIoError::Rejected(why) => Self {
                errno: None,
                what: why,
            },
            BusIoError::TooManyFilters { .. } => Self {
                errno: None,
                what: "too many CAN filters",
            },
        }
    }
}

impl fmt::Display for IoFailure {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self.errno {
            Some(n) => write!(f, "{} (errno {n})", self.what),
            None => f.write_str(self.what),
        }
    }
}

/// A fault detected during the cyclic exchange. Each maps onto a [`FaultKind`] of the servo
/// cycle with [`DriveFault::kind`].
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum DriveFault {
    /// No drive heartbeat within `drive_heartbeat_ms × heartbeat_timeout_factor`.
    HeartbeatLost,
    /// The drive sent a boot-up message or a heartbeat with an NMT state other than
    /// Operational: it was reset or stopped and no longer exchanges PDOs.
    NmtLeftOperational {
        /// The state it reported (Initialising for a boot-up).
        state: NmtState,
    },
    /// TPDO1 was missing for `tpdo_missing_limit` consecutive cycles.
    TpdoMissing {
        /// Consecutive cycles without TPDO1.
        cycles: u32,
    },
    /// TPDO2 (velocity and torque actual, `[drive].feedback`) was missing for
    /// `tpdo_missing_limit` consecutive cycles: the drive no longer sends what bring-up mapped.
    FeedbackMissing {
        /// Consecutive cycles without TPDO2.
        cycles: u32,
    },
    /// The drive sent an emergency message (other than "error reset").
    Emcy(Emcy),
    /// The statusword reports Fault or Fault reaction active, or is no CiA 402 state at all.
    StatusFault {
        /// The statusword received.
        statusword: u16,
    },
    /// The drive left Operation enabled while the host was running it.
    Disabled {
        /// The state it went to.
        state: Cia402State,
    },
    /// The CAN controller reported a fatal condition (bus-off).
    Bus(BusError),
    /// The CAN interface failed (send or receive returned an error).
    Io(IoFailure),
    /// Cyclic synchronous torque, Operation enabled: statusword bit 12 was clear ("target
    /// torque ignored") in `cycles` TPDO1s in a row (`tpdo_missing_limit`).
    TargetIgnored {
        /// TPDO1s in a row.
        cycles: u32,
    },
}

impl DriveFault {
    /// The servo cycle's fault kind for this fault.
    pub fn kind(&self) -> FaultKind {
        match self {
            Self::HeartbeatLost => FaultKind::HeartbeatLost,
            Self::NmtLeftOperational { .. } | Self::Disabled { .. } => FaultKind::DriveDisabled,
            Self::TpdoMissing { .. } | Self::FeedbackMissing { .. } => FaultKind::TpdoMissing,
            Self::Emcy(e) => FaultKind::Emcy { code: e.code },
            Self::StatusFault { .. } => FaultKind::DriveFault,
            Self::Bus(_) | Self::Io(_) => FaultKind::BusError,
            Self::TargetIgnored { cycles } => FaultKind::TargetIgnored { cycles: *cycles },
        }
    }
}

impl fmt::Display for DriveFault {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Self::HeartbeatLost => f.write_str("drive heartbeat lost"),
            Self::NmtLeftOperational { state } => {
                write!(f, "drive left NMT Operational (now {state:?})")
            }
            Self::TpdoMissing { cycles } => write!(f, "TPDO1 missing for {cycles} cycles"),
            Self::FeedbackMissing { cycles } => write!(
                f,
                "TPDO2 (velocity and torque actual, [drive].feedback) missing for {cycles} cycles"
            ),
            Self::Emcy(e) => write!(
                f,
                "EMCY 0x{:04X} (error register 0x{:02X}) from the drive",
                e.code, e.register
            ),
            Self::StatusFault { statusword } => {
                write!(f, "drive statusword 0x{statusword:04X} reports a fault")
            }
            Self::Disabled { state } => write!(f, "drive left Operation enabled (now {state:?})"),
            Self::Bus(e) => write!(f, "CAN bus error: {e}"),
            Self::Io(e) => write!(f, "{e}"),
            Self::TargetIgnored { cycles } => write!(
                f,
                "drive ignores the target torque (statusword bit 12 clear in {cycles} TPDO1s in a row, cyclic synchronous torque)"
            ),
        }
    }
}

impl std::error::Error for DriveFault {}

/// A step of bring-up (and of the other non-real-time procedures), as named in errors.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum BringUpStep {
    /// Set the bus' acceptance filters.
    Filters,
    /// Wait for the drive's boot-up message or heartbeat.
    WaitBoot,
    /// Read 0x1000 (a CiA 402 device?) and, when configured, 0x1018 vendor ID and product code,
    /// before anything is written to the node.
    Identity,
    /// NMT reset communication, then wait for the boot-up message.
    ResetCommunication,
    /// Write the drive's heartbeat producer time 0x1017.
    ProducerHeartbeat,
    /// Write the drive's heartbeat consumer entry 0x1016:1.
    ConsumerHeartbeat,
    /// Remap RPDO1 (controlword + target torque).
    RemapRpdo1,
    /// Remap TPDO1 (statusword + position actual value).
    RemapTpdo1,
    /// Remap TPDO2 (velocity actual + torque actual), `[drive].feedback`.
    RemapTpdo2,
    /// Read the rated torque 0x6076.
    RatedTorque,
    /// Read the position encoder resolution 0x608F.
    Resolution,
    /// Write (from `[drive].max_torque`) and read back, or read, the max torque 0x6072.
    MaxTorque,
    /// Read the supported drive modes 0x6502.
    SupportedModes,
    /// Write the mode of operation 0x6060.
    SetMode,
    /// Read back the mode of operation display 0x6061.
    CheckMode,
    /// Read the statusword 0x6041.
    Statusword,
    /// NMT start, then wait for a heartbeat reporting Operational.
    Start,
    /// Step the drive to Operation enabled through RPDO1.
    Enable,
    /// Quick stop and disable voltage, then NMT pre-operational.
    SafeStop,
    /// Write the communication cycle period 0x1006.
    CyclePeriod,
    /// Write the interpolation time period 0x60C2 (sub 1 value, sub 2 index).
    InterpolationPeriod,
    /// Write the polarity 0x607E.
    Polarity,
    /// A `[[drive.sdo]]` write and its read-back.
    ExtraSdo,
    /// Read the factor group 0x6091, 0x6092, 0x60A8, 0x60A9 and derive the position scale.
    PositionUnits,
    /// `[drive].homing_method`: CiA 402 homing on the current position (mode 6, 0x6098,
    /// controlword bit 4, statusword bits 12/13).
    Homing,
}

impl fmt::Display for BringUpStep {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(match self {
            Self::Filters => "set CAN filters",
            Self::WaitBoot => "wait for boot-up or heartbeat",
            Self::Identity => "check the device's identity (0x1000, 0x1018)",
            Self::ResetCommunication => "NMT reset communication",
            Self::ProducerHeartbeat => "set the drive's heartbeat producer time",
            Self::ConsumerHeartbeat => "set the drive's heartbeat consumer",
            Self::RemapRpdo1 => "map RPDO1 (controlword, target torque)",
            Self::RemapTpdo1 => "map TPDO1 (statusword, position actual value)",
            Self::RemapTpdo2 => "map TPDO2 (velocity actual 0x606C, torque actual 0x6077; [drive].feedback = false does without)",
            Self::RatedTorque => "read the rated torque",
            Self::Resolution => "read the position encoder resolution",
            Self::MaxTorque => "set the drive's max torque",
            Self::SupportedModes => "read the supported drive modes",
            Self::SetMode => "select the mode of operation",
            Self::CheckMode => "check the mode of operation display",
            Self::Statusword => "read the statusword",
            Self::Start => "NMT start",
            Self::Enable => "enable operation",
            Self::SafeStop => "safe stop",
            Self::CyclePeriod => "write the communication cycle period",
            Self::InterpolationPeriod => "write the interpolation time period",
            Self::Polarity => "write the polarity",
            Self::ExtraSdo => "write a [[drive.sdo]] object and read it back",
            Self::PositionUnits => "derive the position scale from the factor group",
            Self::Homing => "home the drive on its current position ([drive].homing_method)",
        })
    }
}

/// Why a bring-up step failed.
#[derive(Debug, thiserror::Error)]
pub enum BringUpCause {
    /// An SDO transfer was aborted (by the drive, or by the host on a timeout or protocol error).
    #[error("{abort} ({})", match origin { AbortOrigin::Server => "aborted by the drive", AbortOrigin::Client => "aborted by the host" })]
    Sdo {
        /// The abort code.
        abort: SdoAbort,
        /// Who aborted.
        origin: AbortOrigin,
    },
    /// Nothing (or not the awaited answer) within the step's timeout.
    #[error("no {awaited} within {} ms", waited.as_millis())]
    Timeout {
        /// What was awaited.
        awaited: &'static str,
        /// The timeout.
        waited: Duration,
    },
    /// A request asked again and again (the first SDO upload of a node that has just booted)
    /// had no answer: each try ended in the SDO timeout, until the boot timeout had passed.
    #[error("no answer in {tries} tries over {} ms", waited.as_millis())]
    Unanswered {
        /// How many times it was asked.
        tries: u32,
        /// From the first try to the end of the last.
        waited: Duration,
    },
    /// The drive answered with a value the host cannot use.
    #[error("{0}")]
    BadValue(String),
    /// The bus reported a fatal error.
    #[error("CAN bus error: {0}")]
    Bus(BusError),
    /// The CAN interface failed.
    #[error(transparent)]
    Io(#[from] BusIoError),
    /// A fault of the cyclic exchange while enabling or stopping.
    #[error(transparent)]
    Fault(DriveFault),
}

/// A failed bring-up (or enable / safe stop): which step, which object, and why.
#[derive(Debug, thiserror::Error)]
pub struct BringUpError {
    /// The step.
    pub step: BringUpStep,
    /// The object (index, sub-index) the step was accessing, if any.
    pub object: Option<(u16, u8)>,
    /// Why.
    pub cause: BringUpCause,
}

impl BringUpError {
    /// The SDO abort code, when an SDO transfer was aborted.
    pub fn abort_code(&self) -> Option<u32> {
        match &self.cause {
            BringUpCause::Sdo { abort, .. } => Some(abort.code()),
            _ => None,
        }
    }
}

impl fmt::Display for BringUpError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "drive bring-up failed at step \"{}\"", self.step)?;
        if let Some((i, s)) = self.object {
            write!(f, ", object {i:04X}:{s:02X}")?;
        }
        write!(f, ": {}", self.cause)
    }
}
