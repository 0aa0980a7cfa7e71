//! The values of the commissioning objects a host writes at bring-up, encoded from SI figures:
//! the communication cycle period 0x1006 (CiA 301), the interpolation time period 0x60C2 and
//! the polarity 0x607E (CiA 402), and the typed values of extra SDO writes (`[[drive.sdo]]`).
//!
//! Pure functions of their arguments: no I/O, no clock, no allocation except in error texts.

use std::fmt;

/// 0x607E bit 7: position polarity (CiA 402: 0x6064 and the position setpoints × −1).
pub const POLARITY_POSITION: u8 = 0x80;
/// 0x607E bit 6: velocity polarity (CiA 402: 0x606C and the velocity setpoints × −1).
pub const POLARITY_VELOCITY: u8 = 0x40;

/// 0x60C2 as written: period = `value` · 10^`index` s (sub 1 UNSIGNED8, sub 2 INTEGER8).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct InterpolationPeriod {
    /// Sub 1, interpolation time period value.
    pub value: u8,
    /// Sub 2, interpolation time index (a power of ten, CiA 402 allows −128 … 63).
    pub index: i8,
}

impl InterpolationPeriod {
    /// The period it encodes, s.
    pub fn seconds(self) -> f64 {
        f64::from(self.value) * 10f64.powi(i32::from(self.index))
    }
}

impl fmt::Display for InterpolationPeriod {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{}·10^{} s", self.value, self.index)
    }
}

/// A period that a commissioning object cannot hold.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum PeriodError {
    /// Not a positive finite number of seconds.
    #[error("the period must be positive and finite, got {0} s")]
    NotPositive(f64),
    /// 0x1006 holds whole microseconds (UNSIGNED32).
    #[error("0x1006 (communication cycle period) holds whole microseconds up to {max} µs; {0} s is not one", max = u32::MAX)]
    NotWholeMicroseconds(f64),
    /// No value 1…255 and power of ten give the period exactly.
    #[error("0x60C2 (interpolation time period) holds value·10^index s with value 1…255; no such pair is {0} s exactly (e.g. 2.56 ms needs 256·10^-5): choose a period of at most three significant digits below 2.56")]
    NotRepresentable(f64),
}

/// The whole nanoseconds of `period` s, if it is one (to well below a nanosecond).
fn whole_nanoseconds(period: f64) -> Result<u64, PeriodError> {
    if !(period.is_finite() && period > 0.0) {
        return Err(PeriodError::NotPositive(period));
    }
    let ns = (period * 1e9).round();
    if !(1.0..=1e18).contains(&ns) || (period * 1e9 - ns).abs() > 1e-9 * ns {
        return Err(PeriodError::NotRepresentable(period));
    }
    Ok(ns as u64)
}

/// 0x1006 for a cycle of `period` s: whole microseconds (CiA 301 §7.5.2.6).
pub fn cycle_period_us(period: f64) -> Result<u32, PeriodError> {
    if !(period.is_finite() && period > 0.0) {
        return Err(PeriodError::NotPositive(period));
    }
    let us = (period * 1e6).round();
    if us < 1.0 || us > f64::from(u32::MAX) || (period * 1e6 - us).abs() > 1e-9 * us {
        return Err(PeriodError::NotWholeMicroseconds(period));
    }
    Ok(us as u32)
}

/// 0x60C2 for a cycle of `period` s, exactly: milliseconds (index −3) when the period is a
/// whole number of at most 255 ms — the unit Kollmorgen's AKD and most drives expect — else
/// the coarsest power of ten from 10⁰ down to 10⁻⁹ that gives a whole value of at most 255.
/// 6 ms → 6·10⁻³, 2.5 ms → 25·10⁻⁴, 250 µs → 25·10⁻⁵, 500 ms → 5·10⁻¹.
pub fn interpolation_period(period: f64) -> Result<InterpolationPeriod, PeriodError> {
    let ns = whole_nanoseconds(period)?;
    let at = |index: i8| -> Option<InterpolationPeriod> {
        let unit = 10u64.pow(u32::from((9 + index) as u8));
        (ns % unit == 0 && ns / unit <= 255).then(|| InterpolationPeriod {
            value: (ns / unit) as u8,
            index,
        })
    };
    at(-3)
        .or_else(|| (-9..=0).rev().find_map(at))
        .ok_or(PeriodError::NotRepresentable(period))
}

