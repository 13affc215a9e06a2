//! `bench pipeline`: the whole daemon, in process, fed by the synthetic camera.
//!
//! Three threads beside the daemon's: the synthetic robot publishing frames and poses
//! (`camera synthetic`'s code), and a subscriber that blocks on the map event and, for
//! each update (one per processed frame), takes `now − stamp of the newest fused frame`:
//! frame stamp → map change visible to a subscriber, on the wall clock both stamps use. It
//! also counts the bytes of every map message (keyframes, their spectra, updates, resets). The time split by stage is the
//! daemon's own stats report (per-stage p50/p99 over its last 1024 samples). So each frame
//! is one model run, the bench raises `inference.max-batch` to `schedule.budget-cells`;
//! the per-stage p50s then add up to one cycle, and the share that is not inference is
//! `1 − inference / Σ stages`. A counting allocator ([`crate::alloc_count`], installed by the `terraspec-bench` binary) gives the heap
//! allocations per processed frame of the daemon's threads once warmed up.

use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{mpsc, Arc};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use anyhow::{anyhow, bail, Context, Result};
use terraspec_core::config::Config;
use terraspec_ipc::map::{MapHeader, MapMessageKind, SpectraHeader};
use terraspec_ipc::services::ServiceNames;
use terraspec_ipc::stats::{Stage, StatsSample};
use terraspec_ipc::transport;
use terraspec_ipc::wall_ns;
use terraspecd::{Daemon, HostClock, Signals};

use super::report::{fmt, Report, Table};
use super::{bench_prefix, machine_report, model_path, PipelineArgs, RunOptions, Summary};
use crate::alloc_count;
use terraspec_sim::drive::{drive_synthetic, SyntheticOptions};

/// Longest wait for the daemon to load the model and open its services.
const STARTUP_TIMEOUT: Duration = Duration::from_secs(120);
/// Stats period during the bench: several reports per second keep the last one fresh.
const STATS_INTERVAL_MS: u64 = 250;
/// Longest wait of the subscriber for one map event, so it notices the end of the run.
const EVENT_WAIT: Duration = Duration::from_millis(100);

/// What the subscriber thread saw.
#[derive(Debug, Default)]
struct Observed {
    /// Frame stamp → update visible (ms), while measuring.
    latencies_ms: Vec<f64>,
    /// Bytes of each update (header and payload), while measuring.
    update_bytes: Vec<f64>,
    /// Bytes of every map message (keyframes, spectra, updates, resets), while measuring.
    map_bytes: u64,
    /// Keyframes received while measuring.
    keyframes: u64,
    /// The newest stats report.
    stats: Option<StatsSample>,
    /// The first stats report received while measuring: the window's start for the
    /// cumulative counters.
    window_start: Option<StatsSample>,
    /// The cell budget of every stats report received while measuring.
    budgets: Vec<f64>,
}

/// Flags shared by the bench's threads.
#[derive(Debug, Default)]
struct Shared {
    stop_camera: AtomicBool,
    stop_daemon: AtomicBool,
    stop_subscriber: AtomicBool,
    measuring: AtomicBool,
    /// Updates the subscriber saw (one per processed frame).
    updates_seen: AtomicU64,
}

/// Runs the pipeline benchmark.
pub fn run(prefix: &str, args: &PipelineArgs, opts: RunOptions) -> Result<Report> {
    let config = bench_config(prefix, args)?;
    let measured = args.duration.unwrap_or(Duration::from_secs(if opts.quick { 5 } else { 20 }));
    let warmup = Duration::from_secs(if opts.quick { 2 } else { 4 });
    let mut report = machine_report("terraspec bench pipeline");
    report.header_text("pipeline_model", &config.model_path.display().to_string());
    report.header_number("pipeline_inference_intra_threads", config.inference.intra_threads as f64);
    report.header_number("pipeline_inference_sessions", config.inference.sessions as f64);
    report
        .header_number("pipeline_inference_intra_op_spinning", f64::from(u8::from(config.inference.intra_op_spinning)));
    report.header_number("pipeline_budget_cells", config.schedule.budget_cells as f64);
    report.header_number("pipeline_camera_fps", args.fps);
    alloc_count::exclude_this_thread();
    let shared = Arc::new(Shared::default());
    let names = ServiceNames::new(&config.service.prefix);
    let daemon = start_daemon(config.clone(), shared.clone())?;
    let subscriber = start_subscriber(names.clone(), shared.clone());
    let camera = start_camera(&config, args, shared.clone());
    let window = measure_window(&shared, warmup, measured, &camera);
    shared.stop_camera.store(true, Ordering::Relaxed);
    let camera_result = camera.join().map_err(|_| anyhow!("the camera thread panicked"))?;
    shared.stop_daemon.store(true, Ordering::Relaxed);
    shared.stop_subscriber.store(true, Ordering::Relaxed);
    let daemon_result = daemon.join().map_err(|_| anyhow!("the daemon thread panicked"))?;
    let observed = subscriber.join().map_err(|_| anyhow!("the subscriber thread panicked"))??;
    daemon_result.context("terraspecd failed")?;
    camera_result.context("the synthetic camera failed")?;
    let (allocations, frames) = window?;
    describe(&observed, allocations, frames, measured, &mut report)?;
    Ok(report)
}

