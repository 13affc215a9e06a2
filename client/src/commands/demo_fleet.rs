//! `terraspec demo --fleet N`: N synthetic robots driving one loop of one world, each
//! starting at its own point of it, each with its own daemon (in this process, on its own
//! prefix) and its own `terraspec-fleet` process, sharing over Zenoh on loopback (peer
//! mode, multicast scouting off, explicit `tcp/127.0.0.1` endpoints; robot k connects to
//! every earlier one). The daemons, cameras and model runs share this machine's cores, so
//! each robot runs at [`FLEET_FPS`] frames a second (unless `--fps` says otherwise) with a
//! budget of [`FLEET_BUDGET`] cells a frame (unless `--fleet-budget` says otherwise).
//!
//! Measured (`docs/fleet.md`): the latency from a robot's map update (its own evidence
//! published) to another robot's map update that carries it; robot 0's own frame → map
//! latency while robot 1's fleet process is stopped (SIGSTOP) and while it runs; the bytes each robot's fleet
//! process puts on the network, and on the cells only one robot saw, how the other robots'
//! class accuracy compares with its own. One PNG per robot (`render --layer source`) shows
//! its own and its remote cells.

use std::collections::{HashMap, HashSet, VecDeque};
use std::path::{Path, PathBuf};
use std::process::Child;
use std::sync::atomic::AtomicBool;
use std::sync::{mpsc, Arc};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use anyhow::{bail, Context, Result};
use serde::Serialize;

use terraspec_core::config::Config;
use terraspec_eval::{MapCopy, TruthGrid};
use terraspec_ipc::evidence::{EvidenceKind, NEVER};
use terraspec_ipc::map::{provenance, CellUpdate, MapHeader};
use terraspec_ipc::ports::{EvidenceReader, EvidenceRoute};
use terraspec_ipc::services::ServiceNames;
use terraspec_ipc::transport::{self, Ipc};
use terraspec_ipc::wall_ns;
use terraspec_sim::drive::{drive_synthetic, SyntheticOptions};
use terraspec_sim::wheels::DrivenCells;
use terraspecd::Signals;

use super::demo::{shipped_model, start_daemon, synthetic_options};
use super::demo_learning::FinalCells;
use super::fleet_scores::{FinalMaps, PairScore};
use super::render::{write_png, Layer};
use crate::cli::{DemoArgs, GlobalArgs};
use crate::connect::{Connection, MapFeed};

/// Frames a second each robot's camera runs at in the fleet demo unless `--fps` says
/// otherwise.
pub const FLEET_FPS: f64 = 3.0;
/// Cells each robot's daemon sends through the model per frame unless `--fleet-budget` says
/// otherwise.
pub const FLEET_BUDGET: u32 = 24;
/// A remote word is matched to the own update it came from within this much of its stamp.
const MATCH_WINDOW_NS: u64 = 1_000_000_000;
/// How long robot 1's fleet process is stopped in each stall window.
const STALL: Duration = Duration::from_secs(5);
/// Local latency is sampled only after this long (the later robots' daemons load their
/// models meanwhile, on the same cores).
const WARM_UP: Duration = Duration::from_secs(10);
/// How far another robot's dating of a word may run ahead of the sender's.
const SKEW_NS: u64 = 50_000_000;

