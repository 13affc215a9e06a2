//! The engine's batch buffers, one per entry of the model's I/O table and `max_batch` rows
//! each; their split into [`Share`]s, the rows each session runs, in every buffer at once,
//! cut without allocating; and [`Predictions`], a run's outputs by name.

use crate::inference::io_table::{Element, IoTable, Output, INPUTS, OUTPUTS};

/// Most inputs a table holds (every input the contract knows).
pub const MAX_INPUTS: usize = INPUTS.len();
/// Most outputs a table holds (every output the contract knows).
pub const MAX_OUTPUTS: usize = OUTPUTS.len();

/// A tensor and the buffer rows it is copied to or from differ in size.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("`{name}`: {found} values where {expected} fit")]
pub struct SizeMismatch {
    /// The tensor.
    pub name: &'static str,
    /// Values offered.
    pub found: usize,
    /// Values the destination holds.
    pub expected: usize,
}

/// `dest.copy_from_slice(src)`, or the mismatch naming tensor `name` when their sizes differ.
pub fn copy_checked<T: Copy>(dest: &mut [T], src: &[T], name: &'static str) -> Result<(), SizeMismatch> {
    if dest.len() != src.len() {
        return Err(SizeMismatch { name, found: src.len(), expected: dest.len() });
    }
    dest.copy_from_slice(src);
    Ok(())
}

/// The entry for `rows` patches of a per-batch-size list (index = rows - 1), made by `make`
/// the first time that size is seen: how a slot keeps one prepared run per size.
pub fn prepared_for<T, E>(runs: &mut Vec<Option<T>>, rows: usize, make: impl FnOnce() -> Result<T, E>) -> Result<&mut T, E> {
    if runs.len() < rows {
        runs.resize_with(rows, || None);
    }
    match &mut runs[rows - 1] {
        Some(prepared) => Ok(prepared),
        empty => Ok(empty.insert(make()?)),
    }
}

/// The buffer of one input, of its entry's element type.
#[derive(Debug, Clone, PartialEq)]
pub enum InputBuffer {
    /// `uint8` values.
    U8(Vec<u8>),
    /// `float32` values.
    F32(Vec<f32>),
}

/// Rows of one input buffer.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Rows<'a> {
    /// `uint8` values.
    U8(&'a [u8]),
    /// `float32` values.
    F32(&'a [f32]),
}

impl Default for Rows<'_> {
    fn default() -> Self {
        Rows::U8(&[])
    }
}

impl<'a> Rows<'a> {
    /// The first `mid` values and the rest.
    fn split_at(self, mid: usize) -> (Rows<'a>, Rows<'a>) {
        match self {
            Rows::U8(v) => {
                let (a, b) = v.split_at(mid);
                (Rows::U8(a), Rows::U8(b))
            }
            Rows::F32(v) => {
                let (a, b) = v.split_at(mid);
                (Rows::F32(a), Rows::F32(b))
            }
        }
    }
}

/// One session's part of a batch: `rows` patches, with their rows of every input and
/// output buffer, in table order (entries past the table's length are empty).
#[derive(Debug)]
pub struct Share<'a> {
    /// Patches in this share.
    pub rows: usize,
    /// Input rows, by table entry.
    pub inputs: [Rows<'a>; MAX_INPUTS],
    /// Output rows, by table entry.
    pub outputs: [&'a mut [f32]; MAX_OUTPUTS],
}

/// One buffer per table entry.
#[derive(Debug, Clone, PartialEq)]
pub struct Buffers {
    inputs: Vec<InputBuffer>,
    outputs: Vec<Vec<f32>>,
    input_widths: [usize; MAX_INPUTS],
    output_widths: [usize; MAX_OUTPUTS],
}

impl Buffers {
    /// Zeroed buffers of `rows` rows for every entry of `io`.
    pub fn new(io: &IoTable, rows: usize) -> Buffers {
        let inputs = io
            .inputs
            .iter()
            .map(|e| match e.element {
                Element::U8 => InputBuffer::U8(vec![0; rows * e.width()]),
                Element::F32 => InputBuffer::F32(vec![0.0; rows * e.width()]),
            })
            .collect();
        let outputs = io.outputs.iter().map(|e| vec![0.0; rows * e.width()]).collect();
        let input_widths = std::array::from_fn(|i| io.inputs.get(i).map_or(0, |e| e.width()));
        let output_widths = std::array::from_fn(|i| io.outputs.get(i).map_or(0, |e| e.width()));
        Buffers { inputs, outputs, input_widths, output_widths }
    }

    /// The buffer of input entry `index`.
    pub fn input_mut(&mut self, index: usize) -> &mut InputBuffer {
        &mut self.inputs[index]
    }

    /// The buffer of output entry `index`.
    pub fn output(&self, index: usize) -> &[f32] {
        &self.outputs[index]
    }

    /// The first `n` rows of every buffer, in shares of `share` rows (the last one shorter).
    pub fn shares(&mut self, n: usize, share: usize) -> impl Iterator<Item = Share<'_>> {
        let mut inputs: [Rows<'_>; MAX_INPUTS] = Default::default();
        for ((rows, buffer), width) in inputs.iter_mut().zip(&self.inputs).zip(self.input_widths) {
            *rows = match buffer {
                InputBuffer::U8(v) => Rows::U8(&v[..n * width]),
                InputBuffer::F32(v) => Rows::F32(&v[..n * width]),
            };
        }
        let mut outputs: [&mut [f32]; MAX_OUTPUTS] = Default::default();
        for ((rows, buffer), width) in outputs.iter_mut().zip(&mut self.outputs).zip(self.output_widths) {
            *rows = &mut buffer[..n * width];
        }
        let (input_widths, output_widths) = (self.input_widths, self.output_widths);
        let mut left = n;
        std::iter::from_fn(move || {
            if left == 0 {
                return None;
            }
            let rows = share.min(left).max(1);
            left -= rows;
            let inputs = std::array::from_fn(|i| {
                let (head, tail) = inputs[i].split_at(rows * input_widths[i]);
                inputs[i] = tail;
                head
            });
            let outputs = std::array::from_fn(|i| {
                let (head, tail) = std::mem::take(&mut outputs[i]).split_at_mut(rows * output_widths[i]);
                outputs[i] = tail;
                head
            });
            Some(Share { rows, inputs, outputs })
        })
    }
}

/// Outputs of one run, borrowed from the engine's buffers; row `i` belongs to patch `i`.
#[derive(Debug, Clone, Copy)]
pub struct Predictions<'a> {
    io: &'a IoTable,
    buffers: &'a Buffers,
    rows: usize,
}

