//! PDOs: mapping entries, packing and unpacking of process data, transmission types, and the
//! SDO download sequence that remaps a PDO.
//!
//! Directions are named from the device's side, as in CiA 301: an RPDO is received by the
//! device (communication 0x1400+, mapping 0x1600+), a TPDO is transmitted by it (0x1800+,
//! 0x1A00+). A mapping entry is the u32 `index << 16 | sub << 8 | bit length`; mapped values
//! are packed little endian, least significant bit first, in entry order, at most 64 bits.
//!
//! [`remap_sequence`] gives the standard order: disable the PDO (COB-ID bit 31 set), write the
//! transmission type, set the mapping count to 0, write the entries, write the count, and
//! enable the PDO with its COB-ID. [`PdoConfig`] is the slave-side counterpart that enforces
//! that order on writes. No allocation anywhere in this file.

use super::cobid::NodeId;
use super::frame::CanFrame;
use super::od::ObjectDictionary;
use super::sdo::SdoAbort;

/// COB-ID bit 31: PDO does not exist / is not valid.
pub const COB_ID_INVALID: u32 = 0x8000_0000;
/// COB-ID bit 30: no RTR allowed on this PDO.
pub const COB_ID_NO_RTR: u32 = 0x4000_0000;
/// COB-ID bit 29: 29-bit identifier (not supported here).
pub const COB_ID_EXTENDED: u32 = 0x2000_0000;
/// The most entries a mapping holds.
pub const MAX_ENTRIES: usize = 8;

/// Errors of PDO helpers that are not SDO aborts.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
pub enum PdoError {
    /// More than eight mapping entries.
    #[error("a PDO maps at most 8 objects, {0} given")]
    TooManyEntries(usize),
    /// Mapped objects exceed 64 bits.
    #[error("mapped objects take {0} bits, more than the 64 of a CAN frame")]
    TooLong(u32),
    /// An entry with bit length 0.
    #[error("mapping entry {0} has bit length 0")]
    ZeroLength(usize),
    /// `pack` got a different number of values than the mapping has entries.
    #[error("mapping has {expected} entries, {got} values given")]
    ValueCount {
        /// Entries in the mapping.
        expected: usize,
        /// Values given.
        got: usize,
    },
    /// A received frame is shorter than the mapping.
    #[error("PDO frame of {got} bytes, mapping needs {need}")]
    FrameTooShort {
        /// Bytes the mapping needs.
        need: usize,
        /// Bytes received.
        got: usize,
    },
    /// PDO number outside 1..=4 (this subset's range; CiA 301 allows up to 512).
    #[error("PDO number {0} outside 1..=4")]
    PdoNumber(u8),
    /// A COB-ID with bit 31 or bit 29 set, or an identifier above 0x7FF.
    #[error("COB-ID {0:#010x} is not a valid 11-bit PDO COB-ID")]
    CobId(u32),
}

/// One mapped object.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct MapEntry {
    /// Index of the mapped object.
    pub index: u16,
    /// Sub-index.
    pub sub: u8,
    /// Length in bits (1..=64).
    pub bits: u8,
}

impl MapEntry {
    /// An entry.
    pub const fn new(index: u16, sub: u8, bits: u8) -> Self {
        Self { index, sub, bits }
    }

    /// The u32 stored in the mapping object.
    pub const fn to_u32(self) -> u32 {
        ((self.index as u32) << 16) | ((self.sub as u32) << 8) | self.bits as u32
    }

    /// The entry stored as `raw`.
    pub const fn from_u32(raw: u32) -> Self {
        Self {
            index: (raw >> 16) as u16,
            sub: (raw >> 8) as u8,
            bits: raw as u8,
        }
    }
}

/// A validated mapping: at most 8 entries, 1..=64 bits in total.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct PdoMapping {
    entries: [MapEntry; MAX_ENTRIES],
    count: u8,
}

impl PdoMapping {
    /// A mapping of `entries` in order. The empty mapping is allowed (a PDO without data).
    pub fn new(entries: &[MapEntry]) -> Result<Self, PdoError> {
        if entries.len() > MAX_ENTRIES {
            return Err(PdoError::TooManyEntries(entries.len()));
        }
        if let Some(i) = entries.iter().position(|e| e.bits == 0) {
            return Err(PdoError::ZeroLength(i));
        }
        let bits: u32 = entries.iter().map(|e| u32::from(e.bits)).sum();
        if bits > 64 {
            return Err(PdoError::TooLong(bits));
        }
        let mut m = Self::default();
        m.entries[..entries.len()].copy_from_slice(entries);
        m.count = entries.len() as u8;
        Ok(m)
    }

