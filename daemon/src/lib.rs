//! terraspecd: camera frames in over iceoryx2, a per-cell terrain map out.
//!
//! One module per pipeline stage; [`daemon::Daemon`] wires them into the run loop.
#![warn(missing_docs)]

pub mod alloc_count;
pub mod budget;
pub mod calibration;
pub mod config;
pub mod contact;
pub mod context;
pub mod daemon;
pub mod ep_plugin;
pub mod fusion;
pub mod geometry;
pub mod half_scale;
pub mod inference;
pub mod intake;
pub mod latency;
pub mod lifecycle;
pub mod logging;
pub mod model;
pub mod model_file;
pub mod novelty;
pub mod onnx_proto;
pub mod patch;
pub mod pose_buffer;
pub mod projection;
pub mod provider_check;
pub mod providers;
pub mod publish;
pub mod query_server;
pub mod runtime_library;
pub mod schedule;
pub mod session_slot;
pub mod session_worker;
pub mod snapshot;
pub mod spectral_noise;
pub mod stats_book;
pub mod terrain_map;
#[cfg(test)]
mod test_rng;
pub mod window;
