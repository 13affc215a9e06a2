//! Typed CDR codecs of the ROS 2 messages terraspec speaks, field for field as in
//! `fleet/msg/` (the unit tests decode what these write with a decoder driven by those
//! definitions, and the Python tier with `rosbags`). Decoders borrow byte payloads from the
//! message and check every length first (`super::cdr`).

use terraspec_ipc::frame::Pose;

use super::cdr::{CdrError, CdrReader, CdrWriter};

/// Why a decoded message is refused beyond its CDR.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
pub enum MessageError {
    /// Its CDR.
    #[error("cdr: {0}")]
    Cdr(#[from] CdrError),
    /// A stamp before 1970 or with nanoseconds ≥ 10⁹.
    #[error("an invalid stamp")]
    Stamp,
}

/// `std_msgs/Header`.
#[derive(Debug, Clone, PartialEq)]
pub struct Header<'a> {
    /// `stamp` (ns since the Unix epoch).
    pub stamp_ns: u64,
    /// `frame_id`.
    pub frame_id: &'a str,
}

/// Writes a `std_msgs/Header`.
pub fn write_header(w: &mut CdrWriter, stamp_ns: u64, frame_id: &str) {
    let sec = i32::try_from(stamp_ns / 1_000_000_000).unwrap_or(i32::MAX);
    w.i32(sec);
    w.u32((stamp_ns % 1_000_000_000) as u32);
    w.string(frame_id);
}

/// Writes a `builtin_interfaces/Time`.
pub fn write_time(w: &mut CdrWriter, stamp_ns: u64) {
    w.i32(i32::try_from(stamp_ns / 1_000_000_000).unwrap_or(i32::MAX));
    w.u32((stamp_ns % 1_000_000_000) as u32);
}

fn read_header<'a>(r: &mut CdrReader<'a>) -> Result<Header<'a>, MessageError> {
    let sec = r.i32()?;
    let nanosec = r.u32()?;
    if sec < 0 || nanosec >= 1_000_000_000 {
        return Err(MessageError::Stamp);
    }
    let frame_id = r.string()?;
    Ok(Header { stamp_ns: sec as u64 * 1_000_000_000 + u64::from(nanosec), frame_id })
}

/// Writes a `geometry_msgs/Pose` (also a `Transform`: the same seven float64s).
pub fn write_pose(w: &mut CdrWriter, p: &Pose) {
    w.f64_array(&[p.x, p.y, p.z, p.qx, p.qy, p.qz, p.qw]);
}

fn read_pose(r: &mut CdrReader<'_>) -> Result<Pose, MessageError> {
    let [x, y, z, qx, qy, qz, qw] = r.f64_array::<7>()?;
    Ok(Pose { x, y, z, qx, qy, qz, qw })
}

/// `sensor_msgs/Image`.
#[derive(Debug, Clone, PartialEq)]
pub struct Image<'a> {
    /// `header`.
    pub header: Header<'a>,
    /// `height` (rows).
    pub height: u32,
    /// `width` (columns).
    pub width: u32,
    /// `encoding` (`rgb8`, `bgr8`, …).
    pub encoding: &'a str,
    /// `is_bigendian`.
    pub is_bigendian: u8,
    /// `step` (bytes per row).
    pub step: u32,
    /// `data`.
    pub data: &'a [u8],
}

impl<'a> Image<'a> {
    /// Decodes one message.
    pub fn decode(bytes: &'a [u8]) -> Result<Image<'a>, MessageError> {
        let mut r = CdrReader::new(bytes)?;
        let image = Image {
            header: read_header(&mut r)?,
            height: r.u32()?,
            width: r.u32()?,
            encoding: r.string()?,
            is_bigendian: r.u8()?,
            step: r.u32()?,
            data: r.bytes()?,
        };
        r.finish()?;
        Ok(image)
    }
}

/// `sensor_msgs/CompressedImage`.
#[derive(Debug, Clone, PartialEq)]
pub struct CompressedImage<'a> {
    /// `header`.
    pub header: Header<'a>,
    /// `format` (`jpeg`, `png`, or `rgb8; jpeg compressed bgr8` as image_transport writes).
    pub format: &'a str,
    /// `data`.
    pub data: &'a [u8],
}

