//! The synthetic robot's drive: the world rendered through the camera at a fixed rate, with
//! its poses, wheel contacts and ground truth, published as a real robot would.

use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use anyhow::Context;
use iceoryx2::port::update_connections::UpdateConnections;
use terraspec_core::config::Config;
use terraspec_core::geometry::{mount_transform, Camera, Rigid};
use terraspec_ipc::frame::{CameraMetadata, FrameHeader, Pose};
use terraspec_ipc::map::NO_CLASS;
use terraspec_ipc::services::ServiceNames;
use terraspec_ipc::transport;
use terraspec_ipc::truth::TruthCell;
use terraspec_ipc::wall_ns;

use crate::perturb::Perturbation;
use crate::ports::{rgb_header, CameraPorts};
use crate::render::{AutoExposure, Renderer};
use crate::tiles::TileSet;
use crate::wheels::{DrivenCells, WheelErrors, Wheels};
use crate::world::{Rng, World};
use crate::LoopPath;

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
    /// Where on the loop the drive starts (rad around the world's centre; 0: (11 m, 0)).
    pub phase: f64,
    /// Folder of `manifest.json` and tiles.
    pub assets: PathBuf,
    /// Daemon config giving the camera, mount and map resolution (defaults when None).
    pub config: Option<PathBuf>,
    /// The wheels' measurement errors.
    pub wheels: WheelErrors,
    /// Contact samples per second per wheel.
    pub contact_hz: f64,
    /// Publish the wheels' contacts (false: drive without telling the daemon).
    pub publish_contacts: bool,
    /// Where to record the map cells (world cell indices) the wheels drove over.
    pub driven: Option<DrivenCells>,
    /// How the robot differs from the daemon's model of it (None: its exact twin).
    pub perturb: Option<Perturbation>,
    /// Lay out the assets' unseen classes too, one region each (truth class `NO_CLASS`).
    pub unseen: bool,
    /// Take each frame at one auto-exposure, re-exposing the tiles to it (false: every
    /// tile keeps the exposure it was rendered at, and no single exposure made a frame).
    pub frame_exposure: bool,
    /// With `frame_exposure`, report each frame's exposure in its header.
    pub metadata: bool,
    /// Light every condition of a surface alike ([`TileSet::share_light`]; false: each
    /// tile as rendered, under its own light).
    pub shared_light: bool,
}

/// What a drive did.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct DriveReport {
    /// Frames published.
    pub frames: u64,
    /// Stamp at which rain started (0: no rain).
    pub rain_started_ns: u64,
}

