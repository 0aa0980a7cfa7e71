//! The far past of a long Grünwald–Letnikov sum, computed ahead of time a little at every step.
//!
//! A differintegrator of `m` taps computes `y_q = Σ_{j<m} w_j x_{q−j}` at every step. Done
//! directly, that is `m` multiply-adds over `m` weights and `m` samples: for thousands of taps
//! the two arrays no longer fit in the L1 cache and the step is bound by memory traffic, not by
//! arithmetic. Split the sum into a *head* `j < H` and a *tail* `j ≥ H` with `H = 2B`:
//!
//! - the head is summed at every step, directly (`H` taps, always in cache);
//! - the tails of the `B` outputs of block `n + 1` (outputs `(n+1)B … (n+2)B − 1`) only read
//!   samples up to `x_{nB−1}`, all known when block `n` begins. So during block `n` each step
//!   adds one of `B` slices of the tail's taps to all `B` of them. Every step does the same work
//!   (no step computes a whole block), each weight loaded serves `B` outputs while it is in cache,
//!   and at the end of block `n` the tails of block `n + 1` are complete.
//!
//! The result is the same sum in another order: equal to the direct one to rounding (tests
//! compare the two). The history stays in [`super::gl::Differintegrator`]'s doubled ring buffer;
//! this module only sees the window of the last `m` samples, oldest first, after each push.
//!
//! Like the rest of `gl`, nothing here allocates after [`Tail::new`] (a change of order writes
//! the weights in place).
// Unsafe code here: the AVX2 + FMA dot product of the tail, behind the same runtime feature check as gl.rs; every block says why it is sound (SAFETY).
#![allow(unsafe_code)]

use super::gl::dot;

/// `acc[s] += Σ_i weights[i]·samples[i + s]` for the `B` outputs `s`.
#[inline(always)]
fn accumulate(acc: &mut [f64; BLOCK], weights: &[f64], samples: &[f64]) {
    for (i, &w) in weights.iter().enumerate() {
        if let Some(h) = samples.get(i..i + BLOCK) {
            for s in 0..BLOCK {
                acc[s] += w * h[s];
            }
        }
    }
}

/// [`accumulate`] in four AVX2 registers of four outputs, with fused multiply-adds.
///
/// # Safety
/// The CPU must support AVX2 and FMA.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
unsafe fn accumulate_avx2_fma(acc: &mut [f64; BLOCK], weights: &[f64], samples: &[f64]) {
    use std::arch::x86_64::*;
    let n = weights.len().min((samples.len() + 1).saturating_sub(BLOCK));
    let (pw, ph, pa) = (weights.as_ptr(), samples.as_ptr(), acc.as_mut_ptr());
    // SAFETY: for i < n, samples[i .. i + BLOCK] is inside `samples` (n ≤ len − BLOCK + 1) and
    // weights[i] inside `weights`; `acc` is BLOCK = 16 values; unaligned loads and stores have
    // no alignment requirement; the features are guaranteed by the caller.
    unsafe {
        let mut v = [
            _mm256_loadu_pd(pa),
            _mm256_loadu_pd(pa.add(4)),
            _mm256_loadu_pd(pa.add(8)),
            _mm256_loadu_pd(pa.add(12)),
        ];
        for i in 0..n {
            let w = _mm256_broadcast_sd(&*pw.add(i));
            for (l, a) in v.iter_mut().enumerate() {
                *a = _mm256_fmadd_pd(w, _mm256_loadu_pd(ph.add(i + 4 * l)), *a);
            }
        }
        for (l, a) in v.iter().enumerate() {
            _mm256_storeu_pd(pa.add(4 * l), *a);
        }
    }
}

/// Outputs per block, `B`.
pub(super) const BLOCK: usize = 16;

/// Taps of the head, `H = 2B`: summed at every step.
pub(super) const HEAD: usize = 2 * BLOCK;

/// The tail `Σ_{H ≤ j < m} w_j x_{q−j}` of the coming outputs.
#[derive(Debug, Clone)]
pub(super) struct Tail {
    /// `w_{m−1−i}` for `i < m − H`: the tail's weights reversed (oldest sample first).
    rev: Box<[f64]>,
    /// The tails of the outputs of the current block, complete.
    cur: [f64; BLOCK],
    /// The tails of the next block's outputs, summed over the first `r` slices.
    next: [f64; BLOCK],
    /// The tail of the last output made.
    last: f64,
    /// Index, within the block, of the next output (`0 … B−1`).
    r: usize,
    /// Slice `c` of the tail's taps is `rev[bounds[c] .. bounds[c + 1]]`.
    bounds: [usize; BLOCK + 1],
    simd: bool,
}

impl Tail {
    /// The tail of a memory of `m` taps (`m > H`) for an all-zero history, its weights all 0:
    /// the owner writes them through [`Tail::weights_mut`] (at once, and at every change of
    /// order), then recomputes the sums if there is a history.
    pub(super) fn new(m: usize, simd: bool) -> Self {
        debug_assert!(m > HEAD);
        let len = m - HEAD;
        let rev: Box<[f64]> = vec![0.0; len].into_boxed_slice();
        let mut bounds = [0; BLOCK + 1];
        for (c, b) in bounds.iter_mut().enumerate() {
            *b = c * len / BLOCK;
        }
        Tail {
            rev,
            cur: [0.0; BLOCK],
            next: [0.0; BLOCK],
            last: 0.0,
            r: 0,
            bounds,
            simd,
        }
    }

