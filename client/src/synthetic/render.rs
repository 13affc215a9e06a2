//! Renders camera frames of the synthetic world with the daemon's own camera model: each
//! pixel's ray meets the ground, whose material tile gives the colour; then shading and
//! sensor noise.

use terraspecd::geometry::{Camera, FlatGround, Ground, Rigid};

use super::tiles::TileSet;
use super::world::{Rng, World};

/// Colour where a ray misses the ground (sky or beyond the world).
const SKY: [u8; 3] = [150, 180, 215];
/// Standard deviation of the per-pixel sensor noise (8-bit levels).
const NOISE_LEVELS: f64 = 2.0;

/// Renders frames into RGB8 buffers.
pub struct Renderer {
    camera: Camera,
    rays: Vec<[f64; 3]>,
    rng: Rng,
}

impl Renderer {
    /// A renderer for `camera`; viewing rays are computed once.
    pub fn new(camera: Camera, seed: u64) -> Renderer {
        let (w, h) = (camera.width as usize, camera.height as usize);
        let rays = (0..w * h).map(|i| camera.ray([(i % w) as f64, (i / w) as f64])).collect();
        Renderer { camera, rays, rng: Rng::new(seed) }
    }

    /// Width and height (px).
    pub fn size(&self) -> (usize, usize) {
        (self.camera.width as usize, self.camera.height as usize)
    }

    /// Renders the view of a camera at `cam_in_map` into `out` (RGB8, tight rows).
    pub fn render(
        &mut self,
        world: &World,
        tiles: &TileSet,
        cam_in_map: &Rigid,
        out: &mut [std::mem::MaybeUninit<u8>],
    ) {
        let scale = 1.0 / tiles.tile_size_m;
        for (ray, px) in self.rays.iter().zip(out.chunks_exact_mut(3)) {
            let dir = cam_in_map.rotate(*ray);
            let rgb = FlatGround::ZERO
                .intersect(cam_in_map.t, dir)
                .and_then(|p| world.surface_at(p[0], p[1]).map(|s| (p, s)))
                .map_or(SKY, |(p, (class, cond))| {
                    let tile = tiles.tile_at(class, cond, p[0], p[1]);
                    let (u, v) = ((p[0] * scale).rem_euclid(1.0), 1.0 - (p[1] * scale).rem_euclid(1.0));
                    let (col, row) = (
                        ((u * tile.px as f64) as usize).min(tile.px - 1),
                        ((v * tile.px as f64) as usize).min(tile.px - 1),
                    );
                    let o = (row * tile.px + col) * 3;
                    [tile.rgb[o], tile.rgb[o + 1], tile.rgb[o + 2]]
                });
            let noise = self.rng.normal() * NOISE_LEVELS;
            for (dst, c) in px.iter_mut().zip(rgb) {
                dst.write((f64::from(c) + noise).round().clamp(0.0, 255.0) as u8);
            }
        }
    }
}