/// Does `written` encode `period` s within `tolerance` (relative)? A value of 0 encodes none.
pub fn interpolation_matches(written: InterpolationPeriod, period: f64, tolerance: f64) -> bool {
    written.value != 0 && (written.seconds() - period).abs() <= tolerance * period
}

/// 0x607E for a reversed axis: position and velocity polarity together (bits 7 and 6), so the
/// drive reports position and velocity negated and, as a torque drive must to keep its own
/// loops' sign, applies the torque setpoint negated too; 0 for normal.
pub fn polarity_byte(reversed: bool) -> u8 {
    if reversed {
        POLARITY_POSITION | POLARITY_VELOCITY
    } else {
        0
    }
}

/// The CiA 301 basic data types an extra SDO write may carry.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum SdoType {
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
}

impl SdoType {
    /// Every type, with its name in configuration files.
    pub const ALL: [(SdoType, &'static str); 6] = [
        (Self::U8, "u8"),
        (Self::U16, "u16"),
        (Self::U32, "u32"),
        (Self::I8, "i8"),
        (Self::I16, "i16"),
        (Self::I32, "i32"),
    ];

    /// The type of a configuration name ("u8" … "i32").
    pub fn from_name(name: &str) -> Option<Self> {
        Self::ALL.iter().find(|(_, n)| *n == name).map(|(t, _)| *t)
    }

    /// The configuration name.
    pub fn name(self) -> &'static str {
        Self::ALL
            .iter()
            .find(|(t, _)| *t == self)
            .map_or("?", |(_, n)| n)
    }

    /// Size in bytes.
    #[allow(clippy::len_without_is_empty)] // a type's size, never empty
    pub fn len(self) -> usize {
        match self {
            Self::U8 | Self::I8 => 1,
            Self::U16 | Self::I16 => 2,
            Self::U32 | Self::I32 => 4,
        }
    }

    /// The inclusive range of values.
    pub fn range(self) -> (i64, i64) {
        match self {
            Self::U8 => (0, i64::from(u8::MAX)),
            Self::U16 => (0, i64::from(u16::MAX)),
            Self::U32 => (0, i64::from(u32::MAX)),
            Self::I8 => (i64::from(i8::MIN), i64::from(i8::MAX)),
            Self::I16 => (i64::from(i16::MIN), i64::from(i16::MAX)),
            Self::I32 => (i64::from(i32::MIN), i64::from(i32::MAX)),
        }
    }

    /// `value` little-endian in [`len`](Self::len) bytes (in a 4-byte buffer), or `None` if it is
    /// outside [`range`](Self::range).
    pub fn encode(self, value: i64) -> Option<([u8; 4], usize)> {
        let (lo, hi) = self.range();
        if !(lo..=hi).contains(&value) {
            return None;
        }
        // The low bytes of the two's complement are the value for every type within its range.
        Some(((value as u32).to_le_bytes(), self.len()))
    }

    /// The value of `data` read back as this type, or `None` if its length is not the type's.
    pub fn decode(self, data: &[u8]) -> Option<i64> {
        if data.len() != self.len() {
            return None;
        }
        let mut b = [0u8; 4];
        b[..data.len()].copy_from_slice(data);
        Some(match self {
            Self::U8 => i64::from(b[0]),
            Self::U16 => i64::from(u16::from_le_bytes([b[0], b[1]])),
            Self::U32 => i64::from(u32::from_le_bytes(b)),
            Self::I8 => i64::from(b[0] as i8),
            Self::I16 => i64::from(i16::from_le_bytes([b[0], b[1]])),
            Self::I32 => i64::from(i32::from_le_bytes(b)),
        })
    }
}

impl fmt::Display for SdoType {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn ip(value: u8, index: i8) -> InterpolationPeriod {
        InterpolationPeriod { value, index }
    }

    #[test]
    fn interpolation_period_is_exact_and_prefers_milliseconds() {
        // value · 10^index = period, worked by hand.
        assert_eq!(interpolation_period(0.006), Ok(ip(6, -3)));
        assert_eq!(interpolation_period(0.001), Ok(ip(1, -3)));
        assert_eq!(interpolation_period(0.0025), Ok(ip(25, -4)));
        assert_eq!(interpolation_period(0.002), Ok(ip(2, -3)));
        assert_eq!(interpolation_period(0.1), Ok(ip(100, -3)));
        assert_eq!(interpolation_period(0.255), Ok(ip(255, -3)));
        assert_eq!(interpolation_period(0.5), Ok(ip(5, -1)));
        assert_eq!(interpolation_period(0.00025), Ok(ip(25, -5)));
        assert_eq!(interpolation_period(0.0011), Ok(ip(11, -4)));
        assert_eq!(interpolation_period(1.0), Ok(ip(1, 0)));
        for p in [0.006, 0.0025, 0.00025, 0.5] {
            let e = interpolation_period(p).unwrap();
            assert!((e.seconds() - p).abs() < 1e-15, "{p}: {e}");
        }
    }

