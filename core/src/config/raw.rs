//! The config file as written: serde structs that mirror the TOML, with defaults.
//!
//! Nothing here is checked beyond types; [`super::Config::from_raw`] validates values and
//! how fields relate. Each default's reason is in `config/terraspecd.toml`.

use serde::{Deserialize, Serialize};

/// Top level of `terraspecd.toml`.
#[derive(Debug, Clone, Default, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields, rename_all = "kebab-case", default)]
pub struct RawConfig {
    /// `[service]`
    pub service: RawService,
    /// `[model]`
    pub model: RawModel,
    /// `[inference]`
    pub inference: RawInference,
    /// `[camera]`
    pub camera: RawCamera,
    /// `[map]`
    pub map: RawMap,
    /// `[intake]`
    pub intake: RawIntake,
    /// `[projection]`
    pub projection: RawProjection,
    /// `[schedule]`
    pub schedule: RawSchedule,
    /// `[fusion]`
    pub fusion: RawFusion,
    /// `[contact]`
    pub contact: RawContact,
    /// `[learner]`
    pub learner: RawLearner,
    /// `[condition]`
    pub condition: RawCondition,
    /// `[remote]`
    pub remote: RawRemote,
    /// `[persistence]`
    pub persistence: RawPersistence,
    /// `[output]`
    pub output: RawOutput,
    /// `[log]`
    pub log: RawLog,
}

/// `[service]`: where the daemon listens and publishes.
#[derive(Debug, Clone, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields, rename_all = "kebab-case", default)]
pub struct RawService {
    /// Prefix of every service name.
    pub prefix: String,
    /// Camera name: frames come from `<prefix>/camera/<camera>/frames`.
    pub camera: String,
    /// Stats publish period (ms).
    pub stats_interval_ms: u64,
    /// Keyframe period (ms), whether frames come or not.
    pub keyframe_interval_ms: u64,
}

impl Default for RawService {
    fn default() -> Self {
        RawService {
            prefix: "terraspec".into(),
            camera: "front".into(),
            stats_interval_ms: 1000,
            keyframe_interval_ms: 1000,
        }
    }
}

/// `[model]`: the ONNX model file.
#[derive(Debug, Clone, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields, rename_all = "kebab-case", default)]
pub struct RawModel {
    /// Path of the model; relative paths resolve against the config file's folder, then the
    /// working directory.
    pub path: String,
}

impl Default for RawModel {
    fn default() -> Self {
        RawModel { path: "models/terraspec-rsnet-cell.onnx".into() }
    }
}

/// `[inference]`: ONNX Runtime settings.
#[derive(Debug, Clone, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields, rename_all = "kebab-case", default)]
pub struct RawInference {
    /// Path of `libonnxruntime.so`; empty means `ORT_DYLIB_PATH`, then the provisioned cache.
    pub onnxruntime: String,
    /// Threads per session (intra-op).
    pub intra_threads: usize,
    /// Independent single-threaded sessions run side by side; 0 = one multi-threaded session.
    pub sessions: usize,
    /// Whether a multi-threaded session's threads spin between operators.
    pub intra_op_spinning: bool,
    /// Graph optimisation level 0..=3.
    pub optimization_level: u8,
    /// Largest batch per model run.
    pub max_batch: usize,
    /// Execution provider: `auto`, `cpu`, `openvino`, `openvino-direct`, `cuda` or `tensorrt`.
    pub provider: String,
    /// The OpenVINO plugin library; empty: `TERRASPEC_OPENVINO_PLUGIN`, then the cache.
    pub openvino_plugin: String,
    /// `libopenvino_c` of the direct provider; empty: `TERRASPEC_OPENVINO_RUNTIME`, then the cache.
    pub openvino_runtime: String,
    /// The direct provider's precision: `auto`, `fp32` or `bf16`.
    pub openvino_precision: String,
    /// File remembering the provider check's choice; empty: the per-user cache; `off`: none.
    pub choice_cache: String,
    /// PNG mosaic of check patches; empty: `check-batch.png` beside the model.
    pub check_batch: String,
    /// Largest mean squared spectrum difference from the CPU EP a provider may have.
    pub check_max_spectrum_mse: f64,
    /// Smallest fraction of check patches whose class must equal the CPU EP's.
    pub check_min_class_agreement: f64,
}

