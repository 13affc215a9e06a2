//! The map's cycle after a frame (the stats' stage `learner`): the condition estimator's
//! refresh and the friction learner's, µs per cycle on the default 160 × 160 window.
//!
//! The map is the size `bench pipeline` reaches in a minute: 3,000 observed cells (a 60 ×
//! 50 block around the robot, the window moved off its initial origin so its storage
//! wraps), surfaces of 24 looks in 1 m tiles, the learner full (1,024 pairs from cells
//! driven in lanes), a 64-wide embedding, three conditions. Each cycle first fuses a frame
//! of 80 views (not timed), as the daemon does, then times `refresh_conditions` and
//! `refresh_learned` with the defaults; `conditions_every_cell` times the estimator with
//! `condition.refresh-cells` 0 (every observed cell each cycle).
//!
//! Run: `cargo bench -p terraspecd --bench map_refresh`.

use std::hint::black_box;
use std::time::{Duration, Instant};

use criterion::{criterion_main, Criterion};
use terraspec_core::config::raw::{RawCondition, RawContact, RawFusion, RawLearner, RawMap};
use terraspec_map::cell::{FusionParams, Observation};
use terraspec_map::condition::ConditionLayer;
use terraspec_map::contact::{ContactLayer, ContactMeasurement, ContactParams};
use terraspec_map::learned::LearnedLayer;
use terraspec_map::learner::{FrictionLearner, LearnerParams};
use terraspec_map::novelty::Novelty;
use terraspec_map::terrain_map::TerrainMap;

const BANDS: usize = 61;
const CLASSES: usize = 8;
const EMBEDDING: usize = 64;
/// The observed block (cells), at the window's centre.
const BLOCK: (i64, i64) = (60, 50);
/// Views fused per frame.
const FRAME_VIEWS: usize = 80;
/// Frame period (ns).
const PERIOD_NS: u64 = 100_000_000;

/// A deterministic value in [0, 1) per (i, j).
fn hash01(i: u64, j: u64) -> f32 {
    let mut x = i.wrapping_mul(0x9e37_79b9_7f4a_7c15) ^ j.wrapping_mul(0xc2b2_ae3d_27d4_eb4f);
    x ^= x >> 31;
    x = x.wrapping_mul(0xbf58_476d_1ce4_e5b9);
    x ^= x >> 29;
    (x >> 40) as f32 / (1u64 << 24) as f32
}

struct Scene {
    map: TerrainMap,
    params: FusionParams,
    novelty: Novelty,
    stamp_ns: u64,
    frame: u64,
    cells: Vec<(i64, i64)>,
}

impl Scene {
    fn new(condition: &RawCondition) -> Scene {
        let raw_map = RawMap::default();
        let names: Vec<String> = ["dry", "wet", "icy"].map(String::from).into();
        let learner = FrictionLearner::new(LearnerParams::new(&RawLearner::default()), EMBEDDING, names.len())
            .expect("an embedding");
        let (width, height) = (raw_map.width as usize, raw_map.height as usize);
        let conditions = ConditionLayer::new(condition, &names, width, height, raw_map.resolution).expect("conditions");
        let contacts = ContactLayer::new(ContactParams::new(&RawContact::default()), CLASSES, names.len());
        let mut map = TerrainMap::new(&raw_map, BANDS)
            .with_contacts(contacts)
            .with_learned(Some(LearnedLayer::new(
                learner,
                width * height,
                RawLearner::default().refresh_cells as usize,
            )))
            .with_conditions(Some(conditions));
        map.recentre(37.0 * 0.25, -23.0 * 0.25);
        let (ox, oy) = map.window().origin();
        let (cx, cy) = (ox + (width / 2) as i64 - BLOCK.0 / 2, oy + (height / 2) as i64 - BLOCK.1 / 2);
        let cells = (0..BLOCK.1).flat_map(|y| (0..BLOCK.0).map(move |x| (cx + x, cy + y))).collect();
        let novelty = Novelty::Prototypes(vec![vec![0.25; BANDS]; CLASSES]);
        let params = FusionParams::from(&RawFusion::default());
        let mut scene = Scene { map, params, novelty, stamp_ns: 1_000_000_000, frame: 0, cells };
        // Every cell seen three times (a pair needs that many views), then every other cell
        // driven teaches the learner its pairs.
        for _ in 0..3 {
            for i in 0..scene.cells.len() {
                scene.view(i);
            }
            scene.stamp_ns += PERIOD_NS;
            scene.cycle();
        }
        // Lanes along x, every third row, as a robot mowing the block drives them.
        let row_cells = BLOCK.0 as usize;
        let driven: Vec<usize> = (0..BLOCK.1 as usize)
            .step_by(3)
            .flat_map(|row| {
                let lane = (0..row_cells).map(move |x| row * row_cells + x);
                let lane: Vec<usize> = if row % 2 == 0 { lane.collect() } else { lane.rev().collect() };
                lane
            })
            .take(1100)
            .collect();
        for (n, &i) in driven.iter().enumerate() {
            let (x, y) = scene.cells[i];
            let friction = 0.4 + 0.4 * hash01(i as u64, 7);
            let m = ContactMeasurement {
                source: (n % 2) as u32,
                stamp_ns: scene.stamp_ns,
                x: (x as f64 + 0.5) * 0.25,
                y: (y as f64 + 0.5) * 0.25,
                friction,
                variance: 4e-4,
            };
            scene.map.fuse_contact(&m);
            if n % 20 == 19 {
                scene.stamp_ns += PERIOD_NS;
                scene.map.settle_contacts(scene.stamp_ns);
                scene.cycle();
            }
        }
        scene.stamp_ns += 10 * PERIOD_NS;
        scene.map.settle_contacts(scene.stamp_ns);
        scene.cycle();
        scene
    }