/// Model class ids of the tile classes, by name: truth must use the model's numbering.
/// With no model classes given, the manifest's order (which `make-assets` writes in the
/// model's order) is used. Unseen classes follow, as `NO_CLASS`: the model has none of them.
fn class_ids(tiles: &TileSet, model_classes: &[String]) -> anyhow::Result<Vec<u8>> {
    let trained: Vec<u8> = if model_classes.is_empty() {
        (0..tiles.class_count() as u8).collect()
    } else {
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
            .collect::<anyhow::Result<_>>()?
    };
    Ok(trained.into_iter().chain(std::iter::repeat_n(NO_CLASS, tiles.unseen_count())).collect())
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
    // The lens the camera really has, and where it is really mounted: the daemon's view of
    // both (`config.camera`) unless perturbed.
    let (mut lens, mut mounted) = (config.camera.clone(), config.camera.clone());
    if let Some(p) = &opts.perturb {
        p.calibrated_lens(&mut lens);
        p.calibrated_lens(&mut mounted);
        p.true_mount(&mut mounted);
    }
    let mut jitter = Rng::new(opts.seed ^ 0x9e37_79b9);
    let latency_ns = opts.perturb.map_or(0, |p| p.latency.as_nanos() as u64);
    let mut tiles = TileSet::load(&opts.assets)?;
    if opts.shared_light {
        tiles.share_light().with_context(|| format!("{}: --shared-light", opts.assets.display()))?;
    }
    let ids = class_ids(&tiles, model_classes)?;
    if opts.unseen && tiles.unseen_count() == 0 {
        anyhow::bail!("{}: the assets have no unseen classes to lay out", opts.assets.display());
    }
    let unseen = if opts.unseen { tiles.unseen_count() } else { 0 };
    let mut world = World::generate(tiles.class_count(), unseen, config.map.resolution, opts.seed);
    let mut renderer = Renderer::new(Camera::from_config(&lens), opts.seed);
    let (w, h) = renderer.size();
    let names = ServiceNames::new(prefix);
    let node = transport::create_node("terraspec-camera")?;
    let ports = CameraPorts::open(&node, &names, &config.service.camera, w * h * 3, world.cell_count())?;
    let path = LoopPath { radius: 11.0, speed: opts.speed, phase: opts.phase };
    let mut wheels = Wheels::new(opts.wheels, opts.seed);
    let mut contacts = Vec::new();
    // The newest wheel sample sent: a frame that comes early (the loop catching up after a
    // late one) samples only the path since then, as a wheel's controller would.
    let mut last_contact_ns = 0u64;
    // Contact samples per frame, spread evenly over the frame period before its stamp.
    let per_frame = (opts.contact_hz / opts.fps).round().max(1.0) as usize;
    let resolution = config.map.resolution;
    let mut report = DriveReport::default();
    let mut truth = vec![TruthCell::default(); world.cell_count()];
    let start = Instant::now();
    let period = Duration::from_secs_f64(1.0 / opts.fps);
    let mut truth_dirty = true;
    let mut exposure = AutoExposure::default();
    while !stop.load(Ordering::Relaxed) && opts.duration.is_none_or(|d| start.elapsed() < d) {
        let t = start.elapsed();
        let now = wall_ns();
        if opts.rain_at.is_some_and(|r| t >= r) && !world.raining() {
            world.start_rain();
            report.rain_started_ns = now;
            truth_dirty = true;
        }
        if truth_dirty {
            world.write_truth(&tiles, &ids, &mut truth);
            let header = world.truth_header(now, report.rain_started_ns);
            let mut sample = ports.truth.port().loan_slice_uninit(truth.len()).map_err(|e| anyhow::anyhow!("{e:?}"))?;
            *sample.user_header_mut() = header;
            sample.write_from_slice(&truth).send().map_err(|e| anyhow::anyhow!("truth not sent: {e:?}"))?;
            truth_dirty = false;
        }
        // Late subscribers (stats, the demo's scorer) get the truth without a resend.
        let _ = ports.truth.port().update_connections();
        let (x, y, yaw) = path.at(t.as_secs_f64());
        let base = Pose::planar(x, y, yaw);
        let cam = Rigid::from_pose(&base).compose(&mount_transform(&mounted));
        report.frames += 1;
        let sequence = report.frames;
        let mut exposed = |stamp: u64| -> anyhow::Result<FrameHeader> {
            // Pose and wheel samples carry the frame's clock: the robot was at `base` when
            // the frame was exposed, and the wheels sampled the path up to then. Perturbed,
            // the pose is reported with jitter and the frame stamped `latency` late, when
            // the robot had moved on.
            match &opts.perturb {
                None => ports.send_pose(stamp, base)?,
                Some(p) => {
                    ports.send_pose(stamp, p.reported((x, y, yaw), &mut jitter))?;
                    let later = path.at(t.as_secs_f64() + p.latency.as_secs_f64());
                    ports.send_pose(stamp + latency_ns, p.reported(later, &mut jitter))?;
                }
            }
            contacts.clear();
            for k in (0..per_frame).rev() {
                let dt = k as f64 / (per_frame as f64 * opts.fps);
                let at = path.at((t.as_secs_f64() - dt).max(0.0));
                let sample_ns = stamp.saturating_sub((dt * 1e9) as u64);
                if sample_ns <= last_contact_ns {
                    continue;
                }
                last_contact_ns = sample_ns;
                wheels.measure(at, sample_ns, &world, &tiles, resolution, &mut contacts);
                if let Some(driven) = &opts.driven {
                    let mut set = driven.lock().map_err(|_| anyhow::anyhow!("driven-cell set poisoned"))?;
                    for (wx, wy) in Wheels::contact_points(at.0, at.1, at.2) {
                        set.insert(((wx / resolution).floor() as i64, (wy / resolution).floor() as i64));
                    }
                }
            }
            if opts.publish_contacts {
                ports.send_contacts(&contacts)?;
            }
            Ok(rgb_header(sequence, stamp + latency_ns, w, h))
        };
        // With one exposure per frame, the frame is taken at auto-exposure's current
        // exposure and reports it unless told not to; what it meters sets the next frame's.
        let taken_at = if opts.frame_exposure { exposure.current() } else { CameraMetadata::NONE };
        let reported = if opts.metadata { taken_at } else { CameraMetadata::NONE };
        let metered = std::cell::Cell::new(CameraMetadata::NONE);
        let fill = |px: &mut [std::mem::MaybeUninit<u8>]| {
            metered.set(renderer.render(&world, &tiles, &cam, &taken_at, px));
        };
        let header = || -> anyhow::Result<FrameHeader> { Ok(FrameHeader { meta: reported, ..exposed(wall_ns())? }) };
        // SAFETY: the renderer writes the three bytes of every one of the w × h pixels.
        unsafe { ports.frames.send(w * h * 3, fill, header) }?;
        exposure.update(&metered.get(), period.as_secs_f64());
        let next = period * report.frames as u32;
        if let Some(wait) = next.checked_sub(start.elapsed()) {
            std::thread::sleep(wait);
        }
    }
    Ok(report)
}