impl Default for RawInference {
    fn default() -> Self {
        RawInference {
            onnxruntime: String::new(),
            intra_threads: 2,
            sessions: 0,
            intra_op_spinning: false,
            optimization_level: 3,
            max_batch: 32,
            provider: "auto".into(),
            openvino_plugin: String::new(),
            openvino_runtime: String::new(),
            openvino_precision: "auto".into(),
            choice_cache: String::new(),
            check_batch: String::new(),
            check_max_spectrum_mse: 1e-5,
            check_min_class_agreement: 0.995,
        }
    }
}

/// `[camera]`: pinhole intrinsics, distortion and the camera-to-base mount.
#[derive(Debug, Clone, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields, rename_all = "kebab-case", default)]
pub struct RawCamera {
    /// Image width (px).
    pub width: u32,
    /// Image height (px).
    pub height: u32,
    /// Focal length x (px).
    pub fx: f64,
    /// Focal length y (px).
    pub fy: f64,
    /// Principal point x (px).
    pub cx: f64,
    /// Principal point y (px).
    pub cy: f64,
    /// Radial-tangential distortion `[k1, k2, p1, p2, k3]`.
    pub distortion: [f64; 5],
    /// Camera position in the base frame (m).
    pub mount_xyz: [f64; 3],
    /// Camera orientation in the base frame: roll, pitch (down positive), yaw (rad) of the
    /// viewing direction relative to the base's +x axis.
    pub mount_rpy: [f64; 3],
}

impl Default for RawCamera {
    fn default() -> Self {
        RawCamera {
            width: 640,
            height: 480,
            fx: 480.0,
            fy: 480.0,
            cx: 320.0,
            cy: 240.0,
            distortion: [0.0; 5],
            mount_xyz: [0.2, 0.0, 1.0],
            mount_rpy: [0.0, 0.6, 0.0],
        }
    }
}

/// `[map]`: the rolling window.
#[derive(Debug, Clone, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields, rename_all = "kebab-case", default)]
pub struct RawMap {
    /// Cell edge (m).
    pub resolution: f64,
    /// Cells along x.
    pub width: u32,
    /// Cells along y.
    pub height: u32,
}

impl Default for RawMap {
    fn default() -> Self {
        RawMap { resolution: 0.25, width: 160, height: 160 }
    }
}

/// `[intake]`: every limit on what other processes send (frames, poses, queries).
#[derive(Debug, Clone, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields, rename_all = "kebab-case", default)]
pub struct RawIntake {
    /// Largest width or height accepted (px).
    pub max_dimension: u32,
    /// Largest frame accepted (bytes).
    pub max_frame_bytes: usize,
    /// Largest |x|, |y| or |z| of a frame's camera pose or a base pose (m).
    pub max_pose_abs_m: f64,
    /// Largest lead of a frame or pose stamp over the host clock (ms).
    pub max_stamp_lead_ms: u64,
    /// Largest gap between two poses that is still interpolated (ms).
    pub pose_max_gap_ms: u64,
    /// Longest a pose is held or extrapolated past the newest one (ms).
    pub pose_max_lead_ms: u64,
    /// Longest a frame waits for a bracketing pose (ms).
    pub pose_wait_ms: u64,
    /// Consecutive stamp-order rejections after which intake resets.
    pub reset_after_rejects: u32,
    /// Frames taken per cycle at most.
    pub max_frames_per_cycle: usize,
    /// Poses taken per cycle at most.
    pub max_poses_per_cycle: usize,
    /// Query requests answered per cycle at most.
    pub max_queries_per_cycle: usize,
    /// Rejected frames are logged at most once per this period (ms).
    pub log_interval_ms: u64,
    /// Largest speed of a pose (m/s).
    pub max_speed_mps: f64,
    /// Largest acceleration of a pose (m/s²).
    pub max_acceleration_mps2: f64,
    /// Largest rotation rate of a pose (°/s).
    pub max_angular_rate_dps: f64,
    /// Motion is judged over at least this span (ms).
    pub motion_window_ms: u64,
    /// Position noise of the localiser, allowed for before judging motion (m).
    pub pose_noise_m: f64,
    /// Orientation noise of the localiser, allowed for before judging motion (°).
    pub pose_noise_deg: f64,
    /// A jump in the poses is a relocalisation once it persists this long (ms)…
    pub relocalise_after_ms: u64,
    /// …over at least this many poses.
    pub relocalise_poses: usize,
}

