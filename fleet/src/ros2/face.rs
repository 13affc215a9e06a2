//! The ROS 2 face of terraspec-fleet: a ROS 2 node on rmw_zenoh's protocol that publishes
//! the daemon's map as `grid_map_msgs/GridMap` (and a friction cost as
//! `nav_msgs/OccupancyGrid`), and feeds ROS 2 images with their poses (`/tf`, or
//! `nav_msgs/Odometry`) to the daemon through the same iceoryx2 intake as any camera. Every
//! inbound sample is judged (key, type hash, attachment, size, CDR, content) and a refused
//! one is counted by reason and dropped.

use std::collections::{BTreeMap, VecDeque};
use std::path::Path;
use std::time::{Duration, Instant};

use serde::Serialize;
use terraspec_core::config::raw::RawCamera;
use terraspec_core::config::Config;
use terraspec_ipc::frame::{CameraMetadata, FrameHeader, Pose, PoseStamped};
use terraspec_ipc::map::Cell;
use terraspec_ipc::ports::{FrameSendError, FrameWriter, MapReader, Writer};
use terraspec_ipc::replica::MapReplica;
use terraspec_ipc::services::ServiceNames;
use terraspec_ipc::transport::{self, IpcNode};
use terraspec_ipc::{wall_ns, IPC_VERSION};
use zenoh::handlers::{RingChannel, RingChannelHandler};
use zenoh::liveliness::LivelinessToken;
use zenoh::sample::Sample;
use zenoh::{Session, Wait};
use zenoh_ext::{
    AdvancedPublisher, AdvancedPublisherBuilderExt, AdvancedSubscriber, AdvancedSubscriberBuilderExt, CacheConfig,
    HistoryConfig, MissDetectionConfig,
};

use super::camera::{intrinsics_mismatch, jpeg_pixels, raw_pixels, Pixels};
use super::cost::{self, FrictionCost};
use super::grid_map::{self, LayerGroup};
use super::idl::{dds_type_name, Registry};
use super::messages::{decode_tf, CameraInfo, CompressedImage, Image, MessageError, Odometry};
use super::rmw::{gid, topic_key, Attachment, Distro, EndpointKind, Node, Qos};
use super::settings::Ros2Settings;
use crate::config::FleetConfig;

/// Name of the face's iceoryx2 node.
const NODE_NAME: &str = "terraspec-ros2";
/// Largest non-image message taken (bytes).
const MAX_SMALL_MESSAGE: usize = 1 << 20;
/// Transforms taken from one `TFMessage`.
const MAX_TRANSFORMS: usize = 256;
/// Images held waiting for their transforms.
const MAX_WAITING: usize = 4;
/// A frame's pixels are never larger than this past the face's limit (alignment, padding).
const IMAGE_SLACK: usize = 64 * 1024;
/// Period of the sample-miss heartbeat of a TRANSIENT_LOCAL publisher (rmw_zenoh's).
const HEARTBEAT: Duration = Duration::from_millis(500);

/// What the ROS 2 face did (the report's `ros2` object).
#[derive(Debug, Clone, Default, Serialize)]
pub struct Ros2Counters {
    /// GridMap messages sent.
    pub grid_maps: u64,
    /// Their bytes.
    pub grid_map_bytes: u64,
    /// OccupancyGrid messages sent.
    pub costs: u64,
    /// Frames handed to the daemon.
    pub frames: u64,
    /// Base poses handed to the daemon.
    pub poses: u64,
    /// Transforms taken into the buffer.
    pub transforms: u64,
    /// Transforms of accepted messages the buffer refused (not finite, older than what it
    /// holds, re-parenting a static frame, past its frame limit).
    pub transforms_refused: u64,
    /// CameraInfo messages read.
    pub camera_infos: u64,
    /// Samples received on the input topics.
    pub received: u64,
    /// Samples refused, by reason.
    pub refused: BTreeMap<String, u64>,
    /// Stamp of the last GridMap (ns).
    pub last_stamp_ns: u64,
}

