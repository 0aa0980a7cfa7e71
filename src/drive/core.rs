//! [`DriveCore`]: the host side of one drive's cyclic exchange, with no I/O of its own.
//!
//! Frames and time go in ([`DriveCore::on_frame`], [`DriveCore::on_bus_error`],
//! [`DriveCore::expire`], [`DriveCore::end_feedback`]), frames to send come out into a
//! [`Outbox`] the caller hands in ([`DriveCore::begin_cycle`], [`DriveCore::command`]). The core
//! never reads a clock, never touches a bus, never allocates, locks or logs; it is the same
//! whether one drive or sixteen share the bus ([`super::HostCore`] drives N of them, and
//! [`super::Drive`] wraps one with its bus for the non-real-time procedures).
//!
//! The rules, per cycle:
//! - [`begin_cycle`](DriveCore::begin_cycle)`(now)` opens the TPDO window: TPDO1 (and TPDO2,
//!   with [`DriveSettings::feedback`]) is awaited until `now + tpdo_timeout`. Before it, a TPDO
//!   is stale (it answers an earlier SYNC) and dropped.
//! - While the window is open the newest TPDO1 and TPDO2 received are kept (a late one of the
//!   previous cycle queued before it never stands in for this one); the window waits until both
//!   came.
//! - [`end_feedback`](DriveCore::end_feedback) closes the window: the drive heartbeat's timeout
//!   is checked (after the queue was drained, so heartbeats that waited in it count), the kept
//!   TPDO1 is unpacked through its [`PdoMapping`] and its statusword checked, or the miss is
//!   counted; `tpdo_missing_limit` misses in a row latch [`DriveFault::TpdoMissing`]. With
//!   feedback the kept TPDO2 is unpacked into [`Reading::actual`], or its miss is counted on its
//!   own ([`DriveCore::feedback_misses`]): it is *not* a missed exchange — the loop has its
//!   position and steps as usual, the cycle's velocity and torque actual are unknown — but
//!   `tpdo_missing_limit` TPDO2 misses in a row latch [`DriveFault::FeedbackMissing`] (a drive
//!   that stopped sending what bring-up mapped has changed under the host).
//! - A fault is latched once (the first wins, later ones are counted as suppressed); the newly
//!   latched one is handed out once by [`take_new_fault`](DriveCore::take_new_fault), and from
//!   then on [`command`](DriveCore::command) sends torque 0 with Disable voltage.

use std::time::Duration;

use super::fault::IoFailure;
use super::{Actual, DriveInfo, DriveSettings, Feedback, HostMode, Reading};
use crate::bus::BusError;
use crate::canopen::cia402::controlword_toward_enabled;
use crate::canopen::pdo::PdoMapping;
use crate::canopen::{
    CanFrame, Cia402State, Emcy, HeartbeatConsumer, HeartbeatEvent, NmtCommand, NmtState, SdoClient,
};

use super::DriveFault;

/// Frames a core queues for the bus, in order, with a fixed capacity (no allocation).
#[derive(Debug, Clone)]
pub struct Outbox {
    frames: [(CanFrame, Sender); OUTBOX_CAPACITY],
    len: usize,
    head: usize,
}

/// Whose frame an outbox entry is: a send failure is that drive's fault, or every drive's.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Sender {
    /// The host's own frame (SYNC, heartbeat): every drive depends on it.
    Host,
    /// The frame of drive `i` of the [`super::HostCore`] (its NMT start, its RPDO).
    Drive(usize),
}

/// Frames one cycle may queue: SYNC, heartbeat, and an NMT start and an RPDO per drive.
pub const OUTBOX_CAPACITY: usize = 2 + 2 * super::MAX_DRIVES;

impl Default for Outbox {
    fn default() -> Self {
        Self {
            frames: [(CanFrame::default(), Sender::Host); OUTBOX_CAPACITY],
            len: 0,
            head: 0,
        }
    }
}

