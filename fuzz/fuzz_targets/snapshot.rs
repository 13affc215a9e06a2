//! Any bytes as a snapshot file: the reader rejects them or restores a map; it never panics.
#![no_main]

use libfuzzer_sys::fuzz_target;
use terraspec_core::config::raw::RawMap;
use terraspec_map::terrain_map::TerrainMap;
use terraspecd::output::snapshot::{decode, MapShape};

fuzz_target!(|data: &[u8]| {
    let shape = MapShape {
        resolution: 0.5,
        width: 6,
        height: 4,
        bands: 3,
        classes: vec!["a".into(), "b".into()],
        model_id: [0; 16],
    };
    let mut map = TerrainMap::new(&RawMap { resolution: 0.5, width: 6, height: 4 }, 3);
    let _ = decode(data, &shape, &mut map);
});
