//! CiA 402 (IEC 61800-7-201) drive state machine, for both sides.
//!
//! Host side: [`Cia402State::from_statusword`] decodes 0x6041, [`ControlCommand`] encodes
//! 0x6040, and [`controlword_toward_enabled`] gives the controlword that moves a drive one
//! step toward Operation enabled from whatever state it reports. Slave side:
//! [`Cia402Device`] takes controlwords and yields statuswords, with fault injection and the
//! modes of operation 0x6060/0x6061 against the supported modes 0x6502.
//!
//! Statusword patterns (bits 6, 5, 3, 2, 1, 0 = SOD, QS, F, OE, SO, RTSO):
//! Not ready to switch on `x0xx 0000`, Switch on disabled `x1xx 0000`, Ready to switch on
//! `x01x 0001`, Switched on `x01x 0011`, Operation enabled `x01x 0111`, Quick stop active
//! `x00x 0111`, Fault reaction active `x0xx 1111`, Fault `x0xx 1000`.
//! Controlword commands (bits 7, 3, 2, 1, 0 = FR, EO, QS, EV, SO): Shutdown `0xxx x110`,
//! Switch on `0xxx 0111`, Enable operation `0xxx 1111`, Disable voltage `0xxx xx0x`, Quick stop
//! `0xxx x01x`, Disable operation `0xxx 0111`, Fault reset: rising edge of bit 7.

pub use super::objects::{
    CONTROLWORD, HOME_OFFSET, HOMING_METHOD, MODES_OF_OPERATION, MODES_OF_OPERATION_DISPLAY,
    STATUSWORD, SUPPORTED_DRIVE_MODES,
};
use super::sdo::SdoAbort;

/// Statusword bit 4: voltage enabled.
pub const SW_VOLTAGE_ENABLED: u16 = 1 << 4;
/// Statusword bit 7: warning.
pub const SW_WARNING: u16 = 1 << 7;
/// Statusword bit 9: remote (the drive follows the controlword).
pub const SW_REMOTE: u16 = 1 << 9;
/// Statusword bit 10: target reached.
pub const SW_TARGET_REACHED: u16 = 1 << 10;
/// Statusword bit 11: internal limit active.
pub const SW_INTERNAL_LIMIT: u16 = 1 << 11;
/// Statusword bit 12 in the cyclic synchronous modes (CSP, CSV, CST): 1 = the target value
/// (0x6071 in CST) is used as the input of the drive's control loop, 0 = it is ignored (CiA 402,
/// IEC 61800-7-201, the cyclic synchronous modes' statusword; e.g. Synapticon SOMANET manual,
/// "Operation mode dependent bits of the statusword": "0 = Target … ignored, 1 = … used as
/// input").
pub const SW_TARGET_USED: u16 = 1 << 12;
/// Statusword bit 12 in homing mode (6): homing attained (CiA 402, IEC 61800-7-201, homing
/// mode's statusword: bit 13, 12, 10 = 0, 1, 1 "homing procedure is completed successfully").
pub const SW_HOMING_ATTAINED: u16 = 1 << 12;
/// Statusword bit 13 in homing mode (6): homing error.
pub const SW_HOMING_ERROR: u16 = 1 << 13;
/// Controlword bit 4 in homing mode (6): homing operation start (acts on its rising edge in
/// Operation enabled; clearing it interrupts the procedure).
pub const CW_HOMING_START: u16 = 1 << 4;
/// Controlword bit 7: fault reset (acts on its rising edge).
pub const CW_FAULT_RESET: u16 = 1 << 7;
/// Controlword bit 8: halt.
pub const CW_HALT: u16 = 1 << 8;

/// A CiA 402 drive state.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Cia402State {
    /// Not ready to switch on (initialising).
    NotReadyToSwitchOn,
    /// Switch on disabled.
    SwitchOnDisabled,
    /// Ready to switch on.
    ReadyToSwitchOn,
    /// Switched on (power stage on, no torque).
    SwitchedOn,
    /// Operation enabled (torque follows the setpoint).
    OperationEnabled,
    /// Quick stop active.
    QuickStopActive,
    /// Fault reaction active.
    FaultReactionActive,
    /// Fault.
    Fault,
}

