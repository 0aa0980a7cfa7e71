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
//! in [`Differintegrator::new`]; a change of order ([`Differintegrator::set_order`]) rewrites the
//! weights in the tables `new` made.
//!
//! From [`SPLIT_MIN_MEMORY`] taps the direct sum is bound by memory traffic (the weights and the
//! window no longer fit in the L1 cache), so it is split: the last 32 taps are summed at every
//! step as above, and the far past is summed ahead of time, a slice at every step, by the
//! private module `control::gl_tail`. The output is the same sum in another order (equal to rounding).
//!
//! [`Differintegrator::step_and_peek`] serves a law with two operators on the same error: while
//! their histories agree it makes one pass over the window for both.
// Unsafe code here: the AVX2 + FMA dot product behind a runtime feature check (`#[target_feature]` functions are unsafe to call); every block says why it is sound (SAFETY).
#![allow(unsafe_code)]

use thiserror::Error;

use super::gl_tail::{Tail, HEAD};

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
    let mut w = vec![0.0; n];
    each_weight(alpha, 1.0, n, |j, v| w[j] = v);
    w
}

/// The first `n` weights of order `alpha` scaled by `T_s^{−α}` (`period`), `w_0` first: what a
/// Grünwald–Letnikov sum multiplies the samples `x_k, x_{k−1}, …` by. The same values, bit for bit,
/// as a [`Differintegrator`] of that order, period and memory uses.
pub fn scaled_gl_weights(alpha: f64, period: f64, n: usize) -> Vec<f64> {
    let mut w = vec![0.0; n];
    each_weight(alpha, period.powf(-alpha), n, |j, v| w[j] = v);
    w
}

/// `put(j, scale·w_j)` for `j < n`, in order: the one recursion every weight table is made by, so
/// that tables written in place (a change of order) equal the ones first built.
#[inline]
fn each_weight(alpha: f64, scale: f64, n: usize, mut put: impl FnMut(usize, f64)) {
    let mut prev = 1.0;
    for j in 0..n {
        if j > 0 {
            prev *= 1.0 - (alpha + 1.0) / j as f64;
        }
        put(j, prev * scale);
    }
}

