//! Configuration: parse TOML into [`raw::RawConfig`], then validate into [`Config`], whose
//! sections ([`sections`]) are in the types their users work in.
//!
//! Errors always name the dotted key at fault (`map.resolution`) and, when the key is in
//! the file, its line. The defaults are embedded, so the daemon runs with no file at all;
//! `terraspecd --print-default-config` prints the documented default file.

pub mod raw;
pub mod sections;

use std::path::{Path, PathBuf};
use std::time::Duration;

use raw::{
    RawCamera, RawCondition, RawConfig, RawContact, RawFusion, RawLearner, RawLog, RawMap, RawProjection, RawRemote,
};
use sections::{
    ChoiceCache, Inference, IntakeLimits, MotionLimits, OpenVinoPrecision, Output, Persistence, ProviderChoice,
    Schedule, Service, SinkKind,
};
use terraspec_ipc::frame::FrameLimits;

/// The documented default config file, shipped as `config/terraspecd.toml`.
pub const DEFAULT_CONFIG_TOML: &str = include_str!("../../../config/terraspecd.toml");

/// A config that failed to parse or validate.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("{}{key}: {message}", line.map(|l| format!("line {l}: ")).unwrap_or_default())]
pub struct ConfigError {
    /// Dotted key at fault, e.g. `fusion.cusum-threshold`.
    pub key: String,
    /// Line in the file (1-based), when known.
    pub line: Option<usize>,
    /// What is wrong and what is expected.
    pub message: String,
}

/// A validated configuration, in typed sections. Build it only through [`Config::parse`],
/// [`Config::load`], [`Config::from_raw`] or [`Config::edit`], so every check runs and every
/// derived value (durations, resolved paths) is computed once.
#[derive(Debug, Clone, PartialEq)]
pub struct Config {
    /// `[service]`.
    pub service: Service,
    /// `model.path`, resolved: relative to the config folder if the file is there, else to
    /// the working directory.
    pub model_path: PathBuf,
    /// `[inference]`.
    pub inference: Inference,
    /// The check batch providers are compared on: `inference.check-batch` (resolved like
    /// the model), else `check-batch.png` beside the model.
    pub check_batch_path: PathBuf,
    /// `[camera]`.
    pub camera: RawCamera,
    /// `[map]`.
    pub map: RawMap,
    /// `[intake]`.
    pub intake: IntakeLimits,
    /// `[projection]`.
    pub projection: RawProjection,
    /// `[schedule]`.
    pub schedule: Schedule,
    /// `[fusion]` (safe to change on SIGHUP).
    pub fusion: RawFusion,
    /// `[contact]`.
    pub contact: RawContact,
    /// `[learner]`.
    pub learner: RawLearner,
    /// `[condition]`.
    pub condition: RawCondition,
    /// `[remote]`.
    pub remote: RawRemote,
    /// `[persistence]`; `None` when `persistence.path` is empty.
    pub persistence: Option<Persistence>,
    /// `[output]`.
    pub output: Output,
    /// `[log]` (`level` is safe to change on SIGHUP).
    pub log: RawLog,
    /// The values as written, for reloads and edits.
    raw: RawConfig,
    /// Folder relative paths resolve against (the config file's folder).
    base_dir: Option<PathBuf>,
}

impl Config {
    /// Parses and validates TOML text. `base_dir` is the folder of the file it came from.
    pub fn parse(text: &str, base_dir: Option<&Path>) -> Result<Config, ConfigError> {
        let raw = parse_raw(text)?;
        Config::from_raw(raw, base_dir).map_err(|e| ConfigError { line: locate_key(text, &e.key), ..e })
    }

    /// Reads, parses and validates a config file.
    pub fn load(path: &Path) -> Result<Config, ConfigError> {
        let text = std::fs::read_to_string(path).map_err(|e| ConfigError {
            key: "<file>".into(),
            line: None,
            message: format!("cannot read {}: {e}", path.display()),
        })?;
        Config::parse(&text, path.parent())
    }

    /// The embedded defaults.
    pub fn default_config() -> Config {
        Config::parse(DEFAULT_CONFIG_TOML, None).expect("the embedded default config is valid")
    }