/// What the fleet demo measured.
#[derive(Debug, Serialize)]
struct FleetSummary {
    fleet_robots: usize,
    fleet_fps_per_robot: f64,
    fleet_budget_cells: u32,
    duration_s: f64,
    fleet_remote_latency_p50_ms: Option<f64>,
    fleet_remote_latency_p99_ms: Option<f64>,
    fleet_remote_latency_samples: usize,
    /// Robot 0's frame → map p99 while robot 1's fleet process is stopped (SIGSTOP, 5 s
    /// windows every 10 s in the run's second half), and outside them after the warm-up;
    /// the sample counts.
    fleet_local_p99_ms_during_stall: Option<f64>,
    fleet_local_p99_ms_without_stall: Option<f64>,
    fleet_local_samples: [usize; 2],
    /// The most any robot's fleet process put on the network per second (updates and
    /// keyframe replies).
    fleet_bytes_per_s_per_robot: f64,
    fleet_bytes_per_s_each: Vec<f64>,
    /// Worst pair: B's class accuracy on the cells only A saw minus A's own on them.
    fleet_remote_class_accuracy_gap: Option<f64>,
    /// Whether the robots shared (false with `--fleet-alone`).
    fleet_sharing: bool,
    /// Whether they shared spectra too (`--fleet-spectra`): the bytes figures include them.
    fleet_spectra: bool,
    /// Per robot: friction MAE on the cells it saw that no robot drove over (compare a run
    /// with `--fleet-alone`, same seed, for `fleet_friction_mae_seen_only_alone`).
    fleet_friction_mae_seen_only: Vec<Option<f64>>,
    fleet_pairs: Vec<PairScore>,
    /// Icy cells one robot's wheels measured, in the windows of robots whose wheels never
    /// drove them (per ordered pair), and the share those maps hold as icy with measured
    /// evidence behind their friction.
    fleet_icy_measured_cells: usize,
    fleet_icy_measured_reached: Option<f64>,
    /// Per robot: cells it holds only from others, and cells it saw itself.
    fleet_remote_only_cells: Vec<usize>,
    fleet_own_cells: Vec<usize>,
    /// Samples the fleet processes refused, and remote cells the daemons refused.
    fleet_refused: u64,
    fleet_daemon_rejected: u64,
    /// The daemons' refusals by reason (`out_of_window`: cells beyond a robot's window).
    fleet_daemon_rejected_by_reason: std::collections::BTreeMap<String, u64>,
    pngs: Vec<String>,
}

/// One robot of the demo.
struct Robot {
    name: String,
    prefix: String,
    daemon: Option<JoinHandle<Result<FinalCells>>>,
    camera: Option<JoinHandle<Result<u64>>>,
    /// Its fleet process (`None` with `--fleet-alone`: the same robots, sharing nothing).
    fleet: Option<Child>,
    report: PathBuf,
    feed: MapFeed,
    own: EvidenceReader,
    updates: iceoryx2::port::subscriber::Subscriber<Ipc, [CellUpdate], MapHeader>,
    _updates_service: transport::UpdatesService,
    map: Option<MapCopy>,
}

