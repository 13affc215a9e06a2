//! The CLI's side of the IPC contract: one node per process, services opened through
//! `terraspec_ipc::transport`, and waits that are always bounded by `--timeout`.
//!
//! A missing daemon, a wrong prefix and an incompatible IPC version all surface as a
//! [`DaemonError`], which `main` turns into a one-line message and exit code 2.

use std::fmt::Debug;
use std::thread::sleep;
use std::time::{Duration, Instant};

use anyhow::{anyhow, bail, Context, Result};
use iceoryx2::port::subscriber::Subscriber;
use terraspec_ipc::correction::CorrectionTable;
use terraspec_ipc::ports::{Message, Query, ReadError, Reader, Truth};
use terraspec_ipc::query::{QueryRequest, QueryResponse};
use terraspec_ipc::services::ServiceNames;
use terraspec_ipc::stats::StatsSample;
use terraspec_ipc::transport::{self, Ipc, IpcNode, OpenError};
use terraspec_ipc::truth::{TruthCell, TruthHeader};
use terraspec_ipc::IPC_VERSION;

use terraspec_eval::{MapCopy, TruthGrid};

/// Pause between polls of a subscriber or pending response: short enough that a reply is
/// seen within a frame of a 60 Hz terminal, long enough not to spin a core.
const POLL_PAUSE: Duration = Duration::from_millis(10);
/// How long to wait for spectra once a map arrived: the daemon publishes them in the same
/// cycle and history hands them over at once, so a daemon without spectra costs only this.
const SPECTRA_GRACE: Duration = Duration::from_millis(250);
/// How long to wait for ground truth, which only the synthetic camera publishes: a new
/// subscriber gets the latest grid when the camera next publishes or refreshes its ports.
pub const TRUTH_GRACE: Duration = Duration::from_secs(2);

/// Why the daemon cannot be used; `main` exits with code 2 for these.
#[derive(Debug, thiserror::Error)]
pub enum DaemonError {
    /// Nothing answered on the prefix within the timeout.
    #[error("no terraspecd is publishing on prefix '{prefix}' (no {what} within {timeout:?}): start it with `terraspecd` or pass --prefix")]
    NotReachable {
        /// The service prefix tried.
        prefix: String,
        /// What was waited for.
        what: &'static str,
        /// How long.
        timeout: Duration,
    },
    /// The service exists but is not terraspecd's: another process created it with other
    /// settings (a squatter, or a build of another contract).
    #[error("on prefix '{prefix}': {detail}: stop the process that created it, or pass another --prefix")]
    NotOurs {
        /// The service prefix.
        prefix: String,
        /// What differed.
        detail: String,
    },
    /// Every slot of a service is taken: too many readers on this host, or a hog.
    #[error("terraspecd on prefix '{prefix}' has no slot left for this reader: {detail}")]
    NoSlotLeft {
        /// The service prefix.
        prefix: String,
        /// Which service and port, and the limit.
        detail: String,
    },
    /// The daemon speaks another version of the IPC contract.
    #[error("terraspecd on prefix '{prefix}' speaks an incompatible IPC version ({detail}): use a terraspec CLI from the same release as the daemon")]
    Incompatible {
        /// The service prefix.
        prefix: String,
        /// What differed.
        detail: String,
    },
}

/// The process's node and the daemon's service names.
pub struct Connection {
    node: IpcNode,
    names: ServiceNames,
    timeout: Duration,
}

impl Connection {
    /// Creates this process's node for the daemon on `prefix`; waits are bounded by `timeout`.
    pub fn open(prefix: &str, timeout: Duration) -> Result<Self> {
        let node = transport::create_node("terraspec-cli").context("cannot create an iceoryx2 node")?;
        Ok(Connection { node, names: ServiceNames::new(prefix), timeout })
    }

    /// The daemon's service names.
    pub fn names(&self) -> &ServiceNames {
        &self.names
    }

    /// The `--timeout` bound for waits on the daemon.
    pub fn timeout(&self) -> Duration {
        self.timeout
    }

    /// Opens a live feed of the published map, its spectra and map events.
    pub fn map_feed(&self) -> Result<MapFeed> {
        let feed = terraspec_ipc::feed::MapFeed::open(&self.node, &self.names, true).map_err(|e| self.open_error(e))?;
        Ok(MapFeed { feed, prefix: self.names.prefix().to_string() })
    }

