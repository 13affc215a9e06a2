//! A warning that repeats is logged at most once per period, with how many were held back.

use std::time::Duration;

/// One kind of warning's rate limit.
#[derive(Debug, Clone)]
pub struct Throttle {
    period_ns: u64,
    last_ns: Option<u64>,
    held: u64,
}

impl Throttle {
    /// At most one line per `period`.
    pub fn new(period: Duration) -> Throttle {
        Throttle { period_ns: period.as_nanos() as u64, last_ns: None, held: 0 }
    }

    /// `Some(held)` when a line is due at `now_ns` (with how many were held back since the
    /// last one); `None` when this one is held back and counted.
    pub fn due(&mut self, now_ns: u64) -> Option<u64> {
        match self.last_ns {
            Some(last) if now_ns.saturating_sub(last) < self.period_ns => {
                self.held += 1;
                None
            }
            _ => {
                self.last_ns = Some(now_ns);
                Some(std::mem::take(&mut self.held))
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn one_line_per_period_carries_the_count_held_back() {
        let mut t = Throttle::new(Duration::from_secs(5));
        let s = 1_000_000_000;
        assert_eq!(t.due(10 * s), Some(0));
        assert_eq!((0..40).filter_map(|i| t.due(10 * s + i * s / 10)).count(), 0, "4 s of repeats held back");
        assert_eq!(t.due(15 * s), Some(40));
        assert_eq!(t.due(15 * s + 1), None);
        assert_eq!(t.due(30 * s), Some(1));
    }
}
