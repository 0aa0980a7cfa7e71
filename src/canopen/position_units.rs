//! What one count of a drive's position actual value 0x6064 is, in radians of the load, from
//! the CiA 402 factor group: position encoder resolution 0x608F, gear ratio 0x6091, feed
//! constant 0x6092 and, where the drive has it, SI unit position 0x60A8.
//!
//! **The position fracaxis controls is the load**: the driving shaft after the gear (CiA 402's
//! "driving shaft", the output of the gearbox). What CiA 402 says, and what follows from it:
//! - 0x608F = encoder increments / motor revolutions; 0x6091 = motor revolutions / driving-shaft
//!   revolutions; 0x6092 = feed / driving-shaft revolutions, the feed in position units.
//! - The position factor (increments per position unit) = 0x608F · 0x6091 / 0x6092; 0x6064 is in
//!   position units. So per load revolution 0x6064 advances by the **feed constant** when the
//!   drive has 0x6092, whatever the encoder and the gear: those only say how fine the drive's
//!   own increments are (a factor above 1 means each position unit spans several increments:
//!   logged as a loss of resolution).
//! - A drive without 0x6092 has no feed scaling: 0x6064 counts encoder increments, and per load
//!   revolution it advances by 0x608F · 0x6091 (0x6091 absent: 1).
//! - 0x60A8, where present, names the unit: bits 31…24 a power of ten (INTEGER8), bits 23…16
//!   the unit (CiA 303-2). An angle — radian 0x10, degree 0x41, revolution 0xB4 — fixes the
//!   counts per load revolution itself (tenths of a degree, 0xFF410000: 3600); the feed must
//!   then be 1/1, the only feed that leaves an angle an angle. Dimensionless (0x00) is taken as
//!   "no unit": the rules above. A length (metre 0x01) is a linear axis, which fracaxis does not
//!   control; any other code is refused by name rather than guessed.
//!
//! Pure arithmetic: no I/O, no allocation except in error texts. A refusal is a [`ScaleError`]
//! naming the object to blame, so that a caller points at it without reading the text.

use std::f64::consts::TAU;
use std::fmt;

use super::objects::{FEED_CONSTANT, GEAR_RATIO, POSITION_ENCODER_RESOLUTION, SI_UNIT_POSITION};

/// Why the scale of 0x6064 cannot be derived: the object (index, sub-index) that makes it
/// impossible, and what is wrong with it.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("{message}")]
pub struct ScaleError {
    /// The object to blame (0x608F, 0x6091 or 0x6092 sub 1; 0x60A8 sub 0).
    pub object: (u16, u8),
    /// What is wrong, naming the object.
    pub message: String,
}

impl ScaleError {
    fn new(index: u16, sub: u8, message: String) -> Self {
        Self {
            object: (index, sub),
            message,
        }
    }
}

/// A ratio of two UNSIGNED32 sub-indices (sub 1 / sub 2).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Ratio {
    /// Sub 1.
    pub num: u32,
    /// Sub 2.
    pub den: u32,
}

impl Ratio {
    /// `num / den`.
    pub const fn new(num: u32, den: u32) -> Self {
        Self { num, den }
    }

    /// The value (NaN for a zero denominator).
    pub fn value(self) -> f64 {
        f64::from(self.num) / f64::from(self.den)
    }

    fn is_identity(self) -> bool {
        self.num == self.den && self.num != 0
    }
}

impl fmt::Display for Ratio {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{}/{}", self.num, self.den)
    }
}

/// What the drive reported (`None`: the object does not exist).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct PositionObjects {
    /// 0x608F: encoder increments / motor revolutions.
    pub resolution: Ratio,
    /// 0x6091: motor revolutions / driving-shaft revolutions.
    pub gear: Option<Ratio>,
    /// 0x6092: feed / driving-shaft revolutions.
    pub feed: Option<Ratio>,
    /// 0x60A8 SI unit position.
    pub si_position: Option<u32>,
}

/// The unit 0x60A8 names.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum SiPosition {
    /// No unit (code 0x00): counts of the factor group.
    Dimensionless {
        /// The power of ten.
        exponent: i8,
    },
    /// An angle: `per_rev` of its units make a revolution.
    Angle {
        /// "rad", "°", "rev".
        name: &'static str,
        /// Units per revolution (before the power of ten).
        per_rev: f64,
        /// The power of ten.
        exponent: i8,
    },
}

