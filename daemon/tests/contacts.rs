//! Wheel contacts against a model that is wrong, wheels that lie, and classes never driven.
//!
//! The map is a strip of cells the camera saw five times each; the model's friction is off
//! by a class-dependent bias (as the shipped model is on the demo world) plus heavy-tailed
//! view noise (Student-t), each view's class is right 85 % of the time, and the truth is
//! known per cell. Contacts arrive as a drive controller would send them, through
//! [`TerrainMap::fuse_contact`].

use terraspec_core::config::raw::{RawContact, RawFusion, RawMap};
use terraspec_ipc::map::{provenance, Cell};
use terraspec_map::cell::{FusionParams, Observation};
use terraspec_map::contact::{ContactLayer, ContactMeasurement, ContactParams};
use terraspec_map::novelty::Novelty;
use terraspec_map::terrain_map::TerrainMap;

/// Cells along the strip.
const CELLS: i64 = 600;
const SECOND: u64 = 1_000_000_000;

#[path = "../../map/src/test_rng.rs"]
mod test_rng;
use test_rng::Rng;

/// One class of the test world: its true friction and what the model reads.
#[derive(Clone, Copy)]
struct Surface {
    truth: f32,
    model: f32,
}

/// Class 0 is read 0.15 low, class 1 0.12 high, class 2 (never driven) 0.15 low.
const SURFACES: [Surface; 3] =
    [Surface { truth: 0.80, model: 0.65 }, Surface { truth: 0.45, model: 0.57 }, Surface { truth: 0.70, model: 0.55 }];

struct World {
    map: TerrainMap,
    params: FusionParams,
    classes: Vec<usize>,
    rng: Rng,
    stamp_ns: u64,
}

impl World {
    /// A strip whose cells are of class 0 or 1, except every fifth cell, of class 2; each
    /// seen five times by a model with the biases of [`SURFACES`].
    fn new(seed: u64) -> World {
        let params = FusionParams::from(&RawFusion::default());
        let layer = ContactLayer::new(ContactParams::new(&RawContact::default()), 3, 0);
        let map = TerrainMap::new(&RawMap { resolution: 1.0, width: 1024, height: 4 }, 2).with_contacts(layer);
        let mut world = World { map, params, classes: Vec::new(), rng: Rng(seed), stamp_ns: 10 * SECOND };
        for cell in 0..CELLS {
            let class = if cell % 5 == 4 { 2 } else { (world.rng.uniform() < 0.5) as usize };
            world.classes.push(class);
            for _ in 0..5 {
                world.observe(cell, class);
            }
        }
        world
    }

    fn cell(i: i64) -> (i64, i64) {
        (i - CELLS / 2, 0)
    }

    fn observe(&mut self, i: i64, class: usize) {
        self.stamp_ns += 1_000_000;
        let right = self.rng.uniform() < 0.85;
        let mut probs = [0.05f32; 3];
        // Classes 0 and 1 are confused with each other; class 2 is taken for 0 or 1 at times,
        // but nothing is taken for class 2 (so no driven cell speaks for it).
        let believed = match (right, class) {
            (true, _) => class,
            (false, 2) => (self.rng.uniform() < 0.5) as usize,
            (false, c) => 1 - c,
        };
        probs[believed] = 0.9;
        let friction = SURFACES[class].model + 0.03 * self.rng.student3() as f32;
        let obs = Observation {
            stamp_ns: self.stamp_ns,
            quality: 1.0,
            spectrum: &[0.3, 0.3],
            class_probs: &probs,
            condition_probs: &[],
            friction_mean: friction,
            friction_log_var: (0.05f32 * 0.05).ln(),
            embedding: &[],
        };
        self.map
            .fuse(Self::cell(i), &obs, &self.params, &Novelty::Prototypes(Vec::new()), None)
            .expect("inside the window");
    }

