//! The run loop: intake → projection → scheduling → patching → inference → fusion →
//! publish, plus queries, stats, snapshots and signals between frames.

use std::sync::mpsc::SyncSender;
use std::sync::Arc;
use std::time::Duration;

use terraspec_ipc::contact::ContactRejection;
use terraspec_ipc::frame::{FrameHeader, FrameRejection};
use terraspec_ipc::services::ServiceNames;
use terraspec_ipc::stats::Stage;
use terraspec_ipc::transport::{self, IpcNode};

use crate::errors::{BuildError, RunError};
use crate::inference::decode::Decoder;
use crate::inference::io_table::Output;
use crate::inference::model::ModelInfo;
use crate::inference::runtime_library::hex;
use crate::inference::InferenceEngine;
use crate::intake::contact::{ContactIntake, ContactLimits};
use crate::intake::remote::{LocalModel, RemoteIntake};
use crate::intake::{Frame, Intake};
use crate::ops::clock::{micros_since, Clock};
use crate::ops::lifecycle::Signals;
use crate::ops::logging::LevelHandle;
use crate::ops::periodic::{Job, Periodic};
use crate::ops::stats_book::StatsBook;
use crate::output::evidence_sink::{EvidenceSink, REMOTE_COUNTERS};
use crate::output::iceoryx2_sink::Iceoryx2Sink;
use crate::output::outputs::{header_for, Moment, Outputs, Sent, SinkCounters, MAX_UPDATE_CELLS};
use crate::output::query_server::QueryServer;
use crate::output::sink::Product;
use crate::output::snapshot::{self, MapShape};
use crate::output::snapshot_sink::SnapshotWriter;
use crate::patches::budget::CellBudget;
use crate::patches::half_scale::HalfScale;
use crate::patches::projection::{Candidate, Projector};
use crate::patches::schedule::{Scheduler, Tier};
use terraspec_core::config::sections::SinkKind;
use terraspec_core::config::{Config, ConfigSource};
use terraspec_core::error_chain::Chain;
use terraspec_core::geometry::{mount_transform, Camera, FlatGround};
use terraspec_map::cell::{FusionParams, Observation};
use terraspec_map::condition::ConditionLayer;
use terraspec_map::contact::{ContactLayer, ContactMeasurement, ContactParams};
use terraspec_map::learned::LearnedLayer;
use terraspec_map::learner::{FrictionLearner, LearnerParams};
use terraspec_map::remote::{RemoteLayer, RemoteSettings};
use terraspec_map::terrain_map::TerrainMap;

/// Longest idle wait for a frame, so queries, stats and signals stay responsive.
const IDLE_WAIT: Duration = Duration::from_millis(5);
/// Cells changed by contacts alone go out at most this often while no frame comes.
const CONTACT_PUBLISH_PERIOD: Duration = Duration::from_millis(100);

/// One fused view of a cell as the model saw it, before fusion: what a "latest view wins"
/// baseline would publish (see [`Daemon::with_view_tap`]).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ViewRecord {
    /// World cell.
    pub cell: (i64, i64),
    /// Frame stamp (ns).
    pub stamp_ns: u64,
    /// Argmax of the view's class probabilities.
    pub class_id: u8,
    /// The view's predicted friction.
    pub friction: f32,
}

/// The assembled daemon.
pub struct Daemon {
    config: Config,
    params: FusionParams,
    stale_after_ns: u64,
    engine: InferenceEngine,
    projector: Projector,
    intake: Intake,
    contacts: ContactIntake,
    /// Other robots' evidence (`[remote]`; `None` when off).
    remote: Option<RemoteIntake>,
    /// Contact measurements of one cycle (reused).
    measurements: Vec<ContactMeasurement>,
    /// The map's message stream and its sinks (`[output]`).
    outputs: Outputs,
    queries: QueryServer,
    map: TerrainMap,
    stats: StatsBook,
    candidates: Vec<Candidate>,
    scheduler: Scheduler,
    budget: CellBudget,
    half_scale: HalfScale,
    /// Turns each patch's outputs into what the map fuses.
    decoder: Decoder,
    /// The frame's context row (the model's `context` input; empty for contract 1).
    frame_context: Vec<f32>,
    signals: Signals,
    log: Option<LevelHandle>,
    source: Option<ConfigSource>,
    /// Where the loop reads the time (the host's, or a test's manual clock).
    clock: Arc<dyn Clock>,
    /// The periodic jobs: keyframes, stats, snapshots, contact-only publishes, log lines.
    jobs: Periodic,
    /// When the daemon was built, on `clock`.
    started: Duration,
    /// When the last frame was fused, on `clock`.
    last_frame: Duration,
    /// Where every fused view is copied, for evaluation (`None`: nowhere).
    view_tap: Option<SyncSender<ViewRecord>>,
    _node: IpcNode,
}

