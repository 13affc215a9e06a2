//! `terraspec camera`: publish frames and poses — a synthetic robot driving the asset
//! world (with ground truth), or image files from a folder.

use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use anyhow::{bail, Context};
use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::update_connections::UpdateConnections;
use iceoryx2::prelude::AllocationStrategy;
use terraspec_ipc::contact::{contact_flags, ContactSample};
use terraspec_ipc::frame::{meta_flags, CameraMetadata, FrameHeader, PixelFormat, Pose, PoseStamped};
use terraspec_ipc::map::NO_CLASS;
use terraspec_ipc::services::ServiceNames;
use terraspec_ipc::transport::{self, EventNotifier, Ipc, IpcNode};
use terraspec_ipc::truth::{TruthCell, TruthHeader};
use terraspec_ipc::wall_ns;
use terraspecd::config::Config;
use terraspecd::geometry::{Camera, Rigid};

use crate::cli::{CameraArgs, CameraSource, ContactArgs, GlobalArgs};
use crate::synthetic::perturb::Perturbation;
use crate::synthetic::render::{AutoExposure, Renderer};
use crate::synthetic::tiles::TileSet;
use crate::synthetic::wheels::{DrivenCells, WheelErrors, Wheels};
use crate::synthetic::world::{Rng, World};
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
}

impl SyntheticOptions {
    /// Checks the contact arguments and builds the wheel settings from them.
    pub fn wheels_from(args: &ContactArgs) -> anyhow::Result<(WheelErrors, f64, bool)> {
        if !(args.contact_hz > 0.0 && args.contact_hz <= 1000.0) {
            bail!("--contact-hz must be in (0, 1000], got {}", args.contact_hz);
        }
        if !(0.0..=1.0).contains(&args.contact_std) {
            bail!("--contact-std must be in [0, 1], got {}", args.contact_std);
        }
        if !(0.0..1.0).contains(&args.contact_dropout) {
            bail!("--contact-dropout must be in [0, 1), got {}", args.contact_dropout);
        }
        if !(-1.0..=1.0).contains(&args.contact_bias) {
            bail!("--contact-bias must be in [-1, 1], got {}", args.contact_bias);
        }
        let errors = WheelErrors {
            std: args.contact_std,
            dropout: args.contact_dropout,
            bias: args.contact_bias,
            biased_wheel: args.biased_wheel as usize,
        };
        Ok((errors, args.contact_hz, !args.no_contacts))
    }
}

/// What a drive did.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct DriveReport {
    /// Frames published.
    pub frames: u64,
    /// Stamp at which rain started (0: no rain).
    pub rain_started_ns: u64,
}

