//! tracing set-up: `EnvFilter` from the config's `log.level` (RUST_LOG overrides), text or
//! JSON, with a reload handle so SIGHUP can change the level.

use tracing_subscriber::layer::SubscriberExt;
use tracing_subscriber::util::SubscriberInitExt;
use tracing_subscriber::{reload, EnvFilter, Registry};

/// Crates whose INFO chatter drowns the daemon's own logs.
const QUIET_CRATES: &str = "ort=warn,iceoryx2=warn";

/// Changes the active log level.
pub type LevelHandle = reload::Handle<EnvFilter, Registry>;

fn filter(level: &str) -> EnvFilter {
    let directive = std::env::var("RUST_LOG").unwrap_or_else(|_| level.to_string());
    EnvFilter::try_new(format!("{QUIET_CRATES},{directive}")).unwrap_or_else(|_| EnvFilter::new("info"))
}

/// Installs the global subscriber (to stderr).
pub fn init(level: &str, json: bool) -> LevelHandle {
    let (layer, handle) = reload::Layer::new(filter(level));
    let registry = tracing_subscriber::registry().with(layer);
    let fmt = tracing_subscriber::fmt::layer().with_writer(std::io::stderr);
    let _ = if json { registry.with(fmt.json()).try_init() } else { registry.with(fmt).try_init() };
    handle
}

/// Applies a new level from a reloaded config.
pub fn set_level(handle: &LevelHandle, level: &str) {
    if let Err(e) = handle.reload(filter(level)) {
        tracing::warn!(error = %e, "log level not changed");
    }
}