/// Runs the fleet demo with `n` robots.
pub fn run(global: &GlobalArgs, args: &DemoArgs, n: usize) -> Result<()> {
    let alone = args.fleet_alone;
    let fleet_bin = super::fleet_process::binary()?;
    let loaded = match &args.config {
        Some(p) => Config::load(p).map_err(|e| anyhow::anyhow!("{}: {e}", p.display()))?,
        None => Config::default_config(),
    };
    let model = args.model.clone().unwrap_or_else(|| shipped_model(&loaded));
    let signals = Signals::install().context("cannot install signal handlers")?;
    let stop = signals.stop_flag();
    let dir = std::env::temp_dir().join(format!("terraspec-demo-fleet-{}", std::process::id()));
    std::fs::create_dir_all(&dir)?;
    let fleet_name = format!("demo{}", std::process::id());
    let ports: Vec<u16> = (0..n).map(|_| free_port()).collect::<Result<_>>()?;
    let node = transport::create_node("terraspec-demo-fleet")?;
    // The cells any robot's wheels drove over: the seen-only cells are those none did.
    let driven: DrivenCells = Arc::default();
    let mut robots = Vec::with_capacity(n);
    for k in 0..n {
        let name = format!("r{k}");
        let prefix = format!("{}-{name}", global.prefix);
        let config = loaded
            .edit(|raw| {
                raw.service.prefix = prefix.clone();
                raw.model.path = model.display().to_string();
                raw.persistence.path = String::new();
                raw.schedule.budget_cells = args.fleet_budget.unwrap_or(FLEET_BUDGET) as usize;
                raw.schedule.latency_target_ms = 0.0;
            })
            .map_err(|e| anyhow::anyhow!("{e}"))?;
        eprintln!("[demo] robot {name}: terraspecd on prefix '{prefix}'");
        // Views are not scored here: the tap's receiver is dropped, so the daemon drops them.
        let (tap, _) = mpsc::sync_channel(1);
        let (daemon, classes) = start_daemon(config, signals.clone(), tap)?;
        let camera = start_camera(&prefix, args, classes, &stop, k, n, &driven)?;
        let report = dir.join(format!("{name}.json"));
        let fleet = match alone {
            true => None,
            false => Some(start_fleet(
                &fleet_bin,
                &dir,
                &fleet_name,
                &name,
                &prefix,
                ports[k],
                &ports[..k],
                args.fleet_spectra,
                &report,
            )?),
        };
        let conn = Connection::open(&prefix, global.timeout)?;
        let names = ServiceNames::new(&prefix);
        let updates_service = transport::updates(&node, &names.updates())?;
        robots.push(Robot {
            name,
            feed: conn.map_feed()?,
            own: EvidenceReader::open(&node, &names, EvidenceRoute::Own)?,
            updates: updates_service.subscriber_builder().create().map_err(|e| anyhow::anyhow!("{e:?}"))?,
            _updates_service: updates_service,
            prefix,
            daemon: Some(daemon),
            camera: Some(camera),
            fleet,
            report,
            map: None,
        });
    }
    let truth_conn = Connection::open(&robots[0].prefix, global.timeout)?;
    let truth_feed = truth_conn.truth_feed()?;
    let mut truth: Option<TruthGrid> = None;
    let mut latency = Latency::default();
    let start = Instant::now();
    let stalls = stall_windows(args.duration);
    while start.elapsed() < args.duration && !stop.load(std::sync::atomic::Ordering::Relaxed) {
        let t = start.elapsed();
        let stalled = stalls.iter().any(|(from, to)| (*from..*to).contains(&t));
        latency.warm = t >= WARM_UP;
        latency.remote_clean = stalls.first().is_none_or(|(from, _)| t < *from);
        if stalled != latency.stalled {
            // SIGSTOP / SIGCONT robot 1's fleet process: a peer whose network side hangs.
            let signal = if stalled { libc::SIGSTOP } else { libc::SIGCONT };
            signal_fleet(&robots[1], signal);
            latency.stalled = stalled;
        }
        for (k, r) in robots.iter_mut().enumerate() {
            latency.take_own(k, &r.own)?;
            latency.take_updates(k, n, &r.updates)?;
            if let Some(m) = r.feed.try_latest()? {
                r.map = Some(m);
            }
        }
        if let Some(t) = truth_feed.latest()? {
            truth = Some(t);
        }
        std::thread::sleep(Duration::from_millis(5));
    }
    let elapsed = start.elapsed().as_secs_f64();
    if latency.stalled {
        signal_fleet(&robots[1], libc::SIGCONT);
    }
    signals.request_stop();
    for r in &mut robots {
        if let Some(c) = r.camera.take() {
            c.join().map_err(|_| anyhow::anyhow!("camera thread panicked"))??;
        }
        if let Some(d) = r.daemon.take() {
            d.join().map_err(|_| anyhow::anyhow!("daemon thread panicked"))??;
        }
        signal_fleet(r, libc::SIGTERM);
        if let Some(f) = r.fleet.as_mut() {
            let _ = f.wait();
        }
    }
    let driven = driven.lock().map_err(|_| anyhow::anyhow!("driven-cell set poisoned"))?.clone();
    let summary = summarise(&robots, truth.as_ref(), &latency, elapsed, &dir, &driven, args)?;
    print(&summary, args.json)
}

/// When robot 1's fleet process is stopped: from half the run (and the warm-up's end) on,
/// [`STALL`] stopped then [`STALL`] running, over and over, so stalled and running
/// stretches interleave; the first half is the remote latency's (a stopped peer's words
/// wait for it and, matched by their stamps, would blur the others' latency for a while).
fn stall_windows(duration: Duration) -> Vec<(Duration, Duration)> {
    let starts = (0u32..).map(|k| (duration / 2).max(WARM_UP) + 2 * STALL * k);
    starts.take_while(|from| *from + STALL <= duration).map(|from| (from, from + STALL)).collect()
}

/// Sends `signal` to robot `r`'s fleet process, if it has one.
fn signal_fleet(r: &Robot, signal: i32) {
    if let Some(f) = &r.fleet {
        // SAFETY: kill(2) on our own child's pid.
        unsafe { libc::kill(f.id() as i32, signal) };
    }
}

fn free_port() -> Result<u16> {
    Ok(std::net::TcpListener::bind("127.0.0.1:0")?.local_addr()?.port())
}

fn start_camera(
    prefix: &str,
    args: &DemoArgs,
    classes: Vec<String>,
    stop: &Arc<AtomicBool>,
    k: usize,
    n: usize,
    driven: &DrivenCells,
) -> Result<JoinHandle<Result<u64>>> {
    // The demo's robot at this robot's place on the loop, at the fleet's frame rate; the
    // daemons run the unperturbed camera, so the robots are its exact twins.
    let opts = SyntheticOptions {
        fps: args.fps.unwrap_or(FLEET_FPS),
        phase: std::f64::consts::TAU * k as f64 / n as f64,
        perturb: None,
        unseen: false,
        frame_exposure: false,
        shared_light: false,
        metadata: true,
        ..synthetic_options(args, driven)?
    };
    let (prefix, stop) = (prefix.to_string(), Arc::clone(stop));
    Ok(std::thread::spawn(move || Ok(drive_synthetic(&prefix, &opts, &classes, &stop)?.frames)))
}