    /// Waits for the latest map (with spectra when the daemon publishes them).
    pub fn latest_map(&self) -> Result<MapCopy> {
        let mut feed = self.map_feed()?;
        let map = feed.wait_first(self.timeout)?;
        if map.spectra.is_some() {
            return Ok(map);
        }
        let deadline = Instant::now() + SPECTRA_GRACE.min(self.timeout);
        Ok(poll_until(deadline, || Ok(feed.try_latest()?.filter(|s| s.spectra.is_some())))?.unwrap_or(map))
    }

    /// Opens a feed of the newest `T` the daemon publishes.
    fn latest_feed<T: Message>(&self) -> Result<LatestFeed<T>> {
        let reader = Reader::open(&self.node, &self.names).map_err(|e| self.open_error(e))?;
        Ok(LatestFeed { reader, prefix: self.names.prefix().to_string() })
    }

    /// Opens a feed of the daemon's stats reports.
    pub fn stats_feed(&self) -> Result<StatsFeed> {
        self.latest_feed()
    }

    /// Waits up to `wait` for the daemon's friction-correction table; `None` when none
    /// arrived.
    pub fn corrections_within(&self, wait: Duration) -> Result<Option<CorrectionTable>> {
        let feed: LatestFeed<CorrectionTable> = self.latest_feed()?;
        poll_until(Instant::now() + wait, || feed.latest())
    }

    /// Waits for the latest stats report.
    pub fn latest_stats(&self) -> Result<StatsSample> {
        self.stats_within(self.timeout)?.ok_or_else(|| self.not_reachable("stats report"))
    }

    /// Waits up to `wait` for the latest stats report; `None` when none arrived.
    pub fn stats_within(&self, wait: Duration) -> Result<Option<StatsSample>> {
        let feed = self.stats_feed()?;
        poll_until(Instant::now() + wait, || feed.latest())
    }

    /// A live subscription to the ground truth of a synthetic world.
    pub fn truth_feed(&self) -> Result<TruthFeed> {
        let subscriber = Truth::reader(&self.node, &self.names).map_err(|e| self.open_error(e))?;
        Ok(TruthFeed { subscriber, prefix: self.names.prefix().to_string() })
    }

    /// Waits up to `wait` for the ground-truth grid; `None` when nobody publishes one.
    pub fn truth(&self, wait: Duration) -> Result<Option<TruthGrid>> {
        let feed = self.truth_feed()?;
        poll_until(Instant::now() + wait, || feed.latest())
    }

    /// Sends `request` on the query service and waits for the daemon's answer.
    pub fn query(&self, request: QueryRequest) -> Result<QueryResponse> {
        let client = Query::client(&self.node, &self.names).map_err(|e| self.open_error(e))?;
        let pending = client.port().send_copy(request).map_err(port_error).context("sending query")?;
        let deadline = Instant::now() + self.timeout;
        let response = poll_until(deadline, || {
            Ok(pending.receive().map_err(port_error).context("receiving query response")?.map(|r| *r.payload()))
        })?
        .ok_or_else(|| self.not_reachable("query response"))?;
        if response.version != IPC_VERSION {
            return Err(self.incompatible("query response", response.version));
        }
        Ok(response)
    }

    fn not_reachable(&self, what: &'static str) -> anyhow::Error {
        DaemonError::NotReachable { prefix: self.names.prefix().into(), what, timeout: self.timeout }.into()
    }

    fn incompatible(&self, what: &str, version: u32) -> anyhow::Error {
        incompatible(self.names.prefix(), what, version)
    }

    /// An open failure; a type or attribute mismatch means the other side was built against
    /// another contract, which the user fixes by matching versions, not by retrying.
    fn open_error(&self, e: OpenError) -> anyhow::Error {
        let prefix = self.names.prefix().into();
        if matches!(e, OpenError::ForeignService { .. }) {
            DaemonError::NotOurs { prefix, detail: e.to_string() }.into()
        } else if matches!(e, OpenError::NoSlotLeft { .. }) {
            DaemonError::NoSlotLeft { prefix, detail: e.to_string() }.into()
        } else if e.is_incompatible() {
            DaemonError::Incompatible { prefix, detail: e.to_string() }.into()
        } else {
            anyhow::Error::new(e)
        }
    }
}

fn incompatible(prefix: &str, what: &str, version: u32) -> anyhow::Error {
    let detail = format!("{what} has version {version}, this CLI speaks {IPC_VERSION}");
    DaemonError::Incompatible { prefix: prefix.into(), detail }.into()
}

/// iceoryx2's port errors, formatted with their variant names.
fn port_error<E: Debug>(e: E) -> anyhow::Error {
    anyhow!("{e:?}")
}

