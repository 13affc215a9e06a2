//! terraspecd: camera frames in over iceoryx2, a per-cell terrain map out.
//!
//! The library's one entry point is [`Daemon`]: build it from a validated [`Config`] and a
//! [`Clock`] ([`Daemon::build`]; [`HostClock`] in production, [`ManualClock`] in tests),
//! then [`Daemon::run`] it until [`Signals`] asks it to stop, or step it one
//! [`Daemon::cycle`] at a time. `terraspecd` (the binary) and `terraspec demo` use
//! nothing else.
//!
//! The pipeline stages live in folders that follow the data (`docs/architecture.md`):
//! `intake` (frames and poses), `patches` (visible cells, scheduling, warping), `inference`
//! (ONNX Runtime and the model contract), `output` (publishing, queries, snapshots) and
//! `ops` (signals, logging, counters); the map itself (fusion, contacts, the rolling
//! window) is the `terraspec-map` library. They
//! are private; the `internals` feature exposes them, unstable and hidden from the docs,
//! for the project's own tests and benchmarks (`terraspec-bench`).

/// Declares the stage folders: private, or public with the `internals` feature.
macro_rules! stages {
    ($($(#[$doc:meta])* $name:ident),* $(,)?) => {$(
        $(#[$doc])*
        #[cfg(feature = "internals")]
        #[doc(hidden)]
        pub mod $name;
        $(#[$doc])*
        #[cfg(not(feature = "internals"))]
        mod $name;
    )*};
}

stages!(inference, intake, ops, output, patches);

mod daemon;
mod errors;

pub use daemon::{Daemon, ViewRecord};
pub use errors::{BuildError, RunError};
pub use ops::clock::{Clock, HostClock, ManualClock};
pub use ops::lifecycle::Signals;
pub use ops::logging::{init as init_logging, LevelHandle};
pub use output::outputs::SinkCounters;
pub use terraspec_core::config::{Config, ConfigError, ConfigSource, Overrides, DEFAULT_CONFIG_TOML};