    /// Validates raw values and how they relate, and builds the typed sections.
    pub fn from_raw(raw: RawConfig, base_dir: Option<&Path>) -> Result<Config, ConfigError> {
        validate(&raw)?;
        let base_dir = base_dir.map(Path::to_path_buf);
        let resolve = |p: &str| {
            let p = PathBuf::from(p);
            match &base_dir {
                Some(dir) if p.is_relative() && dir.join(&p).exists() => dir.join(p),
                _ => p,
            }
        };
        let model_path = resolve(&raw.model.path);
        let i = &raw.inference;
        let check_batch_path = if i.check_batch.is_empty() {
            model_path.with_file_name("check-batch.png")
        } else {
            resolve(&i.check_batch)
        };
        let optional = |p: &str| (!p.is_empty()).then(|| PathBuf::from(p));
        let ms = Duration::from_millis;
        let inference = Inference {
            onnxruntime: optional(&i.onnxruntime),
            intra_threads: i.intra_threads,
            sessions: i.sessions,
            intra_op_spinning: i.intra_op_spinning,
            optimization_level: i.optimization_level,
            max_batch: i.max_batch,
            provider: ProviderChoice::from_name(&i.provider).expect("validated"),
            openvino_plugin: optional(&i.openvino_plugin),
            openvino_runtime: optional(&i.openvino_runtime),
            openvino_precision: OpenVinoPrecision::from_name(&i.openvino_precision).expect("validated"),
            choice_cache: match i.choice_cache.as_str() {
                "" => ChoiceCache::Default,
                "off" => ChoiceCache::Off,
                file => ChoiceCache::File(resolve(file)),
            },
            check_max_spectrum_mse: i.check_max_spectrum_mse,
            check_min_class_agreement: i.check_min_class_agreement,
        };
        let s = &raw.schedule;
        Ok(Config {
            service: Service {
                prefix: raw.service.prefix.clone(),
                camera: raw.service.camera.clone(),
                stats_interval: ms(raw.service.stats_interval_ms),
                keyframe_interval: ms(raw.service.keyframe_interval_ms),
            },
            model_path,
            inference,
            check_batch_path,
            camera: raw.camera.clone(),
            map: raw.map.clone(),
            intake: intake_limits(&raw),
            projection: raw.projection.clone(),
            schedule: Schedule {
                budget_cells: s.budget_cells,
                latency_target: (s.latency_target_ms > 0.0).then(|| Duration::from_secs_f64(s.latency_target_ms / 1e3)),
                max_budget_cells: s.max_budget_cells,
                stale_after: ms(s.stale_after_ms),
                uncertain_std: s.uncertain_std,
            },
            fusion: raw.fusion.clone(),
            contact: raw.contact.clone(),
            learner: raw.learner.clone(),
            condition: raw.condition.clone(),
            remote: raw.remote.clone(),
            persistence: (!raw.persistence.path.is_empty()).then(|| Persistence {
                path: PathBuf::from(&raw.persistence.path),
                interval: Duration::from_secs(raw.persistence.interval_s),
            }),
            output: Output {
                sinks: raw.output.sinks.iter().map(|n| SinkKind::from_name(n).expect("validated")).collect(),
                detached_queue: raw.output.detached_queue,
            },
            log: raw.log.clone(),
            raw,
            base_dir,
        })
    }

    /// This config with `change` applied to its values as written, validated again (a
    /// benchmark or the demo adjusting a loaded config).
    pub fn edit(&self, change: impl FnOnce(&mut RawConfig)) -> Result<Config, ConfigError> {
        let mut raw = self.raw.clone();
        change(&mut raw);
        Config::from_raw(raw, self.base_dir.as_deref())
    }

