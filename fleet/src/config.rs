//! `terraspec-fleet`'s configuration (`config/terraspec-fleet.toml`, every key documented
//! there): who this robot is in which fleet, how its Zenoh session connects, how far it
//! trusts each peer and where each peer's map frame sits in its own. Errors name the key.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use crate::ros2::settings::Ros2Settings;

/// The documented default file, shipped as `config/terraspec-fleet.toml`.
pub const DEFAULT_CONFIG_TOML: &str = include_str!("../../config/terraspec-fleet.toml");

/// A config that failed to parse or validate: the key at fault and why.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("{key}: {message}")]
pub struct ConfigError {
    /// Dotted key, e.g. `fleet.robot`.
    pub key: String,
    /// What is wrong and what is expected.
    pub message: String,
}

pub(crate) fn fail<T>(key: &str, message: impl Into<String>) -> Result<T, ConfigError> {
    Err(ConfigError { key: key.into(), message: message.into() })
}

/// The whole file.
#[derive(Debug, Clone, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields, rename_all = "kebab-case")]
pub struct FleetConfig {
    /// `[fleet]`.
    pub fleet: Identity,
    /// `[zenoh]`.
    pub zenoh: ZenohSettings,
    /// `[share]`.
    pub share: Share,
    /// `[ros2]`: the ROS 2 face.
    pub ros2: Ros2Settings,
    /// `[peers]`: trust and frame per robot.
    #[serde(default)]
    pub peers: BTreeMap<String, Peer>,
}

/// `[fleet]`: who this robot is.
#[derive(Debug, Clone, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields, rename_all = "kebab-case")]
pub struct Identity {
    /// The fleet's name: key expressions are `terraspec/<fleet>/<robot>/…`.
    pub name: String,
    /// This robot's name.
    pub robot: String,
    /// The local daemon's `service.prefix`.
    pub prefix: String,
    /// Trust in a robot `[peers]` does not list, in (0, 1].
    pub default_trust: f32,
}

/// `[zenoh]`: the session.
#[derive(Debug, Clone, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields, rename_all = "kebab-case")]
pub struct ZenohSettings {
    /// `peer`, `client` or `router`.
    pub mode: String,
    /// Endpoints to listen on (`tcp/127.0.0.1:7447`, `tls/…`).
    pub listen: Vec<String>,
    /// Endpoints to connect to.
    pub connect: Vec<String>,
    /// Multicast scouting (off: only the endpoints above).
    pub multicast_scouting: bool,
    /// A Zenoh JSON5 config file to start from (TLS, access control, …); the keys above
    /// override its values. Empty: Zenoh's defaults.
    pub config_file: String,
}

/// `[share]`: what goes out and how much comes in.
#[derive(Debug, Clone, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields, rename_all = "kebab-case")]
pub struct Share {
    /// Share evidence with the fleet (false: only the ROS 2 face runs).
    pub enabled: bool,
    /// Send each cell's fused spectrum with its evidence (a byte a band).
    #[serde(default)]
    pub spectra: bool,
    /// Remote samples buffered between the network and the daemon (oldest dropped).
    pub queue: usize,
    /// Longest message accepted from the network (bytes).
    pub max_message_bytes: usize,
    /// Shortest time between two keyframe requests to one robot (ms).
    pub keyframe_request_interval_ms: u64,
    /// How long a keyframe request waits for its reply (ms).
    pub keyframe_timeout_ms: u64,
    /// Period of the fleet process's report line (ms).
    pub report_interval_ms: u64,
}

/// `[peers.<robot>]`: one robot.
#[derive(Debug, Clone, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields, rename_all = "kebab-case")]
pub struct Peer {
    /// Trust in its evidence, in (0, 1].
    #[serde(default = "one")]
    pub trust: f32,
    /// Its map frame's origin in this robot's map frame: x, y (m). Cells are shifted by
    /// whole cells (a shift that is not a whole number of cells is refused).
    #[serde(default)]
    pub offset_m: [f64; 2],
}

fn one() -> f32 {
    1.0
}

impl FleetConfig {
    /// Parses and validates `text`.
    pub fn parse(text: &str) -> Result<FleetConfig, ConfigError> {
        let de = toml::Deserializer::parse(text)
            .map_err(|e| ConfigError { key: "<file>".into(), message: e.to_string() })?;
        let config: FleetConfig = serde_path_to_error::deserialize(de)
            .map_err(|e| ConfigError { key: e.path().to_string(), message: e.inner().message().to_string() })?;
        config.validate()?;
        Ok(config)
    }

    /// Reads, parses and validates a file.
    pub fn load(path: &Path) -> Result<FleetConfig, ConfigError> {
        let text = std::fs::read_to_string(path).map_err(|e| ConfigError {
            key: "<file>".into(),
            message: format!("cannot read {}: {e}", path.display()),
        })?;
        FleetConfig::parse(&text)
    }

    /// The embedded defaults.
    pub fn default_config() -> FleetConfig {
        FleetConfig::parse(DEFAULT_CONFIG_TOML).expect("the embedded default config is valid")
    }

    /// The Zenoh config file, if one is named.
    pub fn zenoh_file(&self) -> Option<PathBuf> {
        (!self.zenoh.config_file.is_empty()).then(|| PathBuf::from(&self.zenoh.config_file))
    }

    /// The trust in robot `name`.
    pub fn trust(&self, name: &str) -> f32 {
        self.peers.get(name).map_or(self.fleet.default_trust, |p| p.trust)
    }