/// The daemon config: the given file or the defaults, on a private prefix, without
/// map files saved, one model run per frame, `--sessions` applied.
fn bench_config(prefix: &str, args: &PipelineArgs) -> Result<Config> {
    let config = match &args.config {
        Some(p) => Config::load(p).map_err(|e| anyhow!("{}: {e}", p.display()))?,
        None => Config::default_config(),
    };
    let model = model_path(args.model.as_deref())?;
    let model = std::fs::canonicalize(&model).unwrap_or(model);
    config
        .edit(|raw| {
            raw.service.prefix = bench_prefix(prefix, "pipeline");
            raw.service.stats_interval_ms = STATS_INTERVAL_MS;
            raw.persistence.path = String::new();
            if let Some(sessions) = args.sessions {
                raw.inference.sessions = sessions;
            }
            if let Some(cells) = args.budget_cells {
                raw.schedule.budget_cells = cells;
                raw.schedule.max_budget_cells = raw.schedule.max_budget_cells.max(cells);
            }
            if let Some(target) = args.latency_target_ms {
                raw.schedule.latency_target_ms = target;
            }
            if let Some(provider) = &args.provider {
                raw.inference.provider = provider.clone();
            }
            raw.inference.max_batch = raw.inference.max_batch.max(raw.schedule.budget_cells);
            raw.model.path = model.display().to_string();
        })
        .map_err(|e| anyhow!("bench config: {e}"))
}

/// Builds the daemon in its own thread (iceoryx2 ports stay on the thread that made them)
/// and cycles it until told to stop.
fn start_daemon(config: Config, shared: Arc<Shared>) -> Result<JoinHandle<Result<()>>> {
    let (ready_tx, ready_rx) = mpsc::channel();
    let handle = std::thread::spawn(move || -> Result<()> {
        let mut progress = |line: &str| eprintln!("[bench] {line}");
        let clock = Arc::new(HostClock::new());
        let mut daemon = match Daemon::build(config, None, Signals::detached(), None, clock, &mut progress) {
            Ok(d) => d,
            Err(e) => {
                let e = anyhow::Error::from(e);
                let _ = ready_tx.send(Err(format!("{e:#}")));
                return Err(e);
            }
        };
        let _ = ready_tx.send(Ok(()));
        while !shared.stop_daemon.load(Ordering::Relaxed) {
            daemon.cycle();
        }
        Ok(())
    });
    match ready_rx.recv_timeout(STARTUP_TIMEOUT) {
        Ok(Ok(())) => Ok(handle),
        Ok(Err(e)) => bail!("terraspecd did not start: {e}"),
        Err(_) => bail!("terraspecd did not start within {STARTUP_TIMEOUT:?}"),
    }
}

/// The synthetic robot, until `stop_camera`.
fn start_camera(config: &Config, args: &PipelineArgs, shared: Arc<Shared>) -> JoinHandle<Result<()>> {
    let prefix = config.service.prefix.clone();
    let opts = SyntheticOptions {
        fps: args.fps,
        duration: None,
        rain_at: None,
        seed: 1,
        speed: 1.5,
        phase: 0.0,
        assets: args.assets.clone().unwrap_or_else(terraspec_sim::tiles::default_assets_dir),
        config: args.config.clone(),
        // A robot's wheels report while it drives: the daemon fuses their contacts too.
        wheels: terraspec_sim::wheels::DEFAULT_ERRORS,
        contact_hz: terraspec_sim::wheels::DEFAULT_HZ,
        publish_contacts: true,
        driven: None,
        perturb: None,
        unseen: false,
        frame_exposure: false,
        shared_light: false,
        metadata: false,
    };
    std::thread::spawn(move || {
        alloc_count::exclude_this_thread();
        drive_synthetic(&prefix, &opts, &[], &shared.stop_camera).map(|_| ())
    })
}

