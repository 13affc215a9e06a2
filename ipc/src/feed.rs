//! The one planner-side map client: a [`MapReader`] applied to a [`MapReplica`], telling
//! when the map changed and waiting, bounded, for the next one.
//!
//! The CLI, the test planner and the C ABI are all built on [`MapFeed`]; each decides
//! itself what a malformed or foreign message means to its user (an error, an assertion,
//! an error code once no map of this version arrived), from the counts in
//! [`MapFeed::received`].

use std::time::{Duration, Instant};

use iceoryx2::port::listener::ListenerWaitError;
use iceoryx2::port::ReceiveError;

use crate::ports::{Drained, MapReader};
use crate::replica::MapReplica;
use crate::services::ServiceNames;
use crate::transport::{IpcNode, OpenError};

/// The longest a wait sleeps on the map event before it polls the subscribers again, so a
/// publisher that does not notify (or a lost event) delays a map by at most this.
const POLL_PAUSE: Duration = Duration::from_millis(10);

/// Why a feed could not take or wait for the map.
#[derive(Debug, thiserror::Error)]
pub enum FeedError {
    /// Receiving a keyframe, update or spectra sample failed.
    #[error("receiving the map: {0:?}")]
    Receive(ReceiveError),
    /// Waiting on the map event failed.
    #[error("waiting for a map event: {0:?}")]
    Wait(ListenerWaitError),
}

/// A planner's live view of the published map.
pub struct MapFeed {
    reader: MapReader,
    replica: MapReplica,
    /// (epoch, sequence, spectra in) of the map the last [`MapFeed::poll`] reported.
    shown: Option<(u64, u64, bool)>,
    received: Drained,
}

impl MapFeed {
    /// Subscribes to the map under `names`; `spectra` adds the keyframes' spectra.
    pub fn open(node: &IpcNode, names: &ServiceNames, spectra: bool) -> Result<MapFeed, OpenError> {
        let reader = MapReader::open(node, names, spectra)?;
        Ok(MapFeed { reader, replica: MapReplica::new(), shown: None, received: Drained::default() })
    }

    /// Applies every waiting message; true when the map (its epoch, sequence, or whether
    /// its spectra are in) differs from the one the last `true` reported.
    pub fn poll(&mut self) -> Result<bool, FeedError> {
        let drained = self.reader.drain_into(&mut self.replica).map_err(FeedError::Receive)?;
        self.received.keyframes += drained.keyframes;
        self.received.spectra += drained.spectra;
        self.received.updates += drained.updates;
        self.received.rejected += drained.rejected;
        self.received.foreign_version = drained.foreign_version.or(self.received.foreign_version);
        self.received.impostors += drained.impostors;
        let Some(header) = self.replica.header() else { return Ok(false) };
        let now = (header.epoch, header.sequence, self.replica.has_spectra());
        if self.shown == Some(now) {
            return Ok(false);
        }
        self.shown = Some(now);
        Ok(true)
    }

    /// Polls until the map changes or `timeout` passes; true when it changed. Sleeps on
    /// the map event between polls, so a notified map is seen at once.
    pub fn wait_change(&mut self, timeout: Duration) -> Result<bool, FeedError> {
        let deadline = Instant::now() + timeout;
        loop {
            if self.poll()? {
                return Ok(true);
            }
            let left = deadline.saturating_duration_since(Instant::now());
            if left.is_zero() {
                return Ok(false);
            }
            self.reader.wait(left.min(POLL_PAUSE)).map_err(FeedError::Wait)?;
        }
    }

    /// Waits up to `timeout` for a map event without applying anything; true when one
    /// arrived.
    pub fn wait_event(&self, timeout: Duration) -> Result<bool, FeedError> {
        Ok(self.reader.wait(timeout).map_err(FeedError::Wait)? > 0)
    }

    /// The map as applied so far (empty until the first keyframe of this IPC version).
    pub fn replica(&self) -> &MapReplica {
        &self.replica
    }

    /// Every message taken since the feed opened: counts, and the version of the last one
    /// of another IPC version.
    pub fn received(&self) -> &Drained {
        &self.received
    }

