//! `[ros2]` of `config/terraspec-fleet.toml`: the ROS 2 face's node, topics, rate, layers,
//! cost ramp and camera input (every key documented in that file).

use serde::{Deserialize, Serialize};

use super::grid_map::LayerGroup;
use super::rmw::Distro;
use crate::config::{fail, range, ConfigError};

/// `[ros2]`.
#[derive(Debug, Clone, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields, rename_all = "kebab-case")]
pub struct Ros2Settings {
    /// Run the ROS 2 face.
    pub enabled: bool,
    /// `jazzy` (keys with RIHS01 hashes; also Kilted and Rolling) or `humble`.
    pub distro: String,
    /// `ROS_DOMAIN_ID`.
    pub domain: u32,
    /// The node's namespace (`/` for none).
    pub namespace: String,
    /// The node's name.
    pub node: String,
    /// The frame the map and the poses are in.
    pub map_frame: String,
    /// Samples buffered per input topic (the oldest dropped when full).
    pub queue: usize,
    /// The daemon's config file (its `[camera]` intrinsics check `CameraInfo`, its
    /// `service.camera` names where frames go). Empty: the daemon's defaults.
    pub daemon_config: String,
    /// `[ros2.grid-map]`.
    pub grid_map: GridMapSettings,
    /// `[ros2.cost]`.
    pub cost: CostSettings,
    /// `[ros2.camera]`.
    pub camera: CameraSettings,
}

/// `[ros2.grid-map]`.
#[derive(Debug, Clone, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields, rename_all = "kebab-case")]
pub struct GridMapSettings {
    /// Topic (absolute).
    pub topic: String,
    /// Messages per second.
    pub rate_hz: f64,
    /// Layer groups, by name.
    pub layers: Vec<String>,
}

/// `[ros2.cost]`.
#[derive(Debug, Clone, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields, rename_all = "kebab-case")]
pub struct CostSettings {
    /// Topic of the `nav_msgs/OccupancyGrid` (empty: none).
    pub topic: String,
    /// Friction at or below which a cell costs 100.
    pub lethal_friction: f32,
    /// Friction at or above which a cell costs 0.
    pub free_friction: f32,
}

/// `[ros2.camera]`.
#[derive(Debug, Clone, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields, rename_all = "kebab-case")]
pub struct CameraSettings {
    /// `sensor_msgs/Image` topic (empty: none).
    pub image: String,
    /// `sensor_msgs/CompressedImage` topic, JPEG (empty: none).
    pub compressed: String,
    /// `sensor_msgs/CameraInfo` topic (empty: intrinsics unchecked).
    pub camera_info: String,
    /// Where the camera's pose comes from: `tf` (the chain map-frame → optical-frame) or
    /// `odometry` (the base's pose; the daemon's mount is the extrinsic).
    pub pose_source: String,
    /// The camera's optical frame (x right, y down, z forward), for `tf`.
    pub optical_frame: String,
    /// `nav_msgs/Odometry` topic, for `odometry`.
    pub odometry: String,
    /// The base frame Odometry's `child_frame_id` must name.
    pub base_frame: String,
    /// How far from an image's stamp a moving transform may be (ms).
    pub tf_tolerance_ms: u64,
    /// How long an image waits for the transforms that bracket it (ms).
    pub tf_wait_ms: u64,
    /// Largest image accepted, decoded (bytes).
    pub max_image_bytes: usize,
}

impl Ros2Settings {
    /// The distro named.
    pub fn distro(&self) -> Distro {
        Distro::parse(&self.distro).expect("validated")
    }

    /// The layer groups named.
    pub fn layer_groups(&self) -> Vec<LayerGroup> {
        self.grid_map.layers.iter().filter_map(|l| LayerGroup::parse(l)).collect()
    }