    /// The entries.
    pub fn entries(&self) -> &[MapEntry] {
        &self.entries[..usize::from(self.count)]
    }

    /// Total mapped bits.
    pub fn bits(&self) -> u32 {
        self.entries().iter().map(|e| u32::from(e.bits)).sum()
    }

    /// Frame length in bytes (bits rounded up).
    pub fn byte_len(&self) -> usize {
        self.bits().div_ceil(8) as usize
    }

    /// Pack raw values (one per entry, in order) into a frame on `cob_id`. Each value is
    /// truncated to its entry's bit length, so signed values can be passed as
    /// `v as i64 as u64` (two's complement).
    pub fn pack(&self, cob_id: u16, values: &[u64]) -> Result<CanFrame, PdoError> {
        if values.len() != usize::from(self.count) {
            return Err(PdoError::ValueCount {
                expected: usize::from(self.count),
                got: values.len(),
            });
        }
        let mut acc = 0u64;
        let mut pos = 0u32;
        for (e, &v) in self.entries().iter().zip(values) {
            acc |= (v & mask(e.bits)) << pos;
            pos += u32::from(e.bits);
        }
        let n = self.byte_len();
        let mut f = CanFrame::new(cob_id, &acc.to_le_bytes()[..n])
            .map_err(|_| PdoError::CobId(u32::from(cob_id)))?;
        f.len = n as u8;
        Ok(f)
    }

    /// Unpack a frame into raw values, one per entry (unsigned; see [`sign_extend`]). Longer
    /// frames are accepted (extra bytes ignored), shorter ones refused.
    pub fn unpack(&self, frame: &CanFrame) -> Result<[u64; MAX_ENTRIES], PdoError> {
        let need = self.byte_len();
        let got = usize::from(frame.len.min(8));
        if got < need {
            return Err(PdoError::FrameTooShort { need, got });
        }
        let mut b = [0u8; 8];
        b[..got].copy_from_slice(&frame.data[..got]);
        let acc = u64::from_le_bytes(b);
        let mut out = [0u64; MAX_ENTRIES];
        let mut pos = 0u32;
        for (o, e) in out.iter_mut().zip(self.entries()) {
            *o = (acc.checked_shr(pos).unwrap_or(0)) & mask(e.bits);
            pos += u32::from(e.bits);
        }
        Ok(out)
    }

    /// Slave side: pack the current values of the mapped objects read from `od`. Entries must
    /// be whole bytes and match the object's length ([`SdoAbort::LengthMismatch`] otherwise).
    pub fn pack_from_od<D: ObjectDictionary + ?Sized>(
        &self,
        cob_id: u16,
        od: &D,
    ) -> Result<CanFrame, SdoAbort> {
        let mut vals = [0u64; MAX_ENTRIES];
        for (v, e) in vals.iter_mut().zip(self.entries()) {
            let mut b = [0u8; 8];
            let n = od.read(e.index, e.sub, &mut b)?;
            if n * 8 != usize::from(e.bits) {
                return Err(SdoAbort::LengthMismatch);
            }
            *v = u64::from_le_bytes(b);
        }
        self.pack(cob_id, &vals[..usize::from(self.count)])
            .map_err(|_| SdoAbort::General)
    }

    /// Slave side: write the values of a received frame into the mapped objects of `od`.
    /// Entries must be whole bytes. A short frame gives [`SdoAbort::LengthTooLow`] and writes
    /// nothing.
    pub fn unpack_into_od<D: ObjectDictionary + ?Sized>(
        &self,
        frame: &CanFrame,
        od: &mut D,
    ) -> Result<(), SdoAbort> {
        let vals = self.unpack(frame).map_err(|_| SdoAbort::LengthTooLow)?;
        for (v, e) in vals.iter().zip(self.entries()) {
            if e.bits % 8 != 0 {
                return Err(SdoAbort::LengthMismatch);
            }
            let n = usize::from(e.bits / 8);
            od.write(e.index, e.sub, &v.to_le_bytes()[..n])?;
        }
        Ok(())
    }

    /// Read a mapping from the mapping object `mapping_index` (0x1600+ or 0x1A00+) of `od`.
    pub fn from_od<D: ObjectDictionary>(od: &D, mapping_index: u16) -> Result<Self, SdoAbort> {
        let count = usize::from(od.read_u8(mapping_index, 0)?);
        if count > MAX_ENTRIES {
            return Err(SdoAbort::PdoLengthExceeded);
        }
        let mut e = [MapEntry::default(); MAX_ENTRIES];
        for (i, slot) in e.iter_mut().enumerate().take(count) {
            *slot = MapEntry::from_u32(od.read_u32(mapping_index, i as u8 + 1)?);
        }
        Self::new(&e[..count]).map_err(|err| match err {
            PdoError::TooLong(_) => SdoAbort::PdoLengthExceeded,
            _ => SdoAbort::ParameterIncompatible,
        })
    }
}

