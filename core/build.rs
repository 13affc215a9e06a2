//! Generates the ONNX protobuf types (`terraspec_core::onnx_proto`) from `proto/onnx.proto`.

fn main() {
    println!("cargo:rerun-if-changed=proto/onnx.proto");
    let schema = protox::compile(["proto/onnx.proto"], ["proto"]).expect("proto/onnx.proto compiles");
    prost_build::Config::new().compile_fds(schema).expect("prost generates the ONNX types");
}
