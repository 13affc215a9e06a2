//! Regression guard: once warmed up, fusing and publishing the map (snapshot, spectra,
//! updates and the event) allocates nothing on the heap in terraspec's code.
//!
//! iceoryx2 0.10 itself allocates one small reference-counted bookkeeping block per loaned
//! sample (`ChunkMutSharedState`, 48 bytes, freed on send); the test pins exactly that
//! count, so any allocation added on our side fails it.
//!
//! The count is per thread (`terraspecd::alloc_count`): the harness runs this file's
//! other test alongside, and its allocations must not leak into this count.

use std::path::PathBuf;

use terraspec_ipc::services::ServiceNames;
use terraspec_ipc::transport;
use terraspecd::alloc_count::{thread_allocations as allocations, uncounted, CountingAllocator};
use terraspecd::config::raw::{RawFusion, RawMap};
use terraspecd::fusion::{FusionParams, Observation};
use terraspecd::model::ModelInfo;
use terraspecd::publish::MapPublisher;
use terraspecd::terrain_map::TerrainMap;

#[global_allocator]
static GLOBAL: CountingAllocator = CountingAllocator;

fn model(bands: usize, classes: usize) -> ModelInfo {
    ModelInfo {
        path: PathBuf::from("synthetic.onnx"),
        model_id: [7; 16],
        input_hw: [48, 48],
        classes: (0..classes).map(|i| format!("class{i}")).collect(),
        wavelengths_nm: (0..bands).map(|i| 400.0 + 10.0 * i as f32).collect(),
        prototypes: vec![vec![0.3; bands]; classes],
        preset: "cell".into(),
        metrics: "{}".into(),
    }
}

#[test]
fn warmed_up_publish_allocates_nothing() {
    let (bands, classes) = (61, 8);
    let info = model(bands, classes);
    let cfg = RawMap { width: 64, height: 48, ..RawMap::default() };
    let mut map = TerrainMap::new(&cfg, bands);
    let params = FusionParams::from(&RawFusion::default());
    let spectrum = vec![0.25; bands];
    let probs = vec![1.0 / classes as f32; classes];
    let prefix = format!("alloc-{}", std::process::id());
    let node = transport::create_node("alloc-test").unwrap();
    let mut publisher = MapPublisher::open(&node, &ServiceNames::new(&prefix), map.window().len(), &info, 1).unwrap();
    // A planner is subscribed, as in production.
    let map_service = transport::map(&node, &format!("{prefix}/map")).unwrap();
    let planner = map_service.subscriber_builder().create().unwrap();
    let cycle = |map: &mut TerrainMap, publisher: &mut MapPublisher, step: u64| {
        let obs = Observation {
            stamp_ns: 1_000_000_000 + step * 100_000_000,
            quality: 0.8,
            spectrum: &spectrum,
            class_probs: &probs,
            condition_probs: &[],
            friction_mean: 0.6,
            friction_log_var: -6.0,
        };
        for cell in 0..40 {
            map.fuse((cell, (step % 5) as i64), &obs, &params, &info.prototypes);
        }
        map.sequence += 1;
        map.stamp_ns = obs.stamp_ns;
        publisher.publish(map, 4_000_000_000, &params).unwrap();
        map.clear_changed();
        // The planner's side is not the daemon's hot path: keep it out of the count.
        uncounted(|| {
            while let Some(sample) = planner.receive().unwrap() {
                assert_eq!(sample.user_header().sequence, map.sequence);
            }
        });
    };
    for step in 0..5 {
        cycle(&mut map, &mut publisher, step);
    }
    let before = allocations();
    for step in 5..25 {
        cycle(&mut map, &mut publisher, step);
    }
    let allocated = allocations() - before;
    const LOANS_PER_PUBLISH: u64 = 3;
    assert_eq!(
        allocated,
        20 * LOANS_PER_PUBLISH,
        "20 warmed-up fuse+publish cycles made {allocated} heap allocations; only iceoryx2's one per loan is allowed"
    );
}

#[test]
fn a_window_jump_publishes_every_changed_cell_beyond_the_initial_update_pool() {
    let (bands, classes) = (8, 4);
    let info = model(bands, classes);
    let mut map = TerrainMap::new(&RawMap { width: 64, height: 48, ..RawMap::default() }, bands);
    let params = FusionParams::from(&RawFusion::default());
    let prefix = format!("jump-{}", std::process::id());
    let node = transport::create_node("jump-test").unwrap();
    let mut publisher = MapPublisher::open(&node, &ServiceNames::new(&prefix), map.window().len(), &info, 1).unwrap();
    let updates = transport::updates(&node, &format!("{prefix}/map/updates")).unwrap();
    let reader = updates.subscriber_builder().create().unwrap();
    map.recentre(1000.0, -1000.0);
    map.sequence = 1;
    publisher.publish(&map, 1, &params).unwrap();
    let sample = reader.receive().unwrap().expect("updates sample");
    assert_eq!(sample.payload().len(), 64 * 48, "every cell of the jumped window is an update");
    assert_eq!(sample.user_header().cell_count, 64 * 48);
}
