//! The model contract fixtures, derived without Python from the shipped contract-3 model
//! (`models/terraspec-rsnet-cell.onnx`, model v3): the valid
//! v3 model itself, a v2 and a v1 model cut from it, the model with an output the contract does not
//! know, and one single-fault variant per contract rule (the same files `terraspec-train make-contract-fixtures` exports from a fresh network,
//! docs/model-contract.md). Each variant is an edit of the decoded model
//! ([`terraspec_core::onnx_proto`]) that breaks exactly one rule.
//!
//! The files are written once per shipped model, into `target/contract-fixtures/<id>/`,
//! each through a temporary name and a rename, so test threads and test binaries running
//! side by side may all ask for them.

use std::path::{Path, PathBuf};

use prost::Message;
use serde_json::Value;
use terraspec_core::metadata_keys as keys;
use terraspec_core::onnx_proto::attribute_proto::AttributeType;
use terraspec_core::onnx_proto::tensor_proto::DataType;
use terraspec_core::onnx_proto::type_proto::Value as TypeValue;
use terraspec_core::onnx_proto::{
    AttributeProto, ModelProto, NodeProto, StringStringEntryProto, TensorProto, ValueInfoProto,
};

/// Bumped when a recipe changes, so stale derived files are never reused.
const RECIPES_VERSION: u32 = 3;

/// The model input with the RGB patches, and the v2 context input.
const RGB: &str = "rgb";
const CONTEXT: &str = "context";

/// Keys a contract-1 model does not carry.
const V2_KEYS: [&str; 6] = [
    keys::CONTEXT_FIELDS,
    keys::CONTEXT_REFERENCE_EXPOSURE,
    keys::CONDITIONS,
    keys::FRICTION_PRIOR,
    keys::RESIDUAL_COVARIANCE,
    keys::NOVELTY,
];

/// Keys a contract-2 model does not carry.
const V3_KEYS: [&str; 2] = [keys::EMBEDDING, keys::CALIBRATION];

/// The contract's embedding output (required from contract 3).
const EMBEDDING: &str = "embedding";

/// The folder of fixtures derived from `shipped` (written on first use), with the novelty
/// reference `reference` (made by the Python reference implementation for `shipped`)
/// beside them as `novelty-reference.json`.
pub fn derived(shipped: &Path, reference: &Path, target: &Path) -> PathBuf {
    let bytes = std::fs::read(shipped).unwrap_or_else(|e| panic!("{}: {e}", shipped.display()));
    let id = crc32fast::hash(&bytes) ^ RECIPES_VERSION;
    let dir = target.join(format!("{id:08x}"));
    // One writer per process (temporary names carry the process id); processes rename.
    static WRITING: std::sync::Mutex<()> = std::sync::Mutex::new(());
    let _one = WRITING.lock().unwrap_or_else(|poisoned| poisoned.into_inner());
    if dir.join("complete").is_file() {
        return dir;
    }
    std::fs::create_dir_all(&dir).unwrap_or_else(|e| panic!("{}: {e}", dir.display()));
    let valid = ModelProto::decode(bytes.as_slice()).expect("the shipped model is an ONNX model");
    write(&dir, "valid.onnx", &bytes);
    write(&dir, "truncated.onnx", &bytes[..bytes.len() / 2]);
    for (name, model) in variants(&valid) {
        write(&dir, name, &model.encode_to_vec());
    }
    let reference = std::fs::read(reference).unwrap_or_else(|e| panic!("{}: {e}", reference.display()));
    write(&dir, "novelty-reference.json", &reference);
    write(&dir, "complete", b"");
    dir
}

/// Writes `bytes` to `dir/name` through a temporary file and a rename.
fn write(dir: &Path, name: &str, bytes: &[u8]) {
    let temp = dir.join(format!(".{name}.{}", std::process::id()));
    std::fs::write(&temp, bytes).unwrap_or_else(|e| panic!("{}: {e}", temp.display()));
    std::fs::rename(&temp, dir.join(name)).unwrap_or_else(|e| panic!("{}: {e}", dir.display()));
}

