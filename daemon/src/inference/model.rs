//! The model contract (`docs/model-contract.md`): checking an ONNX session against it and
//! reading the metadata the map is built from (classes, band grid, prototypes; from v2 also
//! the context fields, the surface conditions and the friction prior; in v3 the embedding's
//! width and the logits' calibration), then the model's I/O table
//! ([`crate::inference::io_table`]). A v1 model (one input, no condition head) still loads,
//! with a warning; a v2 model loads as it is.

use std::path::{Path, PathBuf};

use ort::session::Session;
use sha2::{Digest, Sha256};
use terraspec_core::metadata_keys as keys;
use terraspec_ipc::{MAX_BANDS, MAX_CLASSES, MAX_CONDITIONS};

use crate::inference::context::ContextSpec;
use crate::inference::contract::{invalid, MetadataError};
use crate::inference::error::EngineError;
use crate::inference::io_table::{Declared, IoTable};
use terraspec_map::novelty::Novelty;
use terraspec_map::spectral_noise::SpectralNoise;

/// What the model declares about itself, validated.
#[derive(Debug, Clone, PartialEq)]
pub struct ModelInfo {
    /// File the model came from.
    pub path: PathBuf,
    /// First 16 bytes of the file's SHA-256.
    pub model_id: [u8; 16],
    /// Input patch height and width (px).
    pub input_hw: [usize; 2],
    /// Class names, in output order.
    pub classes: Vec<String>,
    /// Band centres (nm), in output order.
    pub wavelengths_nm: Vec<f32>,
    /// Mean training spectrum per class (`classes.len()` rows of `wavelengths_nm.len()`).
    pub prototypes: Vec<Vec<f32>>,
    /// Training preset name.
    pub preset: String,
    /// Test figures recorded at export (JSON text).
    pub metrics: String,
    /// Contract version (1, 2 or 3).
    pub contract: u32,
    /// The `context` input's fields (v2); `None` for a v1 model, which has no such input.
    pub context: Option<ContextSpec>,
    /// Surface-condition names, in `condition_logits` order (empty for v1).
    pub conditions: Vec<String>,
    /// The covariance of the model's spectral errors, factored (v2's
    /// `terraspec.residual_covariance`); `None` for v1.
    pub spectral_noise: Option<SpectralNoise>,
    /// What a cell's novelty is scored against: v2's calibrated `terraspec.novelty`, or
    /// v1's class prototypes.
    pub novelty: Novelty,
    /// The embedding v3's `terraspec.embedding` describes; `None` before v3.
    pub embedding: Option<EmbeddingInfo>,
    /// The temperatures v3's class and condition logits are calibrated by; `None` before v3.
    pub calibration: Option<Calibration>,
    /// The model's inputs and outputs (empty for a description without a session).
    pub io: IoTable,
}

/// `terraspec.embedding` (contract 3): the embedding output's width and, per dimension,
/// its mean and scale on the training split.
#[derive(Debug, Clone, PartialEq, serde::Deserialize)]
pub struct EmbeddingInfo {
    /// Width D of the `embedding` output (1..=[`MAX_EMBEDDING`]).
    pub width: usize,
    /// Mean of each dimension on the training split.
    pub mean: Vec<f32>,
    /// Standard deviation of each dimension on the training split (> 0).
    pub scale: Vec<f32>,
}

/// `terraspec.calibration` (contract 3): the logits are already divided by these.
#[derive(Debug, Clone, Copy, PartialEq, serde::Deserialize)]
pub struct Calibration {
    /// Temperature of `class_logits`.
    pub class_temperature: f64,
    /// Temperature of `condition_logits`.
    pub condition_temperature: f64,
}

/// Widest embedding contract 3 allows.
pub const MAX_EMBEDDING: usize = 64;

impl ModelInfo {
    /// Number of spectral bands.
    pub fn bands(&self) -> usize {
        self.wavelengths_nm.len()
    }

    /// Number of classes.
    pub fn class_count(&self) -> usize {
        self.classes.len()
    }

    /// Bytes of one input patch (H × W × 3).
    pub fn patch_bytes(&self) -> usize {
        self.input_hw[0] * self.input_hw[1] * 3
    }

    /// Context columns per patch (0 for v1).
    pub fn context_width(&self) -> usize {
        self.context.as_ref().map_or(0, ContextSpec::width)
    }

    /// Number of surface conditions (0 for v1).
    pub fn condition_count(&self) -> usize {
        self.conditions.len()
    }

