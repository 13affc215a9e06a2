//! ROS 2 camera messages made into daemon frames: `sensor_msgs/Image` in rgb8, bgr8, rgba8
//! or bgra8 passes through as it is (its `step` as the stride), `CompressedImage` JPEG is
//! decoded to rgb8 within the size limits, and `CameraInfo` is checked against the
//! intrinsics the daemon projects with (`[camera]` of its config): a frame from a camera
//! the daemon would project wrongly is refused, not mapped.

use terraspec_core::config::raw::RawCamera;
use terraspec_ipc::frame::PixelFormat;

use super::messages::{CameraInfo, Image};

/// Pixels ready for the daemon.
#[derive(Debug, Clone, PartialEq)]
pub struct Pixels<'a> {
    /// Layout.
    pub format: PixelFormat,
    /// Width (px).
    pub width: u32,
    /// Height (px).
    pub height: u32,
    /// Bytes from one row to the next.
    pub stride: u32,
    /// `stride × height` bytes.
    pub data: std::borrow::Cow<'a, [u8]>,
}

/// Why a camera message was refused (the report's reason names).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Refusal {
    /// An encoding the daemon does not take (`mono8`, 16-bit, Bayer, …).
    Encoding,
    /// Width, height, step and data that do not agree, or exceed the limits.
    Geometry,
    /// A compressed image that is not JPEG or does not decode.
    Compressed,
}

impl Refusal {
    /// The report's name.
    pub fn name(self) -> &'static str {
        match self {
            Refusal::Encoding => "unsupported_encoding",
            Refusal::Geometry => "bad_geometry",
            Refusal::Compressed => "undecodable_image",
        }
    }
}

/// The pixels of `image`, borrowed, if the daemon takes them.
pub fn raw_pixels<'a>(image: &Image<'a>, max_dimension: u32, max_bytes: usize) -> Result<Pixels<'a>, Refusal> {
    let format = match image.encoding {
        "rgb8" => PixelFormat::Rgb8,
        "bgr8" => PixelFormat::Bgr8,
        "rgba8" => PixelFormat::Rgba8,
        "bgra8" => PixelFormat::Bgra8,
        _ => return Err(Refusal::Encoding),
    };
    let (w, h, step) = (image.width, image.height, image.step as usize);
    let row = w as usize * format.bytes_per_pixel();
    let bytes = step.checked_mul(h as usize).ok_or(Refusal::Geometry)?;
    if w == 0 || h == 0 || w > max_dimension || h > max_dimension || step < row || bytes > max_bytes {
        return Err(Refusal::Geometry);
    }
    let data = image.data.get(..bytes).ok_or(Refusal::Geometry)?;
    Ok(Pixels { format, width: w, height: h, stride: image.step, data: data.into() })
}

/// Decodes a JPEG `CompressedImage` (`format` "jpeg", or image_transport's
/// "rgb8; jpeg compressed bgr8") to rgb8, refusing images past the limits before decoding.
pub fn jpeg_pixels(
    format: &str,
    data: &[u8],
    max_dimension: u32,
    max_bytes: usize,
) -> Result<Pixels<'static>, Refusal> {
    if !format.contains("jpeg") && !format.contains("jpg") {
        return Err(Refusal::Compressed);
    }
    let mut reader = image::ImageReader::with_format(std::io::Cursor::new(data), image::ImageFormat::Jpeg);
    let mut limits = image::Limits::default();
    limits.max_image_width = Some(max_dimension);
    limits.max_image_height = Some(max_dimension);
    limits.max_alloc = Some(max_bytes as u64);
    reader.limits(limits);
    let rgb = reader.decode().map_err(|_| Refusal::Compressed)?.into_rgb8();
    let (width, height) = rgb.dimensions();
    Ok(Pixels { format: PixelFormat::Rgb8, width, height, stride: width * 3, data: rgb.into_raw().into() })
}

/// How far a `CameraInfo` may differ from the daemon's intrinsics: half a pixel in focal
/// length and principal point, 10⁻⁴ in each distortion coefficient.
const PIXEL_TOLERANCE: f64 = 0.5;
const DISTORTION_TOLERANCE: f64 = 1e-4;