impl Daemon {
    /// Loads the model, opens every service, restores the last snapshot and starts the
    /// sinks `[output]` names. `source` is where SIGHUP rereads the config from (None:
    /// running on the embedded defaults); `clock` is where the loop reads the time
    /// ([`crate::HostClock`] in production).
    pub fn build(
        config: Config,
        source: Option<ConfigSource>,
        signals: Signals,
        log: Option<LevelHandle>,
        clock: Arc<dyn Clock>,
        progress: &mut dyn FnMut(&str),
    ) -> Result<Daemon, BuildError> {
        let engine = InferenceEngine::load(&config.inference, &config.model_path, &config.check_batch_path, progress)
            .map_err(BuildError::Model)?;
        let info = engine.info().clone();
        tracing::info!(model = %info.path.display(), preset = %info.preset, classes = ?info.classes, bands = info.bands(), "model loaded");
        let names = ServiceNames::new(&config.service.prefix);
        let node = transport::create_node("terraspecd").map_err(BuildError::Node)?;
        // A crashed earlier run leaves its node behind; removing it frees its services.
        let _ = node.try_cleanup_dead_nodes();
        let mount = mount_transform(&config.camera);
        let intake =
            Intake::open(&node, &names, &config.service.camera, config.intake, mount).map_err(BuildError::Intake)?;
        let contact_limits = ContactLimits::new(&config.contact, &config.intake);
        let contacts = ContactIntake::open(&node, &names, contact_limits).map_err(BuildError::Contacts)?;
        let max_per_cycle = config.contact.max_per_cycle;
        let layer = ContactLayer::new(ContactParams::new(&config.contact), info.class_count(), info.condition_count());
        let learned = learned_layer(&config, &info);
        let conditions = condition_layer(&config, &info);
        let mut map = TerrainMap::new(&config.map, info.bands())
            .with_contacts(layer)
            .with_learned(learned)
            .with_conditions(conditions);
        let remote = config.remote.enabled.then(|| {
            let local = LocalModel::new(&header_for(&info), config.map.resolution as f32);
            RemoteIntake::open(&node, &names, local, config.remote.max_per_cycle as usize)
        });
        let remote = remote.transpose().map_err(BuildError::Remote)?;
        if remote.is_some() {
            let (slots, bands) = (map.window().len(), map.bands());
            map = map.with_remote(Some(RemoteLayer::new(slots, bands, RemoteSettings::from(&config.remote))));
        }
        // A run's first epoch is its start time and each reset moves it on, so a planner tells
        // a restart (whose restored sequence may repeat) or a reset from a gap.
        let epoch = clock.wall_ns();
        let queries =
            QueryServer::open(&node, &names, config.intake.max_queries_per_cycle).map_err(BuildError::Queries)?;
        let shape = MapShape::of(&map, &info);
        restore_snapshot(&config, &shape, &mut map, clock.wall_ns());
        let outputs = open_outputs(&config, &node, &names, &info, &map, shape, epoch)?;
        let mut stats = StatsBook::default();
        (stats.provider, stats.precision) = (engine.backend().provider(), engine.backend().precision());
        stats.set_candidates(engine.candidates());
        let projector =
            Projector::new(Camera::from_config(&config.camera), config.projection.clone(), info.input_hw[1]);
        let now = clock.elapsed();
        let mut jobs = Periodic::new();
        jobs.set_period(Job::Keyframe, Some(config.service.keyframe_interval));
        jobs.set_period(Job::Stats, Some(config.service.stats_interval));
        let snapshots = config.output.has(SinkKind::Snapshot).then_some(config.persistence.as_ref()).flatten();
        jobs.set_period(Job::Snapshot, snapshots.map(|p| p.interval));
        jobs.set_period(Job::ContactPublish, Some(CONTACT_PUBLISH_PERIOD));
        jobs.set_period(Job::RejectLog, Some(config.intake.log_interval));
        for job in [Job::Keyframe, Job::Stats, Job::Snapshot, Job::ContactPublish] {
            jobs.ran(job, now);
        }
        Ok(Daemon {
            params: FusionParams::for_novelty(&config.fusion, &info.novelty),
            stale_after_ns: config.schedule.stale_after.as_nanos() as u64,
            decoder: Decoder::new(&info.io),
            frame_context: vec![0.0; info.context_width()],
            candidates: Vec::with_capacity(4096),
            scheduler: Scheduler::default(),
            half_scale: HalfScale::default(),
            budget: CellBudget::new(
                config.schedule.budget_cells,
                config.schedule.max_budget_cells,
                config.schedule.latency_target,
            ),
            config,
            engine,
            projector,
            intake,
            contacts,
            remote,
            measurements: Vec::with_capacity(max_per_cycle),
            outputs,
            queries,
            map,
            stats,
            signals,
            log,
            source,
            clock,
            jobs,
            started: now,
            last_frame: now,
            view_tap: None,
            _node: node,
        })
    }

