//! Typed ports for the roles every side plays: a camera publishing frames (with the event
//! that wakes the daemon for each), a planner reading the published map into a
//! [`MapReplica`], and a [`Writer`] and [`Reader`] for each fixed-size [`Message`] (base
//! poses, contact samples, stats reports, friction corrections). Each port owns the
//! services it opened ([`crate::transport`], where every service's settings live), so the
//! daemon, the synthetic camera, the C ABI, the CLI and the tests open them one way.

use std::fmt::Debug;
use std::mem::MaybeUninit;

use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::port::update_connections::{ConnectionFailure, UpdateConnections};
use iceoryx2::port::{LoanError, ReceiveError, SendError};
use iceoryx2::prelude::{AllocationStrategy, IceoryxSend, PayloadHeader, ZeroCopySend};
use iceoryx2::service::port_factory::{publish_subscribe, PortFactory};

use crate::contact::ContactSample;
use crate::correction::CorrectionTable;
use crate::evidence::{EvidenceCell, EvidenceHeader};
use crate::frame::{FrameHeader, PoseStamped};
use crate::map::{Cell, CellUpdate, MapHeader, SpectraHeader};
use crate::publisher::{Publishers, Verdict};
use crate::query::{QueryRequest, QueryResponse};
use crate::replica::{Applied, MapReplica};
use crate::services::ServiceNames;
use crate::stats::StatsSample;
use crate::transport::{self, EventNotifier, EventService, FramePublisher, FrameService, Ipc, IpcNode, OpenError};
use crate::truth::{TruthCell, TruthHeader};
use crate::IPC_VERSION;

/// Why a frame did not go out.
#[derive(Debug, thiserror::Error)]
pub enum FrameSendError {
    /// No shared memory for a frame of this size (larger than the port was opened for).
    #[error("loaning shared memory for the frame: {0:?}")]
    Loan(LoanError),
    /// The frame was written but not delivered.
    #[error("sending the frame: {0:?}")]
    Send(SendError),
    /// The frame went out, but the daemon was not woken.
    #[error("waking the daemon: {0:?}")]
    Notify(iceoryx2::port::notifier::NotifierNotifyError),
}

/// A camera's frame publisher and the notifier of its frame event.
pub struct FrameWriter {
    publisher: FramePublisher,
    notifier: EventNotifier,
    _services: (FrameService, EventService),
}

impl FrameWriter {
    /// Opens camera `camera`'s frames under `names` for frames of up to `max_bytes`, one
    /// loaned at a time, from memory allocated once.
    pub fn open(node: &IpcNode, names: &ServiceNames, camera: &str, max_bytes: usize) -> Result<Self, OpenError> {
        let name = names.frames(camera);
        let service = transport::frames(node, &name)?;
        let events = transport::events(node, &name)?;
        let publisher = service
            .publisher_builder()
            .initial_max_slice_len(max_bytes)
            .allocation_strategy(AllocationStrategy::Static)
            .max_loaned_samples(1)
            .create()
            .map_err(|e| OpenError::publisher(&name, e))?;
        let notifier = events.notifier_builder().create().map_err(|e| OpenError::notifier(&name, e))?;
        Ok(FrameWriter { publisher, notifier, _services: (service, events) })
    }

    /// Loans a frame of `len` bytes, lets `fill` write its pixels straight into shared
    /// memory, then stamps it with `header()` (a camera stamps a frame when it is exposed,
    /// which may be while `fill` runs), sends it and wakes the daemon.
    ///
    /// # Safety
    /// `fill` writes every byte of the `len`-byte slice it is given: the frame goes out as
    /// written, and a byte left unwritten would be read uninitialised.
    pub unsafe fn send<E: From<FrameSendError>>(
        &self,
        len: usize,
        fill: impl FnOnce(&mut [MaybeUninit<u8>]),
        header: impl FnOnce() -> Result<FrameHeader, E>,
    ) -> Result<(), E> {
        let mut sample = self.publisher.loan_slice_uninit(len).map_err(FrameSendError::Loan)?;
        fill(sample.payload_mut());
        *sample.user_header_mut() = header()?;
        // SAFETY: `fill` wrote every byte of the payload (the caller's promise above).
        unsafe { sample.assume_init() }.send().map_err(FrameSendError::Send)?;
        self.notifier.notify().map_err(FrameSendError::Notify)?;
        Ok(())
    }
}

