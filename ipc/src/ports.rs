//! Typed ports for the roles every side plays: a camera publishing frames (with the event
//! that wakes the daemon for each) and a planner reading the published map into a
//! [`MapReplica`]. Each port owns the services it opened ([`crate::transport`], where every
//! service's settings live), so the synthetic camera, the C ABI, the CLI and the tests open
//! them one way.

use std::mem::MaybeUninit;

use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::port::{LoanError, ReceiveError, SendError};
use iceoryx2::prelude::AllocationStrategy;

use crate::frame::FrameHeader;
use crate::map::{Cell, CellUpdate, MapHeader, SpectraHeader};
use crate::replica::{Applied, MapReplica};
use crate::services::ServiceNames;
use crate::transport::{self, EventNotifier, EventService, FramePublisher, FrameService, Ipc, IpcNode, OpenError};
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
        let notifier = events.notifier_builder().create().map_err(|e| OpenError::new(&name, e))?;
        Ok(FrameWriter { publisher, notifier, _services: (service, events) })
    }

    /// Loans a frame of `len` bytes, lets `fill` write every byte, then stamps it with
    /// `header()` (a camera stamps a frame when it is exposed, which may be while `fill`
    /// runs), sends it and wakes the daemon.
    pub fn send<E: From<FrameSendError>>(
        &self,
        len: usize,
        fill: impl FnOnce(&mut [MaybeUninit<u8>]),
        header: impl FnOnce() -> Result<FrameHeader, E>,
    ) -> Result<(), E> {
        let mut sample = self.publisher.loan_slice_uninit(len).map_err(FrameSendError::Loan)?;
        fill(sample.payload_mut());
        *sample.user_header_mut() = header()?;
        // SAFETY: `fill` wrote every byte of the payload (its contract above).
        unsafe { sample.assume_init() }.send().map_err(FrameSendError::Send)?;
        self.notifier.notify().map_err(FrameSendError::Notify)?;
        Ok(())
    }

    /// The publisher itself, for tests that send what no honest camera would.
    pub fn publisher(&self) -> &FramePublisher {
        &self.publisher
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
}

/// A planner's subscription to the published map: keyframes, updates and, when asked
/// for, the keyframes' spectra.
pub struct MapReader {
    keyframes: Subscriber<Ipc, [Cell], MapHeader>,
    updates: Subscriber<Ipc, [CellUpdate], MapHeader>,
    spectra: Option<Subscriber<Ipc, [f32], SpectraHeader>>,
    _services: (transport::MapService, transport::UpdatesService, Option<transport::SpectraService>),
}

impl MapReader {
    /// Subscribes to the map under `names`; `spectra` adds the per-cell spectra.
    pub fn open(node: &IpcNode, names: &ServiceNames, spectra: bool) -> Result<Self, OpenError> {
        let map_service = transport::map(node, &names.map())?;
        let updates_service = transport::updates(node, &names.updates())?;
        let spectra_service = if spectra { Some(transport::spectra(node, &names.spectra())?) } else { None };
        let subscriber_error = |name: String| move |e| OpenError::new(&name, e);
        let keyframes = map_service.subscriber_builder().create().map_err(subscriber_error(names.map()))?;
        let updates = updates_service.subscriber_builder().create().map_err(subscriber_error(names.updates()))?;
        let spectra = match &spectra_service {
            Some(s) => Some(s.subscriber_builder().create().map_err(subscriber_error(names.spectra()))?),
            None => None,
        };
        Ok(MapReader { keyframes, updates, spectra, _services: (map_service, updates_service, spectra_service) })
    }

    /// Applies every keyframe, then every spectra message, then every update waiting to
    /// `replica`, in that order (an update needs the keyframe it follows). Messages of
    /// another IPC version are counted in [`Drained::foreign_version`], never applied.
    pub fn drain_into(&self, replica: &mut MapReplica) -> Result<Drained, ReceiveError> {
        let mut drained = Drained::default();
        // Takes every waiting sample of `$port`, applying those of this IPC version.
        macro_rules! take {
            ($port:expr, $apply:ident, $count:ident) => {
                while let Some(s) = $port.receive()? {
                    if s.user_header().version != IPC_VERSION {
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
}
