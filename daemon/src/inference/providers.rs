//! Execution providers: the CPU EP, OpenVINO as a plugin EP (registered at run time from the
//! provisioned `onnxruntime-ep-openvino` library), the OpenVINO runtime driven directly
//! (`openvino-direct`, in fp32 and, where the CPU has bf16 units, bf16; see
//! [`crate::inference::openvino_direct`]), CUDA and TensorRT behind cargo features.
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

use terraspec_core::config::sections::{Inference, OpenVinoPrecision, ProviderChoice};
use crate::inference::{ep_plugin, openvino_runtime};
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
    /// The direct OpenVINO runtime is not an ONNX Runtime provider: it never configures a
    /// session.
    #[error("the OpenVINO runtime driven directly is not an ONNX Runtime provider")]
    NotAnEp,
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
    /// The OpenVINO runtime driven directly, from this `libopenvino_c`, at this precision.
    OpenVinoDirect {
        /// `libopenvino_c`.
        library: PathBuf,
        /// What it computes in (fp32, or bf16 where the CPU has the units).
        precision: InferencePrecision,
    },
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
            Self::OpenVinoDirect { .. } => InferenceProvider::OpenVinoDirect,
            Self::Cuda => InferenceProvider::Cuda,
            Self::TensorRt => InferenceProvider::TensorRt,
        }
    }

    /// The precision it computes in. OpenVINO's CPU plugin runs fp32 graphs in bf16 by
    /// itself where the CPU has bf16 units (AVX512-BF16 or AMX), fp32 elsewhere.
    pub fn precision(&self) -> InferencePrecision {
        match self {
            Self::OpenVino(_) if cpu_has_bf16() => InferencePrecision::Bf16,
            Self::OpenVinoDirect { precision, .. } => *precision,
            _ => InferencePrecision::Fp32,
        }
    }

    /// Short name for logs.
    pub fn name(&self) -> &'static str {
        self.provider().name()
    }

    /// The provider and, where one provider runs at several precisions, the precision:
    /// `cpu`, `openvino`, `openvino_direct_fp32`, `openvino_direct_bf16`, … (the benchmark's
    /// key names).
    pub fn label(&self) -> String {
        match self {
            Self::OpenVinoDirect { precision, .. } => format!("{}_{}", self.name(), precision.name()),
            _ => self.name().to_string(),
        }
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
            Self::OpenVinoDirect { .. } => Err(ProviderError::NotAnEp),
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

/// True where the CPU has bf16 dot-product units (AVX512-BF16 or AMX-BF16).
pub fn cpu_has_bf16() -> bool {
    #[cfg(target_arch = "x86_64")]
    {
        // CPUID leaf 7, EDX bit 22: AMX-BF16 (its detection macro is not stable yet).
        let amx_bf16 = std::arch::x86_64::__cpuid_count(7, 0).edx & (1 << 22) != 0;
        std::arch::is_x86_feature_detected!("avx512bf16") || amx_bf16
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
    let openvino = |progress: &mut dyn FnMut(&str)| match ep_plugin::WHEEL.locate(cfg.openvino_plugin.as_deref(), progress) {
        Ok(path) => Some(Backend::OpenVino(path)),
        Err(e) => {
            tracing::warn!(error = %Chain(&e), "OpenVINO is not a candidate; the CPU EP remains");
            None
        }
    };
    let direct = |progress: &mut dyn FnMut(&str)| match openvino_runtime::WHEEL.locate(cfg.openvino_runtime.as_deref(), progress) {
        Ok(library) => direct_precisions(cfg.openvino_precision)
            .into_iter()
            .map(|precision| Backend::OpenVinoDirect { library: library.clone(), precision })
            .collect(),
        Err(e) => {
            tracing::warn!(error = %Chain(&e), "the OpenVINO runtime is not a candidate; the CPU EP remains");
            Vec::new()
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
        ProviderChoice::OpenVino => openvino(progress).into_iter().collect(),
        ProviderChoice::OpenVinoDirect => direct(progress),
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
            found.extend(openvino(progress));
            found.extend(direct(progress));
            found
        }
        ProviderChoice::Cpu => Vec::new(),
    }
}

/// The precisions the direct runtime is tried at: `auto` is fp32, and bf16 where the CPU
/// has the units; a named one is tried alone (bf16 without the units then fails its compile
/// and the CPU EP remains).
fn direct_precisions(choice: OpenVinoPrecision) -> Vec<InferencePrecision> {
    match choice {
        OpenVinoPrecision::Auto if cpu_has_bf16() => vec![InferencePrecision::Fp32, InferencePrecision::Bf16],
        OpenVinoPrecision::Auto | OpenVinoPrecision::Fp32 => vec![InferencePrecision::Fp32],
        OpenVinoPrecision::Bf16 => vec![InferencePrecision::Bf16],
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn auto_tries_bf16_only_where_the_cpu_has_the_units() {
        let auto = direct_precisions(OpenVinoPrecision::Auto);
        assert_eq!(auto.contains(&InferencePrecision::Bf16), cpu_has_bf16(), "{auto:?}");
        assert_eq!(auto[0], InferencePrecision::Fp32);
        assert_eq!(direct_precisions(OpenVinoPrecision::Bf16), [InferencePrecision::Bf16]);
        let direct = Backend::OpenVinoDirect { library: "x".into(), precision: InferencePrecision::Bf16 };
        assert_eq!((direct.label(), Backend::Cpu.label()), ("openvino_direct_bf16".to_string(), "cpu".to_string()));
    }
}
