//! The daemon's counters and stage latencies, published once a second on `<prefix>/stats`.

use iceoryx2::prelude::ZeroCopySend;

use crate::frame::FrameRejection;

crate::wire_enum! {
    /// Pipeline stages whose latency is tracked, indexing [`StatsSample::stages`].
    pub enum Stage {
        /// Frame receive and validation.
        Intake = 0 => "intake",
        /// Projection and patch warping.
        Patching = 1 => "patching",
        /// Model inference.
        Inference = 2 => "inference",
        /// Per-cell fusion.
        Fusion = 3 => "fusion",
        /// Writing and sending a frame's update (or a reset).
        Publish = 4 => "publish",
        /// Frame stamp to map sent (stamp clock must match the daemon's wall clock).
        EndToEnd = 5 => "end_to_end",
        /// Writing and sending a keyframe (every cell and spectrum).
        Keyframe = 6 => "keyframe",
        /// The map's cycle after a frame: the condition estimator (every observed cell's
        /// condition from its views, wheels and neighbours), then the friction learner
        /// (fading its fit, refreshing the learned friction of the changed cells and of a
        /// slice of the others).
        Learner = 7 => "learner",
    }
}

/// Room for stages in [`StatsSample::stages`]; [`Stage::COUNT`] are in use, the rest stay
/// zero so a new stage needs no layout change.
pub const MAX_STAGES: usize = 8;
const _: () = assert!(Stage::COUNT <= MAX_STAGES);

/// Latency percentiles of one stage over the recent window (µs).
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, Default, ZeroCopySend)]
#[type_name("TerraspecStageLatencyV3")]
pub struct StageLatency {
    /// Median (µs).
    pub p50_us: f32,
    /// 99th percentile (µs).
    pub p99_us: f32,
    /// Largest seen (µs).
    pub max_us: f32,
    /// Samples in the window.
    pub samples: u32,
}

/// Room for frame rejection reasons in [`StatsSample::rejected`]; [`FrameRejection::COUNT`]
/// are in use, the rest stay zero so new reasons need no layout change.
pub const MAX_FRAME_REJECTIONS: usize = 16;
/// Room for pose rejection reasons in [`StatsSample::pose_rejected`].
pub const MAX_POSE_REJECTIONS: usize = 16;
/// Room for contact-sample rejection reasons in [`StatsSample::contact_rejected`].
pub const MAX_CONTACT_REJECTIONS: usize = 16;

// Every reason in use has its slot: adding one past the room is a compile error.
const _: () = assert!(FrameRejection::COUNT <= MAX_FRAME_REJECTIONS);
const _: () = assert!(crate::frame::PoseRejection::COUNT <= MAX_POSE_REJECTIONS);
const _: () = assert!(crate::contact::ContactRejection::COUNT <= MAX_CONTACT_REJECTIONS);

crate::wire_enum! {
    /// The execution provider running the model, [`StatsSample::inference_provider`].
    #[derive(Default)]
    pub enum InferenceProvider {
        /// Not reported (no model loaded yet).
        #[default]
        Unknown = 0 => "unknown",
        /// ONNX Runtime's CPU execution provider.
        Cpu = 1 => "cpu",
        /// NVIDIA CUDA.
        Cuda = 2 => "cuda",
        /// NVIDIA TensorRT.
        TensorRt = 3 => "tensorrt",
        /// Intel OpenVINO (plugin execution provider).
        OpenVino = 4 => "openvino",
        /// The OpenVINO runtime driven directly, without ONNX Runtime
        /// (`inference.provider = "openvino-direct"`).
        OpenVinoDirect = 5 => "openvino_direct",
    }
}

crate::wire_enum! {
    /// The arithmetic precision of inference, [`StatsSample::inference_precision`].
    #[derive(Default)]
    pub enum InferencePrecision {
        /// Not reported.
        #[default]
        Unknown = 0 => "unknown",
        /// 32-bit float.
        Fp32 = 1 => "fp32",
        /// bfloat16 (matrix units).
        Bf16 = 2 => "bf16",
        /// 16-bit float.
        Fp16 = 3 => "fp16",
        /// 8-bit integer.
        Int8 = 4 => "int8",
    }
}

