//! Lock-free, allocation-free hand-offs between the real-time thread and the rest of the process.
//!
//! * [`mailbox`] — a single-producer/single-consumer *latest-value* mailbox (a triple buffer): the
//!   non-RT side publishes new parameters (gains, a move command); the RT thread picks up the most
//!   recent one at the start of a cycle. Both sides are wait-free: a publish is one copy and one
//!   atomic swap, a read one load (and a swap when something new arrived). Intermediate values the
//!   reader never saw are overwritten, which is what a set-point or a gain set wants.
//! * [`event_queue`] — a single-producer/single-consumer bounded FIFO for events from the RT thread
//!   to the non-RT side (overruns, faults seen by the cycle). Pushing onto a full queue drops the
//!   event and counts it, it never blocks; both ends are wait-free.
//!
//! Both carry `T: Copy + Send` by value, so nothing is allocated or freed after construction and no
//! destructor runs on the RT side; events are plain data (no `String`s). Each channel is split into
//! two halves that are `Send` but not `Clone`, which is what makes the single-producer /
//! single-consumer contract hold by construction.
//!
//! Nothing here locks, allocates after construction, logs or makes a system call.
//!
//! The atomics, `Arc` and `UnsafeCell` come from a small shim (`sync` below): loom's under
//! `--cfg fracaxis_loom`, so `scripts/loom` model-checks these very hand-offs (tests in
//! `loom_tests`).
// Unsafe code here: the wait-free rings and mailboxes: slots written by one thread and read by another under the atomics' protocol; every block says why it is sound (SAFETY).
#![allow(unsafe_code)]

use std::mem::MaybeUninit;

use crossbeam_utils::CachePadded;

use self::sync::{Arc, AtomicU64, AtomicU8, AtomicUsize, Ordering, UnsafeCell};

/// The atomics, `Arc` and `UnsafeCell` this module uses: the standard library's, or loom's
/// model-checked ones when built with `--cfg fracaxis_loom` (`scripts/loom`). Nothing else in the
/// module names `std::sync` or `std::cell` directly, so what loom checks is what runs.
mod sync {
    #[cfg(fracaxis_loom)]
    pub(super) use loom::{
        cell::UnsafeCell,
        sync::{
            atomic::{AtomicU64, AtomicU8, AtomicUsize, Ordering},
            Arc,
        },
    };
    #[cfg(not(fracaxis_loom))]
    pub(super) use std::sync::{
        atomic::{AtomicU64, AtomicU8, AtomicUsize, Ordering},
        Arc,
    };

    /// `std::cell::UnsafeCell` with loom's access API (`with`, `with_mut`): loom's cell records
    /// every access to check it against the atomics' happens-before; this one compiles to the
    /// plain pointer.
    #[cfg(not(fracaxis_loom))]
    #[derive(Debug)]
    pub(super) struct UnsafeCell<T>(std::cell::UnsafeCell<T>);

    #[cfg(not(fracaxis_loom))]
    impl<T> UnsafeCell<T> {
        pub(super) const fn new(value: T) -> Self {
            Self(std::cell::UnsafeCell::new(value))
        }

        /// `f` with a pointer for reading.
        #[inline(always)]
        pub(super) fn with<R>(&self, f: impl FnOnce(*const T) -> R) -> R {
            f(self.0.get())
        }

        /// `f` with a pointer for writing.
        #[inline(always)]
        pub(super) fn with_mut<R>(&self, f: impl FnOnce(*mut T) -> R) -> R {
            f(self.0.get())
        }
    }
}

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

/// The shared state of an [`event_queue`]: a ring of `capacity` slots; `head` is written only by
/// the consumer, `tail` only by the producer (both count up forever; the slot is `count % cap`).
struct Ring<T> {
    slots: Box<[UnsafeCell<MaybeUninit<T>>]>,
    head: CachePadded<AtomicUsize>,
    tail: CachePadded<AtomicUsize>,
    dropped: CachePadded<AtomicU64>,
}