impl<'a> Predictions<'a> {
    /// The first `rows` rows of `buffers`, laid out as `io` says.
    pub fn new(io: &'a IoTable, buffers: &'a Buffers, rows: usize) -> Predictions<'a> {
        Predictions { io, buffers, rows }
    }

    /// `[rows, width]` values of `output`; empty when the model lacks it.
    pub fn output(&self, output: Output) -> &'a [f32] {
        let Some(index) = self.io.output_index(output) else { return &[] };
        &self.buffers.output(index)[..self.rows * self.io.outputs[index].width()]
    }

    /// Patch `row`'s values of `output`; empty when the model lacks it.
    pub fn row(&self, output: Output, row: usize) -> &'a [f32] {
        let width = self.io.output_width(output);
        self.output(output).get(row * width..(row + 1) * width).unwrap_or_default()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::inference::io_table::{Entry, Input, Output};

    fn table() -> IoTable {
        let entry = |kind, shape: Vec<usize>| Entry { kind, shape, element: Element::F32, required: true };
        IoTable {
            inputs: vec![
                Entry { kind: Input::Rgb, shape: vec![2, 2, 3], element: Element::U8, required: true },
                Entry { kind: Input::Context, shape: vec![1], element: Element::F32, required: true },
            ],
            outputs: vec![entry(Output::Spectrum, vec![3]), entry(Output::Friction, vec![2])],
            ignored: Vec::new(),
        }
    }

    #[test]
    fn shares_cover_the_first_n_rows_of_every_buffer_once() {
        let mut buffers = Buffers::new(&table(), 5);
        if let InputBuffer::F32(context) = buffers.input_mut(1) {
            context.iter_mut().enumerate().for_each(|(i, v)| *v = i as f32);
        }
        let mut seen = Vec::new();
        for (s, share) in buffers.shares(4, 3).enumerate() {
            assert!(matches!(share.inputs[0], Rows::U8(v) if v.len() == share.rows * 12));
            let Rows::F32(context) = share.inputs[1] else { panic!("context is f32") };
            seen.extend_from_slice(context);
            assert_eq!((share.outputs[0].len(), share.outputs[1].len()), (share.rows * 3, share.rows * 2));
            assert!(share.outputs[2..].iter().all(|o| o.is_empty()), "entries past the table are empty");
            share.outputs[1].fill(s as f32 + 1.0);
        }
        assert_eq!(seen, [0.0, 1.0, 2.0, 3.0], "rows 0..4, each once, in order");
        assert_eq!(buffers.output(1), [1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 2.0, 2.0, 0.0, 0.0], "3 rows, then 1, then none");
        let io = table();
        let p = Predictions::new(&io, &buffers, 4);
        assert_eq!((p.output(Output::Friction).len(), p.row(Output::Friction, 3)), (8, &[2.0, 2.0][..]));
        assert!(p.output(Output::Embedding).is_empty() && p.row(Output::ClassLogits, 0).is_empty());
    }
}