impl Cia402State {
    /// Decode a statusword; `None` for a pattern that is no state.
    pub fn from_statusword(sw: u16) -> Option<Self> {
        match sw & 0x004F {
            0x0000 => return Some(Self::NotReadyToSwitchOn),
            0x0040 => return Some(Self::SwitchOnDisabled),
            0x000F => return Some(Self::FaultReactionActive),
            0x0008 => return Some(Self::Fault),
            _ => {}
        }
        match sw & 0x006F {
            0x0021 => Some(Self::ReadyToSwitchOn),
            0x0023 => Some(Self::SwitchedOn),
            0x0027 => Some(Self::OperationEnabled),
            0x0007 => Some(Self::QuickStopActive),
            _ => None,
        }
    }

    /// The state bits (0, 1, 2, 3, 5, 6) of the statusword for this state.
    pub fn statusword_bits(self) -> u16 {
        match self {
            Self::NotReadyToSwitchOn => 0x0000,
            Self::SwitchOnDisabled => 0x0040,
            Self::ReadyToSwitchOn => 0x0021,
            Self::SwitchedOn => 0x0023,
            Self::OperationEnabled => 0x0027,
            Self::QuickStopActive => 0x0007,
            Self::FaultReactionActive => 0x000F,
            Self::Fault => 0x0008,
        }
    }

    /// Is the power stage on (voltage enabled, statusword bit 4) in this state?
    pub fn voltage_enabled(self) -> bool {
        matches!(
            self,
            Self::ReadyToSwitchOn
                | Self::SwitchedOn
                | Self::OperationEnabled
                | Self::QuickStopActive
                | Self::FaultReactionActive
        )
    }
}

/// A controlword command.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum ControlCommand {
    /// Shutdown: transitions 2, 6, 8 (→ Ready to switch on).
    Shutdown,
    /// Switch on: transition 3 (→ Switched on). Same bits as [`Self::DisableOperation`].
    SwitchOn,
    /// Enable operation: transition 4 (→ Operation enabled); from Ready to switch on, 3 + 4.
    EnableOperation,
    /// Disable voltage: transitions 7, 9, 10, 12 (→ Switch on disabled).
    DisableVoltage,
    /// Quick stop: transitions 7, 10 (→ Switch on disabled), 11 (→ Quick stop active).
    QuickStop,
    /// Disable operation: transition 5 (→ Switched on).
    DisableOperation,
    /// Fault reset: transition 15 (→ Switch on disabled) on a rising edge of bit 7.
    FaultReset,
}

impl ControlCommand {
    /// The controlword bits 0..3 and 7 of this command (others 0).
    pub fn controlword(self) -> u16 {
        match self {
            Self::Shutdown => 0x0006,
            Self::SwitchOn | Self::DisableOperation => 0x0007,
            Self::EnableOperation => 0x000F,
            Self::DisableVoltage => 0x0000,
            Self::QuickStop => 0x0002,
            Self::FaultReset => 0x0080,
        }
    }

    /// The command bits 0..3 of `cw` mean (bit 7 is an edge, handled by the device; 0x0007 is
    /// reported as `SwitchOn`, which is also Disable operation from Operation enabled).
    pub fn decode(cw: u16) -> Self {
        if cw & 0x0002 == 0 {
            Self::DisableVoltage
        } else if cw & 0x0004 == 0 {
            Self::QuickStop
        } else if cw & 0x0001 == 0 {
            Self::Shutdown
        } else if cw & 0x0008 == 0 {
            Self::SwitchOn
        } else {
            Self::EnableOperation
        }
    }
}

/// Host side: the controlword (bits 0..3 and 7) that moves a drive reporting `statusword` one
/// step toward Operation enabled, given the controlword sent last (for the fault-reset edge).
/// Mode-specific bits (4..6, 8) are the caller's to OR in.
///
/// Fault → 0x0080, preceded by 0x0000 when the last controlword already had bit 7 set (to make
/// an edge); Fault reaction active → 0x0000 (wait); Quick stop active → Disable voltage;
/// Switch on disabled and Not ready to switch on → Shutdown; Ready to switch on → Switch on;
/// Switched on and Operation enabled → Enable operation; an undecodable statusword → Disable
/// voltage (the safe command).
pub fn controlword_toward_enabled(statusword: u16, last_controlword: u16) -> u16 {
    use Cia402State as S;
    use ControlCommand as C;
    let Some(state) = S::from_statusword(statusword) else {
        return C::DisableVoltage.controlword();
    };
    match state {
        S::Fault if last_controlword & CW_FAULT_RESET != 0 => 0x0000,
        S::Fault => C::FaultReset.controlword(),
        S::FaultReactionActive => 0x0000,
        S::QuickStopActive => C::DisableVoltage.controlword(),
        S::NotReadyToSwitchOn | S::SwitchOnDisabled => C::Shutdown.controlword(),
        S::ReadyToSwitchOn => C::SwitchOn.controlword(),
        S::SwitchedOn | S::OperationEnabled => C::EnableOperation.controlword(),
    }
}

