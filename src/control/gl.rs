//! Grünwald–Letnikov differintegration with a fixed memory: the weights of eq. (5) and a
//! differintegrator that keeps the last `memory` samples in a ring buffer.
//!
//! `D^α x(kT_s) ≈ T_s^{−α} Σ_{j<memory} w_j x_{k−j}` with `w_0 = 1`, `w_j = (1 − (α+1)/j) w_{j−1}`;
//! samples before the first one are 0. α > 0 differentiates, α < 0 integrates.
//!
//! The history is a *doubled* ring buffer: every sample is written at slot `i` and `i + memory`,
//! so the last `memory` samples are always one contiguous slice, and the weights are stored
//! reversed (and pre-multiplied by `T_s^{−α}`) to match it. A step is therefore two stores and one
//! linear dot product with independent accumulators that the compiler vectorises; it never
//! allocates and never branches on how much history there is. Everything that allocates happens
//! in [`Differintegrator::new`].

use thiserror::Error;

/// Largest memory a [`Differintegrator`] accepts, taps.
pub const MAX_MEMORY: usize = 1 << 16;

/// Why a differintegrator cannot be built.
#[derive(Debug, Error, Clone, PartialEq)]
pub enum GlError {
    /// `memory` outside `1 ..= MAX_MEMORY`.
    #[error("memory must be 1 … {MAX_MEMORY} taps, got {0}")]
    Memory(usize),
    /// The order is not finite.
    #[error("the order α must be finite, got {0}")]
    Order(f64),
    /// The sampling period is not positive and finite.
    #[error("the sampling period must be positive and finite, got {0} s")]
    Period(f64),
    /// Weights can only be exchanged between operators of equal memory and period.
    #[error("differintegrators differ in memory or period")]
    Mismatch,
}

/// The first `n` Grünwald–Letnikov weights of order `alpha`, eq. (5):
/// `w_0 = 1`, `w_j = (1 − (α+1)/j)·w_{j−1}`, i.e. `w_j = (−1)^j·C(α, j)`.
pub fn gl_weights(alpha: f64, n: usize) -> Vec<f64> {
    let mut w = Vec::with_capacity(n);
    let mut prev = 1.0;
    for j in 0..n {
        if j > 0 {
            prev *= 1.0 - (alpha + 1.0) / j as f64;
        }
        w.push(prev);
    }
    w
}

/// A fixed-memory Grünwald–Letnikov operator `D^α` sampled every `period` seconds.
///
/// Clone allocates (it copies the buffers); nothing else after [`Differintegrator::new`] does.
#[derive(Debug, Clone)]
pub struct Differintegrator {
    alpha: f64,
    period: f64,
    memory: usize,
    /// `pad` zeros, then `T_s^{−α}·w_{memory−1−i}`: reversed, scaled weights, `padded` long.
    rev: Box<[f64]>,
    /// `pad + 2·memory` samples: ring slot i lives at `pad + i` and `pad + i + memory`, so
    /// `buf[pos .. pos + padded]` is the history oldest → newest behind `pad` samples that meet
    /// zero weights.
    buf: Box<[f64]>,
    /// `memory` rounded up to a multiple of [`SHORT_LANES`] or [`LANES`]: every dot product has
    /// this length.
    padded: usize,
    /// The ring slot the next sample goes to.
    pos: usize,
    /// Use the AVX2 + FMA dot product (detected once here rather than at every step).
    simd: bool,
}