/// Publishers of one camera: frames (+ event), poses, wheel contacts, optionally truth.
struct CameraPorts {
    frames: Publisher<Ipc, [u8], FrameHeader>,
    poses: Publisher<Ipc, PoseStamped, ()>,
    contacts: Publisher<Ipc, ContactSample, ()>,
    truth: Publisher<Ipc, [TruthCell], TruthHeader>,
    notifier: EventNotifier,
    _services: (
        transport::FrameService,
        transport::PoseService,
        transport::ContactService,
        transport::TruthService,
        transport::EventService,
    ),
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
        let contacts_s = transport::contacts(node, &names.contact())?;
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
        let contacts =
            contacts_s.publisher_builder().create().map_err(|e| anyhow::anyhow!("{e:?}")).context(err("contact"))?;
        let truth = truth_s
            .publisher_builder()
            .initial_max_slice_len(truth_cells.max(1))
            .create()
            .map_err(|e| anyhow::anyhow!("{e:?}"))
            .context(err("truth"))?;
        let notifier =
            events.notifier_builder().create().map_err(|e| anyhow::anyhow!("{e:?}")).context(err("event"))?;
        Ok(CameraPorts {
            frames,
            poses,
            contacts,
            truth,
            notifier,
            _services: (frames_s, poses_s, contacts_s, truth_s, events),
        })
    }

    fn send_pose(&self, stamp_ns: u64, pose: Pose) -> anyhow::Result<()> {
        let msg = PoseStamped { version: terraspec_ipc::IPC_VERSION, reserved: 0, stamp_ns, pose };
        self.poses.send_copy(msg).map_err(|e| anyhow::anyhow!("pose not sent: {e:?}"))?;
        Ok(())
    }

    fn send_contacts(&self, samples: &[ContactSample]) -> anyhow::Result<()> {
        for sample in samples {
            self.contacts.send_copy(*sample).map_err(|e| anyhow::anyhow!("contact not sent: {e:?}"))?;
        }
        Ok(())
    }

    /// Loans a frame of `len` bytes, lets `fill` write its pixels, then takes its header
    /// from `header` (a camera stamps a frame when it is exposed, and the synthetic one's
    /// exposure is its rendering), sends it and wakes the daemon.
    fn send_frame(
        &self,
        len: usize,
        fill: impl FnOnce(&mut [std::mem::MaybeUninit<u8>]),
        header: impl FnOnce() -> anyhow::Result<FrameHeader>,
    ) -> anyhow::Result<()> {
        let mut sample = self.frames.loan_slice_uninit(len).map_err(|e| anyhow::anyhow!("frame not loaned: {e:?}"))?;
        fill(sample.payload_mut());
        *sample.user_header_mut() = header()?;
        // SAFETY: `fill` wrote every byte of the payload.
        unsafe { sample.assume_init() }.send().map_err(|e| anyhow::anyhow!("frame not sent: {e:?}"))?;
        self.notifier.notify().map_err(|e| anyhow::anyhow!("frame event not sent: {e:?}"))?;
        Ok(())
    }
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
    let mut config = match &opts.config {
        Some(p) => Config::load(p).map_err(|e| anyhow::anyhow!("{}: {e}", p.display()))?,
        None => Config::default_config(),
    };
    // The daemon's view of the camera (`config`) and where the camera really is.
    let mut mounted = config.clone();
    if let Some(p) = &opts.perturb {
        p.calibrated_lens(&mut config.raw.camera);
        p.calibrated_lens(&mut mounted.raw.camera);
        p.true_mount(&mut mounted.raw.camera);
    }
    let mut jitter = Rng::new(opts.seed ^ 0x9e37_79b9);
    let latency_ns = opts.perturb.map_or(0, |p| p.latency.as_nanos() as u64);
    let tiles = TileSet::load(&opts.assets)?;
    let ids = class_ids(&tiles, model_classes)?;
    if opts.unseen && tiles.unseen_count() == 0 {
        anyhow::bail!("{}: the assets have no unseen classes to lay out", opts.assets.display());
    }
    let unseen = if opts.unseen { tiles.unseen_count() } else { 0 };
    let mut world = World::generate(tiles.class_count(), unseen, config.raw.map.resolution, opts.seed);
    let mut renderer = Renderer::new(Camera::from_config(&config.raw.camera), opts.seed);
    let (w, h) = renderer.size();
    let names = ServiceNames::new(prefix);
    let node = transport::create_node("terraspec-camera")?;
    let ports = CameraPorts::open(&node, &names, &config.raw.service.camera, w * h * 3, world.cell_count())?;
    let path = LoopPath { radius: 11.0, speed: opts.speed };
    let mut wheels = Wheels::new(opts.wheels, opts.seed);
    let mut contacts = Vec::new();
    // Contact samples per frame, spread evenly over the frame period before its stamp.
    let per_frame = (opts.contact_hz / opts.fps).round().max(1.0) as usize;
    let resolution = config.raw.map.resolution;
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
            let mut sample = ports.truth.loan_slice_uninit(truth.len()).map_err(|e| anyhow::anyhow!("{e:?}"))?;
            *sample.user_header_mut() = header;
            sample.write_from_slice(&truth).send().map_err(|e| anyhow::anyhow!("truth not sent: {e:?}"))?;
            truth_dirty = false;
        }
        // Late subscribers (stats, the demo's scorer) get the truth without a resend.
        let _ = ports.truth.update_connections();
        let (x, y, yaw) = path.at(t.as_secs_f64());
        let base = Pose::planar(x, y, yaw);
        let cam = terraspecd::daemon::camera_in_map(&Rigid::from_pose(&base), &mounted);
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
        ports.send_frame(w * h * 3, fill, || Ok(FrameHeader { meta: reported, ..exposed(wall_ns())? }))?;
        exposure.update(&metered.get(), period.as_secs_f64());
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

/// ISO sensitivity that counts as analog gain 1 (the base ISO of most sensors).
const BASE_ISO: f64 = 100.0;

