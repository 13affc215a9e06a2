//! Camera frames and base poses: what flows into the daemon.
//!
//! A frame is an iceoryx2 `[u8]` slice of pixels with a [`FrameHeader`] user header. The
//! daemon trusts nothing in it: [`FrameHeader::validate`] checks every field against the
//! payload length and the configured limits before a pixel is read.

use iceoryx2::prelude::ZeroCopySend;

crate::wire_enum! {
    /// Pixel layouts a camera may publish.
    pub enum PixelFormat {
        /// 3 bytes per pixel, red first.
        Rgb8 = 1 => "rgb8",
        /// 3 bytes per pixel, blue first.
        Bgr8 = 2 => "bgr8",
        /// 4 bytes per pixel, red first, alpha last.
        Rgba8 = 3 => "rgba8",
        /// 4 bytes per pixel, blue first, alpha last.
        Bgra8 = 4 => "bgra8",
    }
}

impl PixelFormat {
    /// Bytes per pixel.
    pub fn bytes_per_pixel(self) -> usize {
        match self {
            Self::Rgb8 | Self::Bgr8 => 3,
            Self::Rgba8 | Self::Bgra8 => 4,
        }
    }

    /// Byte offsets of red, green and blue inside one pixel.
    pub fn rgb_offsets(self) -> [usize; 3] {
        match self {
            Self::Rgb8 | Self::Rgba8 => [0, 1, 2],
            Self::Bgr8 | Self::Bgra8 => [2, 1, 0],
        }
    }
}

/// A rigid pose in the map frame: position in metres and a unit quaternion (x, y, z, w).
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[type_name("TerraspecPoseV3")]
pub struct Pose {
    /// Position x (m).
    pub x: f64,
    /// Position y (m).
    pub y: f64,
    /// Position z (m).
    pub z: f64,
    /// Quaternion x.
    pub qx: f64,
    /// Quaternion y.
    pub qy: f64,
    /// Quaternion z.
    pub qz: f64,
    /// Quaternion w.
    pub qw: f64,
}

impl Default for Pose {
    fn default() -> Self {
        Self::IDENTITY
    }
}

impl Pose {
    /// The identity pose.
    pub const IDENTITY: Pose = Pose { x: 0.0, y: 0.0, z: 0.0, qx: 0.0, qy: 0.0, qz: 0.0, qw: 1.0 };

    /// A planar pose at (x, y) with heading `yaw` (rad, about +z).
    pub fn planar(x: f64, y: f64, yaw: f64) -> Self {
        let (s, c) = (yaw * 0.5).sin_cos();
        Pose { x, y, z: 0.0, qx: 0.0, qy: 0.0, qz: s, qw: c }
    }

    /// True when every field is finite and the quaternion has unit length (within 1e-3).
    pub fn is_valid(&self) -> bool {
        let all = [self.x, self.y, self.z, self.qx, self.qy, self.qz, self.qw];
        let norm = (self.qx * self.qx + self.qy * self.qy + self.qz * self.qz + self.qw * self.qw).sqrt();
        all.iter().all(|v| v.is_finite()) && (norm - 1.0).abs() < 1e-3
    }

    /// True when every coordinate lies within `max_abs_m` of the map origin. A localiser
    /// that sends `-DBL_MAX` for "unknown" must not move the map window to the edge of `i64`.
    pub fn within(&self, max_abs_m: f64) -> bool {
        [self.x, self.y, self.z].iter().all(|v| v.abs() <= max_abs_m)
    }

    /// Heading about +z (rad).
    pub fn yaw(&self) -> f64 {
        let siny = 2.0 * (self.qw * self.qz + self.qx * self.qy);
        let cosy = 1.0 - 2.0 * (self.qy * self.qy + self.qz * self.qz);
        siny.atan2(cosy)
    }
}

/// The robot base pose at one instant, published on `<prefix>/pose`.
#[repr(C)]
#[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend)]
#[type_name("TerraspecPoseStampedV3")]
pub struct PoseStamped {
    /// [`crate::IPC_VERSION`] of the writer.
    pub version: u32,
    /// The writer's count of poses it sent, from 1 (0: not numbered). terraspec's
    /// [`crate::ports::Writer`] fills it in; the daemon counts a gap in one writer's count
    /// as poses lost before it read them (`pose_rejected_overwritten`).
    pub sequence: u32,
    /// Time of the pose (ns, same clock as frame stamps).
    pub stamp_ns: u64,
    /// Base pose in the map frame.
    pub pose: Pose,
}

