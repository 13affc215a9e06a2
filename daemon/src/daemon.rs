//! The run loop: intake → projection → scheduling → patching → inference → fusion →
//! publish, plus queries, stats, snapshots and signals between frames.

use std::sync::mpsc::SyncSender;
use std::time::{Duration, Instant};

use anyhow::Context;
use terraspec_ipc::frame::{FrameHeader, FrameRejection};
use terraspec_ipc::services::ServiceNames;
use terraspec_ipc::stats::Stage;
use terraspec_ipc::transport::{self, IpcNode};
use terraspec_ipc::wall_ns;

use crate::inference::runtime_library::hex;
use crate::inference::InferenceEngine;
use crate::intake::{Frame, Intake};
use crate::map::contact::intake::{ContactIntake, ContactLimits, ContactMeasurement};
use crate::map::contact::{ContactLayer, ContactParams};
use crate::map::fusion::{FusionParams, Observation};
use crate::map::terrain_map::TerrainMap;
use crate::ops::lifecycle::Signals;
use crate::ops::logging::LevelHandle;
use crate::ops::stats_book::StatsBook;
use crate::output::publish::{MapPublisher, Sent};
use crate::output::query_server::QueryServer;
use crate::output::snapshot::{self, MapShape};
use crate::patches::budget::CellBudget;
use crate::patches::half_scale::HalfScale;
use crate::patches::projection::{Candidate, Projector};
use crate::patches::schedule::Scheduler;
use terraspec_core::config::{Config, ConfigSource};
use terraspec_core::geometry::{mount_transform, Camera, FlatGround};
use terraspec_core::probs::{argmax, softmax_into};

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
    /// Contact measurements of one cycle (reused).
    measurements: Vec<ContactMeasurement>,
    publisher: MapPublisher,
    queries: QueryServer,
    map: TerrainMap,
    shape: MapShape,
    /// The snapshot encoding buffer, reused by every save.
    snapshot_bytes: Vec<u8>,
    stats: StatsBook,
    candidates: Vec<Candidate>,
    scheduler: Scheduler,
    budget: CellBudget,
    half_scale: HalfScale,
    probs: Vec<f32>,
    /// Condition probabilities of one patch (empty for a model without a condition head).
    condition_probs: Vec<f32>,
    /// The frame's context row (the model's `context` input; empty for contract 1).
    frame_context: Vec<f32>,
    signals: Signals,
    log: Option<LevelHandle>,
    source: Option<ConfigSource>,
    started: Instant,
    /// When the last frame was fused.
    last_frame: Instant,
    /// When the last keyframe went out.
    last_keyframe: Instant,
    /// When the last map message went out.
    last_publish: Instant,
    last_stats: Instant,
    last_snapshot: Instant,
    last_reject_log: Option<Instant>,
    /// Where every fused view is copied, for evaluation (`None`: nowhere).
    view_tap: Option<SyncSender<ViewRecord>>,
    _node: IpcNode,
}

fn micros(since: Instant) -> f32 {
    since.elapsed().as_secs_f32() * 1e6
}

