//! Opening terraspec's iceoryx2 services with one set of quality-of-service settings.
//!
//! Every process (daemon, CLI, planners, tests) opens services through these functions, so
//! the settings always agree and `open_or_create` never fails on a mismatch. Opening
//! retries on the transient states iceoryx2 reports while a crashed process's service is
//! being cleaned up.
//!
//! iceoryx2 opens an existing service when it allows *at least* the requested limits, so a
//! process that created `<p>/map` first with two publisher slots could publish beside the
//! daemon. Every opener here therefore compares the service's static config with the spec
//! this side requires and refuses a service whose settings differ
//! ([`OpenError::ForeignService`]); a single publisher or server slot already taken is
//! [`OpenError::SlotTaken`].
//!
//! The iceoryx2 root folder (its node and service files, `/tmp/iceoryx2/` by default) can
//! be moved per deployment with the environment variable [`IPC_ROOT_ENV`], so a hardened
//! service unit keeps it in its runtime directory and other users cannot pre-create it.
//! Where [`IPC_OWNER_ENV`] names the deployment's user (a numeric uid), every opener also
//! checks that the service's static config file belongs to it: a reader that may open
//! other users' files (root) then refuses a service another user created.

use std::fmt::{self, Debug};
use std::thread::sleep;
use std::time::Duration;

use iceoryx2::port::listener::{Listener, ListenerCreateError};
use iceoryx2::port::notifier::{Notifier, NotifierCreateError};
use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::publisher::PublisherCreateError;
use iceoryx2::port::subscriber::{Subscriber, SubscriberCreateError};
use iceoryx2::prelude::*;
use iceoryx2::service::builder::event::{EventCreateError, EventOpenError, EventOpenOrCreateError};
use iceoryx2::service::builder::publish_subscribe::{
    Builder as PubSubBuilder, PublishSubscribeCreateError, PublishSubscribeOpenError, PublishSubscribeOpenOrCreateError,
};
use iceoryx2::service::builder::request_response::{
    RequestResponseCreateError, RequestResponseOpenError, RequestResponseOpenOrCreateError,
};
use iceoryx2::service::port_factory::client::ClientCreateError;
use iceoryx2::service::port_factory::server::ServerCreateError;
use iceoryx2::service::port_factory::{event, publish_subscribe, request_response, PortFactory};
use iceoryx2::service::service_hash::ServiceHash;
use iceoryx2::service::static_config;

use crate::contact::ContactSample;
use crate::evidence::{EvidenceCell, EvidenceHeader};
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
/// Contact-sample service factory.
pub type ContactService = publish_subscribe::PortFactory<Ipc, ContactSample, ()>;
/// Map service factory.
pub type MapService = publish_subscribe::PortFactory<Ipc, [crate::map::Cell], MapHeader>;
/// Spectra service factory.
pub type SpectraService = publish_subscribe::PortFactory<Ipc, [f32], SpectraHeader>;
/// Updates service factory.
pub type UpdatesService = publish_subscribe::PortFactory<Ipc, [CellUpdate], MapHeader>;
/// The own- or remote-evidence service's factory ([`crate::evidence`]).
pub type EvidenceService = publish_subscribe::PortFactory<Ipc, [EvidenceCell], EvidenceHeader>;
/// Stats service factory.
pub type StatsService = publish_subscribe::PortFactory<Ipc, StatsSample, ()>;
/// Friction-correction service factory.
pub type CorrectionService = publish_subscribe::PortFactory<Ipc, crate::correction::CorrectionTable, ()>;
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