fn mask(bits: u8) -> u64 {
    if bits >= 64 {
        u64::MAX
    } else {
        (1u64 << bits) - 1
    }
}

/// Sign-extend the low `bits` bits of `raw` (as unpacked) to an i64.
pub fn sign_extend(raw: u64, bits: u8) -> i64 {
    if bits == 0 || bits >= 64 {
        return raw as i64;
    }
    let shift = 64 - u32::from(bits);
    ((raw << shift) as i64) >> shift
}

/// Which way a PDO goes, from the device's side.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum PdoDirection {
    /// Received by the device (host → device: setpoints, controlword).
    Rpdo,
    /// Transmitted by the device (device → host: statusword, position).
    Tpdo,
}

impl PdoDirection {
    /// Communication parameter index of PDO `n` (1..=4): 0x1400+n−1 or 0x1800+n−1.
    pub fn comm_index(self, n: u8) -> Result<u16, PdoError> {
        check_n(n)?;
        Ok(match self {
            Self::Rpdo => 0x1400,
            Self::Tpdo => 0x1800,
        } + u16::from(n - 1))
    }

    /// Mapping parameter index of PDO `n` (1..=4): 0x1600+n−1 or 0x1A00+n−1.
    pub fn mapping_index(self, n: u8) -> Result<u16, PdoError> {
        check_n(n)?;
        Ok(match self {
            Self::Rpdo => 0x1600,
            Self::Tpdo => 0x1A00,
        } + u16::from(n - 1))
    }

    /// The predefined-connection-set COB-ID of PDO `n` of `node`.
    pub fn default_cob_id(self, n: u8, node: NodeId) -> Result<u16, PdoError> {
        let id = match self {
            Self::Rpdo => node.rpdo(n),
            Self::Tpdo => node.tpdo(n),
        };
        id.ok_or(PdoError::PdoNumber(n))
    }
}

fn check_n(n: u8) -> Result<(), PdoError> {
    if (1..=4).contains(&n) {
        Ok(())
    } else {
        Err(PdoError::PdoNumber(n))
    }
}

/// Transmission type (communication parameter sub-index 2).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum TransmissionType {
    /// 0: synchronous, acyclic (on SYNC after an event).
    SyncAcyclic,
    /// 1..=240: synchronous, every `n`-th SYNC (1 = every SYNC).
    SyncEvery(u8),
    /// 252: synchronous, RTR only.
    SyncRtr,
    /// 253: event-driven, RTR only.
    EventRtr,
    /// 254: event-driven, manufacturer-specific.
    EventManufacturer,
    /// 255: event-driven, device-profile-specific (on change / event timer).
    EventProfile,
}

impl TransmissionType {
    /// The sub-index 2 byte.
    pub fn code(self) -> u8 {
        match self {
            Self::SyncAcyclic => 0,
            Self::SyncEvery(n) => n,
            Self::SyncRtr => 252,
            Self::EventRtr => 253,
            Self::EventManufacturer => 254,
            Self::EventProfile => 255,
        }
    }

    /// The type for a byte; `None` for the reserved 241..=251 and for `SyncEvery(0)` misuse.
    pub fn from_code(c: u8) -> Option<Self> {
        Some(match c {
            0 => Self::SyncAcyclic,
            1..=240 => Self::SyncEvery(c),
            252 => Self::SyncRtr,
            253 => Self::EventRtr,
            254 => Self::EventManufacturer,
            255 => Self::EventProfile,
            _ => return None,
        })
    }

    /// Is this a SYNC-driven type (0..=240, 252)?
    pub fn is_synchronous(self) -> bool {
        matches!(self, Self::SyncAcyclic | Self::SyncEvery(_) | Self::SyncRtr)
    }

    /// For a cyclic synchronous type: does the `sync_count`-th SYNC since start (1-based) fire
    /// the PDO? Always `false` for other types.
    pub fn fires_on_sync(self, sync_count: u32) -> bool {
        match self {
            Self::SyncEvery(n) if n > 0 => sync_count % u32::from(n) == 0,
            _ => false,
        }
    }
}

