//! A small scripted CiA 402 slave for the drive driver's tests, built from the crate's slave-side
//! CANopen pieces (NMT, SDO server, PDO configs, CiA 402 device, heartbeat). Its "physics" is a
//! counter: the position it reports is the number of SYNCs it has answered, so a lost or
//! duplicated TPDO shows as a gap. Knobs (atomics) script faults.

use std::sync::atomic::{AtomicBool, AtomicU32, Ordering};
use std::sync::Arc;
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use fracaxis::bus::memory::MemoryEndpoint;
use fracaxis::bus::{BusEvent, CanBus};
use fracaxis::canopen::emcy;
use fracaxis::canopen::pdo::{PdoConfig, COB_ID_INVALID};
use fracaxis::canopen::{
    CanFrame, Cia402Device, Emcy, HeartbeatConsumer, HeartbeatEvent, HeartbeatProducer,
    ModeOfOperation, NmtSlave, NmtState, NmtTransition, NodeId, ObjectDictionary, PdoMapping,
    SdoAbort, SdoServer, TransmissionType,
};

/// Knobs shared with the test.
#[derive(Debug, Default)]
pub struct Knobs {
    pub stop: AtomicBool,
    /// Never send boot-up or heartbeats.
    pub silent: AtomicBool,
    /// Stop the heartbeat producer.
    pub mute_heartbeat: AtomicBool,
    /// Abort reads of 0x6502 with "object does not exist".
    pub abort_6502: AtomicBool,
    /// Support only profile torque (no CST).
    pub no_cst: AtomicBool,
    /// Enter Fault now (and send EMCY 0x2310 if `emcy_on_fault`).
    pub fault: AtomicBool,
    pub emcy_on_fault: AtomicBool,
    /// Skip answering this many SYNCs.
    pub drop_tpdos: AtomicU32,
    /// SYNCs answered.
    pub answered: AtomicU32,
    /// Last target torque received (as u16 bits).
    pub torque: AtomicU32,
    /// Report 0x1000 = 0x0000_0191: a CiA 401 I/O module, not a drive.
    pub not_a_drive: AtomicBool,
    /// SDO writes the node accepted or refused (every download request).
    pub writes: AtomicU32,
    /// Clear statusword bit 12 ("target torque ignored") in cyclic synchronous torque; by
    /// default the node sets it while Operation enabled, as CiA 402 says.
    pub ignore_target: AtomicBool,
    /// Have no TPDO2 (0x1801, 0x1A01 do not exist): a drive that cannot map the feedback.
    pub no_tpdo2: AtomicBool,
    /// Skip sending this many TPDO2s (TPDO1 still goes).
    pub drop_tpdo2: AtomicU32,
}

struct Od {
    hb_ms: u16,
    consumer: u32,
    rpdo: PdoConfig,
    tpdo: PdoConfig,
    /// TPDO2, mappable with 0x606C (velocity = 10 × the position, counts/s) and 0x6077 (the last
    /// target torque, per mille).
    tpdo2: PdoConfig,
    dev: Cia402Device,
    knobs: Arc<Knobs>,
}

fn put(buf: &mut [u8], v: &[u8]) -> Result<usize, SdoAbort> {
    buf[..v.len()].copy_from_slice(v);
    Ok(v.len())
}

impl ObjectDictionary for Od {
    fn read(&self, index: u16, sub: u8, buf: &mut [u8]) -> Result<usize, SdoAbort> {
        match (index, sub) {
            (0x1017, 0) => put(buf, &self.hb_ms.to_le_bytes()),
            (0x1016, 1) => put(buf, &self.consumer.to_le_bytes()),
            (0x1400, s) => self.rpdo.read_comm(s, buf),
            (0x1600, s) => self.rpdo.read_mapping(s, buf),
            (0x1800, s) => self.tpdo.read_comm(s, buf),
            (0x1A00, s) => self.tpdo.read_mapping(s, buf),
            (0x1801 | 0x1A01, _) if self.knobs.no_tpdo2.load(Ordering::SeqCst) => {
                Err(SdoAbort::ObjectDoesNotExist)
            }
            (0x1801, s) => self.tpdo2.read_comm(s, buf),
            (0x1A01, s) => self.tpdo2.read_mapping(s, buf),
            (0x6041, 0) => put(buf, &self.dev.statusword().to_le_bytes()),
            (0x6060, 0) => put(buf, &[self.dev.mode_of_operation() as u8]),
            (0x6061, 0) => put(buf, &[self.dev.mode_of_operation_display() as u8]),
            // A CiA 402 servo drive (profile 402, type bits 0x0002), vendor 0x0000_00AB, product 7.
            (0x1000, 0) if self.knobs.not_a_drive.load(Ordering::SeqCst) => {
                put(buf, &0x0000_0191u32.to_le_bytes())
            }
            (0x1000, 0) => put(buf, &0x0002_0192u32.to_le_bytes()),
            (0x1018, 1) => put(buf, &0xABu32.to_le_bytes()),
            (0x1018, 2) => put(buf, &7u32.to_le_bytes()),
            (0x6076, 0) => put(buf, &2500u32.to_le_bytes()),
            (0x608F, 1) => put(buf, &(4u32 << 20).to_le_bytes()),
            (0x608F, 2) => put(buf, &4u32.to_le_bytes()),
            (0x6502, 0) if self.knobs.abort_6502.load(Ordering::SeqCst) => {
                Err(SdoAbort::ObjectDoesNotExist)
            }
            (0x6502, 0) => put(buf, &self.dev.supported_modes().to_le_bytes()),
            _ => Err(SdoAbort::ObjectDoesNotExist),
        }
    }

