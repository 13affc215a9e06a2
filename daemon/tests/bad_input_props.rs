//! Property tests of the two parsers that read untrusted bytes: the config parser and the
//! snapshot reader. Whatever they are given, they return a value or a reason; they never
//! panic, and a reader never accepts a snapshot that was damaged.

use proptest::prelude::*;
use terraspec_core::config::raw::RawMap;
use terraspec_core::config::{Config, DEFAULT_CONFIG_TOML};
use terraspec_map::terrain_map::TerrainMap;
use terraspecd::output::snapshot::{decode, encode, MapShape};

const CASES: u32 = 100_000;

fn shape() -> MapShape {
    MapShape {
        resolution: 0.5,
        width: 6,
        height: 4,
        bands: 3,
        classes: vec!["a".into(), "b".into()],
        model_id: [3; 16],
    }
}

fn small_map() -> TerrainMap {
    TerrainMap::new(&RawMap { resolution: 0.5, width: 6, height: 4 }, 3)
}

/// Lines of the default config, so mutations stay close to real files.
fn config_lines() -> Vec<&'static str> {
    DEFAULT_CONFIG_TOML.lines().filter(|l| !l.trim_start().starts_with('#') && !l.trim().is_empty()).collect()
}

proptest! {
    #![proptest_config(ProptestConfig { cases: CASES, failure_persistence: None, ..ProptestConfig::default() })]

    #[test]
    fn config_parser_never_panics_and_names_a_key(
        picks in proptest::collection::vec(0usize..64, 0..12),
        junk in "[a-z_.=\\[\\]\" 0-9-]{0,24}",
        at in 0usize..12,
    ) {
        let lines = config_lines();
        let mut text: Vec<String> = picks.iter().map(|&i| lines[i % lines.len()].to_string()).collect();
        text.insert(at.min(text.len()), junk);
        match Config::parse(&text.join("\n"), None) {
            Ok(c) => prop_assert!(c.map.resolution > 0.0),
            Err(e) => prop_assert!(!e.key.is_empty() && !e.message.is_empty()),
        }
    }

    #[test]
    fn snapshot_reader_rejects_every_damaged_file(flip in 0usize..4096, bit in 0u8..8, cut in proptest::option::of(0usize..4096)) {
        let bytes = encode(&small_map(), &shape());
        let mut damaged = bytes.clone();
        match cut {
            Some(n) => damaged.truncate(n % bytes.len()),
            None => damaged[flip % bytes.len()] ^= 1 << bit,
        }
        let mut target = small_map();
        prop_assert!(decode(&damaged, &shape(), &mut target).is_err());
    }

    #[test]
    fn snapshot_reader_survives_arbitrary_bytes(bytes in proptest::collection::vec(any::<u8>(), 0..2048)) {
        let mut target = small_map();
        prop_assert!(decode(&bytes, &shape(), &mut target).is_err());
    }
}

#[test]
fn an_intact_snapshot_round_trips() {
    let mut map = small_map();
    map.sequence = 41;
    map.stamp_ns = 7;
    let mut target = small_map();
    decode(&encode(&map, &shape()), &shape(), &mut target).expect("intact snapshot");
    assert_eq!(target.sequence, 41);
    let other = MapShape { bands: 4, ..shape() };
    assert!(decode(&encode(&map, &shape()), &other, &mut small_map()).is_err());
}