impl Ros2Counters {
    fn refuse(&mut self, reason: &str) {
        *self.refused.entry(reason.to_string()).or_default() += 1;
    }
}

/// Why the face could not start.
#[derive(Debug, thiserror::Error)]
pub enum FaceError {
    /// The daemon's config (`ros2.daemon-config`).
    #[error("ros2.daemon-config: {0}")]
    DaemonConfig(String),
    /// A Zenoh declaration.
    #[error("zenoh: {0}")]
    Zenoh(String),
    /// The daemon's services.
    #[error("iceoryx2: {0}")]
    Ipc(#[from] transport::OpenError),
}

fn zenoh_err(what: &'static str) -> impl FnOnce(zenoh::Error) -> FaceError {
    move |e| FaceError::Zenoh(format!("{what}: {e}"))
}

/// One published topic: its publisher (with a cache of 1 for late joiners), its liveliness
/// token, and what goes in each sample's attachment.
struct Output {
    publisher: AdvancedPublisher<'static>,
    _token: LivelinessToken,
    gid: [u8; 16],
    sequence: i64,
}

impl Output {
    fn put(&mut self, bytes: Vec<u8>) -> zenoh::Result<()> {
        self.sequence += 1;
        let attachment =
            Attachment { sequence: self.sequence, source_timestamp_ns: wall_ns() as i64, gid: self.gid }.encode();
        self.publisher.put(bytes).attachment(attachment).wait()
    }
}

/// What an input topic carries.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum InputKind {
    Image,
    Compressed,
    CameraInfo,
    Tf,
    TfStatic,
    Odometry,
}

impl InputKind {
    fn type_name(self) -> &'static str {
        match self {
            InputKind::Image => "sensor_msgs/msg/Image",
            InputKind::Compressed => "sensor_msgs/msg/CompressedImage",
            InputKind::CameraInfo => "sensor_msgs/msg/CameraInfo",
            InputKind::Tf | InputKind::TfStatic => "tf2_msgs/msg/TFMessage",
            InputKind::Odometry => "nav_msgs/msg/Odometry",
        }
    }

    /// The QoS its subscription announces (camera drivers publish best effort).
    fn qos(self) -> Qos {
        match self {
            InputKind::Image | InputKind::Compressed | InputKind::CameraInfo => {
                Qos { reliable: false, transient_local: false, depth: 5 }
            }
            InputKind::TfStatic => Qos { reliable: true, transient_local: true, depth: 100 },
            InputKind::Tf | InputKind::Odometry => Qos { reliable: true, transient_local: false, depth: 100 },
        }
    }
}

/// One subscribed topic. It subscribes to every type hash, so that a sample of another
/// definition is counted as such instead of never arriving.
struct Input {
    kind: InputKind,
    subscriber: AdvancedSubscriber<RingChannelHandler<Sample>>,
    /// The key up to the type hash, with its trailing `/`.
    prefix: String,
    hash_chunk: String,
    _token: LivelinessToken,
}

/// An image waiting for the transforms of its stamp.
struct Waiting {
    pixels: Pixels<'static>,
    stamp_ns: u64,
    since: Instant,
}

/// Where the CameraInfo check stands.
#[derive(Debug, Clone, PartialEq)]
enum Intrinsics {
    /// None received yet.
    Unknown,
    /// The last one matched the daemon's.
    Match,
    /// The last one did not (why).
    Mismatch(String),
}

