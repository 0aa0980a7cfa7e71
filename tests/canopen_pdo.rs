//! PDO: mapping encoding, pack/unpack against hand-computed bytes, the remapping sequence, and
//! that sequence applied by SDO to a slave whose PdoConfig enforces the CiA 301 rules.

use std::time::Duration;

use fracaxis::canopen::pdo::{self, PdoConfig, PdoError, SdoWrite};
use fracaxis::canopen::*;

const NODE: u8 = 3;

fn node() -> NodeId {
    NodeId::new(NODE).unwrap()
}

#[test]
fn mapping_entries_encode_as_cia301() {
    // 0x6041:00, 16 bits → 0x60410010; 0x6064:00, 32 bits → 0x60640020.
    assert_eq!(MapEntry::new(0x6041, 0, 16).to_u32(), 0x6041_0010);
    assert_eq!(MapEntry::new(0x6064, 0, 32).to_u32(), 0x6064_0020);
    assert_eq!(
        MapEntry::from_u32(0x6071_0010),
        MapEntry::new(0x6071, 0, 16)
    );
    assert_eq!(MapEntry::from_u32(0x2000_0508), MapEntry::new(0x2000, 5, 8));
}

#[test]
fn pack_unpack_bytes() {
    let m = PdoMapping::new(&[MapEntry::new(0x6041, 0, 16), MapEntry::new(0x6064, 0, 32)]).unwrap();
    assert_eq!(m.byte_len(), 6);
    let pos: i32 = -123_456; // 0xFFFE1DC0
    let f = m.pack(0x183, &[0x0237, pos as i64 as u64]).unwrap();
    assert_eq!(f.id, 0x183);
    assert_eq!(f.payload(), &[0x37, 0x02, 0xC0, 0x1D, 0xFE, 0xFF]);
    let v = m.unpack(&f).unwrap();
    assert_eq!(v[0], 0x0237);
    assert_eq!(pdo::sign_extend(v[1], 32), -123_456);
    // Sub-byte entries: 4 + 4 + 8 bits, LSB first.
    let m = PdoMapping::new(&[
        MapEntry::new(0x2000, 1, 4),
        MapEntry::new(0x2000, 2, 4),
        MapEntry::new(0x2000, 3, 8),
    ])
    .unwrap();
    let f = m.pack(0x203, &[0xA, 0x5, 0xFF1]).unwrap(); // 0xFF1 truncated to 0xF1
    assert_eq!(f.payload(), &[0x5A, 0xF1]);
    assert_eq!(m.unpack(&f).unwrap()[..3], [0xA, 0x5, 0xF1]);
    assert_eq!(pdo::sign_extend(0xA, 4), -6);
    // Errors.
    assert_eq!(
        m.pack(0x203, &[1]),
        Err(PdoError::ValueCount {
            expected: 3,
            got: 1
        })
    );
    assert_eq!(
        m.unpack(&CanFrame::new(0x203, &[1]).unwrap()),
        Err(PdoError::FrameTooShort { need: 2, got: 1 })
    );
    assert_eq!(
        PdoMapping::new(&[MapEntry::new(0x6064, 0, 32); 3]),
        Err(PdoError::TooLong(96))
    );
    assert_eq!(
        PdoMapping::new(&[MapEntry::new(1, 0, 8); 9]),
        Err(PdoError::TooManyEntries(9))
    );
    assert_eq!(
        PdoMapping::new(&[MapEntry::new(1, 0, 0)]),
        Err(PdoError::ZeroLength(0))
    );
    let full = PdoMapping::new(&[MapEntry::new(0x2000, 0, 64)]).unwrap();
    let f = full.pack(0x183, &[u64::MAX - 1]).unwrap();
    assert_eq!(full.unpack(&f).unwrap()[0], u64::MAX - 1);
}