impl Outbox {
    /// Queue `f`; false (frame dropped) only if the outbox is full, which the capacity rules out
    /// for one cycle of at most [`super::MAX_DRIVES`] drives.
    pub fn push(&mut self, f: CanFrame, from: Sender) -> bool {
        if self.head + self.len >= OUTBOX_CAPACITY {
            if self.head == 0 {
                return false;
            }
            self.frames.copy_within(self.head..self.head + self.len, 0);
            self.head = 0;
        }
        self.frames[self.head + self.len] = (f, from);
        self.len += 1;
        true
    }

    /// The oldest queued frame, removed.
    pub fn pop(&mut self) -> Option<(CanFrame, Sender)> {
        if self.len == 0 {
            return None;
        }
        let f = self.frames[self.head];
        self.head += 1;
        self.len -= 1;
        if self.len == 0 {
            self.head = 0;
        }
        Some(f)
    }

    /// Frames queued.
    pub fn len(&self) -> usize {
        self.len
    }

    /// Nothing queued?
    pub fn is_empty(&self) -> bool {
        self.len == 0
    }
}

const CW_DISABLE_VOLTAGE: u16 = 0x0000;
const CW_QUICK_STOP: u16 = 0x0002;
const CW_ENABLE_OPERATION: u16 = 0x000F;

fn is_fault_state(s: Option<Cia402State>) -> bool {
    matches!(
        s,
        Some(Cia402State::Fault | Cia402State::FaultReactionActive)
    )
}

/// The TPDO window of the current cycle.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Window {
    /// Between cycles: a TPDO1 now is stale.
    Closed,
    /// Awaiting TPDO1 until `deadline`; `got` once one came (the newest is kept).
    Open { deadline: Duration, got: bool },
    /// The deadline passed without TPDO1 (closed at the end of the feedback phase).
    Expired,
}

/// The host side of one CiA 402 drive, sans I/O.
#[derive(Debug, Clone)]
pub struct DriveCore {
    pub(super) settings: DriveSettings,
    pub(super) info: DriveInfo,
    pub(super) sdo: SdoClient,
    pub(super) drive_hb: HeartbeatConsumer,
    tpdo_id: u16,
    tpdo2_id: u16,
    rpdo_id: u16,
    tpdo_map: PdoMapping,
    tpdo2_map: PdoMapping,
    rpdo_map: PdoMapping,
    pub(super) mode: HostMode,
    fault: Option<DriveFault>,
    new_fault: Option<DriveFault>,
    suppressed: u32,
    pub(super) bus_warnings: u32,
    missed: u32,
    /// Consecutive TPDO1s in CST Operation enabled whose statusword bit 12 said the target
    /// torque is ignored.
    ignored: u32,
    stale: u64,
    window: Window,
    tpdo: Option<CanFrame>,
    tpdo2: Option<CanFrame>,
    /// Consecutive cycles without TPDO2 (feedback on), and all of them since bring-up.
    feedback_missed: u32,
    feedback_misses: u64,
    feedback: Option<Feedback>,
    pub(super) statusword: u16,
    pub(super) state: Option<Cia402State>,
    last_cw: u16,
    last_torque: i16,
    cycles: u64,
    /// A fault reset found the drive Pre-operational or Stopped: NMT start goes out with the
    /// next SYNC.
    nmt_start_pending: bool,
    /// The drive sent a boot-up message since bring-up: its PDO mapping is gone.
    rebooted: bool,
    /// When its last heartbeat (or boot-up) arrived.
    last_heartbeat: Option<Duration>,
}