/// Subscribes to the map (keyframes, spectra, updates) and stats like a planner, times
/// each update and counts every message's bytes.
fn start_subscriber(names: ServiceNames, shared: Arc<Shared>) -> JoinHandle<Result<Observed>> {
    std::thread::spawn(move || -> Result<Observed> {
        alloc_count::exclude_this_thread();
        let node = transport::create_node("terraspec-bench-subscriber")?;
        let maps = transport::map(&node, &names.map())?;
        let spectra = transport::spectra(&node, &names.spectra())?;
        let updates = transport::updates(&node, &names.updates())?;
        let events = transport::events(&node, &names.map())?;
        let stats = transport::stats(&node, &names.stats())?;
        let map_sub = maps.subscriber_builder().create().map_err(|e| anyhow!("map subscriber: {e:?}"))?;
        let spectra_sub = spectra.subscriber_builder().create().map_err(|e| anyhow!("spectra subscriber: {e:?}"))?;
        let updates_sub = updates.subscriber_builder().create().map_err(|e| anyhow!("updates subscriber: {e:?}"))?;
        let stats_sub = stats.subscriber_builder().create().map_err(|e| anyhow!("stats subscriber: {e:?}"))?;
        let listener = events.listener_builder().create().map_err(|e| anyhow!("map listener: {e:?}"))?;
        let mut observed = Observed::default();
        while !shared.stop_subscriber.load(Ordering::Relaxed) {
            listener.timed_wait(|_| {}, EVENT_WAIT).map_err(|e| anyhow!("map event: {e:?}"))?;
            let measuring = shared.measuring.load(Ordering::Relaxed);
            while let Some(sample) = updates_sub.receive().map_err(|e| anyhow!("updates receive: {e:?}"))? {
                let (now, header) = (wall_ns(), sample.user_header());
                let bytes = size_of::<MapHeader>() + size_of_val(sample.payload());
                if header.message_kind() == Some(MapMessageKind::Update) {
                    shared.updates_seen.fetch_add(1, Ordering::Relaxed);
                }
                if measuring {
                    observed.map_bytes += bytes as u64;
                    if header.message_kind() == Some(MapMessageKind::Update) && header.stamp_ns != 0 {
                        observed.latencies_ms.push(now.saturating_sub(header.stamp_ns) as f64 / 1e6);
                        observed.update_bytes.push(bytes as f64);
                    }
                }
            }
            while let Some(sample) = map_sub.receive().map_err(|e| anyhow!("map receive: {e:?}"))? {
                if measuring {
                    observed.map_bytes += (size_of::<MapHeader>() + size_of_val(sample.payload())) as u64;
                    observed.keyframes += 1;
                }
            }
            while let Some(sample) = spectra_sub.receive().map_err(|e| anyhow!("spectra receive: {e:?}"))? {
                if measuring {
                    observed.map_bytes += (size_of::<SpectraHeader>() + size_of_val(sample.payload())) as u64;
                }
            }
            while let Some(sample) = stats_sub.receive().map_err(|e| anyhow!("stats receive: {e:?}"))? {
                let report = *sample.payload();
                if measuring {
                    observed.window_start.get_or_insert(report);
                    observed.budgets.push(f64::from(report.cell_budget));
                }
                observed.stats = Some(report);
            }
        }
        Ok(observed)
    })
}

/// Waits out the warm-up, then measures for `measured`; returns the daemon threads' heap
/// allocations and the updates (frames) published in that window.
fn measure_window(
    shared: &Shared,
    warmup: Duration,
    measured: Duration,
    camera: &JoinHandle<Result<()>>,
) -> Result<(u64, u64)> {
    sleep_unless_finished(warmup, camera)?;
    let (allocs, seen) = (alloc_count::allocations(), shared.updates_seen.load(Ordering::Relaxed));
    shared.measuring.store(true, Ordering::Relaxed);
    sleep_unless_finished(measured, camera)?;
    shared.measuring.store(false, Ordering::Relaxed);
    let frames = shared.updates_seen.load(Ordering::Relaxed).saturating_sub(seen);
    Ok((alloc_count::allocations() - allocs, frames))
}

