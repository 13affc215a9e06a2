//! Renders camera frames of the synthetic world with the daemon's own camera model: each
//! pixel's ray meets the ground, whose material tile gives the colour; then shading and
//! sensor noise.
//!
//! Each tile was rendered at its own exposure (`make-assets` metered its ground under its
//! own light), so the world is ground lit in patches, like sun and shade. A camera exposes
//! a frame once: the renderer re-exposes every tile's pixels to the frame's exposure E
//! (linear sRGB scaled by E / E_tile and by the tile's light, 1 unless
//! [`TileSet::share_light`] set it; clipped), so the metadata a frame reports is the one
//! its pixels were made with. E is auto-exposure's: the geometric mean of the tiles'
//! exposures over a metering grid of earlier frames, converging over
//! [`AE_TIME_CONSTANT_S`] ([`AutoExposure`]). A tile lit brighter than the frame's mean
//! comes out brighter, and may clip, as sunlit ground beside shade does.

use terraspec_core::colour::srgb_to_linear;
use terraspec_core::geometry::{Camera, FlatGround, Ground, Rigid};
use terraspec_ipc::frame::CameraMetadata;

use crate::tiles::TileSet;
use crate::world::{Rng, World};

/// Colour where a ray misses the ground (sky or beyond the world).
const SKY: [u8; 3] = [150, 180, 215];
/// Standard deviation of the per-pixel sensor noise (8-bit levels).
const NOISE_LEVELS: f64 = 2.0;
/// The metering grid samples every this many pixels along rows and columns.
const METER_STEP_PX: usize = 16;

/// Renders frames into RGB8 buffers.
pub struct Renderer {
    camera: Camera,
    rays: Vec<[f64; 3]>,
    rng: Rng,
    /// Per tile, its 8-bit values re-exposed to the frame's exposure.
    exposed: Vec<[u8; 256]>,
    /// The exposure product `exposed` was built for (None: as rendered).
    exposed_for: Option<f64>,
}

impl Renderer {
    /// A renderer for `camera`; viewing rays are computed once.
    pub fn new(camera: Camera, seed: u64) -> Renderer {
        let (w, h) = (camera.width as usize, camera.height as usize);
        let rays = (0..w * h).map(|i| camera.ray([(i % w) as f64, (i / w) as f64])).collect();
        Renderer { camera, rays, rng: Rng::new(seed), exposed: Vec::new(), exposed_for: None }
    }

    /// Width and height (px).
    pub fn size(&self) -> (usize, usize) {
        (self.camera.width as usize, self.camera.height as usize)
    }

    /// Renders the view of a camera at `cam_in_map`, exposed at `exposure` (tiles as
    /// rendered when it has no exposure time), into `out` (RGB8, tight rows); returns what
    /// the frame metered ([`CameraMetadata::NONE`] when no metered pixel sees a tile with
    /// metadata), for the next frame's exposure.
    pub fn render(
        &mut self,
        world: &World,
        tiles: &TileSet,
        cam_in_map: &Rigid,
        exposure: &CameraMetadata,
        out: &mut [std::mem::MaybeUninit<u8>],
    ) -> CameraMetadata {
        self.expose(tiles, exposure);
        let scale = 1.0 / tiles.tile_size_m;
        let width = self.camera.width as usize;
        let mut meter = Meter::default();
        for (i, (ray, px)) in self.rays.iter().zip(out.chunks_exact_mut(3)).enumerate() {
            let dir = cam_in_map.rotate(*ray);
            let hit = FlatGround::ZERO.intersect(cam_in_map.t, dir).and_then(|p| {
                world.surface_at(p[0], p[1]).map(|(class, cond)| (p, tiles.tile_at(class, cond, p[0], p[1])))
            });
            let rgb = hit.map_or(SKY, |(p, tile)| {
                let (u, v) = ((p[0] * scale).rem_euclid(1.0), 1.0 - (p[1] * scale).rem_euclid(1.0));
                let (col, row) = (
                    ((u * tile.px as f64) as usize).min(tile.px - 1),
                    ((v * tile.px as f64) as usize).min(tile.px - 1),
                );
                let (o, lut) = ((row * tile.px + col) * 3, &self.exposed[tile.id]);
                [lut[usize::from(tile.rgb[o])], lut[usize::from(tile.rgb[o + 1])], lut[usize::from(tile.rgb[o + 2])]]
            });
            if (i % width).is_multiple_of(METER_STEP_PX) && (i / width).is_multiple_of(METER_STEP_PX) {
                if let Some(meta) = hit.and_then(|(_, tile)| tile.meta) {
                    meter.add(&meta);
                }
            }
            let noise = self.rng.normal() * NOISE_LEVELS;
            for (dst, c) in px.iter_mut().zip(rgb) {
                dst.write((f64::from(c) + noise).round().clamp(0.0, 255.0) as u8);
            }
        }
        meter.frame()
    }

