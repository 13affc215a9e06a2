//! The inference engine: ONNX Runtime sessions over batch buffers allocated once.
//!
//! Patches are written straight into [`InferenceEngine::input_mut`] by the patch warper;
//! [`InferenceEngine::run`] runs the model on the first `n` and copies the outputs into
//! preallocated output buffers. With `inference.sessions = k > 0`, k single-threaded
//! sessions each take a share of the batch in parallel, which avoids the per-layer thread
//! barrier that costs a multi-threaded session at small batches.
//!
//! Each session keeps one prepared run per share size it has been given: an input tensor
//! and output tensors owned by ONNX Runtime, bound to the run's options, so that once a
//! size has been seen a run creates no values and allocates nothing on the Rust heap.

use std::path::Path;
use std::sync::OnceLock;

use ort::environment::Environment;
use ort::memory::Allocator;
use ort::session::builder::GraphOptimizationLevel;
use ort::session::{HasSelectedOutputs, OutputSelector, RunOptions, Session};
use ort::value::Tensor;

use crate::config::raw::RawInference;
use crate::model::{self, ModelError, ModelInfo};
use crate::runtime_library;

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
}

/// Names of the contract's outputs, in the order the engine's buffers hold them.
const OUTPUTS: [&str; 3] = ["spectrum", "class_logits", "friction"];

/// A run of one session on a fixed number of patches, prepared once.
struct PreparedRun {
    /// `[rows, H, W, 3]` input, filled from the engine's batch buffer before each run.
    input: Tensor<u8>,
    /// Run options whose selected outputs are preallocated tensors of `rows` rows.
    options: RunOptions<HasSelectedOutputs>,
}

/// A session and its prepared runs, by number of patches (index = rows - 1).
struct SessionSlot {
    session: Session,
    runs: Vec<Option<PreparedRun>>,
}

/// The loaded model and its buffers.
pub struct InferenceEngine {
    sessions: Vec<SessionSlot>,
    info: ModelInfo,
    max_batch: usize,
    input: Vec<u8>,
    spectrum: Vec<f32>,
    logits: Vec<f32>,
    friction: Vec<f32>,
}

static ENVIRONMENT: OnceLock<Result<Environment, String>> = OnceLock::new();

