//! Regression guard: once warmed up, fusing and publishing the map (updates, keyframes with
//! their spectra, and the event) allocates nothing on the heap in terraspec's code.
//!
//! iceoryx2 0.10 itself allocates one small reference-counted bookkeeping block per loaned
//! sample (`ChunkMutSharedState`, 48 bytes, freed on send); the test pins exactly that
//! count, so any allocation added on our side fails it.
//!
//! The count is per thread (`terraspec_bench::alloc_count`): the harness runs this file's
//! other test alongside, and its allocations must not leak into this count.

#[path = "../../daemon/tests/support/synthetic_model.rs"]
mod support;

use support::synthetic_model;
use terraspec_bench::alloc_count::{thread_allocations as allocations, uncounted, CountingAllocator};
use terraspec_core::config::raw::{RawFusion, RawMap};
use terraspec_ipc::map::MapMessageKind;
use terraspec_ipc::services::ServiceNames;
use terraspec_ipc::transport;
use terraspec_map::cell::{FusionParams, Observation};
use terraspec_map::terrain_map::TerrainMap;
use terraspecd::output::iceoryx2_sink::Iceoryx2Sink;
use terraspecd::output::outputs::{Moment, Outputs, Sent, MAX_UPDATE_CELLS};
use terraspecd::output::snapshot::MapShape;

#[global_allocator]
static GLOBAL: CountingAllocator = CountingAllocator;

#[test]
fn warmed_up_publish_allocates_nothing() {
    let (bands, classes) = (61, 8);
    let info = synthetic_model(bands, classes);
    let cfg = RawMap { width: 64, height: 48, ..RawMap::default() };
    let mut map = TerrainMap::new(&cfg, bands);
    let params = FusionParams::from(&RawFusion::default());
    let spectrum = vec![0.25; bands];
    let probs = vec![1.0 / classes as f32; classes];
    let prefix = format!("alloc-{}", std::process::id());
    let node = transport::create_node("alloc-test").unwrap();
    let sink = Iceoryx2Sink::open(&node, &ServiceNames::new(&prefix), map.window().len(), &info).unwrap();
    let mut publisher = Outputs::new(&info, MapShape::of(&map, &info), 1).with(Box::new(sink));
    // A planner is subscribed, as in production.
    let map_service = transport::map(&node, &format!("{prefix}/map")).unwrap();
    let planner = map_service.subscriber_builder().create().unwrap();
    let cycle = |map: &mut TerrainMap, publisher: &mut Outputs, step: u64| {
        let obs = Observation {
            stamp_ns: 1_000_000_000 + step * 100_000_000,
            quality: 0.8,
            spectrum: &spectrum,
            class_probs: &probs,
            condition_probs: &[],
            friction_mean: 0.6,
            friction_log_var: -6.0,
            embedding: &[],
        };
        for cell in 0..40 {
            map.fuse((cell, (step % 5) as i64), &obs, &params, &info.novelty, None);
        }
        map.stamp_ns = obs.stamp_ns;
        let at = Moment { now_ns: obs.stamp_ns, wall_ns: obs.stamp_ns, stale_after_ns: 4_000_000_000, params: &params };
        publisher.publish_changes(map, at);
        assert_eq!(publisher.failures(), 0, "step {step}: a message was not sent");
        if step.is_multiple_of(KEYFRAME_EVERY) {
            publisher.publish_keyframe(map, at);
            // The planner's side is not the daemon's hot path: keep it out of the count.
            uncounted(|| {
                let sample = planner.receive().unwrap().expect("the keyframe");
                assert_eq!(sample.user_header().sequence, map.sequence);
            });
        }
    };
    for step in 0..5 {
        cycle(&mut map, &mut publisher, step);
    }
    let before = allocations();
    for step in 5..25 {
        cycle(&mut map, &mut publisher, step);
    }
    let allocated = allocations() - before;
    // One loan per update, two per keyframe (cells and spectra); steps 10 and 20 send one.
    let loans = 20 + 2 * 2;
    assert_eq!(
        allocated, loans,
        "20 warmed-up fuse+publish cycles made {allocated} heap allocations; only iceoryx2's one per loan is allowed"
    );
}

/// A keyframe goes out every this many cycles in the allocation test.
const KEYFRAME_EVERY: u64 = 10;

#[test]
fn a_window_jump_is_one_reset_and_a_keyframe() {
    let (bands, classes) = (8, 4);
    let info = synthetic_model(bands, classes);
    let mut map = TerrainMap::new(&RawMap { width: 64, height: 48, ..RawMap::default() }, bands);
    let params = FusionParams::from(&RawFusion::default());
    let prefix = format!("jump-{}", std::process::id());
    let node = transport::create_node("jump-test").unwrap();
    let sink = Iceoryx2Sink::open(&node, &ServiceNames::new(&prefix), map.window().len(), &info).unwrap();
    let mut publisher = Outputs::new(&info, MapShape::of(&map, &info), 1).with(Box::new(sink));
    let updates =
        transport::updates(&node, &format!("{prefix}/map/updates")).unwrap().subscriber_builder().create().unwrap();
    let keyframes = transport::map(&node, &format!("{prefix}/map")).unwrap().subscriber_builder().create().unwrap();
    // Every cell observed, then a relocalisation jump clears them all.
    let (spectrum, probs) = (vec![0.3; bands], vec![0.25; classes]);
    let obs = Observation {
        stamp_ns: 1,
        quality: 1.0,
        spectrum: &spectrum,
        class_probs: &probs,
        condition_probs: &[],
        friction_mean: 0.5,
        friction_log_var: -4.0,
        embedding: &[],
    };
    let origin = map.window().origin();
    for i in 0..map.window().len() as i64 {
        map.fuse((origin.0 + i % 64, origin.1 + i / 64), &obs, &params, &info.novelty, None);
    }
    map.clear_changed();
    map.recentre(1000.0, -1000.0);
    assert!(map.changed_count() > MAX_UPDATE_CELLS);
    let at = Moment { now_ns: 1, wall_ns: 1, stale_after_ns: 1, params: &params };
    assert_eq!(publisher.publish_changes(&mut map, at), Sent::ResetAndKeyframe);
    assert_eq!(publisher.failures(), 0);
    let reset = updates.receive().unwrap().expect("the reset");
    assert_eq!((reset.user_header().message_kind(), reset.payload().len()), (Some(MapMessageKind::Reset), 0));
    assert_eq!(reset.user_header().sequence, 1);
    assert!(reset.user_header().epoch > 1, "a reset starts a new epoch");
    assert_eq!(publisher.epoch(), reset.user_header().epoch);
    let keyframe = keyframes.receive().unwrap().expect("the keyframe");
    assert_eq!(keyframe.user_header().message_kind(), Some(MapMessageKind::Keyframe));
    assert_eq!((keyframe.user_header().sequence, keyframe.payload().len()), (2, 64 * 48));
    assert_eq!(keyframe.user_header().epoch, reset.user_header().epoch);
    assert_eq!(map.changed_count(), 0);
}