#[test]
fn remap_sequence_is_in_standard_order() {
    let m = PdoMapping::new(&[MapEntry::new(0x6040, 0, 16), MapEntry::new(0x6071, 0, 16)]).unwrap();
    let seq = pdo::remap_sequence(
        PdoDirection::Rpdo,
        1,
        0x203,
        TransmissionType::SyncEvery(1),
        &m,
    )
    .unwrap();
    let got: Vec<(u16, u8, Vec<u8>)> = seq
        .as_slice()
        .iter()
        .map(|w: &SdoWrite| (w.index, w.sub, w.data().to_vec()))
        .collect();
    let expect: Vec<(u16, u8, Vec<u8>)> = vec![
        (0x1400, 1, vec![0x03, 0x02, 0x00, 0x80]), // disable: bit 31
        (0x1400, 2, vec![1]),                      // every SYNC
        (0x1600, 0, vec![0]),                      // count 0
        (0x1600, 1, vec![0x10, 0x00, 0x40, 0x60]), // 0x60400010
        (0x1600, 2, vec![0x10, 0x00, 0x71, 0x60]), // 0x60710010
        (0x1600, 0, vec![2]),                      // count
        (0x1400, 1, vec![0x03, 0x02, 0x00, 0x00]), // enable
    ];
    assert_eq!(got, expect);
    let t = pdo::remap_sequence(
        PdoDirection::Tpdo,
        4,
        0x483 | pdo::COB_ID_NO_RTR,
        TransmissionType::EventProfile,
        &m,
    )
    .unwrap();
    assert_eq!(t.as_slice()[0].index, 0x1803);
    assert_eq!(t.as_slice()[0].data(), &0xC000_0483u32.to_le_bytes());
    assert_eq!(t.as_slice()[1].data(), &[255]);
    assert_eq!(t.as_slice()[2].index, 0x1A03);
    assert_eq!(
        pdo::remap_sequence(
            PdoDirection::Tpdo,
            5,
            0x183,
            TransmissionType::SyncEvery(1),
            &m
        )
        .err(),
        Some(PdoError::PdoNumber(5))
    );
    assert_eq!(
        pdo::remap_sequence(
            PdoDirection::Tpdo,
            1,
            0x8000_0183,
            TransmissionType::SyncEvery(1),
            &m
        )
        .err(),
        Some(PdoError::CobId(0x8000_0183))
    );
    let full = PdoMapping::new(&[MapEntry::new(0x2000, 0, 8); 8]).unwrap();
    assert_eq!(
        pdo::remap_sequence(
            PdoDirection::Rpdo,
            2,
            0x303,
            TransmissionType::SyncAcyclic,
            &full
        )
        .unwrap()
        .as_slice()
        .len(),
        13
    );
}

#[test]
fn transmission_types() {
    for (c, t) in [
        (0u8, TransmissionType::SyncAcyclic),
        (1, TransmissionType::SyncEvery(1)),
        (240, TransmissionType::SyncEvery(240)),
        (252, TransmissionType::SyncRtr),
        (253, TransmissionType::EventRtr),
        (254, TransmissionType::EventManufacturer),
        (255, TransmissionType::EventProfile),
    ] {
        assert_eq!(TransmissionType::from_code(c), Some(t));
        assert_eq!(t.code(), c);
    }
    assert_eq!(TransmissionType::from_code(241), None);
    assert!(TransmissionType::SyncEvery(1).is_synchronous());
    assert!(!TransmissionType::EventProfile.is_synchronous());
    let fired: Vec<u32> = (1..=9)
        .filter(|&k| TransmissionType::SyncEvery(3).fires_on_sync(k))
        .collect();
    assert_eq!(fired, [3, 6, 9]);
    assert!((1..=5).all(|k| TransmissionType::SyncEvery(1).fires_on_sync(k)));
    assert!(!TransmissionType::EventManufacturer.fires_on_sync(1));
}

/// A slave with RPDO1 and the objects it may map (0x6040 u16, 0x6071 i16; 0x1000 is not
/// mappable).
struct Slave {
    dict: Dictionary,
    rpdo1: PdoConfig,
}

impl Slave {
    fn new() -> Self {
        let mut dict = Dictionary::new();
        dict.insert_value(0x6040, 0, Access::Rw, Kind::U16, 0);
        dict.insert_value(0x6071, 0, Access::Rw, Kind::I16, 0);
        dict.insert_value(0x1000, 0, Access::Ro, Kind::U32, 0x0002_0192);
        let m = PdoMapping::new(&[MapEntry::new(0x6040, 0, 16)]).unwrap();
        Self {
            dict,
            rpdo1: PdoConfig::new(
                u32::from(node().rpdo(1).unwrap()),
                TransmissionType::EventProfile,
                m,
            ),
        }
    }
}

fn mappable(e: MapEntry) -> Result<(), SdoAbort> {
    match (e.index, e.sub, e.bits) {
        (0x6040, 0, 16) | (0x6071, 0, 16) => Ok(()),
        (0x6040 | 0x6071, 0, _) => Err(SdoAbort::LengthMismatch),
        (0x1000, 0, _) => Err(SdoAbort::NotMappable),
        _ => Err(SdoAbort::ObjectDoesNotExist),
    }
}

impl ObjectDictionary for Slave {
    fn read(&self, index: u16, sub: u8, buf: &mut [u8]) -> Result<usize, SdoAbort> {
        match index {
            0x1400 => self.rpdo1.read_comm(sub, buf),
            0x1600 => self.rpdo1.read_mapping(sub, buf),
            _ => self.dict.read(index, sub, buf),
        }
    }
    fn write(&mut self, index: u16, sub: u8, data: &[u8]) -> Result<(), SdoAbort> {
        match index {
            0x1400 => self.rpdo1.write_comm(sub, data),
            0x1600 => self.rpdo1.write_mapping(sub, data, mappable),
            _ => self.dict.write(index, sub, data),
        }
    }
}