    /// One view of cell `i`: its surface (one of 24 looks, in tiles of 4 × 4 cells: 1 m, as
    /// the demo world's) with view-to-view noise.
    fn view(&mut self, i: usize) {
        let (x, y) = self.cells[i];
        let look = (hash01(x.div_euclid(4) as u64, y.div_euclid(4) as u64) * 24.0) as u64 % 24;
        self.frame += 1;
        let spectrum: Vec<f32> = (0..BANDS).map(|b| 0.2 + 0.3 * hash01(look, b as u64)).collect();
        let mut probs = vec![0.02f32; CLASSES];
        probs[look as usize % CLASSES] = 1.0 - 0.02 * (CLASSES - 1) as f32;
        let embedding: Vec<f32> =
            (0..EMBEDDING).map(|d| hash01(look, d as u64) + 0.1 * hash01(self.frame, d as u64)).collect();
        let obs = Observation {
            stamp_ns: self.stamp_ns,
            quality: 0.8,
            spectrum: &spectrum,
            class_probs: &probs,
            condition_probs: &[0.8, 0.15, 0.05],
            friction_mean: 0.6,
            friction_log_var: -5.0,
            embedding: &embedding,
        };
        self.map.fuse(self.cells[i], &obs, &self.params, &self.novelty, None);
    }

    /// A frame of views of nearby cells (a band across the block that moves each frame).
    fn frame(&mut self) {
        self.stamp_ns += PERIOD_NS;
        let start = (self.frame as usize * 7) % (self.cells.len() - FRAME_VIEWS * 3);
        for k in 0..FRAME_VIEWS {
            self.view(start + 3 * k);
        }
        self.map.stamp_ns = self.stamp_ns;
    }

    fn cycle(&mut self) {
        self.map.refresh_conditions(self.stamp_ns);
        self.map.refresh_learned(self.stamp_ns);
        self.map.clear_changed();
    }
}

/// The part of the cycle a benchmark times.
#[derive(Clone, Copy)]
enum Part {
    Both,
    Conditions,
    Learner,
}

/// `iters` cycles of `scene`, each after a frame of views; the time `part` took.
fn timed(scene: &mut Scene, iters: u64, part: Part) -> Duration {
    let mut total = Duration::ZERO;
    for _ in 0..iters {
        scene.frame();
        let start = Instant::now();
        scene.map.refresh_conditions(scene.stamp_ns);
        let conditions = start.elapsed();
        let start = Instant::now();
        scene.map.refresh_learned(scene.stamp_ns);
        let learner = start.elapsed();
        scene.map.clear_changed();
        black_box(&scene.map);
        total += match part {
            Part::Both => conditions + learner,
            Part::Conditions => conditions,
            Part::Learner => learner,
        };
    }
    total
}

fn map_refresh(c: &mut Criterion) {
    let mut scene = Scene::new(&RawCondition::default());
    let report = scene.map.learner_report().expect("a learner");
    assert!(report.pairs >= 1000, "the learner holds {} pairs", report.pairs);
    // The estimator judging every observed cell each cycle (`condition.refresh-cells` 0).
    let mut every = Scene::new(&RawCondition { refresh_cells: 0, ..RawCondition::default() });
    let mut group = c.benchmark_group("map_refresh_3000_cells");
    group.measurement_time(Duration::from_secs(10));
    group.bench_function("conditions_and_learner", |b| b.iter_custom(|n| timed(&mut scene, n, Part::Both)));
    group.bench_function("conditions", |b| b.iter_custom(|n| timed(&mut scene, n, Part::Conditions)));
    group.bench_function("learner", |b| b.iter_custom(|n| timed(&mut scene, n, Part::Learner)));
    group.bench_function("conditions_every_cell", |b| b.iter_custom(|n| timed(&mut every, n, Part::Conditions)));
    group.finish();
}

fn benches() {
    let mut c = Criterion::default().configure_from_args();
    map_refresh(&mut c);
}

criterion_main!(benches);