/// One SDO expedited download of a remapping sequence.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct SdoWrite {
    /// Index.
    pub index: u16,
    /// Sub-index.
    pub sub: u8,
    data: [u8; 4],
    len: u8,
}

impl SdoWrite {
    fn u8(index: u16, sub: u8, v: u8) -> Self {
        Self {
            index,
            sub,
            data: [v, 0, 0, 0],
            len: 1,
        }
    }

    fn u32(index: u16, sub: u8, v: u32) -> Self {
        Self {
            index,
            sub,
            data: v.to_le_bytes(),
            len: 4,
        }
    }

    /// The bytes to download (little endian).
    pub fn data(&self) -> &[u8] {
        &self.data[..usize::from(self.len)]
    }
}

/// The SDO downloads that remap one PDO, in order (at most 13).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct RemapSequence {
    steps: [SdoWrite; 13],
    len: u8,
}

impl RemapSequence {
    /// The downloads, in the order they must be sent.
    pub fn as_slice(&self) -> &[SdoWrite] {
        &self.steps[..usize::from(self.len)]
    }

    fn push(&mut self, w: SdoWrite) {
        self.steps[usize::from(self.len)] = w;
        self.len += 1;
    }
}

/// The standard remapping sequence of PDO `n` in direction `dir`: disable (COB-ID with bit 31),
/// transmission type, mapping count 0, each entry, mapping count, enable (COB-ID). `cob_id` is
/// the value of sub-index 1 without bit 31: an 11-bit identifier, optionally with
/// [`COB_ID_NO_RTR`].
pub fn remap_sequence(
    dir: PdoDirection,
    n: u8,
    cob_id: u32,
    transmission: TransmissionType,
    mapping: &PdoMapping,
) -> Result<RemapSequence, PdoError> {
    if cob_id & (COB_ID_INVALID | COB_ID_EXTENDED) != 0 || cob_id & 0x1FFF_F800 != 0 {
        return Err(PdoError::CobId(cob_id));
    }
    let comm = dir.comm_index(n)?;
    let map = dir.mapping_index(n)?;
    let mut s = RemapSequence {
        steps: [SdoWrite::default(); 13],
        len: 0,
    };
    s.push(SdoWrite::u32(comm, 1, cob_id | COB_ID_INVALID));
    s.push(SdoWrite::u8(comm, 2, transmission.code()));
    s.push(SdoWrite::u8(map, 0, 0));
    for (i, e) in mapping.entries().iter().enumerate() {
        s.push(SdoWrite::u32(map, i as u8 + 1, e.to_u32()));
    }
    s.push(SdoWrite::u8(map, 0, mapping.entries().len() as u8));
    s.push(SdoWrite::u32(comm, 1, cob_id));
    Ok(s)
}

/// Slave-side parameters of one PDO (its communication and mapping objects), enforcing the
/// CiA 301 write rules: the mapping may change only while the PDO is disabled, entries only
/// while the count (sub 0) is 0, and a count is checked against the entries and 64 bits when
/// written. A device's [`ObjectDictionary`] delegates 0x1400+/0x1600+/0x1800+/0x1A00+ here.
#[derive(Debug, Clone)]
pub struct PdoConfig {
    cob_id: u32,
    transmission: u8,
    event_timer_ms: u16,
    staged: [u32; MAX_ENTRIES],
    mapping: PdoMapping,
}

impl PdoConfig {
    /// A PDO on `cob_id` (bit 31 set = disabled), with a transmission type and an initial mapping.
    pub fn new(cob_id: u32, transmission: TransmissionType, mapping: PdoMapping) -> Self {
        let mut staged = [0u32; MAX_ENTRIES];
        for (s, e) in staged.iter_mut().zip(mapping.entries()) {
            *s = e.to_u32();
        }
        Self {
            cob_id,
            transmission: transmission.code(),
            event_timer_ms: 0,
            staged,
            mapping,
        }
    }

    /// Is the PDO valid (COB-ID bit 31 clear)?
    pub fn enabled(&self) -> bool {
        self.cob_id & COB_ID_INVALID == 0
    }

    /// Its 11-bit identifier.
    pub fn can_id(&self) -> u16 {
        (self.cob_id & 0x7FF) as u16
    }

    /// The transmission type (raw byte; see [`TransmissionType::from_code`]).
    pub fn transmission(&self) -> u8 {
        self.transmission
    }

    /// The event timer in ms (sub 5; TPDO only, 0 = off).
    pub fn event_timer_ms(&self) -> u16 {
        self.event_timer_ms
    }

    /// The active mapping.
    pub fn mapping(&self) -> &PdoMapping {
        &self.mapping
    }

