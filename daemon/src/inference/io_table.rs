//! The model's inputs and outputs as a named table (docs/model-contract.md, "Graph"), as
//! [`crate::inference::context`] is for the context fields.
//!
//! [`INPUTS`] and [`OUTPUTS`] are the contract: every tensor it knows, with its element
//! type, its shape per row (one row per patch), the contract version it appeared in and
//! whether a model must have it (`models/model-io.json` is the same table, checked against
//! this one here and against `terraspec_train.contract` in Python). [`IoTable`] is one
//! model's: the tensors it has, built at load from the session's own input and output
//! lists and the sizes its metadata declares.
//!
//! A missing required tensor, a tensor of another element type or width, and an input the
//! contract does not know (the daemon could not feed it) fail the model at load. An output
//! the contract does not know is left out of the table, so no run fetches it, and named in
//! [`IoTable::ignored`].

use std::fmt;

use ort::value::{TensorElementType, ValueType};

/// Element type of a tensor.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Element {
    /// `uint8`.
    U8,
    /// `float32`.
    F32,
}

impl Element {
    /// Its ONNX name.
    pub fn name(self) -> &'static str {
        match self {
            Element::U8 => "uint8",
            Element::F32 => "float32",
        }
    }

    /// ONNX Runtime's element type.
    pub fn ort(self) -> TensorElementType {
        match self {
            Element::U8 => TensorElementType::Uint8,
            Element::F32 => TensorElementType::Float32,
        }
    }
}

impl fmt::Display for Element {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

/// The shape of one row of a tensor, as the contract writes it.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Row {
    /// `[H, W, 3]`: an RGB patch of `terraspec.input_hw`.
    Patch,
    /// `[K]`: one value per entry of `terraspec.context_fields`.
    Context,
    /// `[B]`: one value per band of `terraspec.wavelengths_nm`.
    Bands,
    /// `[C]`: one value per class of `terraspec.classes`.
    Classes,
    /// `[M]`: one value per condition of `terraspec.conditions`.
    Conditions,
    /// `[2]`: friction mean and log-variance.
    Pair,
    /// `[D]`: a fixed width: `terraspec.embedding`'s (contract 3), else the graph's own.
    Graph,
}

impl Row {
    /// The shape as the contract writes it (`models/model-io.json`'s `row`).
    #[cfg(test)]
    fn symbol(self) -> &'static str {
        match self {
            Row::Patch => "[H, W, 3]",
            Row::Context => "[K]",
            Row::Bands => "[B]",
            Row::Classes => "[C]",
            Row::Conditions => "[M]",
            Row::Pair => "[2]",
            Row::Graph => "[D]",
        }
    }

    /// Where the expected width comes from, for error messages.
    fn origin(self) -> &'static str {
        match self {
            Row::Patch => "`terraspec.input_hw` and 3 channels",
            Row::Context => "K, the number of `terraspec.context_fields`",
            Row::Bands => "B, the number of `terraspec.wavelengths_nm`",
            Row::Classes => "C, the number of `terraspec.classes`",
            Row::Conditions => "M, the number of `terraspec.conditions`",
            Row::Pair => "friction mean and log-variance",
            Row::Graph => "D, the width `terraspec.embedding` states",
        }
    }

    /// The row's dimensions for a model declaring `sizes`; `None` for [`Row::Graph`] where
    /// the metadata states no width (contracts 1 and 2).
    fn dims(self, sizes: &Declared) -> Option<Vec<usize>> {
        let [h, w] = sizes.input_hw;
        match self {
            Row::Patch => Some(vec![h, w, 3]),
            Row::Context => Some(vec![sizes.context]),
            Row::Bands => Some(vec![sizes.bands]),
            Row::Classes => Some(vec![sizes.classes]),
            Row::Conditions => Some(vec![sizes.conditions]),
            Row::Pair => Some(vec![2]),
            Row::Graph => sizes.embedding.map(|d| vec![d]),
        }
    }
}

/// What the contract says of one tensor.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Spec<K> {
    /// Which tensor.
    pub kind: K,
    /// Its name in the graph.
    pub name: &'static str,
    /// Its element type.
    pub element: Element,
    /// Its shape per row.
    pub row: Row,
    /// The first contract version that has it.
    pub since: u32,
    /// The first contract version whose models must have it (`None`: none must).
    pub required_since: Option<u32>,
}