    /// Settings that SIGHUP may change without a restart; everything else must match.
    pub fn live_reloadable_diff(&self, new: &Config) -> Result<Vec<String>, ConfigError> {
        let mut frozen_old = self.raw.clone();
        let mut frozen_new = new.raw.clone();
        frozen_old.fusion = new.raw.fusion.clone();
        frozen_old.log = new.raw.log.clone();
        frozen_new.fusion = new.raw.fusion.clone();
        frozen_new.log = new.raw.log.clone();
        if frozen_old != frozen_new {
            return Err(ConfigError {
                key: "<reload>".into(),
                line: None,
                message: "only [fusion] and [log] can change on SIGHUP; restart for the rest".into(),
            });
        }
        let mut changed = Vec::new();
        let (old_f, new_f) = (toml::Value::try_from(&self.raw.fusion), toml::Value::try_from(&new.raw.fusion));
        if let (Ok(toml::Value::Table(a)), Ok(toml::Value::Table(b))) = (old_f, new_f) {
            for (k, v) in &b {
                if a.get(k) != Some(v) {
                    changed.push(format!("fusion.{k} = {v}"));
                }
            }
        }
        if self.raw.log != new.raw.log {
            changed.push(format!("log.level = {:?}, log.json = {}", new.raw.log.level, new.raw.log.json));
        }
        Ok(changed)
    }
}

/// Command-line values that take precedence over the file; re-applied on every reload so a
/// SIGHUP compares like with like.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Overrides {
    /// `service.prefix`.
    pub prefix: Option<String>,
    /// `model.path`.
    pub model: Option<String>,
    /// `persistence.path`.
    pub snapshot: Option<String>,
}

impl Overrides {
    /// `config` with the overrides applied, validated again.
    pub fn apply(&self, config: Config) -> Result<Config, ConfigError> {
        config.edit(|raw| {
            if let Some(p) = &self.prefix {
                raw.service.prefix = p.clone();
            }
            if let Some(m) = &self.model {
                raw.model.path = m.clone();
            }
            if let Some(s) = &self.snapshot {
                raw.persistence.path = s.clone();
            }
        })
    }
}

/// Where the running config came from, so SIGHUP can read it again.
#[derive(Debug, Clone, PartialEq)]
pub struct ConfigSource {
    /// The config file.
    pub path: PathBuf,
    /// Command-line overrides.
    pub overrides: Overrides,
}

impl ConfigSource {
    /// Reads the file again and applies the overrides.
    pub fn load(&self) -> Result<Config, ConfigError> {
        self.overrides.apply(Config::load(&self.path)?)
    }
}

/// The `[intake]` limits in the units intake works in.
fn intake_limits(raw: &RawConfig) -> IntakeLimits {
    let i = &raw.intake;
    let ms = |v: u64| v.saturating_mul(1_000_000);
    IntakeLimits {
        frame: FrameLimits {
            max_dimension: i.max_dimension,
            max_bytes: i.max_frame_bytes,
            max_pose_abs_m: i.max_pose_abs_m,
        },
        max_stamp_lead_ns: ms(i.max_stamp_lead_ms),
        pose_max_gap_ns: ms(i.pose_max_gap_ms),
        pose_max_lead_ns: ms(i.pose_max_lead_ms),
        pose_wait_ns: ms(i.pose_wait_ms),
        reset_after_rejects: i.reset_after_rejects,
        max_frames_per_cycle: i.max_frames_per_cycle,
        max_poses_per_cycle: i.max_poses_per_cycle,
        max_queries_per_cycle: i.max_queries_per_cycle,
        log_interval: Duration::from_millis(i.log_interval_ms),
        motion: MotionLimits {
            max_speed_mps: i.max_speed_mps,
            max_acceleration_mps2: i.max_acceleration_mps2,
            max_angular_rate_rps: i.max_angular_rate_dps.to_radians(),
            window_ns: ms(i.motion_window_ms),
            noise_m: i.pose_noise_m,
            noise_rad: i.pose_noise_deg.to_radians(),
            relocalise_after_ns: ms(i.relocalise_after_ms),
            relocalise_poses: i.relocalise_poses,
        },
    }
}

/// Keys renamed since an earlier release, as (old dotted key, new dotted key): a file that
/// still uses an old name is refused with the new one, never silently read with a default.
const RENAMED: [(&str, &str); 1] = [("fusion.novelty-threshold", "fusion.novelty-prototype-distance")];

/// Refuses a file that uses a key of [`RENAMED`] by its old name.
fn check_renamed(text: &str) -> Result<(), ConfigError> {
    // A syntax error is reported by the full parse, with its line.
    let Ok(table) = text.parse::<toml::Table>() else { return Ok(()) };
    for (old, new) in RENAMED {
        let (section, key) = old.split_once('.').expect("dotted");
        if table.get(section).and_then(|s| s.get(key)).is_some() {
            return Err(ConfigError {
                key: old.into(),
                line: locate_key(text, old),
                message: format!("was renamed to `{new}` (same meaning and units); use the new name"),
            });
        }
    }
    Ok(())
}

