//! Conversions at the CANopen boundary, the only place where counts and per mille exist:
//! encoder counts (i32, wrapping) → unwrapped counts (i64) → radians, and torque in N·m →
//! per mille of the rated torque (i16, object 0x6071) and back.
//!
//! Everything inside fracaxis is SI; these small functions are shared by the host drive driver,
//! the virtual rotor and the simulation's quantisation model, so all three round alike.
//! Pure and allocation-free.

use std::f64::consts::TAU;

/// Radians of one encoder count.
#[inline]
pub fn rad_per_count(counts_per_rev: u32) -> f64 {
    TAU / counts_per_rev as f64
}

/// Counts (unwrapped) to radians.
#[inline]
pub fn counts_to_rad(counts: i64, counts_per_rev: u32) -> f64 {
    counts as f64 * rad_per_count(counts_per_rev)
}

/// Radians to the i32 position a drive reports (0x6064): rounded to the nearest count, wrapping
/// modulo 2³² as a real encoder register does.
#[inline]
pub fn rad_to_wrapped_counts(rad: f64, counts_per_rev: u32) -> i32 {
    let c = (rad / rad_per_count(counts_per_rev)).round();
    // Wrap through i64 (exact for |c| < 2⁶³) rather than saturate.
    (c as i64) as i32
}

/// Torque (N·m) to per mille of `rated` (N·m), rounded to the nearest and saturated to ±`limit`
/// per mille (a drive limits to 0x6072; use `i16::MAX` for none). NaN maps to 0.
#[inline]
pub fn torque_to_per_mille(torque: f64, rated: f64, limit: u16) -> i16 {
    let limit = limit.min(i16::MAX as u16) as f64;
    let pm = (torque / rated * 1000.0).round();
    if pm.is_nan() {
        0
    } else {
        pm.clamp(-limit, limit) as i16
    }
}

/// Per mille of `rated` (N·m) to torque, N·m.
#[inline]
pub fn per_mille_to_torque(per_mille: i16, rated: f64) -> f64 {
    per_mille as f64 * rated / 1000.0
}

/// Turns the wrapping i32 position register into a continuous i64 count. Correct as long as the
/// axis moves less than 2³¹ counts between two readings.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct Unwrapper {
    last: Option<i32>,
    total: i64,
}

impl Unwrapper {
    /// Start unwrapping; the first reading is taken as is.
    pub fn new() -> Self {
        Self::default()
    }

    /// Feed one reading, get the unwrapped count.
    #[inline]
    pub fn update(&mut self, raw: i32) -> i64 {
        match self.last {
            None => self.total = raw as i64,
            Some(last) => self.total += raw.wrapping_sub(last) as i64,
        }
        self.last = Some(raw);
        self.total
    }

    /// The unwrapped count of the last reading (0 before the first).
    pub fn total(&self) -> i64 {
        self.total
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn one_revolution_is_tau() {
        assert!((counts_to_rad(1 << 20, 1 << 20) - TAU).abs() < 1e-12);
        assert_eq!(rad_to_wrapped_counts(TAU, 1 << 20), 1 << 20);
    }

    #[test]
    fn unwrap_across_the_i32_boundary_both_ways() {
        let mut u = Unwrapper::new();
        assert_eq!(u.update(i32::MAX - 5), i32::MAX as i64 - 5);
        assert_eq!(u.update(i32::MIN + 4), i32::MAX as i64 + 5);
        assert_eq!(u.update(i32::MAX - 5), i32::MAX as i64 - 5);
    }

    #[test]
    fn wrapped_counts_follow_modular_arithmetic() {
        // 2^31 counts past the origin wraps to i32::MIN.
        let cpr = 1 << 20;
        let rad = counts_to_rad(1 << 31, cpr);
        assert_eq!(rad_to_wrapped_counts(rad, cpr), i32::MIN);
    }

    #[test]
    fn per_mille_rounds_and_saturates() {
        assert_eq!(torque_to_per_mille(0.34, 3.4, 1000), 100);
        assert_eq!(torque_to_per_mille(0.00169, 3.4, 1000), 0);
        assert_eq!(torque_to_per_mille(0.00171, 3.4, 1000), 1);
        assert_eq!(torque_to_per_mille(-100.0, 3.4, 1500), -1500);
        assert_eq!(torque_to_per_mille(f64::NAN, 3.4, 1000), 0);
        assert_eq!(torque_to_per_mille(1e9, 3.4, u16::MAX), i16::MAX);
        assert!((per_mille_to_torque(-250, 3.4) + 0.85).abs() < 1e-12);
    }
}