impl<'a> CompressedImage<'a> {
    /// Decodes one message.
    pub fn decode(bytes: &'a [u8]) -> Result<CompressedImage<'a>, MessageError> {
        let mut r = CdrReader::new(bytes)?;
        let image = CompressedImage { header: read_header(&mut r)?, format: r.string()?, data: r.bytes()? };
        r.finish()?;
        Ok(image)
    }
}

/// `sensor_msgs/CameraInfo`, the fields terraspec checks (the rest are read and dropped).
#[derive(Debug, Clone, PartialEq)]
pub struct CameraInfo {
    /// `height`.
    pub height: u32,
    /// `width`.
    pub width: u32,
    /// `distortion_model` (`plumb_bob`, `rational_polynomial`, …).
    pub distortion_model: String,
    /// `d`.
    pub d: Vec<f64>,
    /// `k`, the row-major 3×3 intrinsic matrix.
    pub k: [f64; 9],
}

impl CameraInfo {
    /// Decodes one message.
    pub fn decode(bytes: &[u8]) -> Result<CameraInfo, MessageError> {
        let mut r = CdrReader::new(bytes)?;
        read_header(&mut r)?;
        let (height, width) = (r.u32()?, r.u32()?);
        let distortion_model = r.string()?.to_string();
        let d = r.f64_seq()?;
        let k = r.f64_array::<9>()?;
        r.f64_array::<9>()?; // r
        r.f64_array::<12>()?; // p
        for _ in 0..2 + 4 {
            r.u32()?; // binning_x, binning_y, roi offsets and size
        }
        r.u8()?; // roi.do_rectify
        r.finish()?;
        Ok(CameraInfo { height, width, distortion_model, d, k })
    }
}

/// One `geometry_msgs/TransformStamped`.
#[derive(Debug, Clone, PartialEq)]
pub struct TransformStamped<'a> {
    /// `header` (its `frame_id` is the parent).
    pub header: Header<'a>,
    /// `child_frame_id`.
    pub child: &'a str,
    /// `transform`: the child's pose in the parent.
    pub transform: Pose,
}

/// Decodes a `tf2_msgs/TFMessage`, at most `max` transforms.
pub fn decode_tf(bytes: &[u8], max: usize) -> Result<Vec<TransformStamped<'_>>, MessageError> {
    let mut r = CdrReader::new(bytes)?;
    // Header (8 + 4 + 1) + child (4 + 1) + 7 float64s: at least 74 bytes each.
    let n = r.count(74)?;
    if n > max {
        return Err(CdrError::Length.into());
    }
    let mut out = Vec::with_capacity(n);
    for _ in 0..n {
        out.push(TransformStamped { header: read_header(&mut r)?, child: r.string()?, transform: read_pose(&mut r)? });
    }
    r.finish()?;
    Ok(out)
}

/// `nav_msgs/Odometry`, its pose part.
#[derive(Debug, Clone, PartialEq)]
pub struct Odometry<'a> {
    /// `header` (its `frame_id` is the frame of the pose).
    pub header: Header<'a>,
    /// `child_frame_id` (the body whose pose it is).
    pub child: &'a str,
    /// `pose.pose`.
    pub pose: Pose,
}

impl<'a> Odometry<'a> {
    /// Decodes one message.
    pub fn decode(bytes: &'a [u8]) -> Result<Odometry<'a>, MessageError> {
        let mut r = CdrReader::new(bytes)?;
        let header = read_header(&mut r)?;
        let child = r.string()?;
        let pose = read_pose(&mut r)?;
        r.f64_array::<36>()?; // pose.covariance
        r.f64_array::<6>()?; // twist.twist
        r.f64_array::<36>()?; // twist.covariance
        r.finish()?;
        Ok(Odometry { header, child, pose })
    }
}

/// Encoders of the inbound messages, as a camera driver or a localiser sends them, for the
/// tests.
#[cfg(test)]
pub mod encode {
    use super::*;

    /// A `sensor_msgs/Image`.
    pub fn image(stamp_ns: u64, frame: &str, width: u32, height: u32, encoding: &str, data: &[u8]) -> Vec<u8> {
        let mut w = CdrWriter::with_capacity(data.len() + 64);
        write_header(&mut w, stamp_ns, frame);
        w.u32(height);
        w.u32(width);
        w.string(encoding);
        w.u8(0);
        w.u32((data.len() as u32).checked_div(height).unwrap_or(0));
        w.bytes(data);
        w.finish()
    }

    /// A `sensor_msgs/CompressedImage`.
    pub fn compressed(stamp_ns: u64, frame: &str, format: &str, data: &[u8]) -> Vec<u8> {
        let mut w = CdrWriter::default();
        write_header(&mut w, stamp_ns, frame);
        w.string(format);
        w.bytes(data);
        w.finish()
    }