/// Calls `poll` until it yields a value or `deadline` passes.
fn poll_until<T>(deadline: Instant, mut poll: impl FnMut() -> Result<Option<T>>) -> Result<Option<T>> {
    loop {
        if let Some(v) = poll()? {
            return Ok(Some(v));
        }
        let now = Instant::now();
        if now >= deadline {
            return Ok(None);
        }
        sleep(POLL_PAUSE.min(deadline - now));
    }
}

/// A live subscription to the map (keyframes, their spectra, updates and the map event),
/// as row-major copies.
pub struct MapFeed {
    feed: terraspec_ipc::feed::MapFeed,
    prefix: String,
}

impl MapFeed {
    /// The map as of the newest message received, when it changed since the last call:
    /// row-major cells, with spectra once a keyframe's are in. A message of another IPC
    /// version, a malformed one or one another node than terraspecd's sent is an error.
    pub fn try_latest(&mut self) -> Result<Option<MapCopy>> {
        let changed = self.feed.poll()?;
        let received = self.feed.received();
        if let (Some(who), true) = (self.feed.impostor(), received.impostors > 0) {
            let detail = format!("not terraspecd's map: it is published by {who}, not terraspecd; refusing it");
            return Err(DaemonError::NotOurs { prefix: self.prefix.clone(), detail }.into());
        }
        if let Some(version) = received.foreign_version {
            return Err(incompatible(&self.prefix, "map", version));
        }
        if received.rejected > 0 {
            bail!(
                "{} malformed map messages (cells that do not fill the window, or an unknown order)",
                received.rejected
            );
        }
        let replica = self.feed.replica();
        let Some(header) = replica.row_major_header().filter(|_| changed) else { return Ok(None) };
        let mut cells = Vec::new();
        replica.row_major(&mut cells);
        let mut map = MapCopy::from_sample(&header, &cells);
        if let Some((h, values)) = replica.row_major_spectra() {
            map.attach_spectra(&h, &values);
        }
        Ok(Some(map))
    }

    /// Waits up to `timeout` for a map event; returns whether one arrived.
    pub fn wait_event(&self, timeout: Duration) -> Result<bool> {
        Ok(self.feed.wait_event(timeout)?)
    }

    /// Waits up to `timeout` for the first map.
    pub fn wait_first(&mut self, timeout: Duration) -> Result<MapCopy> {
        let deadline = Instant::now() + timeout;
        poll_until(deadline, || self.try_latest())?
            .ok_or_else(|| DaemonError::NotReachable { prefix: self.prefix.clone(), what: "map", timeout }.into())
    }
}

/// A live subscription to the ground truth.
pub struct TruthFeed {
    subscriber: Truth<Subscriber<Ipc, [TruthCell], TruthHeader>>,
    prefix: String,
}

impl TruthFeed {
    /// The newest truth grid received since the last call.
    pub fn latest(&self) -> Result<Option<TruthGrid>> {
        let mut latest = None;
        while let Some(s) = self.subscriber.port().receive().map_err(port_error).context("receiving truth")? {
            if s.user_header().version != IPC_VERSION {
                return Err(incompatible(&self.prefix, "truth", s.user_header().version));
            }
            latest = Some(TruthGrid { header: *s.user_header(), cells: s.payload().to_vec() });
        }
        Ok(latest)
    }
}

/// A live subscription to a report service, keeping only the newest report.
pub struct LatestFeed<T: Message> {
    reader: Reader<T>,
    prefix: String,
}

/// A live subscription to stats reports.
pub type StatsFeed = LatestFeed<StatsSample>;

impl<T: Message> LatestFeed<T> {
    /// The newest report received since the last call.
    pub fn latest(&self) -> Result<Option<T>> {
        self.reader.latest().map_err(|e| match e {
            ReadError::Foreign { what, version } => incompatible(&self.prefix, what, version),
            ReadError::Receive(e) => port_error(e).context(format!("receiving a {}", T::WHAT)),
        })
    }
}

#[cfg(test)]
mod tests {
    use std::thread;

    use terraspec_ipc::query::QueryStatus;

    use super::*;

    /// A service prefix no other test or daemon uses.
    fn prefix(test: &str) -> String {
        format!("terraspec-clitest-{}-{test}", std::process::id())
    }

    fn daemon_error(e: anyhow::Error) -> DaemonError {
        e.downcast::<DaemonError>().expect("a DaemonError")
    }