    /// Copies every fused view to `tap`, so an evaluation can score the map against the
    /// views it was fused from (`terraspec demo`'s no-fusion baseline). The copy never
    /// blocks the daemon: a full channel drops the record, and so does a closed one.
    pub fn with_view_tap(mut self, tap: SyncSender<ViewRecord>) -> Daemon {
        self.view_tap = Some(tap);
        self
    }

    /// Runs until SIGINT/SIGTERM, then hands every sink the final map (the snapshot sink
    /// writes it) and waits for them.
    pub fn run(&mut self) -> Result<(), RunError> {
        tracing::info!(prefix = %self.config.service.prefix, camera = %self.config.service.camera, "terraspecd running");
        self.publish_keyframe();
        while !self.signals.stop_requested() {
            if self.signals.take_reload() {
                self.reload();
            }
            self.cycle();
        }
        tracing::info!("stopping: persisting the map");
        self.shutdown()
    }

    /// Hands every sink the final map and waits for them (the snapshot sink writes it).
    pub fn shutdown(&mut self) -> Result<(), RunError> {
        let before = self.outputs.failures();
        let at = moment(&*self.clock, self.last_frame, self.map.stamp_ns, self.stale_after_ns, &self.params);
        self.outputs.shutdown(&self.map, at);
        match self.outputs.failures() - before {
            0 => Ok(()),
            failed => Err(RunError::Shutdown { failed }),
        }
    }

    /// One pass: queries, at most one frame, the periodic jobs that are due.
    pub fn cycle(&mut self) {
        self.queries.serve(&self.map, self.stale_after_ns, &self.params);
        self.outputs.poll();
        self.take_contacts();
        self.take_remote();
        let intake_start = self.clock.elapsed();
        let (jobs, clock) = (&mut self.jobs, &*self.clock);
        let frame = self.intake.newest_frame(clock.wall_ns(), |reason, header| {
            log_rejection(jobs.take_if_due(Job::RejectLog, clock.elapsed()), reason, header);
        });
        match frame {
            Some(frame) => {
                self.stats.record(Stage::Intake, micros_since(&*self.clock, intake_start));
                self.process(&frame);
            }
            None => {
                if self.map.changed_count() > 0 && self.jobs.is_due(Job::ContactPublish, self.clock.elapsed()) {
                    self.publish_changes();
                }
                self.intake.wait(IDLE_WAIT);
            }
        }
        let now = self.clock.elapsed();
        if self.jobs.is_due(Job::Keyframe, now) {
            self.publish_keyframe();
        }
        if self.jobs.take_if_due(Job::Stats, now) {
            self.report_stats();
        }
        if self.jobs.take_if_due(Job::Snapshot, now) {
            self.persist();
        }
    }

    /// Fuses the waiting contact samples into the cells under them and pairs the driven
    /// cells that settled.
    fn take_contacts(&mut self) {
        self.measurements.clear();
        self.contacts.drain(self.clock.wall_ns(), &mut self.measurements);
        let mut newest = self.map.stamp_ns;
        for m in &self.measurements {
            if !self.map.fuse_contact(m) {
                self.contacts.counters.rejected[ContactRejection::OutOfWindow as usize] += 1;
                continue;
            }
            newest = newest.max(m.stamp_ns);
        }
        self.map.settle_contacts(newest);
    }

