//! A session slot: what runs one share of a batch, either an ONNX Runtime session
//! ([`OrtSlot`]) or the OpenVINO runtime driven directly
//! ([`crate::inference::openvino_direct::OpenVinoSlot`]).
//!
//! An ONNX Runtime slot keeps a prepared run per batch size it has been given: input
//! tensors and output tensors owned by ONNX Runtime, one per entry of the model's I/O table,
//! bound to the run's options, so that once a size has been seen a run creates no values
//! and allocates nothing on the Rust heap. Inputs are bound by name: at construction each
//! of the session's inputs is matched to its table entry, and a prepared run holds them in
//! the session's order (which ONNX Runtime takes without a name list, and so without
//! allocating).

use ort::memory::Allocator;
use ort::session::{HasSelectedOutputs, OutputSelector, RunOptions, Session, SessionInputValue};
use ort::value::{DynTensor, DynValue, Shape, Tensor};

use crate::inference::buffers::{copy_checked, prepared_for, Rows, Share, SizeMismatch};
use crate::inference::io_table::{Entry, IoTable, IoTableError, Kind};
use crate::inference::openvino_direct::{OpenVinoError, OpenVinoSlot};

/// Why a run failed.
#[derive(Debug, thiserror::Error)]
pub enum RunError {
    /// The tensors of a new batch size could not be made.
    #[error("cannot prepare a run on {rows} patches")]
    Prepare {
        /// The batch size.
        rows: usize,
        /// ONNX Runtime's error.
        #[source]
        source: ort::Error,
    },
    /// An input tensor could not be written.
    #[error("cannot write input `{name}`")]
    Input {
        /// The input.
        name: &'static str,
        /// ONNX Runtime's error.
        #[source]
        source: ort::Error,
    },
    /// ONNX Runtime failed the run.
    #[error("ONNX Runtime failed the run")]
    Session(#[source] ort::Error),
    /// A selected output did not come back.
    #[error("output `{name}` missing from the run")]
    MissingOutput {
        /// The output.
        name: &'static str,
    },
    /// An output could not be read as float32.
    #[error("cannot read output `{name}`")]
    Output {
        /// The output.
        name: &'static str,
        /// ONNX Runtime's error.
        #[source]
        source: ort::Error,
    },
    /// A tensor and its buffer rows differ in size.
    #[error(transparent)]
    Size(#[from] SizeMismatch),
    /// The OpenVINO runtime failed (the direct provider).
    #[error(transparent)]
    OpenVino(Box<OpenVinoError>),
    /// The thread of a split session panicked.
    #[error("an inference thread panicked")]
    Panicked,
}

/// A run of one session on a fixed number of patches, prepared once.
struct PreparedRun {
    /// `[rows, …]` inputs in the session's order, always owned values, filled from the
    /// engine's buffers before each run.
    inputs: Vec<SessionInputValue<'static>>,
    /// Run options whose selected outputs are preallocated tensors of `rows` rows, one per
    /// output entry.
    options: RunOptions<HasSelectedOutputs>,
}

/// `rows` rows of `entry`'s per-row shape.
fn shape<K: Kind>(rows: usize, entry: &Entry<K>) -> Shape {
    Shape::new(std::iter::once(rows).chain(entry.shape.iter().copied()).map(|d| d as i64))
}

impl PreparedRun {
    /// Tensors for a run on `rows` patches, allocated by ONNX Runtime's CPU allocator;
    /// `bound[p]` is the table entry of the session's input `p`.
    fn new(rows: usize, io: &IoTable, bound: &[usize]) -> ort::Result<Self> {
        let allocator = Allocator::default();
        let inputs = bound
            .iter()
            .map(|&entry| {
                let entry = &io.inputs[entry];
                DynTensor::new(&allocator, entry.element.ort(), shape(rows, entry)).map(SessionInputValue::from)
            })
            .collect::<ort::Result<_>>()?;
        let mut selector = OutputSelector::no_default();
        for entry in &io.outputs {
            let tensor = Tensor::<f32>::new(&allocator, shape(rows, entry))?;
            selector = selector.with(entry.name()).preallocate(entry.name(), tensor);
        }
        Ok(PreparedRun { inputs, options: RunOptions::new()?.with_outputs(selector) })
    }
}

/// The tensor of a prepared input.
fn owned<'a>(input: &'a mut SessionInputValue<'static>) -> &'a mut DynValue {
    match input {
        SessionInputValue::Owned(value) => value,
        _ => unreachable!("a prepared run holds its inputs owned"),
    }
}

/// Copies `rows` into input tensor `value` of `name`.
fn fill(value: &mut DynValue, rows: Rows<'_>, name: &'static str) -> Result<(), RunError> {
    let input = |source| RunError::Input { name, source };
    match rows {
        Rows::U8(src) => Ok(copy_checked(value.try_extract_tensor_mut::<u8>().map_err(input)?.1, src, name)?),
        Rows::F32(src) => Ok(copy_checked(value.try_extract_tensor_mut::<f32>().map_err(input)?.1, src, name)?),
    }
}

/// What runs one share of a batch.
pub enum SessionSlot {
    /// An ONNX Runtime session.
    Ort(OrtSlot),
    /// The OpenVINO runtime, driven directly.
    OpenVino(OpenVinoSlot),
}

impl SessionSlot {
    /// Runs `share`'s input rows and copies the outputs into `share`'s output rows.
    pub fn run(&mut self, share: Share<'_>) -> Result<(), RunError> {
        match self {
            Self::Ort(slot) => slot.run(share),
            Self::OpenVino(slot) => slot.run(share).map_err(|e| RunError::OpenVino(Box::new(e))),
        }
    }
}

/// An ONNX Runtime session and its prepared runs, by number of patches (index = rows - 1).
pub struct OrtSlot {
    session: Session,
    io: IoTable,
    /// For each of the session's inputs, in its order, the table entry bound to it.
    bound: Vec<usize>,
    runs: Vec<Option<PreparedRun>>,
}

impl OrtSlot {
    /// A session with no run prepared yet, its inputs bound by name to the entries of `io`.
    pub fn new(session: Session, io: &IoTable, contract: u32) -> Result<Self, IoTableError> {
        let bound = io.bind(session.inputs().iter().map(|i| i.name()), contract)?;
        Ok(OrtSlot { session, io: io.clone(), bound, runs: Vec::new() })
    }

    /// Runs the session on `share`'s input rows and copies its outputs into `share`'s
    /// output rows.
    pub fn run(&mut self, share: Share<'_>) -> Result<(), RunError> {
        let rows = share.rows;
        if rows == 0 {
            return Ok(());
        }
        let (io, bound) = (&self.io, &self.bound);
        let prepared = prepared_for(&mut self.runs, rows, || {
            PreparedRun::new(rows, io, bound).map_err(|source| RunError::Prepare { rows, source })
        })?;
        for (input, &entry) in prepared.inputs.iter_mut().zip(&self.bound) {
            fill(owned(input), share.inputs[entry], self.io.inputs[entry].name())?;
        }
        let outputs =
            self.session.run_with_options(prepared.inputs.as_slice(), &prepared.options).map_err(RunError::Session)?;
        for (entry, dest) in self.io.outputs.iter().zip(share.outputs) {
            let name = entry.name();
            let value = outputs.get(name).ok_or(RunError::MissingOutput { name })?;
            let (_, data) = value.try_extract_tensor::<f32>().map_err(|source| RunError::Output { name, source })?;
            copy_checked(dest, data, name)?;
        }
        Ok(())
    }
}
