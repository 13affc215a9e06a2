//! Opening terraspec's iceoryx2 services with one set of quality-of-service settings.
//!
//! Every process (daemon, CLI, planners, tests) opens services through these functions, so
//! the settings always agree and `open_or_create` never fails on a mismatch. Opening
//! retries on the transient states iceoryx2 reports while a crashed process's service is
//! being cleaned up.

use std::fmt::Debug;
use std::thread::sleep;
use std::time::Duration;

use iceoryx2::port::listener::Listener;
use iceoryx2::port::notifier::Notifier;
use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::prelude::*;
use iceoryx2::service::port_factory::{event, publish_subscribe, request_response};

use crate::frame::{FrameHeader, PoseStamped};
use crate::map::{CellUpdate, MapHeader, SpectraHeader};
use crate::query::{QueryRequest, QueryResponse};
use crate::stats::StatsSample;
use crate::truth::{TruthCell, TruthHeader};

/// The iceoryx2 service flavour used throughout (inter-process, single-threaded ports).
pub type Ipc = ipc::Service;
/// An iceoryx2 node of [`Ipc`].
pub type IpcNode = Node<Ipc>;

/// Frames service factory.
pub type FrameService = publish_subscribe::PortFactory<Ipc, [u8], FrameHeader>;
/// Publisher of camera frames.
pub type FramePublisher = Publisher<Ipc, [u8], FrameHeader>;
/// Subscriber to camera frames.
pub type FrameSubscriber = Subscriber<Ipc, [u8], FrameHeader>;
/// Pose service factory.
pub type PoseService = publish_subscribe::PortFactory<Ipc, PoseStamped, ()>;
/// Map snapshot service factory.
pub type MapService = publish_subscribe::PortFactory<Ipc, [crate::map::Cell], MapHeader>;
/// Spectra service factory.
pub type SpectraService = publish_subscribe::PortFactory<Ipc, [f32], SpectraHeader>;
/// Updates service factory.
pub type UpdatesService = publish_subscribe::PortFactory<Ipc, [CellUpdate], MapHeader>;
/// Stats service factory.
pub type StatsService = publish_subscribe::PortFactory<Ipc, StatsSample, ()>;
/// Truth service factory.
pub type TruthService = publish_subscribe::PortFactory<Ipc, [TruthCell], TruthHeader>;
/// Query service factory.
pub type QueryService = request_response::PortFactory<Ipc, QueryRequest, (), QueryResponse, ()>;
/// Event service factory (paired with a pub/sub service of the same name).
pub type EventService = event::PortFactory<Ipc>;
/// Notifier of an [`EventService`].
pub type EventNotifier = Notifier<Ipc>;
/// Listener of an [`EventService`].
pub type EventListener = Listener<Ipc>;

/// Subscribers a map-like service accepts: planners, CLI tools and tests side by side.
pub const MAX_MAP_SUBSCRIBERS: usize = 8;
/// Subscribers a frames service accepts (the daemon, plus a recorder or viewer).
pub const MAX_FRAME_SUBSCRIBERS: usize = 2;
/// Publishers a frames service accepts: a restarted camera may overlap its predecessor.
pub const MAX_FRAME_PUBLISHERS: usize = 2;
/// Nodes per service: generous, since each CLI call and test is a node.
pub const MAX_NODES: usize = 32;
/// How often opening is retried while a stale service is being removed.
const OPEN_ATTEMPTS: u32 = 50;
/// Pause between open attempts; 50 × 20 ms bounds the wait at one second.
const OPEN_RETRY_PAUSE: Duration = Duration::from_millis(20);

/// Why a service could not be opened.
#[derive(Debug)]
pub struct OpenError {
    /// The service name.
    pub service: String,
    /// iceoryx2's error, formatted.
    pub cause: String,
}

impl std::fmt::Display for OpenError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "cannot open service '{}': {}", self.service, self.cause)
    }
}

impl std::error::Error for OpenError {}

impl OpenError {
    /// The error of opening `service` or one of its ports, with iceoryx2's cause.
    pub fn new(service: &str, cause: impl Debug) -> OpenError {
        OpenError { service: service.into(), cause: format!("{cause:?}") }
    }
}

/// Creates a node named `name` that leaves signal handling to the application. iceoryx2's
/// own logging is limited to errors unless `IOX2_LOG_LEVEL` says otherwise.
pub fn create_node(name: &str) -> Result<IpcNode, OpenError> {
    set_log_level_from_env_or(LogLevel::Error);
    let node_name = NodeName::new(name).map_err(|e| OpenError::new(name, e))?;
    NodeBuilder::new()
        .name(&node_name)
        .signal_handling_mode(SignalHandlingMode::Disabled)
        .create::<Ipc>()
        .map_err(|e| OpenError::new(name, e))
}

/// Runs `open` until it succeeds or fails with an error that is not transient.
fn with_retry<T, E: Debug>(
    node: &IpcNode,
    service: &str,
    mut open: impl FnMut() -> Result<T, E>,
) -> Result<T, OpenError> {
    let mut attempt = 0;
    loop {
        match open() {
            Ok(v) => return Ok(v),
            Err(e) => {
                let cause = format!("{e:?}");
                // iceoryx2 names these states in each pattern's own error enum; they all mean
                // "a dead process's service is being torn down, try again".
                let transient =
                    ["ServiceInCorruptedState", "IsMarkedForDestruction", "SystemInFlux", "InternalFailure"]
                        .iter()
                        .any(|s| cause.contains(s));
                attempt += 1;
                if !transient || attempt >= OPEN_ATTEMPTS {
                    return Err(OpenError { service: service.into(), cause });
                }
                let _ = node.try_cleanup_dead_nodes();
                sleep(OPEN_RETRY_PAUSE);
            }
        }
    }
}