/// Environment variable naming the iceoryx2 root folder (default: iceoryx2's own,
/// `/tmp/iceoryx2/`). Every process of one deployment must agree on it.
pub const IPC_ROOT_ENV: &str = "TERRASPEC_IPC_ROOT";
/// Environment variable holding the numeric uid that must own every service opened
/// (the daemon's deployment user, e.g. `$(id -u terraspec)`); unset or empty: no check.
pub const IPC_OWNER_ENV: &str = "TERRASPEC_IPC_OWNER";
/// Subscribers a map-like service accepts (map, spectra, updates, stats, corrections,
/// truth): sized for 8 planners and 8 CLI calls or tools side by side on one host. Each
/// slot reserves its buffered and borrowed samples in the publisher's shared memory
/// (docs/reliability.md, "Slot exhaustion", states the cost).
pub const MAX_MAP_SUBSCRIBERS: usize = 16;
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

/// Why a service or one of its ports could not be opened.
#[derive(Debug)]
pub enum OpenError {
    /// The node could not be created (`name` is the node's name).
    Node {
        /// Node name.
        name: String,
        /// iceoryx2's reason.
        cause: String,
    },
    /// The service name is not a valid iceoryx2 service name.
    Name {
        /// The offending name.
        service: String,
    },
    /// A publish-subscribe service could not be opened or created.
    PublishSubscribe {
        /// Service name.
        service: String,
        /// iceoryx2's error.
        cause: PublishSubscribeOpenOrCreateError,
    },
    /// An event service could not be opened or created.
    Event {
        /// Service name.
        service: String,
        /// iceoryx2's error.
        cause: EventOpenOrCreateError,
    },
    /// A request-response service could not be opened or created.
    RequestResponse {
        /// Service name.
        service: String,
        /// iceoryx2's error.
        cause: RequestResponseOpenOrCreateError,
    },
    /// The service exists with settings other than terraspec's: another process created it
    /// (a squatter, or a build speaking another contract).
    ForeignService {
        /// Service name.
        service: String,
        /// The setting that differs.
        setting: &'static str,
        /// What this side requires.
        required: String,
        /// What the existing service has.
        found: String,
    },
    /// The owner check ([`IPC_OWNER_ENV`]) could not be made: the variable is not a uid,
    /// or the service's file cannot be read.
    OwnerCheck {
        /// Service name.
        service: String,
        /// What went wrong.
        cause: String,
    },
    /// The service's only publisher or server slot is held by another process.
    SlotTaken {
        /// Service name.
        service: String,
        /// `"publisher"` or `"server"`.
        port: &'static str,
    },
    /// Every slot of a port kind is taken: more planners and CLI calls than the service
    /// was sized for, or one process holding many (a hog).
    NoSlotLeft {
        /// Service name.
        service: String,
        /// `"subscriber"`, `"listener"`, `"notifier"` or `"client"`.
        port: &'static str,
        /// The service's slots of that kind.
        limit: usize,
    },
    /// A port (publisher, subscriber, listener, ...) could not be created.
    Port {
        /// Service name.
        service: String,
        /// iceoryx2's reason, formatted.
        cause: String,
    },
}

impl fmt::Display for OpenError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Self::Node { name, cause } => write!(f, "cannot create iceoryx2 node '{name}': {cause}"),
            Self::Name { service } => write!(f, "'{service}' is not a valid service name"),
            Self::PublishSubscribe { service, cause } => write!(f, "cannot open service '{service}': {cause:?}"),
            Self::Event { service, cause } => write!(f, "cannot open event service '{service}': {cause:?}"),
            Self::RequestResponse { service, cause } => write!(f, "cannot open service '{service}': {cause:?}"),
            Self::ForeignService { service, setting, required, found } => write!(
                f,
                "service '{service}' is not terraspecd's service: another process created it \
                 with {setting} = {found} (terraspec requires {required}); refusing to use it"
            ),
            Self::OwnerCheck { service, cause } => {
                write!(f, "service '{service}': cannot check its owner ({IPC_OWNER_ENV}): {cause}")
            }
            Self::SlotTaken { service, port } => write!(
                f,
                "service '{service}': its only {port} slot is held by another process \
                 (another terraspecd on this prefix, or a squatter)"
            ),
            Self::NoSlotLeft { service, port, limit } => write!(
                f,
                "service '{service}': all {limit} {port} slots are taken (each planner and CLI call \
                 on this host holds one; a process holding many shuts the others out, see \
                 docs/reliability.md, \"Slot exhaustion\")"
            ),
            Self::Port { service, cause } => write!(f, "cannot open a port of service '{service}': {cause}"),
        }
    }
}