impl Default for RawIntake {
    fn default() -> Self {
        RawIntake {
            max_dimension: 8192,
            max_frame_bytes: 64 << 20,
            max_pose_abs_m: 1e6,
            max_stamp_lead_ms: 1000,
            pose_max_gap_ms: 500,
            pose_max_lead_ms: 50,
            pose_wait_ms: 50,
            reset_after_rejects: 30,
            max_frames_per_cycle: 16,
            max_poses_per_cycle: 512,
            max_queries_per_cycle: 64,
            log_interval_ms: 5000,
            max_speed_mps: 20.0,
            max_acceleration_mps2: 20.0,
            max_angular_rate_dps: 360.0,
            motion_window_ms: 200,
            pose_noise_m: 0.25,
            pose_noise_deg: 6.0,
            relocalise_after_ms: 1000,
            relocalise_poses: 5,
        }
    }
}

/// `[projection]`: which visible cells give usable patches.
#[derive(Debug, Clone, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields, rename_all = "kebab-case", default)]
pub struct RawProjection {
    /// Smallest projected cell, as the square root of its area (px).
    pub min_pixels: f64,
    /// Largest angle between the viewing ray and the ground normal (deg).
    pub max_incidence_deg: f64,
    /// Largest distance from the camera to the cell centre (m).
    pub max_range_m: f64,
    /// Cells closer than this to the image border are rejected (px).
    pub border_px: f64,
}

impl Default for RawProjection {
    fn default() -> Self {
        RawProjection { min_pixels: 14.0, max_incidence_deg: 78.0, max_range_m: 10.0, border_px: 2.0 }
    }
}

/// `[schedule]`: which cells get the model's time.
#[derive(Debug, Clone, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields, rename_all = "kebab-case", default)]
pub struct RawSchedule {
    /// Most cells inferred per frame.
    pub budget_cells: usize,
    /// Per-frame processing time the budget adapts to (ms); 0 keeps `budget_cells` fixed.
    pub latency_target_ms: f64,
    /// Most cells a frame may run when the budget adapts.
    pub max_budget_cells: usize,
    /// A cell not observed for this long counts as stale (ms).
    pub stale_after_ms: u64,
    /// A cell whose friction std exceeds this is uncertain and preferred.
    pub uncertain_std: f64,
}

impl Default for RawSchedule {
    fn default() -> Self {
        RawSchedule {
            budget_cells: 48,
            latency_target_ms: 50.0,
            max_budget_cells: 256,
            stale_after_ms: 4000,
            uncertain_std: 0.08,
        }
    }
}

/// `[fusion]`: per-cell filters and the change detector. Safe to change on SIGHUP.
#[derive(Debug, Clone, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields, rename_all = "kebab-case", default)]
pub struct RawFusion {
    /// Friction process noise: variance added per second without observation.
    pub friction_process_noise: f64,
    /// Floor of the friction measurement variance.
    pub friction_min_variance: f64,
    /// Class evidence kept per observation of quality 1 (λ^w for quality w).
    pub class_forgetting: f64,
    /// Spectrum process noise: variance per band added per second.
    pub spectrum_process_noise: f64,
    /// Prior measurement variance of one band of a predicted spectrum.
    pub spectrum_noise: f64,
    /// CUSUM allowance k on normalized innovations.
    pub cusum_drift: f64,
    /// CUSUM threshold h: a shift is confirmed when the sum exceeds it.
    pub cusum_threshold: f64,
    /// Observations a cell needs before a shift may be declared.
    pub shift_min_observations: u32,
    /// The spectral change statistic ignores a view's overall brightness (a gain on the
    /// whole spectrum: exposure, cloud shadow, a camera that re-meters) and judges its shape.
    pub spectral_shift_ignores_gain: bool,
    /// How long the SHIFTED flag stays on after a shift (ms).
    pub shift_hold_ms: u64,
    /// RMS reflectance distance to the nearest prototype above which a cell is novel (a v1
    /// model, which has only prototypes).
    pub novelty_prototype_distance: f64,
    /// Calibrated novelty score above which a cell is novel (a v2 model's `terraspec.novelty`).
    pub novelty_score_threshold: f64,
    /// Friction std added in quadrature to a novel cell's model friction.
    pub novelty_friction_std: f64,
    /// Share of the class and condition evidence kept through a confirmed shift.
    pub shift_evidence_keep: f64,
    /// Time constant (s) over which class evidence fades while a cell is not seen (0: never).
    pub class_memory_s: f64,
    /// Time constant (s) over which condition evidence fades while a cell is not seen (0: never).
    pub condition_memory_s: f64,
}

