//! The fleet process's loop: the daemon's own evidence (`<prefix>/fleet/own`) out to Zenoh,
//! other robots' evidence from Zenoh in to the daemon (`<prefix>/remote`).
//!
//! Key expressions under `terraspec/<fleet>/<robot>/`:
//! - `cells`: each own update, as it comes ([`crate::wire`], not compressed);
//! - `keyframe`: a queryable answering with the latest own keyframe (deflated), for late
//!   joiners, restarts and gaps;
//! - `alive`: a liveliness token while the process runs;
//! - `cell?x=<m>;y=<m>`: a queryable answering with this robot's published cell at a map
//!   point (JSON, [`CellAnswer`]), asked of the daemon's query service; `terraspec-fleet
//!   query` (and `terraspec query --fleet`) asks every robot at once.
//!
//! Inbound samples wait in a bounded ring (the oldest dropped), are judged by
//! [`crate::wire::decode`] and by the message's own robot and fleet (a sample must come from
//! the key of the robot it names), shifted by the peer's configured offset and handed on;
//! the daemon judges every cell again. A robot seen for the first time, one that restarted
//! (a new epoch) or one whose message counter skipped is asked for its keyframe, at most
//! once per `share.keyframe-request-interval-ms`. Nothing here blocks on the network: a
//! stalled peer costs queue space, never the daemon's time.

use std::collections::BTreeMap;
use std::sync::{mpsc, Arc, Mutex};
use std::time::{Duration, Instant};

use serde::Serialize;
use terraspec_ipc::evidence::{
    EvidenceCell, EvidenceHeader, EvidenceKind, RemoteRejection, MAX_EVIDENCE_CELLS, ROBOT_NAME_LEN,
};
use terraspec_ipc::map::provenance;
use terraspec_ipc::ports::{EvidenceReader, EvidenceRoute, EvidenceSample, EvidenceWriter, Query, QueryClientPort};
use terraspec_ipc::publisher::Verdict;
use terraspec_ipc::query::{QueryRequest, QueryResponse, QueryStatus};
use terraspec_ipc::services::ServiceNames;
use terraspec_ipc::transport::{self, Ipc, IpcNode};
use terraspec_ipc::{decode_name, encode_name, IPC_VERSION};
use zenoh::handlers::{FifoChannel, FifoChannelHandler, RingChannel, RingChannelHandler};
use zenoh::liveliness::LivelinessToken;
use zenoh::pubsub::{Publisher, Subscriber};
use zenoh::query::{Queryable, Reply};
use zenoh::sample::{Sample, SampleKind};
use zenoh::{Session, Wait};

use crate::config::FleetConfig;
use crate::wire::{self, Message, WireError};

/// The iceoryx2 node name of the fleet process.
pub const NODE_NAME: &str = "terraspec-fleet";

/// Longest wait for network input in one pass; the own-evidence service is polled this often.
pub const POLL: Duration = Duration::from_millis(2);

/// What the fleet process did since it started (its report, `--report`).
#[derive(Debug, Clone, Default, PartialEq, Serialize)]
pub struct FleetCounters {
    /// Own updates put on the network.
    pub sent_updates: u64,
    /// Own keyframes kept for the queryable.
    pub own_keyframes: u64,
    /// Bytes of own updates put on the network.
    pub sent_bytes: u64,
    /// Keyframe requests answered.
    pub keyframes_served: u64,
    /// Bytes of the keyframe replies.
    pub served_bytes: u64,
    /// Own-evidence messages refused: not sent by terraspecd's node, or of another IPC version.
    pub own_refused: u64,
    /// Samples taken from the network (updates and keyframe replies).
    pub received: u64,
    /// Bytes taken from the network.
    pub received_bytes: u64,
    /// Samples refused, by reason.
    pub refused: BTreeMap<String, u64>,
    /// Messages handed to the daemon.
    pub forwarded: u64,
    /// Cells handed to the daemon.
    pub forwarded_cells: u64,
    /// Messages the daemon's remote service did not take.
    pub forward_failures: u64,
    /// Keyframe requests sent.
    pub keyframe_requests: u64,
    /// Robots seen, with their latest epoch.
    pub robots: BTreeMap<String, u64>,
    /// Robots whose liveliness token is present now.
    pub alive: Vec<String>,
    /// What the daemon reported of remote intake in its latest own message: taken, fused
    /// cells, refused.
    pub daemon_remote: [u64; 3],
    /// The daemon's refusals of remote messages and cells, by reason.
    pub daemon_rejected: BTreeMap<String, u64>,
    /// Per robot, the last restart's rebuild time (ms): from its first message of a new
    /// epoch to its keyframe handed to the daemon.
    pub rebuild_ms: BTreeMap<String, f64>,
}