/// The running face.
pub struct Ros2Face {
    settings: Ros2Settings,
    groups: Vec<LayerGroup>,
    ramp: FrictionCost,
    _node_token: LivelinessToken,
    grid_map: Output,
    cost: Option<Output>,
    inputs: Vec<Input>,
    map: MapReader,
    replica: MapReplica,
    cells: Vec<Cell>,
    /// When the next GridMap is due.
    due: Option<Instant>,
    camera: RawCamera,
    /// The daemon's camera (`None` without an image topic).
    frames: Option<FrameWriter>,
    poses: Writer<PoseStamped>,
    tf: super::tf::TfBuffer,
    intrinsics: Intrinsics,
    waiting: VecDeque<Waiting>,
    frame_sequence: u64,
    /// The counters.
    pub counters: Ros2Counters,
    _node: IpcNode,
    /// The session every declaration above lives on (closed when its last handle drops).
    _session: Session,
}

impl Ros2Face {
    /// Declares the node, its publishers and subscriptions on `session`, and opens the
    /// daemon's map, frames and poses.
    pub fn start(config: &FleetConfig, session: &Session) -> Result<Ros2Face, FaceError> {
        let s = config.ros2.clone();
        let daemon = if s.daemon_config.is_empty() {
            Config::default_config()
        } else {
            Config::load(Path::new(&s.daemon_config)).map_err(|e| FaceError::DaemonConfig(e.to_string()))?
        };
        let registry = Registry::load();
        let distro = s.distro();
        let node = Node {
            domain: s.domain,
            zid: session.zid().to_string(),
            id: 0,
            namespace: s.namespace.clone(),
            name: s.node.clone(),
        };
        let node_token =
            session.liveliness().declare_token(node.token()).wait().map_err(zenoh_err("declaring the node"))?;
        let mut entity = 0;
        let mut next = || {
            entity += 1;
            entity
        };
        let grid_map =
            declare_output(session, &node, next(), &s.grid_map.topic, "grid_map_msgs/msg/GridMap", &registry, distro)?;
        let cost = if s.cost.topic.is_empty() {
            None
        } else {
            Some(declare_output(
                session,
                &node,
                next(),
                &s.cost.topic,
                "nav_msgs/msg/OccupancyGrid",
                &registry,
                distro,
            )?)
        };
        let cam = &s.camera;
        // Drained in this order each pass: intrinsics and poses before the images they serve.
        let mut wanted = vec![(InputKind::CameraInfo, cam.camera_info.as_str())];
        if cam.pose_source == "tf" {
            wanted.extend([(InputKind::TfStatic, "/tf_static"), (InputKind::Tf, "/tf")]);
        } else {
            wanted.push((InputKind::Odometry, cam.odometry.as_str()));
        }
        wanted.extend([(InputKind::Image, cam.image.as_str()), (InputKind::Compressed, cam.compressed.as_str())]);
        let mut inputs = Vec::new();
        for (kind, topic) in wanted.into_iter().filter(|(_, t)| !t.is_empty()) {
            inputs.push(declare_input(session, &node, next(), (kind, topic), s.queue, &registry, distro)?);
        }
        let ipc = transport::create_node(NODE_NAME)?;
        let names = ServiceNames::new(&config.fleet.prefix);
        let map = MapReader::open(&ipc, &names, false)?;
        let poses = Writer::open(&ipc, &names)?;
        // The daemon's camera, only when an image topic feeds it (its memory is allocated once).
        let frames = match (cam.image.is_empty(), cam.compressed.is_empty()) {
            (true, true) => None,
            _ => Some(FrameWriter::open(&ipc, &names, &daemon.service.camera, cam.max_image_bytes)?),
        };
        tracing::info!(
            node = %s.node,
            grid_map = %topic_key(s.domain, &s.grid_map.topic, &dds_type_name("grid_map_msgs/msg/GridMap"),
                distro.hash_chunk(&registry.type_hash("grid_map_msgs/msg/GridMap").expect("committed"))),
            "ROS 2 face running"
        );
        Ok(Ros2Face {
            groups: s.layer_groups(),
            ramp: FrictionCost { lethal: s.cost.lethal_friction, free: s.cost.free_friction },
            settings: s,
            _node_token: node_token,
            grid_map,
            cost,
            inputs,
            map,
            replica: MapReplica::new(),
            cells: Vec::new(),
            due: None,
            camera: daemon.camera.clone(),
            frames,
            poses,
            tf: super::tf::TfBuffer::default(),
            intrinsics: Intrinsics::Unknown,
            waiting: VecDeque::new(),
            frame_sequence: 0,
            counters: Ros2Counters::default(),
            _node: ipc,
            _session: session.clone(),
        })
    }

