//! The daemon's clocks, passed in: the host's, or a manual one that tests advance by hand.
//!
//! The loop reads two clocks: a monotonic one for periods and stage latencies
//! ([`Clock::elapsed`], since the clock's origin) and the wall clock every stamp on the wire
//! uses ([`Clock::wall_ns`], ns since the Unix epoch). With a [`ManualClock`], keyframe,
//! STALE, snapshot and stats timing are tested without sleeping.

use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

/// Where the daemon reads the time.
pub trait Clock: Send + Sync {
    /// Monotonic time since the clock's origin.
    fn elapsed(&self) -> Duration;
    /// Wall time in ns since the Unix epoch.
    fn wall_ns(&self) -> u64;
}

/// The host's clocks: [`Instant`] and the system wall clock.
#[derive(Debug, Clone, Copy)]
pub struct HostClock {
    origin: Instant,
}

impl HostClock {
    /// A host clock whose monotonic origin is now.
    pub fn new() -> Self {
        HostClock { origin: Instant::now() }
    }
}

impl Default for HostClock {
    fn default() -> Self {
        Self::new()
    }
}

impl Clock for HostClock {
    fn elapsed(&self) -> Duration {
        self.origin.elapsed()
    }

    fn wall_ns(&self) -> u64 {
        terraspec_ipc::wall_ns()
    }
}

/// A clock that moves only when told; clones share one time.
#[derive(Debug, Clone)]
pub struct ManualClock {
    elapsed_ns: Arc<AtomicU64>,
    wall_ns: Arc<AtomicU64>,
}

impl ManualClock {
    /// A clock at monotonic 0 and wall time `wall_ns`.
    pub fn starting_at(wall_ns: u64) -> Self {
        ManualClock { elapsed_ns: Arc::new(AtomicU64::new(0)), wall_ns: Arc::new(AtomicU64::new(wall_ns)) }
    }

    /// Moves both clocks on by `by`.
    pub fn advance(&self, by: Duration) {
        let ns = by.as_nanos() as u64;
        self.elapsed_ns.fetch_add(ns, Ordering::SeqCst);
        self.wall_ns.fetch_add(ns, Ordering::SeqCst);
    }
}

impl Clock for ManualClock {
    fn elapsed(&self) -> Duration {
        Duration::from_nanos(self.elapsed_ns.load(Ordering::SeqCst))
    }

    fn wall_ns(&self) -> u64 {
        self.wall_ns.load(Ordering::SeqCst)
    }
}

/// Microseconds on `clock` since `start` (a reading of [`Clock::elapsed`]).
pub fn micros_since(clock: &dyn Clock, start: Duration) -> f32 {
    clock.elapsed().saturating_sub(start).as_secs_f32() * 1e6
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_manual_clock_moves_only_when_advanced_and_clones_share_it() {
        let clock = ManualClock::starting_at(5_000);
        let view: Arc<dyn Clock> = Arc::new(clock.clone());
        assert_eq!((view.elapsed(), view.wall_ns()), (Duration::ZERO, 5_000));
        clock.advance(Duration::from_millis(3));
        assert_eq!((view.elapsed(), view.wall_ns()), (Duration::from_millis(3), 3_005_000));
        assert!((micros_since(&*view, Duration::from_millis(1)) - 2_000.0).abs() < 1e-3);
    }

    #[test]
    fn the_host_clock_is_monotonic_and_on_the_wire_clock() {
        let clock = HostClock::new();
        let (a, b) = (clock.elapsed(), clock.elapsed());
        assert!(b >= a);
        assert!(clock.wall_ns().abs_diff(terraspec_ipc::wall_ns()) < 60_000_000_000);
    }
}