/// Loads ONNX Runtime once per process from the located library.
fn init_runtime(cfg: &RawInference, progress: &mut dyn FnMut(&str)) -> Result<Environment, EngineError> {
    let (path, source) = runtime_library::locate(&cfg.onnxruntime, progress)?;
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

fn open_session(env: &Environment, cfg: &RawInference, threads: usize, path: &Path) -> Result<Session, ModelError> {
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
    builder = crate::providers::register(builder, &cfg.provider).map_err(|e| fault(e.to_string()))?;
    builder.commit_from_file(path).map_err(|e| fault(format!("ONNX Runtime cannot load it: {e}")))
}

impl InferenceEngine {
    /// Loads the runtime and the model, checks the contract and warms up at full batch.
    pub fn load(cfg: &RawInference, path: &Path, progress: &mut dyn FnMut(&str)) -> Result<Self, EngineError> {
        let env = init_runtime(cfg, progress)?;
        let (count, threads) = if cfg.sessions == 0 { (1, cfg.intra_threads) } else { (cfg.sessions, 1) };
        let sessions = (0..count).map(|_| open_session(&env, cfg, threads, path)).collect::<Result<Vec<_>, _>>()?;
        let info = model::validate(&sessions[0], path)?;
        let max_batch = cfg.max_batch;
        let sessions = sessions.into_iter().map(|session| SessionSlot { session, runs: Vec::new() }).collect();
        let mut engine = InferenceEngine {
            input: vec![0; max_batch * info.patch_bytes()],
            spectrum: vec![0.0; max_batch * info.bands()],
            logits: vec![0.0; max_batch * info.class_count()],
            friction: vec![0.0; max_batch * 2],
            sessions,
            info,
            max_batch,
        };
        engine.run(max_batch)?;
        Ok(engine)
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

    /// Runs the model on the first `n` patches of the input buffer; read the outputs with
    /// [`Self::predictions`].
    pub fn run(&mut self, n: usize) -> Result<(), EngineError> {
        let n = n.min(self.max_batch);
        if n > 0 {
            let single = self.sessions.len() == 1;
            let share = n.div_ceil(self.sessions.len());
            let patch = self.info.patch_bytes();
            let shape = RunShape { hw: self.info.input_hw, bands: self.info.bands(), classes: self.info.class_count() };
            let (b, c) = (shape.bands, shape.classes);
            let jobs = self
                .sessions
                .iter_mut()
                .zip(self.input[..n * patch].chunks(share * patch))
                .zip(self.spectrum[..n * b].chunks_mut(share * b))
                .zip(self.logits[..n * c].chunks_mut(share * c))
                .zip(self.friction[..n * 2].chunks_mut(share * 2));
            let mut jobs = jobs.map(|((((slot, input), spectrum), logits), friction)| {
                move || slot.run(input, shape, [spectrum, logits, friction])
            });
            if single {
                // One session runs on this thread: no thread to start per batch.
                jobs.next().map_or(Ok(()), |mut job| job()).map_err(EngineError::Run)?;
            } else {
                let results: Vec<Result<(), String>> = std::thread::scope(|scope| {
                    let handles: Vec<_> = jobs.map(|job| scope.spawn(job)).collect();
                    let joined = handles
                        .into_iter()
                        .map(|h| h.join().unwrap_or_else(|_| Err("inference thread panicked".into())));
                    joined.collect()
                });
                results.into_iter().collect::<Result<(), String>>().map_err(EngineError::Run)?;
            }
        }
        Ok(())
    }

    /// Outputs of the last run for its first `n` patches.
    pub fn predictions(&self, n: usize) -> Predictions<'_> {
        let n = n.min(self.max_batch);
        let (b, c) = (self.info.bands(), self.info.class_count());
        Predictions {
            spectrum: &self.spectrum[..n * b],
            class_logits: &self.logits[..n * c],
            friction: &self.friction[..n * 2],
        }
    }
}

/// The model's input size and output widths.
#[derive(Debug, Clone, Copy)]
struct RunShape {
    hw: [usize; 2],
    bands: usize,
    classes: usize,
}

impl SessionSlot {
    /// Runs the session on the patches in `input` and copies its outputs into `out`.
    fn run(&mut self, input: &[u8], shape: RunShape, out: [&mut [f32]; 3]) -> Result<(), String> {
        let [h, w] = shape.hw;
        let rows = input.len() / (h * w * 3);
        if self.runs.len() < rows {
            self.runs.resize_with(rows, || None);
        }
        let prepared = match &mut self.runs[rows - 1] {
            Some(prepared) => prepared,
            empty => empty.insert(PreparedRun::new(rows, shape).map_err(|e| e.to_string())?),
        };
        prepared.input.extract_tensor_mut().1.copy_from_slice(input);
        let outputs = self
            .session
            .run_with_options(ort::inputs![&prepared.input], &prepared.options)
            .map_err(|e| e.to_string())?;
        for (name, dest) in OUTPUTS.into_iter().zip(out) {
            let value = outputs.get(name).ok_or_else(|| format!("output `{name}` missing from the run"))?;
            let (_, data) = value.try_extract_tensor::<f32>().map_err(|e| e.to_string())?;
            if data.len() != dest.len() {
                return Err(format!("output `{name}` has {} values, expected {}", data.len(), dest.len()));
            }
            dest.copy_from_slice(data);
        }
        Ok(())
    }
}

impl PreparedRun {
    /// Tensors for a run on `rows` patches, allocated by ONNX Runtime's CPU allocator.
    fn new(rows: usize, shape: RunShape) -> ort::Result<Self> {
        let allocator = Allocator::default();
        let [h, w] = shape.hw;
        let input = Tensor::<u8>::new(&allocator, [rows, h, w, 3])?;
        let widths = [shape.bands, shape.classes, 2];
        let mut selector = OutputSelector::no_default();
        for (name, width) in OUTPUTS.into_iter().zip(widths) {
            selector = selector.with(name).preallocate(name, Tensor::<f32>::new(&allocator, [rows, width])?);
        }
        Ok(PreparedRun { input, options: RunOptions::new()?.with_outputs(selector) })
    }
}