impl FleetCounters {
    fn refuse(&mut self, reason: &str) {
        *self.refused.entry(reason.to_string()).or_default() += 1;
    }
}

/// One robot this process heard from.
#[derive(Debug, Clone, Default)]
struct PeerState {
    epoch: u64,
    /// The sender's message counter last seen.
    counter: u32,
    last_request: Option<Instant>,
    /// When its first message of a new epoch (a restart) came, until its keyframe does.
    restarted: Option<Instant>,
}

/// The running bridge.
pub struct Bridge {
    config: FleetConfig,
    session: Session,
    updates: Publisher<'static>,
    _token: LivelinessToken,
    _queryable: Queryable<()>,
    /// The latest own keyframe, encoded, for the queryable.
    keyframe: Arc<Mutex<Option<Vec<u8>>>>,
    served: Arc<Mutex<(u64, u64)>>,
    cells: Subscriber<RingChannelHandler<Sample>>,
    alive: Subscriber<FifoChannelHandler<Sample>>,
    pending: Vec<(String, Instant, FifoChannelHandler<Reply>)>,
    _cell_queryable: Queryable<()>,
    /// Cell queries from the network, waiting for the daemon (bounded).
    cell_queries: mpsc::Receiver<zenoh::query::Query>,
    /// Cell queries sent to the daemon: the network's query, the daemon's pending answer,
    /// and when to give up.
    asked: Vec<(zenoh::query::Query, DaemonAnswer, Instant)>,
    daemon_query: Query<QueryClientPort>,
    /// The model's class and condition names, from the latest own message.
    classes: Vec<String>,
    conditions: Vec<String>,
    peers: BTreeMap<String, PeerState>,
    own: EvidenceReader,
    remote: EvidenceWriter,
    own_epoch: u64,
    counter: u32,
    encoded: Vec<u8>,
    chunk: Vec<EvidenceCell>,
    /// The counters.
    pub counters: FleetCounters,
    _node: IpcNode,
}

/// Why the bridge could not start.
#[derive(Debug, thiserror::Error)]
pub enum StartError {
    /// The Zenoh config or session.
    #[error("zenoh: {0}")]
    Zenoh(String),
    /// The daemon's services.
    #[error("iceoryx2: {0}")]
    Ipc(#[from] transport::OpenError),
}

fn zenoh_err(what: &str) -> impl FnOnce(zenoh::Error) -> StartError + '_ {
    move |e| StartError::Zenoh(format!("{what}: {e}"))
}

/// The Zenoh session config of `c`: its file (if any), then mode, endpoints and scouting.
pub fn zenoh_config(c: &FleetConfig) -> Result<zenoh::Config, StartError> {
    let mut z = match c.zenoh_file() {
        Some(path) => zenoh::Config::from_file(&path).map_err(zenoh_err("zenoh.config-file"))?,
        None => zenoh::Config::default(),
    };
    let json = |v: &[String]| serde_json::to_string(v).expect("strings serialise");
    let set = |z: &mut zenoh::Config, key: &str, value: String| {
        z.insert_json5(key, &value).map_err(|e| StartError::Zenoh(format!("setting {key} = {value}: {e}")))
    };
    set(&mut z, "mode", format!("\"{}\"", c.zenoh.mode))?;
    set(&mut z, "listen/endpoints", json(&c.zenoh.listen))?;
    set(&mut z, "connect/endpoints", json(&c.zenoh.connect))?;
    set(&mut z, "scouting/multicast/enabled", c.zenoh.multicast_scouting.to_string())?;
    Ok(z)
}

/// `terraspec/<fleet>/<robot>/<leaf>`.
fn key(fleet: &str, robot: &str, leaf: &str) -> String {
    format!("terraspec/{fleet}/{robot}/{leaf}")
}

