//! The ground tiles of `assets/`: RGB textures per (class, condition, variant), with the
//! true friction each one was rendered from (`assets/manifest.json`).
//!
//! Manifest version 1 has one tile per (class, condition); version 2 has `variants` of
//! each (field `variant` per tile, 0..V-1), and the world picks one per square metre, so a
//! class does not look the same everywhere. Its optional `unseen_classes` are materials no
//! model was trained on (`terraspec demo --unseen` lays them out).

use std::path::{Path, PathBuf};

use anyhow::{bail, Context};
use serde::Deserialize;
use terraspec_core::colour::mean_luminance;
use terraspec_ipc::frame::{meta_flags, CameraMetadata};

#[derive(Debug, Deserialize)]
struct ManifestTile {
    class: String,
    condition: String,
    #[serde(default)]
    variant: usize,
    file: String,
    friction: f32,
    #[serde(default)]
    meta: Option<TileMeta>,
    /// The true reflectance spectrum it was rendered from, on the manifest's wavelengths.
    #[serde(default)]
    spectrum: Vec<f32>,
}

/// The exposure a tile was rendered at, as `make-assets` records it.
#[derive(Debug, Deserialize)]
struct TileMeta {
    exposure_s: f32,
    analog_gain: f32,
    digital_gain: f32,
    wb_gains: [f32; 3],
}

impl TileMeta {
    fn to_camera(&self) -> CameraMetadata {
        CameraMetadata {
            valid: meta_flags::ALL,
            exposure_s: self.exposure_s,
            analog_gain: self.analog_gain,
            digital_gain: self.digital_gain,
            wb_gains: self.wb_gains,
            reserved: 0,
        }
    }
}

#[derive(Debug, Deserialize)]
struct Manifest {
    version: u32,
    tile_size_m: f64,
    #[serde(default = "one")]
    variants: usize,
    classes: Vec<String>,
    #[serde(default)]
    unseen_classes: Vec<String>,
    #[serde(default)]
    wavelengths_nm: Vec<f32>,
    tiles: Vec<ManifestTile>,
}

fn one() -> usize {
    1
}

/// One decoded tile.
#[derive(Debug, Clone)]
pub struct Tile {
    /// Side (px).
    pub px: usize,
    /// RGB8 pixels, row-major, `px × px`.
    pub rgb: Vec<u8>,
    /// True friction coefficient.
    pub friction: f32,
    /// The exposure it was rendered at (None in a manifest without `meta`).
    pub meta: Option<CameraMetadata>,
    /// Mean of its true reflectance over the visible bands, 400–700 nm (None in a manifest
    /// without spectra).
    pub reflectance: Option<f64>,
    /// Factor on its linear light when rendered (1: as rendered; [`TileSet::share_light`]).
    pub light: f64,
    /// Index among the set's tiles (0..[`TileSet::tile_count`]).
    pub id: usize,
}

/// Every tile, indexed by class and condition.
#[derive(Debug, Clone)]
pub struct TileSet {
    /// Trained class names in the order the tiles are indexed by.
    pub classes: Vec<String>,
    /// Unseen class names; their tiles are indexed after the trained classes'.
    pub unseen_classes: Vec<String>,
    /// Ground covered by one tile (m).
    pub tile_size_m: f64,
    /// `[class][condition][variant]`, trained classes then unseen ones.
    tiles: Vec<[Vec<Tile>; 3]>,
}

impl TileSet {
    /// Loads `dir/manifest.json` and every tile it names.
    pub fn load(dir: &Path) -> anyhow::Result<TileSet> {
        let path = dir.join("manifest.json");
        let text = std::fs::read_to_string(&path).with_context(|| format!("cannot read {}", path.display()))?;
        let manifest: Manifest =
            serde_json::from_str(&text).with_context(|| format!("{} is not a tile manifest", path.display()))?;
        if !(1..=2).contains(&manifest.version) {
            bail!("{}: manifest version {} (this terraspec reads 1 and 2)", path.display(), manifest.version);
        }
        if manifest.variants == 0 || (manifest.version == 1 && manifest.variants != 1) {
            bail!("{}: {} variants per tile", path.display(), manifest.variants);
        }
        let mut tiles = Vec::with_capacity(manifest.classes.len() + manifest.unseen_classes.len());
        for class in manifest.classes.iter().chain(&manifest.unseen_classes) {
            let load = |condition: &str| -> anyhow::Result<Vec<Tile>> {
                (0..manifest.variants)
                    .map(|variant| {
                        let entry = manifest
                            .tiles
                            .iter()
                            .find(|t| &t.class == class && t.condition == condition && t.variant == variant)
                            .with_context(|| {
                                format!("{}: no {condition} tile {variant} for class {class}", path.display())
                            })?;
                        let meta = entry.meta.as_ref().map(TileMeta::to_camera);
                        if meta.is_some_and(|m| !m.is_valid()) {
                            bail!("{}: tile {} has implausible camera metadata", path.display(), entry.file);
                        }
                        let reflectance = visible_mean(&manifest.wavelengths_nm, &entry.spectrum);
                        decode(&dir.join(&entry.file), entry.friction, meta, reflectance)
                    })
                    .collect()
            };
            tiles.push([load("dry")?, load("wet")?, load("icy")?]);
        }
        for (id, tile) in tiles.iter_mut().flatten().flatten().enumerate() {
            tile.id = id;
        }
        Ok(TileSet {
            classes: manifest.classes,
            unseen_classes: manifest.unseen_classes,
            tile_size_m: manifest.tile_size_m,
            tiles,
        })
    }

