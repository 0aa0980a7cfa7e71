//! The object dictionary seen through SDO and PDO: a trait the slave implements, and a simple
//! table-backed implementation.
//!
//! [`ObjectDictionary`] is the one interface the [`SdoServer`](super::SdoServer) and the PDO
//! helpers need. `read` writes the value into a caller-provided buffer rather than returning an
//! owned value, so serving an SDO or packing a TPDO never allocates. A device with behaviour
//! behind its objects (the virtual rotor: controlword, mode of operation, PDO parameters)
//! implements the trait itself, usually delegating plain data objects to a [`Dictionary`].
//!
//! [`Dictionary`] allocates when entries are inserted (set-up time); reads and writes of
//! existing entries do not allocate.

use super::commissioning::SdoType;
use super::sdo::SdoAbort;

/// Access rights of an entry.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Access {
    /// Read-only (also used for constants).
    Ro,
    /// Write-only.
    Wo,
    /// Read-write.
    Rw,
}

/// Objects addressed by (index, sub-index).
pub trait ObjectDictionary {
    /// Copy the value of (index, sub) into `buf`, returning its length in bytes. Errors:
    /// [`SdoAbort::ObjectDoesNotExist`], [`SdoAbort::SubindexDoesNotExist`],
    /// [`SdoAbort::WriteOnly`], [`SdoAbort::OutOfMemory`] if `buf` is too small.
    fn read(&self, index: u16, sub: u8, buf: &mut [u8]) -> Result<usize, SdoAbort>;

    /// Write `data` to (index, sub). Errors: the two "does not exist", [`SdoAbort::ReadOnly`],
    /// [`SdoAbort::LengthMismatch`], [`SdoAbort::ValueRange`] (or its too-high/too-low forms),
    /// [`SdoAbort::DeviceState`] and so on.
    fn write(&mut self, index: u16, sub: u8, data: &[u8]) -> Result<(), SdoAbort>;

    /// Read an exactly `N`-byte value, `N` ≤ 8 (a value of another length, or `N` > 8, gives
    /// [`SdoAbort::LengthMismatch`]).
    fn read_array<const N: usize>(&self, index: u16, sub: u8) -> Result<[u8; N], SdoAbort>
    where
        Self: Sized,
    {
        let mut b = [0u8; 8];
        match self.read(index, sub, &mut b) {
            Ok(n) if n == N && N <= 8 => {
                let mut out = [0u8; N];
                out.copy_from_slice(&b[..N]);
                Ok(out)
            }
            Ok(_) | Err(SdoAbort::OutOfMemory) => Err(SdoAbort::LengthMismatch),
            Err(e) => Err(e),
        }
    }

    /// Read a u8 (exactly 1 byte).
    fn read_u8(&self, index: u16, sub: u8) -> Result<u8, SdoAbort>
    where
        Self: Sized,
    {
        self.read_array::<1>(index, sub).map(|b| b[0])
    }

    /// Read a little-endian u16 (exactly 2 bytes).
    fn read_u16(&self, index: u16, sub: u8) -> Result<u16, SdoAbort>
    where
        Self: Sized,
    {
        self.read_array(index, sub).map(u16::from_le_bytes)
    }

    /// Read a little-endian u32 (exactly 4 bytes).
    fn read_u32(&self, index: u16, sub: u8) -> Result<u32, SdoAbort>
    where
        Self: Sized,
    {
        self.read_array(index, sub).map(u32::from_le_bytes)
    }
}

/// The kind of value an entry holds, which fixes its length and how ranges are checked.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Kind {
    /// UNSIGNED8.
    U8,
    /// UNSIGNED16.
    U16,
    /// UNSIGNED32.
    U32,
    /// INTEGER8.
    I8,
    /// INTEGER16.
    I16,
    /// INTEGER32.
    I32,
    /// VISIBLE_STRING or DOMAIN: any length up to the stored capacity.
    Bytes,
}