/// A received frame, in shared memory until dropped.
pub type FrameSample = iceoryx2::sample::Sample<Ipc, [u8], FrameHeader>;

/// The daemon's side of a camera: its frames and the event that announces each.
pub struct FrameReader {
    subscriber: Subscriber<Ipc, [u8], FrameHeader>,
    listener: transport::EventListener,
    _services: (FrameService, EventService),
}

impl FrameReader {
    /// Subscribes to camera `camera`'s frames under `names` and listens for their event.
    pub fn open(node: &IpcNode, names: &ServiceNames, camera: &str) -> Result<Self, OpenError> {
        let name = names.frames(camera);
        let service = transport::frames(node, &name)?;
        let events = transport::events(node, &name)?;
        let subscriber = subscribe(&service, &name)?;
        let listener = events.listener_builder().create().map_err(|e| OpenError::listener(&name, e))?;
        Ok(FrameReader { subscriber, listener, _services: (service, events) })
    }

    /// The next waiting frame.
    pub fn receive(&self) -> Result<Option<FrameSample>, ReceiveError> {
        self.subscriber.receive()
    }

    /// Waits up to `timeout` for a frame event (returns early on one).
    pub fn wait(&self, timeout: std::time::Duration) -> Result<(), iceoryx2::port::listener::ListenerWaitError> {
        self.listener.timed_wait(|_| {}, timeout).map(|_| ())
    }
}

/// The daemon's side of the published map: keyframe, spectra and update publishers, all
/// allocated once at their largest size, and the notifier of the map event.
pub struct MapWriter {
    keyframes: Publisher<Ipc, [Cell], MapHeader>,
    spectra: Publisher<Ipc, [f32], SpectraHeader>,
    updates: Publisher<Ipc, [CellUpdate], MapHeader>,
    notifier: EventNotifier,
    _services: (transport::MapService, transport::SpectraService, transport::UpdatesService, EventService),
}

impl MapWriter {
    /// Opens the map services under `names` for keyframes of `cells` cells with `bands`
    /// bands each and updates of at most `max_update_cells` cells.
    pub fn open(
        node: &IpcNode,
        names: &ServiceNames,
        cells: usize,
        bands: usize,
        max_update_cells: usize,
    ) -> Result<Self, OpenError> {
        let map_service = transport::map(node, &names.map())?;
        let spectra_service = transport::spectra(node, &names.spectra())?;
        let updates_service = transport::updates(node, &names.updates())?;
        let events = transport::events(node, &names.map())?;
        let keyframes = map_service
            .publisher_builder()
            .initial_max_slice_len(cells)
            .allocation_strategy(AllocationStrategy::Static)
            .create()
            .map_err(|e| OpenError::publisher(&names.map(), e))?;
        let spectra = spectra_service
            .publisher_builder()
            .initial_max_slice_len(cells * bands)
            .allocation_strategy(AllocationStrategy::Static)
            .create()
            .map_err(|e| OpenError::publisher(&names.spectra(), e))?;
        let updates = updates_service
            .publisher_builder()
            .initial_max_slice_len(cells.min(max_update_cells))
            .allocation_strategy(AllocationStrategy::Static)
            .create()
            .map_err(|e| OpenError::publisher(&names.updates(), e))?;
        let notifier = events.notifier_builder().create().map_err(|e| OpenError::notifier(&names.map(), e))?;
        Ok(MapWriter {
            keyframes,
            spectra,
            updates,
            notifier,
            _services: (map_service, spectra_service, updates_service, events),
        })
    }

