//! A folder of photos as a camera: each PNG/JPEG file published as a frame, with its EXIF
//! exposure, its base pose and its wheel contacts from CSV tables.

use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;

use anyhow::{bail, Context};
use terraspec_ipc::contact::{contact_flags, ContactSample};
use terraspec_ipc::frame::{meta_flags, CameraMetadata, FrameHeader, Pose};
use terraspec_ipc::services::ServiceNames;
use terraspec_ipc::transport;
use terraspec_ipc::wall_ns;

use crate::ports::{rgb_header, CameraPorts};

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
        let header = || Ok::<_, anyhow::Error>(FrameHeader { meta, ..rgb_header(sent, stamp, w, h) });
        // SAFETY: `fill` copies the decoded image, exactly w × h × 3 bytes, over the slice.
        unsafe { ports.frames.send(w * h * 3, fill, header) }?;
        std::thread::sleep(period);
    }
    Ok(sent)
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