crate::wire_enum! {
    /// What the provider check made of one candidate, [`ProviderCandidate::outcome`].
    #[derive(Default)]
    pub enum CandidateOutcome {
        /// Not reported (an empty slot).
        #[default]
        Unknown = 0 => "unknown",
        /// Agreed with the CPU EP and was the fastest: it runs the model.
        Chosen = 1 => "chosen",
        /// Agreed with the CPU EP but was slower than the chosen one.
        Slower = 2 => "slower",
        /// Failed the agreement check against the CPU EP.
        Disagreed = 3 => "disagreed",
        /// Could not be loaded, or failed to run the check batch.
        FailedToLoad = 4 => "failed_to_load",
    }
}

/// One execution provider the provider check (`inference.provider = "auto"`) tried, with
/// what it measured on the check batch.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, Default, ZeroCopySend)]
#[type_name("TerraspecProviderCandidateV3")]
pub struct ProviderCandidate {
    /// [`InferenceProvider`] wire value; 0 (unknown) marks an empty slot.
    pub provider: u32,
    /// [`InferencePrecision`] wire value it ran at.
    pub precision: u32,
    /// [`CandidateOutcome`] wire value.
    pub outcome: u32,
    /// Reserved, zero.
    pub reserved: u32,
    /// Best measured time per patch at the check batch (µs), 0 if not measured.
    pub per_patch_us: f32,
    /// Mean squared spectrum difference from the CPU EP on the check batch (0 if not
    /// measured).
    pub spectrum_mse: f32,
    /// Share of check patches whose class equals the CPU EP's, in [0, 1] (0 if not
    /// measured).
    pub class_agreement: f32,
    /// Reserved, zero.
    pub reserved2: f32,
}

/// Room for provider-check candidates in [`StatsSample::candidates`].
pub const MAX_PROVIDER_CANDIDATES: usize = 8;

/// One stats report.
///
/// Layout 3 (type name `TerraspecStatsV3`): room for every rejection reason of frames,
/// poses and contact samples (16 each), intake resets, swallowed receive errors, the
/// inference provider and precision, and each provider candidate's check results. Fields
/// that a later change fills are documented "zero until …".
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, Default, ZeroCopySend)]
#[type_name("TerraspecStatsV3")]
pub struct StatsSample {
    /// [`crate::IPC_VERSION`] of the writer.
    pub version: u32,
    /// Reserved, zero.
    pub reserved: u32,
    /// Time since the daemon started (ns).
    pub uptime_ns: u64,
    /// The daemon run ([`crate::map::MapHeader::epoch`]): its start time, ns since the Unix epoch.
    pub epoch: u64,
    /// Frames taken from the camera service (valid or not):
    /// `frames_received = frames_processed + frames_dropped + rejected_total()`, once the
    /// frame waiting for a bracketing pose (at most one, for `intake.pose-wait-ms`) is decided.
    pub frames_received: u64,
    /// Frames fused into the map.
    pub frames_processed: u64,
    /// Frames taken but skipped because a newer one was waiting (newest frame wins).
    pub frames_dropped: u64,
    /// Frames the camera sent that were overwritten in shared memory before the daemon read
    /// them (gaps in the camera's sequence). Not part of `frames_received`.
    pub frames_overwritten: u64,
    /// Frames rejected, by [`FrameRejection`] reason (the rest of the array stays zero).
    pub rejected: [u64; MAX_FRAME_REJECTIONS],
    /// Messages taken from the pose service (valid or not).
    pub poses_received: u64,
    /// Poses rejected, by [`crate::frame::PoseRejection`] reason.
    pub pose_rejected: [u64; MAX_POSE_REJECTIONS],
    /// Contact samples taken: zero until the wheel-contact change.
    pub contacts_received: u64,
    /// Contact samples rejected, by reason: zero until the wheel-contact change.
    pub contact_rejected: [u64; MAX_CONTACT_REJECTIONS],
    /// Times intake forgot its newest stamps and poses (camera restart, or a run of
    /// rejections that only a reset can end).
    pub intake_resets: u64,
    /// Receive calls that failed (logged, counted, and the cycle went on).
    pub receive_errors: u64,
    /// Cycles that stopped receiving at the per-cycle cap with more messages waiting.
    pub receive_capped: u64,
    /// Query requests answered.
    pub queries_served: u64,
    /// Query requests answered with `BadRequest`.
    pub queries_bad: u64,
    /// Map publishes that failed.
    pub publish_failures: u64,
    /// Cell observations fused.
    pub cells_updated: u64,
    /// Model runs.
    pub inference_batches: u64,
    /// Patches run through the model.
    pub inference_patches: u64,
    /// Latest published map sequence.
    pub map_sequence: u64,
    /// Condition shifts confirmed.
    pub shifts_detected: u64,
    /// [`InferenceProvider`] wire value of the provider running the model.
    pub inference_provider: u32,
    /// [`InferencePrecision`] wire value of the precision it runs at.
    pub inference_precision: u32,
    /// Cells the next frame may send through the model (`schedule.*`: fixed, or adapted to
    /// measured costs).
    pub cell_budget: u32,
    /// Entries of [`Self::candidates`] in use.
    pub candidate_count: u32,
    /// Cells of the window observed at least once.
    pub cells_observed: u32,
    /// Cells in the window.
    pub cells_total: u32,
    /// Median age of observed cells (ms, frame-stamp clock).
    pub age_p50_ms: f32,
    /// 99th-percentile age of observed cells (ms).
    pub age_p99_ms: f32,
    /// Per-stage latency, by [`Stage`].
    pub stages: [StageLatency; MAX_STAGES],
    /// The providers the provider check tried at start-up, the CPU EP (its reference)
    /// first; empty when no provider besides the CPU EP was a candidate (`provider = "cpu"`,
    /// the plugin not found, no check batch), so no check ran. Entries past
    /// [`Self::candidate_count`] are zero.
    pub candidates: [ProviderCandidate; MAX_PROVIDER_CANDIDATES],
}

