//! Running the process: signals ([`lifecycle`]), logging ([`logging`]), counters and
//! stage latencies ([`stats_book`], [`latency`]), the clock the loop reads ([`clock`]) and
//! its periodic jobs ([`periodic`]).

pub mod clock;
pub mod latency;
pub mod lifecycle;
pub mod logging;
pub mod periodic;
pub mod stats_book;
