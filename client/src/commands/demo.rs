//! `terraspec demo`: the whole system in one command — terraspecd with the default config
//! and shipped model, the synthetic robot with rain partway, and a live view or a line of
//! stats per second; at the end a PNG of the map and a summary scored against the truth.

use std::collections::{BTreeMap, HashMap, HashSet};
use std::io::IsTerminal;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc::{Receiver, SyncSender};
use std::sync::{mpsc, Arc, Mutex};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use anyhow::{bail, Context, Result};
use serde::Serialize;
use terraspec_core::config::Config;
use terraspec_ipc::map::{provenance, NO_CLASS, NO_CONDITION};
use terraspec_ipc::stats::{Stage, StatsSample};
use terraspec_ipc::truth::condition;
use terraspec_sim::drive::{drive_synthetic, SyntheticOptions};
use terraspec_sim::perturb::Perturbation;
use terraspecd::{Daemon, HostClock, Signals, ViewRecord};

use super::camera::wheels_from;
use super::demo_condition;
use super::demo_learning::{self, CurvePoint, FinalCells, CURVE_PERIOD_S};
use super::render::{write_png, Layer};
use super::stats::rejection_counts;
use super::watch::{compose, TerminalGuard};
use crate::cli::{DemoArgs, GlobalArgs};
use crate::connect::{Connection, MapFeed};
use terraspec_eval::calibration::score_calibration;
use terraspec_eval::{score_friction, score_latest_views, score_map, score_novelty, FrictionScore, MapCopy, TruthGrid};

/// A wet cell has followed the rain once its friction is this close to the wet truth...
const FOLLOWED_WITHIN: f32 = 0.1;
/// ...within this many observations of its first one after the rain.
const FOLLOW_OBSERVATIONS: u32 = 5;
/// Only cells whose truth the rain moved at least this far are tracked: one that stays
/// within [`FOLLOWED_WITHIN`] of both truths "follows" without changing.
const MIN_TRUTH_GAP: f32 = 0.1;
/// Longest wait for the daemon to load the model and open its services.
const STARTUP_TIMEOUT: Duration = Duration::from_secs(120);