    /// The keyframe publisher.
    pub fn keyframes(&self) -> &Publisher<Ipc, [Cell], MapHeader> {
        &self.keyframes
    }

    /// The spectra publisher.
    pub fn spectra(&self) -> &Publisher<Ipc, [f32], SpectraHeader> {
        &self.spectra
    }

    /// The update (and reset) publisher.
    pub fn updates(&self) -> &Publisher<Ipc, [CellUpdate], MapHeader> {
        &self.updates
    }

    /// Wakes the planners waiting on the map event.
    pub fn notify(&self) -> Result<(), iceoryx2::port::notifier::NotifierNotifyError> {
        self.notifier.notify().map(|_| ())
    }

    /// Connects subscribers that joined since the last send, handing them the latest
    /// keyframe and spectra; the first failure is returned, every publisher is tried.
    pub fn update_connections(&self) -> Result<(), ConnectionFailure> {
        let results =
            [self.keyframes.update_connections(), self.spectra.update_connections(), self.updates.update_connections()];
        results.into_iter().collect()
    }
}

/// What one [`MapReader::drain_into`] took.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct Drained {
    /// Keyframes taken (applied, or overtaken by a newer one).
    pub keyframes: u64,
    /// Spectra messages taken.
    pub spectra: u64,
    /// Updates taken (applied, or older than the keyframe they follow).
    pub updates: u64,
    /// Messages of this IPC version the replica refused as malformed.
    pub rejected: u64,
    /// The version of the last message of another IPC version (not applied), if any.
    pub foreign_version: Option<u32>,
    /// Messages refused because a node other than terraspecd's published them
    /// ([`crate::publisher`]); [`MapReader::impostor`] says which.
    pub impostors: u64,
}

/// A planner's subscription to the published map: keyframes, updates, when asked for the
/// keyframes' spectra, and the map event that announces each message.
pub struct MapReader {
    keyframes: Subscriber<Ipc, [Cell], MapHeader>,
    updates: Subscriber<Ipc, [CellUpdate], MapHeader>,
    spectra: Option<Subscriber<Ipc, [f32], SpectraHeader>>,
    listener: transport::EventListener,
    publishers: Publishers,
    impostor: Option<String>,
    _services: (transport::MapService, transport::UpdatesService, Option<transport::SpectraService>, EventService),
}

impl MapReader {
    /// Subscribes to the map under `names`; `spectra` adds the per-cell spectra.
    pub fn open(node: &IpcNode, names: &ServiceNames, spectra: bool) -> Result<Self, OpenError> {
        let map_service = transport::map(node, &names.map())?;
        let updates_service = transport::updates(node, &names.updates())?;
        let spectra_service = if spectra { Some(transport::spectra(node, &names.spectra())?) } else { None };
        let events = transport::events(node, &names.map())?;
        let keyframes = subscribe(&map_service, &names.map())?;
        let updates = subscribe(&updates_service, &names.updates())?;
        let spectra = match &spectra_service {
            Some(s) => Some(subscribe(s, &names.spectra())?),
            None => None,
        };
        let listener = events.listener_builder().create().map_err(|e| OpenError::listener(&names.map(), e))?;
        Ok(MapReader {
            keyframes,
            updates,
            spectra,
            listener,
            publishers: Publishers::new(node),
            impostor: None,
            _services: (map_service, updates_service, spectra_service, events),
        })
    }

    /// Waits up to `timeout` for map events; returns how many arrived (0: none).
    pub fn wait(&self, timeout: std::time::Duration) -> Result<u64, iceoryx2::port::listener::ListenerWaitError> {
        self.listener.timed_wait(|_| {}, timeout)
    }