    /// The last node other than terraspecd's whose map messages were refused
    /// ([`MapReader::impostor`]).
    pub fn impostor(&self) -> Option<&str> {
        self.reader.impostor()
    }
}

#[cfg(test)]
mod tests {
    use iceoryx2::port::update_connections::UpdateConnections;

    use super::*;
    use crate::map::{Cell, MapHeader};
    use crate::publisher::DAEMON_NODE;
    use crate::transport;
    use crate::IPC_VERSION;

    fn prefix(test: &str) -> String {
        format!("terraspec-feedtest-{}-{test}", std::process::id())
    }

    fn header(sequence: u64, version: u32) -> MapHeader {
        MapHeader {
            version,
            width: 4,
            height: 3,
            cell_count: 12,
            resolution: 0.5,
            epoch: 7,
            sequence,
            ..MapHeader::default()
        }
    }

    /// A keyframe publisher on `names`' map from a node named `node_name`, and a function
    /// sending one keyframe with header `h` through it.
    fn keyframe_sender(names: &ServiceNames, node_name: &str) -> (impl Sized, impl Fn(MapHeader)) {
        let node = transport::create_node(node_name).unwrap();
        let service = transport::map(&node, &names.map()).unwrap();
        let publisher = service.publisher_builder().initial_max_slice_len(12).create().unwrap();
        publisher.update_connections().unwrap();
        let send = move |h: MapHeader| {
            let mut s = publisher.loan_slice(12).unwrap();
            *s.user_header_mut() = h;
            s.payload_mut().copy_from_slice(&[Cell::default(); 12]);
            s.send().unwrap();
        };
        ((node, service), send)
    }

    #[test]
    fn a_feed_reports_each_new_map_once_and_counts_foreign_ones() {
        let names = ServiceNames::new(&prefix("once"));
        let node = transport::create_node("feed-test").unwrap();
        let mut feed = MapFeed::open(&node, &names, false).unwrap();
        let (_daemon, send) = keyframe_sender(&names, DAEMON_NODE);
        assert!(!feed.wait_change(Duration::from_millis(30)).unwrap(), "nothing sent yet");
        send(header(1, IPC_VERSION));
        assert!(feed.wait_change(Duration::from_secs(5)).unwrap());
        assert!(!feed.poll().unwrap(), "the same map is not reported twice");
        assert_eq!(feed.replica().header().map(|h| h.sequence), Some(1));
        send(header(2, IPC_VERSION + 1));
        assert!(!feed.wait_change(Duration::from_millis(50)).unwrap(), "a foreign map is not applied");
        assert_eq!((feed.received().keyframes, feed.received().foreign_version), (1, Some(IPC_VERSION + 1)));
        send(header(3, IPC_VERSION));
        assert!(feed.wait_change(Duration::from_secs(5)).unwrap());
        assert_eq!(feed.replica().header().map(|h| h.sequence), Some(3));
    }

    #[test]
    fn a_map_another_node_publishes_with_terraspecs_exact_settings_is_refused_and_named() {
        let names = ServiceNames::new(&prefix("impostor"));
        let node = transport::create_node("feed-test").unwrap();
        let mut feed = MapFeed::open(&node, &names, false).unwrap();
        let (squatter, send) = keyframe_sender(&names, "squatter");
        send(header(1, IPC_VERSION));
        assert!(!feed.wait_change(Duration::from_millis(100)).unwrap(), "a squatter's map is not applied");
        assert!(feed.replica().header().is_none());
        assert_eq!((feed.received().keyframes, feed.received().impostors), (0, 1));
        assert_eq!(feed.impostor(), Some("node 'squatter'"));
        // Once the squatter is gone, terraspecd's map is applied.
        drop(send);
        drop(squatter);
        let (_daemon, send) = keyframe_sender(&names, DAEMON_NODE);
        send(header(2, IPC_VERSION));
        assert!(feed.wait_change(Duration::from_secs(5)).unwrap());
        assert_eq!(feed.replica().header().map(|h| h.sequence), Some(2));
    }
}