/// A CiA 402 mode of operation (0x6060 values).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum ModeOfOperation {
    /// 1: profile position.
    ProfilePosition,
    /// 2: velocity.
    Velocity,
    /// 3: profile velocity.
    ProfileVelocity,
    /// 4: profile torque.
    ProfileTorque,
    /// 6: homing.
    Homing,
    /// 7: interpolated position.
    InterpolatedPosition,
    /// 8: cyclic synchronous position.
    CyclicSyncPosition,
    /// 9: cyclic synchronous velocity.
    CyclicSyncVelocity,
    /// 10: cyclic synchronous torque.
    CyclicSyncTorque,
}

impl ModeOfOperation {
    const ALL: [Self; 9] = [
        Self::ProfilePosition,
        Self::Velocity,
        Self::ProfileVelocity,
        Self::ProfileTorque,
        Self::Homing,
        Self::InterpolatedPosition,
        Self::CyclicSyncPosition,
        Self::CyclicSyncVelocity,
        Self::CyclicSyncTorque,
    ];

    /// The 0x6060 value.
    pub fn code(self) -> i8 {
        match self {
            Self::ProfilePosition => 1,
            Self::Velocity => 2,
            Self::ProfileVelocity => 3,
            Self::ProfileTorque => 4,
            Self::Homing => 6,
            Self::InterpolatedPosition => 7,
            Self::CyclicSyncPosition => 8,
            Self::CyclicSyncVelocity => 9,
            Self::CyclicSyncTorque => 10,
        }
    }

    /// The mode for a 0x6060 value (`None` for 0, reserved and manufacturer-specific values).
    pub fn from_code(c: i8) -> Option<Self> {
        Self::ALL.into_iter().find(|m| m.code() == c)
    }

    /// Its bit in 0x6502 (bit `code − 1`: profile torque bit 3, cyclic sync torque bit 9).
    pub fn supported_bit(self) -> u32 {
        1 << (self.code() - 1)
    }

    /// The 0x6502 value supporting exactly `modes`.
    pub fn supported_mask(modes: &[Self]) -> u32 {
        modes.iter().fold(0, |m, x| m | x.supported_bit())
    }
}

/// Slave side: a CiA 402 device state machine.
///
/// Feed controlwords with [`on_controlword`](Self::on_controlword); it returns the new
/// statusword. Faults come from the device's own physics or tests:
/// [`inject_fault`](Self::inject_fault) enters Fault reaction active,
/// [`complete_fault_reaction`](Self::complete_fault_reaction) then Fault (transition 14).
/// Quick stop active ends by Disable voltage or by
/// [`complete_quick_stop`](Self::complete_quick_stop) (transition 12; quick-stop option code
/// 2 behaviour, no transition 16).
#[derive(Debug, Clone)]
pub struct Cia402Device {
    state: Cia402State,
    last_cw: u16,
    extra: u16,
    supported: u32,
    mode: i8,
}

impl Cia402Device {
    /// A device in Not ready to switch on, supporting the modes in `supported` (0x6502 value),
    /// mode of operation 0 (none). Call [`finish_init`](Self::finish_init) to reach Switch on
    /// disabled.
    pub fn new(supported: u32) -> Self {
        Self {
            state: Cia402State::NotReadyToSwitchOn,
            last_cw: 0,
            extra: SW_REMOTE,
            supported,
            mode: 0,
        }
    }

    /// Transition 1: initialisation done, to Switch on disabled.
    pub fn finish_init(&mut self) {
        if self.state == Cia402State::NotReadyToSwitchOn {
            self.state = Cia402State::SwitchOnDisabled;
        }
    }

    /// The current state.
    pub fn state(&self) -> Cia402State {
        self.state
    }

    /// Does the drive apply torque (Operation enabled)?
    pub fn torque_enabled(&self) -> bool {
        self.state == Cia402State::OperationEnabled
    }

    /// The statusword: state bits, voltage enabled, and the flags set with
    /// [`set_flag`](Self::set_flag) (remote is set from creation).
    pub fn statusword(&self) -> u16 {
        let v = if self.state.voltage_enabled() {
            SW_VOLTAGE_ENABLED
        } else {
            0
        };
        self.state.statusword_bits() | v | self.extra
    }

