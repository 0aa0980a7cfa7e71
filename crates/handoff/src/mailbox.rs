//! The latest-value mailbox: a single-producer/single-consumer triple buffer. The writer (usually
//! the non-RT side) publishes whole values, the reader (the RT thread) takes the newest at the
//! start of a cycle; values the reader never saw are overwritten. Wait-free on both sides; nothing
//! allocated after [`mailbox`], no lock, no system call.
// Unsafe code here: the three slots, each written by one side and read by the other only after
// the atomic swap on `middle` handed it over; every block says why it is sound (SAFETY).
#![allow(unsafe_code)]

use crate::sync::{Arc, AtomicU8, Ordering, UnsafeCell};
use crossbeam_utils::CachePadded;

/// Marks the middle slot as written since the reader last took it.
const FRESH: u8 = 0b100;
/// Extracts a slot index (0, 1, 2) from the middle word.
const INDEX: u8 = 0b011;

/// The shared state of a [`mailbox`]: three slots; the writer owns one, the reader owns one, the
/// third ("middle") is exchanged through an atomic index.
struct Triple<T> {
    slots: [UnsafeCell<T>; 3],
    middle: CachePadded<AtomicU8>,
}

// SAFETY: each slot is accessed by at most one side at a time: the writer only touches the slot
// whose index it holds, the reader likewise, and ownership of the third changes hands only through
// the atomic swap on `middle` (AcqRel orders the slot's contents with the handover).
unsafe impl<T: Send> Sync for Triple<T> {}

/// The writing half of a [`mailbox`].
pub struct MailboxWriter<T: Copy + Send> {
    shared: Arc<Triple<T>>,
    back: u8,
}

/// The reading half of a [`mailbox`]; lives on the RT thread.
pub struct MailboxReader<T: Copy + Send> {
    shared: Arc<Triple<T>>,
    front: u8,
}

/// A latest-value mailbox that starts holding `initial`. The writer is usually on the non-RT
/// side and the reader on the RT thread; either may be moved to another thread.
pub fn mailbox<T: Copy + Send>(initial: T) -> (MailboxWriter<T>, MailboxReader<T>) {
    let shared = Arc::new(Triple {
        slots: [
            UnsafeCell::new(initial),
            UnsafeCell::new(initial),
            UnsafeCell::new(initial),
        ],
        middle: CachePadded::new(AtomicU8::new(1)),
    });
    (
        MailboxWriter {
            shared: Arc::clone(&shared),
            back: 0,
        },
        MailboxReader { shared, front: 2 },
    )
}

impl<T: Copy + Send> MailboxWriter<T> {
    /// Publishes `value`, replacing any value the reader has not taken yet. Wait-free.
    pub fn publish(&mut self, value: T) {
        // SAFETY: `back` is owned by the writer alone (see `Triple`).
        self.shared.slots[self.back as usize].with_mut(|p| unsafe { *p = value });
        let old = self.shared.middle.swap(self.back | FRESH, Ordering::AcqRel);
        self.back = old & INDEX;
    }
}

impl<T: Copy + Send> MailboxReader<T> {
    /// Takes the newest value if one was published since the last `poll`/`latest`, else `None`.
    /// Wait-free.
    #[inline]
    pub fn poll(&mut self) -> Option<T> {
        if self.shared.middle.load(Ordering::Relaxed) & FRESH == 0 {
            return None;
        }
        let old = self.shared.middle.swap(self.front, Ordering::AcqRel);
        self.front = old & INDEX;
        // SAFETY: `front` is now owned by the reader alone.
        Some(self.shared.slots[self.front as usize].with(|p| unsafe { *p }))
    }

    /// The newest value: freshly published or, if nothing new arrived, the one taken last.
    #[inline]
    pub fn latest(&mut self) -> T {
        match self.poll() {
            Some(v) => v,
            // SAFETY: `front` is owned by the reader alone.
            None => self.shared.slots[self.front as usize].with(|p| unsafe { *p }),
        }
    }
}