/// `Σ a_i b_i` over equal-length slices, with sixteen independent accumulators so the loop
/// vectorises (floating-point addition is not associative, so a single accumulator would not).
/// Lanes are reduced pairwise in order so the compiler keeps them contiguous (no shuffles).
#[inline(always)]
fn dot_body<const L: usize>(a: &[f64], b: &[f64]) -> f64 {
    let n = a.len().min(b.len());
    let (a, b) = (&a[..n], &b[..n]);
    let mut acc = [0.0f64; L];
    let ca = a.chunks_exact(L);
    let cb = b.chunks_exact(L);
    let (ra, rb) = (ca.remainder(), cb.remainder());
    for (x, y) in ca.zip(cb) {
        for l in 0..L {
            acc[l] += x[l] * y[l];
        }
    }
    let mut tail = 0.0;
    for (x, y) in ra.iter().zip(rb) {
        tail += x * y;
    }
    let mut w = L;
    while w > 1 {
        w /= 2;
        for l in 0..w {
            acc[l] += acc[l + w];
        }
    }
    acc[0] + tail
}

/// `(Σ a_i h_i, Σ b_i h_i)` in one pass over `h`: each sum is accumulated exactly as
/// [`dot_body`] accumulates it (same lanes, same order), so each equals its own `dot_body`.
#[inline(always)]
fn dot2_body<const L: usize>(a: &[f64], b: &[f64], h: &[f64]) -> (f64, f64) {
    let n = a.len().min(b.len()).min(h.len());
    let (a, b, h) = (&a[..n], &b[..n], &h[..n]);
    let mut acc_a = [0.0f64; L];
    let mut acc_b = [0.0f64; L];
    let (ca, cb, ch) = (a.chunks_exact(L), b.chunks_exact(L), h.chunks_exact(L));
    let (ra, rb, rh) = (ca.remainder(), cb.remainder(), ch.remainder());
    for ((x, y), z) in ca.zip(cb).zip(ch) {
        for l in 0..L {
            acc_a[l] += x[l] * z[l];
            acc_b[l] += y[l] * z[l];
        }
    }
    let (mut tail_a, mut tail_b) = (0.0, 0.0);
    for ((x, y), z) in ra.iter().zip(rb).zip(rh) {
        tail_a += x * z;
        tail_b += y * z;
    }
    let mut w = L;
    while w > 1 {
        w /= 2;
        for l in 0..w {
            acc_a[l] += acc_a[l + w];
            acc_b[l] += acc_b[l + w];
        }
    }
    (acc_a[0] + tail_a, acc_b[0] + tail_b)
}

/// Sixteen lanes of `Σ x_i y_i` as four AVX2 registers and the scalar tail, reduced in the order
/// [`dot_avx2_fma`] and [`dot2_avx2_fma`] share.
///
/// # Safety
/// AVX2 and FMA must be available.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
unsafe fn reduce_avx2(acc: [std::arch::x86_64::__m256d; 4]) -> f64 {
    use std::arch::x86_64::*;
    let s = _mm256_add_pd(_mm256_add_pd(acc[0], acc[1]), _mm256_add_pd(acc[2], acc[3]));
    let h = _mm_add_pd(_mm256_castpd256_pd128(s), _mm256_extractf128_pd(s, 1));
    _mm_cvtsd_f64(_mm_add_sd(h, _mm_unpackhi_pd(h, h)))
}

/// [`dot2_body`] with AVX2 and FMA: each sum is exactly what [`dot_avx2_fma`] gives for it, and
/// `h` is loaded once for both.
///
/// # Safety
/// The CPU must support AVX2 and FMA (checked once, in [`Differintegrator::new`]).
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
unsafe fn dot2_avx2_fma(a: &[f64], b: &[f64], h: &[f64]) -> (f64, f64) {
    use std::arch::x86_64::*;
    let n = a.len().min(b.len()).min(h.len());
    let chunks = n / LANES;
    let (pa, pb, ph) = (a.as_ptr(), b.as_ptr(), h.as_ptr());
    // SAFETY: every load reads 4 f64 at offsets < chunks·16 ≤ n, inside all three slices;
    // unaligned loads have no alignment requirement; the features are guaranteed by the caller.
    unsafe {
        let mut acc_a = [_mm256_setzero_pd(); 4];
        let mut acc_b = [_mm256_setzero_pd(); 4];
        for c in 0..chunks {
            let o = c * LANES;
            for l in 0..4 {
                let z = _mm256_loadu_pd(ph.add(o + 4 * l));
                let x = _mm256_loadu_pd(pa.add(o + 4 * l));
                let y = _mm256_loadu_pd(pb.add(o + 4 * l));
                acc_a[l] = _mm256_fmadd_pd(x, z, acc_a[l]);
                acc_b[l] = _mm256_fmadd_pd(y, z, acc_b[l]);
            }
        }
        let (mut total_a, mut total_b) = (reduce_avx2(acc_a), reduce_avx2(acc_b));
        for i in chunks * LANES..n {
            total_a += a[i] * h[i];
            total_b += b[i] * h[i];
        }
        (total_a, total_b)
    }
}

