//! The engine's one error type: each variant names the stage that failed (finding the
//! runtime library, initialising ONNX Runtime, opening the model, its metadata, its I/O
//! table, an execution provider, the check batch, a run) and keeps what failed beneath it
//! as its [`source`](std::error::Error::source).
//!
//! A message states its own stage only; [`Chain`](terraspec_core::error_chain::Chain) (or anyhow's `{:#}`) prints it with every
//! source, as the log lines and the command line do.

use std::path::PathBuf;
use std::sync::Arc;

use crate::inference::io_table::IoTableError;
use crate::inference::contract::MetadataError;
use crate::inference::openvino_direct::OpenVinoError;
use crate::inference::providers::ProviderError;
use crate::inference::runtime_library::RuntimeLibraryError;
use crate::inference::session_slot::RunError;

/// Why the engine could not start or run.
#[derive(Debug, thiserror::Error)]
pub enum EngineError {
    /// ONNX Runtime's library is missing and could not be provisioned.
    #[error(transparent)]
    Library(#[from] RuntimeLibraryError),
    /// The library could not be loaded as ONNX Runtime.
    #[error("cannot load ONNX Runtime from {}", library.display())]
    LoadRuntime {
        /// The library file.
        library: PathBuf,
        /// What the loader said (shared: the first attempt's result stands for the process).
        #[source]
        source: Arc<ort::LoadDynamicError>,
    },
    /// The library loaded but ONNX Runtime's environment failed to start.
    #[error("ONNX Runtime failed to initialise from {}", library.display())]
    Environment {
        /// The library file.
        library: PathBuf,
        /// ONNX Runtime's error (shared, as above).
        #[source]
        source: Arc<ort::Error>,
    },
    /// The model file does not exist.
    #[error("model {}: no such file", model.display())]
    NoModel {
        /// The model file.
        model: PathBuf,
    },
    /// The model file exists but cannot be read (to hash it).
    #[error("model {}: cannot read it", model.display())]
    ReadModel {
        /// The model file.
        model: PathBuf,
        /// The read error.
        #[source]
        source: std::io::Error,
    },
    /// ONNX Runtime refused a session option.
    #[error("model {}: ONNX Runtime refused the session option {option}", model.display())]
    SessionOption {
        /// The model file.
        model: PathBuf,
        /// Which option.
        option: &'static str,
        /// ONNX Runtime's error.
        #[source]
        source: ort::Error,
    },
    /// ONNX Runtime cannot load the model (not ONNX, truncated, an unknown operator, …).
    #[error("model {}: ONNX Runtime cannot load it", model.display())]
    OpenModel {
        /// The model file.
        model: PathBuf,
        /// ONNX Runtime's error.
        #[source]
        source: ort::Error,
    },
    /// The model's metadata breaks the contract.
    #[error("model {}: its metadata breaks the contract", model.display())]
    Metadata {
        /// The model file.
        model: PathBuf,
        /// The broken rule.
        #[source]
        source: MetadataError,
    },
    /// The model's inputs or outputs break its contract.
    #[error("model {}: its inputs and outputs break contract {contract}", model.display())]
    Io {
        /// The model file.
        model: PathBuf,
        /// Its contract version.
        contract: u32,
        /// The broken rule.
        #[source]
        source: IoTableError,
    },
    /// An execution provider could not be added to the model's session.
    #[error("model {}: the {provider} provider cannot run it", model.display())]
    Provider {
        /// The model file.
        model: PathBuf,
        /// The provider's name.
        provider: &'static str,
        /// Why.
        #[source]
        source: ProviderError,
    },
    /// The OpenVINO runtime, driven directly, cannot compile the model.
    #[error("model {}: the OpenVINO runtime cannot run it", model.display())]
    OpenVino {
        /// The model file.
        model: PathBuf,
        /// Why.
        #[source]
        source: OpenVinoError,
    },
    /// The provider check batch cannot be read.
    #[error("cannot read the check batch {}", path.display())]
    CheckBatchRead {
        /// The batch's PNG.
        path: PathBuf,
        /// The decoder's error.
        #[source]
        source: image::ImageError,
    },
    /// The provider check batch is not a grid of the model's patches.
    #[error("check batch {} is {}x{}, not a grid of {}x{} patches (the model's input)", path.display(), size[0], size[1], patch[1], patch[0])]
    CheckBatchGrid {
        /// The batch's PNG.
        path: PathBuf,
        /// Its width and height (px).
        size: [u32; 2],
        /// The model's patch height and width (px).
        patch: [usize; 2],
    },
    /// A split session's thread could not be started.
    #[error("cannot start an inference thread")]
    Thread(#[source] std::io::Error),
    /// A model run failed.
    #[error("inference failed")]
    Run(#[source] RunError),
}

#[cfg(test)]
mod tests {
    use super::*;
    use terraspec_core::error_chain::Chain;

    #[test]
    fn the_chain_prints_every_stage_once() {
        let io = std::io::Error::new(std::io::ErrorKind::PermissionDenied, "denied");
        let e = EngineError::ReadModel { model: "m.onnx".into(), source: io };
        assert_eq!(e.to_string(), "model m.onnx: cannot read it");
        assert_eq!(Chain(&e).to_string(), "model m.onnx: cannot read it: denied");
    }
}