    #[test]
    fn interpolation_period_refuses_what_a_u8_cannot_hold() {
        // 2.56 ms = 256·10⁻⁵ = 2560·10⁻⁶ …: no value ≤ 255.
        assert!(matches!(
            interpolation_period(0.00256),
            Err(PeriodError::NotRepresentable(_))
        ));
        assert!(matches!(
            interpolation_period(0.0061234),
            Err(PeriodError::NotRepresentable(_))
        ));
        assert!(matches!(
            interpolation_period(0.0),
            Err(PeriodError::NotPositive(_))
        ));
        assert!(matches!(
            interpolation_period(f64::NAN),
            Err(PeriodError::NotPositive(_))
        ));
        // 1/3 ms is no whole number of nanoseconds.
        assert!(interpolation_period(1.0 / 3000.0).is_err());
    }

    #[test]
    fn cycle_period_in_whole_microseconds() {
        assert_eq!(cycle_period_us(0.006), Ok(6000));
        assert_eq!(cycle_period_us(0.0025), Ok(2500));
        assert_eq!(cycle_period_us(0.000_125), Ok(125));
        assert_eq!(cycle_period_us(1.0), Ok(1_000_000));
        assert!(matches!(
            cycle_period_us(0.000_000_5),
            Err(PeriodError::NotWholeMicroseconds(_))
        ));
        assert!(cycle_period_us(1.0000005e-3).is_err());
        assert!(cycle_period_us(-1.0).is_err());
    }

    #[test]
    fn interpolation_match_is_relative() {
        assert!(interpolation_matches(ip(6, -3), 0.006, 0.01));
        assert!(interpolation_matches(ip(6, -3), 0.00605, 0.01));
        assert!(!interpolation_matches(ip(6, -3), 0.0061, 0.01));
        assert!(!interpolation_matches(ip(1, -3), 0.006, 0.01));
        assert!(!interpolation_matches(ip(0, -3), 0.006, 0.01));
    }

    #[test]
    fn polarity_bits_are_cia402s() {
        assert_eq!(polarity_byte(false), 0);
        assert_eq!(polarity_byte(true), 0xC0);
    }

    #[test]
    fn sdo_types_encode_in_range_only() {
        assert_eq!(SdoType::U8.encode(255), Some(([255, 0, 0, 0], 1)));
        assert_eq!(SdoType::U8.encode(256), None);
        assert_eq!(SdoType::U8.encode(-1), None);
        assert_eq!(
            SdoType::I8.encode(-128).map(|(b, n)| (b[0], n)),
            Some((0x80, 1))
        );
        assert_eq!(SdoType::I8.encode(128), None);
        assert_eq!(
            SdoType::U32.encode(0xFFFF_FFFF),
            Some(([0xFF, 0xFF, 0xFF, 0xFF], 4))
        );
        assert_eq!(SdoType::U32.encode(1 << 32), None);
        assert_eq!(SdoType::I32.encode(-2), Some(([0xFE, 0xFF, 0xFF, 0xFF], 4)));
        assert_eq!(SdoType::I32.encode(1 << 31), None);
        assert_eq!(SdoType::U16.encode(0x1234), Some(([0x34, 0x12, 0, 0], 2)));
        assert_eq!(SdoType::I16.decode(&[0xFE, 0xFF]), Some(-2));
        assert_eq!(SdoType::U16.decode(&[0xFE, 0xFF]), Some(65534));
        assert_eq!(SdoType::U16.decode(&[0xFE]), None);
        for (t, n) in SdoType::ALL {
            assert_eq!(SdoType::from_name(n), Some(t));
            let (lo, hi) = t.range();
            for v in [lo, hi, 0] {
                let (b, len) = t.encode(v).unwrap();
                assert_eq!(t.decode(&b[..len]), Some(v), "{n} {v}");
            }
        }
        assert_eq!(SdoType::from_name("f32"), None);
    }
}