impl DriveCore {
    /// A core for the drive of `settings`, before bring-up (no info, power stage off).
    pub fn new(settings: DriveSettings) -> Self {
        let node = settings.node_id;
        Self {
            settings,
            info: DriveInfo {
                rated_torque: 0.0,
                counts_per_rev: 0,
                counts_per_rad: 0.0,
                position_objects: crate::canopen::position_units::PositionObjects {
                    resolution: crate::canopen::position_units::Ratio::new(0, 0),
                    gear: None,
                    feed: None,
                    si_position: None,
                },
                max_torque: None,
                supported_modes: 0,
                mode: crate::canopen::ModeOfOperation::CyclicSyncTorque,
                statusword: 0,
                homed: None,
            },
            sdo: SdoClient::new(node, settings.sdo_timeout),
            drive_hb: HeartbeatConsumer::new(node, settings.drive_heartbeat_timeout_ms()),
            tpdo_id: node.tpdo(1).expect("PDO 1 exists"),
            tpdo2_id: node.tpdo(2).expect("PDO 2 exists"),
            rpdo_id: node.rpdo(1).expect("PDO 1 exists"),
            tpdo_map: super::tpdo1_mapping(),
            tpdo2_map: super::tpdo2_mapping(),
            rpdo_map: super::rpdo1_mapping(),
            mode: HostMode::Disabled,
            fault: None,
            new_fault: None,
            suppressed: 0,
            bus_warnings: 0,
            missed: 0,
            ignored: 0,
            stale: 0,
            window: Window::Closed,
            tpdo: None,
            tpdo2: None,
            feedback_missed: 0,
            feedback_misses: 0,
            feedback: None,
            statusword: 0,
            state: None,
            last_cw: 0,
            last_torque: 0,
            cycles: 0,
            nmt_start_pending: false,
            rebooted: false,
            last_heartbeat: None,
        }
    }

    /// The settings in use.
    pub fn settings(&self) -> &DriveSettings {
        &self.settings
    }
    /// What the drive reported during bring-up.
    pub fn info(&self) -> &DriveInfo {
        &self.info
    }
    /// The host-side mode.
    pub fn mode(&self) -> HostMode {
        self.mode
    }
    /// The latched fault, if any.
    pub fn fault(&self) -> Option<DriveFault> {
        self.fault
    }
    /// The fault latched since the last call, once.
    pub fn take_new_fault(&mut self) -> Option<DriveFault> {
        self.new_fault.take()
    }
    /// Faults found while one was already latched (not reported separately).
    pub fn suppressed_faults(&self) -> u32 {
        self.suppressed
    }
    /// Non-fatal bus error events seen (error warning, error passive, overflows …).
    pub fn bus_warnings(&self) -> u32 {
        self.bus_warnings
    }
    /// TPDO1s (and TPDO2s) that arrived outside their window (answers to an earlier SYNC),
    /// dropped.
    pub fn stale_tpdos(&self) -> u64 {
        self.stale
    }
    /// Consecutive cycles up to the last one whose TPDO2 did not come (feedback on).
    pub fn feedback_missed(&self) -> u32 {
        self.feedback_missed
    }
    /// Cycles since bring-up whose TPDO2 did not come (feedback on; 0 with it off).
    pub fn feedback_misses(&self) -> u64 {
        self.feedback_misses
    }
    /// The last statusword received (bring-up's SDO read until the first TPDO1).
    pub fn statusword(&self) -> u16 {
        self.statusword
    }
    /// The CiA 402 state of the last statusword.
    pub fn state(&self) -> Option<Cia402State> {
        self.state
    }
    /// The controlword sent in the last RPDO1.
    pub fn last_controlword(&self) -> u16 {
        self.last_cw
    }
    /// The target torque sent in the last RPDO1, per mille.
    pub fn last_torque(&self) -> i16 {
        self.last_torque
    }
    /// Cycles begun since bring-up.
    pub fn cycles(&self) -> u64 {
        self.cycles
    }
    /// When the drive's last heartbeat (or boot-up) was received, on the caller's clock.
    pub fn last_heartbeat(&self) -> Option<Duration> {
        self.last_heartbeat
    }
    /// TPDO1's COB-ID.
    pub fn tpdo_id(&self) -> u16 {
        self.tpdo_id
    }
    /// TPDO2's COB-ID (received only with [`DriveSettings::feedback`]).
    pub fn tpdo2_id(&self) -> u16 {
        self.tpdo2_id
    }
    /// RPDO1's COB-ID.
    pub fn rpdo_id(&self) -> u16 {
        self.rpdo_id
    }
    /// The COB-IDs this drive sends that the host must receive: TPDO1, EMCY, heartbeat, SDO,
    /// and TPDO2 with [`DriveSettings::feedback`].
    pub fn receive_ids(&self) -> Vec<u16> {
        let n = self.settings.node_id;
        let mut ids = vec![self.tpdo_id, n.emcy(), n.heartbeat(), n.sdo_tx()];
        if self.settings.feedback {
            ids.push(self.tpdo2_id);
        }
        ids
    }
    /// Is the TPDO window open and still without TPDO1, or without TPDO2 when feedback is on?
    pub fn awaiting(&self) -> bool {
        match self.window {
            Window::Open { got, .. } => !got || (self.settings.feedback && self.tpdo2.is_none()),
            _ => false,
        }
    }
    /// When the open window that still awaits a TPDO closes, if it is open.
    pub fn deadline(&self) -> Option<Duration> {
        match self.window {
            Window::Open { deadline, .. } if self.awaiting() => Some(deadline),
            _ => None,
        }
    }
    /// This cycle's feedback, once [`end_feedback`](Self::end_feedback) ran (`None` when the
    /// cycle found a fault instead).
    pub fn feedback(&self) -> Option<Feedback> {
        self.feedback
    }