    /// A fake daemon thread publishing `map` and its spectra once, then refreshing its
    /// connections (which hands history to late subscribers, as the daemon's cycle does)
    /// until the returned sender is dropped.
    fn fake_daemon(prefix: &str, map: MapCopy) -> (std::sync::mpsc::Sender<()>, thread::JoinHandle<()>) {
        use iceoryx2::port::update_connections::UpdateConnections;
        let names = ServiceNames::new(prefix);
        let (stop_tx, stop) = std::sync::mpsc::channel::<()>();
        let handle = thread::spawn(move || {
            let node = transport::create_node(terraspec_ipc::publisher::DAEMON_NODE).unwrap();
            let service = transport::map(&node, &names.map()).unwrap();
            let publisher = service.publisher_builder().initial_max_slice_len(map.cells.len()).create().unwrap();
            // Both services open before either message goes out, as the daemon opens its
            // services at start: a reader that sees the map finds the spectra service.
            let spectra = map.spectra.as_ref().unwrap();
            let s_service = transport::spectra(&node, &names.spectra()).unwrap();
            let s_publisher =
                s_service.publisher_builder().initial_max_slice_len(spectra.values.len()).create().unwrap();
            let mut sample = publisher.loan_slice(map.cells.len()).unwrap();
            *sample.user_header_mut() = map.header;
            sample.payload_mut().copy_from_slice(&map.cells);
            sample.send().unwrap();
            let mut s_sample = s_publisher.loan_slice(spectra.values.len()).unwrap();
            *s_sample.user_header_mut() = spectra.header;
            s_sample.payload_mut().copy_from_slice(&spectra.values);
            s_sample.send().unwrap();
            while stop.recv_timeout(POLL_PAUSE) == Err(std::sync::mpsc::RecvTimeoutError::Timeout) {
                publisher.update_connections().unwrap();
                s_publisher.update_connections().unwrap();
            }
        });
        (stop_tx, handle)
    }

    #[test]
    fn no_daemon_is_a_bounded_not_reachable_error() {
        let conn = Connection::open(&prefix("absent"), Duration::from_millis(100)).unwrap();
        let started = Instant::now();
        match daemon_error(conn.latest_map().unwrap_err()) {
            DaemonError::NotReachable { what, .. } => assert_eq!(what, "map"),
            other => panic!("{other}"),
        }
        assert!(started.elapsed() < Duration::from_secs(5), "the wait is not bounded");
        let err = daemon_error(conn.query(QueryRequest::world(0.0, 0.0)).unwrap_err()).to_string();
        assert!(err.contains("no query response within 100ms"), "{err}");
        assert!(conn.truth(Duration::from_millis(20)).unwrap().is_none());
    }

    #[test]
    fn latest_map_returns_the_published_map_with_spectra() {
        let p = prefix("map");
        let expected = MapCopy::synthetic(6, 4, &["asphalt", "grass"], 3);
        let (stop, daemon) = fake_daemon(&p, expected.clone());
        let got = Connection::open(&p, Duration::from_secs(5)).unwrap().latest_map();
        drop(stop);
        daemon.join().unwrap();
        assert_eq!(got.unwrap(), expected);
    }

    #[test]
    fn another_ipc_version_is_reported_as_incompatible() {
        let p = prefix("version");
        let mut map = MapCopy::synthetic(2, 2, &["a"], 1);
        map.header.version = IPC_VERSION + 1;
        let (stop, daemon) = fake_daemon(&p, map);
        let got = Connection::open(&p, Duration::from_secs(5)).unwrap().latest_map();
        drop(stop);
        daemon.join().unwrap();
        assert!(matches!(daemon_error(got.unwrap_err()), DaemonError::Incompatible { .. }));
    }

    #[test]
    fn query_is_answered_by_a_server_in_another_thread() {
        let p = prefix("query");
        let names = ServiceNames::new(&p);
        let (ready_tx, ready) = std::sync::mpsc::channel();
        let server = thread::spawn(move || {
            let node = transport::create_node("fake-daemon").unwrap();
            let service = transport::query(&node, &names.query()).unwrap();
            let server = service.server_builder().create().unwrap();
            ready_tx.send(()).unwrap();
            let deadline = Instant::now() + Duration::from_secs(5);
            while Instant::now() < deadline {
                if let Some(active) = server.receive().unwrap() {
                    let req = *active.payload();
                    let status = QueryStatus::Ok as u32;
                    active
                        .send_copy(QueryResponse { status, centre_x: req.x, centre_y: req.y, ..Default::default() })
                        .unwrap();
                    return true;
                }
                sleep(POLL_PAUSE);
            }
            false
        });
        ready.recv_timeout(Duration::from_secs(5)).expect("the server started");
        let conn = Connection::open(&p, Duration::from_secs(5)).unwrap();
        let response = conn.query(QueryRequest::world(1.5, -2.5)).unwrap();
        assert!(server.join().unwrap(), "the server saw no request");
        assert_eq!((response.centre_x, response.centre_y), (1.5, -2.5));
    }
}