    /// Set or clear one of the informational statusword flags ([`SW_WARNING`], [`SW_REMOTE`],
    /// [`SW_TARGET_REACHED`], [`SW_INTERNAL_LIMIT`], or mode-specific bits 8, 12–15). State bits
    /// and bit 4 are ignored.
    pub fn set_flag(&mut self, flag: u16, on: bool) {
        let flag = flag & !0x007F;
        if on {
            self.extra |= flag;
        } else {
            self.extra &= !flag;
        }
    }

    /// Apply a controlword (0x6040 write or RPDO) and return the statusword.
    pub fn on_controlword(&mut self, cw: u16) -> u16 {
        use Cia402State as S;
        use ControlCommand as C;
        let rising_reset = cw & CW_FAULT_RESET != 0 && self.last_cw & CW_FAULT_RESET == 0;
        self.last_cw = cw;
        if self.state == S::Fault {
            if rising_reset {
                self.state = S::SwitchOnDisabled; // 15
            }
            return self.statusword();
        }
        if cw & CW_FAULT_RESET != 0 {
            // Bit 7 high outside Fault: CiA 402 gives it no meaning; hold the state.
            return self.statusword();
        }
        let cmd = C::decode(cw);
        self.state = match (self.state, cmd) {
            (S::SwitchOnDisabled, C::Shutdown) => S::ReadyToSwitchOn, // 2
            (S::ReadyToSwitchOn, C::SwitchOn) => S::SwitchedOn,       // 3
            (S::ReadyToSwitchOn, C::EnableOperation) => S::OperationEnabled, // 3 + 4
            (S::ReadyToSwitchOn, C::DisableVoltage | C::QuickStop) => S::SwitchOnDisabled, // 7
            (S::SwitchedOn, C::EnableOperation) => S::OperationEnabled, // 4
            (S::SwitchedOn, C::Shutdown) => S::ReadyToSwitchOn,       // 6
            (S::SwitchedOn, C::DisableVoltage | C::QuickStop) => S::SwitchOnDisabled, // 10
            (S::OperationEnabled, C::SwitchOn) => S::SwitchedOn,      // 5
            (S::OperationEnabled, C::Shutdown) => S::ReadyToSwitchOn, // 8
            (S::OperationEnabled, C::DisableVoltage) => S::SwitchOnDisabled, // 9
            (S::OperationEnabled, C::QuickStop) => S::QuickStopActive, // 11
            (S::QuickStopActive, C::DisableVoltage) => S::SwitchOnDisabled, // 12
            (s, _) => s,
        };
        self.statusword()
    }

    /// Transition 13: a fault occurred; enter Fault reaction active (from any state but Fault
    /// reaction active and Fault, where it changes nothing).
    pub fn inject_fault(&mut self) {
        if !matches!(
            self.state,
            Cia402State::FaultReactionActive | Cia402State::Fault
        ) {
            self.state = Cia402State::FaultReactionActive;
        }
    }

    /// Transition 14: the fault reaction (e.g. braking) is done; enter Fault.
    pub fn complete_fault_reaction(&mut self) {
        if self.state == Cia402State::FaultReactionActive {
            self.state = Cia402State::Fault;
        }
    }

    /// Transition 12 (automatic): the quick stop ramp is done; enter Switch on disabled.
    pub fn complete_quick_stop(&mut self) {
        if self.state == Cia402State::QuickStopActive {
            self.state = Cia402State::SwitchOnDisabled;
        }
    }

    /// The supported drive modes (0x6502).
    pub fn supported_modes(&self) -> u32 {
        self.supported
    }

    /// Write 0x6060. A mode not in 0x6502 (or 0 / unknown) is refused with
    /// [`SdoAbort::ValueRange`].
    pub fn set_mode_of_operation(&mut self, mode: i8) -> Result<(), SdoAbort> {
        match ModeOfOperation::from_code(mode) {
            Some(m) if self.supported & m.supported_bit() != 0 => {
                self.mode = mode;
                Ok(())
            }
            _ => Err(SdoAbort::ValueRange),
        }
    }

    /// 0x6060 as last written (0 before any write).
    pub fn mode_of_operation(&self) -> i8 {
        self.mode
    }

    /// 0x6061: the mode in effect (this device switches modes at once, so it equals 0x6060).
    pub fn mode_of_operation_display(&self) -> i8 {
        self.mode
    }
}
