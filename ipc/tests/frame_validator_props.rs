//! Property test of the frame-header validator: any header over any payload length is
//! either rejected with a reason or accepted with a geometry that is safe to index.

use proptest::prelude::*;
use terraspec_ipc::frame::{FrameHeader, FrameLimits, PixelFormat, Pose};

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

fn any_header() -> impl Strategy<Value = FrameHeader> {
    let small = prop_oneof![0u32..5000, any::<u32>()];
    (
        prop_oneof![Just(1u32), any::<u32>()],
        prop_oneof![1u32..=4, any::<u32>()],
        any::<u64>(),
        small.clone(),
        small.clone(),
        prop_oneof![0u32..20_000, any::<u32>()],
        0u32..3,
        any_pose(),
    )
        .prop_map(|(version, pixel_format, stamp_ns, width, height, stride, camera_pose_valid, camera_pose)| {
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
            }
        })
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
            }
            Err(reason) => prop_assert!(!reason.name().is_empty()),
        }
    }
}
