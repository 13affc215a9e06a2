//! Service names under a prefix, so several robots and test runs share one host.

/// The default service prefix.
pub const DEFAULT_PREFIX: &str = "terraspec";

/// Every service name of one daemon instance.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ServiceNames {
    prefix: String,
}

impl ServiceNames {
    /// Names under `prefix` (no trailing slash).
    pub fn new(prefix: &str) -> Self {
        ServiceNames { prefix: prefix.trim_end_matches('/').to_string() }
    }

    /// The prefix.
    pub fn prefix(&self) -> &str {
        &self.prefix
    }

    /// Frames of camera `camera`.
    pub fn frames(&self, camera: &str) -> String {
        format!("{}/camera/{camera}/frames", self.prefix)
    }

    /// Base poses.
    pub fn pose(&self) -> String {
        format!("{}/pose", self.prefix)
    }

    /// The published map (keyframes and updates), and the paired event service of the same name.
    pub fn map(&self) -> String {
        format!("{}/map", self.prefix)
    }

    /// Per-cell fused spectra.
    pub fn spectra(&self) -> String {
        format!("{}/map/spectra", self.prefix)
    }

    /// Cells changed in the last cycle.
    pub fn updates(&self) -> String {
        format!("{}/map/updates", self.prefix)
    }

    /// Request-response cell lookups.
    pub fn query(&self) -> String {
        format!("{}/query", self.prefix)
    }

    /// Friction measured at wheel or foot contacts.
    pub fn contact(&self) -> String {
        format!("{}/contact", self.prefix)
    }

    /// The online friction correction table.
    pub fn corrections(&self) -> String {
        format!("{}/corrections", self.prefix)
    }

    /// Counters and latencies.
    pub fn stats(&self) -> String {
        format!("{}/stats", self.prefix)
    }

    /// The daemon's own evidence, for the fleet process to share
    /// ([`crate::evidence`]).
    pub fn fleet_own(&self) -> String {
        format!("{}/fleet/own", self.prefix)
    }

    /// Other robots' evidence, from the fleet process to the daemon ([`crate::evidence`]).
    pub fn remote(&self) -> String {
        format!("{}/remote", self.prefix)
    }

    /// Ground truth of a synthetic world.
    pub fn truth(&self) -> String {
        format!("{}/truth", self.prefix)
    }
}