/// Every derived model, by file name.
fn variants(valid: &ModelProto) -> Vec<(&'static str, ModelProto)> {
    let edit = |f: &dyn Fn(&mut ModelProto)| {
        let mut m = valid.clone();
        f(&mut m);
        m
    };
    let fields: Vec<Value> = serde_json::from_str(&meta(valid, keys::CONTEXT_FIELDS)).expect("context fields");
    let mut wider = fields.clone();
    wider.push("frame_log2_luma".into());
    let mut unknown = fields.clone();
    *unknown.last_mut().expect("a context field") = "sun_elevation".into();
    vec![
        ("valid-v2.onnx", edit(&contract_2)),
        ("valid-v1.onnx", edit(&contract_1)),
        ("extra-output.onnx", edit(&|m| add_output(m, "spectrum", "debug_features"))),
        ("wrong-input-name.onnx", edit(&|m| rename_value(m, RGB, "image"))),
        ("wrong-input-dtype.onnx", edit(&|m| set_input_type(m, RGB, DataType::Float))),
        ("missing-metadata.onnx", edit(&|m| remove_meta(m, keys::CLASSES))),
        ("bad-metadata.onnx", edit(&|m| edit_json(m, keys::WAVELENGTHS, pop))),
        ("wrong-output-shape.onnx", edit(&|m| pad_output(m, "spectrum", 3))),
        ("wrong-output-name.onnx", edit(&|m| rename_value(m, "class_logits", "logits"))),
        ("missing-output.onnx", edit(&|m| drop_output(m, "friction"))),
        ("wrong-context-width.onnx", edit(&|m| set_meta(m, keys::CONTEXT_FIELDS, &Value::from(wider.clone())))),
        ("unknown-context-field.onnx", edit(&|m| set_meta(m, keys::CONTEXT_FIELDS, &Value::from(unknown.clone())))),
        ("missing-condition-output.onnx", edit(&|m| drop_output(m, "condition_logits"))),
        ("missing-context-input.onnx", edit(&context_as_initializer)),
        ("bad-friction-prior.onnx", edit(&|m| edit_json(m, keys::FRICTION_PRIOR, |rows| each_row(rows, pop)))),
        ("bad-novelty.onnx", edit(&|m| edit_json(m, keys::NOVELTY, |n| remove_field(n, "quantiles")))),
        ("bad-covariance.onnx", edit(&|m| edit_json(m, keys::RESIDUAL_COVARIANCE, make_indefinite))),
        ("missing-embedding.onnx", edit(&|m| drop_output(m, EMBEDDING))),
        ("bad-embedding-width.onnx", edit(&|m| edit_json(m, keys::EMBEDDING, halve_width))),
        ("bad-calibration.onnx", edit(&|m| edit_json(m, keys::CALIBRATION, zero_class_temperature))),
    ]
}

/// `terraspec.embedding` stating half the output's width (its mean and scale cut to match).
fn halve_width(v: &mut Value) {
    let half = v["width"].as_u64().expect("an embedding width") / 2;
    v["width"] = half.into();
    for key in ["mean", "scale"] {
        v[key].as_array_mut().expect("a list").truncate(half as usize);
    }
}

fn zero_class_temperature(v: &mut Value) {
    v["class_temperature"] = 0.0.into();
}

/// Contract 2: the v3 model without its v3 metadata (its embedding stays, optional in v2).
fn contract_2(m: &mut ModelProto) {
    for key in V3_KEYS {
        remove_meta(m, key);
    }
    set_meta_text(m, keys::CONTRACT, "2");
}

fn meta(m: &ModelProto, key: &str) -> String {
    let entry = m.metadata_props.iter().find(|e| e.key() == key);
    entry.unwrap_or_else(|| panic!("the shipped model lacks `{key}`")).value().to_string()
}