impl Kind {
    /// The CiA 301 basic type of a numeric kind (its length, range and byte order), `None` for
    /// [`Kind::Bytes`].
    pub fn basic(self) -> Option<SdoType> {
        Some(match self {
            Self::U8 => SdoType::U8,
            Self::U16 => SdoType::U16,
            Self::U32 => SdoType::U32,
            Self::I8 => SdoType::I8,
            Self::I16 => SdoType::I16,
            Self::I32 => SdoType::I32,
            Self::Bytes => return None,
        })
    }

    /// Fixed length in bytes, `None` for [`Kind::Bytes`].
    pub fn fixed_len(self) -> Option<usize> {
        self.basic().map(SdoType::len)
    }

    /// Numeric value of `data` (exactly the kind's length, little endian), sign-extended for
    /// signed kinds; `None` for [`Kind::Bytes`] or another length.
    fn value(self, data: &[u8]) -> Option<i64> {
        self.basic()?.decode(data)
    }
}

/// One entry of a [`Dictionary`].
#[derive(Debug, Clone)]
pub struct Entry {
    /// Index.
    pub index: u16,
    /// Sub-index.
    pub sub: u8,
    /// Access rights.
    pub access: Access,
    /// Value kind.
    pub kind: Kind,
    /// Allowed numeric range (inclusive), checked on write for numeric kinds.
    pub range: Option<(i64, i64)>,
    /// The value, little endian.
    pub data: Vec<u8>,
}

/// A table-backed object dictionary, sorted by (index, sub) for binary search.
#[derive(Debug, Clone, Default)]
pub struct Dictionary {
    entries: Vec<Entry>,
}

impl Dictionary {
    /// An empty dictionary.
    pub fn new() -> Self {
        Self::default()
    }

    /// Insert or replace an entry. The initial `data` is not checked against `kind`.
    pub fn insert(&mut self, e: Entry) {
        match self.find(e.index, e.sub) {
            Ok(i) => self.entries[i] = e,
            Err(i) => self.entries.insert(i, e),
        }
    }

    /// Insert a numeric entry of `kind` holding `value` (truncated to the kind's length).
    pub fn insert_value(&mut self, index: u16, sub: u8, access: Access, kind: Kind, value: i64) {
        let n = kind.fixed_len().unwrap_or(8);
        self.insert(Entry {
            index,
            sub,
            access,
            kind,
            range: None,
            data: value.to_le_bytes()[..n].to_vec(),
        });
    }

    /// Insert a read-only string (e.g. 0x1008 manufacturer device name).
    pub fn insert_str(&mut self, index: u16, sub: u8, s: &str) {
        self.insert(Entry {
            index,
            sub,
            access: Access::Ro,
            kind: Kind::Bytes,
            range: None,
            data: s.as_bytes().to_vec(),
        });
    }

    /// Set the allowed range of an existing numeric entry; `false` if it does not exist.
    pub fn set_range(&mut self, index: u16, sub: u8, min: i64, max: i64) -> bool {
        match self.find(index, sub) {
            Ok(i) => {
                self.entries[i].range = Some((min, max));
                true
            }
            Err(_) => false,
        }
    }

    /// The entry at (index, sub).
    pub fn entry(&self, index: u16, sub: u8) -> Option<&Entry> {
        self.find(index, sub).ok().map(|i| &self.entries[i])
    }

    /// Overwrite a value from the application side, bypassing access rights and ranges (the
    /// device updating its own measurements). Length must still match a fixed-length kind.
    pub fn set_local(&mut self, index: u16, sub: u8, data: &[u8]) -> Result<(), SdoAbort> {
        let i = self.locate(index, sub)?;
        let e = &mut self.entries[i];
        if e.kind.fixed_len().is_some_and(|n| n != data.len()) {
            return Err(SdoAbort::LengthMismatch);
        }
        if e.data.len() == data.len() {
            e.data.copy_from_slice(data);
        } else {
            e.data.clear();
            e.data.extend_from_slice(data);
        }
        Ok(())
    }

    fn find(&self, index: u16, sub: u8) -> Result<usize, usize> {
        self.entries
            .binary_search_by(|e| (e.index, e.sub).cmp(&(index, sub)))
    }