/// Starts robot `robot`'s fleet process for the daemon on `prefix`, listening on `listen`
/// and connecting to `connect`, sharing spectra when `spectra`.
#[allow(clippy::too_many_arguments)]
fn start_fleet(
    bin: &Path,
    dir: &Path,
    fleet: &str,
    robot: &str,
    prefix: &str,
    listen: u16,
    connect: &[u16],
    spectra: bool,
    report: &Path,
) -> Result<Child> {
    let endpoint = |p: &u16| toml::Value::from(format!("tcp/127.0.0.1:{p}"));
    let edits = [
        ("fleet.name", fleet.into()),
        ("fleet.robot", robot.into()),
        ("fleet.prefix", prefix.into()),
        ("zenoh.listen", vec![endpoint(&listen)].into()),
        ("zenoh.connect", connect.iter().map(endpoint).collect::<Vec<_>>().into()),
        ("share.report-interval-ms", 1000.into()),
        ("share.spectra", spectra.into()),
    ];
    super::fleet_process::start(bin, dir, robot, &edits, report)
}

/// From each robot's own update to the first update of another robot that carries it.
#[derive(Default)]
struct Latency {
    /// (robot, world cell) → the own words sent: (observation stamp, when seen here).
    sent: HashMap<(usize, i32, i32), VecDeque<(u64, Instant)>>,
    samples_ms: Vec<f64>,
    /// Robot 0's frame → map latency (ms), while robot 1's fleet process runs and while it
    /// is stopped.
    local_ms: Vec<f64>,
    local_stalled_ms: Vec<f64>,
    last_frame_ns: u64,
    stalled: bool,
    /// Past the start-up (the daemons loading their models): local samples count.
    warm: bool,
    /// Before the first stall: remote latency samples count (a stalled peer's words wait
    /// for it, which is the stall's latency, not the fleet's).
    remote_clean: bool,
}

impl Latency {
    fn take_own(&mut self, k: usize, own: &EvidenceReader) -> Result<()> {
        while let Some(s) = own.receive().map_err(|e| anyhow::anyhow!("{e:?}"))? {
            let h = s.user_header();
            if h.kind() != Some(EvidenceKind::Update) {
                continue;
            }
            let now = Instant::now();
            for c in &s.payload()[..(h.cell_count as usize).min(s.payload().len())] {
                if c.observed_age_ms == NEVER {
                    continue;
                }
                let stamp = h.stamp_ns.saturating_sub(u64::from(c.observed_age_ms) * 1_000_000);
                let q = self.sent.entry((k, c.gx, c.gy)).or_default();
                q.push_back((stamp, now));
                if q.len() > 4 {
                    q.pop_front();
                }
            }
        }
        Ok(())
    }

    fn take_updates(
        &mut self,
        k: usize,
        robots: usize,
        updates: &iceoryx2::port::subscriber::Subscriber<Ipc, [CellUpdate], MapHeader>,
    ) -> Result<()> {
        while let Some(s) = updates.receive().map_err(|e| anyhow::anyhow!("{e:?}"))? {
            let h = *s.user_header();
            let now = Instant::now();
            if k == 0 && h.stamp_ns > self.last_frame_ns {
                // The first update after a frame: the frame's way into robot 0's map.
                self.last_frame_ns = h.stamp_ns;
                let ms = wall_ns().saturating_sub(h.stamp_ns) as f64 / 1e6;
                if self.warm {
                    if self.stalled { &mut self.local_stalled_ms } else { &mut self.local_ms }.push(ms);
                }
            }
            for u in &s.payload()[..(h.cell_count as usize).min(s.payload().len())] {
                if u.cell.provenance & provenance::REMOTE == 0 {
                    continue;
                }
                let (x, y) = h.cell_centre(u.index as usize);
                let r = f64::from(h.resolution);
                let (gx, gy) = ((x / r).floor() as i32, (y / r).floor() as i32);
                let stamp = u.cell.last_observed_ns;
                for a in (0..robots).filter(|a| *a != k) {
                    let Some(q) = self.sent.get_mut(&(a, gx, gy)) else { continue };
                    // The newest word sent at or before the stamp B holds (B dates a word by
                    // its own clock less the word's age, so allow a little skew).
                    let slack = stamp.saturating_add(SKEW_NS);
                    if let Some(i) = q.iter().rposition(|(s, _)| *s <= slack && slack - *s < MATCH_WINDOW_NS) {
                        if self.remote_clean {
                            self.samples_ms.push(now.duration_since(q[i].1).as_secs_f64() * 1e3);
                        }
                        q.drain(..=i);
                    }
                }
            }
        }
        Ok(())
    }
}