/// The exposure a photo's EXIF records: `ExposureTime` (s) and `PhotographicSensitivity`
/// (ISO, as analog gain ISO / 100). White balance is not in EXIF as gains, so it stays
/// unreported; a file without EXIF reports nothing (the model then judges brightness from
/// the frame alone).
fn exif_metadata(path: &Path) -> CameraMetadata {
    use exif::{In, Tag, Value};
    let mut meta = CameraMetadata::NONE;
    let Ok(file) = std::fs::File::open(path) else { return meta };
    let Ok(exif) = exif::Reader::new().read_from_container(&mut std::io::BufReader::new(file)) else { return meta };
    let exposure = exif.get_field(Tag::ExposureTime, In::PRIMARY).and_then(|f| match &f.value {
        Value::Rational(v) => v.first().map(|r| r.to_f64()),
        _ => None,
    });
    if let Some(s) = exposure.filter(|s| s.is_finite() && *s > 0.0 && *s <= f64::from(CameraMetadata::MAX_EXPOSURE_S)) {
        meta.exposure_s = s as f32;
        meta.valid |= meta_flags::EXPOSURE;
    }
    let iso = exif.get_field(Tag::PhotographicSensitivity, In::PRIMARY).and_then(|f| f.value.get_uint(0));
    if let Some(iso) = iso.filter(|&iso| iso > 0) {
        meta.analog_gain = (f64::from(iso) / BASE_ISO).min(f64::from(CameraMetadata::MAX_GAIN)) as f32;
        meta.valid |= meta_flags::ANALOG_GAIN;
    }
    meta
}

/// One row of a contacts CSV: `file,source,x,y,friction,std`.
fn read_contacts(path: &Path) -> anyhow::Result<Vec<(String, ContactSample)>> {
    let text = std::fs::read_to_string(path).with_context(|| format!("cannot read {}", path.display()))?;
    let mut rows = Vec::new();
    for (i, line) in text.lines().enumerate().filter(|(_, l)| !l.trim().is_empty() && !l.starts_with('#')) {
        let f: Vec<&str> = line.split(',').map(str::trim).collect();
        let at = || format!("{}:{}: expected file,source,x,y,friction,std", path.display(), i + 1);
        let num = |k: usize| -> anyhow::Result<f64> { f.get(k).and_then(|v| v.parse().ok()).with_context(at) };
        let source: u32 = f.get(1).and_then(|v| v.parse().ok()).with_context(at)?;
        let std = num(5)?;
        if std.is_nan() || std <= 0.0 {
            bail!("{}:{}: std must be positive, got {std}", path.display(), i + 1);
        }
        let sample = ContactSample {
            version: terraspec_ipc::IPC_VERSION,
            source,
            x: num(2)?,
            y: num(3)?,
            friction: num(4)? as f32,
            friction_var: (std * std) as f32,
            flags: contact_flags::FRICTION,
            ..ContactSample::default()
        };
        rows.push((f[0].to_string(), sample));
    }
    Ok(rows)
}

/// Where `camera images` finds poses and contacts per file.
#[derive(Debug, Clone, Copy, Default)]
pub struct ImageTables<'a> {
    /// CSV of `file,x,y,yaw`.
    pub poses: Option<&'a Path>,
    /// CSV of `file,source,x,y,friction,std`.
    pub contacts: Option<&'a Path>,
}