/// The robot a key `terraspec/<fleet>/<robot>/<leaf>` names, if it has this shape.
fn robot_of<'k>(key: &'k str, fleet: &str, leaf: &str) -> Option<&'k str> {
    let rest = key.strip_prefix("terraspec/")?.strip_prefix(fleet)?.strip_prefix('/')?;
    let robot = rest.strip_suffix(leaf)?.strip_suffix('/')?;
    (!robot.is_empty() && !robot.contains('/') && robot.len() < ROBOT_NAME_LEN).then_some(robot)
}

impl Bridge {
    /// Opens the daemon's evidence services and the Zenoh session, declares this robot's
    /// publisher, queryable and liveliness token, and subscribes to the fleet.
    pub fn start(config: FleetConfig, session: Session) -> Result<Bridge, StartError> {
        let node = transport::create_node(NODE_NAME)?;
        let names = ServiceNames::new(&config.fleet.prefix);
        let own = EvidenceReader::open(&node, &names, EvidenceRoute::Own)?;
        let remote = EvidenceWriter::open(&node, &names, EvidenceRoute::Remote, MAX_EVIDENCE_CELLS)?;
        let (fleet, robot) = (config.fleet.name.clone(), config.fleet.robot.clone());
        let updates = session
            .declare_publisher(key(&fleet, &robot, "cells"))
            .wait()
            .map_err(zenoh_err("declaring the publisher"))?;
        let keyframe: Arc<Mutex<Option<Vec<u8>>>> = Arc::default();
        let served: Arc<Mutex<(u64, u64)>> = Arc::default();
        let (held, count) = (keyframe.clone(), served.clone());
        let queryable = session
            .declare_queryable(key(&fleet, &robot, "keyframe"))
            .callback(move |query| {
                let Some(bytes) = held.lock().expect("keyframe lock").clone() else { return };
                let len = bytes.len() as u64;
                if query.reply(query.key_expr().clone(), bytes).wait().is_ok() {
                    let mut c = count.lock().expect("served lock");
                    (c.0, c.1) = (c.0 + 1, c.1 + len);
                }
            })
            .wait()
            .map_err(zenoh_err("declaring the keyframe queryable"))?;
        let (cell_tx, cell_queries) = mpsc::sync_channel(CELL_QUERIES);
        let cell_queryable = session
            .declare_queryable(key(&fleet, &robot, "cell"))
            .callback(move |query| {
                // Full: the query gets no answer from this robot and its asker times out.
                let _ = cell_tx.try_send(query);
            })
            .wait()
            .map_err(zenoh_err("declaring the cell queryable"))?;
        let daemon_query = Query::client(&node, &names)?;
        let token = session
            .liveliness()
            .declare_token(key(&fleet, &robot, "alive"))
            .wait()
            .map_err(zenoh_err("declaring the liveliness token"))?;
        let cells = session
            .declare_subscriber(key(&fleet, "*", "cells"))
            .with(RingChannel::new(config.share.queue))
            .wait()
            .map_err(zenoh_err("subscribing to the fleet"))?;
        let alive = session
            .liveliness()
            .declare_subscriber(key(&fleet, "*", "alive"))
            .history(true)
            .with(FifoChannel::new(256))
            .wait()
            .map_err(zenoh_err("subscribing to the fleet's liveliness"))?;
        tracing::info!(fleet = %fleet, robot = %robot, zid = %session.zid(), "terraspec-fleet running");
        Ok(Bridge {
            config,
            session,
            updates,
            _token: token,
            _queryable: queryable,
            keyframe,
            served,
            cells,
            alive,
            pending: Vec::new(),
            _cell_queryable: cell_queryable,
            cell_queries,
            asked: Vec::new(),
            daemon_query,
            classes: Vec::new(),
            conditions: Vec::new(),
            peers: BTreeMap::new(),
            own,
            remote,
            own_epoch: 0,
            counter: 0,
            encoded: Vec::new(),
            chunk: Vec::with_capacity(MAX_EVIDENCE_CELLS),
            counters: FleetCounters::default(),
            _node: node,
        })
    }

