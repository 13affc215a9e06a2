//! The `openvino-direct` provider: the OpenVINO runtime driven through its C API (the
//! `openvino` crate, linked at run time against the provisioned `libopenvino_c`), without
//! ONNX Runtime. This is how OpenVINO runs on CPUs its ONNX Runtime plugin offers no
//! device (AMD): the runtime itself serves any x86-64 CPU.
//!
//! OpenVINO reads the same ONNX file. Tensors are bound by the contract's names, as the
//! ONNX Runtime path binds them; one compiled model serves every batch size (its batch
//! dimension stays dynamic), and one prepared set of tensors per batch size keeps a run
//! from allocating once the sizes have been seen. The precision is OpenVINO's
//! `INFERENCE_PRECISION_HINT`, read back after compiling: a CPU without bf16 units
//! compiles a bf16 request in f32, and that is refused rather than mislabelled.

use std::path::{Path, PathBuf};
use std::sync::OnceLock;

use openvino::{CompiledModel, Core, DeviceType, ElementType, InferRequest, PropertyKey, RwPropertyKey, Shape, Tensor};
use terraspec_ipc::stats::InferencePrecision;

use crate::inference::buffers::{copy_checked, prepared_for, Rows, Share, SizeMismatch};
use crate::inference::io_table::{Element, Entry, IoTable, IoTableError, Kind};

/// Why the direct provider cannot run the model.
#[derive(Debug, thiserror::Error)]
pub enum OpenVinoError {
    /// The runtime library would not load (or an older one was loaded first).
    #[error("cannot load the OpenVINO runtime {}: {reason}", library.display())]
    Load {
        /// `libopenvino_c`.
        library: PathBuf,
        /// What the loader said.
        reason: String,
    },
    /// A runtime call failed.
    #[error("OpenVINO cannot {step}")]
    Call {
        /// What was being done.
        step: &'static str,
        /// OpenVINO's error.
        #[source]
        source: openvino::InferenceError,
    },
    /// The runtime offers no CPU device.
    #[error("the OpenVINO runtime offers no CPU device")]
    NoCpu,
    /// The model compiled in another precision than the one asked for.
    #[error("OpenVINO compiled the model in {found}, not the {asked} asked for (the CPU lacks the units)")]
    Precision {
        /// The precision asked for.
        asked: &'static str,
        /// The precision the compiled model reports.
        found: String,
    },
    /// The model's inputs break the contract.
    #[error(transparent)]
    Io(#[from] IoTableError),
    /// A tensor and its buffer rows differ in size.
    #[error(transparent)]
    Size(#[from] SizeMismatch),
}

/// A failed runtime call as [`OpenVinoError::Call`].
fn call(step: &'static str) -> impl FnOnce(openvino::InferenceError) -> OpenVinoError {
    move |source| OpenVinoError::Call { step, source }
}

/// The library loaded in this process (the C API is process-wide: the first load wins).
static LOADED: OnceLock<Result<PathBuf, String>> = OnceLock::new();

/// Loads `library` once per process; a later call with another path is refused.
fn load_library(library: &Path) -> Result<(), OpenVinoError> {
    let loaded = LOADED.get_or_init(|| openvino_sys::library::load_from(library).map(|()| library.to_path_buf()));
    match loaded {
        Ok(path) if path == library => Ok(()),
        Ok(path) => {
            Err(OpenVinoError::Load { library: library.into(), reason: format!("{} is already loaded", path.display()) })
        }
        Err(reason) => Err(OpenVinoError::Load { library: library.into(), reason: reason.clone() }),
    }
}

/// OpenVINO's name of a precision.
fn hint(precision: InferencePrecision) -> &'static str {
    match precision {
        InferencePrecision::Bf16 => "bf16",
        InferencePrecision::Fp16 => "f16",
        _ => "f32",
    }
}

fn element(e: Element) -> ElementType {
    match e {
        Element::U8 => ElementType::U8,
        Element::F32 => ElementType::F32,
    }
}

/// `rows` rows of `entry` as an OpenVINO tensor.
fn tensor<K: Kind>(rows: usize, entry: &Entry<K>) -> Result<Tensor, OpenVinoError> {
    let dims: Vec<i64> = std::iter::once(rows).chain(entry.shape.iter().copied()).map(|d| d as i64).collect();
    let shape = Shape::new(&dims).map_err(call("make a tensor shape"))?;
    Tensor::new(element(entry.element), &shape).map_err(call("allocate a tensor"))
}

/// Tensors for a run on a fixed number of patches, in table order.
struct Prepared {
    inputs: Vec<Tensor>,
    outputs: Vec<Tensor>,
}

/// A compiled model, its request and its prepared tensors by number of patches
/// (index = rows - 1).
pub struct OpenVinoSlot {
    request: InferRequest,
    /// Kept for the request's sake (the C API ties them).
    _compiled: CompiledModel,
    io: IoTable,
    runs: Vec<Option<Prepared>>,
    /// Rows of the tensors last bound to the request (0: none yet).
    bound_rows: usize,
}

impl OpenVinoSlot {
    /// Compiles `model` for the CPU with `threads` threads at `precision`, its inputs bound
    /// by name to the entries of `io`.
    pub fn compile(
        library: &Path,
        model: &Path,
        io: &IoTable,
        contract: u32,
        threads: usize,
        precision: InferencePrecision,
    ) -> Result<Self, OpenVinoError> {
        load_library(library)?;
        let mut core = Core::new().map_err(|e| OpenVinoError::Load { library: library.into(), reason: e.to_string() })?;
        if !core.available_devices().map_err(call("list its devices"))?.contains(&DeviceType::CPU) {
            return Err(OpenVinoError::NoCpu);
        }
        let properties = [
            (RwPropertyKey::HintPerformanceMode, "LATENCY".to_string()),
            (RwPropertyKey::InferenceNumThreads, threads.max(1).to_string()),
            (RwPropertyKey::HintInferencePrecision, hint(precision).to_string()),
        ];
        for (key, value) in &properties {
            core.set_property(&DeviceType::CPU, key, value).map_err(call("set a CPU property"))?;
        }
        let model_path = model.to_string_lossy();
        let read = core.read_model_from_file(&model_path, "").map_err(call("read the model"))?;
        let compiled = core.compile_model(&read, DeviceType::CPU).map_err(call("compile the model"))?;
        let found = compiled
            .get_property(&PropertyKey::Rw(RwPropertyKey::HintInferencePrecision))
            .map_err(call("read the compiled precision"))?
            .into_owned();
        if found != hint(precision) {
            return Err(OpenVinoError::Precision { asked: hint(precision), found });
        }
        let names = (0..compiled.get_input_size().map_err(call("count the inputs"))?)
            .map(|i| compiled.get_input_by_index(i).and_then(|n| n.get_name()))
            .collect::<Result<Vec<_>, _>>()
            .map_err(call("name the inputs"))?;
        io.bind(names.iter().map(String::as_str), contract)?;
        let request = compiled.create_infer_request().map_err(call("create a request"))?;
        Ok(OpenVinoSlot { request, _compiled: compiled, io: io.clone(), runs: Vec::new(), bound_rows: 0 })
    }

