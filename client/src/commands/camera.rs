//! `terraspec camera`: publish frames and poses — a synthetic robot driving the asset
//! world (with ground truth), or image files from a folder.

use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant, SystemTime, UNIX_EPOCH};

use anyhow::{bail, Context};
use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::update_connections::UpdateConnections;
use iceoryx2::prelude::AllocationStrategy;
use terraspec_ipc::frame::{FrameHeader, PixelFormat, Pose, PoseStamped};
use terraspec_ipc::services::ServiceNames;
use terraspec_ipc::transport::{self, EventNotifier, Ipc, IpcNode};
use terraspec_ipc::truth::{TruthCell, TruthHeader};
use terraspecd::config::Config;
use terraspecd::geometry::{Camera, Rigid};

use crate::cli::{CameraArgs, CameraSource, GlobalArgs};
use crate::synthetic::render::Renderer;
use crate::synthetic::tiles::TileSet;
use crate::synthetic::world::World;
use crate::synthetic::LoopPath;

/// Settings of a synthetic drive.
#[derive(Debug, Clone)]
pub struct SyntheticOptions {
    /// Frames per second.
    pub fps: f64,
    /// Stop after this long (None: until stopped).
    pub duration: Option<Duration>,
    /// Start the rain this long after the start.
    pub rain_at: Option<Duration>,
    /// World and noise seed.
    pub seed: u64,
    /// Driving speed (m/s).
    pub speed: f64,
    /// Folder of `manifest.json` and tiles.
    pub assets: PathBuf,
    /// Daemon config giving the camera, mount and map resolution (defaults when None).
    pub config: Option<PathBuf>,
}

/// What a drive did.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct DriveReport {
    /// Frames published.
    pub frames: u64,
    /// Stamp at which rain started (0: no rain).
    pub rain_started_ns: u64,
}

/// Publishers of one camera: frames (+ event), poses, optionally truth.
struct CameraPorts {
    frames: Publisher<Ipc, [u8], FrameHeader>,
    poses: Publisher<Ipc, PoseStamped, ()>,
    truth: Publisher<Ipc, [TruthCell], TruthHeader>,
    notifier: EventNotifier,
    _services: (transport::FrameService, transport::PoseService, transport::TruthService, transport::EventService),
}

impl CameraPorts {
    fn open(
        node: &IpcNode,
        names: &ServiceNames,
        camera: &str,
        frame_bytes: usize,
        truth_cells: usize,
    ) -> anyhow::Result<Self> {
        let frames_s = transport::frames(node, &names.frames(camera))?;
        let poses_s = transport::poses(node, &names.pose())?;
        let truth_s = transport::truth(node, &names.truth())?;
        let events = transport::events(node, &names.frames(camera))?;
        let err = |what: &str| format!("cannot create the {what} publisher");
        let frames = frames_s
            .publisher_builder()
            .initial_max_slice_len(frame_bytes)
            .allocation_strategy(AllocationStrategy::Static)
            .max_loaned_samples(1)
            .create()
            .map_err(|e| anyhow::anyhow!("{e:?}"))
            .context(err("frames"))?;
        let poses = poses_s.publisher_builder().create().map_err(|e| anyhow::anyhow!("{e:?}")).context(err("pose"))?;
        let truth = truth_s
            .publisher_builder()
            .initial_max_slice_len(truth_cells.max(1))
            .create()
            .map_err(|e| anyhow::anyhow!("{e:?}"))
            .context(err("truth"))?;
        let notifier =
            events.notifier_builder().create().map_err(|e| anyhow::anyhow!("{e:?}")).context(err("event"))?;
        Ok(CameraPorts { frames, poses, truth, notifier, _services: (frames_s, poses_s, truth_s, events) })
    }

    fn send_pose(&self, stamp_ns: u64, pose: Pose) -> anyhow::Result<()> {
        let msg = PoseStamped { version: terraspec_ipc::IPC_VERSION, reserved: 0, stamp_ns, pose };
        self.poses.send_copy(msg).map_err(|e| anyhow::anyhow!("pose not sent: {e:?}"))?;
        Ok(())
    }

    /// Loans a frame, lets `fill` write its pixels, sends it and wakes the daemon.
    fn send_frame(
        &self,
        header: FrameHeader,
        fill: impl FnOnce(&mut [std::mem::MaybeUninit<u8>]),
    ) -> anyhow::Result<()> {
        let len = header.stride as usize * header.height as usize;
        let mut sample = self.frames.loan_slice_uninit(len).map_err(|e| anyhow::anyhow!("frame not loaned: {e:?}"))?;
        *sample.user_header_mut() = header;
        fill(sample.payload_mut());
        // SAFETY: `fill` wrote every byte of the payload.
        unsafe { sample.assume_init() }.send().map_err(|e| anyhow::anyhow!("frame not sent: {e:?}"))?;
        self.notifier.notify().map_err(|e| anyhow::anyhow!("frame event not sent: {e:?}"))?;
        Ok(())
    }
}