    /// Start the cycle at `now` (the SYNC goes out with it, from the host): queue the NMT start a
    /// fault reset asked for, open the TPDO window until `now + tpdo_timeout`.
    pub fn begin_cycle(&mut self, now: Duration, out: &mut Outbox, me: usize) {
        self.cycles += 1;
        self.feedback = None;
        self.tpdo = None;
        self.tpdo2 = None;
        if self.rebooted && self.mode == HostMode::FaultReset {
            // Nothing the cycle can send brings back a mapping lost in a reboot.
            self.latch(DriveFault::NmtLeftOperational {
                state: NmtState::Initialising,
            });
        }
        if std::mem::take(&mut self.nmt_start_pending) {
            let node = self.settings.node_id;
            out.push(NmtCommand::Start.encode(Some(node)), Sender::Drive(me));
        }
        self.window = Window::Open {
            deadline: now + self.settings.tpdo_timeout,
            got: false,
        };
    }

    /// A frame received at `now`. Returns whether it was this drive's.
    pub fn on_frame(&mut self, f: &CanFrame, now: Duration) -> bool {
        if f.id == self.tpdo_id {
            match self.window {
                Window::Open { deadline, .. } => {
                    self.tpdo = Some(*f);
                    self.window = Window::Open {
                        deadline,
                        got: true,
                    };
                }
                Window::Closed | Window::Expired => self.stale += 1,
            }
            return true;
        }
        if self.settings.feedback && f.id == self.tpdo2_id {
            match self.window {
                Window::Open { .. } => self.tpdo2 = Some(*f),
                Window::Closed | Window::Expired => self.stale += 1,
            }
            return true;
        }
        let node = self.settings.node_id;
        if f.id == node.emcy() {
            if let Some((_, e)) = Emcy::decode(f) {
                if !e.is_reset() {
                    self.latch(DriveFault::Emcy(e));
                }
            }
            return true;
        }
        if f.id != node.heartbeat() {
            return false;
        }
        self.last_heartbeat = Some(now);
        match self.drive_hb.on_frame(f, now) {
            Some(HeartbeatEvent::BootUp(_)) => {
                self.rebooted = true;
                self.latch(DriveFault::NmtLeftOperational {
                    state: NmtState::Initialising,
                })
            }
            Some(HeartbeatEvent::StateChanged { to, .. }) if to != NmtState::Operational => {
                self.latch(DriveFault::NmtLeftOperational { state: to })
            }
            _ => {}
        }
        true
    }