impl StatsSample {
    /// Total rejected frames over all reasons.
    pub fn rejected_total(&self) -> u64 {
        self.rejected.iter().sum()
    }

    /// Frames rejected for `reason`.
    pub fn rejected_for(&self, reason: FrameRejection) -> u64 {
        self.rejected[reason as usize]
    }

    /// Poses rejected for `reason`.
    pub fn pose_rejected_for(&self, reason: crate::frame::PoseRejection) -> u64 {
        self.pose_rejected[reason as usize]
    }

    /// The candidates in use (the first [`Self::candidate_count`], at most
    /// [`MAX_PROVIDER_CANDIDATES`]).
    pub fn candidates(&self) -> &[ProviderCandidate] {
        &self.candidates[..(self.candidate_count as usize).min(MAX_PROVIDER_CANDIDATES)]
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn provider_precision_and_outcome_round_trip() {
        for p in InferenceProvider::ALL {
            assert_eq!(InferenceProvider::from_wire(p as u32), Some(p));
        }
        for p in InferencePrecision::ALL {
            assert_eq!(InferencePrecision::from_wire(p as u32), Some(p));
        }
        for o in CandidateOutcome::ALL {
            assert_eq!(CandidateOutcome::from_wire(o as u32), Some(o));
        }
        assert_eq!(InferenceProvider::from_wire(99).unwrap_or_default(), InferenceProvider::Unknown);
    }

    #[test]
    fn candidates_are_the_slots_in_use_and_a_lying_count_is_capped() {
        let mut s = StatsSample { candidate_count: 2, ..Default::default() };
        s.candidates[0].provider = InferenceProvider::Cpu as u32;
        s.candidates[1].provider = InferenceProvider::OpenVino as u32;
        let providers: Vec<u32> = s.candidates().iter().map(|c| c.provider).collect();
        assert_eq!(providers, [1, 4]);
        s.candidate_count = 99;
        assert_eq!(s.candidates().len(), MAX_PROVIDER_CANDIDATES);
    }
}