    /// The tail of the next output (the one the next push makes).
    #[inline]
    pub(super) fn coming(&self) -> f64 {
        self.cur[self.r]
    }

    /// The tail of the last output made (0 before any).
    #[inline]
    pub(super) fn last(&self) -> f64 {
        self.last
    }

    /// `Σ rev[i] x` over slice `i0 .. i1` of the taps for the output `delta` steps after the
    /// newest sample of `window` (the last `m` samples, oldest first): the sample of tap
    /// `j = m − 1 − i` for that output is `window[delta + i]`.
    #[inline]
    fn partial(&self, window: &[f64], delta: usize, i0: usize, i1: usize) -> f64 {
        dot(
            self.simd,
            &self.rev[i0..i1],
            &window[delta + i0..delta + i1],
        )
    }

    /// After a push (`window` now ends with the sample just taken, the output `coming` gave the
    /// tail of): add this step's slice to the next block's tails, and move to the next block
    /// when this one is done.
    #[inline]
    pub(super) fn advance(&mut self, window: &[f64]) {
        let r = self.r;
        self.last = self.cur[r];
        let (i0, i1) = (self.bounds[r], self.bounds[r + 1]);
        // Output s of the next block is BLOCK − r + s steps after the newest sample, so tap i
        // meets window[BLOCK − r + i + s]: for each tap, the B outputs read B consecutive
        // samples, one weight times one contiguous vector.
        let samples = &window[BLOCK - r + i0..BLOCK - r + i1 - 1 + BLOCK];
        let weights = &self.rev[i0..i1];
        #[cfg(target_arch = "x86_64")]
        if self.simd {
            // SAFETY: `simd` is set only when the CPU has AVX2 and FMA.
            unsafe { accumulate_avx2_fma(&mut self.next, weights, samples) };
            return self.end_step(r);
        }
        accumulate(&mut self.next, weights, samples);
        self.end_step(r)
    }

    fn end_step(&mut self, r: usize) {
        if r + 1 == BLOCK {
            self.cur = self.next;
            self.next = [0.0; BLOCK];
            self.r = 0;
        } else {
            self.r = r + 1;
        }
    }

    /// Recompute both blocks' tails from `window` (the last `m` samples, newest last), keeping
    /// the position in the block: after a change of weights or of the whole history.
    pub(super) fn recompute(&mut self, window: &[f64]) {
        let r = self.r;
        let len = self.rev.len();
        self.last = self.partial(window, 0, 0, len);
        for s in 0..BLOCK {
            // Outputs before r of this block are past; their samples may have left the ring.
            self.cur[s] = if s >= r {
                self.partial(window, s - r + 1, 0, len)
            } else {
                0.0
            };
            self.next[s] = self.partial(window, BLOCK + s - r + 1, 0, self.bounds[r]);
        }
    }

    /// The tail's weights, `w_{m−1−i}` at `i` (scaled), to write in place; the caller then
    /// recomputes the sums.
    pub(super) fn weights_mut(&mut self) -> &mut [f64] {
        &mut self.rev
    }

    /// Exchange weights with `other` (same memory), keeping each one's sums: the caller then
    /// recomputes both.
    pub(super) fn exchange_weights(&mut self, other: &mut Self) {
        std::mem::swap(&mut self.rev, &mut other.rev);
    }

    /// Forget everything: the tails of an all-zero history.
    pub(super) fn reset(&mut self) {
        self.cur = [0.0; BLOCK];
        self.next = [0.0; BLOCK];
        self.last = 0.0;
        self.r = 0;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn both_accumulations_are_the_sum_for_every_output() {
        let weights: Vec<f64> = (0..61).map(|i| 1.0 / (i as f64 + 1.5)).collect();
        let samples: Vec<f64> = (0..weights.len() + BLOCK - 1)
            .map(|i| ((i * 37) % 11) as f64 - 5.0)
            .collect();
        let start: [f64; BLOCK] = std::array::from_fn(|s| s as f64 * 0.25);
        let want: [f64; BLOCK] = std::array::from_fn(|s| {
            start[s]
                + (0..weights.len())
                    .map(|i| weights[i] * samples[i + s])
                    .sum::<f64>()
        });
        let close = |acc: &[f64; BLOCK]| {
            (0..BLOCK).all(|s| (acc[s] - want[s]).abs() <= 1e-12 * want[s].abs().max(1.0))
        };
        let mut acc = start;
        accumulate(&mut acc, &weights, &samples);
        assert!(close(&acc), "portable {acc:?} vs {want:?}");
        #[cfg(target_arch = "x86_64")]
        if super::super::gl::simd_available() {
            let mut acc = start;
            // SAFETY: AVX2 and FMA were detected just above.
            unsafe { accumulate_avx2_fma(&mut acc, &weights, &samples) };
            assert!(close(&acc), "avx2 {acc:?} vs {want:?}");
        }
    }
}