    /// One pass: the map in (waiting up to `wait` for it), a GridMap out when due, every
    /// waiting input sample in.
    pub fn step(&mut self, wait: Duration) {
        if !wait.is_zero() {
            let _ = self.map.wait(wait);
        }
        let updated = match self.map.drain_into(&mut self.replica) {
            Ok(d) => d.keyframes + d.updates > 0,
            Err(e) => {
                tracing::warn!(error = ?e, "reading the map");
                false
            }
        };
        self.publish_when_due(updated);
        for i in 0..self.inputs.len() {
            while let Ok(Some(sample)) = self.inputs[i].subscriber.handler().try_recv() {
                let kind = self.inputs[i].kind;
                self.counters.received += 1;
                if let Err(reason) = self.take(i, &sample) {
                    self.counters.refuse(reason);
                    tracing::debug!(?kind, reason, "ROS 2 sample refused");
                }
            }
        }
        self.retry_waiting();
    }

    /// Publishes as a map update arrives (`updated`) in the last quarter period before the
    /// due time or after it, so the message leaves with the update it carries; with no
    /// update by half a period past the due time, publishes the current map.
    fn publish_when_due(&mut self, updated: bool) {
        let Some(header) = self.replica.row_major_header() else { return };
        let now = Instant::now();
        let period = Duration::from_secs_f64(1.0 / self.settings.grid_map.rate_hz);
        let due = *self.due.get_or_insert(now);
        let ready = (updated && now + period / 4 >= due) || now >= due + period / 2;
        if !ready {
            return;
        }
        // Keeps the long-run rate exact; a face that fell a period behind starts afresh.
        self.due = Some(if due + period < now { now + period } else { due + period });
        self.replica.row_major(&mut self.cells);
        let frame = &self.settings.map_frame;
        let bytes = grid_map::encode(&header, &self.cells, &self.groups, frame, header.stamp_ns);
        let len = bytes.len() as u64;
        match self.grid_map.put(bytes) {
            Ok(()) => {
                self.counters.grid_maps += 1;
                self.counters.grid_map_bytes += len;
                self.counters.last_stamp_ns = header.stamp_ns;
            }
            Err(e) => tracing::warn!(error = %e, "publishing the GridMap"),
        }
        if let Some(out) = &mut self.cost {
            match out.put(cost::encode(&header, &self.cells, self.ramp, frame, header.stamp_ns)) {
                Ok(()) => self.counters.costs += 1,
                Err(e) => tracing::warn!(error = %e, "publishing the cost"),
            }
        }
    }