/// Sleeps `time`, or fails early when the camera thread ended (it failed).
fn sleep_unless_finished(time: Duration, camera: &JoinHandle<Result<()>>) -> Result<()> {
    let start = Instant::now();
    while start.elapsed() < time {
        if camera.is_finished() {
            bail!("the synthetic camera stopped early");
        }
        std::thread::sleep(Duration::from_millis(50));
    }
    Ok(())
}

/// Cells fused per processed frame and per second over the measured window: the change of
/// the daemon's cumulative counters between the window's first stats report and the last
/// (the whole run's when no report came inside the window).
fn cell_rates(start: Option<&StatsSample>, end: &StatsSample) -> (f64, f64) {
    let zero = StatsSample::default();
    let start = start.unwrap_or(&zero);
    let cells = end.cells_updated.saturating_sub(start.cells_updated) as f64;
    let frames = end.frames_processed.saturating_sub(start.frames_processed).max(1) as f64;
    let seconds = end.uptime_ns.saturating_sub(start.uptime_ns).max(1) as f64 / 1e9;
    (cells / frames, cells / seconds)
}

/// The map protocol's figures: bytes per second over all map services, bytes per update,
/// update and keyframe publish times.
fn describe_map_traffic(
    observed: &Observed,
    stats: &StatsSample,
    measured: Duration,
    report: &mut Report,
) -> Result<()> {
    let updates = Summary::of(&observed.update_bytes, 0).context("no update while measuring")?;
    let per_s = observed.map_bytes as f64 / measured.as_secs_f64();
    report.figure("pipeline_map_bytes_per_s", per_s);
    report.figure("pipeline_update_bytes_per_cycle_p50", updates.p50);
    report.figure("pipeline_update_bytes_per_cycle_p99", updates.p99);
    report.figure("pipeline_keyframes", observed.keyframes as f64);
    let (publish, keyframe) = (stats.stages[Stage::Publish as usize], stats.stages[Stage::Keyframe as usize]);
    report.figure("pipeline_keyframe_publish_p50_us", f64::from(keyframe.p50_us));
    report.figure("pipeline_keyframe_publish_p99_us", f64::from(keyframe.p99_us));
    let mut table = Table::new("Map protocol (all map services)", &["figure", "value"]);
    table.row(vec!["bytes per second (keyframes, spectra, updates, resets)".into(), fmt(per_s)]);
    table.row(vec!["bytes per update p50 / p99".into(), format!("{} / {}", fmt(updates.p50), fmt(updates.p99))]);
    table.row(vec![
        "update publish p50 / p99 (µs)".into(),
        format!("{} / {}", fmt(f64::from(publish.p50_us)), fmt(f64::from(publish.p99_us))),
    ]);
    table.row(vec![
        "keyframe publish p50 / p99 (µs)".into(),
        format!("{} / {}", fmt(f64::from(keyframe.p50_us)), fmt(f64::from(keyframe.p99_us))),
    ]);
    table.row(vec!["keyframes while measuring".into(), observed.keyframes.to_string()]);
    report.table(table);
    Ok(())
}