/// User header of one camera frame on `<prefix>/camera/<name>/frames`.
#[repr(C)]
#[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend)]
#[type_name("TerraspecFrameHeaderV3")]
pub struct FrameHeader {
    /// [`crate::IPC_VERSION`] of the writer.
    pub version: u32,
    /// [`PixelFormat`] wire value.
    pub pixel_format: u32,
    /// Publisher's frame counter; gaps are counted by the daemon.
    pub sequence: u64,
    /// Capture time (ns).
    pub stamp_ns: u64,
    /// Image width (px).
    pub width: u32,
    /// Image height (px).
    pub height: u32,
    /// Bytes from one row to the next (≥ width × bytes per pixel).
    pub stride: u32,
    /// 1 when [`Self::camera_pose`] holds the camera's pose, 0 to use the pose service.
    pub camera_pose_valid: u32,
    /// Camera (optical frame: x right, y down, z forward) pose in the map frame.
    pub camera_pose: Pose,
    /// What the camera reports about its exposure; [`CameraMetadata::NONE`] when it reports
    /// nothing.
    pub meta: CameraMetadata,
}

/// Bits of [`CameraMetadata::valid`]: which of its fields the camera filled.
pub mod meta_flags {
    /// [`super::CameraMetadata::exposure_s`] holds the exposure time.
    pub const EXPOSURE: u32 = 1;
    /// [`super::CameraMetadata::analog_gain`] holds the sensor's analog gain.
    pub const ANALOG_GAIN: u32 = 2;
    /// [`super::CameraMetadata::digital_gain`] holds the ISP's digital gain.
    pub const DIGITAL_GAIN: u32 = 4;
    /// [`super::CameraMetadata::wb_gains`] hold the white-balance gains.
    pub const WHITE_BALANCE: u32 = 8;
    /// Every bit a writer may set.
    pub const ALL: u32 = EXPOSURE | ANALOG_GAIN | DIGITAL_GAIN | WHITE_BALANCE;
}

/// A frame's exposure as the camera reports it (the model's brightness context). A field
/// whose bit in `valid` is clear is ignored, whatever it holds.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[type_name("TerraspecCameraMetadataV3")]
pub struct CameraMetadata {
    /// [`meta_flags`] bits.
    pub valid: u32,
    /// Exposure time (s).
    pub exposure_s: f32,
    /// Analog (sensor) gain, 1 = base ISO.
    pub analog_gain: f32,
    /// Digital (ISP) gain, 1 = none.
    pub digital_gain: f32,
    /// White-balance gains applied to red, green and blue.
    pub wb_gains: [f32; 3],
    /// Reserved, zero.
    pub reserved: u32,
}

impl CameraMetadata {
    /// A camera that reports nothing.
    pub const NONE: CameraMetadata = CameraMetadata {
        valid: 0,
        exposure_s: 0.0,
        analog_gain: 1.0,
        digital_gain: 1.0,
        wb_gains: [1.0; 3],
        reserved: 0,
    };

    /// Longest exposure accepted (s).
    pub const MAX_EXPOSURE_S: f32 = 10.0;
    /// Largest gain (analog, digital or white-balance) accepted.
    pub const MAX_GAIN: f32 = 1.0e4;

    /// Exposure time × analog gain × digital gain (s × gain), a gain not marked valid
    /// counting as 1; `None` without an exposure time.
    pub fn exposure_product(&self) -> Option<f64> {
        if self.valid & meta_flags::EXPOSURE == 0 {
            return None;
        }
        let gain = |bit: u32, g: f32| if self.valid & bit != 0 { f64::from(g) } else { 1.0 };
        Some(
            f64::from(self.exposure_s)
                * gain(meta_flags::ANALOG_GAIN, self.analog_gain)
                * gain(meta_flags::DIGITAL_GAIN, self.digital_gain),
        )
    }