    /// Judges and takes one sample of input `i`; the reason when refused.
    fn take(&mut self, i: usize, sample: &Sample) -> Result<(), &'static str> {
        let input = &self.inputs[i];
        let kind = input.kind;
        let hash = sample.key_expr().as_str().strip_prefix(input.prefix.as_str()).ok_or("wrong_key")?;
        if hash != input.hash_chunk {
            return Err("wrong_type_hash");
        }
        sample.attachment().and_then(Attachment::decode).ok_or("no_attachment")?;
        let limit = match kind {
            InputKind::Image | InputKind::Compressed => self.settings.camera.max_image_bytes + IMAGE_SLACK,
            _ => MAX_SMALL_MESSAGE,
        };
        if sample.payload().len() > limit {
            return Err("too_large");
        }
        let bytes = sample.payload().to_bytes();
        let malformed = |e: MessageError| match e {
            MessageError::Stamp => "bad_stamp",
            MessageError::Cdr(_) => "malformed",
        };
        let max_dimension = 8192;
        let max_bytes = self.settings.camera.max_image_bytes;
        match kind {
            InputKind::Image => {
                let image = Image::decode(&bytes).map_err(malformed)?;
                let pixels = raw_pixels(&image, max_dimension, max_bytes).map_err(|r| r.name())?;
                self.take_image(pixels, image.header.stamp_ns)
            }
            InputKind::Compressed => {
                let image = CompressedImage::decode(&bytes).map_err(malformed)?;
                let pixels = jpeg_pixels(image.format, image.data, max_dimension, max_bytes).map_err(|r| r.name())?;
                self.take_image(pixels, image.header.stamp_ns)
            }
            InputKind::CameraInfo => {
                let info = CameraInfo::decode(&bytes).map_err(malformed)?;
                self.counters.camera_infos += 1;
                let now = match intrinsics_mismatch(&info, &self.camera) {
                    None => Intrinsics::Match,
                    Some(why) => Intrinsics::Mismatch(why),
                };
                if now != self.intrinsics {
                    if let Intrinsics::Mismatch(why) = &now {
                        tracing::warn!(%why, "frames are refused until CameraInfo matches the daemon's [camera]");
                    }
                    self.intrinsics = now;
                }
                Ok(())
            }
            InputKind::Tf | InputKind::TfStatic => {
                let transforms = decode_tf(&bytes, MAX_TRANSFORMS).map_err(malformed)?;
                for t in &transforms {
                    let fixed = kind == InputKind::TfStatic;
                    if self.tf.insert(t.header.frame_id, t.child, t.header.stamp_ns, t.transform, fixed) {
                        self.counters.transforms += 1;
                    } else {
                        self.counters.transforms_refused += 1;
                    }
                }
                Ok(())
            }
            InputKind::Odometry => {
                let odom = Odometry::decode(&bytes).map_err(malformed)?;
                let c = &self.settings.camera;
                if odom.header.frame_id != self.settings.map_frame || odom.child != c.base_frame {
                    return Err("wrong_frame");
                }
                let pose =
                    PoseStamped { version: IPC_VERSION, sequence: 0, stamp_ns: odom.header.stamp_ns, pose: odom.pose };
                self.poses.send(pose).map_err(|_| "daemon_send_failed")?;
                self.counters.poses += 1;
                Ok(())
            }
        }
    }

    /// An image's pixels: checked against the CameraInfo state, given a pose, sent.
    fn take_image(&mut self, pixels: Pixels<'_>, stamp_ns: u64) -> Result<(), &'static str> {
        if !self.settings.camera.camera_info.is_empty() {
            match &self.intrinsics {
                Intrinsics::Match => {}
                Intrinsics::Unknown => return Err("no_camera_info"),
                Intrinsics::Mismatch(_) => return Err("intrinsics_mismatch"),
            }
        }
        if self.settings.camera.pose_source != "tf" {
            return self.send_frame(&pixels, stamp_ns, None);
        }
        match self.camera_pose(stamp_ns) {
            Some(pose) => self.send_frame(&pixels, stamp_ns, Some(pose)),
            None => {
                if self.waiting.len() == MAX_WAITING {
                    self.waiting.pop_front();
                    self.counters.refuse("no_transform");
                }
                let owned = Pixels { data: pixels.data.into_owned().into(), ..pixels };
                self.waiting.push_back(Waiting { pixels: owned, stamp_ns, since: Instant::now() });
                Ok(())
            }
        }
    }

    fn camera_pose(&self, stamp_ns: u64) -> Option<Pose> {
        let tolerance = self.settings.camera.tf_tolerance_ms * 1_000_000;
        self.tf.lookup(&self.settings.map_frame, &self.settings.camera.optical_frame, stamp_ns, tolerance).ok()
    }

    /// Sends the waiting images whose transforms came; refuses those that waited too long.
    fn retry_waiting(&mut self) {
        let wait = Duration::from_millis(self.settings.camera.tf_wait_ms);
        while let Some(w) = self.waiting.front() {
            let pose = self.camera_pose(w.stamp_ns);
            if pose.is_none() && w.since.elapsed() < wait {
                return;
            }
            let w = self.waiting.pop_front().expect("front exists");
            let result = match pose {
                Some(pose) => self.send_frame(&w.pixels, w.stamp_ns, Some(pose)),
                None => Err("no_transform"),
            };
            if let Err(reason) = result {
                self.counters.refuse(reason);
            }
        }
    }

    /// Hands one frame to the daemon, with its camera pose when it has one.
    fn send_frame(&mut self, px: &Pixels<'_>, stamp_ns: u64, pose: Option<Pose>) -> Result<(), &'static str> {
        let frames = self.frames.as_ref().expect("opened at start for the image topics that call this");
        self.frame_sequence += 1;
        let header = FrameHeader {
            version: IPC_VERSION,
            pixel_format: px.format as u32,
            sequence: self.frame_sequence,
            stamp_ns,
            width: px.width,
            height: px.height,
            stride: px.stride,
            camera_pose_valid: u32::from(pose.is_some()),
            camera_pose: pose.unwrap_or_default(),
            meta: CameraMetadata::NONE,
        };
        let data: &[u8] = &px.data;
        // SAFETY: `fill` copies `data` into the whole `data.len()`-byte slice it is given.
        unsafe {
            frames.send(
                data.len(),
                |out| {
                    for (o, b) in out.iter_mut().zip(data) {
                        o.write(*b);
                    }
                },
                || Ok::<_, FrameSendError>(header),
            )
        }
        .map_err(|_| "daemon_send_failed")?;
        self.counters.frames += 1;
        Ok(())
    }
}

/// Declares a TRANSIENT_LOCAL (history 1), reliable publisher of `type_name` on `topic`
/// and its liveliness token.
fn declare_output(
    session: &Session,
    node: &Node,
    entity: u32,
    topic: &str,
    type_name: &str,
    registry: &Registry,
    distro: Distro,
) -> Result<Output, FaceError> {
    let dds = dds_type_name(type_name);
    let hash = registry.type_hash(type_name).expect("a committed type");
    let chunk = distro.hash_chunk(&hash);
    let qos = Qos { reliable: true, transient_local: true, depth: 1 };
    let token = node.endpoint_token(entity, EndpointKind::Publisher, topic, &dds, chunk, qos);
    let publisher = session
        .declare_publisher(topic_key(node.domain, topic, &dds, chunk))
        // A map is only worth its newest version: a slow subscriber drops, never stalls us.
        .congestion_control(zenoh::qos::CongestionControl::Drop)
        .advanced()
        .cache(CacheConfig::default().max_samples(1))
        .publisher_detection()
        .sample_miss_detection(MissDetectionConfig::default().sporadic_heartbeat(HEARTBEAT))
        .wait()
        .map_err(zenoh_err("declaring a publisher"))?;
    let gid = gid(&token);
    let _token = session.liveliness().declare_token(token).wait().map_err(zenoh_err("declaring a token"))?;
    Ok(Output { publisher, _token, gid, sequence: 0 })
}

/// Subscribes to `topic` for `kind`, every type hash, and declares its token.
fn declare_input(
    session: &Session,
    node: &Node,
    entity: u32,
    (kind, topic): (InputKind, &str),
    queue: usize,
    registry: &Registry,
    distro: Distro,
) -> Result<Input, FaceError> {
    let dds = dds_type_name(kind.type_name());
    let hash = registry.type_hash(kind.type_name()).expect("a committed type");
    let chunk = distro.hash_chunk(&hash).to_string();
    let qos = kind.qos();
    let token = node.endpoint_token(entity, EndpointKind::Subscription, topic, &dds, &chunk, qos);
    let key = topic_key(node.domain, topic, &dds, "*");
    let prefix = key.trim_end_matches('*').to_string();
    let builder = session.declare_subscriber(key).with(RingChannel::new(queue)).advanced();
    let builder = if qos.transient_local {
        builder.history(HistoryConfig::default().detect_late_publishers().max_samples(qos.depth))
    } else {
        builder
    };
    let subscriber = builder.wait().map_err(zenoh_err("subscribing"))?;
    let _token = session.liveliness().declare_token(token).wait().map_err(zenoh_err("declaring a token"))?;
    Ok(Input { kind, subscriber, prefix, hash_chunk: chunk, _token })
}

#[cfg(test)]
mod tests {
    use std::time::Instant;

    use zenoh::qos::CongestionControl;

    use super::super::messages::encode;
    use super::*;
    use crate::bridge::zenoh_config;
    use crate::wire::tests::Rng;

    /// A face on a private prefix and port, and a hostile peer's session connected to it.
    fn face_and_rogue() -> (FleetConfig, Ros2Face, Session) {
        let pid = std::process::id();
        let port = std::net::TcpListener::bind("127.0.0.1:0").unwrap().local_addr().unwrap().port();
        let mut config = FleetConfig::default_config();
        config.fleet.prefix = format!("ros2-flood-{pid}");
        config.zenoh.listen = vec![format!("tcp/127.0.0.1:{port}")];
        config.share.enabled = false;
        let r = &mut config.ros2;
        r.enabled = true;
        r.queue = 16_384;
        r.camera.image = "/cam/image".into();
        r.camera.compressed = "/cam/compressed".into();
        r.camera.camera_info = "/cam/info".into();
        r.camera.pose_source = "odometry".into();
        r.camera.odometry = "/odom".into();
        r.camera.max_image_bytes = 1 << 20;
        let own = zenoh::open(zenoh_config(&config).unwrap()).wait().unwrap();
        let face = Ros2Face::start(&config, &own).unwrap();
        let mut rogue = FleetConfig::default_config();
        rogue.zenoh.listen = Vec::new();
        rogue.zenoh.connect = vec![format!("tcp/127.0.0.1:{port}")];
        (config, face, zenoh::open(zenoh_config(&rogue).unwrap()).wait().unwrap())
    }

    /// 10,000 samples a hostile or broken ROS 2 peer could send: wrong type hashes, missing
    /// or junk attachments, truncated and bit-flipped CDR, lengths of 4 GB, oversized
    /// payloads, images whose geometry lies, foreign frames. Each is counted once (taken, or
    /// refused by reason) and the face keeps running.
    #[test]
    fn ten_thousand_hostile_ros2_samples_are_each_counted_and_nothing_crashes() {
        let (config, mut face, rogue) = face_and_rogue();
        let registry = Registry::load();
        let key_of = |topic: &str, ty: &str, hash: Option<&str>| {
            let h = registry.type_hash(ty).unwrap();
            topic_key(0, topic, &dds_type_name(ty), hash.unwrap_or(&h))
        };
        let publish =
            |key: String| rogue.declare_publisher(key).congestion_control(CongestionControl::Block).wait().unwrap();
        let odom = publish(key_of("/odom", "nav_msgs/msg/Odometry", None));
        let odom_foreign = publish(key_of("/odom", "nav_msgs/msg/Odometry", Some("RIHS01_0000")));
        let image = publish(key_of("/cam/image", "sensor_msgs/msg/Image", None));
        let compressed = publish(key_of("/cam/compressed", "sensor_msgs/msg/CompressedImage", None));
        let info = publish(key_of("/cam/info", "sensor_msgs/msg/CameraInfo", None));
        let good = Attachment { sequence: 1, source_timestamp_ns: 1, gid: [7; 16] }.encode();
        let pose = Pose::planar(1.0, 2.0, 0.3);
        let valid_odom = encode::odometry(1_000, "map", "base_link", &pose);
        let probe = Instant::now();
        while face.counters.received == 0 {
            assert!(probe.elapsed() < Duration::from_secs(30), "the hostile peer never connected");
            odom.put(valid_odom.clone()).attachment(good.clone()).wait().unwrap();
            face.step(Duration::from_millis(5));
        }
        let settle = Instant::now();
        while settle.elapsed() < Duration::from_secs(1) {
            face.step(Duration::from_millis(5));
        }
        let before = face.counters.clone();
        let cam = &face.camera;
        let k = [cam.fx, 0.0, cam.cx, 0.0, cam.fy, cam.cy, 0.0, 0.0, 1.0];
        let valid_info = encode::camera_info(cam.width, cam.height, k, &cam.distortion);
        let mut rng = Rng(0x05ee_d0d0);
        let mut huge = encode::image(5, "cam", 4, 4, "rgb8", &[0; 48]);
        let at = huge.len() - 48 - 4;
        huge[at..at + 4].copy_from_slice(&u32::MAX.to_le_bytes());
        for i in 0..10_000u32 {
            let att = good.clone();
            let sent = match i % 12 {
                0 => odom.put(valid_odom.clone()).attachment(att).wait(),
                1 => odom_foreign.put(valid_odom.clone()).attachment(att).wait(),
                2 => odom.put(valid_odom.clone()).wait(), // no attachment
                3 => odom.put(valid_odom.clone()).attachment(vec![1u8, 2, 3]).wait(),
                4 => {
                    let mut b = valid_odom.clone();
                    b.truncate(rng.below(b.len()));
                    odom.put(b).attachment(att).wait()
                }
                5 => image.put(huge.clone()).attachment(att).wait(),
                6 => {
                    image.put((0..rng.below(400)).map(|_| rng.next() as u8).collect::<Vec<u8>>()).attachment(att).wait()
                }
                7 => {
                    let mut b = valid_info.clone();
                    for _ in 0..1 + rng.below(4) {
                        let at = rng.below(b.len());
                        b[at] ^= 1 << rng.below(8);
                    }
                    info.put(b).attachment(att).wait()
                }
                8 if i % 1000 == 8 => {
                    image.put(vec![0u8; config.ros2.camera.max_image_bytes + IMAGE_SLACK + 1]).attachment(att).wait()
                }
                8 => image.put(encode::image(5, "cam", 4, 4, "rgb8", &[0; 10])).attachment(att).wait(),
                9 => compressed.put(encode::compressed(5, "cam", "jpeg", &[0xff, 0xd8, 0xff])).attachment(att).wait(),
                10 => odom.put(encode::odometry(1_000, "odom", "base_link", &pose)).attachment(att).wait(),
                _ => info.put(valid_info.clone()).attachment(att).wait(),
            };
            sent.unwrap();
            if i % 25 == 0 {
                face.step(Duration::ZERO);
            }
        }
        let start = Instant::now();
        while face.counters.received - before.received < 10_000 && start.elapsed() < Duration::from_secs(60) {
            face.step(Duration::from_millis(5));
        }
        let c = &face.counters;
        assert_eq!(c.received - before.received, 10_000, "samples lost before the face counted them: {c:?}");
        let refused = |c: &Ros2Counters| c.refused.values().sum::<u64>();
        let taken = |c: &Ros2Counters| c.poses + c.camera_infos + c.frames;
        assert_eq!(
            refused(c) - refused(&before) + taken(c) - taken(&before),
            10_000,
            "every sample taken or refused, once: {c:?}"
        );
        for reason in ["wrong_type_hash", "no_attachment", "malformed", "too_large", "bad_geometry", "wrong_frame"] {
            assert!(c.refused.get(reason).is_some_and(|n| *n > 0), "no sample refused for {reason}: {c:?}");
        }
        assert!(c.refused.contains_key("undecodable_image"), "{c:?}");
        assert!(c.poses - before.poses >= 10_000 / 12, "the valid odometry among them was taken: {c:?}");
    }
}
