//! Telling a localiser restarted on an earlier clock from a flood of stale poses.
//!
//! A pose not newer than the newest kept is refused. The buffer is reset to an earlier
//! clock only when the refused poses form a consistent run on it: at least
//! `intake.reset-after-rejects` poses, each newer than the one before, with no pose of the
//! current clock accepted in between, whose stamps span at least the motion window and
//! advance like the host's clock (within a factor of two). Stale or out-of-order poses,
//! however many, are counted and dropped and never reset anything.

/// A run of refused poses that might be a new clock.
#[derive(Debug, Clone, Copy)]
struct Run {
    first_stamp_ns: u64,
    last_stamp_ns: u64,
    first_host_ns: u64,
    poses: u32,
}

/// The detector of one pose stream.
#[derive(Debug, Clone)]
pub struct NewClock {
    run: Option<Run>,
    poses_needed: u32,
    min_span_ns: u64,
}

impl NewClock {
    /// A detector that needs `poses_needed` poses spanning at least `min_span_ns`.
    pub fn new(poses_needed: u32, min_span_ns: u64) -> NewClock {
        NewClock { run: None, poses_needed, min_span_ns }
    }

    /// A pose of the current clock was accepted: any run is over.
    pub fn accepted(&mut self) {
        self.run = None;
    }

    /// A pose stamped `stamp_ns` was refused for its stamp at host time `now_ns`; true when
    /// it completes a run on a new clock (the caller resets to it, and the run is over).
    pub fn refused(&mut self, stamp_ns: u64, now_ns: u64) -> bool {
        let run = match self.run {
            Some(run) if stamp_ns > run.last_stamp_ns => {
                Run { last_stamp_ns: stamp_ns, poses: run.poses + 1, ..run }
            }
            _ => Run { first_stamp_ns: stamp_ns, last_stamp_ns: stamp_ns, first_host_ns: now_ns, poses: 1 },
        };
        let stamp_span = run.last_stamp_ns - run.first_stamp_ns;
        let host_span = now_ns.saturating_sub(run.first_host_ns);
        let consistent = run.poses >= self.poses_needed
            && stamp_span >= self.min_span_ns
            && stamp_span <= host_span.saturating_mul(2)
            && host_span <= stamp_span.saturating_mul(2);
        self.run = if consistent { None } else { Some(run) };
        consistent
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const MS: u64 = 1_000_000;

    #[test]
    fn a_restarted_localiser_resets_once_its_run_is_long_enough() {
        let mut clock = NewClock::new(30, 200 * MS);
        let host = 1_000_000 * MS;
        // 100 Hz from stamp 5 ms: the 30th pose spans 290 ms of stamps and of host time.
        let done: Vec<bool> = (0..30).map(|i| clock.refused(5 * MS + i * 10 * MS, host + i * 10 * MS)).collect();
        assert_eq!(done.iter().position(|d| *d), Some(29));
    }

    #[test]
    fn a_flood_of_stale_stamps_never_resets() {
        let mut clock = NewClock::new(30, 200 * MS);
        let host = 1_000_000 * MS;
        // Stamps 1…1000 ns, increasing, at 93k/s for 3 s: they never span the window.
        let resets = (0..279_000u64).filter(|i| clock.refused(1 + i % 1000, host + i * 10_753)).count();
        assert_eq!(resets, 0);
        // Stamps that race ahead of the host clock (10 s of stamps in 1 s) do not either.
        let resets = (0..100u64).filter(|i| clock.refused(i * 100 * MS, host + 4_000 * MS + i * 10 * MS)).count();
        assert_eq!(resets, 0);
    }

    #[test]
    fn an_accepted_pose_ends_the_run() {
        let mut clock = NewClock::new(30, 200 * MS);
        for i in 0..29u64 {
            assert!(!clock.refused(5 * MS + i * 10 * MS, i * 10 * MS));
        }
        clock.accepted();
        assert!(!clock.refused(300 * MS, 290 * MS), "the run starts over");
    }
}
