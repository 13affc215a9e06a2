//! A planner that applies keyframes and updates keeps the daemon's map: ten minutes of
//! driving at 10 frames a second, with turns, window shifts in every direction and jumps
//! that reset the map, published through the real services and read back by
//! `terraspec_ipc::replica::MapReplica`.
//!
//! At every keyframe the replica built from the previous keyframe and the updates since is
//! compared with the keyframe, before it is applied: every cell the frame just changed is
//! equal byte for byte, every other cell equal except its friction std and STALE flag (a
//! keyframe refreshes those as the cell ages), and every spectrum equal.

#[path = "support/synthetic_model.rs"]
mod support;

use support::synthetic_model;
use terraspec_core::config::raw::{RawFusion, RawMap};
use terraspec_ipc::map::MapHeader;
use terraspec_ipc::replica::{Applied, MapReplica};
use terraspec_ipc::services::ServiceNames;
use terraspec_ipc::transport;
use terraspec_map::cell::{FusionParams, Observation};
use terraspec_map::terrain_map::TerrainMap;
use terraspecd::output::iceoryx2_sink::Iceoryx2Sink;
use terraspecd::output::outputs::{Moment, Outputs, Sent};
use terraspecd::output::snapshot::MapShape;

const BANDS: usize = 6;
const CLASSES: usize = 3;
/// Ten minutes at 10 frames a second.
const FRAMES: u64 = 6000;
const FRAME_NS: u64 = 100_000_000;
const KEYFRAME_EVERY: u64 = 10;

/// xorshift, so the drive is the same on every run.
struct Rng(u64);

impl Rng {
    fn next(&mut self) -> u64 {
        self.0 ^= self.0 << 13;
        self.0 ^= self.0 >> 7;
        self.0 ^= self.0 << 17;
        self.0
    }
    fn unit(&mut self) -> f32 {
        (self.next() >> 40) as f32 / (1u64 << 24) as f32
    }
}