impl std::error::Error for OpenError {}

impl OpenError {
    /// The error of opening a port of `service`, with iceoryx2's cause.
    pub fn new(service: &str, cause: impl Debug) -> OpenError {
        OpenError::Port { service: service.into(), cause: format!("{cause:?}") }
    }

    /// A publisher of a single-publisher service could not be created.
    pub fn publisher(service: &str, cause: PublisherCreateError) -> OpenError {
        match cause {
            PublisherCreateError::ExceedsMaxSupportedPublishers => {
                OpenError::SlotTaken { service: service.into(), port: "publisher" }
            }
            other => OpenError::new(service, other),
        }
    }

    /// A server of a single-server service could not be created.
    pub fn server(service: &str, cause: ServerCreateError) -> OpenError {
        match cause {
            ServerCreateError::ExceedsMaxSupportedServers => {
                OpenError::SlotTaken { service: service.into(), port: "server" }
            }
            other => OpenError::new(service, other),
        }
    }

    /// A subscriber of `service` (with `limit` subscriber slots) could not be created.
    pub fn subscriber(service: &str, limit: usize, cause: SubscriberCreateError) -> OpenError {
        match cause {
            SubscriberCreateError::ExceedsMaxSupportedSubscribers => {
                OpenError::NoSlotLeft { service: service.into(), port: "subscriber", limit }
            }
            other => OpenError::new(service, other),
        }
    }

    /// A listener of event service `service` could not be created.
    pub fn listener(service: &str, cause: ListenerCreateError) -> OpenError {
        match cause {
            ListenerCreateError::ExceedsMaxSupportedListeners => {
                OpenError::NoSlotLeft { service: service.into(), port: "listener", limit: EVENT_LISTENERS }
            }
            other => OpenError::new(service, other),
        }
    }

    /// A notifier of event service `service` could not be created.
    pub fn notifier(service: &str, cause: NotifierCreateError) -> OpenError {
        match cause {
            NotifierCreateError::ExceedsMaxSupportedNotifiers => {
                OpenError::NoSlotLeft { service: service.into(), port: "notifier", limit: EVENT_NOTIFIERS }
            }
            other => OpenError::new(service, other),
        }
    }

    /// A query client could not be created.
    pub fn client(service: &str, cause: ClientCreateError) -> OpenError {
        match cause {
            ClientCreateError::ExceedsMaxSupportedClients => {
                OpenError::NoSlotLeft { service: service.into(), port: "client", limit: QUERY_CLIENTS }
            }
            other => OpenError::new(service, other),
        }
    }

    /// True when the service exists but speaks another contract (types or settings), as a
    /// daemon of another version would.
    pub fn is_incompatible(&self) -> bool {
        match self {
            Self::PublishSubscribe {
                cause: PublishSubscribeOpenOrCreateError::PublishSubscribeOpenError(e), ..
            } => {
                matches!(
                    e,
                    PublishSubscribeOpenError::IncompatibleTypes
                        | PublishSubscribeOpenError::IncompatibleMessagingPattern
                        | PublishSubscribeOpenError::IncompatibleAttributes
                        | PublishSubscribeOpenError::IncompatibleOverflowBehavior
                )
            }
            Self::RequestResponse { cause: RequestResponseOpenOrCreateError::RequestResponseOpenError(e), .. } => {
                matches!(
                    e,
                    RequestResponseOpenError::IncompatibleRequestOrResponseType
                        | RequestResponseOpenError::IncompatibleMessagingPattern
                        | RequestResponseOpenError::IncompatibleAttributes
                )
            }
            Self::Event { cause: EventOpenOrCreateError::EventOpenError(e), .. } => {
                matches!(e, EventOpenError::IncompatibleMessagingPattern | EventOpenError::IncompatibleAttributes)
            }
            Self::ForeignService { .. } => true,
            _ => false,
        }
    }
}