impl Default for RawFusion {
    fn default() -> Self {
        RawFusion {
            friction_process_noise: 5.0e-5,
            friction_min_variance: 1.0e-4,
            class_forgetting: 0.85,
            spectrum_process_noise: 1.0e-5,
            spectrum_noise: 4.0e-4,
            cusum_drift: 1.0,
            cusum_threshold: 9.0,
            shift_min_observations: 6,
            spectral_shift_ignores_gain: true,
            shift_hold_ms: 10_000,
            novelty_prototype_distance: 0.08,
            novelty_score_threshold: 0.99,
            novelty_friction_std: 0.2,
            shift_evidence_keep: 0.3,
            class_memory_s: 600.0,
            condition_memory_s: 120.0,
        }
    }
}

/// `[contact]`: friction measured at wheel or foot contacts, and the online correction of
/// the model's friction learned from it.
#[derive(Debug, Clone, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields, rename_all = "kebab-case", default)]
pub struct RawContact {
    /// Samples per second one source may send; more are rejected as `rate`.
    pub max_rate_hz: f64,
    /// Distinct sources (wheels, feet) tracked; a new source past this is rejected.
    pub max_sources: u32,
    /// Contact samples taken per cycle at most.
    pub max_per_cycle: usize,
    /// Std of the error all samples of one source share (calibration, tyre model).
    pub correlated_std: f64,
    /// Variance added per second to a cell's measured friction without a new sample.
    pub process_noise: f64,
    /// Weight of a new sample in a source's running innovation statistics.
    pub source_adapt_rate: f64,
    /// Smallest |slip ratio| a slip sample may have; below it friction is unobservable.
    pub min_slip: f64,
    /// Slip ratio at which a tyre uses 63 % of the available friction (exponential curve).
    pub slip_scale: f64,
    /// Std of a slip sample's slip ratio.
    pub slip_std: f64,
    /// Relative std of a slip sample's traction force over its normal load.
    pub force_rel_std: f64,
    /// A driven cell pairs its measured friction with the model's once no contact touched it
    /// for this long (ms).
    pub pair_settle_ms: u64,
    /// Model observations a driven cell needs before it may pair.
    pub pair_min_observations: u32,
    /// Paired cells a (class, condition) fit needs before it is applied.
    pub min_cells: f64,
    /// A pair's weight falls by e every this long (s).
    pub correction_memory_s: f64,
}

impl Default for RawContact {
    fn default() -> Self {
        RawContact {
            max_rate_hz: 500.0,
            max_sources: 8,
            max_per_cycle: 1024,
            correlated_std: 0.02,
            process_noise: 5.0e-6,
            source_adapt_rate: 0.02,
            min_slip: 0.02,
            slip_scale: 0.08,
            slip_std: 0.005,
            force_rel_std: 0.05,
            pair_settle_ms: 1000,
            pair_min_observations: 3,
            min_cells: 5.0,
            correction_memory_s: 600.0,
        }
    }
}

/// `[learner]`: friction learned online from the wheels by appearance (the model's
/// embedding), for models that have one.
#[derive(Debug, Clone, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields, rename_all = "kebab-case", default)]
pub struct RawLearner {
    /// Learn and publish friction by appearance (false: the per-(class, condition)
    /// correction alone, as for a model without an embedding).
    pub enabled: bool,
    /// Dimensions the model's embedding is projected to.
    pub dim: u32,
    /// Nearest pairs (by appearance) a cell's learned friction reads.
    pub neighbours: u32,
    /// Distance at which a pair's evidence falls by e^(−1/2), in units of the typical
    /// distance of two views.
    pub lengthscale: f64,
    /// Views whose appearance sets the standardisation of the features.
    pub warmup_views: u64,
    /// A pair's weight falls by e every this long (s).
    pub memory_s: f64,
    /// Std of a learned friction with no pair (the prior's).
    pub prior_std: f64,
    /// Std of what appearance cannot explain on a driven cell.
    pub noise_std: f64,
    /// Degrees of freedom of the robust (Student-t) pair weights.
    pub robust_nu: f64,
    /// Share of a cell's pairs kept when the map confirms a condition shift in it.
    pub shift_keep: f64,
    /// Pairs kept at most.
    pub max_pairs: u32,
    /// Observed cells whose learned friction is recomputed per cycle besides the changed ones.
    pub refresh_cells: u32,
}

