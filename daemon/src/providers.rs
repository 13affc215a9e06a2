//! Execution providers: CUDA and TensorRT behind cargo features, CPU otherwise.
//!
//! ONNX Runtime falls back to the CPU when a registered provider fails to initialise; a
//! provider asked for in the config but not compiled in is a warning, not an error, so one
//! config file serves GPU and CPU builds.

use ort::session::builder::SessionBuilder;
use terraspec_ipc::stats::{InferencePrecision, InferenceProvider};

/// The provider and precision [`register`] sets up for `provider` in this build.
pub fn in_use(provider: &str) -> (InferenceProvider, InferencePrecision) {
    let chosen = match provider {
        "cuda" if cfg!(feature = "cuda") => InferenceProvider::Cuda,
        "tensorrt" if cfg!(feature = "tensorrt") => InferenceProvider::TensorRt,
        _ => InferenceProvider::Cpu,
    };
    // Every provider here runs the fp32 graph as exported.
    (chosen, InferencePrecision::Fp32)
}

/// Registers the provider named in `inference.provider` on `builder`.
pub fn register(builder: SessionBuilder, provider: &str) -> ort::Result<SessionBuilder> {
    match provider {
        #[cfg(feature = "cuda")]
        "cuda" => builder
            .with_execution_providers([ort::ep::CUDA::default().build()])
            .map_err(|e| ort::Error::new(e.to_string())),
        #[cfg(feature = "tensorrt")]
        "tensorrt" => builder
            .with_execution_providers([ort::ep::TensorRT::default().build(), ort::ep::CUDA::default().build()])
            .map_err(|e| ort::Error::new(e.to_string())),
        "cpu" => Ok(builder),
        other => {
            tracing::warn!(provider = other, "execution provider not compiled into this build; using the CPU");
            Ok(builder)
        }
    }
}
