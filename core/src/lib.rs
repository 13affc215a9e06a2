//! terraspec-core: what both sides of the shared memory need beyond the wire types.
//!
//! - [`colour`]: sRGB pixels in linear light;
//! - [`config`]: the `terraspecd.toml` schema, parsed and validated into [`config::Config`]
//!   (the daemon runs on it; the synthetic camera and the demo read its camera and map);
//! - [`geometry`]: rigid transforms, the distorted pinhole camera and the ground;
//! - [`model_file`] and [`onnx_proto`]: the one ONNX reader, for a model file's metadata
//!   and graph without ONNX Runtime;
//! - [`metadata_keys`]: the model-metadata keys, one table with Python;
//! - [`error_chain`]: an error with every source beneath it, for log lines;
//! - [`probs`]: softmax and argmax of probability vectors;
//! - [`units`]: durations as people write them ("500ms", "2m").

pub mod colour;
pub mod config;
pub mod error_chain;
pub mod geometry;
pub mod metadata_keys;
pub mod model_file;
pub mod onnx_proto;
pub mod probs;
pub mod units;