/// A fixed-memory Grünwald–Letnikov operator `D^α` sampled every `period` seconds.
///
/// Clone allocates (it copies the buffers); nothing else after [`Differintegrator::new`] does.
#[derive(Debug, Clone)]
pub struct Differintegrator {
    alpha: f64,
    period: f64,
    memory: usize,
    /// The weights of the taps summed at every step, reversed and scaled (`T_s^{−α}·w_j`,
    /// oldest sample first): `pad` zeros then all `memory` weights, `padded` long; or, for a
    /// memory split into head and tail, the [`HEAD`] weights of the head.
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
    /// The far past of a long memory (from [`SPLIT_MIN_MEMORY`] taps), summed ahead of time.
    tail: Option<Tail>,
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

/// Memories from which the sum is split into a head summed at every step and a tail summed ahead
/// of time (module `control::gl_tail`): below it both operators' weights and histories fit in the L1
/// cache and the direct sum is faster.
pub const SPLIT_MIN_MEMORY: usize = 1024;

fn padded(memory: usize) -> usize {
    if memory < SIMD_MIN_MEMORY {
        memory.div_ceil(SHORT_LANES) * SHORT_LANES
    } else {
        memory.div_ceil(LANES) * LANES
    }
}

/// Whether the AVX2/FMA dot product may be used on this CPU.
pub(super) fn simd_available() -> bool {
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
pub(super) fn dot(simd: bool, a: &[f64], b: &[f64]) -> f64 {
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
        // Below SIMD_MIN_MEMORY the inlined portable loop beats a call into the AVX2 path.
        let simd = memory >= SIMD_MIN_MEMORY && simd_available();
        // The weight tables are allocated here once, for every order: a change of order
        // (`set_order`) rewrites them in place.
        let (rev_len, tail) = if memory >= SPLIT_MIN_MEMORY {
            (HEAD, Some(Tail::new(memory, simd)))
        } else {
            (padded(memory), None)
        };
        let mut d = Self {
            alpha,
            period,
            memory,
            rev: vec![0.0; rev_len].into_boxed_slice(),
            buf: vec![0.0; padded(memory) - memory + 2 * memory].into_boxed_slice(),
            padded: padded(memory),
            pos: 0,
            tail,
            simd,
        };
        d.write_weights();
        Ok(d)
    }

    /// Write the weights of `self.alpha` into the tables made by `new` (reversed and scaled; the
    /// head's and the tail's for a split memory), in place.
    fn write_weights(&mut self) {
        let (m, scale) = (self.memory, self.period.powf(-self.alpha));
        let rev = &mut self.rev;
        match &mut self.tail {
            Some(t) => {
                let tail = t.weights_mut();
                each_weight(self.alpha, scale, m, |j, v| {
                    if j < HEAD {
                        rev[HEAD - 1 - j] = v;
                    } else {
                        tail[m - 1 - j] = v;
                    }
                });
            }
            None => {
                let pad = rev.len() - m;
                rev[..pad].fill(0.0);
                each_weight(self.alpha, scale, m, |j, v| rev[pad + m - 1 - j] = v);
            }
        }
    }

    /// Become `D^alpha`, keeping the history: the new weights meet the same past samples. Writes
    /// the weights into this operator's own tables: never allocates. Costs one pass over the
    /// memory (and, for a split memory, the tail's sums recomputed: up to 2·16 + 1 passes).
    pub fn set_order(&mut self, alpha: f64) -> Result<(), GlError> {
        if !alpha.is_finite() {
            return Err(GlError::Order(alpha));
        }
        if alpha.to_bits() == self.alpha.to_bits() {
            return Ok(());
        }
        self.alpha = alpha;
        self.write_weights();
        self.recompute_tail();
        Ok(())
    }

    /// The samples the head weights meet, oldest first (all `padded` for a direct sum).
    #[inline]
    fn head_window(&self, after: usize) -> &[f64] {
        let end = self.pos + after + self.padded;
        &self.buf[end - self.rev.len()..end]
    }

    /// Recompute the tail's sums from the history (after a change of weights or history).
    fn recompute_tail(&mut self) {
        let start = self.pos + self.padded - self.memory;
        if let Some(t) = &mut self.tail {
            t.recompute(&self.buf[start..start + self.memory]);
        }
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
        if let (Some(a), Some(b)) = (&mut self.tail, &mut other.tail) {
            // Up to 2·16 + 1 passes over each memory (tens of µs at 4096 taps), once per change of
            // order: the real-time step that applies a new λ or μ pays it.
            a.exchange_weights(b);
            self.recompute_tail();
            other.recompute_tail();
        }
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
        let y = dot(self.simd, &self.rev, self.head_window(1));
        self.buf[last] = kept;
        y + self.tail.as_ref().map_or(0.0, Tail::coming)
    }

    /// `(self.step(x), twin.output_with(x))`, the second computed from `self`'s history when
    /// `same_history` says that `twin`'s last `memory − 1` samples are `self`'s (then both
    /// windows hold the same samples once `x` is in, and one pass over them gives both outputs,
    /// each bit for bit what its own call gives). `same_history` is the caller's promise; it is
    /// ignored when the memories differ.
    #[inline]
    pub fn step_and_peek(&mut self, x: f64, twin: &mut Self, same_history: bool) -> (f64, f64) {
        // Equal memories have equal windows, heads and dot products (`simd` follows the memory).
        let shared = same_history && twin.memory == self.memory;
        if !shared {
            let y = self.step(x);
            return (y, twin.output_with(x));
        }
        let twin_tail = twin.tail.as_ref().map_or(0.0, Tail::coming);
        self.push(x);
        let (head, twin_head) = dot2(self.simd, &self.rev, &twin.rev, self.head_window(0));
        let (y, peek) = (
            head + self.tail.as_ref().map_or(0.0, Tail::last),
            twin_head + twin_tail,
        );
        // Bit for bit, except in a run that has diverged (inf − inf is NaN in one order of the
        // sums, inf in the other).
        debug_assert!(
            {
                let own = twin.output_with(x);
                peek.to_bits() == own.to_bits() || !(peek.is_finite() && own.is_finite())
            },
            "step_and_peek: the twin's history is not this one's ({peek:e} vs {:e}, x {x:e})",
            twin.output_with(x)
        );
        (y, peek)
    }

    /// Take sample `x` without computing the output.
    #[inline(always)]
    pub fn push(&mut self, x: f64) {
        let m = self.memory;
        let first = self.padded - m + self.pos;
        self.buf[first] = x;
        self.buf[first + m] = x;
        self.pos = if self.pos + 1 == m { 0 } else { self.pos + 1 };
        if self.tail.is_some() {
            self.advance_tail();
        }
    }

    /// The tail's share of a push (out of line: it costs hundreds of taps, the call nothing).
    #[inline(never)]
    fn advance_tail(&mut self) {
        let start = self.pos + self.padded - self.memory;
        if let Some(t) = &mut self.tail {
            t.advance(&self.buf[start..start + self.memory]);
        }
    }

    /// The output for the samples taken so far (what the last [`step`](Self::step) returned; 0
    /// before any).
    #[inline]
    pub fn output(&self) -> f64 {
        // The last sample went to slot pos−1, so the window is buf[pos .. pos+m].
        dot(self.simd, &self.rev, self.head_window(0)) + self.tail.as_ref().map_or(0.0, Tail::last)
    }

    /// Forget the history (all past samples 0).
    pub fn reset(&mut self) {
        self.buf.iter_mut().for_each(|v| *v = 0.0);
        self.pos = 0;
        if let Some(t) = &mut self.tail {
            t.reset();
        }
    }

    /// Make every remembered sample equal to `x`, as if `x` had been applied for `memory` steps.
    pub fn fill(&mut self, x: f64) {
        self.buf.iter_mut().for_each(|v| *v = x);
        self.pos = 0;
        self.recompute_tail();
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

    /// Direct `T_s^{−α} Σ_{j<m} w_j x_{k−j}` over all of `xs[..=k]`.
    fn direct(w: &[f64], scale: f64, xs: &[f64], k: usize) -> (f64, f64) {
        let terms = (0..w.len().min(k + 1)).map(|j| w[j] * xs[k - j] * scale);
        terms.fold((0.0, 0.0), |(s, a), t| (s + t, a + t.abs()))
    }

    #[test]
    fn split_memories_match_the_direct_sum() {
        // Head + tail summed ahead (gl_tail) against the direct sum, across many blocks, with
        // peeks, for memories at, just above and far from the split threshold and not a multiple
        // of the block.
        for m in [SPLIT_MIN_MEMORY, SPLIT_MIN_MEMORY + 37, 3000] {
            for alpha in [0.5, -0.5, 0.73] {
                let ts = 0.001;
                let w = gl_weights(alpha, m);
                let mut d = Differintegrator::new(alpha, ts, m).unwrap();
                assert!(d.tail.is_some());
                let xs: Vec<f64> = (0..m + 400)
                    .map(|k| (k as f64 * 0.37).sin() + 0.2)
                    .collect();
                for k in 0..xs.len() {
                    let peek = d.output_with(xs[k]);
                    let y = d.step(xs[k]);
                    let (want, size) = direct(&w, ts.powf(-alpha), &xs, k);
                    let tol = 1e-13 * size.max(1e-300);
                    assert!(
                        (y - want).abs() <= tol,
                        "m={m} α={alpha} k={k}: {y} vs {want}"
                    );
                    assert_eq!(peek.to_bits(), y.to_bits(), "m={m} k={k}");
                    assert_eq!(d.output().to_bits(), y.to_bits(), "m={m} k={k}");
                }
            }
        }
    }

    #[test]
    fn split_memories_survive_exchange_fill_and_reset() {
        let (m, ts) = (SPLIT_MIN_MEMORY + 5, 0.002);
        let xs: Vec<f64> = (0..m + 50)
            .map(|k| ((k * 7919) % 23) as f64 - 11.0)
            .collect();
        let mut a = Differintegrator::new(0.5, ts, m).unwrap();
        let mut b = Differintegrator::new(-0.3, ts, m).unwrap();
        // Mid-block (k % BLOCK ≠ 0), the orders change hands; each keeps its history.
        for &x in &xs[..m + 7] {
            a.step(x);
        }
        a.exchange_weights(&mut b).unwrap();
        let w = gl_weights(-0.3, m);
        let scale = ts.powf(0.3);
        let (want, size) = direct(&w, scale, &xs, m + 6);
        assert!((a.output() - want).abs() <= 1e-13 * size);
        for k in m + 7..xs.len() {
            let y = a.step(xs[k]);
            let (want, size) = direct(&w, scale, &xs, k);
            assert!((y - want).abs() <= 1e-13 * size, "k={k}");
        }
        // b had no samples: still all zero with a's old weights.
        assert_eq!(b.step(0.0), 0.0);
        // fill(x): as if x had been applied for memory steps.
        a.fill(2.0);
        let total: f64 = w.iter().sum::<f64>() * scale * 2.0;
        assert!((a.output() - total).abs() <= 1e-13 * total.abs().max(1.0));
        for _ in 0..40 {
            assert!((a.step(2.0) - total).abs() <= 1e-12 * total.abs().max(1.0));
        }
        a.reset();
        assert_eq!(a.output(), 0.0);
        assert_eq!(a.step(0.0), 0.0);
    }

    #[test]
    fn step_and_peek_is_the_two_calls_bit_for_bit() {
        // Short (portable) and long (AVX2 where present) memories; the twin takes every sample
        // the operator takes, so their histories agree and the shared pass is used.
        for m in [1, 6, 63, 64, 100, SPLIT_MIN_MEMORY + 3, 4096] {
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
