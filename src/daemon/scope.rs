//! The triggered scope (`ctl scope`): a trigger armed on the services' ring of an axis' last
//! cycles ([`crate::axis::handle::SampleRing`], read through [`Axis::samples`]), and the capture
//! of `pre` seconds before the triggering sample and `post` seconds after it.
//!
//! The trigger rules are pure functions ([`Trigger::fires`], [`find_trigger`], [`window`]); the
//! request `{"cmd":"scope",…}` is answered by [`capture`], an async task of the control socket
//! that polls the ring every few milliseconds until the trigger fires and its `post` samples have
//! come: it never blocks the services' thread or the other clients, and the RT side never sees it.

use std::fmt;
use std::str::FromStr;
use std::time::Duration;

use serde::{Deserialize, Serialize};
use serde_json::{json, Value};

use crate::axis::service::{Axis, AxisSet};
use crate::axis::CycleSample;
use crate::daemon::flight::samples_in;
use crate::daemon::protocol::{error_reply, WireSample};
use crate::servo::ServoState;

/// `pre` when not given, s.
pub const DEFAULT_PRE: f64 = 0.5;
/// `post` when not given, s.
pub const DEFAULT_POST: f64 = 2.0;
/// `timeout` when not given, s.
pub const DEFAULT_TIMEOUT: f64 = 60.0;
/// The longest capture, `pre + post`, s: the ring holds at least 10 s more than the flight
/// recorder's span, so a capture this long is always still in it when it completes.
pub const MAX_SPAN: f64 = 10.0;
/// The longest wait for a trigger, s.
pub const MAX_TIMEOUT: f64 = 3600.0;
/// How often the capture looks at the ring.
const POLL: Duration = Duration::from_millis(10);

/// What starts a capture.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(try_from = "String", into = "String")]
pub enum Trigger {
    /// The first sample of a move (a move already under way when armed does not count).
    Move,
    /// The first sample in Fault after one that was not.
    Fault,
    /// The first sample with |e| > X rad.
    ErrorAbove(f64),
    /// The first sample with θ on the other side of X rad (or on it) from the sample before.
    PositionCross(f64),
}

/// Why a trigger's text is not one.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("trigger must be move, fault, error-above=RAD or position-cross=RAD, got {0:?}")]
pub struct BadTrigger(String);

impl FromStr for Trigger {
    type Err = BadTrigger;
    fn from_str(s: &str) -> Result<Self, BadTrigger> {
        let bad = || BadTrigger(s.to_string());
        let number = |v: &str| v.trim().parse::<f64>().ok().filter(|x| x.is_finite());
        match s.split_once('=') {
            None if s == "move" => Ok(Trigger::Move),
            None if s == "fault" => Ok(Trigger::Fault),
            Some(("error-above", v)) => number(v)
                .filter(|x| *x >= 0.0)
                .map(Trigger::ErrorAbove)
                .ok_or_else(bad),
            Some(("position-cross", v)) => number(v).map(Trigger::PositionCross).ok_or_else(bad),
            _ => Err(bad()),
        }
    }
}

impl TryFrom<String> for Trigger {
    type Error = BadTrigger;
    fn try_from(s: String) -> Result<Self, BadTrigger> {
        s.parse()
    }
}

impl fmt::Display for Trigger {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Trigger::Move => write!(f, "move"),
            Trigger::Fault => write!(f, "fault"),
            Trigger::ErrorAbove(x) => write!(f, "error-above={x}"),
            Trigger::PositionCross(x) => write!(f, "position-cross={x}"),
        }
    }
}

impl From<Trigger> for String {
    fn from(t: Trigger) -> String {
        t.to_string()
    }
}

fn in_fault(s: &CycleSample) -> bool {
    matches!(s.state, ServoState::Fault { .. })
}

impl Trigger {
    /// Whether `s` fires the trigger, `prev` being the sample before it (none: the ring held
    /// nothing when the trigger was armed).
    pub fn fires(&self, prev: Option<&CycleSample>, s: &CycleSample) -> bool {
        match *self {
            Trigger::Move => s.move_id != 0 && prev.is_none_or(|p| p.move_id != s.move_id),
            Trigger::Fault => in_fault(s) && !prev.is_some_and(in_fault),
            Trigger::ErrorAbove(x) => s.error.abs() > x,
            Trigger::PositionCross(x) => prev.is_some_and(|p| {
                (p.position < x && s.position >= x) || (p.position > x && s.position <= x)
            }),
        }
    }
}

/// The index in `samples` of the first that fires `trigger`, `prev` being the sample before
/// the first of them.
pub fn find_trigger(
    trigger: Trigger,
    prev: Option<&CycleSample>,
    samples: &[CycleSample],
) -> Option<usize> {
    let mut before = prev;
    for (i, s) in samples.iter().enumerate() {
        if trigger.fires(before, s) {
            return Some(i);
        }
        before = Some(s);
    }
    None
}

