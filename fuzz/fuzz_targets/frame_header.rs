//! Any 96 bytes as a frame header (camera metadata left unset) over any payload length: validation never panics, and an
//! accepted geometry fits the payload.
#![no_main]

use libfuzzer_sys::fuzz_target;
use terraspec_ipc::frame::{FrameHeader, FrameLimits, Pose};

fuzz_target!(|data: &[u8]| {
    if data.len() < 96 + 8 {
        return;
    }
    let u32_at = |i: usize| u32::from_le_bytes(data[i..i + 4].try_into().unwrap());
    let u64_at = |i: usize| u64::from_le_bytes(data[i..i + 8].try_into().unwrap());
    let f64_at = |i: usize| f64::from_bits(u64_at(i));
    let header = FrameHeader {
        version: u32_at(0),
        pixel_format: u32_at(4),
        sequence: u64_at(8),
        stamp_ns: u64_at(16),
        width: u32_at(24),
        height: u32_at(28),
        stride: u32_at(32),
        camera_pose_valid: u32_at(36),
        camera_pose: Pose {
            x: f64_at(40),
            y: f64_at(48),
            z: f64_at(56),
            qx: f64_at(64),
            qy: f64_at(72),
            qz: f64_at(80),
            qw: f64_at(88),
        },
        ..FrameHeader::default()
    };
    let payload = u64_at(96) as usize;
    let limits = FrameLimits { max_dimension: 8192, max_bytes: 64 << 20, max_pose_abs_m: 1e6 };
    if let Ok(g) = header.validate(payload, &limits) {
        let bpp = g.format.bytes_per_pixel();
        assert!((g.height - 1) * g.stride + g.width * bpp <= payload);
    }
});
