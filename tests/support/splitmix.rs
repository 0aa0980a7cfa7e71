//! The virtual drive's SYNC drops replayed from its seed: SplitMix64 (Steele, Lea and Flood 2014;
//! Vigna's reference constants), written out again here from its published constants, not taken
//! from the rotor's code.

use std::collections::BTreeSet;

/// SplitMix64, uniform in [0, 1) from the top 53 bits: the draws a virtual drive seeded with
/// `seed` makes, one per SYNC received when only SYNCs are dropped.
pub struct SplitMix64(pub u64);

impl SplitMix64 {
    pub fn unit(&mut self) -> f64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^= z >> 31;
        (z >> 11) as f64 / (1u64 << 53) as f64
    }
}

/// The cycles (0-based; the virtual drive's first SYNC is the cycle's first: bring-up sends
/// none) whose SYNC a drive seeded with `seed` drops at `rate`, among the first `cycles`, from
/// cycle `from` on. The cycle counts an axis's missed exchanges once it runs its law, after
/// the drive reached Operation enabled (a drop while enabling only delays it).
pub fn dropped_syncs(seed: u64, rate: f64, cycles: u64, from: u64) -> BTreeSet<u64> {
    let mut g = SplitMix64(seed);
    (0..cycles)
        .filter(|_| g.unit() < rate)
        .filter(|&k| k >= from)
        .collect()
}