    /// Applies every keyframe, then every spectra message, then every update waiting to
    /// `replica`, in that order (an update needs the keyframe it follows). Messages of
    /// another IPC version are counted in [`Drained::foreign_version`], messages another
    /// node than terraspecd's sent in [`Drained::impostors`]; neither is applied.
    pub fn drain_into(&mut self, replica: &mut MapReplica) -> Result<Drained, ReceiveError> {
        let mut drained = Drained::default();
        // Takes every waiting sample of `$port`, applying terraspecd's of this IPC version.
        macro_rules! take {
            ($port:expr, $apply:ident, $count:ident) => {
                while let Some(s) = $port.receive()? {
                    if let Verdict::Impostor(who) = self.publishers.judge(s.header().node_id()) {
                        drained.impostors += 1;
                        if self.impostor.as_deref() != Some(who.as_str()) {
                            self.impostor = Some(who.clone());
                        }
                    } else if s.user_header().version != IPC_VERSION {
                        drained.foreign_version = Some(s.user_header().version);
                    } else if replica.$apply(s.user_header(), s.payload()) == Applied::Rejected {
                        drained.rejected += 1;
                    } else {
                        drained.$count += 1;
                    }
                }
            };
        }
        take!(self.keyframes, apply_keyframe, keyframes);
        if let Some(spectra) = &self.spectra {
            take!(spectra, apply_spectra, spectra);
        }
        take!(self.updates, apply_update, updates);
        Ok(drained)
    }

    /// The last node other than terraspecd's whose map messages were refused, described
    /// (`node 'squatter'`); `None` while none was.
    pub fn impostor(&self) -> Option<&str> {
        self.impostor.as_deref()
    }
}

/// Which evidence service a port is on.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum EvidenceRoute {
    /// `<prefix>/fleet/own`: the daemon's own evidence, to the fleet process.
    Own,
    /// `<prefix>/remote`: other robots' evidence, from the fleet process to the daemon.
    Remote,
}

impl EvidenceRoute {
    fn open(self, node: &IpcNode, names: &ServiceNames) -> Result<(String, transport::EvidenceService), OpenError> {
        let name = match self {
            EvidenceRoute::Own => names.fleet_own(),
            EvidenceRoute::Remote => names.remote(),
        };
        let service = match self {
            EvidenceRoute::Own => transport::own_evidence(node, &name)?,
            EvidenceRoute::Remote => transport::remote_evidence(node, &name)?,
        };
        Ok((name, service))
    }
}

/// Why an evidence message did not go out.
#[derive(Debug, thiserror::Error)]
pub enum EvidenceSendError {
    /// More cells than the port was opened for.
    #[error("{cells} cells, more than the {max} the port was opened for")]
    TooLong {
        /// Cells offered.
        cells: usize,
        /// The port's limit.
        max: usize,
    },
    /// No shared memory for the message.
    #[error("loaning shared memory: {0:?}")]
    Loan(LoanError),
    /// The message was written but not delivered.
    #[error("sending: {0:?}")]
    Send(SendError),
}

/// Publishes evidence messages ([`crate::evidence`]) on one route, from memory allocated once.
pub struct EvidenceWriter {
    publisher: Publisher<Ipc, [EvidenceCell], EvidenceHeader>,
    max_cells: usize,
    _service: transport::EvidenceService,
}

impl EvidenceWriter {
    /// Opens `route` under `names` for messages of up to `max_cells` cells.
    pub fn open(
        node: &IpcNode,
        names: &ServiceNames,
        route: EvidenceRoute,
        max_cells: usize,
    ) -> Result<Self, OpenError> {
        let (name, service) = route.open(node, names)?;
        let max_cells = max_cells.max(1);
        let publisher = service
            .publisher_builder()
            .initial_max_slice_len(max_cells)
            .allocation_strategy(AllocationStrategy::Static)
            .create()
            .map_err(|e| OpenError::publisher(&name, e))?;
        Ok(EvidenceWriter { publisher, max_cells, _service: service })
    }