    /// True when every field marked valid holds a positive, finite, plausible value and no
    /// unknown bit is set.
    pub fn is_valid(&self) -> bool {
        let gain_ok = |g: f32| g.is_finite() && g > 0.0 && g <= Self::MAX_GAIN;
        let has = |bit: u32| self.valid & bit != 0;
        self.valid & !meta_flags::ALL == 0
            && (!has(meta_flags::EXPOSURE)
                || (self.exposure_s.is_finite() && self.exposure_s > 0.0 && self.exposure_s <= Self::MAX_EXPOSURE_S))
            && (!has(meta_flags::ANALOG_GAIN) || gain_ok(self.analog_gain))
            && (!has(meta_flags::DIGITAL_GAIN) || gain_ok(self.digital_gain))
            && (!has(meta_flags::WHITE_BALANCE) || self.wb_gains.iter().all(|&g| gain_ok(g)))
    }
}

impl Default for CameraMetadata {
    fn default() -> Self {
        Self::NONE
    }
}

/// Limits a frame must respect; they come from the daemon's config.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FrameLimits {
    /// Largest accepted width or height (px).
    pub max_dimension: u32,
    /// Largest accepted payload (bytes).
    pub max_bytes: usize,
    /// Largest accepted |x|, |y| or |z| of a pose (m).
    pub max_pose_abs_m: f64,
}

crate::wire_enum! {
    /// Why a frame was rejected. The discriminant indexes [`crate::stats::StatsSample::rejected`].
    pub enum FrameRejection {
        /// `version` is not [`crate::IPC_VERSION`].
        Version = 0 => "version",
        /// `pixel_format` is not a [`PixelFormat`].
        PixelFormat = 1 => "pixel_format",
        /// Width or height is zero or above the limit.
        Dimensions = 2 => "dimensions",
        /// Stride is smaller than one row of pixels.
        Stride = 3 => "stride",
        /// The header describes more bytes than the payload holds, or more than the limit.
        Size = 4 => "size",
        /// `camera_pose_valid` is set but the pose is not finite or not a unit quaternion.
        Pose = 5 => "pose",
        /// No base pose is known at the frame's stamp: none of the poses known is close
        /// enough, or the frame lies further past the newest pose than
        /// `intake.pose-max-gap-ms` and none arrived within `intake.pose-wait-ms`.
        NoPose = 6 => "no_pose",
        /// The stamp goes backwards or is zero.
        Stamp = 7 => "stamp",
        /// `camera_pose_valid` is set but the pose lies beyond `intake.max-pose-abs-m`.
        PoseRange = 8 => "pose_range",
        /// The stamp leads the host clock by more than `intake.max-stamp-lead-ms`.
        FutureStamp = 9 => "future_stamp",
        /// The frame is newer than the newest base pose by more than `intake.pose-max-lead-ms`
        /// and no bracketing pose arrived within `intake.pose-wait-ms`.
        PoseLead = 10 => "pose_lead",
        /// [`FrameHeader::meta`] sets an unknown bit or holds a value that is not positive,
        /// finite and plausible ([`CameraMetadata::is_valid`]).
        Metadata = 11 => "metadata",
        /// The frame's own camera pose moved implausibly since the poses accepted before it
        /// (`[intake]`'s speed, acceleration and angular-rate limits).
        Motion = 12 => "motion",
    }
}

crate::wire_enum! {
    /// Why a message on `<prefix>/pose` was rejected. The discriminant indexes
    /// [`crate::stats::StatsSample::pose_rejected`].
    pub enum PoseRejection {
        /// `version` is not [`crate::IPC_VERSION`].
        Version = 0 => "version",
        /// A coordinate is not finite or the quaternion is not unit length.
        Invalid = 1 => "invalid",
        /// A coordinate lies beyond `intake.max-pose-abs-m`.
        Range = 2 => "range",
        /// The stamp is zero, or not newer than the newest pose kept.
        Stamp = 3 => "stamp",
        /// The stamp leads the host clock by more than `intake.max-stamp-lead-ms`.
        FutureStamp = 4 => "future_stamp",
        /// The speed implied since the poses accepted before it is above
        /// `intake.max-speed-mps` (judged over `intake.motion-window-ms`).
        Speed = 5 => "speed",
        /// The implied acceleration is above `intake.max-acceleration-mps2`.
        Acceleration = 6 => "acceleration",
        /// The implied rotation rate is above `intake.max-angular-rate-dps`.
        AngularRate = 7 => "angular_rate",
        /// Older than the newest accepted pose by more than `intake.pose-max-gap-ms`, so no
        /// frame can use it (a stale or replayed pose).
        Stale = 8 => "stale",
        /// Reserved, never produced: the pose buffer takes poses in order only, so a pose
        /// before the span it holds is [`PoseRejection::Stale`] or [`PoseRejection::Stamp`].
        OutOfWindow = 9 => "out_of_window",
        /// Lost in shared memory before the daemon read it (the receive buffer overflowed
        /// while the daemon fell behind): the gap in a writer's [`PoseStamped::sequence`].
        Overwritten = 10 => "overwritten",
    }
}

