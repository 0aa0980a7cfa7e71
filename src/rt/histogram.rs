//! A fixed-size, log-linear latency histogram that never allocates after it is built.
//!
//! Values are nanoseconds (`u64`). The layout is the one HDR histograms use, with 7 significant
//! bits: values below 128 ns each have their own bucket; above that, every power-of-two range
//! `[2^e, 2^(e+1))` is split into 128 equal buckets, up to `2^30` ns ≈ 1.07 s. A bucket is therefore
//! never wider than 1/128 of its lower edge: 8 ns around 1 µs, 8 µs around 1 ms — the reported
//! percentiles are within 0.8 % of the exact order statistics (see the tests). Values of `2^30` ns
//! and more go into one overflow bucket; `min`, `max` and the sum are kept exactly for every value.
//!
//! The counts live in one boxed array of [`BUCKETS`] `u64`s (≈ 24 KiB), allocated by
//! [`LatencyHistogram::new`]. [`record`](LatencyHistogram::record) is a few integer operations and
//! one increment: no allocation, lock, branch on the heap's state or system call, so the real-time
//! loop can call it every cycle. Reading (percentiles, serialisation) is meant for the non-RT side.
//!
//! Written here rather than taken from `hdrhistogram` so that "record never allocates" is a property
//! of twenty visible lines rather than of a crate's auto-resize setting.

use serde::ser::{SerializeStruct, Serializer};
use serde::Serialize;

/// Significant bits of the bucket layout: 2^7 = 128 sub-buckets per octave.
const SIG_BITS: u32 = 7;
/// Sub-buckets per octave (and the count of exact buckets at the bottom).
const SUB: usize = 1 << SIG_BITS;
/// Values `< 2^MAX_EXP` ns are bucketed; larger ones go to the overflow bucket.
const MAX_EXP: u32 = 30;
/// Number of buckets, the overflow bucket included.
pub const BUCKETS: usize = SUB + (MAX_EXP - SIG_BITS) as usize * SUB + 1;
/// Index of the overflow bucket.
const OVERFLOW: usize = BUCKETS - 1;
/// The smallest value that lands in the overflow bucket: 2^30 ns ≈ 1.074 s.
pub const OVERFLOW_NS: u64 = 1 << MAX_EXP;

/// A fixed-size log-linear histogram of nanosecond values (see the module docs).
#[derive(Clone, PartialEq, Eq)]
pub struct LatencyHistogram {
    counts: Box<[u64; BUCKETS]>,
    count: u64,
    min: u64,
    max: u64,
    sum: u128,
}

impl std::fmt::Debug for LatencyHistogram {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("LatencyHistogram")
            .field("count", &self.count)
            .field("min", &self.min())
            .field("max", &self.max())
            .field("p50", &self.percentile(50.0))
            .field("p99", &self.percentile(99.0))
            .finish()
    }
}

impl Default for LatencyHistogram {
    fn default() -> Self {
        Self::new()
    }
}

/// The bucket a value falls in.
#[inline]
fn bucket_of(v: u64) -> usize {
    if v < SUB as u64 {
        return v as usize;
    }
    let e = 63 - v.leading_zeros(); // floor(log2 v) ≥ SIG_BITS
    if e >= MAX_EXP {
        return OVERFLOW;
    }
    let shift = e - SIG_BITS;
    let mantissa = (v >> shift) as usize - SUB; // 0 … SUB−1
    SUB + shift as usize * SUB + mantissa
}

/// The smallest and largest value of a bucket (inclusive).
fn bucket_bounds(i: usize) -> (u64, u64) {
    if i < SUB {
        return (i as u64, i as u64);
    }
    if i >= OVERFLOW {
        return (OVERFLOW_NS, u64::MAX);
    }
    let shift = ((i - SUB) / SUB) as u32;
    let mantissa = ((i - SUB) % SUB) as u64;
    let lo = (SUB as u64 + mantissa) << shift;
    (lo, lo + (1u64 << shift) - 1)
}