    /// A bus error event: bus-off is every drive's fault; other events are counted.
    pub fn on_bus_error(&mut self, e: BusError) {
        if e.is_fatal() {
            self.latch(DriveFault::Bus(e));
        } else {
            self.bus_warnings = self.bus_warnings.wrapping_add(1);
        }
    }

    /// The interface failed (a send or a receive).
    pub fn on_io_failure(&mut self, e: IoFailure) {
        self.latch(DriveFault::Io(e));
    }

    /// At `now`: an open window still awaiting a TPDO whose deadline passed expires.
    pub fn expire(&mut self, now: Duration) {
        if let Some(d) = self.deadline() {
            if now >= d {
                self.window = Window::Expired;
            }
        }
    }

    /// Close the feedback phase at `now`: check the heartbeat, unpack the kept TPDO1 or count
    /// the miss. [`feedback`](Self::feedback) then tells what came.
    pub fn end_feedback(&mut self, now: Duration) {
        self.window = Window::Closed;
        if let Some(HeartbeatEvent::Timeout(_)) = self.drive_hb.poll(now) {
            self.latch(DriveFault::HeartbeatLost);
        }
        let reading = self.tpdo.take().and_then(|f| {
            let v = self.tpdo_map.unpack(&f).ok()?;
            Some((v[0] as u16, v[1] as u32 as i32))
        });
        let Some((statusword, position)) = reading else {
            self.missed = self.missed.saturating_add(1);
            if self.missed >= self.settings.tpdo_missing_limit.max(1) {
                self.latch(DriveFault::TpdoMissing {
                    cycles: self.missed,
                });
            }
            // TPDO1's miss is latched first; TPDO2's is counted all the same.
            let _ = self.end_tpdo2();
            self.feedback = Some(Feedback::Missed {
                consecutive: self.missed,
            });
            return;
        };
        self.missed = 0;
        let state = self.on_statusword(statusword);
        self.check_target_used(statusword, state);
        let actual = self.end_tpdo2();
        self.feedback = Some(Feedback::Fresh(Reading {
            statusword,
            position,
            state,
            actual,
        }));
    }

    /// The feedback phase's TPDO2 ([`DriveSettings::feedback`]): unpacked, or its miss counted
    /// (`tpdo_missing_limit` in a row latch [`DriveFault::FeedbackMissing`]). `None` with
    /// feedback off.
    fn end_tpdo2(&mut self) -> Option<Actual> {
        if !self.settings.feedback {
            return None;
        }
        let actual = self.tpdo2.take().and_then(|f| {
            let v = self.tpdo2_map.unpack(&f).ok()?;
            Some(Actual {
                velocity: v[0] as u32 as i32,
                torque: v[1] as u16 as i16,
            })
        });
        if actual.is_some() {
            self.feedback_missed = 0;
            return actual;
        }
        self.feedback_missed = self.feedback_missed.saturating_add(1);
        self.feedback_misses = self.feedback_misses.saturating_add(1);
        if self.feedback_missed >= self.settings.tpdo_missing_limit.max(1) {
            self.latch(DriveFault::FeedbackMissing {
                cycles: self.feedback_missed,
            });
        }
        None
    }

