//! Timestamps that carry their unit in the type.
//!
//! MulRan names files and poses in nanoseconds, Oxford Radar RobotCar in microseconds.
//! The original RobotCar loader compared microseconds with a nanosecond tolerance; here
//! a `TimestampUs` cannot be compared with a `TimestampNs`, and every Δt comparison goes
//! through [`Timestamp::abs_diff`], which returns a unit-free [`Duration`].

use std::fmt;
use std::time::Duration;

use serde::{Deserialize, Serialize};

/// The unit of a raw integer timestamp.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
pub enum TimeUnit {
    /// Nanoseconds (MulRan).
    #[serde(rename = "ns")]
    Nanoseconds,
    /// Microseconds (Oxford Radar RobotCar).
    #[serde(rename = "us")]
    Microseconds,
}

impl TimeUnit {
    /// Nanoseconds per tick of this unit.
    pub const fn nanos_per_tick(self) -> i64 {
        match self {
            TimeUnit::Nanoseconds => 1,
            TimeUnit::Microseconds => 1_000,
        }
    }

    /// Short name (`ns`, `us`).
    pub const fn symbol(self) -> &'static str {
        match self {
            TimeUnit::Nanoseconds => "ns",
            TimeUnit::Microseconds => "us",
        }
    }
}

impl fmt::Display for TimeUnit {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.symbol())
    }
}

/// A timestamp type whose unit is fixed by the type.
pub trait Timestamp:
    Copy + Ord + Eq + std::hash::Hash + fmt::Debug + Send + Sync + 'static
{
    /// The unit of [`Timestamp::raw`].
    const UNIT: TimeUnit;

    /// Wraps a raw integer in this unit.
    fn from_raw(raw: i64) -> Self;

    /// The raw integer in this unit.
    fn raw(self) -> i64;

    /// The timestamp in nanoseconds (i128: no overflow for any i64 input).
    fn as_nanos(self) -> i128 {
        i128::from(self.raw()) * i128::from(Self::UNIT.nanos_per_tick())
    }

    /// The timestamp in seconds (for display; use [`Timestamp::abs_diff`] to compare).
    fn as_secs_f64(self) -> f64 {
        self.raw() as f64 / (1e9 / Self::UNIT.nanos_per_tick() as f64)
    }

    /// |self − other| as a unit-free duration.
    fn abs_diff(self, other: Self) -> Duration {
        let nanos = (self.as_nanos() - other.as_nanos()).unsigned_abs();
        let secs = u64::try_from(nanos / 1_000_000_000).unwrap_or(u64::MAX);
        // The remainder is < 1e9, so it always fits in u32.
        let sub = u32::try_from(nanos % 1_000_000_000).unwrap_or(0);
        Duration::new(secs, sub)
    }

    /// The raw value tagged with its unit (for storage in unit-agnostic records).
    fn tagged(self) -> TaggedTimestamp {
        TaggedTimestamp {
            value: self.raw(),
            unit: Self::UNIT,
        }
    }
}

/// A MulRan timestamp in nanoseconds.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize, Deserialize)]
#[serde(transparent)]
pub struct TimestampNs(pub i64);

/// An Oxford Radar RobotCar timestamp in microseconds.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize, Deserialize)]
#[serde(transparent)]
pub struct TimestampUs(pub i64);

impl Timestamp for TimestampNs {
    const UNIT: TimeUnit = TimeUnit::Nanoseconds;
    fn from_raw(raw: i64) -> Self {
        TimestampNs(raw)
    }
    fn raw(self) -> i64 {
        self.0
    }
}

impl Timestamp for TimestampUs {
    const UNIT: TimeUnit = TimeUnit::Microseconds;
    fn from_raw(raw: i64) -> Self {
        TimestampUs(raw)
    }
    fn raw(self) -> i64 {
        self.0
    }
}

impl fmt::Display for TimestampNs {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{} ns", self.0)
    }
}

impl fmt::Display for TimestampUs {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{} us", self.0)
    }
}

/// A raw timestamp with its unit, for records that mix datasets ([`crate::Reading`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TaggedTimestamp {
    /// The raw integer, in `unit`.
    pub value: i64,
    /// The unit of `value`.
    pub unit: TimeUnit,
}

impl TaggedTimestamp {
    /// The timestamp in nanoseconds.
    pub fn as_nanos(self) -> i128 {
        i128::from(self.value) * i128::from(self.unit.nanos_per_tick())
    }

    /// The timestamp in seconds.
    pub fn as_secs_f64(self) -> f64 {
        self.value as f64 / (1e9 / self.unit.nanos_per_tick() as f64)
    }
}

impl fmt::Display for TaggedTimestamp {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{} {}", self.value, self.unit)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn one_second_is_a_million_us_and_a_billion_ns() {
        let d_us = TimestampUs(1_547_131_047_353_776).abs_diff(TimestampUs(1_547_131_046_353_776));
        let d_ns =
            TimestampNs(1_567_410_201_812_840_928).abs_diff(TimestampNs(1_567_410_200_812_840_928));
        assert_eq!(d_us, Duration::from_secs(1));
        assert_eq!(d_ns, Duration::from_secs(1));
        // 1000 us is a millisecond, not a microsecond (the original loader's pitfall).
        assert_eq!(
            TimestampUs(1000).abs_diff(TimestampUs(0)),
            Duration::from_millis(1)
        );
    }

    #[test]
    fn abs_diff_is_symmetric_and_exact_at_extremes() {
        let a = TimestampNs(i64::MIN);
        let b = TimestampNs(i64::MAX);
        assert_eq!(a.abs_diff(b), b.abs_diff(a));
        assert_eq!(a.abs_diff(b).as_nanos(), u128::from(u64::MAX));
    }

    #[test]
    fn tagged_keeps_the_unit() {
        let t = TimestampUs(1_547_131_046_353_776).tagged();
        assert_eq!(t.unit, TimeUnit::Microseconds);
        assert_eq!(t.as_nanos(), 1_547_131_046_353_776_000);
        assert!((t.as_secs_f64() - 1_547_131_046.353_776).abs() < 1e-6);
    }
}