    /// Runs the model on `share`'s input rows and copies its outputs into `share`'s rows.
    pub fn run(&mut self, share: Share<'_>) -> Result<(), OpenVinoError> {
        let rows = share.rows;
        if rows == 0 {
            return Ok(());
        }
        let io = &self.io;
        let prepared = prepared_for(&mut self.runs, rows, || prepare(rows, io))?;
        for ((tensor, entry), src) in prepared.inputs.iter_mut().zip(&self.io.inputs).zip(share.inputs) {
            fill(tensor, src, entry.name())?;
        }
        if self.bound_rows != rows {
            let inputs = self.io.inputs.iter().map(Entry::name).zip(&prepared.inputs);
            let outputs = self.io.outputs.iter().map(Entry::name).zip(&prepared.outputs);
            for (name, tensor) in inputs.chain(outputs) {
                self.request.set_tensor(name, tensor).map_err(call("bind a tensor"))?;
            }
            self.bound_rows = rows;
        }
        self.request.infer().map_err(call("run the model"))?;
        for ((tensor, entry), dest) in prepared.outputs.iter().zip(&self.io.outputs).zip(share.outputs) {
            let data = tensor.get_data::<f32>().map_err(call("read an output"))?;
            copy_checked(dest, data, entry.name())?;
        }
        Ok(())
    }
}

fn prepare(rows: usize, io: &IoTable) -> Result<Prepared, OpenVinoError> {
    let inputs = io.inputs.iter().map(|e| tensor(rows, e)).collect::<Result<_, _>>()?;
    let outputs = io.outputs.iter().map(|e| tensor(rows, e)).collect::<Result<_, _>>()?;
    Ok(Prepared { inputs, outputs })
}

/// Copies `rows` into `tensor`, the input `name`.
fn fill(tensor: &mut Tensor, rows: Rows<'_>, name: &'static str) -> Result<(), OpenVinoError> {
    let input = call("write an input");
    match rows {
        Rows::U8(src) => Ok(copy_checked(tensor.get_data_mut::<u8>().map_err(input)?, src, name)?),
        Rows::F32(src) => Ok(copy_checked(tensor.get_data_mut::<f32>().map_err(input)?, src, name)?),
    }
}