/// Where `info` disagrees with `camera` (the daemon's `[camera]`), in words; `None` when it
/// agrees.
pub fn intrinsics_mismatch(info: &CameraInfo, camera: &RawCamera) -> Option<String> {
    if (info.width, info.height) != (camera.width, camera.height) {
        return Some(format!(
            "CameraInfo is {}x{}, the daemon's [camera] {}x{}",
            info.width, info.height, camera.width, camera.height
        ));
    }
    let k = info.k;
    let pairs = [("fx", k[0], camera.fx), ("fy", k[4], camera.fy), ("cx", k[2], camera.cx), ("cy", k[5], camera.cy)];
    if let Some((name, got, want)) = pairs.into_iter().find(|(_, got, want)| (got - want).abs() > PIXEL_TOLERANCE) {
        return Some(format!("CameraInfo {name} = {got}, the daemon's [camera] {name} = {want}"));
    }
    let model_ok = matches!(info.distortion_model.as_str(), "plumb_bob" | "rational_polynomial" | "");
    let d = |i: usize| info.d.get(i).copied().unwrap_or(0.0);
    // The daemon's order is OpenCV's [k1, k2, p1, p2, k3], which plumb_bob's `d` also is;
    // coefficients past the fifth must be zero.
    let extra = info.d.iter().skip(5).any(|v| v.abs() > DISTORTION_TOLERANCE);
    let off = (0..5).any(|i| (d(i) - camera.distortion[i]).abs() > DISTORTION_TOLERANCE);
    if !model_ok || extra || off {
        return Some(format!(
            "CameraInfo distortion {} {:?}, the daemon's [camera] distortion {:?}",
            info.distortion_model, info.d, camera.distortion
        ));
    }
    None
}

#[cfg(test)]
mod tests {
    use terraspec_core::config::Config;

    use super::super::messages::{encode, Image};
    use super::*;

    #[test]
    fn raw_images_pass_with_their_stride_and_bad_ones_name_why() {
        let bytes = encode::image(1, "cam", 2, 2, "bgr8", &[0; 16]); // step 8: 2 padding bytes a row
        let image = Image::decode(&bytes).unwrap();
        let px = raw_pixels(&image, 8192, 1 << 20).unwrap();
        assert_eq!((px.format, px.stride, px.data.len()), (PixelFormat::Bgr8, 8, 16));
        let mono_bytes = encode::image(1, "cam", 2, 2, "mono8", &[0; 4]);
        let mono = Image::decode(&mono_bytes).unwrap();
        assert_eq!(raw_pixels(&mono, 8192, 1 << 20), Err(Refusal::Encoding));
        let short = Image { data: &[0; 5], ..image.clone() };
        assert_eq!(raw_pixels(&short, 8192, 1 << 20), Err(Refusal::Geometry));
        let narrow = Image { step: 5, ..image.clone() };
        assert_eq!(raw_pixels(&narrow, 8192, 1 << 20), Err(Refusal::Geometry));
        assert_eq!(raw_pixels(&image, 1, 1 << 20), Err(Refusal::Geometry));
        assert_eq!(raw_pixels(&image, 8192, 15), Err(Refusal::Geometry));
    }

    #[test]
    fn jpegs_decode_within_limits_and_anything_else_is_refused() {
        let mut jpeg = Vec::new();
        image::RgbImage::from_pixel(16, 8, image::Rgb([200, 100, 50]))
            .write_to(&mut std::io::Cursor::new(&mut jpeg), image::ImageFormat::Jpeg)
            .unwrap();
        let px = jpeg_pixels("rgb8; jpeg compressed bgr8", &jpeg, 8192, 1 << 20).unwrap();
        assert_eq!((px.width, px.height, px.stride), (16, 8, 48));
        assert!((i32::from(px.data[0]) - 200).abs() < 8, "{}", px.data[0]);
        assert_eq!(jpeg_pixels("png", &jpeg, 8192, 1 << 20), Err(Refusal::Compressed));
        assert_eq!(jpeg_pixels("jpeg", &jpeg[..20], 8192, 1 << 20), Err(Refusal::Compressed));
        assert_eq!(jpeg_pixels("jpeg", &jpeg, 8, 1 << 20), Err(Refusal::Compressed), "wider than allowed");
    }

    #[test]
    fn camera_info_is_checked_against_the_daemons_intrinsics() {
        let camera = Config::default_config().camera;
        let k = [camera.fx, 0.0, camera.cx, 0.0, camera.fy, camera.cy, 0.0, 0.0, 1.0];
        let info = CameraInfo {
            width: camera.width,
            height: camera.height,
            distortion_model: "plumb_bob".into(),
            d: camera.distortion.to_vec(),
            k,
        };
        assert_eq!(intrinsics_mismatch(&info, &camera), None);
        let mut off = info.clone();
        off.k[0] += 2.0;
        assert!(intrinsics_mismatch(&off, &camera).unwrap().contains("fx"));
        let mut size = info.clone();
        size.width /= 2;
        assert!(intrinsics_mismatch(&size, &camera).is_some());
        let mut fisheye = info.clone();
        fisheye.distortion_model = "equidistant".into();
        assert!(intrinsics_mismatch(&fisheye, &camera).is_some());
    }
}