/// The demo's summary (`--json` prints it as one object).
#[derive(Debug, Clone, Serialize)]
pub struct Summary {
    /// Frames the daemon fused.
    pub frames: u64,
    /// Every nonzero rejection counter of the final stats report (`rejected_<reason>`,
    /// `pose_rejected_<reason>`, `contact_rejected_<reason>`, as `terraspec stats` names
    /// them): a run without perturbations rejects nothing a well-behaved camera or wheel sent.
    pub rejections: BTreeMap<String, u64>,
    /// Cells of the final map with at least one observation.
    pub cells_observed: usize,
    /// Fraction of observed cells whose class matches the truth.
    pub class_accuracy: f64,
    /// Expected calibration error of the final map's fused class probabilities (15 bins,
    /// top label) over the camera-seen cells with a trained truth class (null without truth).
    pub class_ece: Option<f64>,
    /// The same of its fused condition probabilities, over the camera-seen cells with them.
    pub condition_ece: Option<f64>,
    /// Mean top-label confidence of the fused class probabilities over the cells
    /// [`Self::class_ece`] scores (above their accuracy: overconfident; below: under).
    pub class_confidence: Option<f64>,
    /// The same of the fused condition probabilities, over [`Self::condition_ece`]'s cells.
    pub condition_confidence: Option<f64>,
    /// Mean absolute friction error over observed cells.
    pub friction_mae: f64,
    /// Class accuracy of a no-fusion baseline: each observed cell's latest view, unfused.
    pub class_accuracy_latest_baseline: f64,
    /// Friction MAE of the same baseline (the latest view's own prediction).
    pub friction_mae_latest_baseline: f64,
    /// Cells the baseline scored (observed cells with a camera view).
    pub cells_latest_baseline: usize,
    /// Fraction of observed cells with a condition whose condition matches the truth (null
    /// while the model has no condition head).
    pub condition_accuracy: Option<f64>,
    /// The same over the same cells, of the head's fused probabilities alone (the
    /// condition estimator's shadow, from the daemon's final map).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub condition_accuracy_head_only: Option<f64>,
    /// Published condition counts by truth condition (rows dry, wet, icy) and the model's
    /// condition (columns, in its order).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub condition_confusion: Option<Vec<Vec<usize>>>,
    /// The same of the head's fused probabilities alone.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub condition_confusion_head_only: Option<Vec<Vec<usize>>>,
    /// Fraction of observed cells with a published condition (a cell's first condition
    /// waits for `condition.decide-probability`).
    pub condition_coverage: f64,
    /// Condition accuracy of the published probabilities' argmax over every observed cell
    /// with probabilities, decided or not (comparable across runs whatever their coverage).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub condition_accuracy_all_cells: Option<f64>,
    /// [`Self::condition_accuracy`] over the cells observed again since the rain started.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub condition_accuracy_seen_since_rain: Option<f64>,
    /// ... and over those last observed before it (what nothing but their neighbours and
    /// time can tell the map).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub condition_accuracy_unseen_since_rain: Option<f64>,
    /// Cells behind [`Self::condition_accuracy_unseen_since_rain`].
    #[serde(skip_serializing_if = "Option::is_none")]
    pub cells_condition_unseen_since_rain: Option<usize>,
    /// The condition map beside the truth's (PNG).
    pub condition_png: String,
    /// Median time from a tracked wet cell's first observation after the rain started to
    /// its published condition being wet (s), over the tracked cells that got there.
    pub wet_follow_latency_s_p50: Option<f64>,
    /// Tracked wet cells whose published condition became wet.
    pub wet_cells_called_wet: usize,
    /// Median frames between a tracked wet cell's first observation after the rain and its
    /// friction coming within 0.1 of the wet truth, over the cells that did (null if none).
    pub wet_follow_frames: Option<f64>,
    /// Median observations of a tracked wet cell until it followed (same cells).
    pub wet_follow_observations: Option<f64>,
    /// Wet cells seen dry before the rain and again after it, whose truth the rain moved by
    /// at least 0.1.
    pub wet_cells_tracked: usize,
    /// Of those, how many came within 0.1 of the wet truth within 5 observations.
    pub wet_cells_followed: usize,
    /// `wet_cells_followed / wet_cells_tracked` (null when none was tracked).
    pub wet_cells_followed_fraction: Option<f64>,
    /// Before the rain, when no surface changed: the shifts the map confirmed plus every
    /// change of a dry cell's published condition away from dry, per 10,000 cell
    /// observations of that phase.
    pub dry_false_shifts_per_10k: Option<f64>,
    /// Shifts confirmed before the rain.
    pub dry_shifts: u64,
    /// Changes of a dry cell's published condition away from dry before the rain.
    pub dry_condition_changes: u64,
    /// Cell observations fused before the rain.
    pub dry_observations: u64,
    /// Fraction of observed cells whose friction is within 2 reported std of the truth.
    pub friction_coverage_2sigma: f64,
    /// Whether the wheels published their contacts (`--no-contacts`: they drove silently).
    pub contacts: bool,
    /// Bias of the miscalibrated wheel (0 for none).
    pub contact_bias: f64,
    /// Observed cells the wheels drove over.
    pub cells_driven: usize,
    /// Observed cells the wheels never touched whose true class some driven cell has.
    pub cells_seen_only: usize,
    /// Observed cells whose friction contacts measured (provenance MEASURED).
    pub cells_measured: usize,
    /// Observed cells whose model friction the online correction adjusted (CORRECTED).
    pub cells_corrected: usize,
    /// Whether the online friction learner ran (`--online`).
    pub online: bool,
    /// Observed cells that published friction learned by appearance (LEARNED).
    pub cells_learned: usize,
    /// The class-keyed correction's friction MAE on the seen-only cells, from the daemon's
    /// final map: what the same run publishes without the learner (its shadow).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub friction_mae_seen_only_class_keyed: Option<f64>,
    /// Offline ceiling on the final map: the seen-only cells' friction predicted from the
    /// driven cells' measured friction by their 5 nearest appearances.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub friction_mae_seen_only_ceiling_knn: Option<f64>,
    /// The same ceiling by a Bayesian linear regression on appearance fitted once.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub friction_mae_seen_only_ceiling_blr: Option<f64>,
    /// Seen-only cells the ceilings scored, and driven cells they learned from.
    pub ceiling_cells: usize,
    /// See [`Self::ceiling_cells`].
    pub ceiling_driven: usize,
    /// The seen-only cells' friction MAE and ±2σ coverage every 10 s of the run, and at
    /// its end.
    pub friction_mae_seen_only_learning_curve: Vec<CurvePoint>,
    /// The learning curve's PNG.
    pub learning_curve_png: String,
    /// Friction MAE over the driven cells, contacts on.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub friction_mae_driven_contacts: Option<f64>,
    /// Friction MAE over the seen-only cells of driven classes, contacts on.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub friction_mae_seen_only_contacts: Option<f64>,
    /// ±2σ coverage over all observed cells, contacts on.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub friction_coverage_2sigma_contacts: Option<f64>,
    /// Once it rained: the seen-only figure over the cells the camera saw again after the
    /// rain began (the ones the map can know are wet).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub friction_mae_seen_only_seen_since_rain: Option<f64>,
    /// Once it rained: the seen-only figure over the cells last seen before the rain (their
    /// truth may have changed unseen; only their neighbours can tell).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub friction_mae_seen_only_unseen_since_rain: Option<f64>,
    /// Cells behind [`Self::friction_mae_seen_only_seen_since_rain`].
    #[serde(skip_serializing_if = "Option::is_none")]
    pub cells_seen_only_seen_since_rain: Option<usize>,
    /// Cells behind [`Self::friction_mae_seen_only_unseen_since_rain`].
    #[serde(skip_serializing_if = "Option::is_none")]
    pub cells_seen_only_unseen_since_rain: Option<usize>,
    /// Friction MAE over the driven cells, contacts off.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub friction_mae_driven_no_contacts: Option<f64>,
    /// Friction MAE over the seen-only cells of driven classes, contacts off.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub friction_mae_seen_only_no_contacts: Option<f64>,
    /// ±2σ coverage over all observed cells, contacts off.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub friction_coverage_2sigma_no_contacts: Option<f64>,
    /// `--unseen`: observed, camera-seen cells of ground no model was trained on.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub cells_unseen: Option<usize>,
    /// `--unseen`: AUROC of the cells' novelty, unseen against trained ground (0.5: chance).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub novelty_auroc_unseen: Option<f64>,
    /// `--unseen`: fraction of unseen-ground cells flagged NOVEL.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub novel_fraction_unseen: Option<f64>,
    /// `--unseen`: fraction of trained-ground cells flagged NOVEL.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub novel_fraction_known: Option<f64>,
    /// `--unseen`: friction MAE over the unseen-ground cells.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub friction_mae_unseen: Option<f64>,
    /// `--unseen`: ±2σ coverage over the unseen-ground cells.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub friction_coverage_2sigma_unseen: Option<f64>,
    /// Frame stamp to map published, median (ms).
    pub latency_p50_ms: f64,
    /// Frame stamp to map published, 99th percentile (ms).
    pub latency_p99_ms: f64,
    /// The PNG written.
    pub map_png: String,
    /// With `--ros2`: the ROS 2 face's counters (GridMaps sent, their bytes, refusals).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub ros2: Option<serde_json::Value>,
}

/// Resolves the shipped model: the config's path if it exists, else the source tree's.
pub(crate) fn shipped_model(config: &Config) -> PathBuf {
    let p = &config.model_path;
    if p.is_file() || p.is_absolute() {
        return p.clone();
    }
    Path::new(env!("CARGO_MANIFEST_DIR")).join("..").join(p)
}