/// An iceoryx2 open-or-create error that may clear by itself: a dead process's service is
/// being torn down, or another process is creating it right now.
trait Transient {
    fn is_transient(&self) -> bool;
    fn into_open_error(self, service: &str) -> OpenError;
}

/// Implements [`Transient`] for one messaging pattern's open-or-create error: the same
/// four open states and four create states are transient for every pattern.
macro_rules! transient {
    ($error:ident { $open:ident($open_ty:ident), $create:ident($create_ty:ident) } => $wrap:ident) => {
        impl Transient for $error {
            fn is_transient(&self) -> bool {
                match self {
                    Self::SystemInFlux => true,
                    Self::$open(e) => matches!(
                        e,
                        $open_ty::ServiceInCorruptedState
                            | $open_ty::IsMarkedForDestruction
                            | $open_ty::InternalFailure
                            | $open_ty::HangsInCreation
                    ),
                    Self::$create(e) => matches!(
                        e,
                        $create_ty::ServiceInCorruptedState
                            | $create_ty::IsBeingCreatedByAnotherInstance
                            | $create_ty::InternalFailure
                            | $create_ty::AlreadyExists
                    ),
                }
            }

            fn into_open_error(self, service: &str) -> OpenError {
                OpenError::$wrap { service: service.into(), cause: self }
            }
        }
    };
}

transient!(PublishSubscribeOpenOrCreateError {
    PublishSubscribeOpenError(PublishSubscribeOpenError),
    PublishSubscribeCreateError(PublishSubscribeCreateError)
} => PublishSubscribe);
transient!(EventOpenOrCreateError { EventOpenError(EventOpenError), EventCreateError(EventCreateError) } => Event);
transient!(RequestResponseOpenOrCreateError {
    RequestResponseOpenError(RequestResponseOpenError),
    RequestResponseCreateError(RequestResponseCreateError)
} => RequestResponse);

/// Creates a node named `name` that leaves signal handling to the application. iceoryx2's
/// own logging is limited to errors unless `IOX2_LOG_LEVEL` says otherwise; its root folder
/// comes from [`IPC_ROOT_ENV`] when set.
pub fn create_node(name: &str) -> Result<IpcNode, OpenError> {
    set_log_level_from_env_or(LogLevel::Error);
    let node_error = |cause: String| OpenError::Node { name: name.into(), cause };
    let node_name = NodeName::new(name).map_err(|e| node_error(format!("{e:?}")))?;
    let mut builder = NodeBuilder::new().name(&node_name).signal_handling_mode(SignalHandlingMode::Disabled);
    if let Some(root) = std::env::var_os(IPC_ROOT_ENV).filter(|r| !r.is_empty()) {
        let root = root.to_string_lossy();
        let dir = if root.ends_with('/') { root.to_string() } else { format!("{root}/") };
        let path = iceoryx2::prelude::Path::new(dir.as_bytes())
            .map_err(|e| node_error(format!("{IPC_ROOT_ENV}={dir} is not a usable path: {e:?}")))?;
        let mut config = iceoryx2::config::Config::global_config().clone();
        config.global.set_root_path(&path);
        builder = builder.config(&config);
    }
    builder.create::<Ipc>().map_err(|e| node_error(format!("{e:?}")))
}

/// Runs `open` until it succeeds or fails with an error that is not transient.
fn with_retry<T, E: Transient>(
    node: &IpcNode,
    service: &str,
    mut open: impl FnMut() -> Result<T, E>,
) -> Result<T, OpenError> {
    let mut attempt = 0;
    loop {
        match open() {
            Ok(v) => return Ok(v),
            Err(e) => {
                attempt += 1;
                if !e.is_transient() || attempt >= OPEN_ATTEMPTS {
                    return Err(e.into_open_error(service));
                }
                let cleanup = node.try_cleanup_dead_nodes();
                if cleanup.failed_cleanups > 0 {
                    tracing::debug!(
                        service,
                        failed = cleanup.failed_cleanups,
                        "dead-node cleanup failed while opening"
                    );
                }
                sleep(OPEN_RETRY_PAUSE);
            }
        }
    }
}