    fn locate(&self, index: u16, sub: u8) -> Result<usize, SdoAbort> {
        self.find(index, sub).map_err(|pos| {
            // pos is where (index, sub) would go: a neighbour with the same index means the
            // object exists and only the sub-index is missing.
            let same = |k: usize| self.entries.get(k).is_some_and(|e| e.index == index);
            if same(pos) || (pos > 0 && same(pos - 1)) {
                SdoAbort::SubindexDoesNotExist
            } else {
                SdoAbort::ObjectDoesNotExist
            }
        })
    }
}

impl ObjectDictionary for Dictionary {
    fn read(&self, index: u16, sub: u8, buf: &mut [u8]) -> Result<usize, SdoAbort> {
        let e = &self.entries[self.locate(index, sub)?];
        if e.access == Access::Wo {
            return Err(SdoAbort::WriteOnly);
        }
        let n = e.data.len();
        if n > buf.len() {
            return Err(SdoAbort::OutOfMemory);
        }
        buf[..n].copy_from_slice(&e.data);
        Ok(n)
    }

    fn write(&mut self, index: u16, sub: u8, data: &[u8]) -> Result<(), SdoAbort> {
        let i = self.locate(index, sub)?;
        let e = &mut self.entries[i];
        if e.access == Access::Ro {
            return Err(SdoAbort::ReadOnly);
        }
        match e.kind.fixed_len() {
            Some(n) if n != data.len() => return Err(SdoAbort::LengthMismatch),
            Some(_) => {
                if let (Some((lo, hi)), Some(v)) = (e.range, e.kind.value(data)) {
                    if v > hi {
                        return Err(SdoAbort::ValueTooHigh);
                    }
                    if v < lo {
                        return Err(SdoAbort::ValueTooLow);
                    }
                }
                e.data.copy_from_slice(data);
            }
            None => {
                e.data.clear();
                e.data.extend_from_slice(data);
            }
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn od() -> Dictionary {
        let mut d = Dictionary::new();
        d.insert_value(0x1000, 0, Access::Ro, Kind::U32, 0x0002_0192);
        d.insert_value(0x2000, 1, Access::Rw, Kind::I16, -5);
        d.insert_value(0x2000, 3, Access::Wo, Kind::U8, 0);
        d.set_range(0x2000, 1, -100, 100);
        d
    }

    #[test]
    fn read_write_rules() {
        let mut d = od();
        assert_eq!(d.read_u32(0x1000, 0), Ok(0x0002_0192));
        assert_eq!(d.read_u16(0x1000, 0), Err(SdoAbort::LengthMismatch));
        assert_eq!(d.read_u8(0x1001, 0), Err(SdoAbort::ObjectDoesNotExist));
        assert_eq!(d.read_u8(0x2000, 2), Err(SdoAbort::SubindexDoesNotExist));
        assert_eq!(d.read_u8(0x2000, 9), Err(SdoAbort::SubindexDoesNotExist));
        assert_eq!(d.read_u8(0x2000, 0), Err(SdoAbort::SubindexDoesNotExist));
        assert_eq!(d.read_u8(0x2000, 3), Err(SdoAbort::WriteOnly));
        assert_eq!(d.write(0x1000, 0, &[0; 4]), Err(SdoAbort::ReadOnly));
        assert_eq!(d.write(0x2000, 1, &[1]), Err(SdoAbort::LengthMismatch));
        assert_eq!(
            d.write(0x2000, 1, &101i16.to_le_bytes()),
            Err(SdoAbort::ValueTooHigh)
        );
        assert_eq!(
            d.write(0x2000, 1, &(-101i16).to_le_bytes()),
            Err(SdoAbort::ValueTooLow)
        );
        assert_eq!(d.write(0x2000, 1, &(-100i16).to_le_bytes()), Ok(()));
        assert_eq!(d.read_u16(0x2000, 1), Ok((-100i16) as u16));
        let mut small = [0u8; 2];
        assert_eq!(d.read(0x1000, 0, &mut small), Err(SdoAbort::OutOfMemory));
        assert_eq!(d.set_local(0x1000, 0, &[1, 0, 0, 0]), Ok(()));
        assert_eq!(d.read_u32(0x1000, 0), Ok(1));
    }
}