    /// One pass: own evidence out, presence changes, inbound samples (waiting up to
    /// [`POLL`] for the first), keyframe replies.
    pub fn step(&mut self) {
        self.share_own();
        self.watch_presence();
        match self.cells.recv_timeout(POLL) {
            Ok(Some(sample)) => {
                self.take_sample(&sample, false);
                while let Ok(Some(sample)) = self.cells.try_recv() {
                    self.take_sample(&sample, false);
                }
            }
            Ok(None) => {}
            Err(e) => {
                tracing::warn!(error = %e, "the fleet subscriber closed");
                std::thread::sleep(POLL);
            }
        }
        self.take_replies();
        self.answer_cell_queries();
        let served = *self.served.lock().expect("served lock");
        (self.counters.keyframes_served, self.counters.served_bytes) = served;
    }

    /// Puts each own update on the network and keeps each own keyframe for the queryable.
    fn share_own(&mut self) {
        loop {
            let sample = match self.own.receive() {
                Ok(Some(sample)) => sample,
                Ok(None) => return,
                Err(e) => {
                    tracing::debug!(error = ?e, "receiving own evidence failed");
                    return;
                }
            };
            if self.own.judge(&sample) != Verdict::Daemon || sample.user_header().version != IPC_VERSION {
                self.counters.own_refused += 1;
                continue;
            }
            self.share(&sample);
        }
    }

    fn share(&mut self, sample: &EvidenceSample) {
        let h = sample.user_header();
        self.counters.daemon_remote = [h.remote_received, h.remote_cells, h.remote_rejected_total()];
        for reason in RemoteRejection::ALL {
            let count = h.remote_rejected[reason as usize];
            if count > 0 {
                self.counters.daemon_rejected.insert(reason.name().to_string(), count);
            }
        }
        let Some(kind) = h.kind() else { return };
        if h.epoch != self.own_epoch {
            if self.own_epoch != 0 {
                // The daemon restarted: it lost every remote word, so ask every peer again.
                tracing::info!("the daemon restarted (new epoch): asking every robot for its keyframe");
                let robots: Vec<String> = self.peers.keys().cloned().collect();
                for robot in robots {
                    self.request_keyframe(&robot, true);
                }
            }
            self.own_epoch = h.epoch;
        }
        let count = (h.cell_count as usize).min(sample.payload().len());
        self.classes = names(&h.class_names[..(h.class_count as usize).min(h.class_names.len())]);
        self.conditions = names(&h.condition_names[..(h.condition_count as usize).min(h.condition_names.len())]);
        let message = Message {
            kind,
            epoch: h.epoch,
            sequence: h.sequence,
            part: 0,
            parts: 1,
            counter: 0,
            resolution: h.resolution,
            classes: self.classes.clone(),
            conditions: self.conditions.clone(),
            bands: if self.config.share.spectra { h.band_count as usize } else { 0 },
            cells: sample.payload()[..count].to_vec(),
        };
        match kind {
            EvidenceKind::Update => {
                if message.cells.is_empty() {
                    return;
                }
                self.counter = self.counter.wrapping_add(1).max(1);
                wire::encode(&Message { counter: self.counter, ..message }, false, &mut self.encoded);
                match self.updates.put(self.encoded.clone()).wait() {
                    Ok(()) => {
                        self.counters.sent_updates += 1;
                        self.counters.sent_bytes += self.encoded.len() as u64;
                    }
                    Err(e) => tracing::debug!(error = %e, "putting an update failed"),
                }
            }
            EvidenceKind::Keyframe => {
                wire::encode(&Message { counter: self.counter, ..message }, true, &mut self.encoded);
                *self.keyframe.lock().expect("keyframe lock") = Some(self.encoded.clone());
                self.counters.own_keyframes += 1;
            }
            EvidenceKind::Forget => {}
        }
    }

