//! The model contract (v1, `docs/model-contract.md`): checking an ONNX session against it
//! and reading the metadata the map is built from (classes, band grid, prototypes).

use std::path::{Path, PathBuf};

use ort::session::Session;
use ort::value::{TensorElementType, ValueType};
use sha2::{Digest, Sha256};
use terraspec_ipc::{MAX_BANDS, MAX_CLASSES};

/// The contract version this daemon implements.
pub const CONTRACT_VERSION: &str = "1";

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
}

/// A model that breaks the contract, naming the file and the fault.
#[derive(Debug, thiserror::Error)]
#[error("model {}: {fault}", path.display())]
pub struct ModelError {
    /// The model file.
    pub path: PathBuf,
    /// What is wrong.
    pub fault: String,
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

/// Checks `session` against contract v1 and reads its metadata.
pub fn validate(session: &Session, path: &Path) -> Result<ModelInfo, ModelError> {
    let fault = |fault: String| ModelError { path: path.into(), fault };
    let meta = session.metadata().map_err(|e| fault(format!("cannot read metadata: {e}")))?;
    let get = |key: &str| meta.custom(key).ok_or_else(|| fault(format!("metadata `{key}` is missing")));
    let contract = get("terraspec.contract")?;
    if contract != CONTRACT_VERSION {
        return Err(fault(format!(
            "metadata `terraspec.contract` is {contract:?}, this daemon speaks {CONTRACT_VERSION:?}"
        )));
    }
    let wavelengths_nm: Vec<f32> =
        parse_json(&get("terraspec.wavelengths_nm")?, "terraspec.wavelengths_nm").map_err(fault)?;
    let classes: Vec<String> = parse_json(&get("terraspec.classes")?, "terraspec.classes").map_err(fault)?;
    let prototypes: Vec<Vec<f32>> =
        parse_json(&get("terraspec.class_prototypes")?, "terraspec.class_prototypes").map_err(fault)?;
    let input_hw: [usize; 2] = parse_json(&get("terraspec.input_hw")?, "terraspec.input_hw").map_err(fault)?;
    let info = ModelInfo {
        path: path.into(),
        model_id: model_id(path)?,
        input_hw,
        classes,
        wavelengths_nm,
        prototypes,
        preset: get("terraspec.preset")?,
        metrics: meta.custom("terraspec.metrics").unwrap_or_else(|| "{}".into()),
    };
    check_metadata(&info).map_err(fault)?;
    check_input(session, &info).map_err(fault)?;
    check_outputs(session, &info).map_err(fault)?;
    Ok(info)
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
    if inputs.len() != 1 || inputs[0].name() != "rgb" {
        let names: Vec<&str> = inputs.iter().map(|i| i.name()).collect();
        return Err(format!("expected exactly one input named `rgb`, found {names:?}"));
    }
    let (ty, shape) = tensor_of(inputs[0].dtype(), "input `rgb`")?;
    if ty != TensorElementType::Uint8 {
        return Err(format!("input `rgb` must be uint8, found {ty:?}"));
    }
    let [h, w] = info.input_hw;
    if shape.len() != 4 || shape[0] != -1 || shape[1] != h as i64 || shape[2] != w as i64 || shape[3] != 3 {
        return Err(format!("input `rgb` must have shape [N, {h}, {w}, 3] with N dynamic, found {shape:?}"));
    }
    Ok(())
}

fn check_outputs(session: &Session, info: &ModelInfo) -> Result<(), String> {
    let expected = [("spectrum", info.bands()), ("class_logits", info.class_count()), ("friction", 2)];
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