fn service_name(name: &str) -> Result<ServiceName, OpenError> {
    ServiceName::new(name).map_err(|e| OpenError::new(name, e))
}

/// Opens (or creates) a camera's frames service: newest frame wins, small buffers.
pub fn frames(node: &IpcNode, name: &str) -> Result<FrameService, OpenError> {
    let sn = service_name(name)?;
    with_retry(node, name, || {
        node.service_builder(&sn)
            .publish_subscribe::<[u8]>()
            .user_header::<FrameHeader>()
            .enable_safe_overflow(true)
            .subscriber_max_buffer_size(2)
            .subscriber_max_borrowed_samples(2)
            .history_size(0)
            .max_publishers(MAX_FRAME_PUBLISHERS)
            .max_subscribers(MAX_FRAME_SUBSCRIBERS)
            .max_nodes(MAX_NODES)
            .open_or_create()
    })
}

/// Opens (or creates) the base-pose service; a buffer of poses for interpolation.
pub fn poses(node: &IpcNode, name: &str) -> Result<PoseService, OpenError> {
    let sn = service_name(name)?;
    with_retry(node, name, || {
        node.service_builder(&sn)
            .publish_subscribe::<PoseStamped>()
            .enable_safe_overflow(true)
            .subscriber_max_buffer_size(256)
            .history_size(16)
            .max_publishers(2)
            .max_subscribers(4)
            .max_nodes(MAX_NODES)
            .open_or_create()
    })
}

/// Opens (or creates) the map snapshot service; late joiners get the latest map.
pub fn map(node: &IpcNode, name: &str) -> Result<MapService, OpenError> {
    let sn = service_name(name)?;
    with_retry(node, name, || {
        node.service_builder(&sn)
            .publish_subscribe::<[crate::map::Cell]>()
            .user_header::<MapHeader>()
            .enable_safe_overflow(true)
            .subscriber_max_buffer_size(1)
            .subscriber_max_borrowed_samples(2)
            .history_size(1)
            .max_publishers(1)
            .max_subscribers(MAX_MAP_SUBSCRIBERS)
            .max_nodes(MAX_NODES)
            .open_or_create()
    })
}

/// Opens (or creates) the per-cell spectra service.
pub fn spectra(node: &IpcNode, name: &str) -> Result<SpectraService, OpenError> {
    let sn = service_name(name)?;
    with_retry(node, name, || {
        node.service_builder(&sn)
            .publish_subscribe::<[f32]>()
            .user_header::<SpectraHeader>()
            .enable_safe_overflow(true)
            .subscriber_max_buffer_size(1)
            .subscriber_max_borrowed_samples(1)
            .history_size(1)
            .max_publishers(1)
            .max_subscribers(MAX_MAP_SUBSCRIBERS)
            .max_nodes(MAX_NODES)
            .open_or_create()
    })
}

/// Opens (or creates) the per-cycle updates service; a reader that falls behind loses the
/// oldest updates and must resynchronise from the snapshot.
pub fn updates(node: &IpcNode, name: &str) -> Result<UpdatesService, OpenError> {
    let sn = service_name(name)?;
    with_retry(node, name, || {
        node.service_builder(&sn)
            .publish_subscribe::<[CellUpdate]>()
            .user_header::<MapHeader>()
            .enable_safe_overflow(true)
            .subscriber_max_buffer_size(8)
            .subscriber_max_borrowed_samples(2)
            .history_size(0)
            .max_publishers(1)
            .max_subscribers(MAX_MAP_SUBSCRIBERS)
            .max_nodes(MAX_NODES)
            .open_or_create()
    })
}

/// Opens (or creates) the stats service.
pub fn stats(node: &IpcNode, name: &str) -> Result<StatsService, OpenError> {
    let sn = service_name(name)?;
    with_retry(node, name, || {
        node.service_builder(&sn)
            .publish_subscribe::<StatsSample>()
            .enable_safe_overflow(true)
            .subscriber_max_buffer_size(4)
            .history_size(1)
            .max_publishers(1)
            .max_subscribers(MAX_MAP_SUBSCRIBERS)
            .max_nodes(MAX_NODES)
            .open_or_create()
    })
}

/// Opens (or creates) the ground-truth service.
pub fn truth(node: &IpcNode, name: &str) -> Result<TruthService, OpenError> {
    let sn = service_name(name)?;
    with_retry(node, name, || {
        node.service_builder(&sn)
            .publish_subscribe::<[TruthCell]>()
            .user_header::<TruthHeader>()
            .enable_safe_overflow(true)
            .subscriber_max_buffer_size(1)
            .history_size(1)
            .max_publishers(1)
            .max_subscribers(MAX_MAP_SUBSCRIBERS)
            .max_nodes(MAX_NODES)
            .open_or_create()
    })
}

/// Opens (or creates) the query service.
pub fn query(node: &IpcNode, name: &str) -> Result<QueryService, OpenError> {
    let sn = service_name(name)?;
    with_retry(node, name, || {
        node.service_builder(&sn)
            .request_response::<QueryRequest, QueryResponse>()
            .max_servers(1)
            .max_clients(16)
            .max_active_requests_per_client(4)
            .max_nodes(MAX_NODES)
            .open_or_create()
    })
}

/// Opens (or creates) the event service paired with pub/sub service `name`.
pub fn events(node: &IpcNode, name: &str) -> Result<EventService, OpenError> {
    let sn = service_name(name)?;
    with_retry(node, name, || {
        node.service_builder(&sn).event().max_notifiers(4).max_listeners(16).max_nodes(MAX_NODES).open_or_create()
    })
}