/// Starts the daemon in a thread; returns its class names once it is ready.
pub(crate) fn start_daemon(
    config: Config,
    signals: Signals,
    tap: SyncSender<ViewRecord>,
) -> Result<(JoinHandle<Result<FinalCells>>, Vec<String>)> {
    let (ready_tx, ready_rx) = mpsc::channel();
    let handle = std::thread::spawn(move || -> Result<FinalCells> {
        let mut progress = |line: &str| eprintln!("[demo] {line}");
        let clock = Arc::new(HostClock::new());
        let built = Daemon::build(config, None, signals, None, clock, &mut progress).map_err(anyhow::Error::from);
        match built {
            Ok(daemon) => {
                let mut daemon = daemon.with_view_tap(tap);
                let _ = ready_tx.send(Ok(daemon.classes().to_vec()));
                daemon.run()?;
                Ok(demo_learning::final_cells(&daemon))
            }
            Err(e) => {
                let _ = ready_tx.send(Err(format!("{e:#}")));
                Err(e)
            }
        }
    });
    match ready_rx.recv_timeout(STARTUP_TIMEOUT) {
        Ok(Ok(classes)) => Ok((handle, classes)),
        Ok(Err(e)) => bail!("terraspecd did not start: {e}"),
        Err(_) => bail!("terraspecd did not start within {STARTUP_TIMEOUT:?}"),
    }
}

/// Per wet cell: map sequence and observation count at its first post-rain observation,
/// when its friction followed, and the stamps of that observation and of its published
/// condition first being wet.
#[derive(Debug, Clone, Copy)]
struct WetTrack {
    first: Option<(u64, u32)>,
    followed: Option<(u64, u32)>,
    first_seen_ns: Option<u64>,
    called_wet_ns: Option<u64>,
}

/// Scores maps as they arrive, tracks how wet cells follow the rain, and counts the
/// shifts confirmed before it (false ones: no surface changes while it is dry).
#[derive(Default)]
struct Scorer {
    truth: Option<TruthGrid>,
    rain_ns: u64,
    wet: HashMap<(i64, i64), WetTrack>,
    /// Per world cell seen before the rain: its observation count, last shift stamp and
    /// published condition in the previous map.
    dry_seen: HashMap<(i64, i64), (u32, u64, u8)>,
    dry_shifts: u64,
    dry_condition_changes: u64,
    dry_observations: u64,
    /// Each cell's latest view, unfused (class id, friction): the no-fusion baseline.
    latest: HashMap<(i64, i64), (u8, f32)>,
    /// The learning curve, and when the first map came.
    curve: Vec<CurvePoint>,
    first_map: Option<Instant>,
}

impl Scorer {
    fn observe_truth(&mut self, truth: Option<TruthGrid>, map: &MapCopy) {
        let Some(truth) = truth else { return };
        if truth.header.rain_started_ns != 0 && self.rain_ns == 0 {
            self.rain_ns = truth.header.rain_started_ns;
            self.start_tracking(&truth, map);
        }
        self.truth = Some(truth);
    }

    /// Wet cells already observed dry, whose truth the rain moved, are the ones whose change
    /// we can time (`self.truth` still holds the dry truth).
    fn start_tracking(&mut self, truth: &TruthGrid, map: &MapCopy) {
        let at =
            |grid: &TruthGrid, x: f64, y: f64| grid.header.cell_index(x, y).and_then(|j| grid.cells.get(j)).copied();
        for (i, cell) in map.cells.iter().enumerate().filter(|(_, c)| c.is_observed()) {
            let (x, y) = map.header.cell_centre(i);
            let Some(wet) = at(truth, x, y).filter(|t| t.condition == condition::WET) else { continue };
            let moved = self.truth.as_ref().and_then(|dry| at(dry, x, y)).is_some_and(|dry| {
                dry.condition != condition::WET && (dry.friction - wet.friction).abs() >= MIN_TRUTH_GAP
            });
            if moved && cell.last_observed_ns < self.rain_ns {
                self.wet.insert(
                    map.world_cell(i),
                    WetTrack { first: None, followed: None, first_seen_ns: None, called_wet_ns: None },
                );
            }
        }
    }

    fn observe_map(&mut self, map: &MapCopy) {
        if self.rain_ns == 0 {
            return self.observe_dry(map);
        }
        let Some(truth) = &self.truth else { return };
        let wet = condition_id(map, "wet");
        for (i, cell) in map.cells.iter().enumerate() {
            let (x, y) = map.header.cell_centre(i);
            let Some(track) = self.wet.get_mut(&map.world_cell(i)) else { continue };
            if cell.last_observed_ns <= self.rain_ns {
                continue;
            }
            // Its first view after the rain: the earliest stamp a map shows it observed.
            let first_seen = *track.first_seen_ns.get_or_insert(cell.last_observed_ns);
            if track.called_wet_ns.is_none() && Some(cell.condition_id) == wet {
                track.called_wet_ns = Some(map.header.stamp_ns.max(first_seen));
            }
            if track.followed.is_some() {
                continue;
            }
            let now = (map.header.sequence, cell.observations);
            let first = *track.first.get_or_insert(now);
            let t = truth.header.cell_index(x, y).and_then(|j| truth.cells.get(j));
            if t.is_some_and(|t| (cell.friction_mean - t.friction).abs() <= FOLLOWED_WITHIN) {
                track.followed = Some((now.0 - first.0, now.1.saturating_sub(first.1) + 1));
            }
        }
    }

