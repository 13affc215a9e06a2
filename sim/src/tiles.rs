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
                        decode(&dir.join(&entry.file), entry.friction, meta)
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

fn decode(path: &PathBuf, friction: f32, meta: Option<CameraMetadata>) -> anyhow::Result<Tile> {
    let img = image::open(path).with_context(|| format!("cannot decode tile {}", path.display()))?.to_rgb8();
    if img.width() != img.height() || img.width() == 0 {
        bail!("tile {} is {}x{}, expected a non-empty square", path.display(), img.width(), img.height());
    }
    Ok(Tile { px: img.width() as usize, rgb: img.into_raw(), friction, meta, id: 0 })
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