fn sdo_write(
    c: &mut SdoClient,
    s: &mut SdoServer,
    od: &mut Slave,
    index: u16,
    sub: u8,
    data: &[u8],
) -> Result<(), SdoAbort> {
    let t = Duration::ZERO;
    let mut f = c.start_download(index, sub, data, t).unwrap();
    loop {
        let r = s.on_frame(&f, od).unwrap();
        let step = c.on_frame(&r, t);
        match step.outcome {
            Some(SdoOutcome::Downloaded { .. }) => return Ok(()),
            Some(SdoOutcome::Aborted { abort, .. }) => return Err(abort),
            Some(o) => panic!("{o:?}"),
            None => f = step.send.unwrap(),
        }
    }
}

#[test]
fn remap_applied_over_sdo_to_a_slave() {
    let mut slave = Slave::new();
    let mut c = SdoClient::new(node(), Duration::from_millis(100));
    let mut s = SdoServer::new(node());
    let m = PdoMapping::new(&[MapEntry::new(0x6040, 0, 16), MapEntry::new(0x6071, 0, 16)]).unwrap();

    // Out of order: the mapping cannot change while the PDO is valid …
    assert_eq!(
        sdo_write(&mut c, &mut s, &mut slave, 0x1600, 0, &[0]),
        Err(SdoAbort::UnsupportedAccess)
    );
    // … nor can a valid PDO's identifier.
    assert_eq!(
        sdo_write(
            &mut c,
            &mut s,
            &mut slave,
            0x1400,
            1,
            &0x303u32.to_le_bytes()
        ),
        Err(SdoAbort::ValueRange)
    );

    let seq = pdo::remap_sequence(
        PdoDirection::Rpdo,
        1,
        0x203,
        TransmissionType::SyncEvery(1),
        &m,
    )
    .unwrap();
    for w in seq.as_slice() {
        sdo_write(&mut c, &mut s, &mut slave, w.index, w.sub, w.data()).unwrap();
    }
    assert!(slave.rpdo1.enabled());
    assert_eq!(slave.rpdo1.can_id(), 0x203);
    assert_eq!(slave.rpdo1.transmission(), 1);
    assert_eq!(slave.rpdo1.mapping(), &m);
    assert_eq!(PdoMapping::from_od(&slave, 0x1600), Ok(m));

    // The host packs an RPDO; the slave unpacks it into its objects.
    let f = m.pack(0x203, &[0x000F, (-250i16) as i64 as u64]).unwrap();
    let map = *slave.rpdo1.mapping();
    map.unpack_into_od(&f, &mut slave).unwrap();
    assert_eq!(slave.dict.read_u16(0x6040, 0), Ok(0x000F));
    assert_eq!(slave.dict.read_u16(0x6071, 0), Ok((-250i16) as u16));
    // And packs a TPDO from its objects.
    let back = map.pack_from_od(0x183, &slave).unwrap();
    assert_eq!(back.payload(), f.payload());

    // Mapping rules while disabled.
    let disable = (0x203u32 | pdo::COB_ID_INVALID).to_le_bytes();
    sdo_write(&mut c, &mut s, &mut slave, 0x1400, 1, &disable).unwrap();
    // Entries only while the count is 0.
    assert_eq!(
        sdo_write(
            &mut c,
            &mut s,
            &mut slave,
            0x1600,
            1,
            &0x6040_0010u32.to_le_bytes()
        ),
        Err(SdoAbort::UnsupportedAccess)
    );
    sdo_write(&mut c, &mut s, &mut slave, 0x1600, 0, &[0]).unwrap();
    assert_eq!(
        sdo_write(
            &mut c,
            &mut s,
            &mut slave,
            0x1600,
            1,
            &0x1000_0020u32.to_le_bytes()
        ),
        Err(SdoAbort::NotMappable)
    );
    assert_eq!(
        sdo_write(
            &mut c,
            &mut s,
            &mut slave,
            0x1600,
            1,
            &0x5555_0010u32.to_le_bytes()
        ),
        Err(SdoAbort::ObjectDoesNotExist)
    );
    assert_eq!(
        sdo_write(
            &mut c,
            &mut s,
            &mut slave,
            0x1600,
            9,
            &0x6040_0010u32.to_le_bytes()
        ),
        Err(SdoAbort::SubindexDoesNotExist)
    );
    assert_eq!(
        sdo_write(&mut c, &mut s, &mut slave, 0x1600, 0, &[9]),
        Err(SdoAbort::PdoLengthExceeded)
    );
    assert_eq!(
        sdo_write(&mut c, &mut s, &mut slave, 0x1400, 2, &[245]),
        Err(SdoAbort::ValueRange)
    );
    assert_eq!(
        sdo_write(
            &mut c,
            &mut s,
            &mut slave,
            0x1400,
            1,
            &0x2000_0203u32.to_le_bytes()
        ),
        Err(SdoAbort::ValueRange)
    );
}