fn parse_raw(text: &str) -> Result<RawConfig, ConfigError> {
    check_renamed(text)?;
    let de = toml::Deserializer::parse(text).map_err(|e| toml_error(text, &e, "<syntax>"))?;
    serde_path_to_error::deserialize(de).map_err(|e| {
        let key = e.path().to_string();
        toml_error(text, e.inner(), &key)
    })
}

fn toml_error(text: &str, e: &toml::de::Error, key: &str) -> ConfigError {
    let line = e.span().map(|s| text[..s.start.min(text.len())].matches('\n').count() + 1);
    let key = if key.is_empty() || key == "." { "<root>".to_string() } else { key.replace('_', "-") };
    ConfigError { key, line, message: e.message().trim().to_string() }
}

/// Finds the line of `section.key` in TOML text by a plain scan (enough for config files,
/// which use one `[section]` header per table).
fn locate_key(text: &str, dotted: &str) -> Option<usize> {
    let (section, key) = dotted.split_once('.')?;
    let mut in_section = false;
    for (i, line) in text.lines().enumerate() {
        let t = line.trim();
        if t.starts_with('[') {
            in_section = t.trim_matches(|c| c == '[' || c == ']').trim() == section;
        } else if in_section && t.split('=').next().map(str::trim) == Some(key) {
            return Some(i + 1);
        }
    }
    None
}

fn fail(key: &str, message: String) -> Result<(), ConfigError> {
    Err(ConfigError { key: key.into(), line: None, message })
}

fn check_range(key: &str, value: f64, lo: f64, hi: f64) -> Result<(), ConfigError> {
    if value.is_finite() && value >= lo && value <= hi {
        Ok(())
    } else {
        fail(key, format!("must be within [{lo}, {hi}], got {value}"))
    }
}

fn validate(raw: &RawConfig) -> Result<(), ConfigError> {
    validate_service(raw)?;
    validate_inference(raw)?;
    validate_camera(raw)?;
    validate_map_and_intake(raw)?;
    validate_fusion(raw)?;
    validate_contact(raw)?;
    validate_learner(raw)?;
    validate_condition(raw)?;
    validate_remote(raw)?;
    validate_output(raw)
}

fn validate_output(raw: &RawConfig) -> Result<(), ConfigError> {
    let o = &raw.output;
    for (i, name) in o.sinks.iter().enumerate() {
        if SinkKind::from_name(name).is_none() {
            let known: Vec<&str> = SinkKind::ALL.iter().map(|(_, n)| *n).collect();
            return fail("output.sinks", format!("unknown sink {name:?}; known: {known:?}"));
        }
        if o.sinks[..i].contains(name) {
            return fail("output.sinks", format!("{name:?} is listed twice"));
        }
    }
    check_range("output.detached-queue", o.detached_queue as f64, 1.0, 64.0)
}

/// Longest `service.prefix` and `service.camera`: the longest service name they make,
/// `<prefix>/camera/<camera>/frames`, stays far inside iceoryx2's 255 bytes.
pub const MAX_PREFIX_LEN: usize = 100;
/// See [`MAX_PREFIX_LEN`].
pub const MAX_CAMERA_LEN: usize = 32;

fn validate_service(raw: &RawConfig) -> Result<(), ConfigError> {
    let s = &raw.service;
    let name_ok = |v: &str| !v.is_empty() && v.chars().all(|c| c.is_ascii_alphanumeric() || "-_/".contains(c));
    if !name_ok(&s.prefix) || s.prefix.starts_with('/') || s.prefix.ends_with('/') || s.prefix.contains("//") {
        return fail(
            "service.prefix",
            format!("must be non-empty [A-Za-z0-9_-/] without a leading, trailing or double '/', got {:?}", s.prefix),
        );
    }
    if s.prefix.len() > MAX_PREFIX_LEN {
        return fail(
            "service.prefix",
            format!("must be at most {MAX_PREFIX_LEN} characters (service names are limited), got {}", s.prefix.len()),
        );
    }
    if !name_ok(&s.camera) || s.camera.contains('/') {
        return fail("service.camera", format!("must be non-empty [A-Za-z0-9_-], got {:?}", s.camera));
    }
    if s.camera.len() > MAX_CAMERA_LEN {
        return fail("service.camera", format!("must be at most {MAX_CAMERA_LEN} characters, got {}", s.camera.len()));
    }
    check_range("service.stats-interval-ms", s.stats_interval_ms as f64, 50.0, 60_000.0)?;
    check_range("service.keyframe-interval-ms", s.keyframe_interval_ms as f64, 50.0, 3_600_000.0)?;
    if raw.model.path.is_empty() {
        return fail("model.path", "must name the ONNX model file".into());
    }
    Ok(())
}