    /// Builds each tile's re-exposure table for `exposure`, unless already built for it.
    fn expose(&mut self, tiles: &TileSet, exposure: &CameraMetadata) {
        let frame = exposure.exposure_product();
        if frame == self.exposed_for && self.exposed.len() == tiles.tile_count() {
            return;
        }
        self.exposed = tiles
            .tiles()
            .map(|t| {
                let gain = match (frame, t.meta.and_then(|m| m.exposure_product())) {
                    (Some(frame), Some(tile)) => frame / tile,
                    _ => 1.0,
                };
                reexposure_table(gain * t.light)
            })
            .collect();
        self.exposed_for = frame;
    }
}

/// 8-bit sRGB values re-exposed by `gain`: decoded to linear, scaled, clipped at white,
/// encoded again.
fn reexposure_table(gain: f64) -> [u8; 256] {
    let encode = |l: f64| if l <= 0.003_130_8 { 12.92 * l } else { 1.055 * l.powf(1.0 / 2.4) - 0.055 };
    std::array::from_fn(|v| (encode((srgb_to_linear(v as u8) * gain).min(1.0)) * 255.0).round() as u8)
}

/// Time constant of the reported exposure's convergence to what the frame meters (s):
/// auto-exposure settles over a fraction of a second rather than jumping frame to frame.
pub const AE_TIME_CONSTANT_S: f64 = 0.5;

/// A camera's exposure: what it metered, smoothed over time in log2.
#[derive(Debug, Default)]
pub struct AutoExposure {
    /// The log2 values and their `valid` bits, once a frame was metered.
    state: Option<([f64; 6], u32)>,
}

impl AutoExposure {
    /// The exposure the next frame is taken (and reported) at; none before a frame was metered.
    pub fn current(&self) -> CameraMetadata {
        self.state.map_or(CameraMetadata::NONE, |(logs, valid)| from_logs(&logs, valid))
    }

    /// Moves the exposure toward `metered`, a frame period `period_s` after the last; the
    /// first metered frame sets it. Unmetered frames leave it.
    pub fn update(&mut self, metered: &CameraMetadata, period_s: f64) -> CameraMetadata {
        if metered.valid != 0 {
            let target = to_logs(metered);
            let alpha = 1.0 - (-period_s / AE_TIME_CONSTANT_S).exp();
            let logs = match self.state {
                None => target,
                Some((mut logs, _)) => {
                    logs.iter_mut().zip(target).for_each(|(l, t)| *l += alpha * (t - *l));
                    logs
                }
            };
            self.state = Some((logs, metered.valid));
        }
        self.current()
    }
}

fn to_logs(m: &CameraMetadata) -> [f64; 6] {
    [m.exposure_s, m.analog_gain, m.digital_gain, m.wb_gains[0], m.wb_gains[1], m.wb_gains[2]]
        .map(|v| f64::from(v).log2())
}

fn from_logs(logs: &[f64; 6], valid: u32) -> CameraMetadata {
    let v = |k: usize| logs[k].exp2() as f32;
    CameraMetadata {
        valid,
        exposure_s: v(0),
        analog_gain: v(1),
        digital_gain: v(2),
        wb_gains: [v(3), v(4), v(5)],
        reserved: 0,
    }
}

/// Sums of the log2 of metered exposures, for their geometric mean.
#[derive(Default)]
struct Meter {
    samples: u32,
    /// log2 of exposure time, analog gain, digital gain and the three white-balance gains.
    logs: [f64; 6],
    valid: u32,
}

impl Meter {
    fn add(&mut self, m: &CameraMetadata) {
        for (sum, v) in self.logs.iter_mut().zip(to_logs(m)) {
            *sum += v;
        }
        self.valid = if self.samples == 0 { m.valid } else { self.valid & m.valid };
        self.samples += 1;
    }

