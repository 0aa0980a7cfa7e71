//! CiA 402: every state decoded from statuswords as drives report them, every transition by
//! controlword on the slave-side device, and the host helper reaching Operation enabled from
//! every state. Statusword/controlword figures are typed from CiA 402 (IEC 61800-7-201) Tables.

use fracaxis::canopen::cia402::*;
use fracaxis::canopen::{Cia402Device, Cia402State as S, ControlCommand as C, ModeOfOperation};

#[test]
fn every_state_from_typical_statuswords() {
    // Values as real drives report them (remote bit 9 and voltage bit 4 set where applicable).
    let cases = [
        (0x0000u16, S::NotReadyToSwitchOn),
        (0x0250, S::SwitchOnDisabled),
        (0x0231, S::ReadyToSwitchOn),
        (0x0233, S::SwitchedOn),
        (0x0237, S::OperationEnabled),
        (0x0617, S::QuickStopActive),
        (0x021F, S::FaultReactionActive),
        (0x0218, S::Fault),
        (0x0208, S::Fault),
    ];
    for (sw, st) in cases {
        assert_eq!(S::from_statusword(sw), Some(st), "{sw:#06x}");
    }
    // Patterns that are no state.
    for sw in [0x0001u16, 0x0003, 0x0021 & !0x20, 0x0061, 0x0067] {
        assert_eq!(S::from_statusword(sw), None, "{sw:#06x}");
    }
}

#[test]
fn controlword_commands() {
    assert_eq!(C::Shutdown.controlword(), 0x06);
    assert_eq!(C::SwitchOn.controlword(), 0x07);
    assert_eq!(C::EnableOperation.controlword(), 0x0F);
    assert_eq!(C::DisableVoltage.controlword(), 0x00);
    assert_eq!(C::QuickStop.controlword(), 0x02);
    assert_eq!(C::DisableOperation.controlword(), 0x07);
    assert_eq!(C::FaultReset.controlword(), 0x80);
    // Don't-care bits: quick stop is 0xxx x01x, disable voltage 0xxx xx0x.
    assert_eq!(C::decode(0x000B), C::QuickStop);
    assert_eq!(C::decode(0x000D), C::DisableVoltage);
    assert_eq!(C::decode(0x000E), C::Shutdown);
    assert_eq!(C::decode(0x010F), C::EnableOperation);
}

fn device_in(state: S) -> Cia402Device {
    let mut d = Cia402Device::new(0);
    if state == S::NotReadyToSwitchOn {
        return d;
    }
    d.finish_init();
    let path: &[u16] = match state {
        S::SwitchOnDisabled => &[],
        S::ReadyToSwitchOn => &[0x06],
        S::SwitchedOn => &[0x06, 0x07],
        S::OperationEnabled => &[0x06, 0x07, 0x0F],
        S::QuickStopActive => &[0x06, 0x07, 0x0F, 0x02],
        S::FaultReactionActive | S::Fault => &[0x06, 0x07, 0x0F],
        S::NotReadyToSwitchOn => unreachable!(),
    };
    for &cw in path {
        d.on_controlword(cw);
    }
    if matches!(state, S::FaultReactionActive | S::Fault) {
        d.inject_fault();
    }
    if state == S::Fault {
        d.complete_fault_reaction();
    }
    assert_eq!(d.state(), state);
    d
}

#[test]
fn every_transition() {
    // (from, controlword, to, CiA 402 transition number)
    let table = [
        (S::SwitchOnDisabled, 0x06, S::ReadyToSwitchOn, 2),
        (S::ReadyToSwitchOn, 0x07, S::SwitchedOn, 3),
        (S::SwitchedOn, 0x0F, S::OperationEnabled, 4),
        (S::OperationEnabled, 0x07, S::SwitchedOn, 5),
        (S::SwitchedOn, 0x06, S::ReadyToSwitchOn, 6),
        (S::ReadyToSwitchOn, 0x00, S::SwitchOnDisabled, 7),
        (S::ReadyToSwitchOn, 0x02, S::SwitchOnDisabled, 7),
        (S::OperationEnabled, 0x06, S::ReadyToSwitchOn, 8),
        (S::OperationEnabled, 0x00, S::SwitchOnDisabled, 9),
        (S::SwitchedOn, 0x00, S::SwitchOnDisabled, 10),
        (S::SwitchedOn, 0x02, S::SwitchOnDisabled, 10),
        (S::OperationEnabled, 0x02, S::QuickStopActive, 11),
        (S::QuickStopActive, 0x00, S::SwitchOnDisabled, 12),
        (S::Fault, 0x80, S::SwitchOnDisabled, 15),
        // Commands with no transition from a state leave it there.
        (S::SwitchOnDisabled, 0x0F, S::SwitchOnDisabled, 0),
        (S::QuickStopActive, 0x0F, S::QuickStopActive, 0),
        (S::Fault, 0x06, S::Fault, 0),
        (S::NotReadyToSwitchOn, 0x06, S::NotReadyToSwitchOn, 0),
    ];
    for (from, cw, to, n) in table {
        let mut d = device_in(from);
        let sw = d.on_controlword(cw);
        assert_eq!(
            d.state(),
            to,
            "transition {n}: {from:?} --{cw:#04x}--> {to:?}"
        );
        assert_eq!(S::from_statusword(sw), Some(to));
        assert_eq!(sw & SW_REMOTE, SW_REMOTE);
        assert_eq!(sw & SW_VOLTAGE_ENABLED != 0, to.voltage_enabled());
    }
    // 0, 1: start → Not ready → Switch on disabled.
    let mut d = Cia402Device::new(0);
    assert_eq!(d.state(), S::NotReadyToSwitchOn);
    d.finish_init();
    assert_eq!(d.statusword(), 0x0240);
    // 13, 14 from every state that can fault.
    for st in [
        S::NotReadyToSwitchOn,
        S::SwitchOnDisabled,
        S::ReadyToSwitchOn,
        S::SwitchedOn,
        S::OperationEnabled,
        S::QuickStopActive,
    ] {
        let mut d = device_in(st);
        d.inject_fault();
        assert_eq!(d.state(), S::FaultReactionActive);
        assert_eq!(d.statusword() & 0x4F, 0x0F);
        d.complete_fault_reaction();
        assert_eq!(d.statusword() & 0x4F, 0x08);
    }
    // 12 automatic: the quick stop finishes.
    let mut d = device_in(S::QuickStopActive);
    d.complete_quick_stop();
    assert_eq!(d.state(), S::SwitchOnDisabled);
    // Shutdown + enable operation 0x0F from Ready to switch on: 3 then 4.
    let mut d = device_in(S::ReadyToSwitchOn);
    d.on_controlword(0x0F);
    assert!(d.torque_enabled());
}