impl LatencyHistogram {
    /// An empty histogram. This is the only allocation the histogram ever makes.
    pub fn new() -> Self {
        let counts: Box<[u64; BUCKETS]> = vec![0u64; BUCKETS]
            .into_boxed_slice()
            .try_into()
            .expect("a boxed slice of BUCKETS elements converts to a boxed array of BUCKETS");
        Self {
            counts,
            count: 0,
            min: u64::MAX,
            max: 0,
            sum: 0,
        }
    }

    /// Records one value (ns). Allocation-free, lock-free, constant time.
    #[inline]
    pub fn record(&mut self, value_ns: u64) {
        self.counts[bucket_of(value_ns)] += 1;
        self.count += 1;
        self.sum += value_ns as u128;
        if value_ns < self.min {
            self.min = value_ns;
        }
        if value_ns > self.max {
            self.max = value_ns;
        }
    }

    /// Empties the histogram without freeing or allocating.
    pub fn reset(&mut self) {
        self.counts.fill(0);
        self.count = 0;
        self.min = u64::MAX;
        self.max = 0;
        self.sum = 0;
    }

    /// Number of recorded values.
    pub fn count(&self) -> u64 {
        self.count
    }

    /// The smallest recorded value (exact), or `None` if empty.
    pub fn min(&self) -> Option<u64> {
        (self.count > 0).then_some(self.min)
    }

    /// The largest recorded value (exact), or `None` if empty.
    pub fn max(&self) -> Option<u64> {
        (self.count > 0).then_some(self.max)
    }

    /// The mean of the recorded values (exact up to the f64 rounding), or `None` if empty.
    pub fn mean(&self) -> Option<f64> {
        (self.count > 0).then(|| self.sum as f64 / self.count as f64)
    }

    /// Number of values that reached the overflow bucket (≥ [`OVERFLOW_NS`]).
    pub fn overflowed(&self) -> u64 {
        self.counts[OVERFLOW]
    }

    /// The value at percentile `p` (0–100): the upper edge of the bucket holding the
    /// `⌈p/100 · count⌉`-th smallest value (at least the first), clamped to the exact `max`; so it is
    /// never below the exact order statistic and at most 1/128 of it above. `p = 0` gives the exact
    /// minimum. `None` if the histogram is empty or `p` is not in `0..=100`.
    pub fn percentile(&self, p: f64) -> Option<u64> {
        if self.count == 0 || !(0.0..=100.0).contains(&p) {
            return None;
        }
        if p == 0.0 {
            return Some(self.min);
        }
        let rank = ((p / 100.0) * self.count as f64).ceil() as u64;
        let rank = rank.clamp(1, self.count);
        let mut seen = 0u64;
        for (i, &c) in self.counts.iter().enumerate() {
            seen += c;
            if seen >= rank {
                let (_, hi) = bucket_bounds(i);
                return Some(hi.min(self.max).max(self.min));
            }
        }
        Some(self.max)
    }

    /// Adds every value of `other` to `self` (the histogram of the union of both sample sets).
    pub fn merge(&mut self, other: &LatencyHistogram) {
        for (a, b) in self.counts.iter_mut().zip(other.counts.iter()) {
            *a += *b;
        }
        self.count += other.count;
        self.sum += other.sum;
        self.min = self.min.min(other.min);
        self.max = self.max.max(other.max);
    }

    /// The non-empty buckets as `(lowest value, highest value, count)`, in increasing order.
    pub fn buckets(&self) -> impl Iterator<Item = (u64, u64, u64)> + '_ {
        self.counts
            .iter()
            .enumerate()
            .filter(|(_, &c)| c > 0)
            .map(|(i, &c)| {
                let (lo, hi) = bucket_bounds(i);
                (lo, hi, c)
            })
    }

    /// The summary figures (count, min, max, mean, p50 … p99.99), all in ns.
    pub fn summary(&self) -> HistogramSummary {
        HistogramSummary {
            count: self.count,
            min_ns: self.min(),
            max_ns: self.max(),
            mean_ns: self.mean(),
            p50_ns: self.percentile(50.0),
            p90_ns: self.percentile(90.0),
            p99_ns: self.percentile(99.0),
            p99_9_ns: self.percentile(99.9),
            p99_99_ns: self.percentile(99.99),
            overflowed: self.overflowed(),
        }
    }
}