    /// Most cells one message may carry.
    pub fn max_cells(&self) -> usize {
        self.max_cells
    }

    /// Loans a message of `cells` cells, lets `fill` write them straight into shared memory
    /// and returns how many it wrote (at most `cells`), then sends `header` with
    /// `cell_count` set to that.
    pub fn send_with(
        &self,
        header: EvidenceHeader,
        cells: usize,
        fill: impl FnOnce(&mut [MaybeUninit<EvidenceCell>]) -> usize,
    ) -> Result<(), EvidenceSendError> {
        if cells > self.max_cells {
            return Err(EvidenceSendError::TooLong { cells, max: self.max_cells });
        }
        let mut sample = self.publisher.loan_slice_uninit(cells).map_err(EvidenceSendError::Loan)?;
        let written = fill(sample.payload_mut()).min(cells);
        for slot in &mut sample.payload_mut()[written..] {
            slot.write(EvidenceCell::default());
        }
        *sample.user_header_mut() = EvidenceHeader { cell_count: written as u32, ..header };
        // SAFETY: `fill` wrote the first `written` cells and the loop above the rest.
        unsafe { sample.assume_init() }.send().map_err(EvidenceSendError::Send)?;
        Ok(())
    }

    /// Sends `header` with a copy of `cells`.
    pub fn send(&self, header: EvidenceHeader, cells: &[EvidenceCell]) -> Result<(), EvidenceSendError> {
        self.send_with(header, cells.len(), |out| {
            out.write_copy_of_slice(cells);
            cells.len()
        })
    }

    /// Connects subscribers that joined since the last send.
    pub fn update_connections(&self) -> Result<(), ConnectionFailure> {
        self.publisher.update_connections()
    }
}

/// A received evidence message, in shared memory until dropped.
pub type EvidenceSample = iceoryx2::sample::Sample<Ipc, [EvidenceCell], EvidenceHeader>;

/// Receives evidence messages on one route.
pub struct EvidenceReader {
    subscriber: Subscriber<Ipc, [EvidenceCell], EvidenceHeader>,
    publishers: Publishers,
    _service: transport::EvidenceService,
}

impl EvidenceReader {
    /// Subscribes to `route` under `names`.
    pub fn open(node: &IpcNode, names: &ServiceNames, route: EvidenceRoute) -> Result<Self, OpenError> {
        let (name, service) = route.open(node, names)?;
        let subscriber = subscribe(&service, &name)?;
        Ok(EvidenceReader { subscriber, publishers: Publishers::new(node), _service: service })
    }

    /// The next waiting message (whatever it holds: the caller validates it).
    pub fn receive(&self) -> Result<Option<EvidenceSample>, ReceiveError> {
        self.subscriber.receive()
    }

    /// Whether terraspecd's node sent `sample` ([`crate::publisher`]): the fleet process
    /// shares only what the daemon published as its own.
    pub fn judge(&mut self, sample: &EvidenceSample) -> Verdict {
        self.publishers.judge(sample.header().node_id()).clone()
    }
}

/// A subscriber of pub/sub service `name`; every slot taken is [`OpenError::NoSlotLeft`]
/// with the service's limit.
fn subscribe<P: Debug + IceoryxSend + ?Sized, H: Debug + ZeroCopySend>(
    service: &publish_subscribe::PortFactory<Ipc, P, H>,
    name: &str,
) -> Result<Subscriber<Ipc, P, H>, OpenError> {
    let limit = service.static_config().max_subscribers();
    service.subscriber_builder().create().map_err(|e| OpenError::subscriber(name, limit, e))
}

/// The service of one [`Message`] type.
pub type MessageService<T> = publish_subscribe::PortFactory<Ipc, T, ()>;

