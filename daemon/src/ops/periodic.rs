//! The loop's periodic jobs, one table: each job has a period (or none: off) and the time
//! it last ran, on the daemon's [`Clock`](crate::ops::clock::Clock).

use std::time::Duration;

/// A job the loop runs every so often.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Job {
    /// A keyframe of the whole map (`service.keyframe-interval-ms`).
    Keyframe,
    /// A stats report and the corrections table (`service.stats-interval-ms`).
    Stats,
    /// A snapshot on disk (`persistence.interval-s`; off without persistence).
    Snapshot,
    /// Cells changed by contacts alone, while no frame comes.
    ContactPublish,
    /// A WARN line for a rejected frame (`intake.log-interval-ms`); the rest are counted.
    RejectLog,
}

const JOBS: usize = 5;

impl Job {
    fn slot(self) -> usize {
        match self {
            Job::Keyframe => 0,
            Job::Stats => 1,
            Job::Snapshot => 2,
            Job::ContactPublish => 3,
            Job::RejectLog => 4,
        }
    }
}

/// When each [`Job`] is next due.
#[derive(Debug, Clone)]
pub struct Periodic {
    period: [Option<Duration>; JOBS],
    last: [Option<Duration>; JOBS],
}

impl Periodic {
    /// Every job off and never run.
    pub fn new() -> Self {
        Periodic { period: [None; JOBS], last: [None; JOBS] }
    }

    /// Sets `job`'s period (`None`: never due).
    pub fn set_period(&mut self, job: Job, period: Option<Duration>) {
        self.period[job.slot()] = period;
    }

    /// Records that `job` ran at `now` (also when it ran for another reason, such as a
    /// keyframe sent after a reset).
    pub fn ran(&mut self, job: Job, now: Duration) {
        self.last[job.slot()] = Some(now);
    }

    /// True when `job` has a period and has not run for that long (or never ran).
    pub fn is_due(&self, job: Job, now: Duration) -> bool {
        let Some(period) = self.period[job.slot()] else { return false };
        self.last[job.slot()].is_none_or(|last| now.saturating_sub(last) >= period)
    }

    /// [`Self::is_due`], recording the run at `now` when it is.
    pub fn take_if_due(&mut self, job: Job, now: Duration) -> bool {
        let due = self.is_due(job, now);
        if due {
            self.ran(job, now);
        }
        due
    }
}

impl Default for Periodic {
    fn default() -> Self {
        Self::new()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const MS: Duration = Duration::from_millis(1);

    #[test]
    fn a_job_is_due_a_period_after_it_last_ran_and_an_unset_one_never() {
        let mut jobs = Periodic::new();
        jobs.set_period(Job::Keyframe, Some(100 * MS));
        assert!(jobs.is_due(Job::Keyframe, Duration::ZERO), "a job that never ran is not due");
        jobs.ran(Job::Keyframe, Duration::ZERO);
        assert!(!jobs.is_due(Job::Keyframe, 99 * MS));
        assert!(jobs.is_due(Job::Keyframe, 100 * MS));
        jobs.ran(Job::Keyframe, 150 * MS);
        assert!(!jobs.is_due(Job::Keyframe, 249 * MS));
        assert!(jobs.is_due(Job::Keyframe, 250 * MS));
        assert!(!jobs.is_due(Job::Snapshot, 1_000_000 * MS), "a job without a period ran");
    }

    #[test]
    fn take_if_due_runs_at_once_then_once_per_period() {
        let mut jobs = Periodic::new();
        jobs.set_period(Job::RejectLog, Some(10 * MS));
        assert!(jobs.take_if_due(Job::RejectLog, 3 * MS));
        assert!(!jobs.take_if_due(Job::RejectLog, 12 * MS));
        assert!(jobs.take_if_due(Job::RejectLog, 13 * MS));
    }
}
