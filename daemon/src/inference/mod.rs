//! The inference engine: ONNX Runtime sessions over batch buffers allocated once, one per
//! entry of the model's I/O table ([`crate::inference::io_table`]).
//!
//! Patches are written straight into [`InferenceEngine::input_mut`] by the patch warper;
//! [`InferenceEngine::run`] runs the model on the first `n` and copies the outputs into
//! preallocated output buffers, read by name through [`InferenceEngine::predictions`] and
//! decoded per patch by [`crate::inference::decode`]. With `inference.sessions = k > 0`, k single-threaded
//! sessions each take a share of the batch in parallel, which avoids the per-layer thread
//! barrier that costs a multi-threaded session at small batches.
//!
//! The first session runs on the caller's thread, the others on persistent worker threads
//! ([`crate::inference::session_worker`]); each keeps one prepared run per share size
//! ([`crate::inference::session_slot`]), so once the sizes have been seen a run allocates nothing.

pub mod buffers;
pub mod choice_cache;
pub mod context;
pub mod contract;
pub mod decode;
pub mod ep_plugin;
pub mod error;
pub mod io_table;
pub mod model;
pub mod openvino_direct;
pub mod openvino_runtime;
pub mod provider_check;
pub mod providers;
pub mod runtime_library;
pub mod session_slot;
pub mod session_worker;
pub mod wheel_folder;

use std::path::Path;
use std::sync::{Arc, OnceLock};

use ort::environment::Environment;
use ort::session::builder::GraphOptimizationLevel;
use ort::session::Session;

use terraspec_core::config::sections::{Inference, ProviderChoice};
use terraspec_ipc::stats::ProviderCandidate;

pub use self::error::EngineError;
use self::buffers::{Buffers, InputBuffer, Predictions};
use self::choice_cache::Choices;
use self::openvino_direct::OpenVinoSlot;
use terraspec_core::error_chain::Chain;
use self::io_table::Input;
use self::model::ModelInfo;
use self::provider_check::{CheckBatch, CheckReport, CheckedEngine, Pick, Thresholds};
use self::providers::Backend;
use self::session_slot::{OrtSlot, SessionSlot};
use self::session_worker::{Pending, SessionWorker};

/// The loaded model and its buffers.
pub struct InferenceEngine {
    /// The session that runs on the caller's thread (the only one by default).
    local: SessionSlot,
    /// Sessions 2..k of a split layout, each on its own thread.
    workers: Vec<SessionWorker>,
    info: ModelInfo,
    max_batch: usize,
    /// One buffer per entry of the model's I/O table.
    buffers: Buffers,
    backend: Backend,
    checks: Vec<CheckReport>,
}

/// Why ONNX Runtime could not start, kept for the process (it starts once).
#[derive(Clone)]
enum InitFailure {
    Load(Arc<ort::LoadDynamicError>),
    Environment(Arc<ort::Error>),
}

static ENVIRONMENT: OnceLock<Result<Environment, InitFailure>> = OnceLock::new();

/// Loads ONNX Runtime once per process from the located library.
fn init_runtime(cfg: &Inference, progress: &mut dyn FnMut(&str)) -> Result<Environment, EngineError> {
    let (path, source) = runtime_library::locate(cfg.onnxruntime.as_deref(), progress)?;
    let result = ENVIRONMENT.get_or_init(|| {
        tracing::info!(library = %path.display(), ?source, "loading ONNX Runtime");
        let builder = ort::init_from(&path).map_err(|e| InitFailure::Load(Arc::new(e)))?;
        builder.with_name("terraspecd").build().map_err(|e| InitFailure::Environment(Arc::new(e)))
    });
    result.clone().map_err(|failure| match failure {
        InitFailure::Load(source) => EngineError::LoadRuntime { library: path, source },
        InitFailure::Environment(source) => EngineError::Environment { library: path, source },
    })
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
) -> Result<Session, EngineError> {
    if !path.is_file() {
        return Err(EngineError::NoModel { model: path.into() });
    }
    let option = |option: &'static str| {
        move |e: ort::Error<_>| EngineError::SessionOption { model: path.into(), option, source: e.into() }
    };
    let builder = Session::builder(env).map_err(|source| EngineError::SessionOption {
        model: path.into(),
        option: "builder",
        source,
    })?;
    let builder = builder.with_intra_threads(threads).map_err(option("intra-op threads"))?;
    let builder = builder.with_inter_threads(1).map_err(option("inter-op threads"))?;
    let builder = builder.with_intra_op_spinning(cfg.intra_op_spinning).map_err(option("intra-op spinning"))?;
    let mut builder = builder
        .with_optimization_level(optimization_level(cfg.optimization_level))
        .map_err(option("optimization level"))?;
    builder = backend.configure(env, builder).map_err(|source| EngineError::Provider {
        model: path.into(),
        provider: backend.name(),
        source,
    })?;
    builder.commit_from_file(path).map_err(|source| EngineError::OpenModel { model: path.into(), source })
}

