//! A sans-I/O subset of CANopen: CiA 301 (NMT, heartbeat, SDO, PDO, SYNC, EMCY) and the CiA 402
//! drive state machine, for both sides of the link — the host (fracaxis' drive driver) and a
//! slave (the virtual rotor).
//!
//! Every type here is a pure state machine or codec: frames ([`CanFrame`]) and the current
//! time (a [`std::time::Duration`] since any fixed origin, passed in as `now`) go in; frames
//! to send, events and timeouts come out. This module must never do I/O, read a clock, sleep,
//! spawn, log, or allocate on a per-frame path (the only allocations are in
//! [`od::Dictionary`] set-up and in text conversions). The bus lives in [`crate::bus`].
//!
//! Map of the module, one concept per file:
//! - [`frame`]: [`CanFrame`]; [`cobid`]: COB-IDs and [`NodeId`];
//! - [`nmt`]: NMT commands and the slave state machine; [`heartbeat`]: 0x1016/0x1017;
//! - [`sdo`] (abort codes, value buffer), [`sdo_client`], [`sdo_server`], [`od`] (the
//!   [`ObjectDictionary`] trait a slave implements);
//! - [`pdo`]: mappings, pack/unpack, transmission types, the remapping SDO sequence;
//! - [`sync`], [`emcy`]; [`cia402`]: drive states, controlword commands, modes of operation;
//! - [`commissioning`]: the values of 0x1006, 0x60C2, 0x607E and typed extra SDO writes;
//!   [`position_units`]: what a count of 0x6064 is, from 0x608F, 0x6091, 0x6092, 0x60A8.
//!
//! A host-side bring-up, in outline: send [`NmtCommand::EnterPreOperational`]; for each
//! parameter drive an [`SdoClient`] (`start_download` → send → `on_frame` … until an
//! [`SdoOutcome`]); remap PDOs with [`pdo::remap_sequence`]; send [`NmtCommand::Start`]; then
//! each cycle send SYNC ([`sync::SyncProducer`]), an RPDO packed with [`pdo::PdoMapping::pack`]
//! and read the TPDO with [`pdo::PdoMapping::unpack`], stepping the drive to Operation enabled
//! with [`cia402::controlword_toward_enabled`]. A slave answers with [`NmtSlave`],
//! [`SdoServer`] over its [`ObjectDictionary`], [`cia402::Cia402Device`] and
//! [`heartbeat::HeartbeatProducer`].

pub mod cia402;
pub mod cobid;
pub mod commissioning;
pub mod emcy;
pub mod frame;
pub mod heartbeat;
pub mod nmt;
pub mod objects;
pub mod od;
pub mod pdo;
pub mod position_units;
pub mod sdo;
pub mod sdo_client;
pub mod sdo_server;
pub mod sync;

pub use cia402::{Cia402Device, Cia402State, ControlCommand, ModeOfOperation};
pub use cobid::{CobKind, NodeId};
pub use emcy::Emcy;
pub use frame::{CanFrame, FrameError};
pub use heartbeat::{HeartbeatConsumer, HeartbeatEvent, HeartbeatProducer};
pub use nmt::{NmtCommand, NmtSlave, NmtState, NmtTransition};
pub use od::{Access, Dictionary, Kind, ObjectDictionary};
pub use pdo::{MapEntry, PdoDirection, PdoMapping, TransmissionType};
pub use sdo::{SdoAbort, SdoBytes, SDO_MAX_LEN};
pub use sdo_client::{AbortOrigin, SdoClient, SdoClientError, SdoOutcome, SdoStep};
pub use sdo_server::SdoServer;
pub use sync::{SyncConsumer, SyncProducer};