    fn write(&mut self, index: u16, sub: u8, data: &[u8]) -> Result<(), SdoAbort> {
        self.knobs.writes.fetch_add(1, Ordering::SeqCst);
        let u16v = || {
            data.try_into()
                .map(u16::from_le_bytes)
                .map_err(|_| SdoAbort::LengthMismatch)
        };
        let u32v = || {
            data.try_into()
                .map(u32::from_le_bytes)
                .map_err(|_| SdoAbort::LengthMismatch)
        };
        match (index, sub) {
            (0x1017, 0) => self.hb_ms = u16v()?,
            (0x1016, 1) => self.consumer = u32v()?,
            (0x1400, s) => self.rpdo.write_comm(s, data)?,
            (0x1600, s) => self.rpdo.write_mapping(s, data, |_| Ok(()))?,
            (0x1800, s) => self.tpdo.write_comm(s, data)?,
            (0x1A00, s) => self.tpdo.write_mapping(s, data, |_| Ok(()))?,
            (0x1801 | 0x1A01, _) if self.knobs.no_tpdo2.load(Ordering::SeqCst) => {
                return Err(SdoAbort::ObjectDoesNotExist)
            }
            (0x1801, s) => self.tpdo2.write_comm(s, data)?,
            (0x1A01, s) => self.tpdo2.write_mapping(s, data, |_| Ok(()))?,
            (0x6060, 0) => self
                .dev
                .set_mode_of_operation(*data.first().ok_or(SdoAbort::LengthMismatch)? as i8)?,
            _ => return Err(SdoAbort::ObjectDoesNotExist),
        }
        Ok(())
    }
}

fn pdos(node: NodeId) -> (PdoConfig, PdoConfig, PdoConfig) {
    let empty = PdoMapping::new(&[]).unwrap();
    (
        PdoConfig::new(
            u32::from(node.rpdo(1).unwrap()) | COB_ID_INVALID,
            TransmissionType::EventProfile,
            empty,
        ),
        PdoConfig::new(
            u32::from(node.tpdo(1).unwrap()) | COB_ID_INVALID,
            TransmissionType::EventProfile,
            empty,
        ),
        PdoConfig::new(
            u32::from(node.tpdo(2).unwrap()) | COB_ID_INVALID,
            TransmissionType::EventProfile,
            empty,
        ),
    )
}