    /// Counts, before the rain, the observations each dry cell gained, the shifts it
    /// confirmed and the changes of its published condition away from dry since the
    /// previous map (at most one a map: the daemon fuses a cell at
    /// most once a frame and maps come every frame or two).
    fn observe_dry(&mut self, map: &MapCopy) {
        let dry = condition_id(map, "dry");
        let truth = self.truth.as_ref();
        for (i, cell) in map.cells.iter().enumerate().filter(|(_, c)| c.is_observed()) {
            let (x, y) = map.header.cell_centre(i);
            // Dry ground only (the icy zone is icy from the start).
            let t = truth.and_then(|t| t.header.cell_index(x, y).and_then(|j| t.cells.get(j)));
            if t.is_some_and(|t| t.condition != condition::DRY) {
                continue;
            }
            let key = map.world_cell(i);
            let now = (cell.observations, cell.last_shift_ns, cell.condition_id);
            let Some((observations, shift_ns, condition)) = self.dry_seen.insert(key, now) else {
                self.dry_observations += u64::from(now.0);
                continue;
            };
            self.dry_observations += u64::from(now.0.saturating_sub(observations));
            self.dry_shifts += u64::from(now.1 != shift_ns && now.1 != 0);
            // A cell that left the window and came back is a new cell (its count restarted),
            // and one without a condition yet has not changed it.
            let same_cell = now.0 >= observations;
            let changed = Some(condition) == dry && now.2 != condition && now.2 != NO_CONDITION;
            self.dry_condition_changes += u64::from(dry.is_some() && same_cell && changed);
        }
    }

    /// Adds the learning curve's point once another [`CURVE_PERIOD_S`] has passed since
    /// the first map.
    fn record_curve(&mut self, map: &MapCopy, driven: &Mutex<HashSet<(i64, i64)>>) -> Result<()> {
        let first = *self.first_map.get_or_insert_with(Instant::now);
        let t_s = first.elapsed().as_secs_f64();
        let due = (self.curve.len() + 1) as f64 * CURVE_PERIOD_S;
        let Some(truth) = self.truth.as_ref().filter(|_| t_s >= due) else { return Ok(()) };
        let driven = driven.lock().map_err(|_| anyhow::anyhow!("driven-cell set poisoned"))?;
        self.curve.push(demo_learning::curve_point(map, truth, &driven, due));
        Ok(())
    }

    /// Ends the learning curve with the final map's point (the run's figure), unless a
    /// point was recorded in the last second.
    fn finish_curve(&mut self, map: &MapCopy, driven: &HashSet<(i64, i64)>) {
        let (Some(first), Some(truth)) = (self.first_map, self.truth.as_ref()) else { return };
        let t_s = first.elapsed().as_secs_f64();
        if self.curve.last().is_none_or(|p| p.t_s + 1.0 < t_s) {
            self.curve.push(demo_learning::curve_point(map, truth, driven, t_s));
        }
    }

    /// Takes the views the daemon fused since the last call.
    fn take_views(&mut self, views: &Receiver<ViewRecord>) {
        while let Ok(v) = views.try_recv() {
            self.latest.insert(v.cell, (v.class_id, v.friction));
        }
    }

    /// (median seconds from a tracked cell's first view after the rain to its published
    /// condition being wet, cells called wet).
    fn wet_latency(&self) -> (Option<f64>, usize) {
        let mut latency: Vec<f64> = self
            .wet
            .values()
            .filter_map(|t| Some(t.called_wet_ns?.saturating_sub(t.first_seen_ns?) as f64 / 1e9))
            .collect();
        let called = latency.len();
        (median(&mut latency), called)
    }

    /// (median frames, median observations, tracked, followed).
    fn wet_follow(&self) -> (Option<f64>, Option<f64>, usize, usize) {
        let seen: Vec<_> = self.wet.values().filter(|t| t.first.is_some()).collect();
        let mut frames: Vec<f64> = seen.iter().filter_map(|t| t.followed.map(|f| f.0 as f64)).collect();
        let mut obs: Vec<f64> = seen.iter().filter_map(|t| t.followed.map(|f| f64::from(f.1))).collect();
        let in_time = obs.iter().filter(|&&o| o <= f64::from(FOLLOW_OBSERVATIONS)).count();
        (median(&mut frames), median(&mut obs), seen.len(), in_time)
    }
}

/// The index of the map's condition named `name`, if it has one.
fn condition_id(map: &MapCopy, name: &str) -> Option<u8> {
    (0..map.header.condition_count as usize).find(|&c| map.header.condition_name(c) == name).map(|c| c as u8)
}

fn median(v: &mut [f64]) -> Option<f64> {
    if v.is_empty() {
        return None;
    }
    v.sort_by(f64::total_cmp);
    Some(v[v.len() / 2])
}

/// The live view or the headless stats lines.
enum View {
    Terminal(TerminalGuard),
    Lines { last: Instant, start: Instant },
}

impl View {
    /// True when the operator pressed q, Esc or Ctrl-C in the live view (raw mode turns
    /// Ctrl-C into a key, not a signal).
    fn quit_requested(&self) -> Result<bool> {
        use crossterm::event::{self, Event, KeyCode, KeyModifiers};
        if !matches!(self, View::Terminal(_)) {
            return Ok(false);
        }
        while event::poll(Duration::ZERO)? {
            if let Event::Key(k) = event::read()? {
                let ctrl_c = k.code == KeyCode::Char('c') && k.modifiers.contains(KeyModifiers::CONTROL);
                if ctrl_c || matches!(k.code, KeyCode::Char('q') | KeyCode::Esc) {
                    return Ok(true);
                }
            }
        }
        Ok(false)
    }