#[test]
fn fault_reset_needs_a_rising_edge() {
    let mut d = device_in(S::OperationEnabled);
    d.on_controlword(0x8F); // bit 7 high while no fault: ignored, and it is now "high"
    assert_eq!(d.state(), S::OperationEnabled);
    d.inject_fault();
    d.complete_fault_reaction();
    d.on_controlword(0x80); // still high: no edge
    assert_eq!(d.state(), S::Fault);
    d.on_controlword(0x00);
    assert_eq!(d.state(), S::Fault);
    d.on_controlword(0x80); // rising edge
    assert_eq!(d.state(), S::SwitchOnDisabled);
}

#[test]
fn host_helper_reaches_operation_enabled_from_every_state() {
    for st in [
        S::NotReadyToSwitchOn,
        S::SwitchOnDisabled,
        S::ReadyToSwitchOn,
        S::SwitchedOn,
        S::OperationEnabled,
        S::QuickStopActive,
        S::FaultReactionActive,
        S::Fault,
    ] {
        for last in [0x0000u16, 0x0080] {
            let mut d = device_in(st);
            let mut cw = last;
            let mut steps = 0;
            while !d.torque_enabled() {
                // The device's own progress: init and fault reaction finish after one cycle.
                d.finish_init();
                d.complete_fault_reaction();
                cw = controlword_toward_enabled(d.statusword(), cw);
                d.on_controlword(cw);
                steps += 1;
                assert!(steps <= 6, "{st:?}: stuck in {:?}", d.state());
            }
            assert_eq!(controlword_toward_enabled(d.statusword(), cw), 0x0F);
        }
    }
    assert_eq!(controlword_toward_enabled(0x0001, 0), 0x0000);
}

#[test]
fn modes_of_operation() {
    assert_eq!(ModeOfOperation::ProfileTorque.supported_bit(), 1 << 3);
    assert_eq!(ModeOfOperation::CyclicSyncTorque.supported_bit(), 1 << 9);
    let mask = ModeOfOperation::supported_mask(&[
        ModeOfOperation::ProfileTorque,
        ModeOfOperation::CyclicSyncTorque,
    ]);
    assert_eq!(mask, 0x0208);
    let mut d = Cia402Device::new(mask);
    assert_eq!(d.supported_modes(), 0x0208);
    assert_eq!(d.set_mode_of_operation(10), Ok(()));
    assert_eq!(d.mode_of_operation_display(), 10);
    assert_eq!(d.set_mode_of_operation(4), Ok(()));
    assert_eq!(d.mode_of_operation_display(), 4);
    for bad in [0i8, 1, 8, 5, -1, 11] {
        assert_eq!(
            d.set_mode_of_operation(bad).map_err(|e| e.code()),
            Err(0x0609_0030)
        );
    }
    assert_eq!(d.mode_of_operation(), 4);
    for c in [1i8, 2, 3, 4, 6, 7, 8, 9, 10] {
        assert_eq!(ModeOfOperation::from_code(c).unwrap().code(), c);
    }
    assert_eq!(ModeOfOperation::from_code(5), None);
}

#[test]
fn informational_flags() {
    let mut d = device_in(S::OperationEnabled);
    d.set_flag(SW_TARGET_REACHED | SW_INTERNAL_LIMIT, true);
    assert_eq!(d.statusword(), 0x0237 | 0x0C00);
    d.set_flag(0x00FF, true); // state bits cannot be forced; only bit 7 (warning) sticks
    assert_eq!(d.statusword(), 0x0237 | 0x0C00 | SW_WARNING);
    d.set_flag(SW_REMOTE, false);
    assert_eq!(d.statusword() & SW_REMOTE, 0);
}