    /// Sends the network's cell queries to the daemon and answers those the daemon
    /// answered (or gave up on: an error reply after [`DAEMON_TIMEOUT`]).
    fn answer_cell_queries(&mut self) {
        while let Ok(query) = self.cell_queries.try_recv() {
            let point = |name: &str| query.parameters().get(name).and_then(|v| v.parse::<f64>().ok());
            let (Some(x), Some(y)) = (point("x"), point("y")) else {
                let _ = query.reply_err("a cell query needs x=<m>;y=<m>").wait();
                continue;
            };
            match self.daemon_query.port().send_copy(QueryRequest::world(x, y)) {
                Ok(pending) => self.asked.push((query, pending, Instant::now() + DAEMON_TIMEOUT)),
                Err(e) => {
                    let _ = query.reply_err(format!("the daemon's query service refused: {e:?}")).wait();
                }
            }
        }
        let asked = std::mem::take(&mut self.asked);
        for (query, pending, deadline) in asked {
            match pending.receive() {
                Ok(Some(response)) => {
                    let answer = CellAnswer::new(&self.config.fleet.robot, &response, &self.classes, &self.conditions);
                    let json = serde_json::to_vec(&answer).expect("an answer serialises");
                    // This robot's own key: replies under the query's wildcard key would be
                    // consolidated into one.
                    let _ = query.reply(key(&self.config.fleet.name, &self.config.fleet.robot, "cell"), json).wait();
                }
                Ok(None) if Instant::now() < deadline => self.asked.push((query, pending, deadline)),
                _ => {
                    let _ = query.reply_err("the daemon did not answer").wait();
                }
            }
        }
    }

    /// Asks robots that appeared for their keyframe; counts the ones that left.
    fn watch_presence(&mut self) {
        while let Ok(Some(sample)) = self.alive.try_recv() {
            let Some(robot) = robot_of(sample.key_expr().as_str(), &self.config.fleet.name, "alive") else { continue };
            if robot == self.config.fleet.robot {
                continue;
            }
            let robot = robot.to_string();
            match sample.kind() {
                SampleKind::Put => {
                    if !self.counters.alive.contains(&robot) {
                        self.counters.alive.push(robot.clone());
                    }
                    tracing::info!(robot = %robot, "a robot joined");
                    self.request_keyframe(&robot, true);
                }
                SampleKind::Delete => {
                    self.counters.alive.retain(|r| *r != robot);
                    tracing::info!(robot = %robot, "a robot left (its evidence stays, fading with age)");
                }
            }
        }
    }

    /// Sends a keyframe request to `robot` unless one went out within the interval (`force`
    /// skips the wait for a robot that just appeared or restarted).
    fn request_keyframe(&mut self, robot: &str, force: bool) {
        let interval = Duration::from_millis(self.config.share.keyframe_request_interval_ms);
        let peer = self.peers.entry(robot.to_string()).or_default();
        if !force && peer.last_request.is_some_and(|t| t.elapsed() < interval) {
            return;
        }
        peer.last_request = Some(Instant::now());
        let timeout = Duration::from_millis(self.config.share.keyframe_timeout_ms);
        let selector = key(&self.config.fleet.name, robot, "keyframe");
        match self.session.get(selector).timeout(timeout).with(FifoChannel::new(4)).wait() {
            Ok(replies) => {
                self.counters.keyframe_requests += 1;
                self.pending.push((robot.to_string(), Instant::now() + timeout, replies));
            }
            Err(e) => tracing::debug!(robot, error = %e, "a keyframe request failed"),
        }
    }

    /// Takes the keyframe replies that arrived; drops requests past their timeout.
    fn take_replies(&mut self) {
        let mut pending = std::mem::take(&mut self.pending);
        pending.retain(|(robot, deadline, replies)| {
            let mut open = Instant::now() < *deadline;
            loop {
                match replies.try_recv() {
                    Ok(Some(reply)) => match reply.result() {
                        Ok(sample)
                            if robot_of(sample.key_expr().as_str(), &self.config.fleet.name, "keyframe")
                                == Some(robot.as_str()) =>
                        {
                            self.take_sample(sample, true);
                        }
                        _ => self.counters.refuse("reply"),
                    },
                    Ok(None) => break,
                    Err(_) => {
                        open = false;
                        break;
                    }
                }
            }
            open
        });
        self.pending.extend(pending);
    }