impl<K> Spec<K> {
    /// Whether a model of `contract` must have it.
    pub fn required_in(&self, contract: u32) -> bool {
        self.required_since.is_some_and(|v| v <= contract)
    }
}

/// A tensor the model takes.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Input {
    /// `rgb`: the patches, raw 8-bit RGB.
    Rgb,
    /// `context`: the per-patch exposure context (contract 2).
    Context,
}

/// A tensor the model gives.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Output {
    /// `spectrum`: reflectance per band.
    Spectrum,
    /// `class_logits`: unnormalised class scores.
    ClassLogits,
    /// `condition_logits`: unnormalised surface-condition scores (contract 2).
    ConditionLogits,
    /// `friction`: mean and log-variance of the friction coefficient.
    Friction,
    /// `embedding`: a feature vector of the patch (optional in contract 2, required from 3).
    Embedding,
}

/// The contract's inputs, in [`Input`] order.
pub const INPUTS: [Spec<Input>; 2] = [
    Spec { kind: Input::Rgb, name: "rgb", element: Element::U8, row: Row::Patch, since: 1, required_since: Some(1) },
    Spec { kind: Input::Context, name: "context", element: Element::F32, row: Row::Context, since: 2, required_since: Some(2) },
];

/// The contract's outputs, in [`Output`] order (the order `terraspec-train` exports them).
pub const OUTPUTS: [Spec<Output>; 5] = [
    Spec { kind: Output::Spectrum, name: "spectrum", element: Element::F32, row: Row::Bands, since: 1, required_since: Some(1) },
    Spec {
        kind: Output::ClassLogits,
        name: "class_logits",
        element: Element::F32,
        row: Row::Classes,
        since: 1,
        required_since: Some(1),
    },
    Spec {
        kind: Output::ConditionLogits,
        name: "condition_logits",
        element: Element::F32,
        row: Row::Conditions,
        since: 2,
        required_since: Some(2),
    },
    Spec { kind: Output::Friction, name: "friction", element: Element::F32, row: Row::Pair, since: 1, required_since: Some(1) },
    Spec {
        kind: Output::Embedding,
        name: "embedding",
        element: Element::F32,
        row: Row::Graph,
        since: 2,
        required_since: Some(3),
    },
];

/// A side of the table: [`Input`] or [`Output`].
pub trait Kind: Copy + Eq + fmt::Debug + 'static {
    /// "input" or "output".
    const SIDE: &'static str;
    /// The contract's tensors of this side.
    fn specs() -> &'static [Spec<Self>];
    /// What the contract says of this tensor.
    fn spec(self) -> &'static Spec<Self> {
        Self::specs().iter().find(|s| s.kind == self).expect("every kind has its spec")
    }
}

impl Kind for Input {
    const SIDE: &'static str = "input";
    fn specs() -> &'static [Spec<Input>] {
        &INPUTS
    }
}

impl Kind for Output {
    const SIDE: &'static str = "output";
    fn specs() -> &'static [Spec<Output>] {
        &OUTPUTS
    }
}

/// The sizes a model's metadata declares, which its tensors must match.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Declared {
    /// Contract version (1, 2 or 3).
    pub contract: u32,
    /// Embedding width D (contract 3's `terraspec.embedding`; `None` before it).
    pub embedding: Option<usize>,
    /// Patch height and width (px).
    pub input_hw: [usize; 2],
    /// Context columns (K).
    pub context: usize,
    /// Spectral bands (B).
    pub bands: usize,
    /// Classes (C).
    pub classes: usize,
    /// Surface conditions (M).
    pub conditions: usize,
}

/// One tensor the model has: an entry of its table.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Entry<K> {
    /// Which tensor.
    pub kind: K,
    /// Its shape per row (the graph's, checked against the metadata).
    pub shape: Vec<usize>,
    /// Its element type.
    pub element: Element,
    /// Whether the model's contract requires it.
    pub required: bool,
}

