//! The model contract (`docs/model-contract.md`): checking an ONNX session against it and
//! reading the metadata the map is built from (classes, band grid, prototypes; in v2 also
//! the context fields, the surface conditions and the friction prior). A v1 model (one
//! input, no condition head) still loads, with a warning.

use std::path::{Path, PathBuf};

use ort::session::Session;
use ort::value::{TensorElementType, ValueType};
use sha2::{Digest, Sha256};
use terraspec_core::metadata_keys as keys;
use terraspec_core::model_file::ModelError;
use terraspec_ipc::{MAX_BANDS, MAX_CLASSES, MAX_CONDITIONS};

use crate::inference::context::ContextSpec;
use crate::map::novelty::Novelty;
use crate::map::spectral_noise::SpectralNoise;

/// The newest contract version this daemon implements; it also loads version 1.
pub const CONTRACT_VERSION: &str = "2";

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
    /// Contract version (1 or 2).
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
}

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
}

/// Hashes the model file into its id.
pub fn model_id(path: &Path) -> Result<[u8; 16], ModelError> {
    let bytes =
        std::fs::read(path).map_err(|e| ModelError { path: path.into(), fault: format!("cannot read: {e}") })?;
    let digest = Sha256::digest(&bytes);
    let mut id = [0u8; 16];
    id.copy_from_slice(&digest[..16]);
    Ok(id)
}

/// Checks `session` against its contract (v2, or v1 with a warning) and reads its metadata.
pub fn validate(session: &Session, path: &Path) -> Result<ModelInfo, ModelError> {
    let fault = |fault: String| ModelError { path: path.into(), fault };
    let meta = session.metadata().map_err(|e| fault(format!("cannot read metadata: {e}")))?;
    let get = |key: &str| meta.custom(key).ok_or_else(|| fault(format!("metadata `{key}` is missing")));
    let contract = match get(keys::CONTRACT)?.as_str() {
        "1" => 1,
        "2" => 2,
        other => {
            return Err(fault(format!(
                "metadata `terraspec.contract` is {other:?}, this daemon speaks \"1\" and {CONTRACT_VERSION:?}"
            )))
        }
    };
    let wavelengths_nm: Vec<f32> =
        parse_json(&get(keys::WAVELENGTHS)?, keys::WAVELENGTHS).map_err(fault)?;
    let classes: Vec<String> = parse_json(&get(keys::CLASSES)?, keys::CLASSES).map_err(fault)?;
    let prototypes: Vec<Vec<f32>> =
        parse_json(&get(keys::PROTOTYPES)?, keys::PROTOTYPES).map_err(fault)?;
    let input_hw: [usize; 2] = parse_json(&get(keys::INPUT_HW)?, keys::INPUT_HW).map_err(fault)?;
    let mut info = ModelInfo {
        path: path.into(),
        model_id: model_id(path)?,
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
    };
    check_metadata(&info).map_err(fault)?;
    if contract == 2 {
        let names: Vec<String> =
            parse_json(&get(keys::CONTEXT_FIELDS)?, keys::CONTEXT_FIELDS).map_err(fault)?;
        let reference: f64 =
            parse_json(&get(keys::CONTEXT_REFERENCE_EXPOSURE)?, keys::CONTEXT_REFERENCE_EXPOSURE)
                .map_err(fault)?;
        info.context = Some(ContextSpec::parse(&names, reference).map_err(fault)?);
        info.conditions = parse_json(&get(keys::CONDITIONS)?, keys::CONDITIONS).map_err(fault)?;
        let prior: Vec<Vec<f32>> =
            parse_json(&get(keys::FRICTION_PRIOR)?, keys::FRICTION_PRIOR).map_err(fault)?;
        let covariance: Vec<Vec<f32>> =
            parse_json(&get(keys::RESIDUAL_COVARIANCE)?, keys::RESIDUAL_COVARIANCE).map_err(fault)?;
        check_metadata_v2(&info, &prior, &covariance).map_err(fault)?;
        info.novelty = Novelty::calibrated(&get(keys::NOVELTY)?, info.bands())
            .map_err(|e| fault(format!("metadata `terraspec.novelty` {e}")))?;
        let noise = SpectralNoise::new(&covariance)
            .map_err(|e| fault(format!("metadata `terraspec.residual_covariance`: {e}")))?;
        info.spectral_noise = Some(noise);
    } else {
        tracing::warn!(
            model = %path.display(),
            "model contract 1: no context input and no condition head (the map's condition layer stays empty); \
             export a contract-2 model for brightness context and surface conditions"
        );
    }
    check_input(session, &info).map_err(fault)?;
    check_outputs(session, &info).map_err(fault)?;
    Ok(info)
}