impl Daemon {
    /// Loads the model, opens every service and restores the last snapshot. `source` is
    /// where SIGHUP rereads the config from (None: running on the embedded defaults).
    pub fn build(
        config: Config,
        source: Option<ConfigSource>,
        signals: Signals,
        log: Option<LevelHandle>,
        progress: &mut dyn FnMut(&str),
    ) -> anyhow::Result<Daemon> {
        let engine = InferenceEngine::load(&config.inference, &config.model_path, &config.check_batch_path, progress)?;
        let info = engine.info().clone();
        tracing::info!(model = %info.path.display(), preset = %info.preset, classes = ?info.classes, bands = info.bands(), "model loaded");
        let names = ServiceNames::new(&config.service.prefix);
        let node = transport::create_node("terraspecd")?;
        // A crashed earlier run leaves its node behind; removing it frees its services.
        let _ = node.try_cleanup_dead_nodes();
        let mount = mount_transform(&config.camera);
        let intake = Intake::open(&node, &names, &config.service.camera, config.intake, mount)?;
        let max_lead_ns = config.intake.max_stamp_lead_ns;
        let contact_limits = ContactLimits::new(&config.contact, config.intake.frame.max_pose_abs_m, max_lead_ns);
        let contacts = ContactIntake::open(&node, &names, contact_limits)?;
        let max_per_cycle = config.contact.max_per_cycle;
        let layer = ContactLayer::new(ContactParams::new(&config.contact), info.class_count(), info.condition_count());
        let mut map = TerrainMap::new(&config.map, info.bands()).with_contacts(layer);
        // A run's first epoch is its start time and each reset moves it on, so a planner tells
        // a restart (whose restored sequence may repeat) or a reset from a gap.
        let epoch = wall_ns();
        let publisher = MapPublisher::open(&node, &names, map.window().len(), &info, epoch)?;
        let queries = QueryServer::open(&node, &names, config.intake.max_queries_per_cycle)?;
        let shape = MapShape {
            resolution: config.map.resolution,
            width: config.map.width,
            height: config.map.height,
            bands: info.bands() as u32,
            classes: info.classes.clone(),
            model_id: info.model_id,
        };
        restore_snapshot(&config, &shape, &mut map);
        // The snapshot buffer at its working size (every cell is encoded, ~15 MB at the
        // default window) before the loop, so the first save under load grows no memory.
        let mut snapshot_bytes = Vec::new();
        if config.persistence.is_some() {
            snapshot::encode_into(&map, &shape, &mut snapshot_bytes);
        }
        let mut stats = StatsBook::default();
        (stats.provider, stats.precision) = (engine.backend().provider(), engine.backend().precision());
        stats.set_candidates(engine.candidates());
        let projector =
            Projector::new(Camera::from_config(&config.camera), config.projection.clone(), info.input_hw[1]);
        let now = Instant::now();
        Ok(Daemon {
            params: FusionParams::for_novelty(&config.fusion, &info.novelty),
            stale_after_ns: config.schedule.stale_after.as_nanos() as u64,
            probs: vec![0.0; info.class_count()],
            condition_probs: vec![0.0; info.condition_count()],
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
            measurements: Vec::with_capacity(max_per_cycle),
            publisher,
            queries,
            map,
            shape,
            snapshot_bytes,
            stats,
            signals,
            log,
            source,
            started: now,
            last_frame: now,
            last_keyframe: now,
            last_publish: now,
            last_stats: now,
            last_snapshot: now,
            last_reject_log: None,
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

    /// Runs until SIGINT/SIGTERM, then persists the map.
    pub fn run(&mut self) -> anyhow::Result<()> {
        tracing::info!(prefix = %self.config.service.prefix, camera = %self.config.service.camera, "terraspecd running");
        self.publish_keyframe();
        while !self.signals.stop_requested() {
            if self.signals.take_reload() {
                self.reload();
            }
            self.cycle();
        }
        tracing::info!("stopping: persisting the map");
        self.persist();
        Ok(())
    }

    /// One pass: queries, at most one frame, periodic stats and snapshots.
    pub fn cycle(&mut self) {
        self.queries.serve(&self.map, self.stale_after_ns, &self.params);
        self.publisher.update_connections();
        self.take_contacts();
        let intake_start = Instant::now();
        let frame = self.intake.newest_frame(wall_ns(), |reason, header| {
            log_rejection(&mut self.last_reject_log, reason, header, &self.config)
        });
        match frame {
            Some(frame) => {
                self.stats.record(Stage::Intake, micros(intake_start));
                self.process(&frame);
            }
            None => {
                if self.map.changed_count() > 0 && self.last_publish.elapsed() >= CONTACT_PUBLISH_PERIOD {
                    self.publish_changes();
                }
                self.intake.wait(IDLE_WAIT)
            }
        }
        let keyframe_period = self.config.service.keyframe_interval;
        if self.last_keyframe.elapsed() >= keyframe_period {
            self.publish_keyframe();
        }
        let stats_period = self.config.service.stats_interval;
        if self.last_stats.elapsed() >= stats_period {
            self.last_stats = Instant::now();
            self.report_stats();
        }
        if self.config.persistence.as_ref().is_some_and(|p| self.last_snapshot.elapsed() >= p.interval) {
            self.last_snapshot = Instant::now();
            self.persist();
        }
    }

    /// Fuses the waiting contact samples into the cells under them and pairs the driven
    /// cells that settled.
    fn take_contacts(&mut self) {
        self.measurements.clear();
        self.contacts.drain(wall_ns(), &mut self.measurements);
        let mut newest = self.map.stamp_ns;
        for m in &self.measurements {
            self.map.fuse_contact(m);
            newest = newest.max(m.stamp_ns);
        }
        self.map.settle_contacts(newest);
    }

    fn process(&mut self, frame: &Frame) {
        let stamp = frame.header().stamp_ns;
        let base = frame.base_in_map;
        self.map.recentre(base.t[0], base.t[1]);
        let patch_start = Instant::now();
        self.candidates.clear();
        let ground = FlatGround::under(&base);
        self.projector.visible_cells(&frame.camera_in_map, self.map.window(), &ground, &mut self.candidates);
        let (stale, uncertain) = (self.stale_after_ns, self.config.schedule.uncertain_std as f32);
        let (map, params) = (&self.map, &self.params);
        let budget = self.budget.cells();
        if let Some(spec) = &self.engine.info().context {
            spec.fill(&frame.header().meta, frame.pixels(), &frame.geometry, &mut self.frame_context);
        }
        self.scheduler.select(&mut self.candidates, budget, |c| map.tier(c.cell, stamp, stale, uncertain, params));
        let work_start = Instant::now();
        let mut fused = 0;
        for batch in 0..self.candidates.len().div_ceil(self.engine.max_batch()) {
            fused += self.infer_and_fuse(frame, batch, stamp, patch_start);
        }
        let work_us = micros(work_start);
        // After an intake reset (a camera on an earlier clock) the map's clock follows the
        // camera; otherwise it only moves forward.
        self.map.stamp_ns = if frame.after_reset { stamp } else { self.map.stamp_ns.max(stamp) };
        self.map.robot = (base.t[0], base.t[1], base.to_pose().yaw());
        self.stats.frames_processed += 1;
        self.stats.cells_updated += fused as u64;
        self.last_frame = Instant::now();
        self.publish_changes();
        // Projection, ranking and publishing: what the frame costs whatever its budget.
        let fixed_us = micros(patch_start) - work_us;
        self.budget.record(self.candidates.len(), f64::from(work_us), f64::from(fixed_us));
        self.stats.cell_budget = self.budget.cells() as u32;
        let age_ns = wall_ns().saturating_sub(stamp);
        if age_ns > 0 && age_ns < 60_000_000_000 {
            self.stats.record(Stage::EndToEnd, age_ns as f32 / 1e3);
        }
    }

    /// Warps, infers and fuses batch `batch` of the chosen candidates; returns cells fused.
    fn infer_and_fuse(&mut self, frame: &Frame, batch: usize, stamp: u64, patch_start: Instant) -> usize {
        let max = self.engine.max_batch();
        let chosen = &self.candidates[batch * max..((batch + 1) * max).min(self.candidates.len())];
        let info = self.engine.info();
        let (hw, patch_bytes) = (info.input_hw, info.patch_bytes());
        let input = self.engine.input_mut();
        let start = if batch == 0 { patch_start } else { Instant::now() };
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
        self.stats.record(Stage::Patching, micros(start));
        let infer_start = Instant::now();
        let n = chosen.len();
        if let Err(e) = self.engine.run(n) {
            tracing::error!(error = %e, "inference failed; frame skipped");
            return 0;
        }
        let predictions = self.engine.predictions(n);
        self.stats.record(Stage::Inference, micros(infer_start));
        self.stats.inference_batches += 1;
        self.stats.inference_patches += n as u64;
        let fusion_start = Instant::now();
        let info = self.engine.info();
        let (b, k) = (info.bands(), info.class_count());
        let mut fused = 0;
        for (i, c) in chosen.iter().enumerate() {
            softmax_into(&predictions.class_logits[i * k..(i + 1) * k], &mut self.probs);
            let m = self.condition_probs.len();
            if m > 0 {
                softmax_into(&predictions.condition_logits[i * m..(i + 1) * m], &mut self.condition_probs);
            }
            let obs = Observation {
                stamp_ns: stamp,
                quality: c.quality.max(1e-3),
                spectrum: &predictions.spectrum[i * b..(i + 1) * b],
                class_probs: &self.probs,
                condition_probs: &self.condition_probs,
                friction_mean: predictions.friction[2 * i],
                friction_log_var: predictions.friction[2 * i + 1],
            };
            if let Some(outcome) =
                self.map.fuse(c.cell, &obs, &self.params, &info.novelty, info.spectral_noise.as_ref())
            {
                fused += 1;
                self.stats.shifts_detected += u64::from(outcome.shifted);
                if let Some(tap) = &self.view_tap {
                    let class_id = argmax(&self.probs).0 as u8;
                    let view = ViewRecord { cell: c.cell, stamp_ns: stamp, class_id, friction: obs.friction_mean };
                    let _ = tap.try_send(view);
                }
            }
        }
        self.stats.record(Stage::Fusion, micros(fusion_start));
        fused
    }

    /// Publishes what the frame changed: an update, or a reset and a keyframe after a
    /// window jump.
    fn publish_changes(&mut self) {
        let start = Instant::now();
        let now = self.map_clock();
        let sent = self.publisher.publish_changes(&mut self.map, now, self.stale_after_ns, &self.params);
        self.last_publish = Instant::now();
        let stage = if matches!(sent, Ok(Sent::ResetAndKeyframe)) {
            self.last_keyframe = Instant::now();
            Stage::Keyframe
        } else {
            Stage::Publish
        };
        self.count_publish(sent.map(|_| ()));
        self.stats.record(stage, micros(start));
    }

    /// Publishes a keyframe.
    fn publish_keyframe(&mut self) {
        let start = Instant::now();
        let now = self.map_clock();
        let sent = self.publisher.publish_keyframe(&mut self.map, now, self.stale_after_ns, &self.params);
        self.count_publish(sent);
        self.last_keyframe = Instant::now();
        self.stats.record(Stage::Keyframe, micros(start));
    }

    /// The map's clock carried forward by the host time since the last frame, so a keyframe
    /// sent while the camera is silent shows ages, STALE flags and std growing.
    fn map_clock(&self) -> u64 {
        self.map.stamp_ns.saturating_add(self.last_frame.elapsed().as_nanos() as u64)
    }

    fn count_publish(&mut self, sent: Result<(), crate::output::publish::PublishError>) {
        if let Err(e) = sent {
            self.stats.publish_failures += 1;
            tracing::warn!(error = %e, "map not published");
        }
    }

    fn report_stats(&mut self) {
        let observed = self.map.coverage(self.stats.ages_mut());
        let mut sample = self.stats.sample(
            &self.intake.counters,
            &self.queries.counters,
            self.started.elapsed().as_nanos() as u64,
            self.map.sequence,
            observed,
            self.map.window().len() as u32,
        );
        sample.epoch = self.publisher.epoch();
        let c = &self.contacts.counters;
        sample.contacts_received = c.received;
        sample.contact_rejected = c.rejected;
        sample.receive_errors += c.receive_errors;
        sample.receive_capped += c.receive_capped;
        if let Err(e) = self.publisher.publish_stats(&sample) {
            tracing::warn!(error = %e, "stats not published");
        }
        if let Err(e) = self.publisher.publish_corrections(&self.map, self.contacts.source_ids()) {
            tracing::warn!(error = %e, "corrections not published");
        }
    }

    /// Writes a snapshot now (also called at shutdown).
    pub fn persist(&mut self) {
        let Some(persistence) = &self.config.persistence else { return };
        snapshot::encode_into(&self.map, &self.shape, &mut self.snapshot_bytes);
        match snapshot::write_atomic(&persistence.path, &self.snapshot_bytes) {
            Ok(()) => {
                tracing::debug!(path = %persistence.path.display(), sequence = self.map.sequence, "snapshot written")
            }
            Err(e) => tracing::warn!(error = %e, "snapshot not written"),
        }
    }

    fn reload(&mut self) {
        let Some(source) = &self.source else {
            tracing::info!("SIGHUP: no config file to reload (running on defaults)");
            return;
        };
        let outcome = source.load().context("reloading config").and_then(|new| {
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
            Err(e) => tracing::warn!(error = format!("{e:#}"), "SIGHUP: reload refused, settings unchanged"),
        }
    }

    /// The model's class names, in map order.
    pub fn classes(&self) -> &[String] {
        &self.engine.info().classes
    }
}

fn restore_snapshot(config: &Config, shape: &MapShape, map: &mut TerrainMap) {
    let Some(persistence) = &config.persistence else { return };
    let path = persistence.path.display().to_string();
    match snapshot::restore(&persistence.path, shape, map) {
        Ok(Some(_)) if map.stamp_ns > wall_ns().saturating_add(config.intake.max_stamp_lead_ns) => {
            tracing::warn!(
                path,
                stamp_ns = map.stamp_ns,
                "snapshot is stamped in the future (a clock that jumped, or a stamp intake now rejects): \
                 starting with an empty map"
            );
            let contacts = map.contacts().cleared();
            *map = TerrainMap::new(&config.map, shape.bands as usize).with_contacts(contacts);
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
            tracing::info!(path, sequence = map.sequence, format = found.version, "map restored from snapshot")
        }
        Ok(None) => tracing::info!(path, "no snapshot; starting with an empty map"),
        Err((e, aside)) => tracing::warn!(
            error = %e,
            moved_to = ?aside.map(|p| p.display().to_string()),
            "snapshot not restored; starting with an empty map"
        ),
    }
}

fn log_rejection(last: &mut Option<Instant>, reason: FrameRejection, header: &FrameHeader, config: &Config) {
    let period = config.intake.log_interval;
    if last.is_none_or(|t| t.elapsed() >= period) {
        *last = Some(Instant::now());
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
        restore_snapshot(&config, &shape, &mut map);
        map
    }

    #[test]
    fn a_snapshot_stamped_beyond_the_lead_is_not_restored() {
        // A snapshot from before the hardening could carry a stamp an hour ahead: restored,
        // every cell would read STALE until the clock caught up.
        let hour_ahead = wall_ns() + 3_600_000_000_000;
        assert_eq!(restored(hour_ahead).sequence, 0, "a future-stamped snapshot was restored");
        assert_eq!(restored(wall_ns()).sequence, 77, "a current snapshot was not restored");
    }
}