/// Run the fake slave `node` on `bus` in a thread until `knobs.stop`.
pub fn spawn(mut bus: MemoryEndpoint, node: NodeId, knobs: Arc<Knobs>) -> JoinHandle<()> {
    std::thread::spawn(move || {
        let origin = Instant::now();
        let modes = if knobs.no_cst.load(Ordering::SeqCst) {
            ModeOfOperation::supported_mask(&[ModeOfOperation::ProfileTorque])
        } else {
            ModeOfOperation::supported_mask(&[
                ModeOfOperation::ProfileTorque,
                ModeOfOperation::CyclicSyncTorque,
            ])
        };
        let (rpdo, tpdo, tpdo2) = pdos(node);
        let mut od = Od {
            hb_ms: 0,
            consumer: 0,
            rpdo,
            tpdo,
            tpdo2,
            dev: Cia402Device::new(modes),
            knobs: knobs.clone(),
        };
        od.dev.finish_init();
        let mut nmt = NmtSlave::new(node);
        let mut sdo = SdoServer::new(node);
        let mut hb = HeartbeatProducer::new(node, 0);
        let mut host = HeartbeatConsumer::from_1016(0);
        let mut position: i32 = 0;
        let silent = knobs.silent.load(Ordering::SeqCst);
        if !silent {
            let f = nmt.boot();
            bus.send(&f).unwrap();
        }
        while !knobs.stop.load(Ordering::SeqCst) {
            let now = origin.elapsed();
            if knobs.fault.swap(false, Ordering::SeqCst) {
                od.dev.inject_fault();
                od.dev.complete_fault_reaction();
                if knobs.emcy_on_fault.load(Ordering::SeqCst) {
                    bus.send(
                        &Emcy::new(
                            emcy::CODE_OVERCURRENT,
                            emcy::REG_GENERIC | emcy::REG_CURRENT,
                        )
                        .encode(node),
                    )
                    .unwrap();
                }
            }
            if !silent && !knobs.mute_heartbeat.load(Ordering::SeqCst) {
                if let Some(f) = hb.poll(now, nmt.state()) {
                    bus.send(&f).unwrap();
                }
            }
            if let Some(HeartbeatEvent::Timeout(_)) = host.poll(now) {
                od.dev.inject_fault();
                od.dev.complete_fault_reaction();
                bus.send(
                    &Emcy::new(
                        emcy::CODE_HEARTBEAT,
                        emcy::REG_GENERIC | emcy::REG_COMMUNICATION,
                    )
                    .encode(node),
                )
                .unwrap();
            }
            let Some(BusEvent::Frame(f)) = bus.recv(Duration::from_millis(1)).unwrap() else {
                continue;
            };
            if silent {
                continue;
            }
            if f.id == 0 {
                if let Some(NmtTransition::ResetCommunication | NmtTransition::ResetNode) =
                    nmt.on_frame(&f)
                {
                    let (r, t, t2) = pdos(node);
                    od.rpdo = r;
                    od.tpdo = t;
                    od.tpdo2 = t2;
                    od.hb_ms = 0;
                    od.consumer = 0;
                    hb.set_period_ms(0);
                    host = HeartbeatConsumer::from_1016(0);
                    let b = nmt.boot();
                    bus.send(&b).unwrap();
                }
                continue;
            }
            if f.id == node.sdo_rx() {
                if let Some(r) = sdo.on_frame(&f, &mut od) {
                    bus.send(&r).unwrap();
                }
                if od.hb_ms != hb.period_ms() {
                    hb.set_period_ms(od.hb_ms);
                }
                if od.consumer != host.to_1016() {
                    host = HeartbeatConsumer::from_1016(od.consumer);
                }
                continue;
            }
            if nmt.state() != NmtState::Operational {
                continue;
            }
            if f.id == 0x080 && od.tpdo.enabled() {
                if knobs.drop_tpdos.load(Ordering::SeqCst) > 0 {
                    knobs.drop_tpdos.fetch_sub(1, Ordering::SeqCst);
                    continue;
                }
                // The quick-stop "ramp" takes one SYNC.
                od.dev.complete_quick_stop();
                position = position.wrapping_add(1);
                knobs.answered.fetch_add(1, Ordering::SeqCst);
                // Bit 12 in CST: the target torque is used while Operation enabled.
                let used = od.dev.torque_enabled()
                    && od.dev.mode_of_operation_display()
                        == ModeOfOperation::CyclicSyncTorque.code()
                    && !knobs.ignore_target.load(Ordering::SeqCst);
                od.dev
                    .set_flag(fracaxis::canopen::cia402::SW_TARGET_USED, used);
                let sw = od.dev.statusword();
                let v = [u64::from(sw), position as u32 as u64];
                let t = od.tpdo.mapping().pack(od.tpdo.can_id(), &v).unwrap();
                bus.send(&t).unwrap();
                if od.tpdo2.enabled() {
                    if knobs.drop_tpdo2.load(Ordering::SeqCst) > 0 {
                        knobs.drop_tpdo2.fetch_sub(1, Ordering::SeqCst);
                        continue;
                    }
                    let torque = knobs.torque.load(Ordering::SeqCst) as u16;
                    let v = [position.wrapping_mul(10) as u32 as u64, u64::from(torque)];
                    let t = od.tpdo2.mapping().pack(od.tpdo2.can_id(), &v).unwrap();
                    bus.send(&t).unwrap();
                }
            } else if od.rpdo.enabled() && f.id == od.rpdo.can_id() {
                let p = f.payload();
                if p.len() >= 4 {
                    od.dev.on_controlword(u16::from_le_bytes([p[0], p[1]]));
                    knobs.torque.store(
                        u32::from(u16::from_le_bytes([p[2], p[3]])),
                        Ordering::SeqCst,
                    );
                }
            } else {
                host.on_frame(&f, now);
            }
        }
    })
}

#[allow(dead_code)]
pub fn frame(id: u16, data: &[u8]) -> CanFrame {
    CanFrame::new(id, data).unwrap()
}
