//! One ONNX Runtime session with a prepared run per batch size it has been given: an input
//! tensor and output tensors owned by ONNX Runtime, bound to the run's options, so that
//! once a size has been seen a run creates no values and allocates nothing on the Rust
//! heap.

use ort::memory::Allocator;
use ort::session::{HasSelectedOutputs, OutputSelector, RunOptions, Session};
use ort::value::Tensor;

/// Names of the contract's outputs, in the order the engine's buffers hold them; the last
/// exists from contract 2 on.
const OUTPUTS: [&str; 4] = ["spectrum", "class_logits", "friction", "condition_logits"];

/// The model's input sizes and output widths.
#[derive(Debug, Clone, Copy)]
pub struct RunShape {
    /// Input height and width (px).
    pub hw: [usize; 2],
    /// Context columns (0: a contract-1 model without the `context` input).
    pub context: usize,
    /// Spectrum bands.
    pub bands: usize,
    /// Classes.
    pub classes: usize,
    /// Surface conditions (0: no condition head).
    pub conditions: usize,
}

impl RunShape {
    /// Output widths, in [`OUTPUTS`] order (0 for an output the model lacks).
    fn widths(&self) -> [usize; 4] {
        [self.bands, self.classes, 2, self.conditions]
    }
}

/// A run of one session on a fixed number of patches, prepared once.
struct PreparedRun {
    /// `[rows, H, W, 3]` input, filled from the engine's batch buffer before each run.
    input: Tensor<u8>,
    /// `[rows, K]` context input (contract 2).
    context: Option<Tensor<f32>>,
    /// Run options whose selected outputs are preallocated tensors of `rows` rows.
    options: RunOptions<HasSelectedOutputs>,
}

impl PreparedRun {
    /// Tensors for a run on `rows` patches, allocated by ONNX Runtime's CPU allocator.
    fn new(rows: usize, shape: RunShape) -> ort::Result<Self> {
        let allocator = Allocator::default();
        let [h, w] = shape.hw;
        let input = Tensor::<u8>::new(&allocator, [rows, h, w, 3])?;
        let context =
            if shape.context > 0 { Some(Tensor::<f32>::new(&allocator, [rows, shape.context])?) } else { None };
        let mut selector = OutputSelector::no_default();
        for (name, width) in OUTPUTS.into_iter().zip(shape.widths()).filter(|(_, w)| *w > 0) {
            selector = selector.with(name).preallocate(name, Tensor::<f32>::new(&allocator, [rows, width])?);
        }
        Ok(PreparedRun { input, context, options: RunOptions::new()?.with_outputs(selector) })
    }
}

/// A session and its prepared runs, by number of patches (index = rows - 1).
pub struct SessionSlot {
    session: Session,
    runs: Vec<Option<PreparedRun>>,
    /// The session lists `context` before `rgb` (inputs are passed by position, which
    /// allocates nothing).
    context_first: bool,
}

impl SessionSlot {
    /// A session with no run prepared yet.
    pub fn new(session: Session) -> Self {
        let context_first = session.inputs().first().is_some_and(|i| i.name() == "context");
        SessionSlot { session, runs: Vec::new(), context_first }
    }

    /// Runs the session on the patches in `input` (with their `context` rows for a
    /// contract-2 model) and copies its outputs (spectrum, class logits, friction,
    /// condition logits) into `out`.
    pub fn run(&mut self, input: &[u8], context: &[f32], shape: RunShape, out: [&mut [f32]; 4]) -> Result<(), String> {
        let [h, w] = shape.hw;
        let rows = input.len() / (h * w * 3);
        if rows == 0 {
            return Ok(());
        }
        if self.runs.len() < rows {
            self.runs.resize_with(rows, || None);
        }
        let prepared = match &mut self.runs[rows - 1] {
            Some(prepared) => prepared,
            empty => empty.insert(PreparedRun::new(rows, shape).map_err(|e| e.to_string())?),
        };
        prepared.input.extract_tensor_mut().1.copy_from_slice(input);
        let outputs = match &mut prepared.context {
            None => self.session.run_with_options(ort::inputs![&prepared.input], &prepared.options),
            Some(ctx) => {
                ctx.extract_tensor_mut().1.copy_from_slice(context);
                let inputs = if self.context_first {
                    ort::inputs![&*ctx, &prepared.input]
                } else {
                    ort::inputs![&prepared.input, &*ctx]
                };
                self.session.run_with_options(inputs, &prepared.options)
            }
        }
        .map_err(|e| e.to_string())?;
        for ((name, dest), _) in OUTPUTS.into_iter().zip(out).zip(shape.widths()).filter(|(_, w)| *w > 0) {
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