    fn show(&mut self, map: &MapCopy, stats: Option<&StatsSample>, scorer: &Scorer) -> Result<()> {
        match self {
            View::Terminal(_) => {
                let (cols, rows) = crossterm::terminal::size().unwrap_or((80, 24));
                compose(map, stats, cols, rows).paint(&mut std::io::stdout().lock())?;
            }
            View::Lines { last, start } if last.elapsed() >= Duration::from_secs(1) => {
                *last = Instant::now();
                let score = scorer.truth.as_ref().map(|t| score_map(map, t));
                let e2e = stats.map(|s| s.stages[Stage::EndToEnd as usize]).unwrap_or_default();
                eprintln!(
                    "[demo] t={:>3}s frames={} cells={} accuracy={} friction_mae={} e2e p50={:.0}ms p99={:.0}ms{}",
                    start.elapsed().as_secs(),
                    stats.map_or(0, |s| s.frames_processed),
                    map.observed_count(),
                    score.map_or("-".into(), |s| format!("{:.3}", s.class_accuracy)),
                    score.map_or("-".into(), |s| format!("{:.3}", s.friction_mae)),
                    e2e.p50_us / 1e3,
                    e2e.p99_us / 1e3,
                    if scorer.rain_ns != 0 { " raining" } else { "" },
                );
            }
            View::Lines { .. } => {}
        }
        Ok(())
    }
}

/// Runs the demo.
pub fn run(global: &GlobalArgs, args: &DemoArgs) -> Result<()> {
    if let Some(n) = args.fleet {
        return super::demo_fleet::run(global, args, n as usize);
    }
    let loaded = match &args.config {
        Some(p) => Config::load(p).map_err(|e| anyhow::anyhow!("{}: {e}", p.display()))?,
        None => Config::default_config(),
    };
    let model = args.model.clone().unwrap_or_else(|| shipped_model(&loaded));
    let config = loaded
        .edit(|raw| {
            raw.service.prefix = global.prefix.clone();
            raw.model.path = model.display().to_string();
            raw.persistence.path = String::new();
            raw.learner.enabled = args.online == "on";
            if args.perturb {
                // The lens is calibrated; the mount error, jitter and latency stay unknown.
                Perturbation::STANDARD.calibrated_lens(&mut raw.camera);
            }
        })
        .map_err(|e| anyhow::anyhow!("{e}"))?;
    let learner = config.learner.clone();
    let signals = Signals::install().context("cannot install signal handlers")?;
    eprintln!("[demo] starting terraspecd on prefix '{}' with {}", global.prefix, config.model_path.display());
    // Room for ten seconds of views at 2,000 a second; the scorer drains it ten times a second.
    let (tap, views) = mpsc::sync_channel(1 << 15);
    let (daemon, classes) = start_daemon(config, signals.clone(), tap)?;
    let stop = signals.stop_flag();
    let camera_done = Arc::new(AtomicBool::new(false));
    let driven = Arc::new(Mutex::new(HashSet::new()));
    let ros2 = match &args.ros2 {
        Some(endpoint) => Some(super::demo_ros2::start(&global.prefix, endpoint, Path::new("."))?),
        None => None,
    };
    let camera = start_camera(global, args, classes, &stop, &camera_done, &driven)?;
    let outcome = watch_and_score(global, args, &stop, &camera_done, &driven, &views);
    let ros2 = ros2.map(super::demo_ros2::Ros2Face::finish).transpose();
    signals.request_stop();
    let frames_published = camera.join().map_err(|_| anyhow::anyhow!("camera thread panicked"))??;
    let final_cells = daemon.join().map_err(|_| anyhow::anyhow!("daemon thread panicked"))??;
    let (mut summary, evidence) = outcome?;
    summary.ros2 = ros2?;
    learning_figures(&mut summary, &evidence, &final_cells, &learner)?;
    eprintln!("[demo] camera published {frames_published} frames");
    print_summary(&summary, args.json)
}

/// The final map as planners last saw it, its truth, and the cells the wheels drove over.
struct Evidence {
    map: MapCopy,
    truth: Option<TruthGrid>,
    driven: HashSet<(i64, i64)>,
    /// When the rain started (0: it did not).
    rain_ns: u64,
}

/// Fills in the learner's shadow and ceilings from the daemon's final map, and draws the
/// learning curve.
fn learning_figures(
    summary: &mut Summary,
    evidence: &Evidence,
    cells: &FinalCells,
    learner: &terraspec_core::config::raw::RawLearner,
) -> Result<()> {
    if let Some(truth) = &evidence.truth {
        let c = demo_condition::condition_figures(&evidence.map, truth, cells, evidence.rain_ns);
        if c.head_only.cells > 0 {
            summary.condition_accuracy_head_only = Some(c.head_only.accuracy);
            summary.condition_accuracy_all_cells = Some(c.all_cells.accuracy);
            if let Some((seen, unseen)) = &c.by_rain {
                summary.condition_accuracy_seen_since_rain = Some(seen.accuracy).filter(|v| v.is_finite());
                summary.condition_accuracy_unseen_since_rain = Some(unseen.accuracy).filter(|v| v.is_finite());
                summary.cells_condition_unseen_since_rain = Some(unseen.cells);
            }
            summary.condition_confusion = Some(c.published.confusion);
            summary.condition_confusion_head_only = Some(c.head_only.confusion);
        }
        let f = demo_learning::figures(&evidence.map, truth, &evidence.driven, cells, learner);
        summary.friction_mae_seen_only_class_keyed = f.class_keyed;
        summary.friction_mae_seen_only_ceiling_knn = f.ceiling_knn;
        summary.friction_mae_seen_only_ceiling_blr = f.ceiling_blr;
        (summary.ceiling_cells, summary.ceiling_driven) = (f.ceiling_cells, f.ceiling_driven);
    }
    let path = Path::new(&summary.learning_curve_png);
    demo_learning::draw_curve(
        &summary.friction_mae_seen_only_learning_curve,
        summary.friction_mae_seen_only_class_keyed,
        path,
    )
}

fn start_camera(
    global: &GlobalArgs,
    args: &DemoArgs,
    classes: Vec<String>,
    stop: &Arc<AtomicBool>,
    done: &Arc<AtomicBool>,
    driven: &Arc<Mutex<HashSet<(i64, i64)>>>,
) -> Result<JoinHandle<Result<u64>>> {
    let opts = synthetic_options(args, driven)?;
    let (prefix, stop, done) = (global.prefix.clone(), Arc::clone(stop), Arc::clone(done));
    Ok(std::thread::spawn(move || {
        let report = drive_synthetic(&prefix, &opts, &classes, &stop);
        done.store(true, Ordering::Relaxed);
        Ok(report?.frames)
    }))
}

