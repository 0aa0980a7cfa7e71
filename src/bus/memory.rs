//! An in-memory CAN bus: endpoints joined by a hub, usable within one thread or across threads.
//!
//! Every endpoint has its own fixed-capacity lock-free receive queue
//! (`crossbeam_queue::ArrayQueue`); a send pushes the frame into every *other* endpoint's queue
//! (CAN is a broadcast medium, and like a SocketCAN socket an endpoint does not receive its own
//! frames). Nothing allocates per frame. When a receiver's queue is full the frame is dropped for
//! that receiver and it later receives a [`BusError`] with `rx_overflow` set — what a real
//! controller reports — while the sender's `send` still succeeds.
//!
//! Acceptance filters are those of a SocketCAN raw socket: a list of (id, mask) pairs, a frame
//! passing when any matches, at most [`MAX_FILTERS`] (the kernel's `CAN_RAW_FILTER_MAX`), so a
//! configuration that runs on one bus runs on the other (eight axes with drive feedback take
//! 40 exact filters on both). The list is held as given; setting it may allocate, receiving
//! does not.
//!
//! Blocking receive with a timeout uses a short spin (64 `spin_loop` hints, well under a
//! microsecond) and then `crossbeam_utils::sync::Parker::park_deadline`; every send unparks the
//! receivers. The parker keeps a wake-up token, so a frame pushed between the receiver's last
//! queue check and its park is never missed. Parking blocks in the OS (futex) only when no frame
//! is waiting; the fast paths are one atomic each. This choice keeps a receiving thread (the
//! virtual rotor node) off the CPU between frames — important on a machine with few cores —
//! while waking it within the scheduler's latency when a frame arrives.

use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

use crossbeam_queue::ArrayQueue;
use crossbeam_utils::sync::{Parker, Unparker};

use super::{BusError, BusEvent, BusIoError, CanBus, CanFrame, IdFilter, MAX_FILTERS};

const SPINS: u32 = 64;

struct Port {
    queue: ArrayQueue<BusEvent>,
    unparker: Unparker,
    overflowed: AtomicBool,
    dropped: AtomicU64,
}

/// Constructors of in-memory buses.
pub struct MemoryHub;

impl MemoryHub {
    /// Two connected endpoints, each with a receive queue of `capacity` events (at least 1).
    pub fn pair(capacity: usize) -> (MemoryEndpoint, MemoryEndpoint) {
        let mut v = Self::hub(2, capacity);
        let b = v.pop().expect("hub(2) has two endpoints");
        let a = v.pop().expect("hub(2) has two endpoints");
        (a, b)
    }

    /// `n` endpoints on one bus, each with a receive queue of `capacity` events (at least 1).
    pub fn hub(n: usize, capacity: usize) -> Vec<MemoryEndpoint> {
        let parkers: Vec<Parker> = (0..n).map(|_| Parker::new()).collect();
        let ports: Arc<[Port]> = parkers
            .iter()
            .map(|p| Port {
                queue: ArrayQueue::new(capacity.max(1)),
                unparker: p.unparker().clone(),
                overflowed: AtomicBool::new(false),
                dropped: AtomicU64::new(0),
            })
            .collect();
        parkers
            .into_iter()
            .enumerate()
            .map(|(me, parker)| MemoryEndpoint {
                me,
                ports: Arc::clone(&ports),
                parker,
                filters: None,
            })
            .collect()
    }
}

/// One node's connection to an in-memory bus. `Send`: move it into the thread that uses it.
pub struct MemoryEndpoint {
    me: usize,
    ports: Arc<[Port]>,
    parker: Parker,
    /// `None`: no `set_filters` call yet, everything passes.
    filters: Option<Vec<IdFilter>>,
}

impl std::fmt::Debug for MemoryEndpoint {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("MemoryEndpoint")
            .field("index", &self.me)
            .field("endpoints", &self.ports.len())
            .field("pending", &self.ports[self.me].queue.len())
            .finish()
    }
}

impl MemoryEndpoint {
    /// Deliver a bus error event to every other endpoint (fault injection for tests: bus-off,
    /// error passive …).
    pub fn inject_error(&self, error: BusError) {
        self.broadcast(BusEvent::Error(error));
    }

    /// Events dropped so far because this endpoint's queue was full.
    pub fn dropped(&self) -> u64 {
        self.ports[self.me].dropped.load(Ordering::Relaxed)
    }

    /// Events waiting in this endpoint's queue.
    pub fn pending(&self) -> usize {
        self.ports[self.me].queue.len()
    }

    fn broadcast(&self, ev: BusEvent) {
        for (i, p) in self.ports.iter().enumerate() {
            if i == self.me {
                continue;
            }
            if p.queue.push(ev).is_err() {
                p.overflowed.store(true, Ordering::Release);
                p.dropped.fetch_add(1, Ordering::Relaxed);
            }
            p.unparker.unpark();
        }
    }

    fn passes(&self, f: &CanFrame) -> bool {
        match &self.filters {
            None => true,
            Some(list) => list.iter().any(|x| x.matches(f.id)),
        }
    }

    /// One non-blocking attempt: overflow report first, then queued events (filtered).
    fn try_recv(&self) -> Option<BusEvent> {
        let port = &self.ports[self.me];
        if port.overflowed.swap(false, Ordering::AcqRel) {
            return Some(BusEvent::Error(BusError {
                rx_overflow: true,
                ..BusError::default()
            }));
        }
        while let Some(ev) = port.queue.pop() {
            match ev {
                BusEvent::Frame(f) if !self.passes(&f) => continue,
                ev => return Some(ev),
            }
        }
        None
    }
}

