//! Execution providers: CUDA and TensorRT behind cargo features, CPU otherwise.
//!
//! ONNX Runtime falls back to the CPU when a registered provider fails to initialise; a
//! provider asked for in the config but not compiled in is a warning, not an error, so one
//! config file serves GPU and CPU builds.

use ort::session::builder::SessionBuilder;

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
