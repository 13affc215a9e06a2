//! The ground tiles of `assets/`: one RGB texture per (class, condition), with the true
//! spectrum and friction each one was rendered from (`assets/manifest.json`).

use std::path::{Path, PathBuf};

use anyhow::{bail, Context};
use serde::Deserialize;

#[derive(Debug, Deserialize)]
struct ManifestTile {
    class: String,
    condition: String,
    file: String,
    friction: f32,
}

#[derive(Debug, Deserialize)]
struct Manifest {
    version: u32,
    tile_size_m: f64,
    classes: Vec<String>,
    tiles: Vec<ManifestTile>,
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
    tiles: Vec<[Tile; 3]>,
}

impl TileSet {
    /// Loads `dir/manifest.json` and every tile it names.
    pub fn load(dir: &Path) -> anyhow::Result<TileSet> {
        let path = dir.join("manifest.json");
        let text = std::fs::read_to_string(&path).with_context(|| format!("cannot read {}", path.display()))?;
        let manifest: Manifest =
            serde_json::from_str(&text).with_context(|| format!("{} is not a tile manifest", path.display()))?;
        if manifest.version != 1 {
            bail!("{}: manifest version {} (this terraspec reads 1)", path.display(), manifest.version);
        }
        let mut tiles = Vec::with_capacity(manifest.classes.len());
        for class in &manifest.classes {
            let load = |condition: &str| -> anyhow::Result<Tile> {
                let entry = manifest
                    .tiles
                    .iter()
                    .find(|t| &t.class == class && t.condition == condition)
                    .with_context(|| format!("{}: no {condition} tile for class {class}", path.display()))?;
                decode(&dir.join(&entry.file), entry.friction)
            };
            tiles.push([load("dry")?, load("wet")?, load("icy")?]);
        }
        Ok(TileSet { classes: manifest.classes, tile_size_m: manifest.tile_size_m, tiles })
    }

    /// The tile of class `class` in condition `condition` (a [`terraspec_ipc::truth::condition`] value).
    pub fn tile(&self, class: usize, condition: usize) -> &Tile {
        &self.tiles[class][condition]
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
