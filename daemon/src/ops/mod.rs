//! Running the process: signals ([`lifecycle`]), logging ([`logging`]), counters and
//! stage latencies ([`stats_book`], [`latency`]).

pub mod latency;
pub mod lifecycle;
pub mod logging;
pub mod stats_book;