    /// Takes other robots' waiting evidence into the map's remote layer and publishes what
    /// it changed at once (a keyframe when more changed than an update carries), so a
    /// planner sees it without waiting for the next frame.
    fn take_remote(&mut self) {
        let Some(remote) = self.remote.as_mut() else { return };
        let now = moment(&*self.clock, self.last_frame, self.map.stamp_ns, self.stale_after_ns, &self.params).now_ns;
        let before = self.map.changed_count();
        // Nothing new (cells changed by contacts alone keep their own, slower period).
        if remote.drain(&mut self.map, now) == 0 && self.map.changed_count() == before {
            return;
        }
        if self.map.changed_count() > MAX_UPDATE_CELLS {
            self.publish_keyframe();
        } else if self.map.changed_count() > 0 {
            self.publish_changes();
        }
    }

    fn process(&mut self, frame: &Frame) {
        let stamp = frame.header().stamp_ns;
        let base = frame.base_in_map;
        self.map.recentre(base.t[0], base.t[1]);
        let patch_start = self.clock.elapsed();
        self.candidates.clear();
        let ground = FlatGround::under(&base);
        self.projector.visible_cells(&frame.camera_in_map, self.map.window(), &ground, &mut self.candidates);
        let (stale, uncertain) = (self.stale_after_ns, self.config.schedule.uncertain_std as f32);
        let (map, params) = (&self.map, &self.params);
        let budget = self.budget.cells();
        if let Some(spec) = &self.engine.info().context {
            spec.fill(&frame.header().meta, frame.pixels(), &frame.geometry, &mut self.frame_context);
        }
        self.scheduler
            .select(&mut self.candidates, budget, |c| Tier::of(map.facts(c.cell, stamp, params), stale, uncertain));
        let work_start = self.clock.elapsed();
        let mut fused = 0;
        for batch in 0..self.candidates.len().div_ceil(self.engine.max_batch()) {
            fused += self.infer_and_fuse(frame, batch, stamp, patch_start);
        }
        let work_us = micros_since(&*self.clock, work_start);
        // After an intake reset (a camera on an earlier clock) the map's clock follows the
        // camera; otherwise it only moves forward.
        self.map.stamp_ns = if frame.after_reset { stamp } else { self.map.stamp_ns.max(stamp) };
        self.map.robot = (base.t[0], base.t[1], base.to_pose().yaw());
        self.stats.frames_processed += 1;
        self.stats.cells_updated += fused as u64;
        self.last_frame = self.clock.elapsed();
        self.refresh_map();
        self.publish_changes();
        // Projection, ranking and publishing: what the frame costs whatever its budget.
        let fixed_us = micros_since(&*self.clock, patch_start) - work_us;
        self.budget.record(self.candidates.len(), f64::from(work_us), f64::from(fixed_us));
        self.stats.cell_budget = self.budget.cells() as u32;
        let age_ns = self.clock.wall_ns().saturating_sub(stamp);
        if age_ns > 0 && age_ns < 60_000_000_000 {
            self.stats.record(Stage::EndToEnd, age_ns as f32 / 1e3);
        }
    }

    /// Warps, infers and fuses batch `batch` of the chosen candidates; returns cells fused.
    fn infer_and_fuse(&mut self, frame: &Frame, batch: usize, stamp: u64, patch_start: Duration) -> usize {
        let max = self.engine.max_batch();
        let chosen = &self.candidates[batch * max..((batch + 1) * max).min(self.candidates.len())];
        let info = self.engine.info();
        let (hw, patch_bytes) = (info.input_hw, info.patch_bytes());
        let input = self.engine.input_mut();
        let start = if batch == 0 { patch_start } else { self.clock.elapsed() };
        let key = (frame.header().sequence, stamp);
        for (c, out) in chosen.iter().zip(input.chunks_exact_mut(patch_bytes)) {
            self.half_scale.warp(key, frame.pixels(), &frame.geometry, &c.quad, hw, out);
        }
        let k = self.frame_context.len();
        if k > 0 {
            for row in self.engine.context_mut()[..chosen.len() * k].chunks_exact_mut(k) {
                row.copy_from_slice(&self.frame_context);
            }
        }
        self.stats.record(Stage::Patching, micros_since(&*self.clock, start));
        let infer_start = self.clock.elapsed();
        let n = chosen.len();
        if let Err(e) = self.engine.run(n) {
            tracing::error!(error = %Chain(&e), "inference failed; frame skipped");
            return 0;
        }
        let predictions = self.engine.predictions(n);
        self.stats.record(Stage::Inference, micros_since(&*self.clock, infer_start));
        self.stats.inference_batches += 1;
        self.stats.inference_patches += n as u64;
        let fusion_start = self.clock.elapsed();
        let info = self.engine.info();
        let mut fused = 0;
        for (i, c) in chosen.iter().enumerate() {
            let row = self.decoder.decode(&predictions, i);
            let obs = Observation {
                stamp_ns: stamp,
                quality: c.quality.max(1e-3),
                spectrum: row.spectrum,
                class_probs: row.class_probs,
                condition_probs: row.condition_probs,
                friction_mean: row.friction_mean,
                friction_log_var: row.friction_log_var,
                embedding: row.embedding,
            };
            if let Some(outcome) =
                self.map.fuse(c.cell, &obs, &self.params, &info.novelty, info.spectral_noise.as_ref())
            {
                fused += 1;
                self.stats.shifts_detected += u64::from(outcome.shifted);
                if let Some(tap) = &self.view_tap {
                    let class_id = row.class() as u8;
                    let view = ViewRecord { cell: c.cell, stamp_ns: stamp, class_id, friction: obs.friction_mean };
                    let _ = tap.try_send(view);
                }
            }
        }
        self.stats.record(Stage::Fusion, micros_since(&*self.clock, fusion_start));
        fused
    }