/// Wall-clock stamp (ns): frames carry the time they were captured.
pub fn wall_ns() -> u64 {
    SystemTime::now().duration_since(UNIX_EPOCH).map(|d| d.as_nanos() as u64).unwrap_or(0)
}

fn rgb_header(sequence: u64, stamp_ns: u64, w: usize, h: usize) -> FrameHeader {
    FrameHeader {
        version: terraspec_ipc::IPC_VERSION,
        pixel_format: PixelFormat::Rgb8 as u32,
        sequence,
        stamp_ns,
        width: w as u32,
        height: h as u32,
        stride: (w * 3) as u32,
        ..FrameHeader::default()
    }
}

/// Model class ids of the tile classes, by name: truth must use the model's numbering.
/// With no model classes given, the manifest's order (which `make-assets` writes in the
/// model's order) is used.
fn class_ids(tiles: &TileSet, model_classes: &[String]) -> anyhow::Result<Vec<u8>> {
    if model_classes.is_empty() {
        return Ok((0..tiles.class_count() as u8).collect());
    }
    tiles
        .classes
        .iter()
        .map(|c| {
            model_classes
                .iter()
                .position(|m| m == c)
                .map(|i| i as u8)
                .with_context(|| format!("asset class {c:?} is not a class of the model ({model_classes:?})"))
        })
        .collect()
}

/// Drives the synthetic robot until the duration ends or `stop` is set.
pub fn drive_synthetic(
    prefix: &str,
    opts: &SyntheticOptions,
    model_classes: &[String],
    stop: &AtomicBool,
) -> anyhow::Result<DriveReport> {
    let config = match &opts.config {
        Some(p) => Config::load(p).map_err(|e| anyhow::anyhow!("{}: {e}", p.display()))?,
        None => Config::default_config(),
    };
    let tiles = TileSet::load(&opts.assets)?;
    let ids = class_ids(&tiles, model_classes)?;
    let mut world = World::generate(tiles.class_count(), config.raw.map.resolution, opts.seed);
    let mut renderer = Renderer::new(Camera::from_config(&config.raw.camera), opts.seed);
    let (w, h) = renderer.size();
    let names = ServiceNames::new(prefix);
    let node = transport::create_node("terraspec-camera")?;
    let ports = CameraPorts::open(&node, &names, &config.raw.service.camera, w * h * 3, world.cell_count())?;
    let path = LoopPath { radius: 11.0, speed: opts.speed };
    let mut report = DriveReport::default();
    let mut truth = vec![TruthCell::default(); world.cell_count()];
    let start = Instant::now();
    let period = Duration::from_secs_f64(1.0 / opts.fps);
    let mut truth_dirty = true;
    while !stop.load(Ordering::Relaxed) && opts.duration.is_none_or(|d| start.elapsed() < d) {
        let t = start.elapsed();
        let stamp = wall_ns();
        if opts.rain_at.is_some_and(|r| t >= r) && !world.raining() {
            world.start_rain();
            report.rain_started_ns = stamp;
            truth_dirty = true;
        }
        if truth_dirty {
            world.write_truth(&tiles, &ids, &mut truth);
            let header = world.truth_header(stamp, report.rain_started_ns);
            let mut sample = ports.truth.loan_slice_uninit(truth.len()).map_err(|e| anyhow::anyhow!("{e:?}"))?;
            *sample.user_header_mut() = header;
            sample.write_from_slice(&truth).send().map_err(|e| anyhow::anyhow!("truth not sent: {e:?}"))?;
            truth_dirty = false;
        }
        // Late subscribers (stats, the demo's scorer) get the truth without a resend.
        let _ = ports.truth.update_connections();
        let (x, y, yaw) = path.at(t.as_secs_f64());
        let base = Pose::planar(x, y, yaw);
        ports.send_pose(stamp, base)?;
        let cam = terraspecd::daemon::camera_in_map(&Rigid::from_pose(&base), &config);
        report.frames += 1;
        ports.send_frame(rgb_header(report.frames, stamp, w, h), |px| renderer.render(&world, &tiles, &cam, px))?;
        let next = period * report.frames as u32;
        if let Some(wait) = next.checked_sub(start.elapsed()) {
            std::thread::sleep(wait);
        }
    }
    Ok(report)
}