#[test]
fn a_planner_applying_updates_keeps_the_daemons_map_through_ten_minutes_with_resets() {
    let info = synthetic_model(BANDS, CLASSES);
    let cfg = RawMap { resolution: 0.25, width: 48, height: 40 };
    let mut map = TerrainMap::new(&cfg, BANDS);
    let params = FusionParams::from(&RawFusion::default());
    let prefix = format!("replica-{}", std::process::id());
    let node = transport::create_node(terraspec_ipc::publisher::DAEMON_NODE).unwrap();
    let names = ServiceNames::new(&prefix);
    let sink = Iceoryx2Sink::open(&node, &names, map.window().len(), &info).unwrap();
    let mut outputs = Outputs::new(&info, MapShape::of(&map, &info), 77).with(Box::new(sink));
    let keyframes = transport::map(&node, &names.map()).unwrap().subscriber_builder().create().unwrap();
    let spectra = transport::spectra(&node, &names.spectra()).unwrap().subscriber_builder().create().unwrap();
    let updates = transport::updates(&node, &names.updates()).unwrap().subscriber_builder().create().unwrap();

    let mut replica = MapReplica::new();
    let c_prefix = std::ffi::CString::new(prefix.clone()).unwrap();
    // SAFETY: a NUL-terminated string; closed at the end.
    let c_map = unsafe { terraspec_capi::terraspec_map_open(c_prefix.as_ptr()) };
    assert!(!c_map.is_null());
    let (mut c_compared, mut rows) = (0u64, Vec::new());
    let mut rng = Rng(0x2545f4914f6cdd1d);
    let (mut x, mut y, mut heading) = (0.0f64, 0.0f64, 0.0f64);
    let mut changed_this_frame = vec![false; map.window().len()];
    let (mut compared, mut resets, mut updates_applied) = (0u64, 0u64, 0u64);
    let mut spectrum = vec![0.0f32; BANDS];
    let mut probs = vec![0.0f32; CLASSES];
    for frame in 0..FRAMES {
        let stamp = 1_000_000_000 + frame * FRAME_NS;
        // Drive at 1.5 m/s, turning now and then; every 1,000 frames a relocalisation jump.
        heading += (rng.unit() as f64 - 0.5) * 0.2;
        if frame % 1000 == 999 {
            (x, y) = (x + 500.0, y - 300.0);
        } else {
            (x, y) = (x + 0.15 * heading.cos(), y + 0.15 * heading.sin());
        }
        map.recentre(x, y);
        let origin = map.window().origin();
        for _ in 0..48 {
            let cell = (origin.0 + (rng.next() % 48) as i64, origin.1 + (rng.next() % 40) as i64);
            spectrum.iter_mut().for_each(|s| *s = 0.1 + 0.5 * rng.unit());
            probs.iter_mut().for_each(|p| *p = 0.05 + rng.unit());
            let total: f32 = probs.iter().sum();
            probs.iter_mut().for_each(|p| *p /= total);
            let obs = Observation {
                stamp_ns: stamp,
                quality: 0.2 + 0.8 * rng.unit(),
                spectrum: &spectrum,
                class_probs: &probs,
                condition_probs: &[0.6, 0.3, 0.1],
                friction_mean: 0.3 + 0.5 * rng.unit(),
                friction_log_var: -5.0,
                embedding: &[],
            };
            map.fuse(cell, &obs, &params, &info.novelty, None);
        }
        map.stamp_ns = stamp;
        changed_this_frame.fill(false);
        for slot in map.changed_slots() {
            changed_this_frame[slot] = true;
        }
        let at = Moment { now_ns: stamp, wall_ns: terraspec_ipc::wall_ns(), stale_after_ns: u64::MAX, params: &params };
        let sent = outputs.publish_changes(&mut map, at);
        resets += u64::from(sent == Sent::ResetAndKeyframe);
        let keyframe_due = frame.is_multiple_of(KEYFRAME_EVERY);
        if keyframe_due {
            outputs.publish_keyframe(&mut map, at);
        }

        assert_eq!(outputs.failures(), 0, "frame {frame}: a message was not sent");
        // The planner: updates first (they may overtake a keyframe), then keyframes.
        while let Some(u) = updates.receive().unwrap() {
            let applied = replica.apply_update(u.user_header(), u.payload());
            assert_ne!(applied, Applied::Rejected, "frame {frame}");
            updates_applied += u64::from(applied == Applied::Update);
        }
        while let Some(k) = keyframes.receive().unwrap() {
            let header: MapHeader = *k.user_header();
            if replica.is_valid() && sent == Sent::Update {
                let mine = replica.cells();
                for (i, (got, want)) in mine.iter().zip(k.payload()).enumerate() {
                    if changed_this_frame[i] {
                        assert_eq!(got, want, "frame {frame}, changed cell {i}");
                    } else {
                        assert!(got.same_but_age(want), "frame {frame}, cell {i}: {got:?} vs {want:?}");
                    }
                }
                compared += 1;
            }
            assert_eq!(replica.apply_keyframe(&header, k.payload()), Applied::Keyframe, "frame {frame}");
        }
        while let Some(s) = spectra.receive().unwrap() {
            if replica.is_valid() {
                let before: Vec<f32> =
                    (0..map.window().len()).flat_map(|i| replica.spectrum(i).unwrap_or(&[]).to_vec()).collect();
                if !before.is_empty() && sent == Sent::Update {
                    assert_eq!(before, s.payload(), "frame {frame}: spectra from updates differ from the keyframe");
                }
                assert_eq!(replica.apply_spectra(s.user_header(), s.payload()), Applied::Keyframe);
            }
        }
        assert!(replica.is_valid() || !keyframe_due, "frame {frame}: the replica lost the map");
        if replica.is_valid() {
            let (mut header, mut cells, mut count) = (MapHeader::default(), std::ptr::null(), 0usize);
            // SAFETY: `c_map` is open and the out-pointer is writable.
            assert_eq!(unsafe { terraspec_capi::terraspec_map_latest(c_map, &mut header) }, 0, "frame {frame}");
            // SAFETY: as above, for both out-pointers.
            assert_eq!(unsafe { terraspec_capi::terraspec_map_cells(c_map, &mut cells, &mut count) }, 0);
            // SAFETY: the cells stay valid until the next call on `c_map`, and are copied before it.
            let c_cells = unsafe { std::slice::from_raw_parts(cells, count) }.to_vec();
            replica.row_major(&mut rows);
            assert_eq!(header.sequence, replica.header().unwrap().sequence, "frame {frame}");
            assert!(c_cells == rows, "frame {frame}: the C ABI's row-major cells differ from the replica's");
            c_compared += 1;
        }
    }
    // SAFETY: open, not used afterwards.
    unsafe { terraspec_capi::terraspec_map_close(c_map) };
    assert!(c_compared > 5000, "{c_compared} frames compared through the C ABI");
    eprintln!("{compared} keyframes compared, {updates_applied} updates applied, {resets} resets");
    assert!(compared > 500 && resets >= 5 && updates_applied > 5000);
}