/// Frames a second of the demo's camera unless `--fps` says otherwise.
pub const DEMO_FPS: f64 = 10.0;

/// The demo's synthetic robot as `args` describe it, recording its driven cells in `driven`.
pub(crate) fn synthetic_options(args: &DemoArgs, driven: &Arc<Mutex<HashSet<(i64, i64)>>>) -> Result<SyntheticOptions> {
    let (wheels, contact_hz, publish_contacts) = wheels_from(&args.contacts)?;
    Ok(SyntheticOptions {
        fps: args.fps.unwrap_or(DEMO_FPS),
        duration: Some(args.duration),
        rain_at: Some(args.rain_at.unwrap_or(args.duration / 2)),
        seed: args.seed,
        speed: args.speed,
        phase: 0.0,
        assets: args.assets.clone().unwrap_or_else(terraspec_sim::tiles::default_assets_dir),
        config: args.config.clone(),
        wheels,
        contact_hz,
        publish_contacts,
        driven: Some(Arc::clone(driven)),
        perturb: args.perturb.then_some(Perturbation::STANDARD),
        unseen: args.unseen,
        frame_exposure: args.frame_exposure,
        shared_light: args.shared_light,
        metadata: !args.no_metadata,
    })
}

fn watch_and_score(
    global: &GlobalArgs,
    args: &DemoArgs,
    stop: &AtomicBool,
    camera_done: &AtomicBool,
    driven: &Mutex<HashSet<(i64, i64)>>,
    views: &Receiver<ViewRecord>,
) -> Result<(Summary, Evidence)> {
    let conn = Connection::open(&global.prefix, global.timeout)?;
    let mut feed: MapFeed = conn.map_feed()?;
    let stats_feed = conn.stats_feed()?;
    let truth_feed = conn.truth_feed()?;
    let mut map = feed.wait_first(global.timeout)?;
    let interactive = !args.headless && std::io::stdout().is_terminal();
    let mut view = match interactive {
        true => View::Terminal(TerminalGuard::enter()?),
        false => View::Lines { last: Instant::now(), start: Instant::now() },
    };
    let (mut scorer, mut stats) = (Scorer::default(), None);
    while !stop.load(Ordering::Relaxed) && !camera_done.load(Ordering::Relaxed) {
        feed.wait_event(Duration::from_millis(100))?;
        if let Some(latest) = feed.try_latest()? {
            map = latest;
            scorer.observe_truth(truth_feed.latest()?, &map);
            scorer.observe_map(&map);
            scorer.record_curve(&map, driven)?;
        }
        scorer.take_views(views);
        if let Some(s) = stats_feed.latest()? {
            stats = Some(s);
        }
        view.show(&map, stats.as_ref(), &scorer)?;
        if view.quit_requested()? {
            stop.store(true, Ordering::Relaxed);
        }
    }
    drop(view);
    // The final stats report covers the whole run.
    std::thread::sleep(Duration::from_millis(1100));
    if let Some(s) = stats_feed.latest()? {
        stats = Some(s);
    }
    scorer.take_views(views);
    let driven = driven.lock().map_err(|_| anyhow::anyhow!("driven-cell set poisoned"))?.clone();
    scorer.finish_curve(&map, &driven);
    let summary = finish(args, &map, stats, &scorer, &driven)?;
    Ok((summary, Evidence { map, truth: scorer.truth, driven, rain_ns: scorer.rain_ns }))
}

/// Friction scores of the driven cells and of the seen-only cells of driven classes.
fn score_driven(map: &MapCopy, truth: &TruthGrid, driven: &HashSet<(i64, i64)>) -> (FrictionScore, FrictionScore) {
    let classes = demo_learning::driven_classes(map, truth, driven);
    let on_wheels = score_friction(map, truth, |_, cell, _| driven.contains(&cell));
    let seen_only =
        score_friction(map, truth, |i, cell, t| demo_learning::is_seen_only(map, i, cell, t, driven, &classes));
    (on_wheels, seen_only)
}

/// The seen-only cells' friction scores split at the rain's start (`rain_ns`): those seen
/// again after it, and those last seen before it.
fn score_seen_only_by_rain(
    map: &MapCopy,
    truth: &TruthGrid,
    driven: &HashSet<(i64, i64)>,
    rain_ns: u64,
) -> (FrictionScore, FrictionScore) {
    let classes = demo_learning::driven_classes(map, truth, driven);
    let split = |after: bool| {
        score_friction(map, truth, |i, cell, t| {
            demo_learning::is_seen_only(map, i, cell, t, driven, &classes)
                && (map.cells[i].last_observed_ns > rain_ns) == after
        })
    };
    (split(true), split(false))
}

