//! The torque command's way from the object dictionary to the motor in real time: a transport
//! delay ([`crate::plant::real_world::RealWorld::transport_delay`]). Each change of the command
//! is queued with the time it takes effect; the physics integrate up to each due time under the
//! command in force, then switch ([`super::RotorNode`]'s `advance_to`).
//!
//! Fixed capacity, no allocation. The delay is below the period and the command changes at most
//! a few times a period, so [`DELAY_LINE_CAP`] changes in flight are many; when full, the oldest
//! takes effect early (and is counted).

use std::time::Duration;

/// Changes of the command in flight at most.
pub const DELAY_LINE_CAP: usize = 16;

/// Commands (N·m) with the times they take effect, oldest first.
#[derive(Debug, Clone)]
pub struct DelayLine {
    items: [(Duration, f64); DELAY_LINE_CAP],
    head: usize,
    len: usize,
    /// The command last queued (or in force, when nothing is queued).
    last: f64,
    /// Changes that took effect early because the line was full.
    pub early: u64,
}

impl Default for DelayLine {
    fn default() -> Self {
        Self {
            items: [(Duration::ZERO, 0.0); DELAY_LINE_CAP],
            head: 0,
            len: 0,
            last: 0.0,
            early: 0,
        }
    }
}

impl DelayLine {
    /// The command that will be in force once everything queued has taken effect.
    pub fn last(&self) -> f64 {
        self.last
    }

    /// Queue `command` to take effect at `due` (due times must not decrease). When the line is
    /// full the oldest change is returned to be applied at once.
    pub fn push(&mut self, due: Duration, command: f64) -> Option<(Duration, f64)> {
        let early = if self.len == DELAY_LINE_CAP {
            self.early += 1;
            self.pop()
        } else {
            None
        };
        self.items[(self.head + self.len) % DELAY_LINE_CAP] = (due, command);
        self.len += 1;
        self.last = command;
        early
    }

    /// The oldest change if it is due at or before `now`.
    pub fn pop_due(&mut self, now: Duration) -> Option<(Duration, f64)> {
        (self.len > 0 && self.items[self.head].0 <= now)
            .then(|| self.pop())
            .flatten()
    }

    fn pop(&mut self) -> Option<(Duration, f64)> {
        if self.len == 0 {
            return None;
        }
        let item = self.items[self.head];
        self.head = (self.head + 1) % DELAY_LINE_CAP;
        self.len -= 1;
        Some(item)
    }

    /// Forget what is queued; `command` is in force.
    pub fn reset(&mut self, command: f64) {
        self.head = 0;
        self.len = 0;
        self.last = command;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn ms(n: u64) -> Duration {
        Duration::from_millis(n)
    }

    #[test]
    fn changes_take_effect_in_order_when_due() {
        let mut d = DelayLine::default();
        assert!(d.push(ms(2), 1.0).is_none());
        assert!(d.push(ms(3), 2.0).is_none());
        assert_eq!(d.last(), 2.0);
        assert_eq!(d.pop_due(ms(1)), None);
        assert_eq!(d.pop_due(ms(2)), Some((ms(2), 1.0)));
        assert_eq!(d.pop_due(ms(2)), None);
        assert_eq!(d.pop_due(ms(9)), Some((ms(3), 2.0)));
        assert_eq!(d.pop_due(ms(9)), None);
    }

    #[test]
    fn a_full_line_hands_back_its_oldest_change() {
        let mut d = DelayLine::default();
        for i in 0..DELAY_LINE_CAP as u64 {
            assert!(d.push(ms(i), i as f64).is_none());
        }
        assert_eq!(d.push(ms(100), -1.0), Some((ms(0), 0.0)));
        assert_eq!(d.early, 1);
        assert_eq!(d.pop_due(ms(1)), Some((ms(1), 1.0)));
        d.reset(5.0);
        assert_eq!(d.pop_due(ms(1000)), None);
        assert_eq!(d.last(), 5.0);
    }
}