    /// Judges one inbound sample (an update, or a keyframe reply) and hands it to the daemon.
    fn take_sample(&mut self, sample: &Sample, keyframe_reply: bool) {
        let leaf = if keyframe_reply { "keyframe" } else { "cells" };
        let Some(robot) = robot_of(sample.key_expr().as_str(), &self.config.fleet.name, leaf) else {
            return self.counters.refuse("key");
        };
        if robot == self.config.fleet.robot {
            return;
        }
        let robot = robot.to_string();
        self.counters.received += 1;
        let len = sample.payload().len();
        self.counters.received_bytes += len as u64;
        if len > self.config.share.max_message_bytes {
            return self.counters.refuse("too_large");
        }
        let message = match wire::decode(&sample.payload().to_bytes()) {
            Ok(m) => m,
            Err(e) => return self.counters.refuse(wire_reason(&e)),
        };
        if keyframe_reply != (message.kind == EvidenceKind::Keyframe) {
            return self.counters.refuse("kind");
        }
        self.track(&robot, &message);
        let Some((dx, dy)) = self.config.offset_cells(&robot, message.resolution) else {
            return self.counters.refuse("offset");
        };
        self.forward(&robot, &message, (dx, dy));
        if message.kind == EvidenceKind::Keyframe {
            self.rebuilt(&robot, message.epoch);
        }
    }

    /// Follows `robot`'s epoch and message counter; asks for its keyframe after a restart or
    /// a gap.
    fn track(&mut self, robot: &str, m: &Message) {
        let peer = self.peers.entry(robot.to_string()).or_default();
        let (restarted, gap) = (
            m.epoch > peer.epoch,
            m.kind == EvidenceKind::Update && peer.counter != 0 && m.counter != peer.counter.wrapping_add(1),
        );
        let first = peer.epoch == 0;
        if restarted && !first {
            peer.restarted = Some(Instant::now());
        }
        if m.epoch >= peer.epoch {
            peer.epoch = m.epoch;
            if m.kind == EvidenceKind::Update {
                peer.counter = m.counter;
            }
        }
        self.counters.robots.insert(robot.to_string(), peer.epoch);
        if m.kind == EvidenceKind::Update && (first || restarted || gap) {
            self.request_keyframe(robot, restarted && !first);
        }
    }

    /// A keyframe of `robot`'s epoch `epoch` was handed on: if the robot restarted into it,
    /// its view is rebuilt; records how long that took since its first new-epoch message.
    fn rebuilt(&mut self, robot: &str, epoch: u64) {
        let Some(peer) = self.peers.get_mut(robot).filter(|p| p.epoch == epoch) else { return };
        if let Some(since) = peer.restarted.take() {
            let ms = since.elapsed().as_secs_f64() * 1e3;
            tracing::info!(robot, ms, "a restarted robot's view rebuilt from its keyframe");
            self.counters.rebuild_ms.insert(robot.to_string(), ms);
        }
    }

    /// Hands `m` from `robot` to the daemon, its cells shifted by `offset` cells, in parts
    /// of at most [`MAX_EVIDENCE_CELLS`].
    fn forward(&mut self, robot: &str, m: &Message, offset: (i32, i32)) {
        let mut header = EvidenceHeader {
            kind: m.kind as u32,
            epoch: m.epoch,
            sequence: m.sequence,
            resolution: m.resolution,
            class_count: m.classes.len() as u32,
            condition_count: m.conditions.len() as u32,
            band_count: m.bands as u32,
            trust: self.config.trust(robot),
            robot: encode_name(robot),
            ..EvidenceHeader::default()
        };
        for (slot, name) in header.class_names.iter_mut().zip(&m.classes) {
            *slot = encode_name(name);
        }
        for (slot, name) in header.condition_names.iter_mut().zip(&m.conditions) {
            *slot = encode_name(name);
        }
        let parts = m.cells.len().div_ceil(MAX_EVIDENCE_CELLS).max(1);
        if m.kind == EvidenceKind::Update && parts > 1 {
            return self.counters.refuse("update_too_long");
        }
        for (part, cells) in m.cells.chunks(MAX_EVIDENCE_CELLS).enumerate() {
            self.chunk.clear();
            self.chunk.extend(cells.iter().map(|c| EvidenceCell {
                gx: c.gx.saturating_add(offset.0),
                gy: c.gy.saturating_add(offset.1),
                ..*c
            }));
            let h = EvidenceHeader { part: part as u16, parts: parts as u16, ..header };
            match self.remote.send(h, &self.chunk) {
                Ok(()) => {
                    self.counters.forwarded += 1;
                    self.counters.forwarded_cells += self.chunk.len() as u64;
                }
                Err(e) => {
                    self.counters.forward_failures += 1;
                    tracing::debug!(error = %e, "handing remote evidence to the daemon failed");
                }
            }
        }
    }
}