impl Default for RawLearner {
    fn default() -> Self {
        RawLearner {
            enabled: true,
            dim: 32,
            neighbours: 5,
            lengthscale: 0.2,
            warmup_views: 2000,
            memory_s: 600.0,
            prior_std: 0.15,
            noise_std: 0.03,
            robust_nu: 4.0,
            shift_keep: 0.1,
            max_pairs: 1024,
            refresh_cells: 96,
        }
    }
}

/// `[condition]`: the map's condition estimator (`docs/perception.md`, "Conditions"): the
/// head's views, a cell's change against its own reference, its neighbours and its wheels,
/// with a hidden Markov model in time.
#[derive(Debug, Clone, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields, rename_all = "kebab-case", default)]
pub struct RawCondition {
    /// Run the estimator (false: a cell publishes the head's fused probabilities alone).
    pub enabled: bool,
    /// Use the condition head's views.
    pub head: bool,
    /// Use a cell's change of brightness against its own reference.
    pub change: bool,
    /// Use the observed neighbours' conditions.
    pub neighbours: bool,
    /// Use the friction the wheels measured.
    pub wheels: bool,
    /// What a cell's fused head probabilities are worth, in independent views (its views
    /// share most of their error: the same surface under the same light).
    pub head_weight: f64,
    /// Mean time a condition holds on a cell (s): the hidden Markov model's switch rate.
    pub hold_s: f64,
    /// A cell's published condition gives way only to one this many times as likely.
    pub switch_ratio: f64,
    /// ... and only when a source besides the head (change, neighbours, wheels) favours it.
    pub switch_needs_witness: bool,
    /// Probability a cell's first condition needs before it is published.
    pub decide_probability: f64,
    /// Natural log of a wet surface's brightness over its dry brightness.
    pub wet_log_brightness: f64,
    /// Std of [`Self::wet_log_brightness`] across surfaces and films.
    pub wet_log_brightness_std: f64,
    /// Natural log of an icy surface's brightness over its dry brightness.
    pub icy_log_brightness: f64,
    /// Std of [`Self::icy_log_brightness`] across surfaces and ices.
    pub icy_log_brightness_std: f64,
    /// Std of one view's log brightness against its cell's reference, same condition.
    pub change_std: f64,
    /// Remove each frame's common brightness offset (auto-exposure, re-metering) before
    /// the change is judged; false for a camera whose exposure is locked.
    pub frame_offset: bool,
    /// Radius of the neighbourhood whose conditions inform a cell (m).
    pub neighbour_radius_m: f64,
    /// Exponent of the neighbourhood's mean probabilities (its worth in independent views),
    /// or of its condition shares with [`Self::neighbour_shares`].
    pub neighbour_weight: f64,
    /// The neighbourhood's factor from its condition shares estimated as a prior shift
    /// (expectation maximisation), not its mean probabilities.
    pub neighbour_shares: bool,
    /// The neighbourhood counts as at most this many independent views in its shares.
    pub neighbour_views: f64,
    /// Wet friction over dry friction of the same surface, mean.
    pub wet_friction_ratio: f64,
    /// Std of [`Self::wet_friction_ratio`] across surfaces.
    pub wet_friction_ratio_std: f64,
    /// Icy friction over dry friction of the same surface, mean.
    pub icy_friction_ratio: f64,
    /// Std of [`Self::icy_friction_ratio`] across surfaces.
    pub icy_friction_ratio_std: f64,
    /// Relative std of the model's dry friction of a cell, as the wheels judge it.
    pub dry_friction_ratio_std: f64,
    /// Least probability the camera's evidence alone leaves any condition.
    pub vision_floor: f64,
    /// The published friction follows the fused condition (false: the model's friction as
    /// it is; the learner takes the fused condition either way).
    pub friction_follows: bool,
    /// Observed cells a cycle refreshes besides those with new evidence or whose
    /// neighbourhood moved (time passes for them too); 0: every observed cell, every cycle.
    pub refresh_cells: u32,
}