/// Decode 0x60A8 (bits 31…24 power of ten, 23…16 CiA 303-2 unit), or say why not.
pub fn decode_si_position(v: u32) -> Result<SiPosition, String> {
    let exponent = (v >> 24) as u8 as i8;
    let unit = (v >> 16) as u8;
    let angle = |name, per_rev| SiPosition::Angle {
        name,
        per_rev,
        exponent,
    };
    match unit {
        0x00 => Ok(SiPosition::Dimensionless { exponent }),
        0x10 => Ok(angle("rad", TAU)),
        0x41 => Ok(angle("°", 360.0)),
        0xB4 => Ok(angle("rev", 1.0)),
        0x01 => Err(format!(
            "0x60A8 = 0x{v:08X}: the position unit is the metre (10^{exponent} m), a linear axis; fracaxis controls rotary axes in radians"
        )),
        other => Err(format!(
            "0x60A8 = 0x{v:08X}: position unit code 0x{other:02X} (CiA 303-2) is not one fracaxis can turn into radians (it knows 0x00 none, 0x10 rad, 0x41 degree, 0xB4 revolution); set 0x60A8 with a [[drive.sdo]] write"
        )),
    }
}

/// The scale of 0x6064.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PositionScale {
    /// 0x6064 counts per revolution of the load.
    pub counts_per_rev: f64,
    /// 0x6064 counts per radian of the load.
    pub counts_per_rad: f64,
    /// Encoder increments per 0x6064 count (the position factor; 1 without 0x6092 or 0x60A8):
    /// above 1 the drive reports more coarsely than its encoder resolves.
    pub increments_per_count: f64,
    /// Which rule gave it, in words, for the log.
    pub basis: &'static str,
}

