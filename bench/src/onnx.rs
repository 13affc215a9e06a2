//! FLOPs of an ONNX model, counted from its graph.
//!
//! The graph is decoded with ONNX's prost-generated types ([`terraspec_core::onnx_proto`]):
//! nodes, initializer dims and input shapes. Shapes are propagated through the graph at batch 1 for the operators the
//! terraspec models use; an operator it does not know leaves its outputs unknown, which is
//! only an error when a Conv, Gemm or MatMul needs them.
//!
//! Convention: one multiply-add is 2 FLOPs; Conv counts `2 · Cout · Cin/group · kh · kw ·
//! Hout · Wout`, Gemm/MatMul `2 · M · K · N`. Bias adds, activations, normalisation and
//! pooling are left out (under 1 % of a convolutional net, and not FMA work).

use std::collections::HashMap;

use anyhow::{bail, Context, Result};
use prost::Message;
use terraspec_core::onnx_proto::tensor_shape_proto::dimension::Value as Dim;
use terraspec_core::onnx_proto::type_proto::Value as Type;
use terraspec_core::onnx_proto::{AttributeProto, ModelProto, NodeProto, ValueInfoProto};

/// Node helpers for the attributes the count reads.
trait Attributes {
    fn attr(&self, name: &str) -> Option<&AttributeProto>;

    fn int(&self, name: &str, default: i64) -> i64 {
        self.attr(name).map_or(default, |a| a.i())
    }

    fn ints(&self, name: &str) -> Option<&[i64]> {
        self.attr(name).map(|a| a.ints.as_slice())
    }
}

impl Attributes for NodeProto {
    fn attr(&self, name: &str) -> Option<&AttributeProto> {
        self.attribute.iter().find(|a| a.name() == name)
    }
}

/// A graph input's dims, a symbolic dim (the batch) read as 1.
fn input_dims(v: &ValueInfoProto) -> Vec<i64> {
    let shape = match v.r#type.as_ref().and_then(|t| t.value.as_ref()) {
        Some(Type::TensorType(t)) => t.shape.as_ref(),
        _ => None,
    };
    let dim = |d: &Option<Dim>| match d {
        Some(Dim::DimValue(v)) => *v,
        _ => 1,
    };
    shape.map_or_else(Vec::new, |s| s.dim.iter().map(|d| dim(&d.value)).collect())
}

/// FLOPs of one model run, by operator kind.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct FlopCount {
    /// FLOPs of all convolutions.
    pub conv: f64,
    /// FLOPs of all Gemm and MatMul nodes.
    pub dense: f64,
    /// Convolution nodes counted.
    pub conv_nodes: usize,
    /// Gemm and MatMul nodes counted.
    pub dense_nodes: usize,
}

impl FlopCount {
    /// All counted FLOPs.
    pub fn total(&self) -> f64 {
        self.conv + self.dense
    }
}

/// Counts the FLOPs of one sample (batch 1) of the ONNX model in `bytes`.
pub fn count_flops(bytes: &[u8]) -> Result<FlopCount> {
    let model = ModelProto::decode(bytes).context("not an ONNX model")?;
    let graph = model.graph.context("the file holds no ONNX graph (ModelProto.graph)")?;
    let mut shapes: HashMap<String, Vec<i64>> =
        graph.initializer.into_iter().map(|t| (t.name().to_string(), t.dims)).collect();
    for input in &graph.input {
        shapes.entry(input.name().to_string()).or_insert_with(|| input_dims(input));
    }
    let mut count = FlopCount::default();
    for n in &graph.node {
        let inputs: Vec<Option<&Vec<i64>>> = n.input.iter().map(|i| shapes.get(i)).collect();
        let output = infer(n, &inputs, &mut count).with_context(|| format!("node {:?} ({})", n.name(), n.op_type()))?;
        if let (Some(shape), Some(name)) = (output, n.output.first()) {
            shapes.insert(name.clone(), shape);
        }
    }
    Ok(count)
}

