//! Reading a model file's `metadata_props` without ONNX Runtime, for tools (the CLI's
//! spectrum plot) that need the class prototypes but not the network
//! ([`crate::onnx_proto`] declares the schema).

use std::collections::HashMap;
use std::path::{Path, PathBuf};

use crate::metadata_keys as keys;
use crate::onnx_proto::ModelProto;

/// A model that breaks the contract, naming the file and the fault.
#[derive(Debug, thiserror::Error)]
#[error("model {}: {fault}", path.display())]
pub struct ModelError {
    /// The model file.
    pub path: PathBuf,
    /// What is wrong.
    pub fault: String,
}

/// The model's metadata as key → value.
pub fn read_metadata(path: &Path) -> Result<HashMap<String, String>, ModelError> {
    let fault = |fault: String| ModelError { path: path.into(), fault };
    let bytes = std::fs::read(path).map_err(|e| fault(format!("cannot read: {e}")))?;
    let model = <ModelProto as prost::Message>::decode(bytes.as_slice())
        .map_err(|e| fault(format!("not an ONNX model: {e}")))?;
    Ok(model.metadata_props.into_iter().map(|e| (e.key.unwrap_or_default(), e.value.unwrap_or_default())).collect())
}

/// The class names and prototype spectra declared by the model, as (name, spectrum) pairs.
pub fn read_prototypes(path: &Path) -> Result<Vec<(String, Vec<f32>)>, ModelError> {
    let meta = read_metadata(path)?;
    let fault = |fault: String| ModelError { path: path.into(), fault };
    let get = |key: &str| meta.get(key).ok_or_else(|| fault(format!("metadata `{key}` is missing")));
    let classes: Vec<String> =
        serde_json::from_str(get(keys::CLASSES)?).map_err(|e| fault(format!("metadata `{}`: {e}", keys::CLASSES)))?;
    let prototypes: Vec<Vec<f32>> = serde_json::from_str(get(keys::PROTOTYPES)?)
        .map_err(|e| fault(format!("metadata `{}`: {e}", keys::PROTOTYPES)))?;
    if prototypes.len() != classes.len() {
        return Err(fault(format!("{} classes but {} prototypes", classes.len(), prototypes.len())));
    }
    Ok(classes.into_iter().zip(prototypes).collect())
}