impl<K: Kind> Entry<K> {
    /// Its name in the graph.
    pub fn name(&self) -> &'static str {
        self.kind.spec().name
    }

    /// Values per row.
    pub fn width(&self) -> usize {
        self.shape.iter().product()
    }
}

/// A model's inputs and outputs, in contract order.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct IoTable {
    /// The inputs the model takes (all of them: an unknown one fails the model).
    pub inputs: Vec<Entry<Input>>,
    /// The outputs the daemon reads.
    pub outputs: Vec<Entry<Output>>,
    /// Outputs of the graph the contract does not know: never fetched.
    pub ignored: Vec<String>,
}

/// Why a model's inputs or outputs break its contract.
#[derive(Debug, thiserror::Error)]
pub enum IoTableError {
    /// A tensor the contract requires is not in the graph.
    #[error("{side} `{name}` is missing: contract {contract} requires it (the model's {side}s: {found:?})")]
    Missing {
        /// "input" or "output".
        side: &'static str,
        /// The missing tensor.
        name: &'static str,
        /// The model's contract version.
        contract: u32,
        /// What the graph has on that side.
        found: Vec<String>,
    },
    /// An input the contract does not know, which the daemon could not feed.
    #[error("input `{name}` is not in contract {contract}, so the daemon cannot feed it (its inputs: {known:?})")]
    UnknownInput {
        /// The graph's input.
        name: String,
        /// The model's contract version.
        contract: u32,
        /// The contract's inputs.
        known: Vec<&'static str>,
    },
    /// A tensor that is a sequence, a map or an optional.
    #[error("{side} `{name}` must be a tensor, found {found}")]
    NotATensor {
        /// "input" or "output".
        side: &'static str,
        /// The tensor.
        name: &'static str,
        /// What it is.
        found: String,
    },
    /// A tensor of another element type.
    #[error("{side} `{name}` must be {expected}, found {found:?}")]
    Element {
        /// "input" or "output".
        side: &'static str,
        /// The tensor.
        name: &'static str,
        /// The contract's type.
        expected: Element,
        /// The graph's.
        found: TensorElementType,
    },
    /// A tensor of another rank, without a dynamic batch, or with an unknown width.
    #[error("{side} `{name}` must have shape {expected}, found {found:?}")]
    Shape {
        /// "input" or "output".
        side: &'static str,
        /// The tensor.
        name: &'static str,
        /// The contract's shape.
        expected: String,
        /// The graph's (-1: dynamic).
        found: Vec<i64>,
    },
    /// A `[N, width]` tensor of another width than the metadata declares.
    #[error("{side} `{name}` has width {found}, expected {expected} ({origin})")]
    Width {
        /// "input" or "output".
        side: &'static str,
        /// The tensor.
        name: &'static str,
        /// The graph's width.
        found: i64,
        /// The metadata's.
        expected: usize,
        /// Which metadata says so.
        origin: &'static str,
    },
}

impl IoTable {
    /// Checks a graph's `inputs` and `outputs` (name and type, as the session lists them)
    /// against the contract of a model declaring `sizes`, and tables the tensors it has.
    pub fn build<'a>(
        inputs: impl IntoIterator<Item = (&'a str, &'a ValueType)>,
        outputs: impl IntoIterator<Item = (&'a str, &'a ValueType)>,
        sizes: &Declared,
    ) -> Result<IoTable, IoTableError> {
        let (inputs, unknown) = entries::<Input>(inputs.into_iter().collect(), sizes)?;
        if let Some(name) = unknown.into_iter().next() {
            return Err(unknown_input(name, sizes.contract));
        }
        let (outputs, ignored) = entries::<Output>(outputs.into_iter().collect(), sizes)?;
        Ok(IoTable { inputs, outputs, ignored })
    }

    /// For each of a session's `inputs` (names, in its order), the index of its entry.
    pub fn bind<'a>(&self, inputs: impl IntoIterator<Item = &'a str>, contract: u32) -> Result<Vec<usize>, IoTableError> {
        let entry = |name: &str| {
            self.inputs.iter().position(|e| e.name() == name).ok_or_else(|| unknown_input(name.into(), contract))
        };
        inputs.into_iter().map(entry).collect()
    }

    /// Where input `kind` sits in [`Self::inputs`], if the model has it.
    pub fn input_index(&self, kind: Input) -> Option<usize> {
        self.inputs.iter().position(|e| e.kind == kind)
    }

    /// Where output `kind` sits in [`Self::outputs`], if the model has it.
    pub fn output_index(&self, kind: Output) -> Option<usize> {
        self.outputs.iter().position(|e| e.kind == kind)
    }

    /// Values per row of output `kind` (0 when the model lacks it).
    pub fn output_width(&self, kind: Output) -> usize {
        self.outputs.iter().find(|e| e.kind == kind).map_or(0, Entry::width)
    }
}