/// Shape of `n`'s first output from its input shapes, adding its FLOPs to `count`.
fn infer(n: &NodeProto, inputs: &[Option<&Vec<i64>>], count: &mut FlopCount) -> Result<Option<Vec<i64>>> {
    let input = |i: usize| inputs.get(i).copied().flatten();
    let need = |i: usize| input(i).with_context(|| format!("shape of input {i} ({:?}) unknown", n.input.get(i)));
    Ok(match n.op_type() {
        "Identity" | "Relu" | "Sigmoid" | "Clip" | "Cast" | "BatchNormalization" | "Softmax" | "LeakyRelu"
        | "Dropout" | "Tanh" | "Exp" | "Neg" | "Sqrt" => input(0).cloned(),
        "Add" | "Sub" | "Mul" | "Div" | "Pow" | "Max" | "Min" => match (input(0), input(1)) {
            (Some(a), Some(b)) => Some(broadcast(a, b)),
            (a, b) => a.or(b).cloned(),
        },
        "Constant" => n.attr("value").and_then(|a| a.t.as_ref()).map(|t| t.dims.clone()),
        "Transpose" => input(0).map(|s| {
            let perm: Vec<usize> = n
                .ints("perm")
                .map_or_else(|| (0..s.len()).rev().collect(), |p| p.iter().map(|&i| i as usize).collect());
            perm.iter().map(|&i| s[i]).collect()
        }),
        "Conv" => Some(conv(n, need(0)?, need(1)?, count)?),
        "MaxPool" | "AveragePool" => input(0).map(|s| pool(n, s)).transpose()?,
        "GlobalAveragePool" | "GlobalMaxPool" => input(0).map(|s| [&s[..2], &[1, 1][..]].concat()),
        "Concat" => concat(n, inputs),
        "Flatten" => input(0).map(|s| {
            let axis = n.int("axis", 1).rem_euclid(s.len().max(1) as i64) as usize;
            vec![s[..axis].iter().product(), s[axis..].iter().product()]
        }),
        "Gemm" => Some(gemm(n, need(0)?, need(1)?, count)?),
        "MatMul" => Some(matmul(need(0)?, need(1)?, count)?),
        "ReduceMean" | "ReduceSum" | "ReduceMax" => input(0).map(|s| reduce(n, s)),
        _ => None,
    })
}

/// Numpy broadcasting of two shapes.
fn broadcast(a: &[i64], b: &[i64]) -> Vec<i64> {
    let rank = a.len().max(b.len());
    let dim = |s: &[i64], i: usize| if i + s.len() >= rank { s[i + s.len() - rank] } else { 1 };
    (0..rank).map(|i| dim(a, i).max(dim(b, i))).collect()
}

/// Output side of a window op: `(size + pads - dilation·(k-1) - 1) / stride + 1`.
fn window_out(size: i64, k: i64, stride: i64, pad: i64, dilation: i64) -> i64 {
    (size + pad - dilation * (k - 1) - 1).div_euclid(stride.max(1)) + 1
}

fn conv(n: &NodeProto, x: &[i64], w: &[i64], count: &mut FlopCount) -> Result<Vec<i64>> {
    if x.len() != 4 || w.len() != 4 {
        bail!("only 2-D convolutions are counted (input {x:?}, weight {w:?})");
    }
    // The weight is [Cout, Cin / group, kh, kw], so grouped convolutions need no extra factor.
    let (strides, dilations) = (n.ints("strides").unwrap_or(&[1, 1]), n.ints("dilations").unwrap_or(&[1, 1]));
    let pads = n.ints("pads").unwrap_or(&[0, 0, 0, 0]);
    let pad = |i: usize| pads.get(i).copied().unwrap_or(0) + pads.get(i + 2).copied().unwrap_or(0);
    let oh = window_out(x[2], w[2], strides[0], pad(0), dilations[0]);
    let ow = window_out(x[3], w[3], strides[1], pad(1), dilations[1]);
    if n.attr("auto_pad").is_some() {
        bail!("auto_pad is not supported by the FLOP counter");
    }
    count.conv += 2.0 * (x[0] * w[0] * w[1] * w[2] * w[3] * oh * ow) as f64;
    count.conv_nodes += 1;
    Ok(vec![x[0], w[0], oh, ow])
}

fn pool(n: &NodeProto, x: &[i64]) -> Result<Vec<i64>> {
    let k = n.ints("kernel_shape").context("pool without kernel_shape")?;
    if x.len() != 4 || k.len() != 2 {
        bail!("only 2-D pooling is supported");
    }
    let strides = n.ints("strides").unwrap_or(&[1, 1]);
    let pads = n.ints("pads").unwrap_or(&[0, 0, 0, 0]);
    let pad = |i: usize| pads.get(i).copied().unwrap_or(0) + pads.get(i + 2).copied().unwrap_or(0);
    let ceil = n.int("ceil_mode", 0) != 0;
    let side = |i: usize| {
        let span = x[2 + i] + pad(i) - k[i];
        let s = strides.get(i).copied().unwrap_or(1).max(1);
        if ceil {
            (span + s - 1).div_euclid(s) + 1
        } else {
            span.div_euclid(s) + 1
        }
    };
    Ok(vec![x[0], x[1], side(0), side(1)])
}