/// Summary figures of a [`LatencyHistogram`], in nanoseconds (`None` when it is empty).
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct HistogramSummary {
    /// Number of values.
    pub count: u64,
    /// Exact minimum.
    pub min_ns: Option<u64>,
    /// Exact maximum.
    pub max_ns: Option<u64>,
    /// Mean.
    pub mean_ns: Option<f64>,
    /// Median.
    pub p50_ns: Option<u64>,
    /// 90th percentile.
    pub p90_ns: Option<u64>,
    /// 99th percentile.
    pub p99_ns: Option<u64>,
    /// 99.9th percentile.
    pub p99_9_ns: Option<u64>,
    /// 99.99th percentile.
    pub p99_99_ns: Option<u64>,
    /// Values ≥ [`OVERFLOW_NS`].
    pub overflowed: u64,
}

/// Serialises as the [`HistogramSummary`] fields plus `buckets`: `[[lo, hi, count], …]` for the
/// non-empty buckets (so a reader can recompute any percentile).
impl Serialize for LatencyHistogram {
    fn serialize<S: Serializer>(&self, serializer: S) -> Result<S::Ok, S::Error> {
        let s = self.summary();
        let buckets: Vec<[u64; 3]> = self.buckets().map(|(l, h, c)| [l, h, c]).collect();
        let mut st = serializer.serialize_struct("LatencyHistogram", 11)?;
        st.serialize_field("count", &s.count)?;
        st.serialize_field("min_ns", &s.min_ns)?;
        st.serialize_field("max_ns", &s.max_ns)?;
        st.serialize_field("mean_ns", &s.mean_ns)?;
        st.serialize_field("p50_ns", &s.p50_ns)?;
        st.serialize_field("p90_ns", &s.p90_ns)?;
        st.serialize_field("p99_ns", &s.p99_ns)?;
        st.serialize_field("p99_9_ns", &s.p99_9_ns)?;
        st.serialize_field("p99_99_ns", &s.p99_99_ns)?;
        st.serialize_field("overflowed", &s.overflowed)?;
        st.serialize_field("buckets", &buckets)?;
        st.end()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A small deterministic generator (SplitMix64) so the tests need no extra crate.
    struct Rng(u64);
    impl Rng {
        fn next(&mut self) -> u64 {
            self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
            let mut z = self.0;
            z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
            z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
            z ^ (z >> 31)
        }
    }

    /// The exact order statistic the histogram's percentile refers to.
    fn exact_percentile(sorted: &[u64], p: f64) -> u64 {
        let n = sorted.len() as u64;
        let rank = ((p / 100.0) * n as f64).ceil().clamp(1.0, n as f64) as usize;
        sorted[rank - 1]
    }

    #[test]
    fn bucket_layout_is_contiguous_and_tight() {
        // Every bucket starts one past the previous one's end, and is at most 1/128 of its lower
        // edge wide.
        let mut expected_lo = 0u64;
        for i in 0..OVERFLOW {
            let (lo, hi) = bucket_bounds(i);
            assert_eq!(lo, expected_lo, "bucket {i}");
            assert!(hi >= lo);
            assert!(hi - lo <= lo / 128, "bucket {i}: [{lo}, {hi}]");
            assert_eq!(bucket_of(lo), i);
            assert_eq!(bucket_of(hi), i);
            expected_lo = hi + 1;
        }
        assert_eq!(expected_lo, OVERFLOW_NS);
        assert_eq!(bucket_of(OVERFLOW_NS), OVERFLOW);
        assert_eq!(bucket_of(u64::MAX), OVERFLOW);
    }

    #[test]
    fn percentiles_agree_with_a_direct_sort() {
        let mut rng = Rng(7);
        // A latency-like mixture: most values 1–20 µs, a tail to 2 ms, a few beyond 1 s.
        let mut samples: Vec<u64> = (0..50_000)
            .map(|i| {
                let r = rng.next();
                match i % 1000 {
                    0 => 1_500_000_000 + r % 1_000_000,
                    1..=20 => 20_000 + r % 2_000_000,
                    _ => 1_000 + r % 19_000,
                }
            })
            .collect();
        samples.extend([0, 1, 127, 128, 129]);
        let mut h = LatencyHistogram::new();
        for &s in &samples {
            h.record(s);
        }
        samples.sort_unstable();
        assert_eq!(h.count(), samples.len() as u64);
        assert_eq!(h.min(), Some(samples[0]));
        assert_eq!(h.max(), Some(*samples.last().unwrap()));
        let mean = samples.iter().map(|&v| v as f64).sum::<f64>() / samples.len() as f64;
        assert!((h.mean().unwrap() - mean).abs() <= 1e-9 * mean);
        assert_eq!(
            h.overflowed(),
            samples.iter().filter(|&&v| v >= OVERFLOW_NS).count() as u64
        );
        for p in [
            0.0, 1.0, 10.0, 50.0, 90.0, 99.0, 99.5, 99.9, 99.95, 99.99, 100.0,
        ] {
            let exact = exact_percentile(&samples, p);
            let got = h.percentile(p).unwrap();
            if exact >= OVERFLOW_NS {
                // Overflow bucket: clamped to the exact max.
                assert!(got >= exact && got <= h.max().unwrap(), "p{p}");
            } else {
                assert!(got >= exact, "p{p}: {got} < exact {exact}");
                assert!(got - exact <= exact / 128, "p{p}: {got} vs exact {exact}");
            }
        }
        assert_eq!(h.percentile(100.0), h.max());
        assert_eq!(h.percentile(0.0), h.min());
    }

    #[test]
    fn small_values_are_exact() {
        let mut h = LatencyHistogram::new();
        let mut v: Vec<u64> = (0..128).rev().collect();
        for &x in &v {
            h.record(x);
        }
        v.sort_unstable();
        for p in [1.0, 25.0, 50.0, 75.0, 99.0] {
            assert_eq!(h.percentile(p).unwrap(), exact_percentile(&v, p));
        }
    }

    #[test]
    fn merge_equals_recording_everything_into_one() {
        let mut rng = Rng(99);
        let (mut a, mut b, mut all) = (
            LatencyHistogram::new(),
            LatencyHistogram::new(),
            LatencyHistogram::new(),
        );
        for i in 0..10_000 {
            let v = rng.next() % 5_000_000;
            if i % 3 == 0 { &mut a } else { &mut b }.record(v);
            all.record(v);
        }
        a.merge(&b);
        assert_eq!(a, all);
        // Merging an empty histogram changes nothing, including min/max.
        let before = a.clone();
        a.merge(&LatencyHistogram::new());
        assert_eq!(a, before);
    }

    #[test]
    fn empty_and_bad_queries_give_none() {
        let mut h = LatencyHistogram::new();
        assert_eq!(h.percentile(50.0), None);
        assert_eq!(h.min(), None);
        assert_eq!(h.mean(), None);
        h.record(5);
        assert_eq!(h.percentile(-1.0), None);
        assert_eq!(h.percentile(100.1), None);
        assert_eq!(h.percentile(f64::NAN), None);
        h.reset();
        assert_eq!(h.count(), 0);
        assert_eq!(h.max(), None);
    }

    #[test]
    fn serialises_summary_and_sparse_buckets() {
        let mut h = LatencyHistogram::new();
        for v in [10u64, 10, 1_000, 2_000_000] {
            h.record(v);
        }
        let j = serde_json::to_value(&h).unwrap();
        assert_eq!(j["count"], 4);
        assert_eq!(j["min_ns"], 10);
        assert_eq!(j["max_ns"], 2_000_000);
        // 1000 = 0b1111101000: e = 9, shift 2, bucket [1000, 1003]; 2e6: e = 20, shift 13.
        let buckets = j["buckets"].as_array().unwrap();
        assert_eq!(buckets.len(), 3);
        assert_eq!(buckets[0], serde_json::json!([10, 10, 2]));
        assert_eq!(buckets[1], serde_json::json!([1000, 1003, 1]));
        let lo = (2_000_000u64 >> 13) << 13;
        assert_eq!(buckets[2], serde_json::json!([lo, lo + 8191, 1]));
    }
}