/// One row of a poses CSV: `file,x,y,yaw`.
fn read_poses(path: &Path) -> anyhow::Result<Vec<(String, Pose)>> {
    let text = std::fs::read_to_string(path).with_context(|| format!("cannot read {}", path.display()))?;
    let mut poses = Vec::new();
    for (i, line) in text.lines().enumerate().filter(|(_, l)| !l.trim().is_empty() && !l.starts_with('#')) {
        let f: Vec<&str> = line.split(',').map(str::trim).collect();
        let num = |k: usize| -> anyhow::Result<f64> {
            f.get(k)
                .and_then(|v| v.parse().ok())
                .with_context(|| format!("{}:{}: expected file,x,y,yaw", path.display(), i + 1))
        };
        poses.push((f[0].to_string(), Pose::planar(num(1)?, num(2)?, num(3)?)));
    }
    Ok(poses)
}

/// Publishes the PNG/JPEG files of `dir` in name order at `fps`, with base poses from
/// `poses` (by file name) or the origin.
pub fn publish_images(
    prefix: &str,
    camera: &str,
    dir: &Path,
    fps: f64,
    poses: Option<&Path>,
    stop: &AtomicBool,
) -> anyhow::Result<u64> {
    let mut files: Vec<PathBuf> = std::fs::read_dir(dir)
        .with_context(|| format!("cannot list {}", dir.display()))?
        .filter_map(Result::ok)
        .map(|e| e.path())
        .filter(|p| {
            p.extension()
                .and_then(|e| e.to_str())
                .is_some_and(|e| ["png", "jpg", "jpeg"].contains(&e.to_ascii_lowercase().as_str()))
        })
        .collect();
    files.sort();
    if files.is_empty() {
        bail!("{} holds no .png, .jpg or .jpeg files", dir.display());
    }
    let pose_table = poses.map(read_poses).transpose()?.unwrap_or_default();
    let names = ServiceNames::new(prefix);
    let node = transport::create_node("terraspec-camera")?;
    let first = image::open(&files[0]).with_context(|| format!("cannot decode {}", files[0].display()))?;
    let max_bytes = (first.width() * first.height() * 3) as usize;
    let ports = CameraPorts::open(&node, &names, camera, max_bytes, 1)?;
    let period = Duration::from_secs_f64(1.0 / fps);
    let mut sent = 0u64;
    for file in &files {
        if stop.load(Ordering::Relaxed) {
            break;
        }
        let img = image::open(file).with_context(|| format!("cannot decode {}", file.display()))?.to_rgb8();
        if (img.width() * img.height() * 3) as usize > max_bytes {
            bail!("{} is larger than the first image; all images must share one size", file.display());
        }
        let name = file.file_name().and_then(|n| n.to_str()).unwrap_or_default();
        let pose = pose_table.iter().find(|(f, _)| f == name).map_or(Pose::IDENTITY, |(_, p)| *p);
        let stamp = wall_ns();
        ports.send_pose(stamp, pose)?;
        sent += 1;
        let (w, h) = (img.width() as usize, img.height() as usize);
        ports.send_frame(rgb_header(sent, stamp, w, h), |px| {
            for (d, s) in px.iter_mut().zip(img.as_raw()) {
                d.write(*s);
            }
        })?;
        std::thread::sleep(period);
    }
    Ok(sent)
}

/// Runs `terraspec camera …` until its duration or Ctrl-C.
pub fn run(global: &GlobalArgs, args: &CameraArgs) -> anyhow::Result<()> {
    let stop = std::sync::Arc::new(AtomicBool::new(false));
    for signal in [signal_hook::consts::SIGINT, signal_hook::consts::SIGTERM] {
        signal_hook::flag::register(signal, std::sync::Arc::clone(&stop)).context("cannot install signal handler")?;
    }
    match &args.source {
        CameraSource::Synthetic(a) => {
            let opts = SyntheticOptions {
                fps: a.fps,
                duration: a.duration,
                rain_at: a.rain_at,
                seed: a.seed,
                speed: a.speed,
                assets: a.assets.clone().unwrap_or_else(crate::synthetic::tiles::default_assets_dir),
                config: a.config.clone(),
            };
            let report = drive_synthetic(&global.prefix, &opts, &[], &stop)?;
            eprintln!("published {} frames", report.frames);
        }
        CameraSource::Images(a) => {
            let sent = publish_images(&global.prefix, &a.camera, &a.dir, a.fps, a.poses.as_deref(), &stop)?;
            eprintln!("published {sent} frames");
        }
    }
    Ok(())
}