    /// Checks every value; the error names the key.
    pub fn validate(&self) -> Result<(), ConfigError> {
        if Distro::parse(&self.distro).is_none() {
            return fail("ros2.distro", format!("must be \"jazzy\" or \"humble\", got {:?}", self.distro));
        }
        range("ros2.domain", f64::from(self.domain), 0.0, 232.0)?;
        if !self.namespace.starts_with('/') || (self.namespace.len() > 1 && self.namespace.ends_with('/')) {
            return fail("ros2.namespace", format!("must be \"/\" or \"/name\", got {:?}", self.namespace));
        }
        if !name_ok(&self.node) {
            return fail("ros2.node", format!("must be a ROS name ([A-Za-z][A-Za-z0-9_]*), got {:?}", self.node));
        }
        range("ros2.queue", self.queue as f64, 1.0, 65_536.0)?;
        if !frame_ok(&self.map_frame) {
            return fail("ros2.map-frame", "must be a frame name");
        }
        topic_ok("ros2.grid-map.topic", &self.grid_map.topic, false)?;
        range("ros2.grid-map.rate-hz", self.grid_map.rate_hz, 0.1, 100.0)?;
        if let Some(bad) = self.grid_map.layers.iter().find(|l| LayerGroup::parse(l).is_none()) {
            let known: Vec<&str> = LayerGroup::ALL.iter().map(|g| g.name()).collect();
            return fail("ros2.grid-map.layers", format!("{bad:?} is not a layer group; known: {known:?}"));
        }
        if self.grid_map.layers.is_empty() {
            return fail("ros2.grid-map.layers", "name at least one layer group");
        }
        topic_ok("ros2.cost.topic", &self.cost.topic, true)?;
        let c = &self.cost;
        if !(c.lethal_friction.is_finite() && c.free_friction.is_finite() && 0.0 <= c.lethal_friction)
            || c.lethal_friction >= c.free_friction
        {
            return fail("ros2.cost.lethal-friction", "must be finite, ≥ 0 and below ros2.cost.free-friction");
        }
        let cam = &self.camera;
        topic_ok("ros2.camera.image", &cam.image, true)?;
        topic_ok("ros2.camera.compressed", &cam.compressed, true)?;
        topic_ok("ros2.camera.camera-info", &cam.camera_info, true)?;
        topic_ok("ros2.camera.odometry", &cam.odometry, true)?;
        match cam.pose_source.as_str() {
            "tf" if !frame_ok(&cam.optical_frame) => return fail("ros2.camera.optical-frame", "must be a frame name"),
            "odometry" if cam.odometry.is_empty() => {
                return fail("ros2.camera.odometry", "pose-source \"odometry\" needs the Odometry topic")
            }
            "odometry" if !frame_ok(&cam.base_frame) => return fail("ros2.camera.base-frame", "must be a frame name"),
            "tf" | "odometry" => {}
            other => return fail("ros2.camera.pose-source", format!("must be \"tf\" or \"odometry\", got {other:?}")),
        }
        range("ros2.camera.tf-tolerance-ms", cam.tf_tolerance_ms as f64, 0.0, 10_000.0)?;
        range("ros2.camera.tf-wait-ms", cam.tf_wait_ms as f64, 0.0, 10_000.0)?;
        range("ros2.camera.max-image-bytes", cam.max_image_bytes as f64, 1024.0, 256e6)?;
        Ok(())
    }
}

fn name_ok(s: &str) -> bool {
    let mut chars = s.chars();
    chars.next().is_some_and(|c| c.is_ascii_alphabetic()) && chars.all(|c| c.is_ascii_alphanumeric() || c == '_')
}

fn frame_ok(s: &str) -> bool {
    !s.is_empty() && s.len() <= 128 && s.chars().all(|c| c.is_ascii_alphanumeric() || "_/".contains(c))
}

/// An absolute ROS topic: `/`-separated names (or empty where `optional`).
fn topic_ok(key: &str, topic: &str, optional: bool) -> Result<(), ConfigError> {
    if optional && topic.is_empty() {
        return Ok(());
    }
    let ok = topic.strip_prefix('/').is_some_and(|rest| rest.split('/').all(name_ok));
    if ok {
        Ok(())
    } else {
        fail(key, format!("must be an absolute topic like \"/terraspec/grid_map\", got {topic:?}"))
    }
}
