//! Patch warping: ns per 48 × 48 patch cut from a 640 × 480 RGB frame.
//!
//! The cells are the ones the default camera (config defaults: 640 × 480, 1 m high, pitched
//! 0.6 rad down) sees of a 0.25 m grid, as the daemon's projector accepts them. Near cells
//! cover more pixels than the patch and are supersampled (up to 3 × 3 bilinear taps per
//! patch pixel); far cells are a single tap. `mixed` cycles through every visible cell,
//! which is what a frame costs per patch on average.
//!
//! The `*_levelled` cases warp as the daemon does: cells wider than the patch from the
//! frame's half-resolution level ([`HalfScale`]), built once per frame (`level_build`).
//!
//! The plain cases run once per kernel the CPU has (`mixed/portable`, `mixed/avx2`,
//! `mixed/avx512`), side by side; the levelled ones with the widest.
//!
//! Run: `cargo bench -p terraspecd --bench warp`.

use std::hint::black_box;
use std::time::Duration;

use criterion::{criterion_main, Criterion, Throughput};
use terraspec_core::config::raw::{RawCamera, RawProjection};
use terraspec_core::geometry::{mount_transform, Camera, FlatGround, Rigid};
use terraspec_ipc::frame::{FrameGeometry, PixelFormat, Pose};
use terraspec_map::window::Window;
use terraspecd::patches::half_scale::HalfScale;
use terraspecd::patches::patch::{warp_patch_with, WarpKernel};
use terraspecd::patches::projection::{quad_area, Candidate, Projector};

/// Patch side of the shipped model (px).
const PATCH: usize = 48;

/// A frame of deterministic noise (the warp's cost does not depend on the pixels).
fn frame(width: usize, height: usize) -> (Vec<u8>, FrameGeometry) {
    let mut state = 0x9e37_79b9_7f4a_7c15u64;
    let pixels = (0..width * height * 3)
        .map(|_| {
            state ^= state << 13;
            state ^= state >> 7;
            state ^= state << 17;
            (state >> 32) as u8
        })
        .collect();
    (pixels, FrameGeometry { width, height, stride: width * 3, format: PixelFormat::Rgb8 })
}

/// Every cell the default camera sees, nearest first.
fn visible_cells() -> Vec<Candidate> {
    let raw = RawCamera::default();
    let camera = Camera::from_config(&raw);
    let cam_in_map = Rigid::from_pose(&Pose::planar(0.0, 0.0, 0.0)).compose(&mount_transform(&raw));
    let projector = Projector::new(camera, RawProjection::default(), PATCH);
    let mut window = Window::new(0.25, 160, 160, (0, 0));
    let origin = window.centred_origin(0.0, 0.0);
    window.move_to(origin, |_| {});
    let mut cells = Vec::new();
    projector.visible_cells(&cam_in_map, &window, &FlatGround::ZERO, &mut cells);
    cells.sort_by(|a, b| quad_area(&b.quad).total_cmp(&quad_area(&a.quad)));
    cells
}

fn warp(c: &mut Criterion) {
    let raw = RawCamera::default();
    let (pixels, geometry) = frame(raw.width as usize, raw.height as usize);
    let cells = visible_cells();
    assert!(!cells.is_empty(), "the default camera sees no cell");
    let mut out = vec![0u8; PATCH * PATCH * 3];
    let mut group = c.benchmark_group("warp_patch_48x48_from_640x480");
    group.throughput(Throughput::Elements(1));
    group.sample_size(50).measurement_time(Duration::from_secs(3)).warm_up_time(Duration::from_secs(1));
    let cases = [("nearest", &cells[..1]), ("farthest", &cells[cells.len() - 1..]), ("mixed", &cells[..])];
    for kernel in WarpKernel::available() {
        for (name, set) in cases {
            let mut i = 0;
            group.bench_function(format!("{name}/{}", kernel.name()), |b| {
                b.iter(|| {
                    let cell = &set[i % set.len()];
                    i += 1;
                    warp_patch_with(kernel, black_box(&pixels), &geometry, &cell.quad, [PATCH, PATCH], &mut out);
                    black_box(&out);
                });
            });
        }
    }
    let mut half = HalfScale::default();
    for (name, set) in [("nearest_levelled", &cells[..1]), ("mixed_levelled", &cells[..])] {
        let mut i = 0;
        group.bench_function(name, |b| {
            b.iter(|| {
                let cell = &set[i % set.len()];
                i += 1;
                half.warp((1, 1), black_box(&pixels), &geometry, &cell.quad, [PATCH, PATCH], &mut out);
                black_box(&out);
            });
        });
    }
    let mut frame_key = 0;
    let nearest = cells[0].quad;
    group.bench_function("level_build", |b| {
        b.iter(|| {
            frame_key += 1;
            half.warp((frame_key, 0), black_box(&pixels), &geometry, &nearest, [PATCH, PATCH], &mut out);
            black_box(&out);
        });
    });
    group.finish();
}

/// The bench entry point (criterion's macro writes it; private, so it needs no docs).
mod entry {
    criterion::criterion_group!(benches, super::warp);
}
criterion_main!(entry::benches);