    /// The map's cycle after a frame (stage `learner`): the condition estimator brings every
    /// observed cell's condition to the map's stamp, then the learner its fit, and the
    /// learned friction of the changed cells and of a slice of the others.
    fn refresh_map(&mut self) {
        if self.map.conditions().is_none() && self.map.learned().is_none() {
            return;
        }
        let start = self.clock.elapsed();
        self.map.refresh_conditions(self.map.stamp_ns);
        self.map.refresh_learned(self.map.stamp_ns);
        self.stats.record(Stage::Learner, micros_since(&*self.clock, start));
    }

    /// Publishes what the frame changed: an update, or a reset and a keyframe after a
    /// window jump.
    fn publish_changes(&mut self) {
        let start = self.clock.elapsed();
        let at = moment(&*self.clock, self.last_frame, self.map.stamp_ns, self.stale_after_ns, &self.params);
        let sent = self.outputs.publish_changes(&mut self.map, at);
        let now = self.clock.elapsed();
        self.jobs.ran(Job::ContactPublish, now);
        let stage = if sent == Sent::ResetAndKeyframe {
            self.jobs.ran(Job::Keyframe, now);
            Stage::Keyframe
        } else {
            Stage::Publish
        };
        self.stats.record(stage, micros_since(&*self.clock, start));
    }

    /// Publishes a keyframe.
    fn publish_keyframe(&mut self) {
        let start = self.clock.elapsed();
        let at = moment(&*self.clock, self.last_frame, self.map.stamp_ns, self.stale_after_ns, &self.params);
        self.outputs.publish_keyframe(&mut self.map, at);
        self.jobs.ran(Job::Keyframe, self.clock.elapsed());
        self.stats.record(Stage::Keyframe, micros_since(&*self.clock, start));
    }

    fn report_stats(&mut self) {
        self.stats.publish_failures = self.outputs.failures();
        let observed = self.map.coverage(self.stats.ages_mut());
        let mut sample = self.stats.sample(
            &self.intake.counters,
            &self.queries.counters,
            self.clock.elapsed().saturating_sub(self.started).as_nanos() as u64,
            self.map.sequence,
            observed,
            self.map.window().len() as u32,
        );
        sample.epoch = self.outputs.epoch();
        let c = &self.contacts.counters;
        sample.contacts_received = c.received;
        sample.contact_rejected = c.rejected;
        sample.receive_errors += c.receive_errors;
        sample.receive_capped += c.receive_capped;
        self.outputs.publish_stats(&sample);
        self.outputs.publish_corrections(&self.map, self.contacts.source_ids());
        if let Some(remote) = &self.remote {
            self.outputs.publish_product(&Product { name: REMOTE_COUNTERS, value: &remote.counters });
        }
    }

    /// Hands the sinks the whole map state to keep (the snapshot sink writes it on its own
    /// thread).
    pub fn persist(&mut self) {
        let at = moment(&*self.clock, self.last_frame, self.map.stamp_ns, self.stale_after_ns, &self.params);
        self.outputs.persist(&self.map, at);
    }

