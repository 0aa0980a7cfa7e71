//! The event queue: a single-producer/single-consumer bounded FIFO from the RT thread to the
//! non-RT side. A push onto a full queue drops the event and counts it, it never blocks; both ends
//! are wait-free; the ring is allocated once, in [`event_queue`], and nothing after; no lock, no
//! system call.
// Unsafe code here: the ring's slots, written by the producer while outside [head, tail) and read
// by the consumer while inside; every block says why it is sound (SAFETY).
#![allow(unsafe_code)]

use std::mem::MaybeUninit;

use crate::sync::{Arc, AtomicU64, AtomicUsize, Ordering, UnsafeCell};
use crossbeam_utils::CachePadded;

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

#[cfg(all(test, not(fracaxis_loom)))]
mod tests {
    use super::*;
    use std::thread;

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

/// Model checks of the event queue under every interleaving loom explores (`scripts/loom`).
/// loom's `UnsafeCell` also fails a test on any access to a slot that the atomics do not order
/// against the other side's.
#[cfg(all(test, fracaxis_loom))]
mod loom_tests {
    use super::*;
    use loom::thread;

    /// Three events through a ring of two (a slot is reused) while the consumer pops: what it
    /// gets, with what is left after the producer is done, is exactly the accepted events in
    /// order (no loss, no duplicate), and every refused push is counted. The producer is the
    /// model's main thread and the consumer the spawned one: the other way round, loom (0.7)
    /// explores a single interleaving (its DPOR keeps only the last access to each atomic, and
    /// the spawned producer's own load of `tail` hides the consumer's), and a producer that
    /// publishes `tail` without Release went unnoticed.
    #[test]
    fn event_queue_loses_and_duplicates_nothing_under_concurrent_push_and_pop() {
        loom::model(|| {
            let (mut tx, mut rx) = event_queue::<u64>(2);
            let consumer = thread::spawn(move || {
                let mut got = Vec::new();
                for _ in 0..2 {
                    assert!(rx.len() <= rx.capacity());
                    got.extend(rx.pop());
                }
                (got, rx)
            });
            let accepted: Vec<u64> = (1..=3).filter(|&v| tx.push(v)).collect();
            let (mut got, mut rx) = consumer.join().unwrap();
            got.extend(rx.drain());
            assert_eq!(got, accepted);
            assert_eq!(tx.dropped(), 3 - accepted.len() as u64);
            assert_eq!(rx.dropped(), tx.dropped());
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
