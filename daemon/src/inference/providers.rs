//! Execution providers: the CPU EP, OpenVINO as a plugin EP (registered at run time from the
//! provisioned `onnxruntime-ep-openvino` library), CUDA and TensorRT behind cargo features.
//!
//! `inference.provider` names one, or `auto`: every provider this build and machine can
//! load is a candidate, and [`crate::inference::provider_check`] keeps the fastest whose outputs agree
//! with the CPU EP on the check batch. A provider that is not compiled in, fails to load or
//! disagrees is a warning, never an error: the CPU EP always remains.

use std::path::{Path, PathBuf};
use std::sync::{Arc, OnceLock};

use ort::environment::Environment;
use ort::memory::DeviceType;
use ort::session::builder::SessionBuilder;
use terraspec_ipc::stats::{InferencePrecision, InferenceProvider};

use terraspec_core::config::sections::{Inference, ProviderChoice};
use crate::inference::ep_plugin;
use terraspec_core::error_chain::Chain;

/// Why a provider cannot be added to a session.
#[derive(Debug, thiserror::Error)]
pub enum ProviderError {
    /// ONNX Runtime refused to register the plugin library.
    #[error("cannot register the plugin {}", library.display())]
    Register {
        /// The plugin library.
        library: PathBuf,
        /// ONNX Runtime's error (shared: registration is tried once per process).
        #[source]
        source: Arc<ort::Error>,
    },
    /// The OpenVINO plugin loaded but offers this machine no CPU device.
    #[error("the OpenVINO plugin offers no CPU device")]
    NoCpuDevice,
    /// ONNX Runtime refused the provider for the session.
    #[error("ONNX Runtime refused it for the session")]
    Configure(#[source] ort::Error),
    /// The provider is behind a cargo feature this build lacks.
    #[error("{provider} is not compiled into this build")]
    NotCompiled {
        /// The provider's name.
        provider: &'static str,
    },
}

/// Where a session runs.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Backend {
    /// ONNX Runtime's CPU execution provider.
    Cpu,
    /// The OpenVINO plugin EP, from this library.
    OpenVino(PathBuf),
    /// CUDA (cargo feature `cuda`).
    Cuda,
    /// TensorRT, CUDA for what it leaves (cargo feature `tensorrt`).
    TensorRt,
}

impl Backend {
    /// The provider as the stats report it.
    pub fn provider(&self) -> InferenceProvider {
        match self {
            Self::Cpu => InferenceProvider::Cpu,
            Self::OpenVino(_) => InferenceProvider::OpenVino,
            Self::Cuda => InferenceProvider::Cuda,
            Self::TensorRt => InferenceProvider::TensorRt,
        }
    }

    /// The precision it computes in. OpenVINO's CPU plugin runs fp32 graphs in bf16 by
    /// itself where the CPU has bf16 units (AVX512-BF16 or AMX), fp32 elsewhere.
    pub fn precision(&self) -> InferencePrecision {
        match self {
            Self::OpenVino(_) if cpu_has_bf16() => InferencePrecision::Bf16,
            _ => InferencePrecision::Fp32,
        }
    }

    /// Short name for logs.
    pub fn name(&self) -> &'static str {
        self.provider().name()
    }

    /// Adds this provider to a session builder.
    pub fn configure(&self, env: &Environment, builder: SessionBuilder) -> Result<SessionBuilder, ProviderError> {
        let refused = |e: ort::Error<SessionBuilder>| ProviderError::Configure(e.into());
        match self {
            Self::Cpu => Ok(builder),
            Self::OpenVino(library) => {
                register_openvino(env, library)?;
                let devices: Vec<_> = env
                    .devices()
                    .filter(|d| d.ep().is_ok_and(|ep| ep == ep_plugin::EP_NAME))
                    .filter(|d| d.hardware_device().ty() == DeviceType::CPU)
                    .collect();
                if devices.is_empty() {
                    return Err(ProviderError::NoCpuDevice);
                }
                builder.with_devices(devices, None).map_err(refused)
            }
            #[cfg(feature = "cuda")]
            Self::Cuda => builder.with_execution_providers([ort::ep::CUDA::default().build()]).map_err(refused),
            #[cfg(feature = "tensorrt")]
            Self::TensorRt => builder
                .with_execution_providers([ort::ep::TensorRT::default().build(), ort::ep::CUDA::default().build()])
                .map_err(refused),
            #[allow(unreachable_patterns)]
            other => Err(ProviderError::NotCompiled { provider: other.name() }),
        }
    }
}

/// True where the CPU has bf16 dot-product units.
pub fn cpu_has_bf16() -> bool {
    #[cfg(target_arch = "x86_64")]
    {
        std::arch::is_x86_feature_detected!("avx512bf16")
    }
    #[cfg(not(target_arch = "x86_64"))]
    {
        false
    }
}

/// Registers the plugin library with the environment once per process.
fn register_openvino(env: &Environment, library: &Path) -> Result<(), ProviderError> {
    static REGISTERED: OnceLock<Result<(), Arc<ort::Error>>> = OnceLock::new();
    let registered = REGISTERED.get_or_init(|| env.register_ep_library(ep_plugin::EP_NAME, library).map_err(Arc::new));
    registered.clone().map_err(|source| ProviderError::Register { library: library.into(), source })
}

/// The providers to try besides the CPU EP, in preference order, for `inference.provider`.
/// Those that cannot be had are logged and left out.
pub fn candidates(cfg: &Inference, progress: &mut dyn FnMut(&str)) -> Vec<Backend> {
    let mut openvino = || match ep_plugin::locate(cfg.openvino_plugin.as_deref(), progress) {
        Ok(path) => Some(Backend::OpenVino(path)),
        Err(e) => {
            tracing::warn!(error = %Chain(&e), "OpenVINO is not a candidate; the CPU EP remains");
            None
        }
    };
    let gpu = |backend: Backend, compiled: bool| {
        if compiled {
            Some(backend)
        } else {
            tracing::warn!(provider = backend.name(), "execution provider not compiled into this build; using the CPU");
            None
        }
    };
    match cfg.provider {
        ProviderChoice::OpenVino => openvino().into_iter().collect(),
        ProviderChoice::Cuda => gpu(Backend::Cuda, cfg!(feature = "cuda")).into_iter().collect(),
        ProviderChoice::TensorRt => gpu(Backend::TensorRt, cfg!(feature = "tensorrt")).into_iter().collect(),
        ProviderChoice::Auto => {
            let mut found = Vec::new();
            if cfg!(feature = "tensorrt") {
                found.push(Backend::TensorRt);
            }
            if cfg!(feature = "cuda") {
                found.push(Backend::Cuda);
            }
            found.extend(openvino());
            found
        }
        ProviderChoice::Cpu => Vec::new(),
    }
}