    fn reload(&mut self) {
        let Some(source) = &self.source else {
            tracing::info!("SIGHUP: no config file to reload (running on defaults)");
            return;
        };
        let outcome = source.load().and_then(|new| {
            let changed = self.config.live_reloadable_diff(&new)?;
            Ok((new, changed))
        });
        match outcome {
            Ok((new, changed)) => {
                self.params = FusionParams::for_novelty(&new.fusion, &self.engine.info().novelty);
                if let Some(handle) = &self.log {
                    crate::ops::logging::set_level(handle, &new.log.level);
                }
                tracing::info!(?changed, "SIGHUP: settings reloaded");
                self.config = new;
            }
            Err(e) => tracing::warn!(error = %e, "SIGHUP: reload refused, settings unchanged"),
        }
    }

    /// Each sink's name and what it took, refused and dropped so far.
    pub fn sink_counters(&self) -> Vec<(&'static str, SinkCounters)> {
        self.outputs.counters().collect()
    }

    /// The model's class names, in map order.
    pub fn classes(&self) -> &[String] {
        &self.engine.info().classes
    }

    /// The map as it stands (the demo measures the friction learner on it after a run).
    pub fn map(&self) -> &TerrainMap {
        &self.map
    }

    /// The fusion parameters in use.
    pub fn params(&self) -> &FusionParams {
        &self.params
    }
}

/// The moment a message sent now describes: the map's clock (`map_stamp_ns`, the newest
/// frame's) carried forward by the time since the last frame, so a keyframe sent while the
/// camera is silent shows ages, STALE flags and std growing.
fn moment<'a>(
    clock: &dyn Clock,
    last_frame: Duration,
    map_stamp_ns: u64,
    stale_after_ns: u64,
    params: &'a FusionParams,
) -> Moment<'a> {
    let since_frame = clock.elapsed().saturating_sub(last_frame);
    Moment {
        now_ns: map_stamp_ns.saturating_add(since_frame.as_nanos() as u64),
        wall_ns: clock.wall_ns(),
        stale_after_ns,
        params,
    }
}

/// The message stream and the sinks `[output]` names, opened on `node`.
fn open_outputs(
    config: &Config,
    node: &IpcNode,
    names: &ServiceNames,
    info: &crate::inference::model::ModelInfo,
    map: &TerrainMap,
    shape: MapShape,
    epoch: u64,
) -> Result<Outputs, BuildError> {
    let mut outputs = Outputs::new(info, shape.clone(), epoch);
    for kind in &config.output.sinks {
        outputs = match kind {
            SinkKind::Iceoryx2 => {
                let sink = Iceoryx2Sink::open(node, names, map.window().len(), info).map_err(BuildError::Outputs)?;
                outputs.with(Box::new(sink))
            }
            SinkKind::Fleet => {
                let sink = EvidenceSink::open(node, names, map.window().len(), epoch).map_err(BuildError::Outputs)?;
                outputs.with(Box::new(sink))
            }
            SinkKind::Snapshot => {
                let Some(persistence) = &config.persistence else { continue };
                // The buffer at its working size (every cell is encoded, ~15 MB at the default
                // window) before the loop, so the first save under load grows no memory.
                let mut buffer = Vec::new();
                snapshot::encode_into(map, &shape, &mut buffer);
                let sink = SnapshotWriter::new(persistence.path.clone())
                    .detach(config.output.detached_queue, buffer)
                    .map_err(|source| BuildError::SinkThread { sink: "snapshot", source })?;
                outputs.with(Box::new(sink))
            }
        };
    }
    Ok(outputs)
}

/// The friction learner for a model with an embedding, unless `learner.enabled` is off;
/// logs which friction the map will learn.
fn learned_layer(config: &Config, info: &ModelInfo) -> Option<LearnedLayer> {
    let width = info.io.output_width(Output::Embedding);
    if !config.learner.enabled {
        tracing::info!("friction learner off (learner.enabled = false): class-keyed correction only");
        return None;
    }
    let Some(learner) = FrictionLearner::new(LearnerParams::new(&config.learner), width, info.condition_count()) else {
        tracing::info!("the model has no embedding output: class-keyed friction correction only");
        return None;
    };
    tracing::info!(embedding = width, features = learner.appearance_dim(), "friction learner on");
    let cells = config.map.width as usize * config.map.height as usize;
    Some(LearnedLayer::new(learner, cells, config.learner.refresh_cells as usize))
}

