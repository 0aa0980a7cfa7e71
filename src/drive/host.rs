//! [`HostCore`]: the host's side of the bus for N drives, sans I/O — one SYNC producer, one host
//! heartbeat, a [`DriveCore`] per drive, and the frames to send.
//!
//! One cycle, driven by a pump ([`super::pump`]) or by a test that feeds it frames by hand:
//! 1. [`begin_cycle`](HostCore::begin_cycle)`(now)`: SYNC, the host heartbeat when due, each
//!    drive's pending NMT start; every drive's TPDO window opens (its own `tpdo_timeout`).
//! 2. Frames and bus events go in with [`on_frame`](HostCore::on_frame) and
//!    [`on_bus_error`](HostCore::on_bus_error), dispatched by COB-ID;
//!    [`poll`](HostCore::poll)`(now)` expires the windows whose deadline passed;
//!    [`next_deadline`](HostCore::next_deadline) tells how long a pump may wait;
//!    [`awaiting`](HostCore::awaiting) whether any drive still waits for its TPDO1 (or TPDO2).
//! 3. [`end_feedback`](HostCore::end_feedback)`(now)`: every drive's feedback is decided.
//! 4. [`command`](HostCore::command)`(i, torque)` for each drive queues its RPDO1.
//!
//! Frames leave through [`next_transmit`](HostCore::next_transmit); a send that fails is reported
//! back with [`on_send_failure`](HostCore::on_send_failure) and becomes the fault of the frame's
//! drive (every drive's for SYNC and heartbeat). Like [`DriveCore`] this never reads a clock,
//! never touches a bus, and allocates only in [`HostCore::new`].

use std::time::Duration;

use super::core::{Outbox, Sender};
use super::fault::IoFailure;
use super::{DriveCore, DriveFault, MAX_DRIVES};
use crate::bus::{BusError, IdFilter};
use crate::canopen::{CanFrame, HeartbeatProducer, NmtState, NodeId, SyncProducer};

/// The host side of one bus and its drives.
#[derive(Debug, Clone)]
pub struct HostCore {
    sync: SyncProducer,
    host_hb: HeartbeatProducer,
    drives: Vec<DriveCore>,
    out: Outbox,
    unclaimed: u64,
}

/// Why a set of drives cannot share one host core.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum HostError {
    /// No drive given.
    #[error("no drive")]
    NoDrive,
    /// More drives than one cycle's outbox holds.
    #[error("{0} drives, at most {MAX_DRIVES} on one host")]
    TooMany(usize),
    /// Two drives with one node ID.
    #[error("node ID {0} is given to two drives")]
    DuplicateNode(u8),
    /// A drive has the host's own node ID.
    #[error("drive node ID {0} is the host's node ID")]
    HostNode(u8),
}

impl HostCore {
    /// A host for `drives` (brought up, or fresh); `host_node_id` and `host_heartbeat_ms` name
    /// the host's heartbeat (every drive's 0x1016 watches it).
    pub fn new(
        drives: Vec<DriveCore>,
        host_node_id: NodeId,
        host_heartbeat_ms: u16,
    ) -> Result<Self, HostError> {
        if drives.is_empty() {
            return Err(HostError::NoDrive);
        }
        if drives.len() > MAX_DRIVES {
            return Err(HostError::TooMany(drives.len()));
        }
        for (i, d) in drives.iter().enumerate() {
            let n = d.settings().node_id;
            if n == host_node_id {
                return Err(HostError::HostNode(n.get()));
            }
            if drives[..i].iter().any(|o| o.settings().node_id == n) {
                return Err(HostError::DuplicateNode(n.get()));
            }
        }
        Ok(Self {
            sync: SyncProducer::new(Duration::ZERO, 0),
            host_hb: HeartbeatProducer::new(host_node_id, host_heartbeat_ms),
            drives,
            out: Outbox::default(),
            unclaimed: 0,
        })
    }

    /// The drives, in the order given.
    pub fn drives(&self) -> &[DriveCore] {
        &self.drives
    }

    /// Drive `i`.
    pub fn drive(&self, i: usize) -> &DriveCore {
        &self.drives[i]
    }

    /// Drive `i`, to enable, disable, reset.
    pub fn drive_mut(&mut self, i: usize) -> &mut DriveCore {
        &mut self.drives[i]
    }

    /// Give the drives back.
    pub fn into_drives(self) -> Vec<DriveCore> {
        self.drives
    }

    /// Frames received that no drive claimed (another node's traffic, SDO replies nobody waits
    /// for).
    pub fn unclaimed_frames(&self) -> u64 {
        self.unclaimed
    }