/// The dot product with 256-bit AVX2 registers and fused multiply-adds: four independent
/// accumulators of four lanes, the same sixteen lanes as [`dot_body`].
///
/// # Safety
/// The CPU must support AVX2 and FMA (checked once, in [`Differintegrator::new`]).
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
unsafe fn dot_avx2_fma(a: &[f64], b: &[f64]) -> f64 {
    use std::arch::x86_64::*;
    let n = a.len().min(b.len());
    let chunks = n / LANES;
    let (pa, pb) = (a.as_ptr(), b.as_ptr());
    // SAFETY: every load reads 4 f64 at offsets < chunks·16 ≤ n, inside both slices; unaligned
    // loads have no alignment requirement; the features are guaranteed by the caller.
    unsafe {
        let mut acc = [_mm256_setzero_pd(); 4];
        for c in 0..chunks {
            let o = c * LANES;
            for (l, v) in acc.iter_mut().enumerate() {
                let x = _mm256_loadu_pd(pa.add(o + 4 * l));
                let y = _mm256_loadu_pd(pb.add(o + 4 * l));
                *v = _mm256_fmadd_pd(x, y, *v);
            }
        }
        let mut total = reduce_avx2(acc);
        for i in chunks * LANES..n {
            total += a[i] * b[i];
        }
        total
    }
}

/// Dot products of long memories run over a multiple of this many lanes (the accumulators of
/// [`dot_body`] and of the AVX2 path).
const LANES: usize = 16;

/// Short memories (below [`SIMD_MIN_MEMORY`]) are padded to a multiple of this many lanes only:
/// the paper's 6 taps then cost an 8-long dot product, not a 16-long one.
const SHORT_LANES: usize = 4;

/// Memories from which the AVX2 dot product is used (it cannot be inlined into the step).
const SIMD_MIN_MEMORY: usize = 64;

fn padded(memory: usize) -> usize {
    if memory < SIMD_MIN_MEMORY {
        memory.div_ceil(SHORT_LANES) * SHORT_LANES
    } else {
        memory.div_ceil(LANES) * LANES
    }
}

/// Whether the AVX2/FMA dot product may be used on this CPU.
fn simd_available() -> bool {
    #[cfg(target_arch = "x86_64")]
    {
        std::arch::is_x86_feature_detected!("avx2") && std::arch::is_x86_feature_detected!("fma")
    }
    #[cfg(not(target_arch = "x86_64"))]
    {
        false
    }
}

/// Memories of 5 to 8 taps (the paper's 6) are padded to 8: a slice of that length as an array,
/// so the dot products over it are unrolled with no length checks (the same sums, the same order).
#[inline(always)]
fn paper_size(s: &[f64]) -> Option<&[f64; 2 * SHORT_LANES]> {
    s.try_into().ok()
}