impl PoseStamped {
    /// Checks version, values and range; the stamp's order and lead are the buffer's to judge.
    pub fn validate(&self, max_abs_m: f64) -> Result<(), PoseRejection> {
        if self.version != crate::IPC_VERSION {
            return Err(PoseRejection::Version);
        }
        if !self.pose.is_valid() {
            return Err(PoseRejection::Invalid);
        }
        if !self.pose.within(max_abs_m) {
            return Err(PoseRejection::Range);
        }
        if self.stamp_ns == 0 {
            return Err(PoseRejection::Stamp);
        }
        Ok(())
    }
}

/// A frame's geometry once its header has been validated.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct FrameGeometry {
    /// Width (px).
    pub width: usize,
    /// Height (px).
    pub height: usize,
    /// Row stride (bytes).
    pub stride: usize,
    /// Pixel layout.
    pub format: PixelFormat,
}

impl FrameHeader {
    /// Checks every field against the payload length and `limits`; on success the geometry
    /// is safe to index with: `(height - 1) * stride + width * bpp <= payload_len`.
    pub fn validate(&self, payload_len: usize, limits: &FrameLimits) -> Result<FrameGeometry, FrameRejection> {
        if self.version != crate::IPC_VERSION {
            return Err(FrameRejection::Version);
        }
        let format = PixelFormat::from_wire(self.pixel_format).ok_or(FrameRejection::PixelFormat)?;
        let (w, h) = (self.width, self.height);
        if w == 0 || h == 0 || w > limits.max_dimension || h > limits.max_dimension {
            return Err(FrameRejection::Dimensions);
        }
        let row = w as usize * format.bytes_per_pixel();
        let stride = self.stride as usize;
        if stride < row {
            return Err(FrameRejection::Stride);
        }
        let needed = (h as usize - 1).checked_mul(stride).and_then(|v| v.checked_add(row));
        match needed {
            Some(n) if n <= payload_len && n <= limits.max_bytes => {}
            _ => return Err(FrameRejection::Size),
        }
        if self.camera_pose_valid != 0 && !self.camera_pose.is_valid() {
            return Err(FrameRejection::Pose);
        }
        if self.camera_pose_valid != 0 && !self.camera_pose.within(limits.max_pose_abs_m) {
            return Err(FrameRejection::PoseRange);
        }
        if !self.meta.is_valid() {
            return Err(FrameRejection::Metadata);
        }
        if self.stamp_ns == 0 {
            return Err(FrameRejection::Stamp);
        }
        Ok(FrameGeometry { width: w as usize, height: h as usize, stride, format })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const LIMITS: FrameLimits = FrameLimits { max_dimension: 4096, max_bytes: 64 << 20, max_pose_abs_m: 1e6 };

    fn good() -> FrameHeader {
        FrameHeader {
            version: crate::IPC_VERSION,
            pixel_format: PixelFormat::Rgb8 as u32,
            sequence: 1,
            stamp_ns: 10,
            width: 4,
            height: 2,
            stride: 12,
            camera_pose_valid: 0,
            camera_pose: Pose::IDENTITY,
            meta: CameraMetadata::NONE,
        }
    }

    #[test]
    fn accepts_a_tight_frame_and_a_padded_last_row_is_optional() {
        assert!(good().validate(24, &LIMITS).is_ok());
        let padded = FrameHeader { stride: 16, ..good() };
        assert!(padded.validate(16 + 12, &LIMITS).is_ok());
        assert_eq!(padded.validate(16 + 11, &LIMITS), Err(FrameRejection::Size));
    }

    #[test]
    fn each_lie_is_named() {
        let cases = [
            (FrameHeader { version: 9, ..good() }, FrameRejection::Version),
            (FrameHeader { pixel_format: 77, ..good() }, FrameRejection::PixelFormat),
            (FrameHeader { width: 0, ..good() }, FrameRejection::Dimensions),
            (FrameHeader { height: 5000, ..good() }, FrameRejection::Dimensions),
            (FrameHeader { stride: 11, ..good() }, FrameRejection::Stride),
            (FrameHeader { height: 3, ..good() }, FrameRejection::Size),
            (FrameHeader { stamp_ns: 0, ..good() }, FrameRejection::Stamp),
            (
                FrameHeader { camera_pose_valid: 1, camera_pose: Pose { x: f64::NAN, ..Pose::IDENTITY }, ..good() },
                FrameRejection::Pose,
            ),
            (
                FrameHeader { camera_pose_valid: 1, camera_pose: Pose { x: -1e19, ..Pose::IDENTITY }, ..good() },
                FrameRejection::PoseRange,
            ),
            (
                FrameHeader { camera_pose_valid: 1, camera_pose: Pose { z: -f64::MAX, ..Pose::IDENTITY }, ..good() },
                FrameRejection::PoseRange,
            ),
            (
                FrameHeader { meta: CameraMetadata { valid: 16, ..CameraMetadata::NONE }, ..good() },
                FrameRejection::Metadata,
            ),
            (
                FrameHeader {
                    meta: CameraMetadata { valid: meta_flags::EXPOSURE, exposure_s: f32::NAN, ..CameraMetadata::NONE },
                    ..good()
                },
                FrameRejection::Metadata,
            ),
            (
                FrameHeader {
                    meta: CameraMetadata {
                        valid: meta_flags::WHITE_BALANCE,
                        wb_gains: [1.0, 0.0, 2.0],
                        ..CameraMetadata::NONE
                    },
                    ..good()
                },
                FrameRejection::Metadata,
            ),
        ];
        for (header, want) in cases {
            assert_eq!(header.validate(24, &LIMITS), Err(want), "{header:?}");
        }
    }

    #[test]
    fn metadata_fields_without_their_bit_are_ignored() {
        let meta = CameraMetadata {
            valid: meta_flags::EXPOSURE,
            exposure_s: 0.004,
            analog_gain: -3.0,
            ..CameraMetadata::NONE
        };
        assert!(FrameHeader { meta, ..good() }.validate(24, &LIMITS).is_ok());
    }

    #[test]
    fn huge_stride_does_not_overflow() {
        let h = FrameHeader { stride: u32::MAX, height: 4096, width: 4096, ..good() };
        assert_eq!(h.validate(usize::MAX, &LIMITS), Err(FrameRejection::Size));
    }

    #[test]
    fn pose_messages_are_judged_by_version_value_range_and_stamp() {
        let ok = PoseStamped { version: crate::IPC_VERSION, sequence: 0, stamp_ns: 5, pose: Pose::IDENTITY };
        assert_eq!(ok.validate(1e6), Ok(()));
        assert_eq!(PoseStamped { version: 0, ..ok }.validate(1e6), Err(PoseRejection::Version));
        assert_eq!(
            PoseStamped { pose: Pose { qw: 0.5, ..Pose::IDENTITY }, ..ok }.validate(1e6),
            Err(PoseRejection::Invalid)
        );
        assert_eq!(
            PoseStamped { pose: Pose { y: 1.5e6, ..Pose::IDENTITY }, ..ok }.validate(1e6),
            Err(PoseRejection::Range)
        );
        assert_eq!(PoseStamped { stamp_ns: 0, ..ok }.validate(1e6), Err(PoseRejection::Stamp));
    }

    #[test]
    fn planar_pose_yaw_round_trips() {
        let p = Pose::planar(1.0, 2.0, 0.7);
        assert!(p.is_valid());
        assert!((p.yaw() - 0.7).abs() < 1e-12);
    }
}