    /// The acceptance filters of all drives' frames (TPDO1, EMCY, heartbeat, SDO reply, TPDO2
    /// where feedback is on): one
    /// exact filter per frame for up to four drives, else one per function code (TPDO1, EMCY,
    /// heartbeat and SDO reply of any node; the frames of nodes that are not ours are then
    /// counted as unclaimed), so that any number of drives fits a controller's filter bank.
    pub fn filters(&self) -> Vec<IdFilter> {
        if self.drives.len() <= 4 {
            return self
                .drives
                .iter()
                .flat_map(|d| d.receive_ids())
                .map(IdFilter::exact)
                .collect();
        }
        // The function code is the top four bits of the 11-bit COB-ID (CiA 301); TPDO2's (0x280)
        // only when a drive maps it.
        let tpdo2 = self.drives.iter().any(|d| d.settings().feedback);
        [0x180, 0x080, 0x700, 0x580]
            .into_iter()
            .chain(tpdo2.then_some(0x280))
            .map(|id| IdFilter { id, mask: 0x780 })
            .collect()
    }

    /// Start a cycle at `now`: queue SYNC and the host heartbeat when due; open every drive's
    /// TPDO window.
    pub fn begin_cycle(&mut self, now: Duration) {
        for (i, d) in self.drives.iter_mut().enumerate() {
            d.begin_cycle(now, &mut self.out, i);
        }
        let sync = self.sync.next_frame();
        self.out.push(sync, Sender::Host);
        if let Some(hb) = self.host_hb.poll(now, NmtState::Operational) {
            self.out.push(hb, Sender::Host);
        }
    }

    /// Queue the host heartbeat if it is due at `now` (outside the cycle, e.g. while bringing
    /// up the other drives).
    pub fn heartbeat(&mut self, now: Duration) {
        if let Some(hb) = self.host_hb.poll(now, NmtState::Operational) {
            self.out.push(hb, Sender::Host);
        }
    }

    /// A frame received at `now`, to the drive it belongs to.
    pub fn on_frame(&mut self, f: &CanFrame, now: Duration) {
        if !self.drives.iter_mut().any(|d| d.on_frame(f, now)) {
            self.unclaimed += 1;
        }
    }

    /// A bus error event: each drive hears it (bus-off faults every drive).
    pub fn on_bus_error(&mut self, e: BusError) {
        for d in &mut self.drives {
            d.on_bus_error(e);
        }
    }

    /// The interface failed while receiving: every drive's fault.
    pub fn on_receive_failure(&mut self, e: IoFailure) {
        for d in &mut self.drives {
            d.on_io_failure(e);
        }
    }

    /// At `now`: expire the TPDO windows whose deadline passed.
    pub fn poll(&mut self, now: Duration) {
        for d in &mut self.drives {
            d.expire(now);
        }
    }

    /// The earliest deadline of a drive still awaiting its TPDO1 (or its TPDO2).
    pub fn next_deadline(&self) -> Option<Duration> {
        self.drives.iter().filter_map(DriveCore::deadline).min()
    }

    /// Does any drive still await its TPDO1 (or its TPDO2) in this cycle?
    pub fn awaiting(&self) -> bool {
        self.drives.iter().any(DriveCore::awaiting)
    }

    /// Close the feedback phase at `now` for every drive.
    pub fn end_feedback(&mut self, now: Duration) {
        for d in &mut self.drives {
            d.end_feedback(now);
        }
    }

    /// Queue drive `i`'s RPDO1 with `torque_per_mille` (see [`DriveCore::command`]).
    pub fn command(&mut self, i: usize, torque_per_mille: i16) {
        self.drives[i].command(torque_per_mille, &mut self.out, i);
    }

    /// Queue drive `i`'s RPDO1 with exactly `cw` and `torque` (the safe stop's Disable voltage).
    pub fn command_raw(&mut self, i: usize, cw: u16, torque: i16) {
        self.drives[i].rpdo(cw, torque, &mut self.out, i);
    }

    /// The next frame to send, oldest first.
    pub fn next_transmit(&mut self) -> Option<(CanFrame, Sender)> {
        self.out.pop()
    }

    /// The send of a frame from `from` failed.
    pub fn on_send_failure(&mut self, from: Sender, e: IoFailure) {
        match from {
            Sender::Host => {
                for d in &mut self.drives {
                    d.on_io_failure(e);
                }
            }
            Sender::Drive(i) => {
                if let Some(d) = self.drives.get_mut(i) {
                    d.on_io_failure(e);
                }
            }
        }
    }

    /// The fault newly latched on drive `i`, once.
    pub fn take_new_fault(&mut self, i: usize) -> Option<DriveFault> {
        self.drives[i].take_new_fault()
    }
}
