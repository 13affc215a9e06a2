//! The online friction learner on the map: two surfaces the model cannot tell apart (the
//! same class, the same friction) that differ in truth and in appearance, and a third,
//! never driven. Views and wheels carry heavy-tailed errors (Student-t, 3 degrees of
//! freedom); half the cells of the look-alike surfaces are driven.

use terraspec_core::config::raw::{RawContact, RawFusion, RawLearner, RawMap};
use terraspec_ipc::map::{provenance, Cell};
use terraspec_map::cell::{FusionParams, Observation};
use terraspec_map::contact::{ContactLayer, ContactMeasurement, ContactParams};
use terraspec_map::learned::LearnedLayer;
use terraspec_map::learner::{FrictionLearner, LearnerParams};
use terraspec_map::novelty::Novelty;
use terraspec_map::terrain_map::TerrainMap;

#[path = "../../map/src/test_rng.rs"]
#[allow(dead_code)] // shared with the other tests; this one uses only part of it
mod test_rng;
use test_rng::Rng;

const CELLS: i64 = 400;
const EMBEDDING: usize = 24;
const SECOND: u64 = 1_000_000_000;

/// (truth, model friction, the class the model reads): surfaces 0 and 1 look alike to the
/// model; surface 2 is another class, never driven.
const SURFACES: [(f32, f32, usize); 3] = [(0.40, 0.60, 0), (0.80, 0.60, 0), (0.35, 0.55, 1)];

struct World {
    map: TerrainMap,
    params: FusionParams,
    surface: Vec<usize>,
    looks: Vec<Vec<f32>>,
    rng: Rng,
    stamp_ns: u64,
}

impl World {
    fn new(seed: u64) -> World {
        let params = FusionParams::from(&RawFusion::default());
        let layer = ContactLayer::new(ContactParams::new(&RawContact::default()), 2, 0);
        let raw = RawLearner { warmup_views: 500, ..RawLearner::default() };
        let learner = FrictionLearner::new(LearnerParams::new(&raw), EMBEDDING, 0).expect("an embedding");
        let cells = 512 * 4;
        let map = TerrainMap::new(&RawMap { resolution: 1.0, width: 512, height: 4 }, 2)
            .with_contacts(layer)
            .with_learned(Some(LearnedLayer::new(learner, cells, 256)));
        let mut rng = Rng(seed);
        let looks = (0..3).map(|_| (0..EMBEDDING).map(|_| rng.normal().abs() as f32).collect()).collect();
        let mut world = World { map, params, surface: Vec::new(), looks, rng, stamp_ns: 10 * SECOND };
        for i in 0..CELLS {
            let s = if i % 5 == 4 { 2 } else { (world.rng.uniform() < 0.5) as usize };
            world.surface.push(s);
            for _ in 0..5 {
                world.observe(i);
            }
        }
        world
    }

    fn cell(i: i64) -> (i64, i64) {
        (i - CELLS / 2, 0)
    }

    fn observe(&mut self, i: i64) {
        self.stamp_ns += 1_000_000;
        let (_, model, class) = SURFACES[self.surface[i as usize]];
        let mut probs = [0.1f32; 2];
        probs[class] = 0.9;
        let look: Vec<f32> =
            self.looks[self.surface[i as usize]].iter().map(|v| v + 0.2 * self.rng.student3() as f32).collect();
        let friction = model + 0.03 * self.rng.student3() as f32;
        let obs = Observation {
            stamp_ns: self.stamp_ns,
            quality: 1.0,
            spectrum: &[0.3, 0.3],
            class_probs: &probs,
            condition_probs: &[],
            friction_mean: friction,
            friction_log_var: (0.05f32 * 0.05).ln(),
            embedding: &look,
        };
        self.map.fuse(Self::cell(i), &obs, &self.params, &Novelty::Prototypes(Vec::new()), None).expect("inside");
    }

