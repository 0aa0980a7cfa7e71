//! SYNC: the producer (objects 0x1005/0x1006/0x1019) and the consumer.
//!
//! A SYNC is COB-ID 0x080 with no data, or one byte, a counter 1..=overflow, when the
//! synchronous counter overflow value (0x1019) is 2..=240. The real-time loop owns timing:
//! it may call [`SyncProducer::next_frame`] at its own deadline, or [`SyncProducer::poll`] with
//! the time for a producer with its own period. Nothing here reads a clock.

use std::time::Duration;

use super::cobid;
use super::frame::CanFrame;

/// SYNC producer.
#[derive(Debug, Clone)]
pub struct SyncProducer {
    period: Duration,
    overflow: u8,
    counter: u8,
    next: Option<Duration>,
}

impl SyncProducer {
    /// A producer with period `period` (0x1006; zero = only [`next_frame`](Self::next_frame))
    /// and counter overflow `overflow` (0x1019: 0 = no counter byte, 2..=240 = counter; 1 and
    /// values above 240 are reserved and treated as 0).
    pub fn new(period: Duration, overflow: u8) -> Self {
        Self {
            period,
            overflow: if (2..=240).contains(&overflow) {
                overflow
            } else {
                0
            },
            counter: 0,
            next: None,
        }
    }

    /// The effective counter overflow value (0 = no counter).
    pub fn overflow(&self) -> u8 {
        self.overflow
    }

    /// The next SYNC frame, advancing the counter (1, 2, …, overflow, 1, …).
    pub fn next_frame(&mut self) -> CanFrame {
        if self.overflow == 0 {
            return CanFrame {
                id: cobid::SYNC,
                len: 0,
                data: [0; 8],
            };
        }
        self.counter = if self.counter >= self.overflow {
            1
        } else {
            self.counter + 1
        };
        CanFrame {
            id: cobid::SYNC,
            len: 1,
            data: [self.counter, 0, 0, 0, 0, 0, 0, 0],
        }
    }

    /// The SYNC due at `now`, if any: the first poll sends at once, then every `period` on a
    /// fixed grid (resynchronised when more than a period late).
    pub fn poll(&mut self, now: Duration) -> Option<CanFrame> {
        if self.period.is_zero() {
            return None;
        }
        match self.next {
            Some(next) if now < next => return None,
            Some(next) => {
                let n = next + self.period;
                self.next = Some(if n <= now { now + self.period } else { n });
            }
            None => self.next = Some(now + self.period),
        }
        Some(self.next_frame())
    }
}

/// A received SYNC.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct SyncEvent {
    /// The counter byte, when the producer sends one.
    pub counter: Option<u8>,
}

/// Decode a SYNC frame. `None` for another COB-ID or a length other than 0 or 1.
pub fn decode(frame: &CanFrame) -> Option<SyncEvent> {
    if frame.id != cobid::SYNC {
        return None;
    }
    match frame.len {
        0 => Some(SyncEvent { counter: None }),
        1 => Some(SyncEvent {
            counter: Some(frame.data[0]),
        }),
        _ => None,
    }
}

/// SYNC consumer: counts SYNCs so synchronous PDOs of type `n` fire on every `n`-th one.
#[derive(Debug, Clone, Default)]
pub struct SyncConsumer {
    count: u32,
}

impl SyncConsumer {
    /// A consumer that has seen no SYNC.
    pub fn new() -> Self {
        Self::default()
    }

    /// SYNCs seen (wrapping).
    pub fn count(&self) -> u32 {
        self.count
    }

    /// Feed any frame; a SYNC is counted and returned.
    pub fn on_frame(&mut self, frame: &CanFrame) -> Option<SyncEvent> {
        let e = decode(frame)?;
        self.count = self.count.wrapping_add(1);
        Some(e)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn counter_wraps_at_overflow() {
        let mut p = SyncProducer::new(Duration::ZERO, 3);
        let c: Vec<u8> = (0..7).map(|_| p.next_frame().data[0]).collect();
        assert_eq!(c, [1, 2, 3, 1, 2, 3, 1]);
        let mut p = SyncProducer::new(Duration::ZERO, 1);
        assert_eq!(p.next_frame().len, 0);
        assert_eq!(p.poll(Duration::from_secs(1)), None);
    }

    #[test]
    fn producer_period_and_consumer() {
        let ms = Duration::from_millis;
        let mut p = SyncProducer::new(ms(6), 0);
        let mut c = SyncConsumer::new();
        let mut n = 0;
        for t in 0..=60 {
            if let Some(f) = p.poll(ms(t)) {
                assert_eq!(c.on_frame(&f), Some(SyncEvent { counter: None }));
                n += 1;
            }
        }
        // t = 0, 6, …, 60: 11 SYNCs.
        assert_eq!(n, 11);
        assert_eq!(c.count(), 11);
        assert_eq!(decode(&CanFrame::new(0x80, &[1, 2]).unwrap()), None);
        assert_eq!(decode(&CanFrame::new(0x81, &[]).unwrap()), None);
    }
}