fn finish(
    args: &DemoArgs,
    map: &MapCopy,
    stats: Option<StatsSample>,
    scorer: &Scorer,
    driven: &HashSet<(i64, i64)>,
) -> Result<Summary> {
    if let Some(dir) = args.output.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir).with_context(|| format!("cannot create {}", dir.display()))?;
    }
    write_png(map, &Layer::Class, 4, &args.output)?;
    let friction_png = args.output.with_file_name("demo-friction.png");
    write_png(map, &Layer::Friction, 4, &friction_png)?;
    write_png(map, &Layer::Measured, 4, &args.output.with_file_name("demo-measured.png"))?;
    let score = scorer.truth.as_ref().map(|t| score_map(map, t));
    let calibration = scorer.truth.as_ref().map(|t| score_calibration(map, t));
    let baseline = scorer.truth.as_ref().map(|t| score_latest_views(map, t, |cell| scorer.latest.get(&cell).copied()));
    let e2e = stats.map(|s| s.stages[Stage::EndToEnd as usize]).unwrap_or_default();
    let (wet_follow_frames, wet_follow_observations, tracked, followed) = scorer.wet_follow();
    let (wet_follow_latency_s_p50, wet_cells_called_wet) = scorer.wet_latency();
    let condition_png = args.output.with_file_name("demo-condition.png");
    if let Some(truth) = &scorer.truth {
        demo_condition::draw_conditions(map, truth, &condition_png)?;
    }
    let (on_wheels, seen_only) = scorer.truth.as_ref().map(|t| score_driven(map, t, driven)).unwrap_or_default();
    let coverage = score.map_or(f64::NAN, |s| s.friction_coverage_2sigma);
    let by_rain = scorer
        .truth
        .as_ref()
        .filter(|_| scorer.rain_ns != 0)
        .map(|t| score_seen_only_by_rain(map, t, driven, scorer.rain_ns));
    let contacts = !args.contacts.no_contacts;
    let count = |bit: u8| map.cells.iter().filter(|c| c.is_observed() && c.provenance & bit != 0).count();
    let truth = scorer.truth.as_ref().filter(|_| args.unseen);
    let novelty = truth.map(|t| score_novelty(map, t));
    let unseen_friction = truth.map(|t| score_friction(map, t, |_, _, t| t.class_id == NO_CLASS));
    let rejections = stats.map(|s| rejection_counts(&s).filter(|(_, n)| *n > 0).collect()).unwrap_or_default();
    Ok(Summary {
        frames: stats.map_or(0, |s| s.frames_processed),
        rejections,
        cells_observed: map.observed_count(),
        class_accuracy: score.map_or(f64::NAN, |s| s.class_accuracy),
        class_ece: calibration.map(|(c, _)| c.ece).filter(|v| v.is_finite()),
        condition_ece: calibration.map(|(_, m)| m.ece).filter(|v| v.is_finite()),
        class_confidence: calibration.map(|(c, _)| c.confidence).filter(|v| v.is_finite()),
        condition_confidence: calibration.map(|(_, m)| m.confidence).filter(|v| v.is_finite()),
        friction_mae: score.map_or(f64::NAN, |s| s.friction_mae),
        class_accuracy_latest_baseline: baseline.map_or(f64::NAN, |b| b.class_accuracy),
        friction_mae_latest_baseline: baseline.map_or(f64::NAN, |b| b.friction_mae),
        cells_latest_baseline: baseline.map_or(0, |b| b.cells),
        condition_accuracy: score.map(|s| s.condition_accuracy).filter(|v| v.is_finite()),
        condition_accuracy_head_only: None,
        condition_accuracy_all_cells: None,
        condition_accuracy_seen_since_rain: None,
        condition_accuracy_unseen_since_rain: None,
        cells_condition_unseen_since_rain: None,
        condition_confusion: None,
        condition_confusion_head_only: None,
        condition_coverage: map.cells.iter().filter(|c| c.is_observed() && c.condition_id != NO_CONDITION).count()
            as f64
            / map.observed_count().max(1) as f64,
        condition_png: condition_png.display().to_string(),
        wet_follow_latency_s_p50,
        wet_cells_called_wet,
        wet_follow_frames,
        wet_follow_observations,
        wet_cells_tracked: tracked,
        wet_cells_followed: followed,
        wet_cells_followed_fraction: (tracked > 0).then(|| followed as f64 / tracked as f64),
        dry_false_shifts_per_10k: (scorer.dry_observations > 0)
            .then(|| (scorer.dry_shifts + scorer.dry_condition_changes) as f64 * 1e4 / scorer.dry_observations as f64),
        dry_shifts: scorer.dry_shifts,
        dry_condition_changes: scorer.dry_condition_changes,
        dry_observations: scorer.dry_observations,
        friction_coverage_2sigma: coverage,
        contacts,
        contact_bias: args.contacts.contact_bias,
        cells_driven: on_wheels.cells,
        cells_seen_only: seen_only.cells,
        cells_measured: count(provenance::MEASURED),
        cells_corrected: count(provenance::CORRECTED),
        online: args.online == "on",
        cells_learned: count(provenance::LEARNED),
        friction_mae_seen_only_class_keyed: None,
        friction_mae_seen_only_ceiling_knn: None,
        friction_mae_seen_only_ceiling_blr: None,
        ceiling_cells: 0,
        ceiling_driven: 0,
        friction_mae_seen_only_learning_curve: scorer.curve.clone(),
        learning_curve_png: args.output.with_file_name("demo-learning.png").display().to_string(),
        friction_mae_driven_contacts: contacts.then_some(on_wheels.mae),
        friction_mae_seen_only_contacts: contacts.then_some(seen_only.mae),
        friction_coverage_2sigma_contacts: contacts.then_some(coverage),
        friction_mae_seen_only_seen_since_rain: by_rain.map(|(seen, _)| seen.mae),
        friction_mae_seen_only_unseen_since_rain: by_rain.map(|(_, unseen)| unseen.mae),
        cells_seen_only_seen_since_rain: by_rain.map(|(seen, _)| seen.cells),
        cells_seen_only_unseen_since_rain: by_rain.map(|(_, unseen)| unseen.cells),
        friction_mae_driven_no_contacts: (!contacts).then_some(on_wheels.mae),
        friction_mae_seen_only_no_contacts: (!contacts).then_some(seen_only.mae),
        friction_coverage_2sigma_no_contacts: (!contacts).then_some(coverage),
        cells_unseen: novelty.map(|n| n.cells_unseen),
        novelty_auroc_unseen: novelty.map(|n| n.auroc),
        novel_fraction_unseen: novelty.map(|n| n.flagged_unseen),
        novel_fraction_known: novelty.map(|n| n.flagged_known),
        friction_mae_unseen: unseen_friction.map(|f| f.mae),
        friction_coverage_2sigma_unseen: unseen_friction.map(|f| f.coverage_2sigma),
        latency_p50_ms: f64::from(e2e.p50_us) / 1e3,
        latency_p99_ms: f64::from(e2e.p99_us) / 1e3,
        map_png: args.output.display().to_string(),
        ros2: None,
    })
}