// SAFETY: a slot is written by the producer only while it lies outside [head, tail) and read by
// the consumer only while inside; the Release store of `tail` (after writing) and of `head` (after
// reading) paired with Acquire loads on the other side hand each slot over.
unsafe impl<T: Send> Sync for Ring<T> {}

/// The producing half of an [`event_queue`]; lives on the RT thread.
pub struct EventSender<T: Copy + Send> {
    ring: Arc<Ring<T>>,
}

/// The consuming half of an [`event_queue`]; lives on the non-RT side.
pub struct EventReceiver<T: Copy + Send> {
    ring: Arc<Ring<T>>,
}

/// A bounded event queue holding up to `capacity` events (at least 1).
pub fn event_queue<T: Copy + Send>(capacity: usize) -> (EventSender<T>, EventReceiver<T>) {
    let capacity = capacity.max(1);
    let slots = (0..capacity)
        .map(|_| UnsafeCell::new(MaybeUninit::uninit()))
        .collect();
    let ring = Arc::new(Ring {
        slots,
        head: CachePadded::new(AtomicUsize::new(0)),
        tail: CachePadded::new(AtomicUsize::new(0)),
        dropped: CachePadded::new(AtomicU64::new(0)),
    });
    (
        EventSender {
            ring: Arc::clone(&ring),
        },
        EventReceiver { ring },
    )
}

impl<T: Copy + Send> EventSender<T> {
    /// Queues `event`; if the queue is full the event is dropped, counted, and `false` returned.
    /// Wait-free.
    #[inline]
    pub fn push(&mut self, event: T) -> bool {
        let r = &*self.ring;
        let tail = r.tail.load(Ordering::Relaxed);
        let head = r.head.load(Ordering::Acquire);
        if tail.wrapping_sub(head) >= r.slots.len() {
            r.dropped.fetch_add(1, Ordering::Relaxed);
            return false;
        }
        // SAFETY: the slot at `tail` is outside [head, tail), so the consumer does not touch it.
        r.slots[tail % r.slots.len()].with_mut(|p| unsafe { (*p).write(event) });
        r.tail.store(tail.wrapping_add(1), Ordering::Release);
        true
    }

    /// Events dropped so far because the queue was full.
    pub fn dropped(&self) -> u64 {
        self.ring.dropped.load(Ordering::Relaxed)
    }
}

impl<T: Copy + Send> EventReceiver<T> {
    /// Takes the oldest queued event, if any.
    pub fn pop(&mut self) -> Option<T> {
        let r = &*self.ring;
        let head = r.head.load(Ordering::Relaxed);
        let tail = r.tail.load(Ordering::Acquire);
        if head == tail {
            return None;
        }
        // SAFETY: the slot at `head` is inside [head, tail): written and published by the producer.
        let v = r.slots[head % r.slots.len()].with(|p| unsafe { (*p).assume_init() });
        r.head.store(head.wrapping_add(1), Ordering::Release);
        Some(v)
    }

    /// Takes every queued event, oldest first.
    pub fn drain(&mut self) -> impl Iterator<Item = T> + '_ {
        std::iter::from_fn(move || self.pop())
    }

    /// Number of events waiting.
    pub fn len(&self) -> usize {
        let r = &*self.ring;
        r.tail
            .load(Ordering::Acquire)
            .wrapping_sub(r.head.load(Ordering::Relaxed))
    }

    /// Whether no event is waiting.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// The queue's capacity.
    pub fn capacity(&self) -> usize {
        self.ring.slots.len()
    }

    /// Events dropped so far because the queue was full.
    pub fn dropped(&self) -> u64 {
        self.ring.dropped.load(Ordering::Relaxed)
    }
}

/// An event the RT thread machinery reports to the non-RT side. Plain data, `Copy`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
#[serde(tag = "event", rename_all = "snake_case")]
pub enum RtEvent {
    /// A cycle did not finish before the following deadline, or began with skipped phases.
    Overrun {
        /// Index of the cycle (0-based).
        cycle: u64,
        /// Its wake-up latency, ns.
        latency_ns: u64,
        /// Its compute time, ns.
        compute_ns: u64,
        /// Deadlines skipped before it began.
        missed_phases: u64,
    },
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

