//! The validated config in the units and types its users work in: durations instead of
//! millisecond counts, an enum for the execution provider, resolved paths, and `None` for
//! what a setting turns off. [`super::Config::from_raw`] builds every section once.

use std::path::PathBuf;
use std::time::Duration;

use terraspec_ipc::frame::FrameLimits;

/// `[service]`: where the daemon listens and publishes.
#[derive(Debug, Clone, PartialEq)]
pub struct Service {
    /// Prefix of every service name.
    pub prefix: String,
    /// Camera name: frames come from `<prefix>/camera/<camera>/frames`.
    pub camera: String,
    /// Stats publish period.
    pub stats_interval: Duration,
    /// Keyframe period, whether frames come or not.
    pub keyframe_interval: Duration,
}

/// `inference.provider`: the execution provider to use, or `Auto` to measure.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ProviderChoice {
    /// Every candidate this build and machine offer runs the check batch; the fastest that
    /// agrees with the CPU EP is kept.
    Auto,
    /// ONNX Runtime's CPU execution provider.
    Cpu,
    /// OpenVINO as a plugin execution provider.
    OpenVino,
    /// The OpenVINO runtime driven directly, without ONNX Runtime.
    OpenVinoDirect,
    /// CUDA (a build with the `cuda` feature).
    Cuda,
    /// TensorRT (a build with the `tensorrt` feature).
    TensorRt,
}

impl ProviderChoice {
    /// Every choice, in the order the config documents them.
    pub const ALL: [ProviderChoice; 6] =
        [Self::Auto, Self::Cpu, Self::OpenVino, Self::OpenVinoDirect, Self::Cuda, Self::TensorRt];

    /// The name the config file uses.
    pub fn name(self) -> &'static str {
        match self {
            Self::Auto => "auto",
            Self::Cpu => "cpu",
            Self::OpenVino => "openvino",
            Self::OpenVinoDirect => "openvino-direct",
            Self::Cuda => "cuda",
            Self::TensorRt => "tensorrt",
        }
    }

    /// The choice a config name stands for.
    pub fn from_name(name: &str) -> Option<ProviderChoice> {
        Self::ALL.into_iter().find(|c| c.name() == name)
    }
}

/// `inference.openvino-precision`: what the direct OpenVINO runtime computes in.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum OpenVinoPrecision {
    /// fp32, and bf16 where the CPU has bf16 units: each a candidate.
    Auto,
    /// fp32 only.
    Fp32,
    /// bf16 only (refused where the CPU lacks the units).
    Bf16,
}

impl OpenVinoPrecision {
    /// Every choice, in the order the config documents them.
    pub const ALL: [OpenVinoPrecision; 3] = [Self::Auto, Self::Fp32, Self::Bf16];

    /// The name the config file uses.
    pub fn name(self) -> &'static str {
        match self {
            Self::Auto => "auto",
            Self::Fp32 => "fp32",
            Self::Bf16 => "bf16",
        }
    }

    /// The choice a config name stands for.
    pub fn from_name(name: &str) -> Option<OpenVinoPrecision> {
        Self::ALL.into_iter().find(|c| c.name() == name)
    }
}

/// `inference.choice-cache`: where the provider check's choice is remembered.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum ChoiceCache {
    /// `provider-choices.json` in the per-user cache.
    Default,
    /// Never remembered: every start runs the check.
    Off,
    /// This file.
    File(PathBuf),
}

/// `[inference]`: ONNX Runtime settings.
#[derive(Debug, Clone, PartialEq)]
pub struct Inference {
    /// `libonnxruntime.so`; `None`: `ORT_DYLIB_PATH`, then the provisioned cache.
    pub onnxruntime: Option<PathBuf>,
    /// Threads per session (intra-op).
    pub intra_threads: usize,
    /// Independent single-threaded sessions run side by side; 0 = one multi-threaded session.
    pub sessions: usize,
    /// Whether a multi-threaded session's threads spin between operators (ONNX Runtime's
    /// `session.intra_op.allow_spinning`).
    pub intra_op_spinning: bool,
    /// Graph optimisation level 0..=3.
    pub optimization_level: u8,
    /// Largest batch per model run.
    pub max_batch: usize,
    /// The execution provider.
    pub provider: ProviderChoice,
    /// The OpenVINO plugin library; `None`: `TERRASPEC_OPENVINO_PLUGIN`, then the cache.
    pub openvino_plugin: Option<PathBuf>,
    /// `libopenvino_c` for the direct provider; `None`: `TERRASPEC_OPENVINO_RUNTIME`, then
    /// the cache.
    pub openvino_runtime: Option<PathBuf>,
    /// What the direct provider computes in.
    pub openvino_precision: OpenVinoPrecision,
    /// Where the provider check's choice is remembered.
    pub choice_cache: ChoiceCache,
    /// Largest mean squared spectrum difference from the CPU EP a provider may have.
    pub check_max_spectrum_mse: f64,
    /// Smallest fraction of check patches whose class must equal the CPU EP's.
    pub check_min_class_agreement: f64,
}

