//! Integer time: every schedule and deadline of the robot compares nanoseconds, never sums of
//! floating-point steps, so that a change of rate or of step cannot flip an outcome by rounding.
//! Messages still carry seconds as `f64` (`Nanos::as_secs_f64`); comparisons never do.

use serde::{Deserialize, Serialize};

/// A time on the robot's clock (nanoseconds since it started), or a duration.
#[derive(
    Clone, Copy, Debug, Default, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize, Deserialize,
)]
pub struct Nanos(pub u64);

impl Nanos {
    pub const ZERO: Nanos = Nanos(0);
    pub const MAX: Nanos = Nanos(u64::MAX);

    pub const fn from_millis(ms: u64) -> Nanos {
        Nanos(ms * 1_000_000)
    }

    pub const fn from_secs(s: u64) -> Nanos {
        Nanos(s * 1_000_000_000)
    }

    /// Seconds rounded to the nearest nanosecond; negative or NaN is zero, too large saturates.
    pub fn from_secs_f64(s: f64) -> Nanos {
        if s.is_nan() || s <= 0.0 {
            Nanos(0)
        } else if s >= u64::MAX as f64 / 1e9 {
            Nanos::MAX
        } else {
            Nanos((s * 1e9).round() as u64)
        }
    }

    /// The period of a rate, rounded to the nanosecond (a rate of 0 or less never comes due).
    pub fn period_of_hz(rate_hz: f64) -> Nanos {
        if rate_hz.is_finite() && rate_hz > 0.0 {
            Nanos::from_secs_f64(1.0 / rate_hz).max(Nanos(1))
        } else {
            Nanos::MAX
        }
    }

    pub fn as_secs_f64(self) -> f64 {
        // Whole seconds and the rest apart, so that large times keep their nanoseconds.
        (self.0 / 1_000_000_000) as f64 + (self.0 % 1_000_000_000) as f64 * 1e-9
    }

    pub const fn saturating_sub(self, other: Nanos) -> Nanos {
        Nanos(self.0.saturating_sub(other.0))
    }

    pub const fn saturating_add(self, other: Nanos) -> Nanos {
        Nanos(self.0.saturating_add(other.0))
    }
}

impl std::ops::Add for Nanos {
    type Output = Nanos;
    fn add(self, rhs: Nanos) -> Nanos {
        self.saturating_add(rhs)
    }
}

impl std::ops::Sub for Nanos {
    type Output = Nanos;
    /// Saturating: an earlier time minus a later one is zero.
    fn sub(self, rhs: Nanos) -> Nanos {
        self.saturating_sub(rhs)
    }
}

impl std::fmt::Display for Nanos {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{:.3} s", self.as_secs_f64())
    }
}

/// Something due at a fixed rate: due at `start`, then exactly one period after it was due
/// (not after it ran), so that a loop whose step does not divide the period still keeps the
/// rate on average. A loop that fell more than a period behind skips the missed instants rather
/// than bursting.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Schedule {
    period: Nanos,
    next: Nanos,
}

impl Schedule {
    pub fn new(period: Nanos, start: Nanos) -> Schedule {
        Schedule {
            period,
            next: start,
        }
    }

    pub fn every_hz(rate_hz: f64) -> Schedule {
        Schedule::new(Nanos::period_of_hz(rate_hz), Nanos::ZERO)
    }

    pub fn period(&self) -> Nanos {
        self.period
    }

    /// Whether it is due at `now`; if so, the next instant is set.
    pub fn due(&mut self, now: Nanos) -> bool {
        if now < self.next {
            return false;
        }
        let next = self.next.saturating_add(self.period);
        self.next = if next <= now {
            // Behind by more than a period: the next instant on the grid after `now`.
            let behind = (now.0 - self.next.0) / self.period.0.max(1);
            Nanos(
                self.next
                    .0
                    .saturating_add((behind + 1).saturating_mul(self.period.0)),
            )
        } else {
            next
        };
        true
    }

    /// Makes it due at `now` (for example: a mode change must be told at once).
    pub fn due_now(&mut self, now: Nanos) {
        self.next = self.next.min(now);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn seconds_round_trip_to_the_nanosecond() {
        assert_eq!(Nanos::from_secs_f64(0.05), Nanos(50_000_000));
        assert_eq!(Nanos::from_secs_f64(-1.0), Nanos::ZERO);
        assert_eq!(Nanos::from_secs_f64(f64::NAN), Nanos::ZERO);
        assert_eq!(Nanos(1_500_000_000).as_secs_f64(), 1.5);
        assert_eq!(Nanos::period_of_hz(5.0), Nanos::from_millis(200));
        assert_eq!(Nanos::period_of_hz(0.0), Nanos::MAX);
    }

    #[test]
    fn a_schedule_keeps_its_rate_when_the_step_does_not_divide_the_period() {
        // A 5 Hz schedule polled every 30 ms for 60 s comes due exactly 300 times.
        let mut s = Schedule::every_hz(5.0);
        let due = (0..2000)
            .filter(|k| s.due(Nanos::from_millis(30 * k)))
            .count();
        assert_eq!(due, 300);
        // Polled at the period itself: every poll.
        let mut s = Schedule::every_hz(20.0);
        assert!((0..100).all(|k| s.due(Nanos::from_millis(50 * k))));
    }

    #[test]
    fn a_schedule_that_fell_behind_skips_rather_than_bursts() {
        let mut s = Schedule::every_hz(10.0);
        assert!(s.due(Nanos::ZERO));
        assert!(s.due(Nanos::from_millis(1050)));
        assert!(!s.due(Nanos::from_millis(1060)));
        assert!(s.due(Nanos::from_millis(1100)));
    }
}