    /// Queue RPDO1: the controlword the host mode needs now and `torque_per_mille` (0x6071, per
    /// mille of the rated torque). The torque is sent only in [`HostMode::Running`]; every other
    /// mode sends 0. With a fault latched it sends torque 0 and Disable voltage.
    pub fn command(&mut self, torque_per_mille: i16, out: &mut Outbox, me: usize) {
        let (cw, torque) = if self.fault.is_some() {
            (CW_DISABLE_VOLTAGE, 0)
        } else {
            match self.mode {
                HostMode::Disabled => (CW_DISABLE_VOLTAGE, 0),
                HostMode::Enabling { .. } => {
                    (controlword_toward_enabled(self.statusword, self.last_cw), 0)
                }
                HostMode::Running => (CW_ENABLE_OPERATION, torque_per_mille),
                HostMode::QuickStopping => (CW_QUICK_STOP, 0),
                HostMode::FaultReset => match self.state {
                    Some(Cia402State::Fault) => {
                        (controlword_toward_enabled(self.statusword, self.last_cw), 0)
                    }
                    _ => (CW_DISABLE_VOLTAGE, 0),
                },
            }
        };
        self.rpdo(cw, torque, out, me);
    }

    /// Queue RPDO1 with exactly `cw` and `torque`.
    pub(super) fn rpdo(&mut self, cw: u16, torque: i16, out: &mut Outbox, me: usize) {
        let f = self
            .rpdo_map
            .pack(self.rpdo_id, &[u64::from(cw), torque as u16 as u64])
            .expect("RPDO1's mapping packs two values");
        self.last_cw = cw;
        self.last_torque = torque;
        out.push(f, Sender::Drive(me));
    }

    /// Ask for Operation enabled (through the enable sequence in the next cycles). Refused with
    /// the latched fault while one is latched: call [`fault_reset`](Self::fault_reset) first.
    pub fn enable(&mut self) -> Result<(), DriveFault> {
        if let Some(f) = self.fault {
            return Err(f);
        }
        if self.mode != HostMode::Running {
            self.mode = HostMode::Enabling {
                seen_healthy: false,
            };
        }
        Ok(())
    }

    /// Power stage off at once (Disable voltage): the drive coasts.
    pub fn disable(&mut self) {
        self.mode = HostMode::Disabled;
    }

    /// Quick stop: the drive brakes by its own quick-stop ramp, then disables.
    pub fn quick_stop(&mut self) {
        self.mode = match self.mode {
            HostMode::Running | HostMode::Enabling { .. } => HostMode::QuickStopping,
            _ => HostMode::Disabled,
        };
    }

    /// Clear the latched fault and send fault-reset edges until the drive leaves Fault; the mode
    /// then becomes [`HostMode::Disabled`]. A drive whose last heartbeat reported
    /// Pre-operational or Stopped (where a drive that lost the host's heartbeat goes, CiA 301
    /// 0x1029) is sent NMT start with the next cycle, so its PDOs run again; so is a drive whose
    /// NMT state is unknown (its heartbeat timed out and none came since, or it sends none):
    /// NMT start leaves an Operational node as it is (CiA 301), and waiting for a heartbeat
    /// that says Pre-operational would let the missing TPDOs fault the reset first. A drive
    /// that rebooted (boot-up seen) has lost its mapping: the next cycle latches
    /// [`DriveFault::NmtLeftOperational`] again.
    pub fn fault_reset(&mut self) {
        self.fault = None;
        self.new_fault = None;
        self.missed = 0;
        self.feedback_missed = 0;
        self.ignored = 0;
        self.mode = HostMode::FaultReset;
        self.nmt_start_pending = !self.rebooted
            && matches!(
                self.drive_hb.last_state(),
                None | Some(NmtState::PreOperational | NmtState::Stopped)
            );
    }

    /// Latch `f` (the first one wins); the host mode becomes Disabled.
    pub(super) fn latch(&mut self, f: DriveFault) {
        if self.fault.is_some() {
            self.suppressed = self.suppressed.wrapping_add(1);
            return;
        }
        self.fault = Some(f);
        self.new_fault = Some(f);
        self.mode = HostMode::Disabled;
    }

