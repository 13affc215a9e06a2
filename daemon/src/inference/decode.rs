//! The one decoder of the model's outputs: a patch's row of them turned into what the map
//! fuses — class and condition probabilities (the softmax of their logits), the friction
//! mean and log-variance, the spectrum, and the embedding when the model has one.

use terraspec_core::probs::{argmax, softmax_into};

use crate::inference::buffers::Predictions;
use crate::inference::io_table::{IoTable, Output};

/// One patch's outputs, decoded; borrowed from the run's buffers and the decoder's.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DecodedRow<'a> {
    /// Reflectance per band.
    pub spectrum: &'a [f32],
    /// Class probabilities, in `terraspec.classes` order.
    pub class_probs: &'a [f32],
    /// Surface-condition probabilities, in `terraspec.conditions` order; empty for a model
    /// without a condition head.
    pub condition_probs: &'a [f32],
    /// Predicted friction coefficient.
    pub friction_mean: f32,
    /// Log-variance of [`Self::friction_mean`].
    pub friction_log_var: f32,
    /// The patch's embedding; empty for a model without one.
    pub embedding: &'a [f32],
}

impl DecodedRow<'_> {
    /// The most probable class (the first of equals).
    pub fn class(&self) -> usize {
        argmax(self.class_probs).0
    }
}

/// Decodes rows into probability buffers of its own, sized once for the model.
#[derive(Debug, Clone, PartialEq)]
pub struct Decoder {
    class_probs: Vec<f32>,
    condition_probs: Vec<f32>,
}

impl Decoder {
    /// A decoder for a model of I/O table `io`.
    pub fn new(io: &IoTable) -> Decoder {
        Decoder {
            class_probs: vec![0.0; io.output_width(Output::ClassLogits)],
            condition_probs: vec![0.0; io.output_width(Output::ConditionLogits)],
        }
    }

    /// Patch `row` of `predictions`, decoded.
    pub fn decode<'a>(&'a mut self, predictions: &Predictions<'a>, row: usize) -> DecodedRow<'a> {
        softmax_into(predictions.row(Output::ClassLogits, row), &mut self.class_probs);
        softmax_into(predictions.row(Output::ConditionLogits, row), &mut self.condition_probs);
        let friction = predictions.row(Output::Friction, row);
        DecodedRow {
            spectrum: predictions.row(Output::Spectrum, row),
            class_probs: &self.class_probs,
            condition_probs: &self.condition_probs,
            friction_mean: friction[0],
            friction_log_var: friction[1],
            embedding: predictions.row(Output::Embedding, row),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::inference::buffers::Buffers;
    use crate::inference::io_table::{Element, Entry};

    /// A table of the given outputs and widths, with a buffer of two rows per output whose
    /// row `r` holds `values(output, r)`.
    fn run(outputs: &[(Output, usize)], values: impl Fn(Output, usize) -> Vec<f32>) -> (IoTable, Buffers) {
        let entry = |&(kind, width)| Entry { kind, shape: vec![width], element: Element::F32, required: true };
        let io = IoTable { inputs: Vec::new(), outputs: outputs.iter().map(entry).collect(), ignored: Vec::new() };
        let mut buffers = Buffers::new(&io, 2);
        for (r, share) in buffers.shares(2, 1).enumerate() {
            for (dest, (kind, _)) in share.outputs.into_iter().zip(outputs) {
                dest.copy_from_slice(&values(*kind, r));
            }
        }
        (io, buffers)
    }

    const SHIPPED: [(Output, usize); 4] =
        [(Output::Spectrum, 3), (Output::ClassLogits, 2), (Output::ConditionLogits, 3), (Output::Friction, 2)];

    fn shipped_values(kind: Output, r: usize) -> Vec<f32> {
        let r = r as f32;
        match kind {
            Output::Spectrum => vec![0.1 + r, 0.2 + r, 0.3 + r],
            Output::ClassLogits => vec![r, (3.0f32).ln() + r],
            Output::ConditionLogits => vec![0.0, 0.0, r],
            Output::Friction => vec![0.5 + r, -2.0 - r],
            Output::Embedding => vec![10.0 + r, 20.0 + r],
        }
    }

    #[test]
    fn a_row_decodes_to_probabilities_friction_and_its_spectrum() {
        let (io, buffers) = run(&SHIPPED, shipped_values);
        let mut decoder = Decoder::new(&io);
        let p = Predictions::new(&io, &buffers, 2);
        let row = decoder.decode(&p, 1);
        assert_eq!(row.spectrum, [1.1, 1.2, 1.3]);
        assert!((row.class_probs[0] - 0.25).abs() < 1e-6 && (row.class_probs[1] - 0.75).abs() < 1e-6, "{row:?}");
        let e = std::f32::consts::E;
        let want = [1.0 / (2.0 + e), 1.0 / (2.0 + e), e / (2.0 + e)];
        assert!(row.condition_probs.iter().zip(want).all(|(a, b)| (a - b).abs() < 1e-6), "{row:?}");
        assert_eq!((row.friction_mean, row.friction_log_var, row.class()), (1.5, -3.0, 1));
        assert!(row.embedding.is_empty());
        let row = decoder.decode(&p, 0);
        assert_eq!((row.spectrum[0], row.friction_mean), (0.1, 0.5), "row 0 is its own");
    }

    #[test]
    fn a_model_without_a_condition_head_decodes_none_and_an_embedding_comes_through() {
        let outputs = [(Output::Spectrum, 3), (Output::ClassLogits, 2), (Output::Friction, 2), (Output::Embedding, 2)];
        let (io, buffers) = run(&outputs, shipped_values);
        let mut decoder = Decoder::new(&io);
        let p = Predictions::new(&io, &buffers, 2);
        let row = decoder.decode(&p, 1);
        assert!(row.condition_probs.is_empty());
        assert_eq!((row.embedding, row.friction_mean), (&[11.0, 21.0][..], 1.5));
    }
}