/// The samples of a capture triggered at cycle `k`: `pre` cycles before it, its own, `post`
/// after (those `samples` holds).
pub fn window(samples: &[CycleSample], k: u64, pre: u64, post: u64) -> Vec<CycleSample> {
    let from = k.saturating_sub(pre);
    samples
        .iter()
        .filter(|s| (from..=k + post).contains(&s.k))
        .copied()
        .collect()
}

/// A `scope` request's capture.
#[derive(Debug, Clone, PartialEq)]
pub struct ScopeSpec {
    /// What starts the capture.
    pub trigger: Trigger,
    /// Seconds before the trigger (default [`DEFAULT_PRE`]).
    pub pre: Option<f64>,
    /// Seconds after it (default [`DEFAULT_POST`]).
    pub post: Option<f64>,
    /// Give up after this many seconds without a trigger (default [`DEFAULT_TIMEOUT`]).
    pub timeout: Option<f64>,
}

impl ScopeSpec {
    /// `(pre, post, timeout)`, s, with their defaults; refused with the figures when out of
    /// range.
    pub fn spans(&self) -> Result<(f64, f64, f64), String> {
        let pre = self.pre.unwrap_or(DEFAULT_PRE);
        let post = self.post.unwrap_or(DEFAULT_POST);
        let timeout = self.timeout.unwrap_or(DEFAULT_TIMEOUT);
        for (name, v) in [("pre", pre), ("post", post)] {
            if !(v.is_finite() && v >= 0.0) {
                return Err(format!(
                    "scope \"{name}\" must be a finite, non-negative duration, got {v}"
                ));
            }
        }
        if pre + post > MAX_SPAN {
            return Err(format!(
                "scope \"pre\" + \"post\" must be at most {MAX_SPAN} s (what the ring is sure to hold), got {}",
                pre + post
            ));
        }
        if !(timeout.is_finite() && timeout > 0.0 && timeout <= MAX_TIMEOUT) {
            return Err(format!(
                "scope \"timeout\" must be more than 0 and at most {MAX_TIMEOUT} s, got {timeout}"
            ));
        }
        Ok((pre, post, timeout))
    }
}

/// Arm `spec`'s trigger on the ring of `axis` (named, or the only one), wait for it and for
/// the samples after it, and answer `{"ok":true,"trigger","k_trigger","t_trigger","period",
/// "pre","post","dropped","samples":[S…]}` — or `{"ok":false,"error":"no trigger within S s"}`.
pub async fn capture(axes: &AxisSet, axis: Option<&str>, spec: &ScopeSpec) -> Value {
    match run(axes, axis, spec).await {
        Ok(v) => v,
        Err(e) => error_reply(&e),
    }
}