/// Sets `key` to `value` as JSON.
fn set_meta(m: &mut ModelProto, key: &str, value: &Value) {
    set_meta_text(m, key, &value.to_string());
}

fn set_meta_text(m: &mut ModelProto, key: &str, text: &str) {
    remove_meta(m, key);
    m.metadata_props.push(StringStringEntryProto { key: Some(key.into()), value: Some(text.into()) });
}

fn remove_meta(m: &mut ModelProto, key: &str) {
    m.metadata_props.retain(|e| e.key() != key);
}

fn edit_json(m: &mut ModelProto, key: &str, change: fn(&mut Value)) {
    let mut value: Value = serde_json::from_str(&meta(m, key)).unwrap_or_else(|e| panic!("`{key}`: {e}"));
    change(&mut value);
    set_meta(m, key, &value);
}

fn pop(v: &mut Value) {
    v.as_array_mut().expect("an array").pop();
}

fn each_row(v: &mut Value, change: fn(&mut Value)) {
    v.as_array_mut().expect("rows").iter_mut().for_each(change);
}

fn remove_field(v: &mut Value, field: &str) {
    v.as_object_mut().expect("an object").remove(field);
}

/// Symmetric with a positive diagonal, yet indefinite: bands 0 and 1 "correlate" by 5.
fn make_indefinite(cov: &mut Value) {
    let at = |cov: &Value, i: usize, j: usize| cov[i][j].as_f64().expect("a number");
    let c = 5.0 * (at(cov, 0, 0) * at(cov, 1, 1)).sqrt();
    cov[0][1] = c.into();
    cov[1][0] = c.into();
}

fn graph(m: &mut ModelProto) -> &mut terraspec_core::onnx_proto::GraphProto {
    m.graph.as_mut().expect("the shipped model has a graph")
}

/// Renames graph value `from` to `to` wherever it is produced or consumed.
fn rename_value(m: &mut ModelProto, from: &str, to: &str) {
    let g = graph(m);
    let rename = |names: &mut Vec<String>| names.iter_mut().filter(|n| *n == from).for_each(|n| *n = to.into());
    for node in &mut g.node {
        rename(&mut node.input);
        rename(&mut node.output);
    }
    for v in g.input.iter_mut().chain(g.output.iter_mut()).filter(|v| v.name() == from) {
        v.name = Some(to.into());
    }
}

fn value_info<'a>(values: &'a mut [ValueInfoProto], name: &str) -> &'a mut ValueInfoProto {
    values.iter_mut().find(|v| v.name() == name).unwrap_or_else(|| panic!("no graph value `{name}`"))
}

fn set_input_type(m: &mut ModelProto, name: &str, elem: DataType) {
    let input = value_info(&mut graph(m).input, name);
    match input.r#type.as_mut().and_then(|t| t.value.as_mut()) {
        Some(TypeValue::TensorType(t)) => t.elem_type = Some(elem as i32),
        _ => panic!("input `{name}` is not a tensor"),
    }
}

fn drop_output(m: &mut ModelProto, name: &str) {
    graph(m).output.retain(|o| o.name() != name);
}

fn int64s(name: &str, values: &[i64]) -> TensorProto {
    TensorProto {
        name: Some(name.into()),
        dims: vec![values.len() as i64],
        data_type: Some(DataType::Int64 as i32),
        int64_data: values.to_vec(),
        ..TensorProto::default()
    }
}

fn node(op: &str, inputs: &[&str], output: &str, attribute: Vec<AttributeProto>) -> NodeProto {
    NodeProto {
        name: Some(format!("fixture_{output}")),
        op_type: Some(op.into()),
        input: inputs.iter().map(|s| s.to_string()).collect(),
        output: vec![output.into()],
        attribute,
        ..NodeProto::default()
    }
}