    /// Drives over the look-alike cells among `range`: two samples each, heavy-tailed.
    fn drive(&mut self, range: std::ops::Range<i64>) {
        for i in range {
            if self.surface[i as usize] == 2 {
                continue;
            }
            for source in 0..2 {
                self.stamp_ns += 1_000_000;
                let truth = SURFACES[self.surface[i as usize]].0;
                let friction = truth + 0.02 * self.rng.student3() as f32;
                let (x, y) = (Self::cell(i).0 as f64 + 0.5, 0.5);
                let m = ContactMeasurement { source, stamp_ns: self.stamp_ns, x, y, friction, variance: 4e-4 };
                assert!(self.map.fuse_contact(&m));
            }
            self.stamp_ns += SECOND / 5;
            self.map.settle_contacts(self.stamp_ns);
            self.map.refresh_learned(self.stamp_ns);
        }
        self.stamp_ns += 2 * SECOND;
        self.map.settle_contacts(self.stamp_ns);
        // Enough cycles for the slices to reach every cell.
        for _ in 0..16 {
            self.map.refresh_learned(self.stamp_ns);
        }
        self.map.stamp_ns = self.stamp_ns;
    }

    fn published(&self, i: i64) -> Cell {
        let (mut spectrum, mut std) = ([0.0; 2], [0.0; 2]);
        self.map.lookup(Self::cell(i), u64::MAX, &self.params, &mut spectrum, &mut std).expect("inside")
    }

    /// (published MAE, class-keyed MAE, published ±2σ coverage, share LEARNED) over the
    /// cells of surfaces `of` in the second half of the strip (never driven).
    fn seen_only(&self, of: &[usize]) -> (f64, f64, f64, f64) {
        let (mut abs, mut keyed, mut covered, mut learned, mut n) = (0.0, 0.0, 0usize, 0usize, 0usize);
        for i in CELLS / 2..CELLS {
            let s = self.surface[i as usize];
            if !of.contains(&s) {
                continue;
            }
            let truth = SURFACES[s].0;
            let cell = self.published(i);
            let slot = self.map.window().slot(Self::cell(i)).expect("inside");
            let shadow = self.map.class_keyed_friction(slot, self.stamp_ns, &self.params);
            let err = (cell.friction_mean - truth).abs();
            abs += f64::from(err);
            keyed += f64::from((shadow.mean - truth).abs());
            covered += usize::from(err <= 2.0 * cell.friction_std);
            learned += usize::from(cell.provenance & provenance::LEARNED != 0);
            n += 1;
        }
        let n = n as f64;
        (abs / n, keyed / n, covered as f64 / n, learned as f64 / n)
    }
}

#[test]
fn surfaces_the_model_confuses_are_told_apart_by_appearance_and_the_class_keyed_correction_cannot() {
    let mut world = World::new(21);
    world.drive(0..CELLS / 2);
    let (mae, keyed, coverage, learned) = world.seen_only(&[0, 1]);
    // One (class, condition) key holds both surfaces: its correction can only move them
    // together, to about their mean.
    assert!(keyed > 0.15, "the class-keyed correction separated look-alike surfaces: MAE {keyed:.3}");
    assert!(mae < 0.06, "learned seen-only MAE {mae:.3} (class-keyed {keyed:.3})");
    assert!(learned > 0.9, "{:.0}% of the seen-only cells publish learned friction", 100.0 * learned);
    assert!((0.85..=1.0).contains(&coverage), "±2σ coverage {coverage:.3}");
}

#[test]
fn a_surface_never_driven_keeps_the_class_keyed_friction_and_its_wide_variance() {
    let mut world = World::new(22);
    world.drive(0..CELLS / 2);
    let (mae, keyed, coverage, _) = world.seen_only(&[2]);
    // Not pulled towards the driven surfaces: no worse than the correction alone.
    assert!(mae <= keyed + 0.02, "a surface never driven: MAE {mae:.3} against {keyed:.3} without the learner");
    assert!(coverage >= 0.9, "±2σ cover {coverage:.3} of a surface never driven");
}