fn concat(n: &NodeProto, inputs: &[Option<&Vec<i64>>]) -> Option<Vec<i64>> {
    let first = inputs.first().copied().flatten()?;
    let axis = n.int("axis", 0).rem_euclid(first.len() as i64) as usize;
    let mut out = first.clone();
    out[axis] = 0;
    for s in inputs {
        out[axis] += s.as_ref()?.get(axis)?;
    }
    Some(out)
}

fn gemm(n: &NodeProto, a: &[i64], b: &[i64], count: &mut FlopCount) -> Result<Vec<i64>> {
    if a.len() != 2 || b.len() != 2 {
        bail!("Gemm needs 2-D inputs, got {a:?} and {b:?}");
    }
    let (m, k) = if n.int("transA", 0) != 0 { (a[1], a[0]) } else { (a[0], a[1]) };
    let cols = if n.int("transB", 0) != 0 { b[0] } else { b[1] };
    count.dense += 2.0 * (m * k * cols) as f64;
    count.dense_nodes += 1;
    Ok(vec![m, cols])
}

fn matmul(a: &[i64], b: &[i64], count: &mut FlopCount) -> Result<Vec<i64>> {
    if a.len() < 2 || b.len() != 2 {
        bail!("MatMul is counted for [.., M, K] × [K, N] only, got {a:?} and {b:?}");
    }
    let rows: i64 = a[..a.len() - 1].iter().product();
    count.dense += 2.0 * (rows * a[a.len() - 1] * b[1]) as f64;
    count.dense_nodes += 1;
    Ok([&a[..a.len() - 1], &[b[1]][..]].concat())
}

