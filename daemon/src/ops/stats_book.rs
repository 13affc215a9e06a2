//! The daemon's counters and stage latencies, assembled into a [`StatsSample`].

use terraspec_ipc::stats::{
    InferencePrecision, InferenceProvider, ProviderCandidate, Stage, StageLatency, StatsSample, MAX_PROVIDER_CANDIDATES,
};

use crate::intake::IntakeCounters;
use crate::ops::latency::{percentile, LatencyWindow};
use crate::output::query_server::QueryCounters;

/// Counters the pipeline bumps, plus one latency window per stage.
#[derive(Debug, Default)]
pub struct StatsBook {
    /// Frames fused into the map.
    pub frames_processed: u64,
    /// Cell observations fused.
    pub cells_updated: u64,
    /// Model runs.
    pub inference_batches: u64,
    /// Patches inferred.
    pub inference_patches: u64,
    /// Shifts confirmed.
    pub shifts_detected: u64,
    /// Messages the sinks refused or dropped.
    pub publish_failures: u64,
    /// Provider running the model.
    pub provider: InferenceProvider,
    /// Precision it runs at.
    pub precision: InferencePrecision,
    /// Cells the next frame may run.
    pub cell_budget: u32,
    /// What the provider check measured, per candidate ([`Self::set_candidates`]).
    candidates: [ProviderCandidate; MAX_PROVIDER_CANDIDATES],
    /// Entries of `candidates` in use.
    candidate_count: u32,
    stages: [LatencyWindow; Stage::COUNT],
    ages: Vec<f32>,
}

impl StatsBook {
    /// Records a stage duration.
    pub fn record(&mut self, stage: Stage, micros: f32) {
        self.stages[stage as usize].record(micros);
    }

    /// Keeps the provider check's candidates for every report (the first
    /// [`MAX_PROVIDER_CANDIDATES`]).
    pub fn set_candidates(&mut self, candidates: impl IntoIterator<Item = ProviderCandidate>) {
        self.candidates = [ProviderCandidate::default(); MAX_PROVIDER_CANDIDATES];
        self.candidate_count = 0;
        for (slot, candidate) in self.candidates.iter_mut().zip(candidates) {
            *slot = candidate;
            self.candidate_count += 1;
        }
    }

    /// Scratch for cell ages, filled by the caller before [`Self::sample`].
    pub fn ages_mut(&mut self) -> &mut Vec<f32> {
        &mut self.ages
    }

    /// A stats report from the counters, intake's counters and the map's coverage.
    pub fn sample(
        &mut self,
        intake: &IntakeCounters,
        queries: &QueryCounters,
        uptime_ns: u64,
        map_sequence: u64,
        observed: u32,
        total: u32,
    ) -> StatsSample {
        let mut s = StatsSample {
            version: terraspec_ipc::IPC_VERSION,
            uptime_ns,
            frames_received: intake.received,
            frames_processed: self.frames_processed,
            frames_dropped: intake.dropped,
            frames_overwritten: intake.overwritten,
            rejected: intake.rejected,
            poses_received: intake.poses_received,
            pose_rejected: intake.pose_rejected,
            intake_resets: intake.resets,
            receive_errors: intake.receive_errors + queries.receive_errors,
            receive_capped: intake.receive_capped + queries.capped,
            queries_served: queries.served,
            queries_bad: queries.bad,
            publish_failures: self.publish_failures,
            inference_provider: self.provider as u32,
            inference_precision: self.precision as u32,
            cell_budget: self.cell_budget,
            candidate_count: self.candidate_count,
            candidates: self.candidates,
            cells_updated: self.cells_updated,
            inference_batches: self.inference_batches,
            inference_patches: self.inference_patches,
            map_sequence,
            shifts_detected: self.shifts_detected,
            cells_observed: observed,
            cells_total: total,
            age_p50_ms: percentile(&mut self.ages, 0.5),
            age_p99_ms: percentile(&mut self.ages, 0.99),
            ..StatsSample::default()
        };
        for (out, window) in s.stages.iter_mut().zip(&mut self.stages) {
            let (p50_us, p99_us, max_us, samples) = window.summary();
            *out = StageLatency { p50_us, p99_us, max_us, samples };
        }
        s
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn candidates_reach_every_report_and_past_the_room_are_dropped() {
        let mut book = StatsBook::default();
        let candidate = |provider: u32| ProviderCandidate { provider, ..ProviderCandidate::default() };
        book.set_candidates((1..=10).map(candidate));
        let s = book.sample(&IntakeCounters::default(), &QueryCounters::default(), 0, 0, 0, 0);
        let providers: Vec<u32> = s.candidates().iter().map(|c| c.provider).collect();
        assert_eq!(providers, (1..=MAX_PROVIDER_CANDIDATES as u32).collect::<Vec<_>>());
        book.set_candidates([candidate(1)]);
        let s = book.sample(&IntakeCounters::default(), &QueryCounters::default(), 0, 0, 0, 0);
        assert_eq!((s.candidate_count, s.candidates[1]), (1, ProviderCandidate::default()), "a new set clears the old");
    }
}