fn validate_inference(raw: &RawConfig) -> Result<(), ConfigError> {
    let i = &raw.inference;
    check_range("inference.intra-threads", i.intra_threads as f64, 1.0, 256.0)?;
    check_range("inference.sessions", i.sessions as f64, 0.0, 64.0)?;
    check_range("inference.optimization-level", f64::from(i.optimization_level), 0.0, 3.0)?;
    check_range("inference.max-batch", i.max_batch as f64, 1.0, 1024.0)?;
    // The thresholds may be tightened, never loosened past what keeps the map's figures.
    check_range("inference.check-max-spectrum-mse", i.check_max_spectrum_mse, 0.0, 1e-5)?;
    check_range("inference.check-min-class-agreement", i.check_min_class_agreement, 0.995, 1.0)?;
    if ProviderChoice::from_name(&i.provider).is_none() {
        let names: Vec<&str> = ProviderChoice::ALL.iter().map(|c| c.name()).collect();
        return fail("inference.provider", format!("must be one of {}, got {:?}", names.join(", "), i.provider));
    }
    if OpenVinoPrecision::from_name(&i.openvino_precision).is_none() {
        let names: Vec<&str> = OpenVinoPrecision::ALL.iter().map(|c| c.name()).collect();
        let got = &i.openvino_precision;
        return fail("inference.openvino-precision", format!("must be one of {}, got {got:?}", names.join(", ")));
    }
    Ok(())
}

fn validate_camera(raw: &RawConfig) -> Result<(), ConfigError> {
    let c = &raw.camera;
    check_range("camera.width", f64::from(c.width), 1.0, f64::from(raw.intake.max_dimension))?;
    check_range("camera.height", f64::from(c.height), 1.0, f64::from(raw.intake.max_dimension))?;
    check_range("camera.fx", c.fx, 1.0, 1e6)?;
    check_range("camera.fy", c.fy, 1.0, 1e6)?;
    check_range("camera.cx", c.cx, 0.0, f64::from(c.width))?;
    check_range("camera.cy", c.cy, 0.0, f64::from(c.height))?;
    for (i, d) in c.distortion.iter().enumerate() {
        check_range(&format!("camera.distortion[{i}]"), *d, -10.0, 10.0)?;
    }
    check_range("camera.mount-xyz[2]", c.mount_xyz[2], 0.05, 20.0)?;
    check_range("camera.mount-rpy[1]", c.mount_rpy[1], 0.05, std::f64::consts::FRAC_PI_2)
}