#[inline]
fn dot(simd: bool, a: &[f64], b: &[f64]) -> f64 {
    #[cfg(target_arch = "x86_64")]
    if simd {
        // SAFETY: `simd` is true only when `simd_available()` found AVX2 and FMA.
        return unsafe { dot_avx2_fma(a, b) };
    }
    let _ = simd;
    if let (Some(a), Some(b)) = (paper_size(a), paper_size(b)) {
        return dot_body::<SHORT_LANES>(a, b);
    }
    if a.len() < SIMD_MIN_MEMORY {
        dot_body::<SHORT_LANES>(a, b)
    } else {
        dot_body::<LANES>(a, b)
    }
}

#[inline]
fn dot2(simd: bool, a: &[f64], b: &[f64], h: &[f64]) -> (f64, f64) {
    #[cfg(target_arch = "x86_64")]
    if simd {
        // SAFETY: `simd` is true only when `simd_available()` found AVX2 and FMA.
        return unsafe { dot2_avx2_fma(a, b, h) };
    }
    let _ = simd;
    if let (Some(a), Some(b), Some(h)) = (paper_size(a), paper_size(b), paper_size(h)) {
        return dot2_body::<SHORT_LANES>(a, b, h);
    }
    if a.len() < SIMD_MIN_MEMORY {
        dot2_body::<SHORT_LANES>(a, b, h)
    } else {
        dot2_body::<LANES>(a, b, h)
    }
}

impl Differintegrator {
    /// `D^alpha` with `memory` taps (1 ..= [`MAX_MEMORY`]) at sampling period `period` seconds,
    /// with an all-zero history.
    pub fn new(alpha: f64, period: f64, memory: usize) -> Result<Self, GlError> {
        if memory == 0 || memory > MAX_MEMORY {
            return Err(GlError::Memory(memory));
        }
        if !alpha.is_finite() {
            return Err(GlError::Order(alpha));
        }
        if !(period.is_finite() && period > 0.0) {
            return Err(GlError::Period(period));
        }
        Ok(Self {
            alpha,
            period,
            memory,
            rev: Self::reversed_weights(alpha, period, memory),
            buf: vec![0.0; padded(memory) - memory + 2 * memory].into_boxed_slice(),
            padded: padded(memory),
            pos: 0,
            // Below SIMD_MIN_MEMORY the inlined portable loop beats a call into the AVX2 path.
            simd: memory >= SIMD_MIN_MEMORY && simd_available(),
        })
    }

    fn reversed_weights(alpha: f64, period: f64, memory: usize) -> Box<[f64]> {
        let scale = period.powf(-alpha);
        let mut w = vec![0.0; padded(memory) - memory];
        w.extend(gl_weights(alpha, memory).iter().rev().map(|v| v * scale));
        w.into_boxed_slice()
    }

    /// Exchange weights (and hence orders) with `other`, keeping each one's history, so a change
    /// of order applies the new weights to the same past samples. Never allocates; both must
    /// have the same memory and period.
    pub fn exchange_weights(&mut self, other: &mut Self) -> Result<(), GlError> {
        if self.memory != other.memory || self.period.to_bits() != other.period.to_bits() {
            return Err(GlError::Mismatch);
        }
        std::mem::swap(&mut self.rev, &mut other.rev);
        std::mem::swap(&mut self.alpha, &mut other.alpha);
        Ok(())
    }

    /// The order α.
    pub fn alpha(&self) -> f64 {
        self.alpha
    }

    /// The sampling period, s.
    pub fn period(&self) -> f64 {
        self.period
    }

    /// The number of taps.
    pub fn memory(&self) -> usize {
        self.memory
    }

    /// Take sample `x` and return `T_s^{−α} Σ_{j<memory} w_j x_{k−j}`.
    #[inline]
    pub fn step(&mut self, x: f64) -> f64 {
        self.push(x);
        self.output()
    }