    fn frame(&self) -> CameraMetadata {
        if self.samples == 0 || self.valid == 0 {
            return CameraMetadata::NONE;
        }
        from_logs(&self.logs.map(|l| l / f64::from(self.samples)), self.valid)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use terraspec_ipc::frame::meta_flags;

    fn meta(exposure_s: f32, wb_r: f32) -> CameraMetadata {
        CameraMetadata { valid: meta_flags::ALL, exposure_s, wb_gains: [wb_r, 1.0, 1.0], ..CameraMetadata::NONE }
    }

    /// Mean luminance of `tile` as the renderer draws it (its light, no exposure change).
    fn drawn_luminance(tile: &crate::tiles::Tile) -> f64 {
        let lut = reexposure_table(tile.light);
        let drawn: Vec<u8> = tile.rgb.iter().map(|&c| lut[usize::from(c)]).collect();
        terraspec_core::colour::mean_luminance(&drawn)
    }

    #[test]
    fn with_a_shared_light_a_surface_is_drawn_as_bright_as_its_reflectance_says() {
        let mut tiles = TileSet::load(&crate::tiles::default_assets_dir()).expect("the shipped assets");
        // Per class: dry, wet and icy, each in its variants (`TileSet::tiles`'s order).
        let per_condition = tiles.tiles().count() / (tiles.class_count() + tiles.unseen_count()) / 3;
        let worst = |tiles: &TileSet| {
            let all: Vec<_> = tiles.tiles().collect();
            let mut worst = 0.0f64;
            for surface in all.chunks(3 * per_condition) {
                for v in 0..per_condition {
                    let dry = surface[v];
                    for other in [surface[per_condition + v], surface[2 * per_condition + v]] {
                        let drawn = drawn_luminance(other) / drawn_luminance(dry);
                        let physical = other.reflectance.unwrap() / dry.reflectance.unwrap();
                        worst = worst.max((drawn / physical).ln().abs());
                    }
                }
            }
            worst
        };
        // As rendered, a wet tile can be twice as bright as its dry one.
        let rendered = worst(&tiles);
        assert!(rendered > 0.5, "the rendered tiles already follow their reflectance ({rendered})");
        tiles.share_light().expect("the manifest has spectra");
        let shared = worst(&tiles);
        // Within 8-bit rounding and the few pixels a brighter tile clips.
        assert!(shared < 0.02, "relit tiles off their reflectance ratio by up to {shared}");
        assert!(tiles.tiles().any(|t| t.light != 1.0));
    }

    #[test]
    fn the_frame_reports_the_geometric_mean_of_what_it_metered() {
        let mut m = Meter::default();
        assert_eq!(m.frame(), CameraMetadata::NONE, "nothing metered, nothing reported");
        m.add(&meta(0.001, 2.0));
        m.add(&meta(0.004, 0.5));
        let f = m.frame();
        assert!((f.exposure_s - 0.002).abs() < 1e-7 && (f.wb_gains[0] - 1.0).abs() < 1e-6, "{f:?}");
        assert_eq!((f.valid, f.analog_gain), (meta_flags::ALL, 1.0));
        assert!(f.is_valid());
    }

    #[test]
    fn reexposure_scales_linear_light_and_clips_at_white() {
        let same = reexposure_table(1.0);
        assert!(same.iter().enumerate().all(|(v, &o)| o as usize == v), "gain 1 changes nothing");
        let brighter = reexposure_table(4.0);
        // Mid grey (sRGB 118 ≈ 18 % linear) two stops up is 72 % linear ≈ sRGB 222.
        assert!((i32::from(brighter[118]) - 222).abs() <= 1, "{}", brighter[118]);
        assert_eq!(brighter[255], 255);
        assert!(brighter.windows(2).all(|w| w[0] <= w[1]));
        assert_eq!(reexposure_table(0.25)[0], 0);
        assert!(reexposure_table(0.25)[222] < 125);
    }

    #[test]
    fn auto_exposure_converges_instead_of_jumping() {
        let mut ae = AutoExposure::default();
        assert_eq!(ae.update(&CameraMetadata::NONE, 0.1), CameraMetadata::NONE);
        assert_eq!(ae.update(&meta(0.001, 1.0), 0.1).exposure_s, 0.001, "the first frame as metered");
        // The scene turns two stops brighter: a tenth of a second closes 18 % of the gap
        // (in stops), one time constant 63 %.
        let after = ae.update(&meta(0.004, 1.0), 0.1).exposure_s;
        let closed = (after / 0.001).log2() / 2.0;
        assert!((closed - (1.0 - (-0.1f32 / AE_TIME_CONSTANT_S as f32).exp())).abs() < 1e-4, "{closed}");
        for _ in 0..4 {
            ae.update(&meta(0.004, 1.0), 0.1);
        }
        let settled = ae.update(&CameraMetadata::NONE, 0.1).exposure_s;
        assert!(((settled / 0.001).log2() / 2.0 - 0.632).abs() < 0.01, "an unmetered frame keeps the exposure");
    }
}