fn validate_map_and_intake(raw: &RawConfig) -> Result<(), ConfigError> {
    let m = &raw.map;
    check_range("map.resolution", m.resolution, 0.01, 10.0)?;
    check_range("map.width", f64::from(m.width), 4.0, 2048.0)?;
    check_range("map.height", f64::from(m.height), 4.0, 2048.0)?;
    if u64::from(m.width) * u64::from(m.height) > 1 << 20 {
        return fail("map.width", "width × height must be at most 1,048,576 cells".into());
    }
    let i = &raw.intake;
    check_range("intake.max-dimension", f64::from(i.max_dimension), 16.0, 16384.0)?;
    check_range("intake.max-frame-bytes", i.max_frame_bytes as f64, 1024.0, (1u64 << 30) as f64)?;
    check_range("intake.max-pose-abs-m", i.max_pose_abs_m, 1.0, 1e9)?;
    check_range("intake.max-stamp-lead-ms", i.max_stamp_lead_ms as f64, 0.0, 60_000.0)?;
    check_range("intake.pose-max-gap-ms", i.pose_max_gap_ms as f64, 1.0, 60_000.0)?;
    check_range("intake.pose-max-lead-ms", i.pose_max_lead_ms as f64, 0.0, i.pose_max_gap_ms as f64)?;
    check_range("intake.pose-wait-ms", i.pose_wait_ms as f64, 0.0, 1000.0)?;
    check_range("intake.reset-after-rejects", f64::from(i.reset_after_rejects), 1.0, 1e6)?;
    check_range("intake.max-frames-per-cycle", i.max_frames_per_cycle as f64, 1.0, 4096.0)?;
    check_range("intake.max-poses-per-cycle", i.max_poses_per_cycle as f64, 1.0, 65_536.0)?;
    check_range("intake.max-queries-per-cycle", i.max_queries_per_cycle as f64, 1.0, 65_536.0)?;
    check_range("intake.max-speed-mps", i.max_speed_mps, 0.1, 1000.0)?;
    check_range("intake.max-acceleration-mps2", i.max_acceleration_mps2, 0.1, 10_000.0)?;
    check_range("intake.max-angular-rate-dps", i.max_angular_rate_dps, 1.0, 100_000.0)?;
    check_range("intake.motion-window-ms", i.motion_window_ms as f64, 100.0, 10_000.0)?;
    check_range("intake.pose-noise-m", i.pose_noise_m, 0.0, 100.0)?;
    check_range("intake.pose-noise-deg", i.pose_noise_deg, 0.0, 180.0)?;
    check_range("intake.relocalise-after-ms", i.relocalise_after_ms as f64, 0.0, 600_000.0)?;
    check_range("intake.relocalise-poses", i.relocalise_poses as f64, 1.0, 64.0)?;
    let p = &raw.projection;
    check_range("projection.min-pixels", p.min_pixels, 1.0, 4096.0)?;
    check_range("projection.max-incidence-deg", p.max_incidence_deg, 1.0, 89.9)?;
    check_range("projection.max-range-m", p.max_range_m, 0.1, 1000.0)?;
    check_range("projection.border-px", p.border_px, 0.0, 1000.0)?;
    let s = &raw.schedule;
    check_range("schedule.budget-cells", s.budget_cells as f64, 1.0, 100_000.0)?;
    check_range("schedule.latency-target-ms", s.latency_target_ms, 0.0, 10_000.0)?;
    check_range("schedule.max-budget-cells", s.max_budget_cells as f64, s.budget_cells as f64, 100_000.0)?;
    check_range("schedule.uncertain-std", s.uncertain_std, 0.0, 10.0)?;
    check_range("persistence.interval-s", raw.persistence.interval_s as f64, 1.0, 86_400.0)
}

fn validate_fusion(raw: &RawConfig) -> Result<(), ConfigError> {
    let f = &raw.fusion;
    check_range("fusion.friction-process-noise", f.friction_process_noise, 0.0, 1.0)?;
    check_range("fusion.friction-min-variance", f.friction_min_variance, 1e-8, 1.0)?;
    check_range("fusion.class-forgetting", f.class_forgetting, 0.0, 1.0)?;
    check_range("fusion.spectrum-process-noise", f.spectrum_process_noise, 0.0, 1.0)?;
    check_range("fusion.spectrum-noise", f.spectrum_noise, 1e-8, 1.0)?;
    check_range("fusion.cusum-drift", f.cusum_drift, 0.0, 100.0)?;
    check_range("fusion.cusum-threshold", f.cusum_threshold, 0.1, 1000.0)?;
    check_range("fusion.shift-min-observations", f64::from(f.shift_min_observations), 1.0, 1000.0)?;
    check_range("fusion.novelty-prototype-distance", f.novelty_prototype_distance, 0.0, 1.0)?;
    check_range("fusion.novelty-score-threshold", f.novelty_score_threshold, 0.0, 1.0)?;
    check_range("fusion.novelty-friction-std", f.novelty_friction_std, 0.0, 1.0)?;
    check_range("fusion.shift-evidence-keep", f.shift_evidence_keep, 0.0, 1.0)?;
    check_range("fusion.class-memory-s", f.class_memory_s, 0.0, 1e7)?;
    check_range("fusion.condition-memory-s", f.condition_memory_s, 0.0, 1e7)
}