fn service_name(name: &str) -> Result<ServiceName, OpenError> {
    ServiceName::new(name).map_err(|_| OpenError::Name { service: name.into() })
}

/// The quality-of-service settings of one publish-subscribe service.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct PubSubSpec {
    /// A full subscriber buffer replaces its oldest sample instead of blocking.
    pub safe_overflow: bool,
    /// Samples a subscriber buffers.
    pub buffer: usize,
    /// Samples a subscriber may hold at once.
    pub borrowed: usize,
    /// Samples a late joiner receives.
    pub history: usize,
    /// Publisher slots.
    pub publishers: usize,
    /// Subscriber slots.
    pub subscribers: usize,
}

/// Frames: newest frame wins, small buffers.
pub const FRAMES: PubSubSpec = PubSubSpec {
    safe_overflow: true,
    buffer: 2,
    // The daemon holds a frame waiting for its pose and the newest frame while it takes
    // the next one.
    borrowed: 3,
    history: 0,
    publishers: MAX_FRAME_PUBLISHERS,
    subscribers: MAX_FRAME_SUBSCRIBERS,
};
/// Base poses: a buffer of poses for interpolation.
pub const POSES: PubSubSpec =
    PubSubSpec { safe_overflow: true, buffer: 256, borrowed: 2, history: 16, publishers: 2, subscribers: 4 };
/// Contact samples: a drive controller per wheel group, at up to a few hundred Hz.
pub const CONTACTS: PubSubSpec =
    PubSubSpec { safe_overflow: true, buffer: 256, borrowed: 2, history: 0, publishers: 4, subscribers: 4 };
/// The published map: late joiners get the latest keyframe; one publisher, the daemon.
pub const MAP: PubSubSpec = PubSubSpec {
    safe_overflow: true,
    buffer: 1,
    borrowed: 2,
    history: 1,
    publishers: 1,
    subscribers: MAX_MAP_SUBSCRIBERS,
};
/// Per-cell spectra.
pub const SPECTRA: PubSubSpec = PubSubSpec { borrowed: 1, ..MAP };
/// Per-frame updates: a late joiner gets the last 16 (those since the keyframe it gets from
/// the map service, at 10 fps and 1 keyframe a second); a reader that falls behind loses
/// the oldest and waits for the next keyframe.
pub const UPDATES: PubSubSpec = PubSubSpec { buffer: 16, history: 16, ..MAP };
/// Stats reports.
pub const STATS: PubSubSpec = PubSubSpec { buffer: 4, borrowed: 2, ..MAP };
/// Friction-correction tables, once a second.
pub const CORRECTIONS: PubSubSpec = STATS;
/// A robot's own evidence, per map update and keyframe, to its fleet process (one
/// publisher, the daemon); a fleet process that falls behind loses the oldest.
pub const OWN_EVIDENCE: PubSubSpec =
    PubSubSpec { safe_overflow: true, buffer: 32, borrowed: 2, history: 0, publishers: 1, subscribers: 2 };
/// Other robots' evidence into the daemon (one publisher, the fleet process); a daemon
/// that falls behind loses the oldest.
pub const REMOTE_EVIDENCE: PubSubSpec = PubSubSpec { buffer: 64, ..OWN_EVIDENCE };
/// Ground truth of a synthetic world.
pub const TRUTH: PubSubSpec = PubSubSpec { buffer: 1, borrowed: 2, ..MAP };

fn configure<P: Debug + IceoryxSend + ?Sized, H: Debug + ZeroCopySend>(
    builder: PubSubBuilder<P, H, Ipc>,
    spec: &PubSubSpec,
) -> PubSubBuilder<P, H, Ipc> {
    builder
        .enable_safe_overflow(spec.safe_overflow)
        .subscriber_max_buffer_size(spec.buffer)
        .subscriber_max_borrowed_samples(spec.borrowed)
        .history_size(spec.history)
        .max_publishers(spec.publishers)
        .max_subscribers(spec.subscribers)
        .max_nodes(MAX_NODES)
}