impl CanBus for MemoryEndpoint {
    fn send(&mut self, frame: &CanFrame) -> Result<(), BusIoError> {
        if frame.id > 0x7FF || frame.len > 8 {
            return Err(BusIoError::Rejected(
                "identifier above 0x7FF or more than 8 bytes",
            ));
        }
        self.broadcast(BusEvent::Frame(*frame));
        Ok(())
    }

    fn recv(&mut self, timeout: Duration) -> Result<Option<BusEvent>, BusIoError> {
        if let Some(ev) = self.try_recv() {
            return Ok(Some(ev));
        }
        if timeout.is_zero() {
            return Ok(None);
        }
        for _ in 0..SPINS {
            std::hint::spin_loop();
            if let Some(ev) = self.try_recv() {
                return Ok(Some(ev));
            }
        }
        let deadline = Instant::now() + timeout;
        loop {
            self.parker.park_deadline(deadline);
            if let Some(ev) = self.try_recv() {
                return Ok(Some(ev));
            }
            if Instant::now() >= deadline {
                return Ok(None);
            }
        }
    }

    fn set_filters(&mut self, filters: &[IdFilter]) -> Result<(), BusIoError> {
        if filters.len() > MAX_FILTERS {
            return Err(BusIoError::TooManyFilters {
                given: filters.len(),
                max: MAX_FILTERS,
            });
        }
        // A set-up call: it may allocate (once, when the list grows).
        let list = self.filters.get_or_insert_with(Vec::new);
        list.clear();
        list.extend_from_slice(filters);
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn f(id: u16) -> CanFrame {
        CanFrame::new(id, &[id as u8]).unwrap()
    }

    #[test]
    fn pair_delivers_in_order_and_not_to_self() {
        let (mut a, mut b) = MemoryHub::pair(8);
        a.send(&f(0x601)).unwrap();
        a.send(&f(0x602)).unwrap();
        assert_eq!(a.recv(Duration::ZERO).unwrap(), None);
        assert_eq!(
            b.recv(Duration::ZERO).unwrap(),
            Some(BusEvent::Frame(f(0x601)))
        );
        assert_eq!(
            b.recv(Duration::ZERO).unwrap(),
            Some(BusEvent::Frame(f(0x602)))
        );
        assert_eq!(b.recv(Duration::from_millis(1)).unwrap(), None);
    }

    #[test]
    fn hub_broadcasts_and_filters() {
        let mut v = MemoryHub::hub(3, 4);
        v[1].set_filters(&[IdFilter::exact(0x181)]).unwrap();
        v[0].send(&f(0x181)).unwrap();
        v[0].send(&f(0x182)).unwrap();
        assert_eq!(
            v[1].recv(Duration::ZERO).unwrap(),
            Some(BusEvent::Frame(f(0x181)))
        );
        assert_eq!(v[1].recv(Duration::ZERO).unwrap(), None);
        assert_eq!(v[2].pending(), 2);
        v[2].set_filters(&[]).unwrap();
        assert_eq!(v[2].recv(Duration::ZERO).unwrap(), None);
        // The kernel's CAN_RAW_FILTER_MAX, 512, is the limit of both buses.
        assert!(v[0].set_filters(&[IdFilter::exact(1); 512]).is_ok());
        assert!(matches!(
            v[0].set_filters(&[IdFilter::exact(1); 513]),
            Err(BusIoError::TooManyFilters {
                given: 513,
                max: 512
            })
        ));
    }

    #[test]
    fn overflow_is_reported_as_bus_error() {
        let (mut a, mut b) = MemoryHub::pair(2);
        for id in 1..=5 {
            a.send(&f(id)).unwrap();
        }
        assert_eq!(b.dropped(), 3);
        match b.recv(Duration::ZERO).unwrap() {
            Some(BusEvent::Error(e)) => assert!(e.rx_overflow && !e.bus_off),
            other => panic!("expected overflow, got {other:?}"),
        }
        assert_eq!(b.recv(Duration::ZERO).unwrap(), Some(BusEvent::Frame(f(1))));
        assert_eq!(b.recv(Duration::ZERO).unwrap(), Some(BusEvent::Frame(f(2))));
        assert_eq!(b.recv(Duration::ZERO).unwrap(), None);
        a.inject_error(BusError {
            bus_off: true,
            ..BusError::default()
        });
        match b.recv(Duration::ZERO).unwrap() {
            Some(BusEvent::Error(e)) => assert!(e.is_fatal()),
            other => panic!("expected bus-off, got {other:?}"),
        }
    }

    #[test]
    fn cross_thread_ping_pong() {
        let (mut host, mut node) = MemoryHub::pair(16);
        let t = std::thread::spawn(move || {
            let mut n = 0;
            while let Some(BusEvent::Frame(fr)) = node.recv(Duration::from_secs(5)).unwrap() {
                if fr.id == 0x000 {
                    break;
                }
                node.send(&CanFrame::new(fr.id + 1, fr.payload()).unwrap())
                    .unwrap();
                n += 1;
            }
            n
        });
        for i in 0..1000u16 {
            let id = 0x100 + (i % 0x100) * 2;
            host.send(&f(id)).unwrap();
            match host.recv(Duration::from_secs(5)).unwrap() {
                Some(BusEvent::Frame(r)) => assert_eq!(r.id, id + 1),
                other => panic!("no echo: {other:?}"),
            }
        }
        host.send(&CanFrame::new(0, &[]).unwrap()).unwrap();
        assert_eq!(t.join().unwrap(), 1000);
    }
}