fn validate_contact(raw: &RawConfig) -> Result<(), ConfigError> {
    let c = &raw.contact;
    check_range("contact.max-rate-hz", c.max_rate_hz, 1.0, 100_000.0)?;
    let sources = terraspec_ipc::correction::MAX_CONTACT_SOURCES as f64;
    check_range("contact.max-sources", f64::from(c.max_sources), 1.0, sources)?;
    check_range("contact.max-per-cycle", c.max_per_cycle as f64, 1.0, 1_000_000.0)?;
    check_range("contact.correlated-std", c.correlated_std, 0.0, 1.0)?;
    check_range("contact.process-noise", c.process_noise, 0.0, 1.0)?;
    check_range("contact.source-adapt-rate", c.source_adapt_rate, 1e-4, 1.0)?;
    check_range("contact.min-slip", c.min_slip, 1e-4, 1.0)?;
    check_range("contact.slip-scale", c.slip_scale, 1e-3, 1.0)?;
    check_range("contact.slip-std", c.slip_std, 0.0, 1.0)?;
    check_range("contact.force-rel-std", c.force_rel_std, 0.0, 1.0)?;
    check_range("contact.pair-settle-ms", c.pair_settle_ms as f64, 1.0, 600_000.0)?;
    check_range("contact.pair-min-observations", f64::from(c.pair_min_observations), 1.0, 10_000.0)?;
    check_range("contact.min-cells", c.min_cells, 1.0, 1e6)?;
    check_range("contact.correction-memory-s", c.correction_memory_s, 1.0, 1e7)
}

fn validate_remote(raw: &RawConfig) -> Result<(), ConfigError> {
    let r = &raw.remote;
    check_range("remote.max-robots", r.max_robots as f64, 1.0, 64.0)?;
    check_range("remote.age-scale-s", r.age_scale_s, 1.0, 1e7)?;
    check_range("remote.evidence-cap", r.evidence_cap, 0.01, 1e4)?;
    check_range("remote.max-per-cycle", r.max_per_cycle as f64, 1.0, 4096.0)
}

fn validate_condition(raw: &RawConfig) -> Result<(), ConfigError> {
    let c = &raw.condition;
    check_range("condition.head-weight", c.head_weight, 0.0, 20.0)?;
    check_range("condition.hold-s", c.hold_s, 1.0, 1e7)?;
    check_range("condition.switch-ratio", c.switch_ratio, 1.0, 1e6)?;
    check_range("condition.decide-probability", c.decide_probability, 0.0, 1.0)?;
    check_range("condition.wet-log-brightness", c.wet_log_brightness, -3.0, 3.0)?;
    check_range("condition.wet-log-brightness-std", c.wet_log_brightness_std, 0.0, 3.0)?;
    check_range("condition.icy-log-brightness", c.icy_log_brightness, -3.0, 3.0)?;
    check_range("condition.icy-log-brightness-std", c.icy_log_brightness_std, 0.0, 3.0)?;
    check_range("condition.change-std", c.change_std, 0.01, 3.0)?;
    check_range("condition.neighbour-radius-m", c.neighbour_radius_m, 0.0, 20.0)?;
    check_range("condition.neighbour-weight", c.neighbour_weight, 0.0, 20.0)?;
    check_range("condition.neighbour-views", c.neighbour_views, 1.0, 1e6)?;
    check_range("condition.wet-friction-ratio", c.wet_friction_ratio, 0.01, 2.0)?;
    check_range("condition.wet-friction-ratio-std", c.wet_friction_ratio_std, 1e-3, 2.0)?;
    check_range("condition.icy-friction-ratio", c.icy_friction_ratio, 0.01, 2.0)?;
    check_range("condition.icy-friction-ratio-std", c.icy_friction_ratio_std, 1e-3, 2.0)?;
    check_range("condition.dry-friction-ratio-std", c.dry_friction_ratio_std, 1e-3, 2.0)?;
    check_range("condition.vision-floor", c.vision_floor, 0.0, 0.3)?;
    check_range("condition.refresh-cells", f64::from(c.refresh_cells), 0.0, 1e7)
}