/// Publishes the PNG/JPEG files of `dir` in name order at `fps`, with base poses from
/// `tables.poses` (by file name) or the origin, each file's exposure from its EXIF, and its
/// wheel contacts from `tables.contacts`, stamped like its frame.
pub fn publish_images(
    prefix: &str,
    camera: &str,
    dir: &Path,
    fps: f64,
    tables: ImageTables,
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
    let pose_table = tables.poses.map(read_poses).transpose()?.unwrap_or_default();
    let contact_table = tables.contacts.map(read_contacts).transpose()?.unwrap_or_default();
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
        let contacts: Vec<ContactSample> = contact_table
            .iter()
            .filter(|(f, _)| f == name)
            .enumerate()
            // One stamp per file; samples of one source within it get 1 ns apart, so their
            // order holds.
            .map(|(i, (_, c))| ContactSample { stamp_ns: stamp + i as u64, ..*c })
            .collect();
        ports.send_contacts(&contacts)?;
        sent += 1;
        let (w, h) = (img.width() as usize, img.height() as usize);
        let fill = |px: &mut [std::mem::MaybeUninit<u8>]| {
            for (d, s) in px.iter_mut().zip(img.as_raw()) {
                d.write(*s);
            }
        };
        let meta = exif_metadata(file);
        ports.send_frame(w * h * 3, fill, || Ok(FrameHeader { meta, ..rgb_header(sent, stamp, w, h) }))?;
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
            let (wheels, contact_hz, publish_contacts) = SyntheticOptions::wheels_from(&a.contacts)?;
            let opts = SyntheticOptions {
                fps: a.fps,
                duration: a.duration,
                rain_at: a.rain_at,
                seed: a.seed,
                speed: a.speed,
                assets: a.assets.clone().unwrap_or_else(crate::synthetic::tiles::default_assets_dir),
                config: a.config.clone(),
                wheels,
                contact_hz,
                publish_contacts,
                driven: None,
                perturb: None,
                unseen: false,
                frame_exposure: a.frame_exposure,
                metadata: !a.no_metadata,
            };
            let report = drive_synthetic(&global.prefix, &opts, &[], &stop)?;
            eprintln!("published {} frames", report.frames);
        }
        CameraSource::Images(a) => {
            let tables = ImageTables { poses: a.poses.as_deref(), contacts: a.contacts.as_deref() };
            let sent = publish_images(&global.prefix, &a.camera, &a.dir, a.fps, tables, &stop)?;
            eprintln!("published {sent} frames");
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn csv(name: &str, text: &str) -> PathBuf {
        let path = std::env::temp_dir().join(format!("terraspec-contacts-{}-{name}.csv", std::process::id()));
        std::fs::write(&path, text).unwrap();
        path
    }

    /// A 4×4 JPEG whose EXIF says 1/250 s at ISO 400.
    fn jpeg_with_exif(path: &Path) {
        use exif::experimental::Writer;
        use exif::{Field, In, Rational, Tag, Value};
        let exposure = Field {
            tag: Tag::ExposureTime,
            ifd_num: In::PRIMARY,
            value: Value::Rational(vec![Rational::from((1, 250))]),
        };
        let iso = Field { tag: Tag::PhotographicSensitivity, ifd_num: In::PRIMARY, value: Value::Short(vec![400]) };
        let mut writer = Writer::new();
        writer.push_field(&exposure);
        writer.push_field(&iso);
        let mut tiff = std::io::Cursor::new(Vec::new());
        writer.write(&mut tiff, false).unwrap();
        let tiff = tiff.into_inner();
        let mut jpeg = Vec::new();
        image::RgbImage::from_pixel(4, 4, image::Rgb([90, 120, 60]))
            .write_to(&mut std::io::Cursor::new(&mut jpeg), image::ImageFormat::Jpeg)
            .unwrap();
        // APP1 "Exif\0\0" + TIFF, right after the start-of-image marker.
        let len = (2 + 6 + tiff.len()) as u16;
        let mut file = jpeg[..2].to_vec();
        file.extend_from_slice(&[0xFF, 0xE1]);
        file.extend_from_slice(&len.to_be_bytes());
        file.extend_from_slice(b"Exif\0\0");
        file.extend_from_slice(&tiff);
        file.extend_from_slice(&jpeg[2..]);
        std::fs::write(path, file).unwrap();
    }

    #[test]
    fn exif_exposure_and_iso_become_the_frame_metadata() {
        let with = std::env::temp_dir().join(format!("terraspec-exif-{}.jpg", std::process::id()));
        jpeg_with_exif(&with);
        assert!(image::open(&with).is_ok(), "the test JPEG still decodes");
        let meta = exif_metadata(&with);
        assert_eq!(meta.valid, meta_flags::EXPOSURE | meta_flags::ANALOG_GAIN);
        assert!((meta.exposure_s - 0.004).abs() < 1e-7 && meta.analog_gain == 4.0, "{meta:?}");
        let without = with.with_extension("png");
        image::RgbImage::from_pixel(4, 4, image::Rgb([1, 2, 3])).save(&without).unwrap();
        assert_eq!(exif_metadata(&without), CameraMetadata::NONE, "no EXIF: nothing reported");
        for p in [with, without] {
            let _ = std::fs::remove_file(p);
        }
    }

    #[test]
    fn a_contacts_csv_is_read_per_file_and_a_bad_row_is_named() {
        let path =
            csv("good", "# file,source,x,y,friction,std\nf1.png,2,1.5,-0.5,0.61,0.02\n\nf2.png, 0, 3, 4, 0.4, 0.05\n");
        let rows = read_contacts(&path).unwrap();
        assert_eq!(rows.len(), 2);
        assert_eq!(rows[0].0, "f1.png");
        let s = rows[0].1;
        assert_eq!((s.source, s.x, s.y, s.friction, s.flags), (2, 1.5, -0.5, 0.61, contact_flags::FRICTION));
        assert!((s.friction_var - 4e-4).abs() < 1e-9);
        let bad = csv("bad", "f1.png,2,1.5,-0.5,0.61,0.02\nf2.png,zero,1,1,0.5,0.02\n");
        let e = read_contacts(&bad).unwrap_err().to_string();
        assert!(e.contains(":2:") && e.contains("file,source,x,y,friction,std"), "{e}");
        let no_std = csv("std", "f1.png,2,1.5,-0.5,0.61,0\n");
        assert!(read_contacts(&no_std).unwrap_err().to_string().contains("std must be positive"));
        for p in [path, bad, no_std] {
            let _ = std::fs::remove_file(p);
        }
    }
}