    /// Robot `name`'s map-frame offset in whole cells of side `resolution`, if it has one
    /// that is a whole number of cells (`None`: not whole, the messages are refused).
    pub fn offset_cells(&self, name: &str, resolution: f32) -> Option<(i32, i32)> {
        let [x, y] = self.peers.get(name).map_or([0.0, 0.0], |p| p.offset_m);
        let whole = |v: f64| {
            let cells = v / f64::from(resolution);
            ((cells - cells.round()).abs() < 1e-6).then_some(cells.round() as i32)
        };
        Some((whole(x)?, whole(y)?))
    }

    fn validate(&self) -> Result<(), ConfigError> {
        let key_ok = |v: &str| {
            !v.is_empty() && v.len() <= 31 && v.chars().all(|c| c.is_ascii_alphanumeric() || "-_".contains(c))
        };
        if !key_ok(&self.fleet.name) {
            return fail("fleet.name", format!("must be 1-31 characters of [A-Za-z0-9_-], got {:?}", self.fleet.name));
        }
        if !key_ok(&self.fleet.robot) {
            return fail(
                "fleet.robot",
                format!("must be 1-31 characters of [A-Za-z0-9_-], got {:?}", self.fleet.robot),
            );
        }
        if self.fleet.prefix.is_empty() {
            return fail("fleet.prefix", "must name the daemon's service.prefix");
        }
        trust_ok("fleet.default-trust", self.fleet.default_trust)?;
        if !["peer", "client", "router"].contains(&self.zenoh.mode.as_str()) {
            return fail(
                "zenoh.mode",
                format!("must be \"peer\", \"client\" or \"router\", got {:?}", self.zenoh.mode),
            );
        }
        for (key, list) in [("zenoh.listen", &self.zenoh.listen), ("zenoh.connect", &self.zenoh.connect)] {
            if let Some(bad) = list.iter().find(|e| e.parse::<zenoh::config::EndPoint>().is_err()) {
                return fail(key, format!("{bad:?} is not a Zenoh endpoint (e.g. \"tcp/127.0.0.1:7447\")"));
            }
        }
        let s = &self.share;
        range("share.queue", s.queue as f64, 1.0, 65_536.0)?;
        range("share.max-message-bytes", s.max_message_bytes as f64, 1024.0, 64e6)?;
        range("share.keyframe-request-interval-ms", s.keyframe_request_interval_ms as f64, 10.0, 600_000.0)?;
        range("share.keyframe-timeout-ms", s.keyframe_timeout_ms as f64, 10.0, 60_000.0)?;
        range("share.report-interval-ms", s.report_interval_ms as f64, 100.0, 3_600_000.0)?;
        self.ros2.validate()?;
        if !self.share.enabled && !self.ros2.enabled {
            return fail("share.enabled", "with ros2.enabled false too, this process would do nothing");
        }
        for (name, peer) in &self.peers {
            if !key_ok(name) {
                return fail(&format!("peers.{name}"), "a robot name must be 1-31 characters of [A-Za-z0-9_-]");
            }
            trust_ok(&format!("peers.{name}.trust"), peer.trust)?;
            if peer.offset_m.iter().any(|v| !v.is_finite() || v.abs() > 1e6) {
                return fail(&format!("peers.{name}.offset-m"), "must be finite metres within ±1e6");
            }
        }
        Ok(())
    }
}

fn trust_ok(key: &str, trust: f32) -> Result<(), ConfigError> {
    if trust.is_finite() && trust > 0.0 && trust <= 1.0 {
        Ok(())
    } else {
        fail(key, format!("must be in (0, 1], got {trust}"))
    }
}

pub(crate) fn range(key: &str, v: f64, lo: f64, hi: f64) -> Result<(), ConfigError> {
    if (lo..=hi).contains(&v) {
        Ok(())
    } else {
        fail(key, format!("must be in [{lo}, {hi}], got {v}"))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_shipped_file_is_valid_and_bad_values_name_their_key() {
        let c = FleetConfig::default_config();
        assert_eq!(c.zenoh.mode, "peer");
        for (edit, key) in [
            (("robot = \"a\"", "robot = \"a b\""), "fleet.robot"),
            (("mode = \"peer\"", "mode = \"mesh\""), "zenoh.mode"),
            (("default-trust = 1.0", "default-trust = 0.0"), "fleet.default-trust"),
            (("queue = 256", "queue = 0"), "share.queue"),
            (("listen = [\"tcp/127.0.0.1:7447\"]", "listen = [\"nowhere\"]"), "zenoh.listen"),
        ] {
            assert!(DEFAULT_CONFIG_TOML.contains(edit.0), "{}", edit.0);
            let e = FleetConfig::parse(&DEFAULT_CONFIG_TOML.replace(edit.0, edit.1)).unwrap_err();
            assert_eq!(e.key, key, "{e}");
        }
        let e = FleetConfig::parse(&format!("{DEFAULT_CONFIG_TOML}\n[peers.b]\ntrust = 2.0\n")).unwrap_err();
        assert_eq!(e.key, "peers.b.trust");
        let e = FleetConfig::parse(&DEFAULT_CONFIG_TOML.replace("[share]", "[share]\nbogus = 1")).unwrap_err();
        assert!(e.key.starts_with("share"), "{e}");
    }

    #[test]
    fn trust_and_offsets_come_from_the_peer_table() {
        let c = FleetConfig::parse(&format!("{DEFAULT_CONFIG_TOML}\n[peers.b]\ntrust = 0.5\noffset-m = [2.5, -1.0]\n"))
            .unwrap();
        assert_eq!(c.trust("b"), 0.5);
        assert_eq!(c.trust("c"), c.fleet.default_trust);
        assert_eq!(c.offset_cells("b", 0.25), Some((10, -4)));
        assert_eq!(c.offset_cells("b", 0.3), None, "2.5 m is not a whole number of 0.3 m cells");
        assert_eq!(c.offset_cells("c", 0.25), Some((0, 0)));
    }
}