impl InferenceEngine {
    /// Loads the runtime and the model, checks the contract, picks the execution provider
    /// (`inference.provider`; see [`crate::inference::providers`]; a choice remembered by
    /// [`crate::inference::choice_cache`] skips the check) and warms the chosen engine up at
    /// every batch size. `check_batch` is the committed batch the providers are compared on.
    pub fn load(
        cfg: &Inference,
        path: &Path,
        check_batch: &Path,
        progress: &mut dyn FnMut(&str),
    ) -> Result<Self, EngineError> {
        let env = init_runtime(cfg, progress)?;
        let mut cpu = Self::build_ort(&env, cfg, path, Backend::Cpu)?;
        for name in &cpu.info.io.ignored {
            tracing::info!(model = %path.display(), output = %name, "model output not in the contract; ignored");
        }
        let candidates = providers::candidates(cfg, progress);
        if candidates.is_empty() {
            return cpu.warmed_up();
        }
        let batch = match CheckBatch::load(check_batch, cpu.info()) {
            Ok(batch) => batch,
            Err(e) => {
                tracing::warn!(error = %Chain(&e), "no check batch to compare providers on; using the CPU EP");
                return cpu.warmed_up();
            }
        };
        let info = cpu.info.clone();
        let build = |backend: Backend| match backend {
            Backend::OpenVinoDirect { library, precision } => Self::build_direct(cfg, path, &info, library, precision),
            other => Self::build_ort(&env, cfg, path, other),
        };
        let choices = Choices::new(cfg, &info, check_batch, &candidates);
        let thresholds = Thresholds {
            max_spectrum_mse: cfg.check_max_spectrum_mse,
            min_class_agreement: cfg.check_min_class_agreement,
        };
        if let Some(remembered) = choices.lookup() {
            let all = std::iter::once(Backend::Cpu).chain(candidates.iter().cloned());
            match all.into_iter().find(|b| b.label() == remembered.chosen) {
                Some(Backend::Cpu) => return cpu.remembered(remembered),
                Some(backend) => match build(backend) {
                    Ok(mut engine) => match provider_check::confirm(&mut cpu, &mut engine, &batch, &thresholds) {
                        Ok(true) => return engine.remembered(remembered),
                        Ok(false) => tracing::warn!("the remembered provider no longer agrees with the CPU EP; checking again"),
                        Err(e) => tracing::warn!(error = %Chain(&e), "the remembered provider failed to run; checking again"),
                    },
                    Err(e) => tracing::warn!(error = %Chain(&e), "the remembered provider failed to load; checking again"),
                },
                None => tracing::warn!(chosen = remembered.chosen, "the remembered provider is not a candidate; checking again"),
            }
        }
        let pick = if cfg.provider == ProviderChoice::Auto { Pick::Fastest } else { Pick::Named };
        let (mut engine, checks) = provider_check::choose(cpu, candidates, &batch, &thresholds, pick, build)?;
        choices.remember(&engine.backend, &checks);
        engine.checks = checks;
        engine.warmed_up()
    }

    /// One engine on an ONNX Runtime `backend`, not yet warmed up.
    fn build_ort(env: &Environment, cfg: &Inference, path: &Path, backend: Backend) -> Result<Self, EngineError> {
        // OpenVINO schedules its own threads: one session, however the CPU EP is split.
        let split = cfg.sessions > 0 && backend == Backend::Cpu;
        let (count, threads) = if split { (cfg.sessions, 1) } else { (1, cfg.intra_threads) };
        let sessions =
            (0..count).map(|_| open_session(env, cfg, threads, path, &backend)).collect::<Result<Vec<_>, _>>()?;
        let info = model::validate(&sessions[0], path)?;
        let slot = |session| {
            OrtSlot::new(session, &info.io, info.contract).map(SessionSlot::Ort).map_err(|source| EngineError::Io {
                model: path.into(),
                contract: info.contract,
                source,
            })
        };
        let slots = sessions.into_iter().map(slot).collect::<Result<Vec<_>, _>>()?;
        Self::assemble(cfg, info, slots, backend)
    }