    /// A `sensor_msgs/CameraInfo` of a pinhole camera with plumb-bob distortion `d`.
    pub fn camera_info(width: u32, height: u32, k: [f64; 9], d: &[f64]) -> Vec<u8> {
        let mut w = CdrWriter::default();
        write_header(&mut w, 1, "camera");
        w.u32(height);
        w.u32(width);
        w.string("plumb_bob");
        w.count(d.len());
        w.f64_array(d);
        w.f64_array(&k);
        w.f64_array(&[1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0]);
        w.f64_array(&[k[0], 0.0, k[2], 0.0, 0.0, k[4], k[5], 0.0, 0.0, 0.0, 1.0, 0.0]);
        for _ in 0..6 {
            w.u32(0);
        }
        w.u8(0);
        w.finish()
    }

    /// A `tf2_msgs/TFMessage` of (parent, child, stamp, pose) transforms.
    pub fn tf(transforms: &[(&str, &str, u64, Pose)]) -> Vec<u8> {
        let mut w = CdrWriter::default();
        w.count(transforms.len());
        for (parent, child, stamp, pose) in transforms {
            write_header(&mut w, *stamp, parent);
            w.string(child);
            write_pose(&mut w, pose);
        }
        w.finish()
    }

    /// A `nav_msgs/Odometry`.
    pub fn odometry(stamp_ns: u64, frame: &str, child: &str, pose: &Pose) -> Vec<u8> {
        let mut w = CdrWriter::default();
        write_header(&mut w, stamp_ns, frame);
        w.string(child);
        write_pose(&mut w, pose);
        w.f64_array(&[0.0; 36 + 6 + 36]);
        w.finish()
    }
}

#[cfg(test)]
mod tests {
    use super::super::dynamic::{decode, Value};
    use super::*;

    fn pose() -> Pose {
        Pose { x: 1.0, y: -2.0, z: 0.5, qx: 0.0, qy: 0.0, qz: 0.6, qw: 0.8 }
    }

    #[test]
    fn inbound_codecs_agree_with_the_definitions() {
        let bytes = encode::image(1_700_000_000_123_456_789, "cam", 2, 1, "rgb8", &[1, 2, 3, 4, 5, 6]);
        let image = Image::decode(&bytes).unwrap();
        assert_eq!((image.width, image.height, image.step, image.encoding), (2, 1, 6, "rgb8"));
        assert_eq!(image.header.stamp_ns, 1_700_000_000_123_456_789);
        let v = decode("sensor_msgs/msg/Image", &bytes).unwrap();
        assert_eq!(v.get("encoding"), Some(&Value::Str("rgb8".into())));
        assert_eq!(v.get("header").and_then(|h| h.get("frame_id")), Some(&Value::Str("cam".into())));

        let k = [480.0, 0.0, 320.0, 0.0, 481.0, 240.0, 0.0, 0.0, 1.0];
        let bytes = encode::camera_info(640, 480, k, &[0.1, 0.0, 0.0, 0.0, 0.0]);
        let info = CameraInfo::decode(&bytes).unwrap();
        assert_eq!((info.width, info.height, info.k, info.d.len()), (640, 480, k, 5));
        decode("sensor_msgs/msg/CameraInfo", &bytes).unwrap();

        let bytes = encode::tf(&[("map", "base_link", 5, pose()), ("base_link", "camera", 0, pose())]);
        let tf = decode_tf(&bytes, 16).unwrap();
        assert_eq!((tf[0].header.frame_id, tf[0].child, tf[0].transform), ("map", "base_link", pose()));
        assert_eq!(tf[1].child, "camera");
        assert!(decode_tf(&bytes, 1).is_err(), "more transforms than allowed");
        decode("tf2_msgs/msg/TFMessage", &bytes).unwrap();

        let bytes = encode::odometry(9, "map", "base_link", &pose());
        let odom = Odometry::decode(&bytes).unwrap();
        assert_eq!((odom.header.frame_id, odom.child, odom.pose), ("map", "base_link", pose()));
        decode("nav_msgs/msg/Odometry", &bytes).unwrap();

        let bytes = encode::compressed(3, "cam", "jpeg", &[0xff, 0xd8]);
        assert_eq!(CompressedImage::decode(&bytes).unwrap().data, &[0xff, 0xd8]);
        decode("sensor_msgs/msg/CompressedImage", &bytes).unwrap();
    }

    #[test]
    fn every_truncation_of_a_message_is_refused() {
        let bytes = encode::odometry(9, "map", "base_link", &pose());
        for len in 0..bytes.len() {
            assert!(Odometry::decode(&bytes[..len]).is_err(), "{len} bytes");
        }
        let mut negative = encode::odometry(9, "map", "base_link", &pose());
        negative[4..8].copy_from_slice(&(-1i32).to_le_bytes());
        assert_eq!(Odometry::decode(&negative).unwrap_err(), MessageError::Stamp);
    }
}