impl Default for Inference {
    /// The documented defaults (`config/terraspecd.toml`).
    fn default() -> Self {
        super::Config::default_config().inference
    }
}

/// `[intake]`: every limit on what other processes send, in the units intake compares
/// (stamps are nanoseconds on the wire).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct IntakeLimits {
    /// Header limits (dimensions, bytes, pose bounds).
    pub frame: FrameLimits,
    /// Largest lead of a frame or pose stamp over the host clock (ns).
    pub max_stamp_lead_ns: u64,
    /// Largest gap between two poses that is still interpolated (ns).
    pub pose_max_gap_ns: u64,
    /// Longest a pose is held or extrapolated beyond the newest one (ns).
    pub pose_max_lead_ns: u64,
    /// Longest a frame waits for a bracketing pose (ns).
    pub pose_wait_ns: u64,
    /// Consecutive stamp-order rejections after which intake resets.
    pub reset_after_rejects: u32,
    /// Frames taken per cycle at most.
    pub max_frames_per_cycle: usize,
    /// Poses taken per cycle at most.
    pub max_poses_per_cycle: usize,
    /// Query requests answered per cycle at most.
    pub max_queries_per_cycle: usize,
    /// Rejected frames are logged at most once per this period.
    pub log_interval: Duration,
    /// How far a pose may move, and when a jump is a relocalisation.
    pub motion: MotionLimits,
}

/// How far a pose (a base pose or a frame's camera pose) may move, judged over a window,
/// and when a jump counts as a relocalisation (`[intake]`'s motion keys).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MotionLimits {
    /// Largest speed (m/s).
    pub max_speed_mps: f64,
    /// Largest acceleration (m/s²).
    pub max_acceleration_mps2: f64,
    /// Largest rotation rate about any axis (rad/s).
    pub max_angular_rate_rps: f64,
    /// Motion is judged over at least this span (ns).
    pub window_ns: u64,
    /// Position noise allowance taken off every displacement (m).
    pub noise_m: f64,
    /// Orientation noise allowance taken off every rotation (rad).
    pub noise_rad: f64,
    /// A jump is accepted once its poses agree for this long (ns)…
    pub relocalise_after_ns: u64,
    /// …and number at least this many.
    pub relocalise_poses: usize,
}

/// `[schedule]`: which cells get the model's time.
#[derive(Debug, Clone, PartialEq)]
pub struct Schedule {
    /// Most cells inferred per frame (the start, when the budget adapts).
    pub budget_cells: usize,
    /// Per-frame processing time the budget adapts to; `None` keeps `budget_cells` fixed.
    pub latency_target: Option<Duration>,
    /// Most cells a frame may run when the budget adapts.
    pub max_budget_cells: usize,
    /// A cell not observed for this long counts as stale.
    pub stale_after: Duration,
    /// A cell whose friction std exceeds this is uncertain and preferred.
    pub uncertain_std: f64,
}

/// `[persistence]` when it is on: where and how often the map is saved.
#[derive(Debug, Clone, PartialEq)]
pub struct Persistence {
    /// The map's file (relative paths resolve against the working directory).
    pub path: PathBuf,
    /// Period between saves; a crash loses at most this much.
    pub interval: Duration,
}

/// One of `output.sinks`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum SinkKind {
    /// The map zero-copy over iceoryx2 to planners on this host.
    Iceoryx2,
    /// The map state to `persistence.path`, on its own thread.
    Snapshot,
    /// The map's own evidence on `<prefix>/fleet/own`, for `terraspec-fleet`.
    Fleet,
}

impl SinkKind {
    /// Every sink, by its config name.
    pub const ALL: [(SinkKind, &'static str); 3] =
        [(SinkKind::Iceoryx2, "iceoryx2"), (SinkKind::Snapshot, "snapshot"), (SinkKind::Fleet, "fleet")];

    /// The sink `name` names, if any.
    pub fn from_name(name: &str) -> Option<SinkKind> {
        SinkKind::ALL.iter().find(|(_, n)| *n == name).map(|(k, _)| *k)
    }
}

/// `[output]`: the sinks the map goes to.
#[derive(Debug, Clone, PartialEq)]
pub struct Output {
    /// The sinks, in the order they are given each message.
    pub sinks: Vec<SinkKind>,
    /// Messages a detached sink may have waiting before new ones are dropped.
    pub detached_queue: usize,
}

impl Output {
    /// True when `kind` is one of the sinks.
    pub fn has(&self, kind: SinkKind) -> bool {
        self.sinks.contains(&kind)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn provider_names_round_trip_and_unknown_names_are_refused() {
        for c in ProviderChoice::ALL {
            assert_eq!(ProviderChoice::from_name(c.name()), Some(c));
        }
        assert_eq!(ProviderChoice::from_name("CPU"), None);
        assert_eq!(ProviderChoice::from_name("rocm"), None);
    }
}