    /// The tile of class `class` (trained, or `class_count() + u` for unseen class u) in condition `condition` (a [`terraspec_ipc::truth::condition`]
    /// value) laid at map-frame point (x, y): each tile-sized square of ground takes one
    /// variant, chosen by a hash of the square so neighbours differ.
    pub fn tile_at(&self, class: usize, condition: usize, x: f64, y: f64) -> &Tile {
        let variants = &self.tiles[class][condition];
        let (i, j) = ((x / self.tile_size_m).floor() as i64, (y / self.tile_size_m).floor() as i64);
        let h = (i as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15) ^ (j as u64).wrapping_mul(0xC2B2_AE3D_27D4_EB4F);
        &variants[((h ^ (h >> 29)) % variants.len() as u64) as usize]
    }

    /// One light for every condition of a surface: each wet and icy tile's linear light is
    /// scaled so that its mean luminance over its dry tile's (same class and variant) is
    /// the ratio of their true visible reflectances. `make-assets` rendered each tile under
    /// its own light (and wet ones with their glare), so as rendered a surface's wet tile is
    /// 0.66 to 2.15 times as bright as its dry one where water alone makes it 0.62 to 0.74
    /// (33 surfaces of the shipped assets): with one light per site, as on a robot, a
    /// cell's change in brightness is the water's. Fails, naming the class, condition and
    /// variant, on a manifest without spectra.
    pub fn share_light(&mut self) -> anyhow::Result<()> {
        let names = self.classes.iter().chain(&self.unseen_classes);
        for (surface, class) in self.tiles.iter_mut().zip(names) {
            let [dry, wet, icy] = surface;
            for (variant, base) in dry.iter().enumerate() {
                let base_luminance = mean_luminance(&base.rgb);
                for (condition, tile) in [("wet", &mut wet[variant]), ("icy", &mut icy[variant])] {
                    let at = format!("{class} {condition} tile {variant}");
                    let (Some(r0), Some(r)) = (base.reflectance, tile.reflectance) else {
                        bail!("{at} or its dry tile has no spectrum in the manifest: no light to share");
                    };
                    let luminance = mean_luminance(&tile.rgb);
                    if !(r0 > 0.0 && luminance > 0.0 && base_luminance > 0.0) {
                        bail!("{at}: a zero reflectance or a black tile has no light to share");
                    }
                    tile.light = (r / r0) / (luminance / base_luminance);
                }
            }
        }
        Ok(())
    }

    /// Every tile, in [`Tile::id`] order.
    pub fn tiles(&self) -> impl Iterator<Item = &Tile> {
        self.tiles.iter().flatten().flatten()
    }

    /// Number of tiles.
    pub fn tile_count(&self) -> usize {
        self.tiles().count()
    }

    /// Number of trained classes.
    pub fn class_count(&self) -> usize {
        self.classes.len()
    }

    /// Number of unseen classes (indexed from [`Self::class_count`] on).
    pub fn unseen_count(&self) -> usize {
        self.unseen_classes.len()
    }
}

fn decode(
    path: &PathBuf,
    friction: f32,
    meta: Option<CameraMetadata>,
    reflectance: Option<f64>,
) -> anyhow::Result<Tile> {
    let img = image::open(path).with_context(|| format!("cannot decode tile {}", path.display()))?.to_rgb8();
    if img.width() != img.height() || img.width() == 0 {
        bail!("tile {} is {}x{}, expected a non-empty square", path.display(), img.width(), img.height());
    }
    Ok(Tile { px: img.width() as usize, rgb: img.into_raw(), friction, meta, reflectance, light: 1.0, id: 0 })
}

/// Mean of `spectrum` over the bands of `wavelengths_nm` in 400–700 nm (None when the
/// two do not match or no band is visible).
fn visible_mean(wavelengths_nm: &[f32], spectrum: &[f32]) -> Option<f64> {
    if wavelengths_nm.len() != spectrum.len() {
        return None;
    }
    let (sum, bands) = wavelengths_nm
        .iter()
        .zip(spectrum)
        .filter(|(w, _)| (400.0..=700.0).contains(*w))
        .fold((0.0, 0usize), |(sum, n), (_, r)| (sum + f64::from(*r), n + 1));
    (bands > 0).then(|| sum / bands as f64)
}

/// The shipped assets folder: `TERRASPEC_ASSETS`, else `assets/` in the working directory,
/// else the one in the source tree this binary was built from.
pub fn default_assets_dir() -> PathBuf {
    if let Some(dir) = std::env::var_os("TERRASPEC_ASSETS") {
        return PathBuf::from(dir);
    }
    let local = PathBuf::from("assets");
    if local.join("manifest.json").is_file() {
        return local;
    }
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../assets")
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_manifest_without_spectra_has_no_light_to_share() {
        let dir = std::env::temp_dir().join(format!("terraspec-tiles-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let assets = default_assets_dir();
        let text = std::fs::read_to_string(assets.join("manifest.json")).unwrap();
        let mut manifest: serde_json::Value = serde_json::from_str(&text).unwrap();
        for tile in manifest["tiles"].as_array_mut().unwrap() {
            tile.as_object_mut().unwrap().remove("spectrum");
            let file = tile["file"].as_str().unwrap().to_string();
            std::fs::copy(assets.join(&file), dir.join(&file)).unwrap();
        }
        std::fs::write(dir.join("manifest.json"), manifest.to_string()).unwrap();
        let mut tiles = TileSet::load(&dir).expect("spectra are optional for rendering");
        let err = tiles.share_light().expect_err("no spectra, no shared light");
        assert!(err.to_string().contains("no spectrum"), "{err}");
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