fn sorted(v: &[f64]) -> Vec<f64> {
    let mut v = v.to_vec();
    v.sort_by(f64::total_cmp);
    v
}

fn percentile(sorted: &[f64], q: f64) -> Option<f64> {
    (!sorted.is_empty()).then(|| sorted[((sorted.len() - 1) as f64 * q).round() as usize])
}

fn summarise(
    robots: &[Robot],
    truth: Option<&TruthGrid>,
    latency: &Latency,
    elapsed: f64,
    dir: &Path,
    driven: &HashSet<(i64, i64)>,
    args: &DemoArgs,
) -> Result<FleetSummary> {
    let lat = sorted(&latency.samples_ms);
    let mut bytes = Vec::new();
    let (mut refused, mut rejected) = (0, 0);
    let mut by_reason: std::collections::BTreeMap<String, u64> = Default::default();
    for r in robots.iter().filter(|r| r.fleet.is_some()) {
        let v: serde_json::Value =
            std::fs::read_to_string(&r.report).ok().and_then(|t| serde_json::from_str(&t).ok()).with_context(|| {
                format!("robot {}'s fleet report {} (log in {})", r.name, r.report.display(), dir.display())
            })?;
        let sent = v["sent_bytes"].as_u64().unwrap_or(0) + v["served_bytes"].as_u64().unwrap_or(0);
        bytes.push(sent as f64 / elapsed);
        refused += v["refused"].as_object().map_or(0, |m| m.values().filter_map(|x| x.as_u64()).sum());
        rejected += v["daemon_remote"][2].as_u64().unwrap_or(0);
        for (reason, count) in v["daemon_rejected"].as_object().into_iter().flatten() {
            *by_reason.entry(reason.clone()).or_default() += count.as_u64().unwrap_or(0);
        }
    }
    let maps: Vec<&MapCopy> = robots.iter().filter_map(|r| r.map.as_ref()).collect();
    if maps.len() != robots.len() {
        bail!("a robot published no map");
    }
    let finals = FinalMaps::new(maps.clone());
    let names: Vec<String> = robots.iter().map(|r| r.name.clone()).collect();
    let pairs = truth.map(|t| finals.pairs(t, &names)).unwrap_or_default();
    let ice = truth.map(|t| finals.ice(t)).unwrap_or_default();
    let gap = pairs.iter().map(|p| p.told_accuracy - p.saw_accuracy).min_by(f64::total_cmp);
    // Per robot: friction error on the cells it saw that no robot's wheels drove over.
    let seen_only_mae = maps
        .iter()
        .map(|m| {
            let truth = truth?;
            let (mut n, mut abs) = (0usize, 0f64);
            for (i, c) in m.cells.iter().enumerate() {
                if c.provenance & provenance::SEEN == 0 || driven.contains(&m.world_cell(i)) {
                    continue;
                }
                let (x, y) = m.header.cell_centre(i);
                let Some(t) = truth.header.cell_index(x, y).and_then(|k| truth.cells.get(k)) else { continue };
                n += 1;
                abs += f64::from((c.friction_mean - t.friction).abs());
            }
            (n > 0).then(|| abs / n as f64)
        })
        .collect();
    let mut pngs = Vec::new();
    for (r, m) in robots.iter().zip(&maps) {
        let path = format!("demo-fleet-{}.png", r.name);
        write_png(m, &Layer::Source, 3, Path::new(&path))?;
        pngs.push(path);
    }
    let remote_only = maps
        .iter()
        .map(|m| {
            m.cells
                .iter()
                .filter(|c| c.provenance & provenance::REMOTE != 0 && c.provenance & provenance::SEEN == 0)
                .count()
        })
        .collect();
    let own = maps.iter().map(|m| m.cells.iter().filter(|c| c.provenance & provenance::SEEN != 0).count()).collect();
    Ok(FleetSummary {
        fleet_robots: robots.len(),
        fleet_fps_per_robot: args.fps.unwrap_or(FLEET_FPS),
        fleet_budget_cells: args.fleet_budget.unwrap_or(FLEET_BUDGET),
        duration_s: elapsed,
        fleet_remote_latency_p50_ms: percentile(&lat, 0.5),
        fleet_remote_latency_p99_ms: percentile(&lat, 0.99),
        fleet_remote_latency_samples: lat.len(),
        fleet_local_p99_ms_during_stall: percentile(&sorted(&latency.local_stalled_ms), 0.99),
        fleet_local_p99_ms_without_stall: percentile(&sorted(&latency.local_ms), 0.99),
        fleet_local_samples: [latency.local_stalled_ms.len(), latency.local_ms.len()],
        fleet_bytes_per_s_per_robot: bytes.iter().copied().fold(0.0, f64::max),
        fleet_bytes_per_s_each: bytes,
        fleet_remote_class_accuracy_gap: gap,
        fleet_sharing: robots.iter().all(|r| r.fleet.is_some()),
        fleet_spectra: args.fleet_spectra,
        fleet_friction_mae_seen_only: seen_only_mae,
        fleet_pairs: pairs,
        fleet_icy_measured_cells: ice.cells,
        fleet_icy_measured_reached: ice.reached,
        fleet_remote_only_cells: remote_only,
        fleet_own_cells: own,
        fleet_refused: refused,
        fleet_daemon_rejected: rejected,
        fleet_daemon_rejected_by_reason: by_reason,
        pngs,
    })
}