/// The tables and figures.
fn describe(observed: &Observed, allocations: u64, frames: u64, measured: Duration, report: &mut Report) -> Result<()> {
    let visible = Summary::of(&observed.latencies_ms, 0).context("no update reached the subscriber while measuring")?;
    let stats = observed.stats.context("the daemon published no stats report")?;
    let stage = |s: Stage| stats.stages[s as usize];
    report.figure("pipeline_p50_ms", visible.p50);
    report.figure("pipeline_p99_ms", visible.p99);
    report.figure("pipeline_frames", visible.n as f64);
    // The map's size when the run ended (the learner's cost grows with it).
    report.figure("pipeline_cells_observed", f64::from(stats.cells_observed));
    let mut latency = Table::new("Frame stamp → map (ms)", &["span", "p50", "p99", "max", "samples"]);
    latency.row(vec![
        "frame stamp → update visible to a subscriber".into(),
        fmt(visible.p50),
        fmt(visible.p99),
        fmt(visible.max),
        visible.n.to_string(),
    ]);
    let e2e = stage(Stage::EndToEnd);
    latency.row(vec![
        "frame stamp → map sent (daemon stats)".into(),
        fmt(f64::from(e2e.p50_us) / 1e3),
        fmt(f64::from(e2e.p99_us) / 1e3),
        fmt(f64::from(e2e.max_us) / 1e3),
        e2e.samples.to_string(),
    ]);
    report.table(latency);
    let cycle_stages =
        [Stage::Intake, Stage::Patching, Stage::Inference, Stage::Fusion, Stage::Learner, Stage::Publish];
    let cycle_us: f64 = cycle_stages.iter().map(|&s| f64::from(stage(s).p50_us)).sum();
    let mut split =
        Table::new("Time split by stage (µs, daemon stats)", &["stage", "p50", "p99", "share of a cycle (p50)"]);
    for s in cycle_stages.into_iter().chain([Stage::EndToEnd]) {
        let l = stage(s);
        report.figure(&format!("pipeline_{}_p50_us", s.name()), f64::from(l.p50_us));
        report.figure(&format!("pipeline_{}_p99_us", s.name()), f64::from(l.p99_us));
        let share = if s == Stage::EndToEnd {
            "—".into()
        } else {
            format!("{:.1} %", 100.0 * f64::from(l.p50_us) / cycle_us)
        };
        split.row(vec![s.name().into(), fmt(f64::from(l.p50_us)), fmt(f64::from(l.p99_us)), share]);
    }
    report.table(split);
    let non_inference = 1.0 - f64::from(stage(Stage::Inference).p50_us) / cycle_us;
    report.figure("pipeline_cycle_p50_us", cycle_us);
    report.figure("pipeline_non_inference_share", non_inference);
    let patches = stats.inference_patches as f64 / stats.inference_batches.max(1) as f64;
    report.figure("pipeline_patches_per_batch", patches);
    report.figure("pipeline_frames_processed", stats.frames_processed as f64);
    let (cells_per_frame, cells_per_s) = cell_rates(observed.window_start.as_ref(), &stats);
    report.figure("pipeline_cells_per_frame", cells_per_frame);
    report.figure("pipeline_cells_per_s", cells_per_s);
    let budget = Summary::of(&observed.budgets, 0);
    report.figure("pipeline_cell_budget", budget.map_or(f64::from(stats.cell_budget), |b| b.p50));
    report.figure("pipeline_cell_budget_max", budget.map_or(f64::NAN, |b| b.max));
    report.header_text(
        "pipeline_inference_provider",
        terraspec_ipc::stats::InferenceProvider::from_wire(stats.inference_provider).unwrap_or_default().name(),
    );
    report.header_text(
        "pipeline_inference_precision",
        terraspec_ipc::stats::InferencePrecision::from_wire(stats.inference_precision).unwrap_or_default().name(),
    );
    report.figure("pipeline_frames_dropped", stats.frames_dropped as f64);
    describe_map_traffic(observed, &stats, measured, report)?;
    let per_frame = allocations as f64 / frames.max(1) as f64;
    report.figure("pipeline_allocations_per_frame", per_frame);
    report.note(&format!(
        "non-inference share of a cycle (p50s): {:.1} %; {:.1} patches per model run; {} frames processed, {} dropped.",
        100.0 * non_inference,
        patches,
        stats.frames_processed,
        stats.frames_dropped
    ));
    report.note(&format!(
        "heap allocations of the daemon's threads while measuring: {allocations} over {frames} frames ({per_frame:.1} per frame, stats reports included)."
    ));
    report.note("the synthetic camera ray-casts each 640 × 480 frame on the same cores as the daemon.");
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn cell_rates_count_the_window_between_two_reports_only() {
        let start =
            StatsSample { cells_updated: 1000, frames_processed: 50, uptime_ns: 5_000_000_000, ..Default::default() };
        let end =
            StatsSample { cells_updated: 1500, frames_processed: 70, uptime_ns: 7_000_000_000, ..Default::default() };
        assert_eq!(cell_rates(Some(&start), &end), (25.0, 250.0));
        assert_eq!(cell_rates(None, &end), (1500.0 / 70.0, 1500.0 / 7.0), "the whole run without a start");
    }
}