/// A fixed-size message with a service of its own.
pub trait Message: Debug + Copy + ZeroCopySend + 'static {
    /// What it is, for errors ("stats report").
    const WHAT: &'static str;
    /// Its service's name under `names`.
    fn service_name(names: &ServiceNames) -> String;
    /// Opens (or creates) its service with the settings [`crate::transport`] gives it.
    fn open_service(node: &IpcNode, name: &str) -> Result<MessageService<Self>, OpenError>;
    /// The [`IPC_VERSION`] its writer speaks.
    fn version(&self) -> u32;
    /// The message with the writer's count of messages sent set, for the types that carry
    /// one ([`PoseStamped::sequence`], [`ContactSample::sequence`]); others are unchanged.
    fn numbered(self, _sequence: u32) -> Self {
        self
    }
}

macro_rules! message {
    ($type:ty, $what:literal, $name:ident, $opener:ident, numbered) => {
        message!($type, $what, $name, $opener, {
            fn numbered(self, sequence: u32) -> Self {
                Self { sequence, ..self }
            }
        });
    };
    ($type:ty, $what:literal, $name:ident, $opener:ident) => {
        message!($type, $what, $name, $opener, {});
    };
    ($type:ty, $what:literal, $name:ident, $opener:ident, { $($numbered:tt)* }) => {
        impl Message for $type {
            const WHAT: &'static str = $what;
            fn service_name(names: &ServiceNames) -> String {
                names.$name()
            }
            fn open_service(node: &IpcNode, name: &str) -> Result<MessageService<Self>, OpenError> {
                transport::$opener(node, name)
            }
            fn version(&self) -> u32 {
                self.version
            }
            $($numbered)*
        }
    };
}

message!(PoseStamped, "base pose", pose, poses, numbered);
message!(ContactSample, "contact sample", contact, contacts, numbered);
message!(StatsSample, "stats report", stats, stats);
message!(CorrectionTable, "friction-correction table", corrections, corrections);

/// Publishes messages of type `T`, numbering those that carry a sequence.
pub struct Writer<T: Message> {
    publisher: Publisher<Ipc, T, ()>,
    /// Messages sent so far (the next one is numbered one more).
    sent: std::cell::Cell<u32>,
    _service: MessageService<T>,
}

impl<T: Message> Writer<T> {
    /// Opens `T`'s service under `names` and a publisher on it.
    pub fn open(node: &IpcNode, names: &ServiceNames) -> Result<Self, OpenError> {
        let name = T::service_name(names);
        let service = T::open_service(node, &name)?;
        let publisher = service.publisher_builder().create().map_err(|e| OpenError::publisher(&name, e))?;
        Ok(Writer { publisher, sent: std::cell::Cell::new(0), _service: service })
    }

    /// Sends a copy of `message`, numbered with this writer's count (from 1, skipping 0
    /// when it wraps) where the type carries one.
    pub fn send(&self, message: T) -> Result<(), SendError> {
        let sequence = self.sent.get().checked_add(1).unwrap_or(1);
        self.publisher.send_copy(message.numbered(sequence))?;
        self.sent.set(sequence);
        Ok(())
    }

    /// Connects subscribers that joined since the last send (a service with history hands
    /// them the last message).
    pub fn update_connections(&self) -> Result<(), ConnectionFailure> {
        self.publisher.update_connections()
    }
}

/// A message of another IPC version, or a failed receive.
#[derive(Debug, thiserror::Error)]
pub enum ReadError {
    /// The writer speaks another IPC version.
    #[error("a {what} of IPC version {version} (this side speaks {IPC_VERSION})")]
    Foreign {
        /// What was read.
        what: &'static str,
        /// The version it carried.
        version: u32,
    },
    /// iceoryx2 could not receive.
    #[error("receiving: {0:?}")]
    Receive(ReceiveError),
}

/// Receives messages of type `T`.
pub struct Reader<T: Message> {
    subscriber: Subscriber<Ipc, T, ()>,
    _service: MessageService<T>,
}

