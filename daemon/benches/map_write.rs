//! Writing the whole map into a publish sample: µs per 160 × 160 map (the default window).
//!
//! Every cell is observed once and the window has moved off its initial origin, so its
//! storage wraps around in both axes as it does on a driving robot. `cells` is the planner
//! view (one `Cell` per cell), `spectra` the 61 fused bands per cell; the publisher writes
//! both for every map.
//!
//! Run: `cargo bench -p terraspecd --bench map_write`.

use std::hint::black_box;
use std::mem::MaybeUninit;
use std::time::Duration;

use criterion::{criterion_main, Criterion};
use terraspec_core::config::raw::{RawFusion, RawMap};
use terraspec_ipc::map::Cell;
use terraspec_map::cell::{FusionParams, Observation};
use terraspec_map::novelty::Novelty;
use terraspec_map::terrain_map::TerrainMap;

const BANDS: usize = 61;
const CLASSES: usize = 8;

/// The default 160 × 160 map, fully observed, its window moved 37 × 23 cells.
fn observed_map(params: &FusionParams) -> TerrainMap {
    let mut map = TerrainMap::new(&RawMap::default(), BANDS);
    map.recentre(37.0 * 0.25, -23.0 * 0.25);
    let spectrum = vec![0.3; BANDS];
    let probs = vec![1.0 / CLASSES as f32; CLASSES];
    let novelty = Novelty::Prototypes(vec![vec![0.25; BANDS]; CLASSES]);
    let obs = Observation {
        stamp_ns: 1_000_000_000,
        quality: 0.8,
        spectrum: &spectrum,
        class_probs: &probs,
        condition_probs: &[],
        friction_mean: 0.6,
        friction_log_var: -5.0,
        embedding: &[],
    };
    let (ox, oy) = map.window().origin();
    for y in 0..map.window().height() as i64 {
        for x in 0..map.window().width() as i64 {
            map.fuse((ox + x, oy + y), &obs, params, &novelty, None);
        }
    }
    map.stamp_ns = obs.stamp_ns;
    map
}

fn map_write(c: &mut Criterion) {
    let params = FusionParams::from(&RawFusion::default());
    let map = observed_map(&params);
    let cells = map.window().len();
    let mut cell_buf = vec![MaybeUninit::<Cell>::uninit(); cells];
    let mut spectra_buf = vec![MaybeUninit::<f32>::uninit(); cells * BANDS];
    let mut group = c.benchmark_group("map_write_160x160");
    group.sample_size(50).measurement_time(Duration::from_secs(3)).warm_up_time(Duration::from_secs(1));
    group.bench_function("cells", |b| {
        b.iter(|| {
            map.write_cells(&mut cell_buf, 4_000_000_000, 4_000_000_000, &params);
            black_box(&cell_buf);
        });
    });
    group.bench_function("spectra", |b| {
        b.iter(|| {
            map.write_spectra(&mut spectra_buf);
            black_box(&spectra_buf);
        });
    });
    group.finish();
}

/// The bench entry point (criterion's macro writes it; private, so it needs no docs).
mod entry {
    criterion::criterion_group!(benches, super::map_write);
}
criterion_main!(entry::benches);