#[cfg(all(test, not(fracaxis_loom)))]
mod tests {
    use super::*;
    use std::thread;

    #[test]
    fn mailbox_keeps_the_latest_value_and_reports_freshness() {
        let (mut w, mut r) = mailbox(0u32);
        assert_eq!(r.poll(), None);
        assert_eq!(r.latest(), 0);
        w.publish(1);
        w.publish(2);
        w.publish(3);
        assert_eq!(r.poll(), Some(3));
        assert_eq!(r.poll(), None);
        assert_eq!(r.latest(), 3);
        w.publish(4);
        assert_eq!(r.latest(), 4);
        assert_eq!(r.poll(), None);
    }

    /// A value whose halves must always agree: a torn read would show up as a mismatch.
    #[derive(Clone, Copy)]
    struct Pair {
        seq: u64,
        check: [u64; 7],
    }

    #[test]
    fn mailbox_across_threads_is_never_torn_and_never_goes_backwards() {
        const N: u64 = 200_000;
        let (mut w, mut r) = mailbox(Pair {
            seq: 0,
            check: [0; 7],
        });
        let writer = thread::spawn(move || {
            for seq in 1..=N {
                w.publish(Pair {
                    seq,
                    check: [seq.wrapping_mul(0x9E37_79B9); 7],
                });
            }
        });
        let mut last = 0u64;
        let mut fresh = 0u64;
        while last < N {
            if let Some(p) = r.poll() {
                assert!(p
                    .check
                    .iter()
                    .all(|&c| c == p.seq.wrapping_mul(0x9E37_79B9)));
                assert!(p.seq > last, "went from {last} back to {}", p.seq);
                last = p.seq;
                fresh += 1;
            }
        }
        writer.join().unwrap();
        assert_eq!(last, N, "the final value is always delivered");
        assert!((1..=N).contains(&fresh));
    }
}

/// Model checks of the mailbox under every interleaving loom explores (`scripts/loom`). loom's
/// `UnsafeCell` also fails a test on any access to a slot that the atomics do not order against
/// the other side's: a torn value is a failure whether or not the check field shows it.
#[cfg(all(test, fracaxis_loom))]
mod loom_tests {
    use super::*;
    use loom::thread;

    /// A value whose two halves must agree.
    #[derive(Debug, Clone, Copy, PartialEq)]
    struct Pair {
        seq: u64,
        check: u64,
    }

    fn pair(seq: u64) -> Pair {
        Pair { seq, check: !seq }
    }

    /// The writer publishes 1, 2, 3 (all three slots change hands) while the reader polls: every
    /// value it sees is whole and newer than the one before; once the writer is done, the reader
    /// gets 3.
    #[test]
    fn mailbox_reader_sees_whole_values_in_order_and_then_the_latest() {
        loom::model(|| {
            let (mut w, mut r) = mailbox(pair(0));
            let writer = thread::spawn(move || {
                for seq in 1..=3 {
                    w.publish(pair(seq));
                }
            });
            let mut last = 0;
            for _ in 0..3 {
                if let Some(p) = r.poll() {
                    assert_eq!(p.check, !p.seq, "torn: {p:?}");
                    assert!(p.seq > last, "went from {last} back to {}", p.seq);
                    last = p.seq;
                }
            }
            writer.join().unwrap();
            assert_eq!(r.latest(), pair(3));
            assert_eq!(r.poll(), None);
        });
    }

    /// `latest` while the writer publishes: whole values, never going back.
    #[test]
    fn mailbox_latest_never_goes_back() {
        loom::model(|| {
            let (mut w, mut r) = mailbox(pair(0));
            let writer = thread::spawn(move || {
                w.publish(pair(1));
                w.publish(pair(2));
            });
            let (a, b) = (r.latest(), r.latest());
            assert!(a.check == !a.seq && b.check == !b.seq, "torn: {a:?} {b:?}");
            assert!(b.seq >= a.seq, "{a:?} then {b:?}");
            writer.join().unwrap();
            assert_eq!(r.latest(), pair(2));
        });
    }
}
