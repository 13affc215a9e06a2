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
    }
}

/// Room for stages in [`StatsSample::stages`]; [`Stage::COUNT`] are in use, the rest stay
/// zero so a new stage needs no layout change.
pub const MAX_STAGES: usize = 8;
const _: () = assert!(Stage::COUNT <= MAX_STAGES);

/// Latency percentiles of one stage over the recent window (µs).
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, Default, ZeroCopySend)]
#[type_name("TerraspecStageLatencyV2")]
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
pub const MAX_POSE_REJECTIONS: usize = 8;
/// Room for contact-sample rejection reasons in [`StatsSample::contact_rejected`].
pub const MAX_CONTACT_REJECTIONS: usize = 8;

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

/// One stats report.
///
/// Layout 2 (type name `TerraspecStatsV2`): room for every rejection reason of frames,
/// poses and contact samples, intake resets, swallowed receive errors, and the inference
/// provider and precision. Fields that a later change fills are documented "zero until …".
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, Default, ZeroCopySend)]
#[type_name("TerraspecStatsV2")]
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
    /// `frames_received = frames_processed + frames_dropped + rejected_total()`.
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
    /// Reserved, zero.
    pub reserved_budget: u32,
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
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn provider_and_precision_round_trip() {
        for p in InferenceProvider::ALL {
            assert_eq!(InferenceProvider::from_wire(p as u32), Some(p));
        }
        for p in InferencePrecision::ALL {
            assert_eq!(InferencePrecision::from_wire(p as u32), Some(p));
        }
        assert_eq!(InferenceProvider::from_wire(99).unwrap_or_default(), InferenceProvider::Unknown);
    }
}