    /// Read a communication sub-index (0: highest sub = 5, 1: COB-ID, 2: type, 5: event timer).
    pub fn read_comm(&self, sub: u8, buf: &mut [u8]) -> Result<usize, SdoAbort> {
        match sub {
            0 => put(buf, &[5]),
            1 => put(buf, &self.cob_id.to_le_bytes()),
            2 => put(buf, &[self.transmission]),
            5 => put(buf, &self.event_timer_ms.to_le_bytes()),
            _ => Err(SdoAbort::SubindexDoesNotExist),
        }
    }

    /// Write a communication sub-index.
    pub fn write_comm(&mut self, sub: u8, data: &[u8]) -> Result<(), SdoAbort> {
        match sub {
            0 => Err(SdoAbort::ReadOnly),
            1 => {
                let v = u32::from_le_bytes(data.try_into().map_err(|_| SdoAbort::LengthMismatch)?);
                if v & COB_ID_EXTENDED != 0 || v & 0x1FFF_F800 != 0 {
                    return Err(SdoAbort::ValueRange);
                }
                // A valid PDO's identifier may not change without disabling it first.
                let both_valid = self.enabled() && v & COB_ID_INVALID == 0;
                if both_valid && (v & 0x7FF) != (self.cob_id & 0x7FF) {
                    return Err(SdoAbort::ValueRange);
                }
                self.cob_id = v;
                Ok(())
            }
            2 => {
                let [t] = <[u8; 1]>::try_from(data).map_err(|_| SdoAbort::LengthMismatch)?;
                if TransmissionType::from_code(t).is_none() {
                    return Err(SdoAbort::ValueRange);
                }
                self.transmission = t;
                Ok(())
            }
            5 => {
                let v = u16::from_le_bytes(data.try_into().map_err(|_| SdoAbort::LengthMismatch)?);
                self.event_timer_ms = v;
                Ok(())
            }
            _ => Err(SdoAbort::SubindexDoesNotExist),
        }
    }

    /// Read a mapping sub-index (0: count, 1..=8: entries).
    pub fn read_mapping(&self, sub: u8, buf: &mut [u8]) -> Result<usize, SdoAbort> {
        match sub {
            0 => put(buf, &[self.mapping.count]),
            1..=8 => put(buf, &self.staged[usize::from(sub - 1)].to_le_bytes()),
            _ => Err(SdoAbort::SubindexDoesNotExist),
        }
    }

    /// Write a mapping sub-index. `mappable` says whether an object may be mapped with that bit
    /// length (return [`SdoAbort::NotMappable`] or [`SdoAbort::ObjectDoesNotExist`] otherwise).
    pub fn write_mapping(
        &mut self,
        sub: u8,
        data: &[u8],
        mappable: impl Fn(MapEntry) -> Result<(), SdoAbort>,
    ) -> Result<(), SdoAbort> {
        if sub > 8 {
            return Err(SdoAbort::SubindexDoesNotExist);
        }
        if self.enabled() {
            return Err(SdoAbort::UnsupportedAccess);
        }
        if sub == 0 {
            let [count] = <[u8; 1]>::try_from(data).map_err(|_| SdoAbort::LengthMismatch)?;
            let count = usize::from(count);
            if count > MAX_ENTRIES {
                return Err(SdoAbort::PdoLengthExceeded);
            }
            let mut e = [MapEntry::default(); MAX_ENTRIES];
            for (slot, raw) in e.iter_mut().zip(&self.staged).take(count) {
                *slot = MapEntry::from_u32(*raw);
                mappable(*slot)?;
            }
            self.mapping = PdoMapping::new(&e[..count]).map_err(|err| match err {
                PdoError::TooLong(_) => SdoAbort::PdoLengthExceeded,
                _ => SdoAbort::NotMappable,
            })?;
            return Ok(());
        }
        if self.mapping.count != 0 {
            return Err(SdoAbort::UnsupportedAccess);
        }
        let v = u32::from_le_bytes(data.try_into().map_err(|_| SdoAbort::LengthMismatch)?);
        let e = MapEntry::from_u32(v);
        if e.bits == 0 || e.bits > 64 {
            return Err(SdoAbort::PdoLengthExceeded);
        }
        mappable(e)?;
        self.staged[usize::from(sub - 1)] = v;
        Ok(())
    }
}

fn put(buf: &mut [u8], v: &[u8]) -> Result<usize, SdoAbort> {
    let dst = buf.get_mut(..v.len()).ok_or(SdoAbort::OutOfMemory)?;
    dst.copy_from_slice(v);
    Ok(v.len())
}