    /// The sizes the metadata declares, which the graph's tensors must match.
    fn declared(&self) -> Declared {
        Declared {
            contract: self.contract,
            embedding: self.embedding.as_ref().map(|e| e.width),
            input_hw: self.input_hw,
            context: self.context_width(),
            bands: self.bands(),
            classes: self.class_count(),
            conditions: self.condition_count(),
        }
    }
}

/// Hashes the model file into its id.
pub fn model_id(path: &Path) -> Result<[u8; 16], EngineError> {
    let bytes = std::fs::read(path).map_err(|source| EngineError::ReadModel { model: path.into(), source })?;
    let digest = Sha256::digest(&bytes);
    let mut id = [0u8; 16];
    id.copy_from_slice(&digest[..16]);
    Ok(id)
}

/// Checks `session` against its contract (v3, v2, or v1 with a warning) and reads its metadata
/// and its I/O table.
pub fn validate(session: &Session, path: &Path) -> Result<ModelInfo, EngineError> {
    let model_id = model_id(path)?;
    let mut info =
        read_metadata(session, path, model_id).map_err(|source| EngineError::Metadata { model: path.into(), source })?;
    let inputs = session.inputs().iter().map(|i| (i.name(), i.dtype()));
    let outputs = session.outputs().iter().map(|o| (o.name(), o.dtype()));
    info.io = IoTable::build(inputs, outputs, &info.declared())
        .map_err(|source| EngineError::Io { model: path.into(), contract: info.contract, source })?;
    Ok(info)
}

/// The metadata of the model at `path` (identified by `model_id`), checked; its I/O table
/// left empty.
fn read_metadata(session: &Session, path: &Path, model_id: [u8; 16]) -> Result<ModelInfo, MetadataError> {
    let meta = session.metadata().map_err(MetadataError::Read)?;
    let get = |key: &'static str| meta.custom(key).ok_or(MetadataError::Missing { key });
    let contract = match get(keys::CONTRACT)?.as_str() {
        "1" => 1,
        "2" => 2,
        "3" => 3,
        other => return Err(MetadataError::Contract { found: other.into() }),
    };
    let wavelengths_nm: Vec<f32> = parse_json(&get(keys::WAVELENGTHS)?, keys::WAVELENGTHS)?;
    let classes: Vec<String> = parse_json(&get(keys::CLASSES)?, keys::CLASSES)?;
    let prototypes: Vec<Vec<f32>> = parse_json(&get(keys::PROTOTYPES)?, keys::PROTOTYPES)?;
    let input_hw: [usize; 2] = parse_json(&get(keys::INPUT_HW)?, keys::INPUT_HW)?;
    let mut info = ModelInfo {
        path: path.into(),
        model_id,
        input_hw,
        classes,
        wavelengths_nm,
        novelty: Novelty::Prototypes(prototypes.clone()),
        prototypes,
        preset: get(keys::PRESET)?,
        metrics: meta.custom(keys::METRICS).unwrap_or_else(|| "{}".into()),
        contract,
        context: None,
        conditions: Vec::new(),
        spectral_noise: None,
        embedding: None,
        calibration: None,
        io: IoTable::default(),
    };
    check_metadata(&info)?;
    if contract >= 2 {
        let names: Vec<String> = parse_json(&get(keys::CONTEXT_FIELDS)?, keys::CONTEXT_FIELDS)?;
        let reference: f64 =
            parse_json(&get(keys::CONTEXT_REFERENCE_EXPOSURE)?, keys::CONTEXT_REFERENCE_EXPOSURE)?;
        info.context = Some(ContextSpec::parse(&names, reference)?);
        info.conditions = parse_json(&get(keys::CONDITIONS)?, keys::CONDITIONS)?;
        let prior: Vec<Vec<f32>> = parse_json(&get(keys::FRICTION_PRIOR)?, keys::FRICTION_PRIOR)?;
        let covariance: Vec<Vec<f32>> = parse_json(&get(keys::RESIDUAL_COVARIANCE)?, keys::RESIDUAL_COVARIANCE)?;
        check_metadata_v2(&info, &prior, &covariance)?;
        info.novelty = Novelty::calibrated(&get(keys::NOVELTY)?, info.bands()).map_err(|e| invalid(keys::NOVELTY, e))?;
        let noise = SpectralNoise::new(&covariance).map_err(|e| invalid(keys::RESIDUAL_COVARIANCE, e))?;
        info.spectral_noise = Some(noise);
    }
    if contract >= 3 {
        let embedding: EmbeddingInfo = parse_json(&get(keys::EMBEDDING)?, keys::EMBEDDING)?;
        check_embedding(&embedding)?;
        info.embedding = Some(embedding);
        let calibration: Calibration = parse_json(&get(keys::CALIBRATION)?, keys::CALIBRATION)?;
        for (name, t) in [("class_temperature", calibration.class_temperature), ("condition_temperature", calibration.condition_temperature)] {
            if !(t.is_finite() && t > 0.0) {
                return Err(invalid(keys::CALIBRATION, format!("{name} must be a positive number, not {t}")));
            }
        }
        info.calibration = Some(calibration);
    }
    if contract == 1 {
        tracing::warn!(
            model = %path.display(),
            "model contract 1: no context input and no condition head (the map's condition layer stays empty); \
             export a contract-2 model for brightness context and surface conditions"
        );
    }
    Ok(info)
}