fn validate_learner(raw: &RawConfig) -> Result<(), ConfigError> {
    let l = &raw.learner;
    check_range("learner.dim", f64::from(l.dim), 1.0, 64.0)?;
    check_range("learner.neighbours", f64::from(l.neighbours), 1.0, 16.0)?;
    check_range("learner.lengthscale", l.lengthscale, 0.01, 100.0)?;
    check_range("learner.warmup-views", l.warmup_views as f64, 2.0, 1e9)?;
    check_range("learner.memory-s", l.memory_s, 1.0, 1e7)?;
    check_range("learner.prior-std", l.prior_std, 1e-3, 1.0)?;
    check_range("learner.noise-std", l.noise_std, 1e-3, 1.0)?;
    check_range("learner.robust-nu", l.robust_nu, 0.5, 1e6)?;
    check_range("learner.shift-keep", l.shift_keep, 0.0, 1.0)?;
    check_range("learner.max-pairs", f64::from(l.max_pairs), 16.0, 65_536.0)?;
    check_range("learner.refresh-cells", f64::from(l.refresh_cells), 1.0, 1e7)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn embedded_default_equals_the_serde_defaults() {
        assert_eq!(Config::default_config().raw, RawConfig::default());
        assert_eq!(Config::default_config(), Config::from_raw(RawConfig::default(), None).unwrap());
    }

    #[test]
    fn empty_file_is_the_default() {
        assert_eq!(Config::parse("", None).unwrap().raw, RawConfig::default());
    }

    #[test]
    fn a_prefix_too_long_for_a_service_name_is_refused_with_key_and_line() {
        let text = format!("[service]\nprefix = \"{}\"\n", "p".repeat(300));
        let e = Config::parse(&text, None).unwrap_err();
        assert_eq!((e.key.as_str(), e.line), ("service.prefix", Some(2)), "{e}");
        assert!(e.to_string().contains("at most 100 characters"), "{e}");
        let ok = format!("[service]\nprefix = \"{}\"\n", "p".repeat(MAX_PREFIX_LEN));
        assert!(Config::parse(&ok, None).is_ok());
    }

    #[test]
    fn unknown_key_is_named_with_its_line() {
        let e = Config::parse("[map]\nresolution = 0.5\ncolour = 3\n", None).unwrap_err();
        assert_eq!(e.line, Some(3), "{e}");
        assert!(e.message.contains("colour"), "{e}");
    }

    #[test]
    fn a_renamed_key_is_refused_with_its_new_name() {
        let e = Config::parse("[fusion]\nnovelty-threshold = 0.1\n", None).unwrap_err();
        assert_eq!((e.key.as_str(), e.line), ("fusion.novelty-threshold", Some(2)), "{e}");
        assert!(e.message.contains("`fusion.novelty-prototype-distance`"), "{e}");
        let renamed = Config::parse("[fusion]\nnovelty-prototype-distance = 0.1\n", None).unwrap();
        assert_eq!(renamed.fusion.novelty_prototype_distance, 0.1);
    }

    #[test]
    fn wrong_type_names_the_dotted_key() {
        let e = Config::parse("[map]\nwidth = \"wide\"\n", None).unwrap_err();
        assert_eq!(e.key, "map.width", "{e}");
        assert_eq!(e.line, Some(2));
    }

    #[test]
    fn out_of_range_names_key_and_line() {
        let e = Config::parse("[fusion]\n\ncusum-threshold = -1.0\n", None).unwrap_err();
        assert_eq!(e.key, "fusion.cusum-threshold");
        assert_eq!(e.line, Some(3));
        assert!(e.to_string().starts_with("line 3: fusion.cusum-threshold: must be within"), "{e}");
    }

    #[test]
    fn sighup_accepts_fusion_changes_and_refuses_map_changes() {
        let old = Config::default_config();
        let new = Config::parse("[fusion]\ncusum-threshold = 12.0\n", None).unwrap();
        let changed = old.live_reloadable_diff(&new).unwrap();
        assert_eq!(changed, vec!["fusion.cusum-threshold = 12.0".to_string()]);
        let moved = Config::parse("[map]\nwidth = 100\n", None).unwrap();
        assert!(old.live_reloadable_diff(&moved).is_err());
    }
}