fn unknown_input(name: String, contract: u32) -> IoTableError {
    let known = INPUTS.iter().filter(|s| s.since <= contract).map(|s| s.name).collect();
    IoTableError::UnknownInput { name, contract, known }
}

/// The entries of one side in contract order, and the names of the graph's tensors the
/// model's contract does not know.
fn entries<K: Kind>(
    found: Vec<(&str, &ValueType)>,
    sizes: &Declared,
) -> Result<(Vec<Entry<K>>, Vec<String>), IoTableError> {
    let specs = || K::specs().iter().filter(|s| s.since <= sizes.contract);
    let mut table = Vec::new();
    for spec in specs() {
        match found.iter().find(|(name, _)| *name == spec.name) {
            Some((_, ty)) => table.push(entry(spec, ty, sizes)?),
            None if spec.required_in(sizes.contract) => {
                let found = found.iter().map(|(name, _)| name.to_string()).collect();
                return Err(IoTableError::Missing { side: K::SIDE, name: spec.name, contract: sizes.contract, found });
            }
            None => {}
        }
    }
    let unknown = found.iter().filter(|(name, _)| !specs().any(|s| s.name == *name)).map(|(n, _)| n.to_string());
    Ok((table, unknown.collect()))
}

/// The entry of a tensor the contract knows, checked against it.
fn entry<K: Kind>(spec: &Spec<K>, ty: &ValueType, sizes: &Declared) -> Result<Entry<K>, IoTableError> {
    let (side, name) = (K::SIDE, spec.name);
    let ValueType::Tensor { ty, shape, .. } = ty else {
        return Err(IoTableError::NotATensor { side, name, found: format!("{ty:?}") });
    };
    if *ty != spec.element.ort() {
        return Err(IoTableError::Element { side, name, expected: spec.element, found: *ty });
    }
    let expected = spec.row.dims(sizes);
    let rank = expected.as_ref().map_or(1, Vec::len);
    // The daemon sets the batch of an input; an output's may be whatever the graph infers.
    let batch_dynamic = K::SIDE == "output" || shape.first() == Some(&-1);
    let wrong_shape = || {
        let row = match &expected {
            Some(dims) => dims.iter().map(usize::to_string).collect::<Vec<_>>().join(", "),
            None => "D".into(),
        };
        let fixed = if K::SIDE == "input" { " with N dynamic" } else { "" };
        let width = if expected.is_none() { " with D fixed" } else { "" };
        IoTableError::Shape { side, name, expected: format!("[N, {row}]{fixed}{width}"), found: shape.to_vec() }
    };
    if shape.len() != rank + 1 || !batch_dynamic {
        return Err(wrong_shape());
    }
    let row = &shape[1..];
    let dims = match expected {
        None if row.iter().all(|&d| d > 0) => row.iter().map(|&d| d as usize).collect(),
        None => return Err(wrong_shape()),
        Some(dims) if row.iter().zip(&dims).all(|(&r, &d)| r == d as i64) => dims,
        Some(dims) if rank == 1 => {
            return Err(IoTableError::Width { side, name, found: row[0], expected: dims[0], origin: spec.row.origin() })
        }
        Some(_) => return Err(wrong_shape()),
    };
    Ok(Entry { kind: spec.kind, shape: dims, element: spec.element, required: spec.required_in(sizes.contract) })
}

#[cfg(test)]
mod tests {
    use ort::value::{Shape, SymbolicDimensions};

    use super::*;