fn reduce(n: &NodeProto, x: &[i64]) -> Vec<i64> {
    let all: Vec<i64> = (0..x.len() as i64).collect();
    let axes: Vec<usize> =
        n.ints("axes").unwrap_or(&all).iter().map(|&a| a.rem_euclid(x.len() as i64) as usize).collect();
    let keep = n.int("keepdims", 1) != 0;
    x.iter()
        .enumerate()
        .filter_map(|(i, &d)| match (axes.contains(&i), keep) {
            (true, true) => Some(1),
            (true, false) => None,
            (false, _) => Some(d),
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Protobuf encoders for building tiny models in tests.
    fn varint(mut v: u64, out: &mut Vec<u8>) {
        while v >= 0x80 {
            out.push((v as u8) | 0x80);
            v >>= 7;
        }
        out.push(v as u8);
    }
    fn bytes_field(field: u64, payload: &[u8], out: &mut Vec<u8>) {
        varint(field << 3 | 2, out);
        varint(payload.len() as u64, out);
        out.extend_from_slice(payload);
    }
    fn int_field(field: u64, v: i64, out: &mut Vec<u8>) {
        varint(field << 3, out);
        varint(v as u64, out);
    }
    fn packed(field: u64, values: &[i64], out: &mut Vec<u8>) {
        let mut p = Vec::new();
        values.iter().for_each(|&v| varint(v as u64, &mut p));
        bytes_field(field, &p, out);
    }
    fn tensor_proto(name: &str, dims: &[i64]) -> Vec<u8> {
        let mut t = Vec::new();
        packed(1, dims, &mut t);
        bytes_field(8, name.as_bytes(), &mut t);
        t
    }
    fn attr_ints(name: &str, values: &[i64]) -> Vec<u8> {
        let mut a = Vec::new();
        bytes_field(1, name.as_bytes(), &mut a);
        // Unpacked repeated ints, as onnx writes them.
        values.iter().for_each(|&v| int_field(8, v, &mut a));
        a
    }
    fn node_proto(op: &str, inputs: &[&str], output: &str, attrs: &[Vec<u8>]) -> Vec<u8> {
        let mut n = Vec::new();
        inputs.iter().for_each(|i| bytes_field(1, i.as_bytes(), &mut n));
        bytes_field(2, output.as_bytes(), &mut n);
        bytes_field(3, format!("{op}_0").as_bytes(), &mut n);
        bytes_field(4, op.as_bytes(), &mut n);
        attrs.iter().for_each(|a| bytes_field(5, a, &mut n));
        n
    }
    fn input_proto(name: &str, dims: &[Option<i64>]) -> Vec<u8> {
        let mut shape = Vec::new();
        for d in dims {
            let mut dim = Vec::new();
            match d {
                Some(v) => int_field(1, *v, &mut dim),
                None => bytes_field(2, b"N", &mut dim),
            }
            bytes_field(1, &dim, &mut shape);
        }
        let mut tensor_type = Vec::new();
        int_field(1, 1, &mut tensor_type);
        bytes_field(2, &shape, &mut tensor_type);
        let mut type_proto = Vec::new();
        bytes_field(1, &tensor_type, &mut type_proto);
        let mut v = Vec::new();
        bytes_field(1, name.as_bytes(), &mut v);
        bytes_field(2, &type_proto, &mut v);
        v
    }

    /// NHWC uint8 → transpose → conv 3×3 pad 1 (3→8) → max pool 2 → flatten → Gemm (→10).
    fn tiny_model() -> Vec<u8> {
        let mut g = Vec::new();
        bytes_field(11, &input_proto("rgb", &[None, Some(16), Some(16), Some(3)]), &mut g);
        bytes_field(5, &tensor_proto("w", &[8, 3, 3, 3]), &mut g);
        bytes_field(5, &tensor_proto("fc", &[10, 512]), &mut g);
        let nodes = [
            node_proto("Cast", &["rgb"], "f", &[]),
            node_proto("Transpose", &["f"], "x", &[attr_ints("perm", &[0, 3, 1, 2])]),
            node_proto(
                "Conv",
                &["x", "w"],
                "c",
                &[attr_ints("pads", &[1, 1, 1, 1]), attr_ints("kernel_shape", &[3, 3])],
            ),
            node_proto("Relu", &["c"], "r", &[]),
            node_proto("MaxPool", &["r"], "p", &[attr_ints("kernel_shape", &[2, 2]), attr_ints("strides", &[2, 2])]),
            node_proto("Flatten", &["p"], "flat", &[]),
            node_proto(
                "Gemm",
                &["flat", "fc"],
                "y",
                &[{
                    let mut a = Vec::new();
                    bytes_field(1, b"transB", &mut a);
                    int_field(3, 1, &mut a);
                    a
                }],
            ),
        ];
        nodes.iter().for_each(|n| bytes_field(1, n, &mut g));
        let mut model = Vec::new();
        int_field(1, 8, &mut model); // ir_version
        bytes_field(7, &g, &mut model);
        model
    }

    #[test]
    fn counts_conv_and_gemm_flops_of_a_tiny_model() {
        let count = count_flops(&tiny_model()).unwrap();
        // Conv: 2 · 8 · 3 · 3 · 3 · 16 · 16; Gemm: 2 · 512 · 10 (8 × 8 × 8 = 512 inputs).
        assert_eq!(count.conv, 2.0 * 8.0 * 27.0 * 256.0);
        assert_eq!(count.dense, 2.0 * 512.0 * 10.0);
        assert_eq!((count.conv_nodes, count.dense_nodes), (1, 1));
        assert_eq!(count.total(), count.conv + count.dense);
    }

    #[test]
    fn a_conv_with_an_unknown_input_is_an_error_naming_the_node() {
        let mut g = Vec::new();
        bytes_field(5, &tensor_proto("w", &[8, 3, 3, 3]), &mut g);
        bytes_field(1, &node_proto("Conv", &["nowhere", "w"], "c", &[]), &mut g);
        let mut model = Vec::new();
        bytes_field(7, &g, &mut model);
        let e = format!("{:#}", count_flops(&model).unwrap_err());
        assert!(e.contains("Conv_0") && e.contains("unknown"), "{e}");
    }

    #[test]
    fn the_shipped_models_count_as_before_the_prost_reader() {
        let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../models/terraspec-rsnet-cell-v2.onnx");
        let count = count_flops(&std::fs::read(&path).expect("model v2")).unwrap();
        // The hand-written protobuf walker this reader replaced counted 40 Conv nodes of
        // 0.1883 GFLOP and 16 Gemm/MatMul nodes of 0.0010 GFLOP in model v2: 0.18934 GFLOP
        // per patch.
        assert_eq!((count.conv_nodes, count.dense_nodes), (40, 16));
        assert!((count.total() / 1e9 - 0.18934).abs() < 5e-6, "{count:?}");
        // Model v3, the shipped one, adds one MatMul, its embedding's 160 → 64 projection
        // (2 · 160 · 64 FLOP).
        let path = path.with_file_name("terraspec-rsnet-cell.onnx");
        let v3 = count_flops(&std::fs::read(&path).expect("the shipped model")).unwrap();
        assert_eq!((v3.conv_nodes, v3.dense_nodes), (40, 17));
        assert!((v3.total() / 1e9 - (0.18934 + 20_480e-9)).abs() < 5e-6, "{v3:?}");
    }

    #[test]
    fn garbage_is_an_error_not_a_panic() {
        assert!(count_flops(&[0x3a, 0xff, 0xff]).is_err());
        assert!(count_flops(b"not a model").is_err());
    }

    #[test]
    fn shapes_broadcast_like_numpy() {
        assert_eq!(broadcast(&[1, 3, 48, 48], &[1, 3, 1, 1]), vec![1, 3, 48, 48]);
        assert_eq!(broadcast(&[5, 1], &[4]), vec![5, 4]);
    }
}