/// The v2 metadata's shapes: 1..=MAX_CONDITIONS conditions, a C × M friction prior of finite
/// values and a B × B covariance.
fn check_metadata_v2(info: &ModelInfo, prior: &[Vec<f32>], covariance: &[Vec<f32>]) -> Result<(), String> {
    let (b, c, m) = (info.bands(), info.class_count(), info.condition_count());
    if m == 0 || m > MAX_CONDITIONS {
        return Err(format!("metadata `terraspec.conditions` has {m} conditions, expected 1..={MAX_CONDITIONS}"));
    }
    if info.context_width() == 0 {
        return Err("metadata `terraspec.context_fields` is empty".into());
    }
    if prior.len() != c || prior.iter().any(|row| row.len() != m || row.iter().any(|v| !v.is_finite())) {
        return Err(format!(
            "metadata `terraspec.friction_prior` must be {c} rows of {m} finite numbers (classes × conditions)"
        ));
    }
    if covariance.len() != b || covariance.iter().any(|row| row.len() != b || row.iter().any(|v| !v.is_finite())) {
        return Err(format!("metadata `terraspec.residual_covariance` must be {b} rows of {b} finite numbers"));
    }
    Ok(())
}

fn parse_json<T: serde::de::DeserializeOwned>(text: &str, key: &str) -> Result<T, String> {
    serde_json::from_str(text).map_err(|e| format!("metadata `{key}` is not valid: {e}"))
}

fn check_metadata(info: &ModelInfo) -> Result<(), String> {
    let (b, c) = (info.bands(), info.class_count());
    if b == 0 || b > MAX_BANDS {
        return Err(format!("metadata `terraspec.wavelengths_nm` has {b} bands, expected 1..={MAX_BANDS}"));
    }
    if !info.wavelengths_nm.windows(2).all(|w| w[0] < w[1]) {
        return Err("metadata `terraspec.wavelengths_nm` must be strictly increasing".into());
    }
    if c == 0 || c > MAX_CLASSES {
        return Err(format!("metadata `terraspec.classes` has {c} classes, expected 1..={MAX_CLASSES}"));
    }
    if info.prototypes.len() != c || info.prototypes.iter().any(|p| p.len() != b) {
        return Err(format!("metadata `terraspec.class_prototypes` must be {c} rows of {b} bands"));
    }
    let [h, w] = info.input_hw;
    if !(8..=1024).contains(&h) || !(8..=1024).contains(&w) {
        return Err(format!("metadata `terraspec.input_hw` is [{h}, {w}], expected sides in 8..=1024"));
    }
    Ok(())
}

/// Shape and element type of a tensor outlet, or an error naming it.
fn tensor_of<'a>(dtype: &'a ValueType, what: &str) -> Result<(TensorElementType, &'a [i64]), String> {
    match dtype {
        ValueType::Tensor { ty, shape, .. } => Ok((*ty, shape)),
        other => Err(format!("{what} must be a tensor, found {other:?}")),
    }
}

fn check_input(session: &Session, info: &ModelInfo) -> Result<(), String> {
    let inputs = session.inputs();
    let names: Vec<&str> = inputs.iter().map(|i| i.name()).collect();
    let expected: &[&str] = if info.contract == 1 { &["rgb"] } else { &["rgb", "context"] };
    if names.len() != expected.len() || expected.iter().any(|e| !names.contains(e)) {
        return Err(format!("expected inputs {expected:?} (contract {}), found {names:?}", info.contract));
    }
    let rgb = inputs.iter().find(|i| i.name() == "rgb").expect("checked above");
    let (ty, shape) = tensor_of(rgb.dtype(), "input `rgb`")?;
    if ty != TensorElementType::Uint8 {
        return Err(format!("input `rgb` must be uint8, found {ty:?}"));
    }
    let [h, w] = info.input_hw;
    if shape.len() != 4 || shape[0] != -1 || shape[1] != h as i64 || shape[2] != w as i64 || shape[3] != 3 {
        return Err(format!("input `rgb` must have shape [N, {h}, {w}, 3] with N dynamic, found {shape:?}"));
    }
    if let Some(context) = inputs.iter().find(|i| i.name() == "context") {
        let (ty, shape) = tensor_of(context.dtype(), "input `context`")?;
        let k = info.context_width();
        if ty != TensorElementType::Float32 {
            return Err(format!("input `context` must be float32, found {ty:?}"));
        }
        if shape.len() != 2 || shape[0] != -1 || shape[1] != k as i64 {
            return Err(format!(
                "input `context` must have shape [N, {k}] (`terraspec.context_fields` has {k} fields), found {shape:?}"
            ));
        }
    }
    Ok(())
}

fn check_outputs(session: &Session, info: &ModelInfo) -> Result<(), String> {
    let mut expected = vec![("spectrum", info.bands()), ("class_logits", info.class_count()), ("friction", 2)];
    if info.contract == 2 {
        expected.push(("condition_logits", info.condition_count()));
    }
    for (name, width) in expected {
        let outlet =
            session.outputs().iter().find(|o| o.name() == name).ok_or_else(|| format!("output `{name}` is missing"))?;
        let (ty, shape) = tensor_of(outlet.dtype(), &format!("output `{name}`"))?;
        if ty != TensorElementType::Float32 {
            return Err(format!("output `{name}` must be float32, found {ty:?}"));
        }
        if shape.len() != 2 || shape[1] != width as i64 {
            return Err(format!("output `{name}` must have shape [N, {width}], found {shape:?}"));
        }
    }
    Ok(())
}
