//! The daemon's counters and stage latencies, published once a second on `<prefix>/stats`.

use iceoryx2::prelude::ZeroCopySend;

use crate::frame::FrameRejection;

/// Pipeline stages whose latency is tracked, indexing [`StatsSample::stages`].
#[repr(u32)]
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Stage {
    /// Frame receive and validation.
    Intake = 0,
    /// Projection and patch warping.
    Patching = 1,
    /// Model inference.
    Inference = 2,
    /// Per-cell fusion.
    Fusion = 3,
    /// Writing and sending map, spectra and updates.
    Publish = 4,
    /// Frame stamp to map sent (stamp clock must match the daemon's wall clock).
    EndToEnd = 5,
}

impl Stage {
    /// Number of stages.
    pub const COUNT: usize = 6;
    /// All stages in discriminant order.
    pub const ALL: [Stage; Self::COUNT] =
        [Self::Intake, Self::Patching, Self::Inference, Self::Fusion, Self::Publish, Self::EndToEnd];

    /// Short stable name.
    pub fn name(self) -> &'static str {
        match self {
            Self::Intake => "intake",
            Self::Patching => "patching",
            Self::Inference => "inference",
            Self::Fusion => "fusion",
            Self::Publish => "publish",
            Self::EndToEnd => "end_to_end",
        }
    }
}

/// Latency percentiles of one stage over the recent window (µs).
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, Default, ZeroCopySend)]
#[type_name("TerraspecStageLatencyV1")]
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

/// One stats report.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, Default, ZeroCopySend)]
#[type_name("TerraspecStatsV1")]
pub struct StatsSample {
    /// [`crate::IPC_VERSION`] of the writer.
    pub version: u32,
    /// Reserved, zero.
    pub reserved: u32,
    /// Time since the daemon started (ns).
    pub uptime_ns: u64,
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
    /// Frames rejected, by [`FrameRejection`] reason.
    pub rejected: [u64; FrameRejection::COUNT],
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
    /// Cells of the window observed at least once.
    pub cells_observed: u32,
    /// Cells in the window.
    pub cells_total: u32,
    /// Median age of observed cells (ms, frame-stamp clock).
    pub age_p50_ms: f32,
    /// 99th-percentile age of observed cells (ms).
    pub age_p99_ms: f32,
    /// Per-stage latency, by [`Stage`].
    pub stages: [StageLatency; Stage::COUNT],
}

impl StatsSample {
    /// Total rejected frames over all reasons.
    pub fn rejected_total(&self) -> u64 {
        self.rejected.iter().sum()
    }
}