    /// The value [`step`](Self::step)`(x)` would return, without taking the sample.
    /// (`&mut` because it writes `x` where the push would put it and restores the slot after.)
    #[inline]
    pub fn output_with(&mut self, x: f64) -> f64 {
        // After the push the window is buf[pos+1 .. pos+1+padded], x last at pad+pos+memory;
        // the slot it takes holds the sample the push discards.
        let last = self.buf.len() - self.memory + self.pos;
        let kept = std::mem::replace(&mut self.buf[last], x);
        let y = dot(
            self.simd,
            &self.rev,
            &self.buf[self.pos + 1..self.pos + 1 + self.padded],
        );
        self.buf[last] = kept;
        y
    }

    /// `(self.step(x), twin.output_with(x))`, the second computed from `self`'s history when
    /// `same_history` says that `twin`'s last `memory − 1` samples are `self`'s (then both
    /// windows hold the same samples once `x` is in, and one pass over them gives both outputs,
    /// each bit for bit what its own call gives). `same_history` is the caller's promise; it is
    /// ignored when the memories or periods differ.
    #[inline]
    pub fn step_and_peek(&mut self, x: f64, twin: &mut Self, same_history: bool) -> (f64, f64) {
        let shared = same_history
            && twin.memory == self.memory
            && twin.simd == self.simd
            && twin.period.to_bits() == self.period.to_bits();
        if !shared {
            let y = self.step(x);
            return (y, twin.output_with(x));
        }
        self.push(x);
        let (y, peek) = dot2(
            self.simd,
            &self.rev,
            &twin.rev,
            &self.buf[self.pos..self.pos + self.padded],
        );
        debug_assert_eq!(
            peek.to_bits(),
            twin.output_with(x).to_bits(),
            "step_and_peek: the twin's history is not this one's"
        );
        (y, peek)
    }

    /// Take sample `x` without computing the output.
    #[inline]
    pub fn push(&mut self, x: f64) {
        let m = self.memory;
        let first = self.padded - m + self.pos;
        self.buf[first] = x;
        self.buf[first + m] = x;
        self.pos = if self.pos + 1 == m { 0 } else { self.pos + 1 };
    }

    /// The output for the samples taken so far (what the last [`step`](Self::step) returned; 0
    /// before any).
    #[inline]
    pub fn output(&self) -> f64 {
        // The last sample went to slot pos−1, so the window is buf[pos .. pos+m].
        dot(
            self.simd,
            &self.rev,
            &self.buf[self.pos..self.pos + self.padded],
        )
    }

    /// Forget the history (all past samples 0).
    pub fn reset(&mut self) {
        self.fill(0.0);
    }

