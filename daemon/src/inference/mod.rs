//! The inference engine: ONNX Runtime sessions over batch buffers allocated once.
//!
//! Patches are written straight into [`InferenceEngine::input_mut`] by the patch warper;
//! [`InferenceEngine::run`] runs the model on the first `n` and copies the outputs into
//! preallocated output buffers. With `inference.sessions = k > 0`, k single-threaded
//! sessions each take a share of the batch in parallel, which avoids the per-layer thread
//! barrier that costs a multi-threaded session at small batches.
//!
//! The first session runs on the caller's thread, the others on persistent worker threads
//! ([`crate::inference::session_worker`]); each keeps one prepared run per share size
//! ([`crate::inference::session_slot`]), so once the sizes have been seen a run allocates nothing.

pub mod context;
pub mod ep_plugin;
pub mod model;
pub mod provider_check;
pub mod providers;
pub mod runtime_library;
pub mod session_slot;
pub mod session_worker;

use std::path::Path;
use std::sync::OnceLock;

use ort::environment::Environment;
use ort::session::builder::GraphOptimizationLevel;
use ort::session::Session;

use terraspec_core::config::sections::Inference;
use terraspec_core::model_file::ModelError;
use terraspec_ipc::stats::ProviderCandidate;

use model::ModelInfo;
use self::provider_check::{CheckBatch, CheckReport, Thresholds};
use self::providers::Backend;
use self::session_slot::{RunShape, SessionSlot};
use self::session_worker::{Pending, SessionWorker};

/// Why the engine could not start or run.
#[derive(Debug, thiserror::Error)]
pub enum EngineError {
    /// ONNX Runtime's library is missing and could not be provisioned.
    #[error(transparent)]
    Library(#[from] runtime_library::RuntimeLibraryError),
    /// The library loaded but ONNX Runtime failed to initialise.
    #[error("ONNX Runtime failed to initialise from {path}: {cause}")]
    Init {
        /// The library file.
        path: String,
        /// ONNX Runtime's message.
        cause: String,
    },
    /// The model file is missing, unreadable, or breaks the contract.
    #[error(transparent)]
    Model(#[from] ModelError),
    /// A model run failed.
    #[error("inference failed: {0}")]
    Run(String),
}

/// Outputs of one run, borrowed from the engine's buffers; row `i` belongs to patch `i`.
#[derive(Debug, Clone, Copy)]
pub struct Predictions<'a> {
    /// `[n, bands]` reflectance.
    pub spectrum: &'a [f32],
    /// `[n, classes]` logits.
    pub class_logits: &'a [f32],
    /// `[n, 2]` friction mean and log-variance.
    pub friction: &'a [f32],
    /// `[n, conditions]` logits (empty for a model without a condition head).
    pub condition_logits: &'a [f32],
}

/// The loaded model and its buffers.
pub struct InferenceEngine {
    /// The session that runs on the caller's thread (the only one by default).
    local: SessionSlot,
    /// Sessions 2..k of a split layout, each on its own thread.
    workers: Vec<SessionWorker>,
    info: ModelInfo,
    max_batch: usize,
    input: Vec<u8>,
    context: Vec<f32>,
    spectrum: Vec<f32>,
    logits: Vec<f32>,
    friction: Vec<f32>,
    condition_logits: Vec<f32>,
    backend: Backend,
    checks: Vec<CheckReport>,
}

static ENVIRONMENT: OnceLock<Result<Environment, String>> = OnceLock::new();

/// Loads ONNX Runtime once per process from the located library.
fn init_runtime(cfg: &Inference, progress: &mut dyn FnMut(&str)) -> Result<Environment, EngineError> {
    let (path, source) = runtime_library::locate(cfg.onnxruntime.as_deref(), progress)?;
    let result = ENVIRONMENT.get_or_init(|| {
        tracing::info!(library = %path.display(), ?source, "loading ONNX Runtime");
        let builder = ort::init_from(&path).map_err(|e| e.to_string())?;
        builder.with_name("terraspecd").build().map_err(|e| e.to_string())
    });
    result.clone().map_err(|cause| EngineError::Init { path: path.display().to_string(), cause })
}

fn optimization_level(level: u8) -> GraphOptimizationLevel {
    match level {
        0 => GraphOptimizationLevel::Disable,
        1 => GraphOptimizationLevel::Level1,
        2 => GraphOptimizationLevel::Level2,
        _ => GraphOptimizationLevel::All,
    }
}

fn open_session(
    env: &Environment,
    cfg: &Inference,
    threads: usize,
    path: &Path,
    backend: &Backend,
) -> Result<Session, ModelError> {
    let fault = |fault: String| ModelError { path: path.into(), fault };
    if !path.is_file() {
        return Err(fault("no such file".into()));
    }
    let builder = Session::builder(env).map_err(|e| fault(e.to_string()))?;
    let builder = builder.with_intra_threads(threads).map_err(|e| fault(e.to_string()))?;
    let builder = builder.with_inter_threads(1).map_err(|e| fault(e.to_string()))?;
    let mut builder = builder
        .with_optimization_level(optimization_level(cfg.optimization_level))
        .map_err(|e| fault(e.to_string()))?;
    builder = backend.configure(env, builder).map_err(|e| fault(format!("{} provider: {e}", backend.name())))?;
    builder.commit_from_file(path).map_err(|e| fault(format!("ONNX Runtime cannot load it: {e}")))
}

impl InferenceEngine {
    /// Loads the runtime and the model, checks the contract, picks the execution provider
    /// (`inference.provider`; see [`crate::inference::providers`]) and warms up at every batch size.
    /// `check_batch` is the committed batch the providers are compared on.
    pub fn load(
        cfg: &Inference,
        path: &Path,
        check_batch: &Path,
        progress: &mut dyn FnMut(&str),
    ) -> Result<Self, EngineError> {
        let env = init_runtime(cfg, progress)?;
        let cpu = Self::build(&env, cfg, path, Backend::Cpu)?;
        let candidates = providers::candidates(cfg, progress);
        if candidates.is_empty() {
            return Ok(cpu);
        }
        let batch = match CheckBatch::load(check_batch, cpu.info()) {
            Ok(batch) => batch,
            Err(e) => {
                tracing::warn!(error = %e, "no check batch to compare providers on; using the CPU EP");
                return Ok(cpu);
            }
        };
        let thresholds = Thresholds {
            max_spectrum_mse: cfg.check_max_spectrum_mse,
            min_class_agreement: cfg.check_min_class_agreement,
        };
        let (mut engine, checks) = provider_check::choose(cpu, candidates, &batch, &thresholds, |backend| {
            Self::build(&env, cfg, path, backend)
        })?;
        engine.checks = checks;
        Ok(engine)
    }

