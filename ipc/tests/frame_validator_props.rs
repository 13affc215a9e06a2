//! Property test of the frame-header validator: any header over any payload length is
//! either rejected with a reason or accepted with a geometry that is safe to index.

use proptest::prelude::*;
use terraspec_ipc::frame::{CameraMetadata, FrameHeader, FrameLimits, PixelFormat, Pose};

const LIMITS: FrameLimits = FrameLimits { max_dimension: 8192, max_bytes: 64 << 20, max_pose_abs_m: 1e6 };

fn any_pose() -> impl Strategy<Value = Pose> {
    let f = prop_oneof![any::<f64>(), -10.0..10.0f64, Just(f64::NAN), Just(f64::INFINITY)];
    (f.clone(), f.clone(), f.clone(), f.clone(), f.clone(), f.clone(), f).prop_map(|(x, y, z, qx, qy, qz, qw)| Pose {
        x,
        y,
        z,
        qx,
        qy,
        qz,
        qw,
    })
}

fn any_meta() -> impl Strategy<Value = CameraMetadata> {
    let f = prop_oneof![any::<f32>(), 0.0..20.0f32, Just(f32::NAN), Just(f32::INFINITY), Just(-1.0f32)];
    (prop_oneof![0u32..16, any::<u32>()], f.clone(), f.clone(), f.clone(), [f.clone(), f.clone(), f]).prop_map(
        |(valid, exposure_s, analog_gain, digital_gain, wb_gains)| CameraMetadata {
            valid,
            exposure_s,
            analog_gain,
            digital_gain,
            wb_gains,
            reserved: 0,
        },
    )
}

fn any_header() -> impl Strategy<Value = FrameHeader> {
    let small = prop_oneof![0u32..5000, any::<u32>()];
    (
        prop_oneof![Just(terraspec_ipc::IPC_VERSION), any::<u32>()],
        prop_oneof![1u32..=4, any::<u32>()],
        any::<u64>(),
        small.clone(),
        small.clone(),
        prop_oneof![0u32..20_000, any::<u32>()],
        0u32..3,
        any_pose(),
        any_meta(),
    )
        .prop_map(
            |(version, pixel_format, stamp_ns, width, height, stride, camera_pose_valid, camera_pose, meta)| {
                FrameHeader {
                    version,
                    pixel_format,
                    sequence: 1,
                    stamp_ns,
                    width,
                    height,
                    stride,
                    camera_pose_valid,
                    camera_pose,
                    meta,
                }
            },
        )
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 100_000, failure_persistence: None, ..ProptestConfig::default() })]

    #[test]
    fn accepted_geometry_is_safe_and_rejections_have_a_reason(header in any_header(), payload in prop_oneof![0usize..(64 << 20), any::<usize>()]) {
        match header.validate(payload, &LIMITS) {
            Ok(g) => {
                let bpp = PixelFormat::from_wire(header.pixel_format).unwrap().bytes_per_pixel();
                prop_assert!(g.width > 0 && g.height > 0);
                prop_assert!(g.stride >= g.width * bpp);
                let last = (g.height - 1) * g.stride + g.width * bpp;
                prop_assert!(last <= payload && last <= LIMITS.max_bytes);
                prop_assert!(header.camera_pose_valid == 0 || header.camera_pose.is_valid());
                let m = header.meta;
                prop_assert!(m.valid & 1 == 0 || (m.exposure_s > 0.0 && m.exposure_s <= CameraMetadata::MAX_EXPOSURE_S));
                prop_assert!(m.valid & 8 == 0 || m.wb_gains.iter().all(|g| *g > 0.0 && g.is_finite()));
            }
            Err(reason) => prop_assert!(!reason.name().is_empty()),
        }
    }
}
