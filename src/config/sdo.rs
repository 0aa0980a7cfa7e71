//! `[[drive.sdo]]`: the extra SDO writes of a drive's commissioning (vendor objects, limits, the
//! settings a real drive needs before it runs), validated and stored inline — a fixed capacity of
//! [`MAX_SDO_WRITES`], each note at most [`MAX_NOTE`] bytes — so [`super::DriveConfig`] stays
//! `Copy`. The drive driver writes them in file order at bring-up and reads each back.
//!
//! No I/O; the range check against the type is [`crate::canopen::commissioning::SdoType`]'s.

use std::fmt;

use crate::canopen::commissioning::SdoType;

/// Most `[[drive.sdo]]` writes of one drive.
pub const MAX_SDO_WRITES: usize = 32;
/// Longest `note`, bytes.
pub const MAX_NOTE: usize = 96;

/// One validated write: `value` fits `kind`.
#[derive(Clone, Copy, PartialEq, Eq)]
pub struct SdoWrite {
    /// Object index.
    pub index: u16,
    /// Sub-index.
    pub sub: u8,
    /// Data type.
    pub kind: SdoType,
    /// The value, within `kind`'s range.
    pub value: i64,
    /// The line of the file it was written on (for messages).
    pub line: usize,
    note: [u8; MAX_NOTE],
    note_len: u8,
}

impl SdoWrite {
    /// A write; `None` if `value` is outside `kind`'s range or `note` is longer than
    /// [`MAX_NOTE`] bytes.
    pub fn new(
        index: u16,
        sub: u8,
        kind: SdoType,
        value: i64,
        note: &str,
        line: usize,
    ) -> Option<Self> {
        kind.encode(value)?;
        let b = note.as_bytes();
        if b.len() > MAX_NOTE {
            return None;
        }
        let mut buf = [0u8; MAX_NOTE];
        buf[..b.len()].copy_from_slice(b);
        Some(Self {
            index,
            sub,
            kind,
            value,
            line,
            note: buf,
            note_len: b.len() as u8,
        })
    }

    /// Why it is written (may be empty).
    pub fn note(&self) -> &str {
        // Only whole UTF-8 strings are stored.
        std::str::from_utf8(&self.note[..usize::from(self.note_len)]).unwrap_or("")
    }

    /// The bytes to download, little-endian, of `kind`'s length.
    pub fn bytes(&self) -> ([u8; 4], usize) {
        // In range by construction.
        self.kind
            .encode(self.value)
            .unwrap_or(([0; 4], self.kind.len()))
    }
}

impl fmt::Debug for SdoWrite {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(
            f,
            "{:04X}:{:02X} = {} ({}) {:?}",
            self.index,
            self.sub,
            self.value,
            self.kind,
            self.note()
        )
    }
}

impl fmt::Display for SdoWrite {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(
            f,
            "{:04X}:{:02X} = {} ({})",
            self.index, self.sub, self.value, self.kind
        )?;
        if !self.note().is_empty() {
            write!(f, " \"{}\"", self.note())?;
        }
        Ok(())
    }
}

/// The writes of one drive, in file order.
#[derive(Clone, Copy, PartialEq, Eq)]
pub struct SdoWrites {
    items: [Option<SdoWrite>; MAX_SDO_WRITES],
    len: usize,
}

impl Default for SdoWrites {
    fn default() -> Self {
        Self {
            items: [None; MAX_SDO_WRITES],
            len: 0,
        }
    }
}

impl fmt::Debug for SdoWrites {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_list().entries(self.iter()).finish()
    }
}

impl SdoWrites {
    /// Append; `false` (nothing appended) when [`MAX_SDO_WRITES`] are held already.
    pub fn push(&mut self, w: SdoWrite) -> bool {
        if self.len == MAX_SDO_WRITES {
            return false;
        }
        self.items[self.len] = Some(w);
        self.len += 1;
        true
    }

    /// The writes in order.
    pub fn iter(&self) -> impl Iterator<Item = &SdoWrite> + '_ {
        self.items[..self.len].iter().flatten()
    }

    /// How many.
    pub fn len(&self) -> usize {
        self.len
    }

    /// None?
    pub fn is_empty(&self) -> bool {
        self.len == 0
    }
}
