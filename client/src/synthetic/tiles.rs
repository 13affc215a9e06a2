//! The ground tiles of `assets/`: RGB textures per (class, condition, variant), with the
//! true friction each one was rendered from (`assets/manifest.json`).
//!
//! Manifest version 1 has one tile per (class, condition); version 2 has `variants` of
//! each (field `variant` per tile, 0..V-1), and the world picks one per square metre, so a
//! class does not look the same everywhere.

use std::path::{Path, PathBuf};

use anyhow::{bail, Context};
use serde::Deserialize;

#[derive(Debug, Deserialize)]
struct ManifestTile {
    class: String,
    condition: String,
    #[serde(default)]
    variant: usize,
    file: String,
    friction: f32,
}

#[derive(Debug, Deserialize)]
struct Manifest {
    version: u32,
    tile_size_m: f64,
    #[serde(default = "one")]
    variants: usize,
    classes: Vec<String>,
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
}

/// Every tile, indexed by class and condition.
#[derive(Debug, Clone)]
pub struct TileSet {
    /// Class names in the order the tiles are indexed by.
    pub classes: Vec<String>,
    /// Ground covered by one tile (m).
    pub tile_size_m: f64,
    /// `[class][condition][variant]`.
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
        let mut tiles = Vec::with_capacity(manifest.classes.len());
        for class in &manifest.classes {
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
                        decode(&dir.join(&entry.file), entry.friction)
                    })
                    .collect()
            };
            tiles.push([load("dry")?, load("wet")?, load("icy")?]);
        }
        Ok(TileSet { classes: manifest.classes, tile_size_m: manifest.tile_size_m, tiles })
    }

    /// The tile of class `class` in condition `condition` (a [`terraspec_ipc::truth::condition`]
    /// value) laid at map-frame point (x, y): each tile-sized square of ground takes one
    /// variant, chosen by a hash of the square so neighbours differ.
    pub fn tile_at(&self, class: usize, condition: usize, x: f64, y: f64) -> &Tile {
        let variants = &self.tiles[class][condition];
        let (i, j) = ((x / self.tile_size_m).floor() as i64, (y / self.tile_size_m).floor() as i64);
        let h = (i as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15) ^ (j as u64).wrapping_mul(0xC2B2_AE3D_27D4_EB4F);
        &variants[((h ^ (h >> 29)) % variants.len() as u64) as usize]
    }

    /// Number of classes.
    pub fn class_count(&self) -> usize {
        self.tiles.len()
    }
}

fn decode(path: &PathBuf, friction: f32) -> anyhow::Result<Tile> {
    let img = image::open(path).with_context(|| format!("cannot decode tile {}", path.display()))?.to_rgb8();
    if img.width() != img.height() || img.width() == 0 {
        bail!("tile {} is {}x{}, expected a non-empty square", path.display(), img.width(), img.height());
    }
    Ok(Tile { px: img.width() as usize, rgb: img.into_raw(), friction })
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