fn print_summary(s: &Summary, json: bool) -> Result<()> {
    if json {
        println!("{}", serde_json::to_string(s)?);
        return Ok(());
    }
    let opt = |v: Option<f64>| v.map_or("n/a".to_string(), |v| format!("{v:.1}"));
    println!("terraspec demo summary");
    println!("  frames fused          {}", s.frames);
    let rejected: Vec<String> = s.rejections.iter().map(|(k, n)| format!("{k} {n}")).collect();
    println!("  rejected              {}", if rejected.is_empty() { "nothing".into() } else { rejected.join(", ") });
    println!("  cells observed        {}", s.cells_observed);
    println!("  class accuracy        {:.3}", s.class_accuracy);
    let ece = |v: Option<f64>| v.map_or("n/a".to_string(), |v| format!("{v:.3}"));
    println!(
        "  calibration (ECE)     class {} (mean confidence {}), condition {} (mean confidence {})",
        ece(s.class_ece),
        ece(s.class_confidence),
        ece(s.condition_ece),
        ece(s.condition_confidence)
    );
    println!("  friction MAE          {:.3}", s.friction_mae);
    println!(
        "  latest view, unfused  accuracy {:.3}, friction MAE {:.3} ({} cells)",
        s.class_accuracy_latest_baseline, s.friction_mae_latest_baseline, s.cells_latest_baseline
    );
    println!(
        "  condition accuracy    {} (the head alone {}; map beside the truth: {})",
        s.condition_accuracy.map_or("n/a (no condition head)".into(), |v| format!("{v:.3}")),
        s.condition_accuracy_head_only.map_or("n/a".into(), |v| format!("{v:.3}")),
        s.condition_png
    );
    if let (Some(seen), Some(unseen), Some(cells)) = (
        s.condition_accuracy_seen_since_rain,
        s.condition_accuracy_unseen_since_rain,
        s.cells_condition_unseen_since_rain,
    ) {
        println!(
            "  ... at the rain       {seen:.3} on cells seen since it, {unseen:.3} on the {cells} last seen before it"
        );
    }
    println!(
        "  wet cells called wet  {} of {} (median {} s after their first view in the rain)",
        s.wet_cells_called_wet,
        s.wet_cells_tracked,
        s.wet_follow_latency_s_p50.map_or("n/a".into(), |v| format!("{v:.1}"))
    );
    println!(
        "  wet cells followed    {} of {} (median {} frames, {} observations)",
        s.wet_cells_followed,
        s.wet_cells_tracked,
        opt(s.wet_follow_frames),
        opt(s.wet_follow_observations)
    );
    println!("  friction ±2σ coverage {:.3}", s.friction_coverage_2sigma);
    println!(
        "  shifts while dry      {} shifts, {} condition changes in {} cell observations ({} per 10k)",
        s.dry_shifts,
        s.dry_condition_changes,
        s.dry_observations,
        s.dry_false_shifts_per_10k.map_or("n/a".into(), |v| format!("{v:.2}"))
    );
    let driven = s.friction_mae_driven_contacts.or(s.friction_mae_driven_no_contacts).unwrap_or(f64::NAN);
    let seen = s.friction_mae_seen_only_contacts.or(s.friction_mae_seen_only_no_contacts).unwrap_or(f64::NAN);
    println!(
        "  wheel contacts        {} (bias {:+.2} on one wheel): {} cells measured, {} corrected",
        if s.contacts { "on" } else { "off" },
        s.contact_bias,
        s.cells_measured,
        s.cells_corrected
    );
    println!("  friction MAE driven   {driven:.3} ({} cells)", s.cells_driven);
    println!("  friction MAE seen     {seen:.3} ({} cells only seen, of driven classes)", s.cells_seen_only);
    let figure = |v: Option<f64>| v.map_or("n/a".to_string(), |v| format!("{v:.3}"));
    println!(
        "  friction learner      {}: {} cells learned; seen-only MAE class-keyed {} (shadow), ceilings k-NN {}, \
         BLR {} ({} cells from {} driven)",
        if s.online { "on" } else { "off" },
        s.cells_learned,
        figure(s.friction_mae_seen_only_class_keyed),
        figure(s.friction_mae_seen_only_ceiling_knn),
        figure(s.friction_mae_seen_only_ceiling_blr),
        s.ceiling_cells,
        s.ceiling_driven
    );
    let curve: Vec<String> = s
        .friction_mae_seen_only_learning_curve
        .iter()
        .map(|p| p.mae.map_or("-".into(), |m| format!("{m:.3}")))
        .collect();
    println!("  learning curve        {} (seen-only MAE every 10 s; {})", curve.join(" "), s.learning_curve_png);
    if let (Some(auroc), Some(unseen), Some(known)) =
        (s.novelty_auroc_unseen, s.novel_fraction_unseen, s.novel_fraction_known)
    {
        println!(
            "  unseen ground         {} cells: novelty AUROC {auroc:.3}, NOVEL {unseen:.3} (trained ground {known:.3}), friction MAE {:.3}, ±2σ {:.3}",
            s.cells_unseen.unwrap_or(0),
            s.friction_mae_unseen.unwrap_or(f64::NAN),
            s.friction_coverage_2sigma_unseen.unwrap_or(f64::NAN)
        );
    }
    println!("  latency frame→map     p50 {:.1} ms, p99 {:.1} ms", s.latency_p50_ms, s.latency_p99_ms);
    println!("  map                   {} (and demo-friction.png, demo-measured.png)", s.map_png);
    if let Some(r) = &s.ros2 {
        println!(
            "  ROS 2                 {} GridMaps ({} bytes), {} costs sent; refused {}",
            r["grid_maps"], r["grid_map_bytes"], r["costs"], r["refused"]
        );
    }
    Ok(())
}