impl<T: Message> Reader<T> {
    /// Opens `T`'s service under `names` and a subscriber on it.
    pub fn open(node: &IpcNode, names: &ServiceNames) -> Result<Self, OpenError> {
        let name = T::service_name(names);
        let service = T::open_service(node, &name)?;
        let subscriber = subscribe(&service, &name)?;
        Ok(Reader { subscriber, _service: service })
    }

    /// The next waiting message, copied out of shared memory (whatever its version: the
    /// caller judges it).
    pub fn receive(&self) -> Result<Option<T>, ReceiveError> {
        Ok(self.subscriber.receive()?.map(|sample| *sample.payload()))
    }

    /// The next waiting message and the id of the iceoryx2 publisher that sent it (set by
    /// iceoryx2 in the sample's header, not by the message's own fields).
    pub fn receive_from(&self) -> Result<Option<(T, u128)>, ReceiveError> {
        Ok(self.subscriber.receive()?.map(|sample| (*sample.payload(), sample.header().publisher_id().value())))
    }

    /// The newest waiting message, the older ones dropped; one of another IPC version is
    /// an error.
    pub fn latest(&self) -> Result<Option<T>, ReadError> {
        let mut latest = None;
        while let Some(message) = self.receive().map_err(ReadError::Receive)? {
            if message.version() != IPC_VERSION {
                return Err(ReadError::Foreign { what: T::WHAT, version: message.version() });
            }
            latest = Some(message);
        }
        Ok(latest)
    }
}

/// The query service's client side.
pub type QueryClientPort = iceoryx2::port::client::Client<Ipc, QueryRequest, (), QueryResponse, ()>;
/// The query service's server side.
pub type QueryServerPort = iceoryx2::port::server::Server<Ipc, QueryRequest, (), QueryResponse, ()>;

/// A port of the query service: a planner's client or the daemon's one server.
pub struct Query<P> {
    port: P,
    _service: transport::QueryService,
}

impl<P> Query<P> {
    /// The port.
    pub fn port(&self) -> &P {
        &self.port
    }
}

impl Query<QueryClientPort> {
    /// A client of the query service under `names`.
    pub fn client(node: &IpcNode, names: &ServiceNames) -> Result<Self, OpenError> {
        let service = transport::query(node, &names.query())?;
        let port = service.client_builder().create().map_err(|e| OpenError::client(&names.query(), e))?;
        Ok(Query { port, _service: service })
    }
}

impl Query<QueryServerPort> {
    /// The query service's only server (the daemon's).
    pub fn server(node: &IpcNode, names: &ServiceNames) -> Result<Self, OpenError> {
        let service = transport::query(node, &names.query())?;
        let port = service.server_builder().create().map_err(|e| OpenError::server(&names.query(), e))?;
        Ok(Query { port, _service: service })
    }
}

/// A synthetic world's ground truth: the camera's publisher or a scorer's subscriber.
pub struct Truth<P> {
    port: P,
    _service: transport::TruthService,
}

impl<P> Truth<P> {
    /// The port.
    pub fn port(&self) -> &P {
        &self.port
    }
}

impl Truth<Publisher<Ipc, [TruthCell], TruthHeader>> {
    /// The truth publisher of a world of `cells` cells.
    pub fn writer(node: &IpcNode, names: &ServiceNames, cells: usize) -> Result<Self, OpenError> {
        let service = transport::truth(node, &names.truth())?;
        let port = service
            .publisher_builder()
            .initial_max_slice_len(cells.max(1))
            .create()
            .map_err(|e| OpenError::publisher(&names.truth(), e))?;
        Ok(Truth { port, _service: service })
    }
}

impl Truth<Subscriber<Ipc, [TruthCell], TruthHeader>> {
    /// A subscriber to the ground truth.
    pub fn reader(node: &IpcNode, names: &ServiceNames) -> Result<Self, OpenError> {
        let service = transport::truth(node, &names.truth())?;
        let port = subscribe(&service, &names.truth())?;
        Ok(Truth { port, _service: service })
    }
}