    /// Wheel `source` crosses cell `i`: one sample, `lie` off the truth, claiming `std`.
    fn contact(&mut self, i: i64, source: u32, lie: f32, std: f32) {
        self.stamp_ns += 1_000_000;
        let truth = SURFACES[self.classes[i as usize]].truth;
        let (x, y) = (Self::cell(i).0 as f64 + 0.5, 0.5);
        let friction = truth + lie + 0.02 * self.rng.normal32();
        let m = ContactMeasurement { source, stamp_ns: self.stamp_ns, x, y, friction, variance: std * std };
        assert!(self.map.fuse_contact(&m));
    }

    /// Drives over cells `range` (not the never-driven class), each crossed by `sources`
    /// in a random order, then lets them settle.
    fn drive(&mut self, range: std::ops::Range<i64>, sources: &[(u32, f32, f32)]) {
        for i in range {
            if self.classes[i as usize] == 2 {
                continue;
            }
            let start = (self.rng.uniform() * sources.len() as f64) as usize;
            for k in 0..sources.len() {
                let (source, lie, std) = sources[(start + k) % sources.len()];
                self.contact(i, source, lie, std);
            }
            self.stamp_ns += SECOND / 5;
            self.map.settle_contacts(self.stamp_ns);
        }
        self.stamp_ns += 2 * SECOND;
        self.map.settle_contacts(self.stamp_ns);
    }

    fn published(&self, i: i64) -> Cell {
        let (mut spectrum, mut std) = ([0.0; 2], [0.0; 2]);
        self.map.lookup(Self::cell(i), u64::MAX, &self.params, &mut spectrum, &mut std).expect("inside")
    }

    /// (MAE, ±2σ coverage) of the published friction over the cells `keep` picks.
    fn score(&self, keep: impl Fn(i64, &Cell) -> bool) -> (f64, f64, usize) {
        let (mut abs, mut covered, mut n) = (0.0, 0usize, 0usize);
        for i in 0..CELLS {
            let cell = self.published(i);
            if !keep(i, &cell) {
                continue;
            }
            let err = (cell.friction_mean - SURFACES[self.classes[i as usize]].truth).abs();
            abs += f64::from(err);
            covered += usize::from(err <= 2.0 * cell.friction_std);
            n += 1;
        }
        (abs / n as f64, covered as f64 / n as f64, n)
    }
}

const HONEST: (u32, f32, f32) = (0, 0.0, 0.02);

#[test]
fn driven_cells_follow_their_wheels_and_seen_only_cells_are_corrected() {
    let mut w = World::new(1);
    let before = w.score(|i, _| i >= CELLS / 2 && w.classes[i as usize] != 2);
    // The first half is driven by two honest wheels; the second half only seen.
    w.drive(0..CELLS / 2, &[HONEST, (1, 0.0, 0.02)]);
    let driven = w.score(|i, c| i < CELLS / 2 && c.provenance & provenance::MEASURED != 0);
    assert!(driven.0 < 0.02, "driven cells: MAE {:.3}", driven.0);
    let seen = w.score(|i, _| i >= CELLS / 2 && w.classes[i as usize] != 2);
    assert!(seen.0 < 0.5 * before.0, "seen-only MAE {:.3} → {:.3}", before.0, seen.0);
    assert!(seen.1 >= 0.9, "seen-only ±2σ coverage {:.3}", seen.1);
    let mut stds: Vec<f32> =
        (CELLS / 2..CELLS).filter(|&i| w.classes[i as usize] != 2).map(|i| w.published(i).friction_std).collect();
    stds.sort_by(f32::total_cmp);
    let median_std = stds[stds.len() / 2];
    assert!(median_std < 0.08, "…with intervals narrower than the model's raw error (0.135): {median_std:.3}");
    let corrected = (CELLS / 2..CELLS)
        .filter(|&i| w.classes[i as usize] != 2 && w.published(i).provenance & provenance::CORRECTED != 0)
        .count();
    assert!(corrected as f64 > 0.8 * seen.2 as f64, "{corrected} of {} seen-only cells corrected", seen.2);
}