    const V2: Declared =
        Declared { contract: 2, embedding: None, input_hw: [48, 48], context: 4, bands: 61, classes: 8, conditions: 3 };

    fn tensor(ty: TensorElementType, dims: &[i64]) -> ValueType {
        let symbols = SymbolicDimensions::new(dims.iter().map(|_| String::new()));
        ValueType::Tensor { ty, shape: Shape::new(dims.iter().copied()), dimension_symbols: symbols }
    }

    fn f32s(width: i64) -> ValueType {
        tensor(TensorElementType::Float32, &[-1, width])
    }

    /// A graph's tensors, by name.
    type Tensors = Vec<(&'static str, ValueType)>;

    /// The inputs and outputs of the shipped model's graph, plus `extra` outputs.
    fn graph(extra: &[(&'static str, ValueType)]) -> (Tensors, Tensors) {
        let inputs = vec![("rgb", tensor(TensorElementType::Uint8, &[-1, 48, 48, 3])), ("context", f32s(4))];
        let mut outputs =
            vec![("spectrum", f32s(61)), ("class_logits", f32s(8)), ("condition_logits", f32s(3)), ("friction", f32s(2))];
        outputs.extend(extra.iter().cloned());
        (inputs, outputs)
    }

    fn build(
        inputs: &[(&'static str, ValueType)],
        outputs: &[(&'static str, ValueType)],
        sizes: &Declared,
    ) -> Result<IoTable, IoTableError> {
        IoTable::build(inputs.iter().map(|(n, t)| (*n, t)), outputs.iter().map(|(n, t)| (*n, t)), sizes)
    }

    #[test]
    fn the_shipped_graph_gives_every_tensor_its_width() {
        let (inputs, outputs) = graph(&[]);
        let table = build(&inputs, &outputs, &V2).unwrap();
        let names: Vec<_> = table.outputs.iter().map(|e| (e.name(), e.width())).collect();
        assert_eq!(names, [("spectrum", 61), ("class_logits", 8), ("condition_logits", 3), ("friction", 2)]);
        let rgb = &table.inputs[table.input_index(Input::Rgb).unwrap()];
        assert_eq!((rgb.shape.as_slice(), rgb.element), (&[48, 48, 3][..], Element::U8));
        assert_eq!(table.input_index(Input::Context).map(|i| table.inputs[i].width()), Some(4));
        assert!(table.ignored.is_empty() && table.outputs.iter().all(|e| e.required));
        assert_eq!((table.output_index(Output::Friction), table.output_width(Output::Embedding)), (Some(3), 0));
    }

    #[test]
    fn an_embedding_is_taken_at_the_graphs_width_and_an_unknown_output_is_ignored() {
        let (inputs, outputs) = graph(&[("debug_features", f32s(7)), ("embedding", f32s(16))]);
        let table = build(&inputs, &outputs, &V2).unwrap();
        let embedding = &table.outputs[table.output_index(Output::Embedding).unwrap()];
        assert_eq!((embedding.width(), embedding.required), (16, false));
        assert_eq!(table.ignored, ["debug_features"]);
        // An embedding of no fixed width cannot be buffered.
        let (inputs, outputs) = graph(&[("embedding", f32s(-1))]);
        let err = build(&inputs, &outputs, &V2).unwrap_err().to_string();
        assert!(err.contains("output `embedding` must have shape [N, D] with D fixed"), "{err}");
    }

    #[test]
    fn contract_3_requires_the_embedding_at_the_width_its_metadata_states() {
        let v3 = Declared { contract: 3, embedding: Some(64), ..V2 };
        let (inputs, outputs) = graph(&[("embedding", f32s(64))]);
        let table = build(&inputs, &outputs, &v3).unwrap();
        let embedding = &table.outputs[table.output_index(Output::Embedding).unwrap()];
        assert_eq!((embedding.width(), embedding.required), (64, true));
        let (inputs, outputs) = graph(&[("embedding", f32s(32))]);
        let err = build(&inputs, &outputs, &v3).unwrap_err().to_string();
        assert!(err.contains("embedding") && err.contains("32") && err.contains("terraspec.embedding"), "{err}");
        let (inputs, outputs) = graph(&[]);
        let err = build(&inputs, &outputs, &v3).unwrap_err().to_string();
        assert!(err.starts_with("output `embedding` is missing: contract 3 requires it"), "{err}");
    }

    #[test]
    fn a_missing_required_tensor_is_named_with_the_contract() {
        let (inputs, mut outputs) = graph(&[]);
        outputs.retain(|(n, _)| *n != "friction");
        let err = build(&inputs, &outputs, &V2).unwrap_err().to_string();
        assert!(err.starts_with("output `friction` is missing: contract 2 requires it"), "{err}");
        let err = build(&inputs[..1], &graph(&[]).1, &V2).unwrap_err().to_string();
        assert!(err.starts_with("input `context` is missing: contract 2 requires it"), "{err}");
    }

    #[test]
    fn a_renamed_output_is_missing_by_its_contract_name_with_the_graphs_names_listed() {
        let (inputs, mut outputs) = graph(&[]);
        outputs[1].0 = "logits";
        let err = build(&inputs, &outputs, &V2).unwrap_err();
        let IoTableError::Missing { side: "output", name: "class_logits", contract: 2, found } = &err else {
            panic!("{err}")
        };
        assert_eq!(found, &["spectrum", "logits", "condition_logits", "friction"]);
        let text = err.to_string();
        assert!(text.contains(r#"(the model's outputs: ["spectrum", "logits", "condition_logits", "friction"])"#), "{text}");
    }

    #[test]
    fn a_wrong_width_names_the_tensor_its_width_and_the_expected_one() {
        let (inputs, mut outputs) = graph(&[]);
        outputs[0].1 = f32s(64);
        let err = build(&inputs, &outputs, &V2).unwrap_err().to_string();
        assert!(err.starts_with("output `spectrum` has width 64, expected 61 (B, the number of"), "{err}");
        let err = build(&inputs, &graph(&[]).1, &Declared { context: 5, ..V2 }).unwrap_err().to_string();
        assert!(err.starts_with("input `context` has width 4, expected 5"), "{err}");
        let mut inputs = graph(&[]).0;
        inputs[0].1 = tensor(TensorElementType::Uint8, &[1, 48, 48, 3]);
        let err = build(&inputs, &graph(&[]).1, &V2).unwrap_err().to_string();
        assert!(err.contains("input `rgb` must have shape [N, 48, 48, 3] with N dynamic"), "{err}");
        inputs[0].1 = tensor(TensorElementType::Float32, &[-1, 48, 48, 3]);
        let err = build(&inputs, &graph(&[]).1, &V2).unwrap_err().to_string();
        assert!(err.starts_with("input `rgb` must be uint8"), "{err}");
    }

    #[test]
    fn contract_1_has_no_context_and_reads_no_condition_head() {
        let v1 = Declared { contract: 1, context: 0, conditions: 0, ..V2 };
        let (inputs, outputs) = graph(&[]);
        let table = build(&inputs[..1], &outputs, &v1).unwrap();
        assert_eq!(table.output_width(Output::ConditionLogits), 0);
        assert_eq!(table.ignored, ["condition_logits"]);
        let err = build(&inputs, &outputs, &v1).unwrap_err().to_string();
        assert!(err.starts_with("input `context` is not in contract 1"), "{err}");
    }

    #[test]
    fn the_table_is_the_shared_one() {
        let path = concat!(env!("CARGO_MANIFEST_DIR"), "/../models/model-io.json");
        let text = std::fs::read_to_string(path).expect("models/model-io.json");
        let shared: serde_json::Value = serde_json::from_str(&text).expect("JSON");
        fn rows<K: Kind>(specs: &[Spec<K>]) -> serde_json::Value {
            let row = |s: &Spec<K>| {
                serde_json::json!({"name": s.name, "element": s.element.name(), "row": s.row.symbol(),
                                   "since": s.since, "required_since": s.required_since})
            };
            specs.iter().map(row).collect()
        }
        let ours = serde_json::json!({"inputs": rows(&INPUTS), "outputs": rows(&OUTPUTS)});
        assert_eq!(ours, shared, "daemon/src/inference/io_table.rs and models/model-io.json differ");
    }
}
