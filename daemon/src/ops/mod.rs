//! Running the process: signals ([`lifecycle`]), logging ([`logging`]), counters and
//! stage latencies ([`stats_book`], [`latency`]), the clock the loop reads ([`clock`]), its
//! periodic jobs ([`periodic`]) and the rate limit of repeated warnings ([`throttle`]).

pub mod clock;
pub mod latency;
pub mod lifecycle;
pub mod logging;
pub mod periodic;
pub mod stats_book;
pub mod throttle;