/// Refuses `service` when a setting of the existing service differs from what this side
/// requires: `(name, required, found)` per setting, the first difference named.
fn require_same(service: &str, settings: &[(&'static str, usize, usize)]) -> Result<(), OpenError> {
    match settings.iter().find(|(_, required, found)| required != found) {
        None => Ok(()),
        Some((setting, required, found)) => Err(OpenError::ForeignService {
            service: service.into(),
            setting,
            required: required.to_string(),
            found: found.to_string(),
        }),
    }
}

/// With [`IPC_OWNER_ENV`] set, refuses `service` (of hash `hash`) unless its static config
/// file belongs to that uid.
fn check_owner(node: &IpcNode, service: &str, hash: &ServiceHash) -> Result<(), OpenError> {
    use std::os::unix::fs::MetadataExt;
    let Some(required) = std::env::var_os(IPC_OWNER_ENV).filter(|v| !v.is_empty()) else { return Ok(()) };
    let owner_error = |cause: String| OpenError::OwnerCheck { service: service.into(), cause };
    let required = required.to_string_lossy();
    let uid: u32 = required.parse().map_err(|_| owner_error(format!("'{required}' is not a numeric uid")))?;
    let global = &node.config().global;
    let file = format!(
        "{}/{}{}{}",
        global.service_dir(),
        global.prefix,
        hash.as_str(),
        global.service.static_config_storage_suffix
    );
    let found = std::fs::metadata(&file).map_err(|e| owner_error(format!("{file}: {e}")))?.uid();
    require_same(service, &[("owner uid", uid as usize, found as usize)])
}

fn check_pubsub(
    service: &str,
    found: &static_config::publish_subscribe::StaticConfig,
    spec: &PubSubSpec,
) -> Result<(), OpenError> {
    require_same(
        service,
        &[
            ("safe_overflow", usize::from(spec.safe_overflow), usize::from(found.has_safe_overflow())),
            ("subscriber_max_buffer_size", spec.buffer, found.subscriber_max_buffer_size()),
            ("subscriber_max_borrowed_samples", spec.borrowed, found.subscriber_max_borrowed_samples()),
            ("history_size", spec.history, found.history_size()),
            ("max_publishers", spec.publishers, found.max_publishers()),
            ("max_subscribers", spec.subscribers, found.max_subscribers()),
            ("max_nodes", MAX_NODES, found.max_nodes()),
        ],
    )
}

macro_rules! pubsub_opener {
    ($(#[$doc:meta])* $fn:ident, $factory:ty, $spec:expr, $payload:ty $(, $header:ty)?) => {
        $(#[$doc])*
        pub fn $fn(node: &IpcNode, name: &str) -> Result<$factory, OpenError> {
            let sn = service_name(name)?;
            let factory = with_retry(node, name, || {
                configure(node.service_builder(&sn).publish_subscribe::<$payload>()$(.user_header::<$header>())?, &$spec)
                    .open_or_create()
            })?;
            check_pubsub(name, factory.static_config(), &$spec)?;
            check_owner(node, name, factory.service_hash())?;
            Ok(factory)
        }
    };
}

pubsub_opener!(
    /// Opens (or creates) a camera's frames service ([`FRAMES`]).
    frames, FrameService, FRAMES, [u8], FrameHeader
);
pubsub_opener!(
    /// Opens (or creates) the base-pose service ([`POSES`]).
    poses, PoseService, POSES, PoseStamped
);
pubsub_opener!(
    /// Opens (or creates) the contact-sample service ([`CONTACTS`]).
    contacts, ContactService, CONTACTS, ContactSample
);
pubsub_opener!(
    /// Opens (or creates) the map service ([`MAP`]).
    map, MapService, MAP, [crate::map::Cell], MapHeader
);
pubsub_opener!(
    /// Opens (or creates) the per-cell spectra service ([`SPECTRA`]).
    spectra, SpectraService, SPECTRA, [f32], SpectraHeader
);
pubsub_opener!(
    /// Opens (or creates) the per-cycle updates service ([`UPDATES`]).
    updates, UpdatesService, UPDATES, [CellUpdate], MapHeader
);
pubsub_opener!(
    /// Opens (or creates) the stats service ([`STATS`]).
    stats, StatsService, STATS, StatsSample
);
pubsub_opener!(
    /// Opens (or creates) the friction-correction service ([`CORRECTIONS`]).
    corrections, CorrectionService, CORRECTIONS, crate::correction::CorrectionTable
);
pubsub_opener!(
    /// Opens (or creates) the own-evidence service ([`OWN_EVIDENCE`]).
    own_evidence, EvidenceService, OWN_EVIDENCE, [EvidenceCell], EvidenceHeader
);
pubsub_opener!(
    /// Opens (or creates) the remote-evidence service ([`REMOTE_EVIDENCE`]).
    remote_evidence, EvidenceService, REMOTE_EVIDENCE, [EvidenceCell], EvidenceHeader
);
pubsub_opener!(
    /// Opens (or creates) the ground-truth service ([`TRUTH`]).
    truth, TruthService, TRUTH, [TruthCell], TruthHeader
);

/// Query service limits: one server (the daemon), many clients.
const QUERY_SERVERS: usize = 1;
/// Query clients side by side (CLI calls, planners).
pub const QUERY_CLIENTS: usize = 16;
/// Requests one client may have in flight.
const QUERY_ACTIVE_PER_CLIENT: usize = 4;

/// Opens (or creates) the query service.
pub fn query(node: &IpcNode, name: &str) -> Result<QueryService, OpenError> {
    let sn = service_name(name)?;
    let factory = with_retry(node, name, || {
        node.service_builder(&sn)
            .request_response::<QueryRequest, QueryResponse>()
            .max_servers(QUERY_SERVERS)
            .max_clients(QUERY_CLIENTS)
            .max_active_requests_per_client(QUERY_ACTIVE_PER_CLIENT)
            .max_nodes(MAX_NODES)
            .open_or_create()
    })?;
    let found = factory.static_config();
    require_same(
        name,
        &[
            ("max_servers", QUERY_SERVERS, found.max_servers()),
            ("max_clients", QUERY_CLIENTS, found.max_clients()),
            ("max_active_requests_per_client", QUERY_ACTIVE_PER_CLIENT, found.max_active_requests_per_client()),
            ("max_nodes", MAX_NODES, found.max_nodes()),
        ],
    )?;
    check_owner(node, name, factory.service_hash())?;
    Ok(factory)
}

/// Notifier slots of an event service.
pub const EVENT_NOTIFIERS: usize = 4;
/// Listener slots of an event service: one per map subscriber, and as many again for
/// tools that only wait for events.
pub const EVENT_LISTENERS: usize = 2 * MAX_MAP_SUBSCRIBERS;

/// Opens (or creates) the event service paired with pub/sub service `name`.
pub fn events(node: &IpcNode, name: &str) -> Result<EventService, OpenError> {
    let sn = service_name(name)?;
    let factory = with_retry(node, name, || {
        node.service_builder(&sn)
            .event()
            .max_notifiers(EVENT_NOTIFIERS)
            .max_listeners(EVENT_LISTENERS)
            .max_nodes(MAX_NODES)
            .open_or_create()
    })?;
    let found = factory.static_config();
    require_same(
        name,
        &[
            ("max_notifiers", EVENT_NOTIFIERS, found.max_notifiers()),
            ("max_listeners", EVENT_LISTENERS, found.max_listeners()),
            ("max_nodes", MAX_NODES, found.max_nodes()),
        ],
    )?;
    check_owner(node, name, factory.service_hash())?;
    Ok(factory)
}