impl Default for RawCondition {
    fn default() -> Self {
        RawCondition {
            enabled: true,
            head: true,
            change: true,
            neighbours: true,
            wheels: true,
            head_weight: 1.0,
            hold_s: 120.0,
            switch_ratio: 3.0,
            switch_needs_witness: true,
            decide_probability: 0.6,
            wet_log_brightness: -0.38,
            wet_log_brightness_std: 0.11,
            icy_log_brightness: 0.87,
            icy_log_brightness_std: 0.54,
            change_std: 0.2,
            frame_offset: true,
            neighbour_radius_m: 1.5,
            neighbour_weight: 2.0,
            neighbour_shares: false,
            neighbour_views: 10.0,
            wet_friction_ratio: 0.74,
            wet_friction_ratio_std: 0.15,
            icy_friction_ratio: 0.22,
            icy_friction_ratio_std: 0.08,
            dry_friction_ratio_std: 0.28,
            vision_floor: 0.001,
            friction_follows: true,
            refresh_cells: 128,
        }
    }
}

/// `[persistence]`: snapshots of the map.
#[derive(Debug, Clone, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields, rename_all = "kebab-case", default)]
pub struct RawPersistence {
    /// Snapshot file; empty disables persistence. Relative paths resolve against the
    /// working directory.
    pub path: String,
    /// Period between snapshots (s); a crash loses at most this much.
    pub interval_s: u64,
}

impl Default for RawPersistence {
    fn default() -> Self {
        RawPersistence { path: "terraspecd-map.snapshot".into(), interval_s: 10 }
    }
}

/// `[output]`: where the map goes.
#[derive(Debug, Clone, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields, rename_all = "kebab-case", default)]
pub struct RawOutput {
    /// The sinks, by name: `iceoryx2` (planners on this host), `snapshot` (the map state on
    /// disk, `[persistence]`).
    pub sinks: Vec<String>,
    /// Messages a detached sink (disk, network) may have waiting before new ones are
    /// dropped and counted.
    pub detached_queue: usize,
}

impl Default for RawOutput {
    fn default() -> Self {
        RawOutput { sinks: vec!["iceoryx2".into(), "snapshot".into(), "fleet".into()], detached_queue: 1 }
    }
}

/// `[log]`: tracing output. `level` is safe to change on SIGHUP.
#[derive(Debug, Clone, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields, rename_all = "kebab-case", default)]
pub struct RawLog {
    /// EnvFilter directive, e.g. `info` or `terraspecd=debug`; `RUST_LOG` overrides it.
    pub level: String,
    /// One JSON object per line instead of text.
    pub json: bool,
}

impl Default for RawLog {
    fn default() -> Self {
        RawLog { level: "info".into(), json: false }
    }
}

/// `[remote]`: evidence from other robots, which `terraspec-fleet` feeds in on
/// `<prefix>/remote` (`docs/fleet.md`), kept apart from the map's own and merged into the
/// published cells.
#[derive(Debug, Clone, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields, rename_all = "kebab-case", default)]
pub struct RawRemote {
    /// Take remote evidence (false: `<prefix>/remote` is not opened).
    pub enabled: bool,
    /// Robots whose evidence the map keeps at once; a further robot is refused and counted.
    pub max_robots: u32,
    /// Time (s) over which a remote cell's class and condition evidence fades, as
    /// `exp(-age / age-scale-s)`.
    pub age_scale_s: f64,
    /// Most views a remote cell's class and condition evidence counts for, however many the
    /// sender fused (the views of one robot share their error).
    pub evidence_cap: f64,
    /// Remote messages taken per cycle; the rest wait for the next one.
    pub max_per_cycle: u32,
}

impl Default for RawRemote {
    fn default() -> Self {
        RawRemote { enabled: true, max_robots: 8, age_scale_s: 120.0, evidence_cap: 4.0, max_per_cycle: 64 }
    }
}