    /// CiA 402 cyclic synchronous torque: in Operation enabled, while the host runs the drive,
    /// statusword bit 12 clear says the drive ignores the target torque. `tpdo_missing_limit`
    /// such TPDO1s in a row latch [`DriveFault::TargetIgnored`]: for the loop a target that
    /// does not act is a missing exchange, so it tolerates as many cycles of it (a drive may
    /// also raise the bit only once it has taken its first target after enabling).
    fn check_target_used(&mut self, sw: u16, state: Cia402State) {
        let cst = self.info.mode == crate::canopen::ModeOfOperation::CyclicSyncTorque;
        if !(cst && self.mode == HostMode::Running && state == Cia402State::OperationEnabled) {
            self.ignored = 0;
            return;
        }
        if sw & crate::canopen::cia402::SW_TARGET_USED != 0 {
            self.ignored = 0;
            return;
        }
        self.ignored = self.ignored.saturating_add(1);
        if self.ignored >= self.settings.tpdo_missing_limit.max(1) {
            self.latch(DriveFault::TargetIgnored {
                cycles: self.ignored,
            });
        }
    }

    /// Track the drive's state and the host mode; find statusword faults.
    fn on_statusword(&mut self, sw: u16) -> Cia402State {
        let prev = self.state;
        let Some(state) = Cia402State::from_statusword(sw) else {
            self.statusword = sw;
            self.state = None;
            self.latch(DriveFault::StatusFault { statusword: sw });
            return Cia402State::NotReadyToSwitchOn;
        };
        self.statusword = sw;
        self.state = Some(state);
        let now_fault = is_fault_state(Some(state));
        let entered_fault = now_fault && !is_fault_state(prev) && prev.is_some();
        match self.mode {
            HostMode::Running if state != Cia402State::OperationEnabled => {
                self.latch(if now_fault {
                    DriveFault::StatusFault { statusword: sw }
                } else {
                    DriveFault::Disabled { state }
                });
            }
            HostMode::Running => {}
            HostMode::Enabling { seen_healthy } => {
                if now_fault && seen_healthy {
                    self.latch(DriveFault::StatusFault { statusword: sw });
                } else if state == Cia402State::OperationEnabled {
                    self.mode = HostMode::Running;
                } else if !now_fault {
                    self.mode = HostMode::Enabling { seen_healthy: true };
                }
            }
            HostMode::QuickStopping | HostMode::Disabled => {
                if entered_fault {
                    self.latch(DriveFault::StatusFault { statusword: sw });
                } else if self.mode == HostMode::QuickStopping
                    && !matches!(
                        state,
                        Cia402State::OperationEnabled | Cia402State::QuickStopActive
                    )
                {
                    self.mode = HostMode::Disabled;
                }
            }
            HostMode::FaultReset => {
                if !now_fault {
                    self.mode = HostMode::Disabled;
                }
            }
        }
        state
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::canopen::ControlCommand;

    #[test]
    fn controlwords_are_the_cia402_commands() {
        assert_eq!(
            CW_DISABLE_VOLTAGE,
            ControlCommand::DisableVoltage.controlword()
        );
        assert_eq!(CW_QUICK_STOP, ControlCommand::QuickStop.controlword());
        assert_eq!(
            CW_ENABLE_OPERATION,
            ControlCommand::EnableOperation.controlword()
        );
    }

    #[test]
    fn outbox_keeps_order_and_capacity() {
        let mut o = Outbox::default();
        for i in 0..OUTBOX_CAPACITY {
            assert!(o.push(CanFrame::new(i as u16, &[]).unwrap(), Sender::Drive(i)));
        }
        assert!(!o.push(CanFrame::default(), Sender::Host));
        assert_eq!(o.pop().map(|(f, s)| (f.id, s)), Some((0, Sender::Drive(0))));
        assert!(o.push(CanFrame::new(0x700, &[]).unwrap(), Sender::Host));
        let ids: Vec<u16> = std::iter::from_fn(|| o.pop()).map(|(f, _)| f.id).collect();
        assert_eq!(ids.len(), OUTBOX_CAPACITY);
        assert_eq!(ids[0], 1);
        assert_eq!(*ids.last().unwrap(), 0x700);
    }
}
