//! A synthetic ground world: regions of several materials on a fixed grid, part of which
//! turns wet when rain starts, and a frozen patch in the dry half that stays icy (on the
//! robot's loop, so its wheels cross it). The world is the ground truth the map is scored
//! against.

use terraspec_ipc::truth::{condition, TruthCell, TruthHeader};

use crate::tiles::TileSet;

/// Half the side of the square world (m): the robot's loop stays well inside.
pub const WORLD_HALF_SIZE_M: f64 = 30.0;
/// Material regions per world: enough that a loop crosses several materials.
const REGIONS: usize = 24;
/// Centre of the icy zone (m): on the demo's 11 m loop, in the half the rain does not wet.
const ICE_CENTRE: (f64, f64) = (-7.8, -7.8);
/// Radius of the icy zone (m).
const ICE_RADIUS_M: f64 = 2.0;

/// Cells of one material laid out by nearest region seed (a Voronoi partition).
#[derive(Debug, Clone)]
pub struct World {
    resolution: f64,
    side: usize,
    classes: Vec<u8>,
    wet_zone: Vec<bool>,
    icy_zone: Vec<bool>,
    raining: bool,
}

/// A small deterministic generator (SplitMix64), so the same seed gives the same world.
#[derive(Debug, Clone)]
pub struct Rng(u64);

impl Rng {
    /// Seeded generator.
    pub fn new(seed: u64) -> Rng {
        Rng(seed ^ 0x9e37_79b9_7f4a_7c15)
    }

    /// Next value in [0, 1).
    pub fn uniform(&mut self) -> f64 {
        self.0 = self.0.wrapping_add(0x9e37_79b9_7f4a_7c15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
        ((z ^ (z >> 31)) >> 11) as f64 / (1u64 << 53) as f64
    }

    /// A standard normal sample (Box-Muller).
    pub fn normal(&mut self) -> f64 {
        let (u, v) = (self.uniform().max(1e-12), self.uniform());
        (-2.0 * u.ln()).sqrt() * (std::f64::consts::TAU * v).cos()
    }
}

impl World {
    /// Lays out `class_count` trained materials and `unseen` unseen ones (class indices
    /// `class_count..class_count + unseen`, one region each) on cells of `resolution`
    /// metres. The wet zone (the half with x > 0) turns wet when rain starts; the icy zone
    /// (a disc of 2 m radius on the demo loop, in the west) is icy throughout.
    pub fn generate(class_count: usize, unseen: usize, resolution: f64, seed: u64) -> World {
        let side = (2.0 * WORLD_HALF_SIZE_M / resolution).round() as usize;
        let mut rng = Rng::new(seed);
        // Every class appears at least once; the rest are drawn at random among the trained.
        let seeds: Vec<(f64, f64, u8)> = (0..REGIONS)
            .map(|i| {
                let class = if i < class_count + unseen { i } else { (rng.uniform() * class_count as f64) as usize };
                let span = 2.0 * WORLD_HALF_SIZE_M * 0.8;
                ((rng.uniform() - 0.5) * span, (rng.uniform() - 0.5) * span, class as u8)
            })
            .collect();
        let mut classes = vec![0u8; side * side];
        let mut wet_zone = vec![false; side * side];
        let mut icy_zone = vec![false; side * side];
        for row in 0..side {
            for col in 0..side {
                let (x, y) = Self::centre_of(resolution, col, row);
                let nearest = seeds
                    .iter()
                    .min_by(|a, b| {
                        ((a.0 - x).powi(2) + (a.1 - y).powi(2)).total_cmp(&((b.0 - x).powi(2) + (b.1 - y).powi(2)))
                    })
                    .expect("regions exist");
                classes[row * side + col] = nearest.2;
                wet_zone[row * side + col] = x > 0.0;
                icy_zone[row * side + col] = (x - ICE_CENTRE.0).hypot(y - ICE_CENTRE.1) <= ICE_RADIUS_M;
            }
        }
        World { resolution, side, classes, wet_zone, icy_zone, raining: false }
    }

    fn centre_of(resolution: f64, col: usize, row: usize) -> (f64, f64) {
        (-WORLD_HALF_SIZE_M + (col as f64 + 0.5) * resolution, -WORLD_HALF_SIZE_M + (row as f64 + 0.5) * resolution)
    }

    /// Starts the rain: the wet zone switches to wet tiles.
    pub fn start_rain(&mut self) {
        self.raining = true;
    }

    /// True once rain started.
    pub fn raining(&self) -> bool {
        self.raining
    }

    /// The (class, condition) of map-frame point (x, y); `None` outside the world.
    pub fn surface_at(&self, x: f64, y: f64) -> Option<(usize, usize)> {
        let col = ((x + WORLD_HALF_SIZE_M) / self.resolution).floor();
        let row = ((y + WORLD_HALF_SIZE_M) / self.resolution).floor();
        if col < 0.0 || row < 0.0 || col >= self.side as f64 || row >= self.side as f64 {
            return None;
        }
        let i = row as usize * self.side + col as usize;
        let condition = if self.icy_zone[i] {
            condition::ICY
        } else if self.raining && self.wet_zone[i] {
            condition::WET
        } else {
            condition::DRY
        };
        Some((usize::from(self.classes[i]), usize::from(condition)))
    }

    /// The truth header for stamp `stamp_ns`.
    pub fn truth_header(&self, stamp_ns: u64, rain_started_ns: u64) -> TruthHeader {
        TruthHeader {
            version: terraspec_ipc::IPC_VERSION,
            resolution: self.resolution as f32,
            origin_x: -WORLD_HALF_SIZE_M,
            origin_y: -WORLD_HALF_SIZE_M,
            width: self.side as u32,
            height: self.side as u32,
            stamp_ns,
            rain_started_ns,
        }
    }

    /// Number of truth cells.
    pub fn cell_count(&self) -> usize {
        self.side * self.side
    }

    /// Writes the truth of every cell; `class_ids` maps tile classes to model class ids.
    pub fn write_truth(&self, tiles: &TileSet, class_ids: &[u8], out: &mut [TruthCell]) {
        for (i, t) in out.iter_mut().enumerate() {
            let (x, y) = Self::centre_of(self.resolution, i % self.side, i / self.side);
            let (class, cond) = self.surface_at(x, y).expect("inside the world");
            *t = TruthCell {
                class_id: class_ids[class],
                condition: cond as u8,
                reserved: [0; 2],
                friction: tiles.tile_at(class, cond, x, y).friction,
            };
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_icy_zone_is_icy_before_and_after_the_rain_and_the_rest_of_the_west_stays_dry() {
        let mut world = World::generate(8, 0, 0.25, 1);
        for raining in [false, true] {
            if raining {
                world.start_rain();
            }
            assert_eq!(world.surface_at(ICE_CENTRE.0, ICE_CENTRE.1).map(|s| s.1), Some(usize::from(condition::ICY)));
            assert_eq!(world.surface_at(-20.0, 10.0).map(|s| s.1), Some(usize::from(condition::DRY)));
        }
        let wet = world.surface_at(10.0, 5.0).map(|s| s.1);
        assert_eq!(wet, Some(usize::from(condition::WET)));
    }
}