#[test]
fn a_class_never_driven_keeps_its_friction_but_not_its_confidence() {
    let mut w = World::new(2);
    let never = |w: &World, i: i64| w.classes[i as usize] == 2;
    let before: Vec<Cell> = (0..CELLS).map(|i| w.published(i)).collect();
    w.drive(0..CELLS, &[HONEST, (1, 0.0, 0.02)]);
    let moved = |i: i64| (w.published(i).friction_mean - before[i as usize].friction_mean).abs();
    // The driven classes' cells move by their correction (~0.13)...
    let driven: Vec<i64> = (0..CELLS).filter(|&i| !never(&w, i)).collect();
    let driven_move = driven.iter().map(|&i| moved(i)).sum::<f32>() / driven.len() as f32;
    // ...no driven cell is mostly class 2, so its key has no cells of its own...
    let table = w.map.contacts().table([]);
    assert_eq!(table.entries[2].cells, 0.0, "{:?}", table.entries[2]);
    assert!(table.entries[0].cells > 100.0, "{:?}", table.entries[0]);
    let called_two: Vec<i64> = (0..CELLS).filter(|&i| never(&w, i) && w.published(i).class_id == 2).collect();
    let two_move = called_two.iter().map(|&i| moved(i)).sum::<f32>() / called_two.len() as f32;
    // ...and the cells the model calls class 2 move only by the driven classes' share in
    // their evidence.
    assert!(two_move < 0.3 * driven_move, "class 2 moved {two_move:.3}, driven classes {driven_move:.3}");
    for &i in &called_two {
        assert_eq!(w.published(i).provenance & provenance::MEASURED, 0, "never driven, never measured");
    }
    // Its std now carries the model's raw error on the driven cells (≥ 0.1): the 0.15 bias
    // it keeps is inside its interval, where the model's own std (~0.02) claimed otherwise.
    let (mae, coverage, _) = w.score(|i, c| never(&w, i) && c.class_id == 2);
    assert!(mae > 0.1, "the bias is still there: {mae:.3}");
    assert!(coverage > 0.9, "…but covered: {coverage:.3}");
    let overconfident = called_two.iter().filter(|&&i| before[i as usize].friction_std < 0.05).count();
    assert_eq!(overconfident, called_two.len(), "the model alone claimed std < 0.05 on every one");
}

#[test]
fn a_lying_wheel_is_found_and_the_map_stays_right() {
    // Four wheels cross every driven cell in a random order; wheel 3 reads 0.3 low and
    // claims std 0.01 (its noise is 0.02, like the others').
    let wheels = [HONEST, (1, 0.0, 0.02), (2, 0.0, 0.02), (3, -0.3, 0.01)];
    let mut w = World::new(3);
    w.drive(0..CELLS, &wheels);
    let table = w.map.contacts().table([10, 11, 12, 13]);
    let liar = table.sources[3];
    assert_eq!(liar.source, 13);
    assert!((liar.bias + 0.3).abs() < 0.05, "its bias is found: {:+.3}", liar.bias);
    for honest in &table.sources[..3] {
        assert!(honest.bias.abs() < 0.03, "{honest:?}");
        assert!(honest.variance_scale < 1.3, "{honest:?}");
    }
    assert!(liar.variance_scale > 1.5, "its claimed precision is not believed: {liar:?}");
    // Trusting it would put the driven cells ~0.17 low. Once its bias is learned (the
    // second half of the drive) the map is as good as with honest wheels only.
    let late = |w: &World| w.score(|i, c| i >= CELLS / 2 && c.provenance & provenance::MEASURED != 0);
    let with_liar = late(&w);
    let mut honest_only = World::new(3);
    honest_only.drive(0..CELLS, &wheels[..3]);
    let without = late(&honest_only);
    assert!(with_liar.0 < without.0 + 0.01, "with the liar {:.3}, without it {:.3}", with_liar.0, without.0);
    assert!(with_liar.1 > 0.9, "±2σ coverage {:.3}", with_liar.1);
}