    /// One engine on `backend`, warmed up at full batch.
    fn build(env: &Environment, cfg: &Inference, path: &Path, backend: Backend) -> Result<Self, EngineError> {
        // OpenVINO schedules its own threads: one session, however the CPU EP is split.
        let split = cfg.sessions > 0 && backend == Backend::Cpu;
        let (count, threads) = if split { (cfg.sessions, 1) } else { (1, cfg.intra_threads) };
        let sessions =
            (0..count).map(|_| open_session(env, cfg, threads, path, &backend)).collect::<Result<Vec<_>, _>>()?;
        let info = model::validate(&sessions[0], path)?;
        let max_batch = cfg.max_batch;
        let mut slots = sessions.into_iter().map(SessionSlot::new);
        let local = slots.next().expect("at least one session");
        let workers = slots
            .enumerate()
            .map(|(i, slot)| SessionWorker::spawn(slot, format!("terraspecd-infer-{}", i + 1)))
            .collect::<Result<Vec<_>, _>>()
            .map_err(|e| EngineError::Run(format!("cannot start an inference thread: {e}")))?;
        let mut engine = InferenceEngine {
            input: vec![0; max_batch * info.patch_bytes()],
            context: vec![0.0; max_batch * info.context_width()],
            spectrum: vec![0.0; max_batch * info.bands()],
            logits: vec![0.0; max_batch * info.class_count()],
            friction: vec![0.0; max_batch * 2],
            condition_logits: vec![0.0; max_batch * info.condition_count()],
            local,
            workers,
            info,
            max_batch,
            backend,
            checks: Vec::new(),
        };
        // Every batch size once: a provider plans (OpenVINO compiles) per input shape on
        // its first run, so doing it here keeps that time and memory out of the run loop.
        for n in (1..=max_batch).rev() {
            engine.run(n)?;
        }
        Ok(engine)
    }