    /// One engine on the OpenVINO runtime driven directly, for the model `info` describes
    /// (read by ONNX Runtime), not yet warmed up.
    fn build_direct(
        cfg: &Inference,
        path: &Path,
        info: &ModelInfo,
        library: std::path::PathBuf,
        precision: terraspec_ipc::stats::InferencePrecision,
    ) -> Result<Self, EngineError> {
        let slot = OpenVinoSlot::compile(&library, path, &info.io, info.contract, cfg.intra_threads, precision)
            .map_err(|source| EngineError::OpenVino { model: path.into(), source })?;
        let backend = Backend::OpenVinoDirect { library, precision };
        Self::assemble(cfg, info.clone(), vec![SessionSlot::OpenVino(slot)], backend)
    }

    /// The engine over `slots` (the first runs on the caller's thread, the others on
    /// workers of their own).
    fn assemble(cfg: &Inference, info: ModelInfo, slots: Vec<SessionSlot>, backend: Backend) -> Result<Self, EngineError> {
        let mut slots = slots.into_iter();
        let local = slots.next().expect("at least one session");
        let workers = slots
            .enumerate()
            .map(|(i, slot)| SessionWorker::spawn(slot, format!("terraspecd-infer-{}", i + 1)))
            .collect::<Result<Vec<_>, _>>()
            .map_err(EngineError::Thread)?;
        Ok(InferenceEngine {
            buffers: Buffers::new(&info.io, cfg.max_batch),
            local,
            workers,
            info,
            max_batch: cfg.max_batch,
            backend,
            checks: Vec::new(),
        })
    }

    /// The engine of a remembered choice, with the remembered reports, warmed up.
    fn remembered(mut self, remembered: choice_cache::Remembered) -> Result<Self, EngineError> {
        tracing::info!(
            provider = self.backend.name(),
            precision = self.backend.precision().name(),
            "execution provider chosen by an earlier check on this CPU, model and runtimes"
        );
        self.checks = remembered.reports();
        self.warmed_up()
    }

    /// The engine after one run at every batch size: a provider plans (OpenVINO compiles)
    /// per input shape on its first run, so doing it here keeps that time and memory out of
    /// the run loop. Only the chosen engine pays it.
    fn warmed_up(mut self) -> Result<Self, EngineError> {
        for n in (1..=self.max_batch).rev() {
            self.run(n)?;
        }
        Ok(self)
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
        match self.input_buffer(Input::Rgb) {
            Some(InputBuffer::U8(values)) => values,
            _ => &mut [],
        }
    }

    /// The batch context buffer: `max_batch` rows of [`ModelInfo::context_width`] values
    /// (empty for a contract-1 model).
    pub fn context_mut(&mut self) -> &mut [f32] {
        match self.input_buffer(Input::Context) {
            Some(InputBuffer::F32(values)) => values,
            _ => &mut [],
        }
    }

    /// The buffer of input `kind`, if the model has it.
    fn input_buffer(&mut self, kind: Input) -> Option<&mut InputBuffer> {
        let index = self.info.io.input_index(kind)?;
        Some(self.buffers.input_mut(index))
    }

    /// Runs the model on the first `n` patches of the input buffers; read the outputs with
    /// [`Self::predictions`].
    pub fn run(&mut self, n: usize) -> Result<(), EngineError> {
        let n = n.min(self.max_batch);
        if n == 0 {
            return Ok(());
        }
        let share = n.div_ceil(1 + self.workers.len());
        let mut shares = self.buffers.shares(n, share);
        let first = shares.next().expect("n > 0 makes one share");
        let mut pending = Pending::new(&self.workers);
        for share in shares {
            // SAFETY: the shares borrow disjoint parts of this engine's buffers for the
            // whole of this call, and `pending` waits for them before it ends (also when
            // the local run unwinds, by its drop).
            unsafe { pending.post(share) };
        }
        let local = self.local.run(first);
        let remote = pending.wait();
        local.and(remote).map_err(EngineError::Run)
    }

    /// Outputs of the last run for its first `n` patches, by name.
    pub fn predictions(&self, n: usize) -> Predictions<'_> {
        Predictions::new(&self.info.io, &self.buffers, n.min(self.max_batch))
    }
}

impl CheckedEngine for InferenceEngine {
    fn info(&self) -> &ModelInfo {
        self.info()
    }
    fn max_batch(&self) -> usize {
        self.max_batch()
    }
    fn input_mut(&mut self) -> &mut [u8] {
        self.input_mut()
    }
    fn run(&mut self, n: usize) -> Result<(), EngineError> {
        self.run(n)
    }
    fn predictions(&self, n: usize) -> Predictions<'_> {
        self.predictions(n)
    }
    fn backend(&self) -> &Backend {
        self.backend()
    }
}