    /// Make every remembered sample equal to `x`, as if `x` had been applied for `memory` steps.
    pub fn fill(&mut self, x: f64) {
        self.buf.iter_mut().for_each(|v| *v = x);
        self.pos = 0;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn weights_of_integer_orders() {
        assert_eq!(gl_weights(1.0, 4), vec![1.0, -1.0, 0.0, 0.0]);
        assert_eq!(gl_weights(-1.0, 4), vec![1.0, 1.0, 1.0, 1.0]);
        assert_eq!(gl_weights(2.0, 4), vec![1.0, -2.0, 1.0, 0.0]);
        assert!(gl_weights(0.5, 0).is_empty());
    }

    #[test]
    fn ring_buffer_matches_direct_sum_across_wraps() {
        for m in [1, 7, 16, 17, 37] {
            ring_case(m);
        }
    }

    fn ring_case(m: usize) {
        let (alpha, ts) = (0.5, 0.01);
        let w = gl_weights(alpha, m);
        let mut d = Differintegrator::new(alpha, ts, m).unwrap();
        let xs: Vec<f64> = (0..120).map(|k| ((k * 7919) % 13) as f64 - 6.0).collect();
        for k in 0..xs.len() {
            let peek = d.output_with(xs[k]);
            let y = d.step(xs[k]);
            let direct: f64 =
                (0..m.min(k + 1)).map(|j| w[j] * xs[k - j]).sum::<f64>() * ts.powf(-alpha);
            assert!(
                (y - direct).abs() < 1e-12 * direct.abs().max(1.0),
                "m={m} k={k}"
            );
            assert_eq!(peek.to_bits(), y.to_bits());
            assert_eq!(d.output().to_bits(), y.to_bits());
        }
    }

    #[test]
    fn both_dot_products_agree_with_the_naive_sum() {
        for n in [0, 16, 32, 4096] {
            let a: Vec<f64> = (0..n).map(|i| ((i * 37) % 11) as f64 - 5.0).collect();
            let b: Vec<f64> = (0..n).map(|i| 1.0 / (i as f64 + 1.0)).collect();
            let naive: f64 = a.iter().zip(&b).map(|(x, y)| x * y).sum();
            let tol = 1e-12 * a.iter().zip(&b).map(|(x, y)| (x * y).abs()).sum::<f64>();
            assert!((dot(false, &a, &b) - naive).abs() <= tol, "portable n={n}");
            if simd_available() {
                assert!((dot(true, &a, &b) - naive).abs() <= tol, "avx2 n={n}");
            }
        }
    }

    #[test]
    fn step_and_peek_is_the_two_calls_bit_for_bit() {
        // Short (portable) and long (AVX2 where present) memories; the twin takes every sample
        // the operator takes, so their histories agree and the shared pass is used.
        for m in [1, 6, 63, 64, 100, 4096] {
            let (mut a, mut b) = (
                Differintegrator::new(0.5, 0.006, m).unwrap(),
                Differintegrator::new(-0.5, 0.006, m).unwrap(),
            );
            let (mut a2, mut b2) = (a.clone(), b.clone());
            for k in 0..(2 * m + 40) {
                let x = ((k * 7919) % 13) as f64 * 0.37 - 2.0;
                let (y, peek) = a.step_and_peek(x, &mut b, true);
                assert_eq!(y.to_bits(), a2.step(x).to_bits(), "m={m} k={k}");
                assert_eq!(peek.to_bits(), b2.output_with(x).to_bits(), "m={m} k={k}");
                b.push(x);
                b2.push(x);
            }
        }
    }

    #[test]
    fn both_pair_dot_products_agree_with_the_single_ones() {
        for n in [0, 3, 8, 16, 40, 4096] {
            let a: Vec<f64> = (0..n).map(|i| ((i * 37) % 11) as f64 - 5.0).collect();
            let b: Vec<f64> = (0..n).map(|i| 1.0 / (i as f64 + 1.0)).collect();
            let h: Vec<f64> = (0..n).map(|i| ((i * 13) % 7) as f64 * 0.5 - 1.0).collect();
            let simds: &[bool] = if simd_available() {
                &[false, true]
            } else {
                &[false]
            };
            for &simd in simds {
                let (x, y) = dot2(simd, &a, &b, &h);
                assert_eq!(
                    x.to_bits(),
                    dot(simd, &a, &h).to_bits(),
                    "n={n} simd={simd}"
                );
                assert_eq!(
                    y.to_bits(),
                    dot(simd, &b, &h).to_bits(),
                    "n={n} simd={simd}"
                );
            }
        }
    }

    #[test]
    fn one_tap_is_a_gain() {
        let mut d = Differintegrator::new(-0.5, 0.04, 1).unwrap();
        assert!((d.step(3.0) - 3.0 * 0.2).abs() < 1e-15);
        assert!((d.step(-1.0) + 0.2).abs() < 1e-15);
    }

    #[test]
    fn bad_arguments_are_refused() {
        assert_eq!(
            Differintegrator::new(0.5, 0.01, 0).unwrap_err(),
            GlError::Memory(0)
        );
        assert!(Differintegrator::new(0.5, 0.01, MAX_MEMORY + 1).is_err());
        assert!(Differintegrator::new(0.5, 0.0, 6).is_err());
        assert!(Differintegrator::new(f64::NAN, 0.01, 6).is_err());
    }
}