    /// The execution provider the engine runs on.
    pub fn backend(&self) -> &Backend {
        &self.backend
    }

    /// The check-batch results that chose the provider (empty when only the CPU EP was
    /// asked for).
    #[cfg(any(test, feature = "internals"))]
    pub fn check_reports(&self) -> &[CheckReport] {
        &self.checks
    }

    /// The check-batch results as the stats publish them, the CPU EP's first (none when
    /// no provider besides the CPU EP was a candidate).
    pub fn candidates(&self) -> impl Iterator<Item = ProviderCandidate> + '_ {
        self.checks.iter().map(CheckReport::candidate)
    }

    /// The model's metadata.
    pub fn info(&self) -> &ModelInfo {
        &self.info
    }

    /// Largest batch.
    pub fn max_batch(&self) -> usize {
        self.max_batch
    }

    /// The batch input buffer: `max_batch` patches of H × W × 3 RGB bytes.
    pub fn input_mut(&mut self) -> &mut [u8] {
        &mut self.input
    }

    /// The batch context buffer: `max_batch` rows of [`ModelInfo::context_width`] values
    /// (empty for a contract-1 model).
    pub fn context_mut(&mut self) -> &mut [f32] {
        &mut self.context
    }

    /// Runs the model on the first `n` patches of the input buffer; read the outputs with
    /// [`Self::predictions`].
    pub fn run(&mut self, n: usize) -> Result<(), EngineError> {
        let n = n.min(self.max_batch);
        if n == 0 {
            return Ok(());
        }
        let share = n.div_ceil(1 + self.workers.len());
        let patch = self.info.patch_bytes();
        let shape = RunShape {
            hw: self.info.input_hw,
            context: self.info.context_width(),
            bands: self.info.bands(),
            classes: self.info.class_count(),
            conditions: self.info.condition_count(),
        };
        let (k, b, c, m) = (shape.context, shape.bands, shape.classes, shape.conditions);
        // Zero-width buffers (no context, no condition head) give an empty chunk per share.
        let mut shares = self.input[..n * patch]
            .chunks(share * patch)
            .zip(chunks_or_empty(&self.context[..n * k], share * k))
            .zip(self.spectrum[..n * b].chunks_mut(share * b))
            .zip(self.logits[..n * c].chunks_mut(share * c))
            .zip(self.friction[..n * 2].chunks_mut(share * 2))
            .zip(chunks_mut_or_empty(&mut self.condition_logits[..n * m], share * m))
            .map(|(((((input, context), spectrum), logits), friction), conditions)| {
                (input, context, [spectrum, logits, friction, conditions])
            });
        let (input, context, out) = shares.next().expect("n > 0 makes one share");
        let mut pending = Pending::new(&self.workers);
        for (input, context, out) in shares {
            // SAFETY: the shares borrow disjoint parts of this engine's buffers for the
            // whole of this call, and `pending` waits for them before it ends (also when
            // the local run unwinds, by its drop).
            unsafe { pending.post(input, context, out, shape) };
        }
        let local = self.local.run(input, context, shape, out);
        let remote = pending.wait();
        local.and(remote).map_err(EngineError::Run)
    }

    /// Outputs of the last run for its first `n` patches.
    pub fn predictions(&self, n: usize) -> Predictions<'_> {
        let n = n.min(self.max_batch);
        let (b, c) = (self.info.bands(), self.info.class_count());
        let m = self.info.condition_count();
        Predictions {
            spectrum: &self.spectrum[..n * b],
            class_logits: &self.logits[..n * c],
            friction: &self.friction[..n * 2],
            condition_logits: &self.condition_logits[..n * m],
        }
    }
}

/// `values` in chunks of `size`, or endless empty chunks when the buffer has zero width.
fn chunks_or_empty(values: &[f32], size: usize) -> impl Iterator<Item = &[f32]> {
    let empty = values.is_empty();
    values.chunks(size.max(1)).chain(std::iter::repeat(&[][..]).take_while(move |_| empty))
}

/// Mutable [`chunks_or_empty`].
fn chunks_mut_or_empty(values: &mut [f32], size: usize) -> impl Iterator<Item = &mut [f32]> {
    let empty = values.is_empty();
    values.chunks_mut(size.max(1)).chain(std::iter::repeat_with(|| &mut [][..]).take_while(move |_| empty))
}
