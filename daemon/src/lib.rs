//! terraspecd: camera frames in over iceoryx2, a per-cell terrain map out.
//!
//! One module per pipeline stage; [`daemon::Daemon`] wires them into the run loop.
#![warn(missing_docs)]

pub mod config;
pub mod inference;
pub mod model;
pub mod providers;
pub mod runtime_library;
pub mod geometry;
pub mod window;
pub mod patch;
pub mod projection;
pub mod latency;
pub mod pose_buffer;
pub mod schedule;
pub mod terrain_map;
pub mod snapshot;
pub mod publish;
pub mod intake;
pub mod lifecycle;
pub mod logging;
pub mod query_server;
pub mod stats_book;
pub mod daemon;
pub mod fusion;