/// Cell queries waiting for the daemon at most; more are not answered.
const CELL_QUERIES: usize = 64;
/// How long a cell query waits for the daemon.
const DAEMON_TIMEOUT: Duration = Duration::from_millis(500);

/// The daemon's pending answer to one cell query.
type DaemonAnswer = iceoryx2::pending_response::PendingResponse<Ipc, QueryRequest, (), QueryResponse, ()>;

/// One robot's answer to a cell query (`terraspec/<fleet>/<robot>/cell`), as JSON.
#[derive(Debug, Clone, PartialEq, Serialize, serde::Deserialize)]
pub struct CellAnswer {
    /// The answering robot.
    pub robot: String,
    /// `ok`, `outside_map` or `bad_request` (the daemon's [`QueryStatus`]).
    pub status: String,
    /// The cell's class name, if it has one.
    pub class: Option<String>,
    /// Probability of that class.
    pub confidence: f32,
    /// The cell's condition name, if it has one.
    pub condition: Option<String>,
    /// Friction and its std.
    pub friction_mean: f32,
    /// Std of `friction_mean`.
    pub friction_std: f32,
    /// Provenance names (`seen`, `measured`, `remote`, …).
    pub provenance: Vec<String>,
    /// The robot's own views of the cell.
    pub observations: u32,
}

impl CellAnswer {
    fn new(robot: &str, r: &QueryResponse, classes: &[String], conditions: &[String]) -> CellAnswer {
        let c = &r.cell;
        let name = |names: &[String], id: u8| names.get(id as usize).cloned();
        CellAnswer {
            robot: robot.to_string(),
            status: QueryStatus::from_wire(r.status).map_or("unknown", QueryStatus::name).to_string(),
            class: name(classes, c.class_id),
            confidence: c.confidence,
            condition: name(conditions, c.condition_id),
            friction_mean: c.friction_mean,
            friction_std: c.friction_std,
            provenance: provenance::NAMES
                .iter()
                .filter(|(b, _)| c.provenance & b != 0)
                .map(|(_, n)| n.to_string())
                .collect(),
            observations: c.observations,
        }
    }
}

/// Names from NUL-padded slots.
fn names<const N: usize>(slots: &[[u8; N]]) -> Vec<String> {
    slots.iter().map(|s| decode_name(s).to_string()).collect()
}