    #[test]
    fn event_queue_is_fifo_and_counts_drops() {
        let (mut tx, mut rx) = event_queue::<u32>(3);
        assert!(rx.is_empty());
        assert!(tx.push(1) && tx.push(2) && tx.push(3));
        assert!(!tx.push(4));
        assert_eq!((tx.dropped(), rx.dropped(), rx.len()), (1, 1, 3));
        assert_eq!(rx.pop(), Some(1));
        assert!(tx.push(5));
        assert_eq!(rx.drain().collect::<Vec<_>>(), vec![2, 3, 5]);
        assert_eq!(rx.pop(), None);
        assert_eq!(rx.capacity(), 3);
    }

    #[test]
    fn event_queue_across_threads_loses_nothing_but_counted_drops() {
        const N: u64 = 300_000;
        let (mut tx, mut rx) = event_queue::<u64>(64);
        let producer = thread::spawn(move || {
            let mut accepted = 0u64;
            for i in 0..N {
                if tx.push(i) {
                    accepted += 1;
                }
            }
            (accepted, tx.dropped())
        });
        let mut got = Vec::new();
        loop {
            match rx.pop() {
                Some(v) => got.push(v),
                None if producer.is_finished() => {
                    got.extend(rx.drain());
                    break;
                }
                None => std::hint::spin_loop(),
            }
        }
        let (accepted, dropped) = producer.join().unwrap();
        assert_eq!(accepted + dropped, N);
        assert_eq!(got.len() as u64, accepted);
        // Received values are strictly increasing: FIFO order, no duplicates, no torn slots.
        assert!(got.windows(2).all(|w| w[0] < w[1]));
    }
}

/// Model checks of both hand-offs under every interleaving loom explores (`scripts/loom`). loom's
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

    /// Three events through a ring of two (a slot is reused) while the consumer pops: what it
    /// gets, with what is left after the producer is done, is exactly the accepted events in
    /// order (no loss, no duplicate), and every refused push is counted.
    #[test]
    fn event_queue_loses_and_duplicates_nothing_under_concurrent_push_and_pop() {
        loom::model(|| {
            let (mut tx, mut rx) = event_queue::<u64>(2);
            let producer = thread::spawn(move || {
                let accepted: Vec<u64> = (1..=3).filter(|&v| tx.push(v)).collect();
                (accepted, tx.dropped())
            });
            let mut got = Vec::new();
            for _ in 0..2 {
                assert!(rx.len() <= rx.capacity());
                got.extend(rx.pop());
            }
            let (accepted, dropped) = producer.join().unwrap();
            got.extend(rx.drain());
            assert_eq!(got, accepted);
            assert_eq!(dropped, 3 - accepted.len() as u64);
            assert_eq!(rx.dropped(), dropped);
        });
    }

    /// A full queue drops and counts while the consumer frees a slot: a push after the pop that
    /// it saw is accepted, every other push beyond the capacity is dropped.
    #[test]
    fn event_queue_counts_drops_when_full() {
        loom::model(|| {
            let (mut tx, mut rx) = event_queue::<u64>(1);
            assert!(tx.push(1));
            let producer = thread::spawn(move || {
                let second = tx.push(2);
                let third = tx.push(3);
                (second, third, tx.dropped())
            });
            let first = rx.pop();
            let (second, third, dropped) = producer.join().unwrap();
            assert_eq!(first, Some(1));
            // One slot: the pop frees it for exactly one of the two pushes, or neither if both
            // came first.
            assert!(!(second && third));
            assert_eq!(dropped, u64::from(!second) + u64::from(!third));
            assert_eq!(rx.dropped(), dropped);
            let rest: Vec<u64> = rx.drain().collect();
            let want: Vec<u64> = [(second, 2), (third, 3)]
                .into_iter()
                .filter_map(|(ok, v)| ok.then_some(v))
                .collect();
            assert_eq!(rest, want);
        });
    }
}