/// Derive the scale of 0x6064 (see the module docs), or say which object makes it impossible.
pub fn derive(o: &PositionObjects) -> Result<PositionScale, ScaleError> {
    let check = |index: u16, name: &str, r: Ratio| {
        if r.num == 0 || r.den == 0 {
            Err(ScaleError::new(
                index,
                1,
                format!("0x{index:04X} ({name}) = {r}: a ratio with a zero term"),
            ))
        } else {
            Ok(r)
        }
    };
    let res = check(
        POSITION_ENCODER_RESOLUTION,
        "position encoder resolution",
        o.resolution,
    )?;
    let gear = o
        .gear
        .map(|g| check(GEAR_RATIO, "gear ratio", g))
        .transpose()?;
    let feed = o
        .feed
        .map(|f| check(FEED_CONSTANT, "feed constant", f))
        .transpose()?;
    let increments_per_rev = res.value() * gear.map_or(1.0, Ratio::value);
    let si = o
        .si_position
        .map(decode_si_position)
        .transpose()
        .map_err(|m| ScaleError::new(SI_UNIT_POSITION, 0, m))?;
    // The object the scale comes from, to blame if it comes out unusable.
    let source = match (si, feed) {
        (Some(SiPosition::Angle { .. }), _) => (SI_UNIT_POSITION, 0),
        (_, Some(_)) => (FEED_CONSTANT, 1),
        _ => (POSITION_ENCODER_RESOLUTION, 1),
    };
    let (counts_per_rev, basis) = match si {
        Some(SiPosition::Angle {
            name,
            per_rev,
            exponent,
        }) => {
            if let Some(f) = feed.filter(|f| !f.is_identity()) {
                return Err(ScaleError::new(FEED_CONSTANT, 1, format!(
                    "0x60A8 names an angle ({name}) but 0x6092 (feed constant) = {f}: a feed other than 1/1 makes the unit no angle; cannot derive radians (set 0x6092 to 1/1)"
                )));
            }
            (
                per_rev * 10f64.powi(-i32::from(exponent)),
                "0x60A8 angle unit per load revolution",
            )
        }
        Some(SiPosition::Dimensionless { .. }) | None => match feed {
            Some(f) => (f.value(), "feed constant 0x6092 per load revolution"),
            None => (
                increments_per_rev,
                "encoder increments 0x608F × gear 0x6091 per load revolution (no 0x6092)",
            ),
        },
    };
    if !(counts_per_rev.is_finite() && counts_per_rev > 0.0) {
        return Err(ScaleError::new(
            source.0,
            source.1,
            format!("the position scale comes out as {counts_per_rev} counts per revolution"),
        ));
    }
    Ok(PositionScale {
        counts_per_rev,
        counts_per_rad: counts_per_rev / TAU,
        increments_per_count: increments_per_rev / counts_per_rev,
        basis,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn objs(res: (u32, u32)) -> PositionObjects {
        PositionObjects {
            resolution: Ratio::new(res.0, res.1),
            gear: None,
            feed: None,
            si_position: None,
        }
    }

    fn close(a: f64, b: f64) -> bool {
        (a - b).abs() <= 1e-12 * b.abs()
    }

    #[test]
    fn increments_and_gear_without_feed() {
        // 4096 increments per motor revolution, the motor turns 3 times per load revolution.
        let mut o = objs((4096, 1));
        o.gear = Some(Ratio::new(3, 1));
        let s = derive(&o).unwrap();
        assert!(close(s.counts_per_rev, 12288.0));
        assert!(close(s.counts_per_rad, 3.0 * 4096.0 / TAU));
        assert!(close(s.increments_per_count, 1.0));
        // 0x608F with several motor revolutions: 10000 increments per 4 revolutions.
        let s = derive(&objs((10_000, 4))).unwrap();
        assert!(close(s.counts_per_rev, 2500.0));
    }

    #[test]
    fn feed_constant_sets_the_position_unit() {
        // CiA 402: position factor = 4096·3/1000 increments per position unit; 0x6064 advances
        // by the feed, 1000 per load revolution.
        let mut o = objs((4096, 1));
        o.gear = Some(Ratio::new(3, 1));
        o.feed = Some(Ratio::new(1000, 1));
        let s = derive(&o).unwrap();
        assert!(close(s.counts_per_rev, 1000.0));
        assert!(close(s.increments_per_count, 12.288));
        o.feed = Some(Ratio::new(1, 1));
        let s = derive(&o).unwrap();
        assert!(close(s.counts_per_rev, 1.0));
    }

    #[test]
    fn angle_units() {
        let mut o = objs((4096, 1));
        o.si_position = Some(0xFF41_0000); // tenths of a degree
        assert!(close(derive(&o).unwrap().counts_per_rev, 3600.0));
        o.si_position = Some(0xFD10_0000); // milliradians
        assert!(close(derive(&o).unwrap().counts_per_rad, 1000.0));
        o.si_position = Some(0xFCB4_0000); // 10⁻⁴ revolution
        assert!(close(derive(&o).unwrap().counts_per_rev, 10_000.0));
        o.feed = Some(Ratio::new(1, 1));
        assert!(derive(&o).is_ok());
        o.feed = Some(Ratio::new(2, 1));
        let e = derive(&o).unwrap_err();
        assert_eq!(e.object, (FEED_CONSTANT, 1));
        assert!(e.to_string().contains("0x6092"));
        o.feed = None;
        o.si_position = Some(0x0000_0000);
        assert!(close(derive(&o).unwrap().counts_per_rev, 4096.0));
    }

    #[test]
    fn refusals_name_the_object() {
        let mut o = objs((4096, 1));
        o.si_position = Some(0xFD01_0000); // mm
        let e = derive(&o).unwrap_err();
        assert_eq!(e.object, (SI_UNIT_POSITION, 0));
        assert!(e.to_string().contains("metre"));
        o.si_position = Some(0x00AC_0000);
        let e = derive(&o).unwrap_err();
        assert_eq!(e.object, (SI_UNIT_POSITION, 0));
        assert!(e.to_string().contains("0xAC"));
        let e = derive(&objs((0, 1))).unwrap_err();
        assert_eq!(e.object, (POSITION_ENCODER_RESOLUTION, 1));
        assert!(e.to_string().contains("0x608F"));
        let mut o = objs((4096, 1));
        o.gear = Some(Ratio::new(3, 0));
        let e = derive(&o).unwrap_err();
        assert_eq!(e.object, (GEAR_RATIO, 1));
        assert!(e.to_string().contains("0x6091"));
        let mut o = objs((4096, 1));
        o.feed = Some(Ratio::new(0, 1));
        assert_eq!(derive(&o).unwrap_err().object, (FEED_CONSTANT, 1));
    }
}