fn print(s: &FleetSummary, json: bool) -> Result<()> {
    if json {
        println!("{}", serde_json::to_string_pretty(s)?);
        return Ok(());
    }
    let ms = |v: Option<f64>| v.map_or("-".to_string(), |v| format!("{v:.1} ms"));
    println!(
        "fleet of {} robots, {:.0} fps and {} cells a frame each, {:.0} s",
        s.fleet_robots, s.fleet_fps_per_robot, s.fleet_budget_cells, s.duration_s
    );
    println!(
        "remote latency p50 {} p99 {} ({} samples)",
        ms(s.fleet_remote_latency_p50_ms),
        ms(s.fleet_remote_latency_p99_ms),
        s.fleet_remote_latency_samples
    );
    println!(
        "robot 0's frame -> map p99 while robot 1's fleet process is stopped {} (else {})",
        ms(s.fleet_local_p99_ms_during_stall),
        ms(s.fleet_local_p99_ms_without_stall)
    );
    println!("bytes/s per robot (worst) {:.0}", s.fleet_bytes_per_s_per_robot);
    for p in &s.fleet_pairs {
        println!(
            "cells only {} saw, held by {}: {}; accuracy {:.3} ({}) vs {:.3} ({}); {} holds {}'s class on {:.3}, condition {:.3}, friction {:.3}",
            p.saw,
            p.told,
            p.cells,
            p.saw_accuracy,
            p.saw,
            p.told_accuracy,
            p.told,
            p.told,
            p.saw,
            p.told_class_agrees,
            p.told_condition_agrees,
            p.told_friction_agrees
        );
    }
    if let Some(reached) = s.fleet_icy_measured_reached {
        println!(
            "ice one robot's wheels measured, on robots that never drove it: {} cells, {:.3} held as icy with measured friction",
            s.fleet_icy_measured_cells, reached
        );
    }
    println!("maps: {}", s.pngs.join(", "));
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn stalls_alternate_with_running_stretches_as_long_in_the_second_half() {
        let run = Duration::from_secs(60);
        let windows = stall_windows(run);
        assert_eq!(windows.len(), 3, "{windows:?}");
        assert_eq!(windows[0].0, run / 2);
        for pair in windows.windows(2) {
            assert_eq!(pair[0].1 - pair[0].0, STALL);
            assert_eq!(pair[1].0 - pair[0].1, STALL, "{windows:?}");
        }
        assert_eq!(run - windows[2].1, STALL);
        // A short run still stalls after the warm-up, or not at all.
        assert_eq!(stall_windows(Duration::from_secs(16)), vec![(WARM_UP, WARM_UP + STALL)]);
        assert!(stall_windows(WARM_UP + STALL / 2).is_empty());
    }
}