/// A counter name for a decoding error.
fn wire_reason(e: &WireError) -> &'static str {
    match e {
        WireError::Magic => "magic",
        WireError::Version(_) => "version",
        WireError::Kind(_) | WireError::Flags(_) => "header",
        WireError::Truncated(_) | WireError::Trailing(_) => "length",
        WireError::Limit(_) | WireError::Name => "limit",
        WireError::Inflate => "inflate",
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_key_names_its_robot_only_in_the_fleet_and_leaf_asked_for() {
        assert_eq!(robot_of("terraspec/yard/b/cells", "yard", "cells"), Some("b"));
        assert_eq!(robot_of("terraspec/yard/b/keyframe", "yard", "cells"), None);
        assert_eq!(robot_of("terraspec/other/b/cells", "yard", "cells"), None);
        assert_eq!(robot_of("terraspec/yard/b/c/cells", "yard", "cells"), None);
        assert_eq!(robot_of("terraspec/yard//cells", "yard", "cells"), None);
        assert_eq!(robot_of("terraspec/yardx/b/cells", "yard", "cells"), None);
    }

    #[test]
    fn the_session_config_takes_mode_endpoints_and_scouting() {
        let mut c = FleetConfig::default_config();
        c.zenoh.connect = vec!["tcp/127.0.0.1:7448".into()];
        let z = zenoh_config(&c).unwrap();
        let text = format!("{z}");
        assert!(text.contains("127.0.0.1:7448"), "{text}");
        assert!(text.contains("127.0.0.1:7447"), "{text}");
    }

    /// A hostile peer on loopback puts 10,000 samples on a robot's key: mutated messages
    /// (flipped bits, cuts, random header words and bodies), messages of another encoding
    /// version, keyframes where updates belong, and messages beyond the size limit. Every
    /// one is counted (refused by reason, or handed on for the daemon to judge), and the
    /// bridge keeps running.
    #[test]
    fn ten_thousand_hostile_samples_are_each_counted_and_nothing_crashes() {
        use crate::wire::tests::{message, Rng};
        use zenoh::qos::CongestionControl;
        let pid = std::process::id();
        let port = std::net::TcpListener::bind("127.0.0.1:0").unwrap().local_addr().unwrap().port();
        let mut config = FleetConfig::default_config();
        config.fleet.name = format!("flood{pid}");
        config.fleet.prefix = format!("flood-{pid}");
        config.zenoh.listen = vec![format!("tcp/127.0.0.1:{port}")];
        config.share.queue = 16_384;
        let own = zenoh::open(zenoh_config(&config).unwrap()).wait().unwrap();
        let mut bridge = Bridge::start(config.clone(), own).unwrap();
        let mut rogue = FleetConfig::default_config();
        rogue.zenoh.listen = Vec::new();
        rogue.zenoh.connect = vec![format!("tcp/127.0.0.1:{port}")];
        let session = zenoh::open(zenoh_config(&rogue).unwrap()).wait().unwrap();
        let publisher = session
            .declare_publisher(key(&config.fleet.name, "x", "cells"))
            .congestion_control(CongestionControl::Block)
            .wait()
            .unwrap();
        // The link is up once a probe arrives.
        let probe = {
            let mut m = message(2);
            m.kind = EvidenceKind::Update;
            let mut b = Vec::new();
            wire::encode(&m, false, &mut b);
            b
        };
        let start = Instant::now();
        while bridge.counters.received == 0 {
            assert!(start.elapsed() < Duration::from_secs(30), "the hostile peer never connected");
            publisher.put(probe.clone()).wait().unwrap();
            bridge.step();
        }
        // The probes still in flight arrive before the hostile samples: take them first.
        let settle = Instant::now();
        while settle.elapsed() < Duration::from_secs(1) {
            bridge.step();
        }
        let before = bridge.counters.received;
        let (mut plain, mut rng) = (Vec::new(), Rng(0x0bad_cafe));
        let mut update = message(6);
        update.kind = EvidenceKind::Update;
        wire::encode(&update, false, &mut plain);
        let mut keyframe = Vec::new();
        wire::encode(&message(6), true, &mut keyframe);
        for i in 0..10_000u32 {
            let mut b = plain.clone();
            match i % 10 {
                0 => b = keyframe.clone(),
                1 => b[4] = 9,
                2 if i % 1000 == 2 => b = vec![0; config.share.max_message_bytes + 1],
                3 => {
                    let len = rng.below(b.len());
                    b.truncate(len);
                }
                4 => b = (0..rng.below(300)).map(|_| rng.next() as u8).collect(),
                _ => {
                    for _ in 0..1 + rng.below(6) {
                        let at = rng.below(b.len());
                        b[at] ^= 1 << rng.below(8);
                    }
                }
            }
            publisher.put(b).wait().unwrap();
            if i % 50 == 0 {
                bridge.step();
            }
        }
        let start = Instant::now();
        while bridge.counters.received - before < 10_000 && start.elapsed() < Duration::from_secs(60) {
            bridge.step();
        }
        let c = &bridge.counters;
        assert_eq!(c.received - before, 10_000, "samples lost before the bridge counted them: {c:?}");
        let refused: u64 = c.refused.values().sum();
        // The probes were forwarded; every hostile sample is refused or handed on, once.
        assert_eq!(refused + c.forwarded + c.forward_failures, c.received, "{c:?}");
        for reason in ["version", "kind", "too_large", "length"] {
            assert!(c.refused.get(reason).is_some_and(|n| *n > 0), "no sample refused for {reason}: {c:?}");
        }
        assert_eq!(c.robots.keys().collect::<Vec<_>>(), ["x"]);
    }
}