fn condition_layer(config: &Config, info: &ModelInfo) -> Option<ConditionLayer> {
    let (w, h) = (config.map.width as usize, config.map.height as usize);
    let layer = ConditionLayer::new(&config.condition, &info.conditions, w, h, config.map.resolution);
    match &layer {
        None if !config.condition.enabled => {
            tracing::info!("condition estimator off (condition.enabled = false): the head's conditions alone");
        }
        None => tracing::info!("the model has no condition head: no condition estimator"),
        Some(_) => tracing::info!(conditions = ?info.conditions, "condition estimator on"),
    }
    layer
}

fn restore_snapshot(config: &Config, shape: &MapShape, map: &mut TerrainMap, wall_ns: u64) {
    let Some(persistence) = &config.persistence else { return };
    let path = persistence.path.display().to_string();
    match snapshot::restore(&persistence.path, shape, map) {
        Ok(Some(_)) if map.stamp_ns > wall_ns.saturating_add(config.intake.max_stamp_lead_ns) => {
            tracing::warn!(
                path,
                stamp_ns = map.stamp_ns,
                "snapshot is stamped in the future (a clock that jumped, or a stamp intake now rejects): \
                 starting with an empty map"
            );
            let (contacts, learned) = (map.contacts().cleared(), map.learned().map(|l| l.cleared()));
            let conditions = map.conditions().map(|c| c.cleared());
            *map = TerrainMap::new(&config.map, shape.bands as usize)
                .with_contacts(contacts)
                .with_learned(learned)
                .with_conditions(conditions);
        }
        Ok(Some(found)) if found.model_id != Some(shape.model_id) => tracing::warn!(
            path,
            sequence = map.sequence,
            format = found.version,
            snapshot_model = %found.model_id.map_or("unknown (format 1)".into(), |id| hex(&id)),
            daemon_model = %hex(&shape.model_id),
            "map restored from a snapshot of another model with the same classes and bands: its cells are \
             marked restored until observed again"
        ),
        Ok(Some(found)) => {
            tracing::info!(path, sequence = map.sequence, format = found.version, "map restored from snapshot");
        }
        Ok(None) => tracing::info!(path, "no snapshot; starting with an empty map"),
        Err((e, aside)) => tracing::warn!(
            error = %e,
            moved_to = ?aside.map(|p| p.display().to_string()),
            "snapshot not restored; starting with an empty map"
        ),
    }
}

/// Logs a rejected frame: a WARN line when `loud` (at most once per `intake.log-interval-ms`),
/// else a DEBUG line.
fn log_rejection(loud: bool, reason: FrameRejection, header: &FrameHeader) {
    if loud {
        tracing::warn!(
            reason = reason.name(),
            sequence = header.sequence,
            width = header.width,
            height = header.height,
            "frame rejected (further rejections are counted, logged at most once per period)"
        );
    } else {
        tracing::debug!(reason = reason.name(), sequence = header.sequence, "frame rejected");
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn restored(stamp_ns: u64) -> TerrainMap {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("map.snapshot");
        let config = Config::default_config().edit(|raw| raw.persistence.path = path.display().to_string()).unwrap();
        let shape = MapShape {
            resolution: config.map.resolution,
            width: config.map.width,
            height: config.map.height,
            bands: 4,
            classes: vec!["a".into(), "b".into()],
            model_id: [7; 16],
        };
        let mut saved = TerrainMap::new(&config.map, 4);
        saved.stamp_ns = stamp_ns;
        saved.sequence = 77;
        snapshot::write_atomic(&path, &snapshot::encode(&saved, &shape)).unwrap();
        let mut map = TerrainMap::new(&config.map, 4);
        restore_snapshot(&config, &shape, &mut map, terraspec_ipc::wall_ns());
        map
    }

    #[test]
    fn a_snapshot_stamped_beyond_the_lead_is_not_restored() {
        // A snapshot from before the hardening could carry a stamp an hour ahead: restored,
        // every cell would read STALE until the clock caught up.
        let hour_ahead = terraspec_ipc::wall_ns() + 3_600_000_000_000;
        assert_eq!(restored(hour_ahead).sequence, 0, "a future-stamped snapshot was restored");
        assert_eq!(restored(terraspec_ipc::wall_ns()).sequence, 77, "a current snapshot was not restored");
    }
}
