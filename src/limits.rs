//! The limits an axis runs within, decided once from the configuration and what the drive
//! reported: the host torque limit ([`TorqueLimit`], never "none") and the soft travel limits
//! ([`Travel`]).
//!
//! The host torque limit is min(`[controller].torque_limit` if given, the drive's max torque
//! 0x6072 in N·m, else its rated torque 0x6076): the law's anti-windup must know the limit the
//! command will actually meet, and a command beyond what the drive applies only winds the
//! integrators up. The daemon decides it at bring-up ([`TorqueLimit::at_bring_up`], with the
//! drive's figures); the offline tools (`sim`, `compare`, `stability`'s simulation) decide it
//! from `[drive].max_torque` and `[drive].rated_torque` ([`TorqueLimit::offline`]), so what they
//! predict is what runs against a drive that reports those figures.
//!
//! Pure: no I/O, no allocation.

use serde::{Deserialize, Serialize};

use crate::config::Config;
use crate::drive::DriveInfo;

/// Where the host torque limit in force came from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum TorqueLimitSource {
    /// `[controller].torque_limit`, the smallest of the three.
    Controller,
    /// The drive's max torque 0x6072 (written from `[drive].max_torque`, or read).
    DriveMaxTorque,
    /// The drive's rated torque 0x6076 (the drive has no 0x6072).
    RatedTorque,
}

impl TorqueLimitSource {
    /// For logs and the status: what the figure is.
    pub fn describe(&self) -> &'static str {
        match self {
            Self::Controller => "[controller].torque_limit",
            Self::DriveMaxTorque => "the drive's max torque 0x6072",
            Self::RatedTorque => "the drive's rated torque 0x6076 (no 0x6072)",
        }
    }
}

/// The host torque limit in force, N·m, and where it came from.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct TorqueLimit {
    /// ±N·m.
    pub value: f64,
    /// Its origin.
    pub source: TorqueLimitSource,
}

impl TorqueLimit {
    /// min(`controller` if given, `drive_max` if the drive has one, else `rated`), N·m. A
    /// controller limit equal to the drive's counts as the drive's.
    pub fn effective(controller: Option<f64>, drive_max: Option<f64>, rated: f64) -> Self {
        let drive = match drive_max {
            Some(m) => Self {
                value: m,
                source: TorqueLimitSource::DriveMaxTorque,
            },
            None => Self {
                value: rated,
                source: TorqueLimitSource::RatedTorque,
            },
        };
        match controller {
            Some(c) if c < drive.value => Self {
                value: c,
                source: TorqueLimitSource::Controller,
            },
            _ => drive,
        }
    }

    /// The limit the daemon runs with: `[controller].torque_limit` against what the drive
    /// reported at bring-up (its 0x6072 and rated torque).
    pub fn at_bring_up(config: &Config, info: &DriveInfo) -> Self {
        Self::effective(
            config.controller.torque_limit,
            info.max_torque,
            info.rated_torque,
        )
    }

    /// The limit the offline tools assume: `[controller].torque_limit` against
    /// `[drive].max_torque` (what bring-up writes to 0x6072) and `[drive].rated_torque`.
    pub fn offline(config: &Config) -> Self {
        Self::effective(
            config.controller.torque_limit,
            config.drive.max_torque,
            config.drive.rated_torque,
        )
    }
}

impl std::fmt::Display for TorqueLimit {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "±{} N·m ({})", self.value, self.source.describe())
    }
}

/// The soft travel limits of an axis, rad (infinite where none is configured).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Travel {
    /// The lowest position allowed, rad (−∞: none).
    pub min: f64,
    /// The highest position allowed, rad (+∞: none).
    pub max: f64,
}

impl Default for Travel {
    fn default() -> Self {
        Self::NONE
    }
}

impl Travel {
    /// No limit either way.
    pub const NONE: Travel = Travel {
        min: f64::NEG_INFINITY,
        max: f64::INFINITY,
    };

    /// `[safety].min_position` / `max_position` of a configuration.
    pub fn of(config: &Config) -> Self {
        Self {
            min: config.safety.min_position.unwrap_or(f64::NEG_INFINITY),
            max: config.safety.max_position.unwrap_or(f64::INFINITY),
        }
    }

    /// Is `position` within the limits (both included)?
    #[inline]
    pub fn contains(&self, position: f64) -> bool {
        position >= self.min && position <= self.max
    }

    /// The limit `position` is beyond, if it is beyond one.
    #[inline]
    pub fn crossed(&self, position: f64) -> Option<f64> {
        if position < self.min {
            Some(self.min)
        } else if position > self.max {
            Some(self.max)
        } else {
            None
        }
    }
}

/// What one axis runs within, as decided at bring-up: its host torque limit and soft travel
/// limits (the services report them and check requests against them).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct AxisLimits {
    /// The host torque limit in force.
    pub torque: TorqueLimit,
    /// The soft travel limits.
    pub travel: Travel,
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_smallest_wins_and_none_is_never_the_answer() {
        use TorqueLimitSource::*;
        let l = TorqueLimit::effective(None, None, 3.4);
        assert_eq!((l.value, l.source), (3.4, RatedTorque));
        let l = TorqueLimit::effective(None, Some(1.7), 3.4);
        assert_eq!((l.value, l.source), (1.7, DriveMaxTorque));
        let l = TorqueLimit::effective(Some(0.5), Some(1.7), 3.4);
        assert_eq!((l.value, l.source), (0.5, Controller));
        let l = TorqueLimit::effective(Some(2.0), Some(1.7), 3.4);
        assert_eq!((l.value, l.source), (1.7, DriveMaxTorque));
        let l = TorqueLimit::effective(Some(5.0), None, 3.4);
        assert_eq!((l.value, l.source), (3.4, RatedTorque));
    }

    #[test]
    fn travel_limits() {
        let t = Travel {
            min: -1.0,
            max: 2.0,
        };
        assert!(t.contains(-1.0) && t.contains(2.0) && !t.contains(2.0001));
        assert_eq!(t.crossed(-1.5), Some(-1.0));
        assert_eq!(t.crossed(3.0), Some(2.0));
        assert_eq!(t.crossed(0.0), None);
        assert!(Travel::NONE.contains(1e300));
    }
}