/// The network really outputs `extra` more columns of `name` than its metadata declares,
/// and says so in its output's shape.
fn pad_output(m: &mut ModelProto, name: &str, extra: i64) {
    let inner = format!("{name}_unpadded");
    rename_value(m, name, &inner);
    let g = graph(m);
    let out = value_info(&mut g.output, &inner);
    out.name = Some(name.into());
    *row_width(out) += extra;
    g.initializer.push(int64s("fixture_pads", &[0, 0, 0, extra]));
    g.node.push(node("Pad", &[&inner, "fixture_pads"], name, Vec::new()));
}

/// A further output `extra`, the negated `of` (same shape): a debugging head the contract
/// does not know.
fn add_output(m: &mut ModelProto, of: &str, extra: &str) {
    let g = graph(m);
    let mut out = value_info(&mut g.output, of).clone();
    out.name = Some(extra.into());
    g.output.push(out);
    g.node.push(node("Neg", &[of], extra, Vec::new()));
}

/// The declared width (second dimension) of a `[N, width]` graph value.
fn row_width(v: &mut ValueInfoProto) -> &mut i64 {
    use terraspec_core::onnx_proto::tensor_shape_proto::dimension::Value as Dim;
    let name = v.name().to_string();
    match v.r#type.as_mut().and_then(|t| t.value.as_mut()) {
        Some(TypeValue::TensorType(t)) => {
            match t.shape.as_mut().and_then(|s| s.dim.get_mut(1)).and_then(|d| d.value.as_mut()) {
                Some(Dim::DimValue(k)) => k,
                _ => panic!("`{name}`'s width is not fixed"),
            }
        }
        _ => panic!("`{name}` is not a tensor"),
    }
}

/// The context input replaced by a constant zero row, as a model that forgot it would be.
fn context_as_initializer(m: &mut ModelProto) {
    let g = graph(m);
    let width = context_width(&mut g.input);
    g.input.retain(|i| i.name() != CONTEXT);
    g.initializer.push(TensorProto {
        name: Some(CONTEXT.into()),
        dims: vec![1, width],
        data_type: Some(DataType::Float as i32),
        float_data: vec![0.0; width as usize],
        ..TensorProto::default()
    });
}

fn context_width(inputs: &mut [ValueInfoProto]) -> i64 {
    *row_width(value_info(inputs, CONTEXT))
}

/// Contract 1: `rgb` in (the context fed as zeros [N, K] built from the batch size), no
/// condition output, and only v1 metadata.
fn contract_1(m: &mut ModelProto) {
    let g = graph(m);
    let width = context_width(&mut g.input);
    g.input.retain(|i| i.name() != CONTEXT);
    g.output.retain(|o| o.name() != "condition_logits" && o.name() != EMBEDDING);
    g.initializer.extend([int64s("fixture_zero", &[0]), int64s("fixture_one", &[1]), int64s("fixture_k", &[width])]);
    let zero = TensorProto {
        dims: vec![1],
        data_type: Some(DataType::Float as i32),
        float_data: vec![0.0],
        ..TensorProto::default()
    };
    let value = AttributeProto {
        name: Some("value".into()),
        r#type: Some(AttributeType::Tensor as i32),
        t: Some(zero),
        ..AttributeProto::default()
    };
    let axis = AttributeProto {
        name: Some("axis".into()),
        r#type: Some(AttributeType::Int as i32),
        i: Some(0),
        ..AttributeProto::default()
    };
    let feed = [
        node("Shape", &[RGB], "fixture_rgb_shape", Vec::new()),
        node("Slice", &["fixture_rgb_shape", "fixture_zero", "fixture_one"], "fixture_n", Vec::new()),
        node("Concat", &["fixture_n", "fixture_k"], "fixture_context_shape", vec![axis]),
        node("ConstantOfShape", &["fixture_context_shape"], CONTEXT, vec![value]),
    ];
    g.node.splice(0..0, feed);
    for key in V2_KEYS.iter().chain(&V3_KEYS) {
        remove_meta(m, key);
    }
    set_meta_text(m, keys::CONTRACT, "1");
}
