//! `CachePadded`: a value alone on its cache lines, so that the producer's and the consumer's
//! atomics do not share one (false sharing would make each side's store invalidate the other's
//! line). Only alignment: no dependency, no behaviour.

use std::ops::Deref;

/// `T` aligned (and so padded) to 128 bytes: two 64-byte lines, since the spatial prefetcher of
/// x86_64 and of the larger aarch64 cores pulls lines in adjacent pairs (the figure
/// `crossbeam_utils::CachePadded` uses on those architectures).
#[repr(align(128))]
pub(crate) struct CachePadded<T>(T);

impl<T> CachePadded<T> {
    pub(crate) const fn new(value: T) -> Self {
        Self(value)
    }
}

impl<T> Deref for CachePadded<T> {
    type Target = T;

    #[inline(always)]
    fn deref(&self) -> &T {
        &self.0
    }
}

#[cfg(test)]
mod tests {
    use super::CachePadded;

    #[test]
    fn two_padded_fields_never_share_a_128_byte_block() {
        struct Two {
            a: CachePadded<u8>,
            b: CachePadded<u64>,
        }
        let two = Two {
            a: CachePadded::new(1),
            b: CachePadded::new(2),
        };
        assert_eq!(std::mem::align_of::<CachePadded<u8>>(), 128);
        assert_eq!(std::mem::size_of::<CachePadded<u8>>(), 128);
        assert_eq!(std::mem::size_of::<Two>(), 256);
        let (pa, pb) = (
            &*two.a as *const u8 as usize,
            &*two.b as *const u64 as usize,
        );
        assert_eq!((pa % 128, pb % 128), (0, 0));
        assert_ne!(pa / 128, pb / 128);
        assert_eq!((*two.a, *two.b), (1, 2));
    }
}