/// The v2 metadata's shapes: 1..=MAX_CONDITIONS conditions, a C × M friction prior of finite
/// values and a B × B covariance.
fn check_metadata_v2(info: &ModelInfo, prior: &[Vec<f32>], covariance: &[Vec<f32>]) -> Result<(), MetadataError> {
    let (b, c, m) = (info.bands(), info.class_count(), info.condition_count());
    if m == 0 || m > MAX_CONDITIONS {
        return Err(invalid(keys::CONDITIONS, format!("has {m} conditions, expected 1..={MAX_CONDITIONS}")));
    }
    if info.context_width() == 0 {
        return Err(invalid(keys::CONTEXT_FIELDS, "is empty"));
    }
    if prior.len() != c || prior.iter().any(|row| row.len() != m || row.iter().any(|v| !v.is_finite())) {
        return Err(invalid(
            keys::FRICTION_PRIOR,
            format!("must be {c} rows of {m} finite numbers (classes × conditions)"),
        ));
    }
    if covariance.len() != b || covariance.iter().any(|row| row.len() != b || row.iter().any(|v| !v.is_finite())) {
        return Err(invalid(keys::RESIDUAL_COVARIANCE, format!("must be {b} rows of {b} finite numbers")));
    }
    Ok(())
}

/// `terraspec.embedding`: a width of 1..=MAX_EMBEDDING, as many finite means and positive
/// finite scales.
fn check_embedding(e: &EmbeddingInfo) -> Result<(), MetadataError> {
    let d = e.width;
    if d == 0 || d > MAX_EMBEDDING {
        return Err(invalid(keys::EMBEDDING, format!("width is {d}, expected 1..={MAX_EMBEDDING}")));
    }
    if e.mean.len() != d || e.mean.iter().any(|v| !v.is_finite()) {
        return Err(invalid(keys::EMBEDDING, format!("mean must be {d} finite numbers")));
    }
    if e.scale.len() != d || e.scale.iter().any(|v| !(v.is_finite() && *v > 0.0)) {
        return Err(invalid(keys::EMBEDDING, format!("scale must be {d} finite numbers > 0")));
    }
    Ok(())
}

fn parse_json<T: serde::de::DeserializeOwned>(text: &str, key: &'static str) -> Result<T, MetadataError> {
    serde_json::from_str(text).map_err(|source| MetadataError::Json { key, source })
}

fn check_metadata(info: &ModelInfo) -> Result<(), MetadataError> {
    let (b, c) = (info.bands(), info.class_count());
    if b == 0 || b > MAX_BANDS {
        return Err(invalid(keys::WAVELENGTHS, format!("has {b} bands, expected 1..={MAX_BANDS}")));
    }
    if !info.wavelengths_nm.windows(2).all(|w| w[0] < w[1]) {
        return Err(invalid(keys::WAVELENGTHS, "must be strictly increasing"));
    }
    if c == 0 || c > MAX_CLASSES {
        return Err(invalid(keys::CLASSES, format!("has {c} classes, expected 1..={MAX_CLASSES}")));
    }
    if info.prototypes.len() != c || info.prototypes.iter().any(|p| p.len() != b) {
        return Err(invalid(keys::PROTOTYPES, format!("must be {c} rows of {b} bands")));
    }
    let [h, w] = info.input_hw;
    if !(8..=1024).contains(&h) || !(8..=1024).contains(&w) {
        return Err(invalid(keys::INPUT_HW, format!("is [{h}, {w}], expected sides in 8..=1024")));
    }
    Ok(())
}