async fn run(axes: &AxisSet, axis: Option<&str>, spec: &ScopeSpec) -> Result<Value, String> {
    let (pre, post, timeout) = spec.spans()?;
    let a: &dyn Axis = axes.pick(axis).map_err(|e| e.to_string())?;
    let look = |since: u64, max: usize| a.samples(since, max).map_err(|e| e.to_string());
    // Armed now: the newest sample held is the one before the first that may fire.
    let first = look(u64::MAX, 1)?;
    let (mut next, mut prev) = if first.oldest == u64::MAX {
        (0, None) // the ring is empty
    } else {
        let newest = first.next - 1;
        (first.next, look(newest, 1)?.samples.first().copied())
    };
    let period = first.period;
    let (n_pre, n_post) = (samples_in(pre, period), samples_in(post, period));
    let give_up = tokio::time::Instant::now() + Duration::from_secs_f64(timeout);
    let mut tick = tokio::time::interval(POLL);
    let fired = loop {
        tick.tick().await;
        let w = look(next, usize::MAX)?;
        if let Some(i) = find_trigger(spec.trigger, prev.as_ref(), &w.samples) {
            break w.samples[i];
        }
        prev = w.samples.last().copied().or(prev);
        next = w.next;
        if tokio::time::Instant::now() >= give_up {
            return Err(format!("no trigger within {timeout} s"));
        }
    };
    // The samples after it: they come at the loop's pace (a loop that stops sending them ends
    // the wait after `post` and a few seconds more).
    let last = fired.k + n_post;
    let give_up = tokio::time::Instant::now() + Duration::from_secs_f64(post + 5.0);
    loop {
        let w = look(last, 1)?;
        if w.next > last {
            break;
        }
        if tokio::time::Instant::now() >= give_up {
            return Err(format!(
                "the trigger fired at cycle {} but the loop stopped sending samples before {post} s after it",
                fired.k
            ));
        }
        tick.tick().await;
    }
    let w = look(fired.k.saturating_sub(n_pre), (n_pre + n_post + 1) as usize)?;
    let samples: Vec<WireSample> = window(&w.samples, fired.k, n_pre, n_post)
        .iter()
        .map(WireSample::from)
        .collect();
    Ok(json!({
        "ok": true,
        "trigger": spec.trigger,
        "k_trigger": fired.k,
        "t_trigger": fired.t,
        "period": period,
        "pre": pre,
        "post": post,
        "dropped": w.dropped,
        "samples": samples,
    }))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::axis::handle::tests::sample;
    use crate::servo::FaultKind;

    fn run_of(n: u64, f: impl Fn(u64, &mut CycleSample)) -> Vec<CycleSample> {
        (0..n)
            .map(|k| {
                let mut s = sample(k);
                f(k, &mut s);
                s
            })
            .collect()
    }

    #[test]
    fn triggers_parse_and_print() {
        for (text, t) in [
            ("move", Trigger::Move),
            ("fault", Trigger::Fault),
            ("error-above=0.01", Trigger::ErrorAbove(0.01)),
            ("position-cross=-2.5", Trigger::PositionCross(-2.5)),
        ] {
            assert_eq!(text.parse::<Trigger>(), Ok(t));
            assert_eq!(t.to_string(), text);
        }
        for bad in [
            "",
            "moves",
            "error-above",
            "error-above=-1",
            "position-cross=x",
            "fault=1",
        ] {
            assert!(bad.parse::<Trigger>().is_err(), "{bad}");
        }
    }

    #[test]
    fn error_above_fires_on_the_first_sample_over_x() {
        // e_k = k·1e-3 rad: |e| > 0.0405 first at k = 41 (0.041); 0.04 itself is not over.
        let s = run_of(100, |_, _| {});
        assert_eq!(
            find_trigger(Trigger::ErrorAbove(0.0405), None, &s),
            Some(41)
        );
        // A negative error counts by its size.
        let s = run_of(100, |k, s| s.error = -(k as f64) * 1e-3);
        assert_eq!(
            find_trigger(Trigger::ErrorAbove(0.0405), None, &s),
            Some(41)
        );
        assert_eq!(find_trigger(Trigger::ErrorAbove(1.0), None, &s), None);
    }

    #[test]
    fn position_cross_fires_on_the_crossing_sample() {
        // θ_k = 1 − k·1e-3: below 0.9505 first at k = 50 (0.95), downwards.
        let s = run_of(100, |_, _| {});
        assert_eq!(
            find_trigger(Trigger::PositionCross(0.9505), None, &s),
            Some(50)
        );
        // Landing exactly on X is the crossing; upwards too.
        let up = run_of(100, |k, s| s.position = k as f64 * 0.25);
        assert_eq!(
            find_trigger(Trigger::PositionCross(5.0), None, &up),
            Some(20)
        );
        // The first sample has nothing before it: it does not cross, whatever its side.
        assert_eq!(find_trigger(Trigger::PositionCross(0.0), None, &up), None);
        let prev = CycleSample {
            position: -1.0,
            ..up[0]
        };
        assert_eq!(
            find_trigger(Trigger::PositionCross(0.0), Some(&prev), &up),
            Some(0)
        );
    }

    #[test]
    fn move_and_fault_fire_on_their_first_sample_only() {
        // A move under way when armed (ids 3) does not fire; the next one (id 4) does, at its
        // first sample.
        let s = run_of(60, |k, s| {
            s.move_id = match k {
                0..=9 => 3,
                10..=19 => 0,
                _ => 4,
            }
        });
        let prev = CycleSample { move_id: 3, ..s[0] };
        assert_eq!(find_trigger(Trigger::Move, Some(&prev), &s), Some(20));
        let fault = ServoState::Fault {
            fault: FaultKind::Emcy { code: 0x2310 },
        };
        let s = run_of(60, |k, s| {
            if k >= 33 {
                s.state = fault;
            }
        });
        assert_eq!(find_trigger(Trigger::Fault, None, &s), Some(33));
        // Armed while in fault: only a new fault fires.
        assert_eq!(find_trigger(Trigger::Fault, Some(&s[40]), &s[41..]), None);
    }

    #[test]
    fn the_window_holds_exactly_pre_samples_before_the_trigger() {
        let s = run_of(1000, |_, _| {});
        // 0.5 s before and 2 s after at 6 ms: 83 samples (83·6 ms = 0.498 s) and 333.
        let (pre, post) = (samples_in(0.5, 0.006), samples_in(2.0, 0.006));
        assert_eq!((pre, post), (83, 333));
        let w = window(&s, 400, pre, post);
        assert_eq!(w.len() as u64, pre + 1 + post);
        assert_eq!(w.iter().filter(|s| s.k < 400).count(), 83);
        assert_eq!((w[0].k, w.last().unwrap().k), (317, 733));
        // Every pre-trigger sample lies within 0.5 s before the trigger.
        assert!(w.iter().all(|x| x.t >= s[400].t - 0.5 - 1e-12));
        // At 5 ms the exact multiple counts in full.
        assert_eq!(samples_in(2.0, 0.005), 400);
        // Near the ring's start there are fewer.
        assert_eq!(window(&s, 10, pre, 0).len(), 11);
    }
}
