//! The condition estimator on a simulated site, through the map's public API: a head
//! whose errors are heavy-tailed (Student-t₃ view noise) and biased per cell (a fixed
//! offset, so a cell's views share their error), brightness under a camera whose exposure
//! swings, wheels that feel ice.

use terraspec_core::config::raw::{RawCondition, RawFusion, RawMap};
use terraspec_ipc::map::{condition_evidence, Cell};
use terraspec_map::cell::{FusionParams, Observation};
use terraspec_map::condition::ConditionLayer;
use terraspec_map::contact::ContactMeasurement;
use terraspec_map::novelty::Novelty;
use terraspec_map::terrain_map::TerrainMap;
use terraspec_sim::world::Rng;

const DRY: usize = 0;
const WET: usize = 1;
const ICY: usize = 2;
const BANDS: usize = 8;
const FRAME_NS: u64 = 100_000_000;
/// The site: world cells 0..SIDE in x and y (0.25 m each: 10 m square).
const SIDE: i64 = 40;

/// Student-t₃ draws from the simulator's seeded generator.
trait StudentT {
    fn normal32(&mut self) -> f32;
    fn student3(&mut self) -> f32;
}

impl StudentT for Rng {
    fn normal32(&mut self) -> f32 {
        self.normal() as f32
    }

    fn student3(&mut self) -> f32 {
        let chi2: f32 = (0..3).map(|_| self.normal32().powi(2)).sum();
        self.normal32() / (chi2 / 3.0).sqrt()
    }
}

/// A site of 1 m tiles of four materials, every cell's condition, and the map observing it.
struct Site {
    rng: Rng,
    map: TerrainMap,
    params: FusionParams,
    truth: Vec<usize>,
    bias: Vec<[f32; 3]>,
    stamp_ns: u64,
    exposure_swing: bool,
}

fn names() -> Vec<String> {
    ["dry", "wet", "icy"].iter().map(|s| s.to_string()).collect()
}

impl Site {
    fn new(seed: u64, raw: &RawCondition) -> Site {
        let cfg = RawMap::default();
        let layer = ConditionLayer::new(raw, &names(), cfg.width as usize, cfg.height as usize, cfg.resolution);
        let mut map = TerrainMap::new(&cfg, BANDS).with_conditions(layer);
        map.recentre(5.0, 5.0);
        let mut rng = Rng::new(seed);
        let bias =
            (0..SIDE * SIDE).map(|_| [0.6 * rng.normal32(), 0.6 * rng.normal32(), 0.6 * rng.normal32()]).collect();
        Site {
            rng,
            map,
            params: FusionParams::from(&RawFusion::default()),
            truth: vec![DRY; (SIDE * SIDE) as usize],
            bias,
            stamp_ns: 1_000_000_000,
            exposure_swing: false,
        }
    }

    fn index(c: (i64, i64)) -> usize {
        (c.1 * SIDE + c.0) as usize
    }

    fn material(c: (i64, i64)) -> usize {
        ((c.0 / 4 + c.1 / 4) % 4) as usize
    }

    /// One frame seeing each cell that `visible` admits with probability 0.5.
    fn frame(&mut self, visible: impl Fn((i64, i64)) -> bool) {
        self.stamp_ns += FRAME_NS;
        let exposure = if self.exposure_swing { 2f32.powf(2.0 * self.rng.uniform() as f32 - 1.0) } else { 1.0 };
        let novelty = Novelty::Prototypes(Vec::new());
        for y in 0..SIDE {
            for x in 0..SIDE {
                if !visible((x, y)) || self.rng.uniform() < 0.5 {
                    continue;
                }
                let c = (x, y);
                let truth = self.truth[Self::index(c)];
                let bias = self.bias[Self::index(c)];
                let mut logits = [0.0f32; 3];
                for (k, l) in logits.iter_mut().enumerate() {
                    *l = bias[k] + 0.7 * self.rng.student3() + if k == truth { 1.2 } else { 0.0 };
                }
                let top = logits.iter().copied().fold(f32::NEG_INFINITY, f32::max);
                let e: Vec<f32> = logits.iter().map(|l| (l - top).exp()).collect();
                let total: f32 = e.iter().sum();
                let conditions: Vec<f32> = e.iter().map(|v| v / total).collect();
                let albedo = 0.15 + 0.05 * Self::material(c) as f32;
                let film = [1.0, (-0.38f32).exp(), 0.87f32.exp()][truth];
                let brightness = albedo * film * exposure * (1.0 + 0.1 * self.rng.normal32());
                let spectrum = [brightness; BANDS];
                let mut classes = [0.05f32; 4];
                classes[Self::material(c)] = 0.85;
                let dry_friction = 0.5 + 0.1 * Self::material(c) as f32;
                let model_friction = dry_friction * [1.0, 0.74, 0.22][truth] + 0.05 * self.rng.normal32();
                let obs = Observation {
                    stamp_ns: self.stamp_ns,
                    quality: 1.0,
                    spectrum: &spectrum,
                    class_probs: &classes,
                    condition_probs: &conditions,
                    friction_mean: model_friction,
                    friction_log_var: (0.05f32 * 0.05).ln(),
                    embedding: &[],
                };
                self.map.fuse(c, &obs, &self.params, &novelty, None).expect("inside the window");
            }
        }
        self.map.stamp_ns = self.stamp_ns;
        self.map.refresh_conditions(self.stamp_ns);
        self.map.clear_changed();
    }

    fn cell(&self, c: (i64, i64)) -> Cell {
        let (mut spectrum, mut std) = ([0.0; BANDS], [0.0; BANDS]);
        self.map.lookup(c, u64::MAX, &self.params, &mut spectrum, &mut std).expect("inside the window")
    }

    fn condition(&self, c: (i64, i64)) -> usize {
        usize::from(self.cell(c).condition_id)
    }

    fn cells(&self) -> impl Iterator<Item = (i64, i64)> {
        (0..SIDE).flat_map(|y| (0..SIDE).map(move |x| (x, y)))
    }
}

/// The estimator's two modes: every cell every cycle, and a bounded refresh (the default:
/// the cells with new evidence, those whose neighbourhood moved, a slice of the others).
fn modes() -> [RawCondition; 2] {
    [RawCondition { refresh_cells: 0, ..RawCondition::default() }, RawCondition::default()]
}

/// Those and the neighbourhood taken as its condition shares (`condition.neighbour-shares`).
fn modes_and_shares() -> [RawCondition; 3] {
    let [every, bounded] = modes();
    [every, bounded, RawCondition { neighbour_shares: true, neighbour_weight: 1.0, ..RawCondition::default() }]
}

#[test]
fn a_dry_world_whose_exposure_swings_a_stop_either_way_turns_no_cell_wet() {
    let all = (SIDE * SIDE) as usize;
    for raw in modes() {
        let (dry, turned, of) = dry_world_under_exposure_swings(&raw);
        assert!(dry as f32 >= 0.95 * all as f32, "{dry} dry of {all}");
        assert_eq!(turned, 0, "cell-frames a dry cell was published otherwise over 20 s, of {of}");
    }
    // The frame's offset is what keeps them dry: a camera with its exposure locked has none.
    let locked = RawCondition { frame_offset: false, ..RawCondition::default() };
    let (dry, _, _) = dry_world_under_exposure_swings(&locked);
    assert!((dry as f32) < 0.9 * all as f32, "{dry} of {all} dry without the offset: the test cannot fail");
}

/// The cells dry after 10 s of swinging exposure, then the cell-frames over 20 s more in
/// which one of them was published otherwise, of how many.
fn dry_world_under_exposure_swings(raw: &RawCondition) -> (usize, usize, usize) {
    let mut site = Site::new(1, raw);
    site.exposure_swing = true;
    for _ in 0..100 {
        site.frame(|_| true);
    }
    let dry_at_10s: Vec<_> = site.cells().filter(|&c| site.condition(c) == DRY).collect();
    let mut turned = 0;
    for _ in 0..200 {
        site.frame(|_| true);
        turned += dry_at_10s.iter().filter(|&&c| site.condition(c) != DRY).count();
    }
    (dry_at_10s.len(), turned, 200 * dry_at_10s.len())
}

#[test]
fn rain_over_half_the_site_turns_its_cells_wet_and_cells_first_seen_in_it_are_called_wet() {
    for raw in modes() {
        rain_over_half_the_site(&raw);
    }
}

fn rain_over_half_the_site(raw: &RawCondition) {
    let mut site = Site::new(2, raw);
    let seen_before = |c: (i64, i64)| c.1 < 30;
    for _ in 0..100 {
        site.frame(seen_before);
    }
    for c in site.cells().filter(|c| c.0 >= SIDE / 2) {
        site.truth[Site::index(c)] = WET;
    }
    // 3 s of frames after the rain, the whole site in view.
    for _ in 0..30 {
        site.frame(|_| true);
    }
    let wet_before: Vec<_> = site.cells().filter(|&c| c.0 >= SIDE / 2 && seen_before(c)).collect();
    let followed = wet_before.iter().filter(|&&c| site.condition(c) == WET).count();
    assert!(
        followed as f32 >= 0.9 * wet_before.len() as f32,
        "{followed} of {} seen dry turned wet in 3 s",
        wet_before.len()
    );
    let first_seen: Vec<_> = site.cells().filter(|&c| c.0 >= SIDE / 2 && !seen_before(c)).collect();
    let called = first_seen.iter().filter(|&&c| site.condition(c) == WET).count();
    assert!(called as f32 >= 0.9 * first_seen.len() as f32, "{called} of {} first seen wet", first_seen.len());
    let dry_half: Vec<_> = site.cells().filter(|&c| c.0 < SIDE / 2 - 6).collect();
    let still_dry = dry_half.iter().filter(|&&c| site.condition(c) == DRY).count();
    assert!(still_dry as f32 >= 0.95 * dry_half.len() as f32, "{still_dry} of {} dry cells kept dry", dry_half.len());
    let inside = site.cell((30, 10));
    let evidence = inside.condition_evidence;
    assert!(evidence & (condition_evidence::NEIGHBOURS | condition_evidence::CHANGE) != 0, "{evidence:b}");
    assert!(inside.condition_since_ns > 10_000_000_000, "the wet condition's age starts at the rain");
}

#[test]
fn a_puddle_in_a_dry_region_stays_wet_once_its_own_evidence_is_strong() {
    for raw in modes_and_shares() {
        a_puddle_in_a_dry_region(&raw);
    }
}

fn a_puddle_in_a_dry_region(raw: &RawCondition) {
    let mut site = Site::new(3, raw);
    let puddle = (20, 20);
    site.bias[Site::index(puddle)] = [0.0; 3];
    for _ in 0..100 {
        site.frame(|_| true);
    }
    site.truth[Site::index(puddle)] = WET;
    for _ in 0..100 {
        site.frame(|_| true);
    }
    assert_eq!(site.condition(puddle), WET, "{:?}", site.cell(puddle).condition_probs);
    assert_eq!(site.condition((22, 20)), DRY, "the puddle's neighbour");
}

#[test]
fn a_wheel_on_ice_makes_the_cells_it_drove_icy_where_the_head_says_dry() {
    let mut site = Site::new(4, &RawCondition::default());
    // Black ice: the camera sees the dry surface (head and brightness say dry).
    for _ in 0..50 {
        site.frame(|_| true);
    }
    let track: Vec<(i64, i64)> = (8..32).map(|x| (x, 12)).collect();
    for (i, &(x, y)) in track.iter().enumerate() {
        let m = ContactMeasurement {
            source: 0,
            stamp_ns: site.stamp_ns + i as u64 * 1_000_000,
            x: (x as f64 + 0.5) * 0.25,
            y: (y as f64 + 0.5) * 0.25,
            friction: 0.11 + 0.02 * site.rng.student3().clamp(-3.0, 3.0),
            variance: 0.02f32.powi(2),
        };
        assert!(site.map.fuse_contact(&m));
    }
    site.map.settle_contacts(site.stamp_ns + 100_000_000);
    site.frame(|_| true);
    let icy = track.iter().filter(|&&c| site.condition(c) == ICY).count();
    assert!(icy as f32 >= 0.9 * track.len() as f32, "{icy} of {} driven cells icy", track.len());
    let cell = site.cell(track[3]);
    assert!(cell.condition_evidence & condition_evidence::WHEELS != 0, "{:b}", cell.condition_evidence);
    assert!(cell.friction_mean < 0.25, "the published friction follows the ice: {}", cell.friction_mean);
}

#[test]
fn with_the_estimator_off_a_cell_publishes_the_heads_condition_alone() {
    let raw = RawCondition { enabled: false, ..RawCondition::default() };
    let mut site = Site::new(5, &raw);
    for _ in 0..20 {
        site.frame(|_| true);
    }
    let cell = site.cell((3, 3));
    assert_eq!(cell.condition_evidence, condition_evidence::HEAD);
    assert_eq!(cell.condition_since_ns, 0);
}

#[test]
fn the_estimator_round_trips_through_its_snapshot_words_and_refuses_bad_ones() {
    let raw = RawCondition::default();
    let mut site = Site::new(6, &raw);
    for _ in 0..30 {
        site.frame(|c| c.0 < 30);
    }
    let layer = site.map.conditions().expect("an estimator");
    let words = layer.to_words();
    let cfg = RawMap::default();
    let fresh = || ConditionLayer::new(&raw, &names(), cfg.width as usize, cfg.height as usize, cfg.resolution);
    let mut back = fresh().expect("an estimator");
    assert!(back.restore_words(&words));
    let slots = cfg.width as usize * cfg.height as usize;
    let published = (0..slots).filter(|&s| layer.published(s).is_some()).count();
    assert!(published > 1000, "{published} cells published");
    assert!((0..slots).all(|s| back.published(s) == layer.published(s)), "a restored cell publishes what it did");
    assert_eq!(back.to_words(), words);
    // Another condition count, a slot outside the window, a probability above 1.
    let two: Vec<String> = names().into_iter().take(2).collect();
    let mut other = ConditionLayer::new(&raw, &two, 160, 160, 0.25).expect("an estimator");
    assert!(!other.restore_words(&words));
    for (at, value) in [(2, 1e9), (3, 1.5)] {
        let mut bad = words.clone();
        bad[at] = value;
        let mut layer = fresh().expect("an estimator");
        assert!(!layer.restore_words(&bad), "word {at} = {value} accepted");
        assert!((0..slots).all(|s| layer.published(s).is_none()), "a refused snapshot leaves it empty");
    }
}

#[test]
fn a_decided_cell_is_not_overturned_by_its_head_alone_but_is_by_its_wheels() {
    // One cell in view, no neighbours and no change (its own brightness off): the head and
    // the wheels only.
    let cell = (20, 20);
    let alone = |c: (i64, i64)| c == cell;
    let raw = RawCondition { change: false, ..RawCondition::default() };
    let run = |raw: &RawCondition| {
        let mut site = Site::new(5, raw);
        site.bias[Site::index(cell)] = [2.0, 0.0, 0.0];
        for _ in 0..40 {
            site.frame(alone);
        }
        assert_eq!(site.condition(cell), DRY, "{:?}", site.cell(cell).condition_probs);
        // The head turns to ice (its shared error, the ground still dry).
        site.bias[Site::index(cell)] = [0.0, 0.0, 4.0];
        for _ in 0..100 {
            site.frame(alone);
        }
        site
    };
    let mut site = run(&raw);
    assert_eq!(site.condition(cell), DRY, "the head alone: {:?}", site.cell(cell).condition_probs);
    // Without the rule, the head alone overturns it.
    let unwitnessed = run(&RawCondition { switch_needs_witness: false, ..raw.clone() });
    assert_eq!(unwitnessed.condition(cell), ICY, "{:?}", unwitnessed.cell(cell).condition_probs);
    // A wheel on the cell measures ice: a witness.
    let m = ContactMeasurement {
        source: 0,
        stamp_ns: site.stamp_ns,
        x: (cell.0 as f64 + 0.5) * 0.25,
        y: (cell.1 as f64 + 0.5) * 0.25,
        friction: 0.11,
        variance: 0.02f32.powi(2),
    };
    assert!(site.map.fuse_contact(&m));
    site.map.settle_contacts(site.stamp_ns + 100_000_000);
    site.frame(alone);
    assert_eq!(site.condition(cell), ICY, "{:?}", site.cell(cell).condition_probs);
    assert!(site.cell(cell).condition_evidence & condition_evidence::WHEELS != 0);
}

#[test]
fn a_rain_that_fills_the_frame_is_not_taken_for_exposure() {
    // After the rain the camera sees only the rained half: every view of a frame darkens
    // alike, as an exposure change would darken it. The frame's offset is taken only while
    // most views' heads agree with their cells' references, so the heads that see the rain
    // keep it from being taken for exposure (without that rule, 0 of the 800 cells turned
    // wet with the offset on: its change and neighbours held them dry against the head).
    let called_wet = |frame_offset: bool| {
        let mut site = Site::new(3, &RawCondition { frame_offset, ..RawCondition::default() });
        for _ in 0..100 {
            site.frame(|_| true);
        }
        let rained: Vec<_> = site.cells().filter(|c| c.0 >= SIDE / 2).collect();
        for &c in &rained {
            site.truth[Site::index(c)] = WET;
        }
        for _ in 0..30 {
            site.frame(|c| c.0 >= SIDE / 2);
        }
        rained.iter().filter(|&&c| site.condition(c) == WET).count() as f32 / rained.len() as f32
    };
    for frame_offset in [true, false] {
        let wet = called_wet(frame_offset);
        assert!(wet > 0.9, "frame offset {frame_offset}: {:.0} % of the rained cells called wet", 100.0 * wet);
    }
}

/// The neighbourhood taken as its shares, counted uncapped.
fn shares_uncapped() -> RawCondition {
    RawCondition { neighbour_shares: true, neighbour_weight: 1.0, neighbour_views: 1e6, ..RawCondition::default() }
}

#[test]
fn with_neighbour_shares_a_region_seen_later_does_not_overturn_a_cell_but_one_that_changed_does() {
    let cell = (20, 20);
    // Seen alone and decided dry, then its dry neighbourhood comes into view looking wet (a
    // surface the head takes for wet): the neighbours say wet, but they never agreed with
    // its decision, so they are no witness.
    let mut site = Site::new(7, &shares_uncapped());
    site.bias.iter_mut().for_each(|b| *b = [0.0, 1.5, 0.0]);
    site.bias[Site::index(cell)] = [1.0, 0.0, 0.0];
    for _ in 0..30 {
        site.frame(|c| c == cell);
    }
    assert_eq!(site.condition(cell), DRY);
    for _ in 0..50 {
        site.frame(|c| c != cell);
    }
    let probs = site.cell(cell).condition_probs;
    assert!(probs[WET] > 2.0 * probs[DRY], "the neighbours do say wet: {probs:?}");
    assert_eq!(site.condition(cell), DRY, "held: {probs:?}");
    // Decided dry among dry neighbours, which then turn wet (rain) while it is out of view:
    // they agreed with it once, so they witness the change once its own past, a few views,
    // allows one (60 s of a condition held 120 s on average).
    let mut site = Site::new(8, &shares_uncapped());
    site.bias.iter_mut().for_each(|b| *b = [0.0; 3]);
    for _ in 0..10 {
        site.frame(|_| true);
    }
    assert_eq!(site.condition(cell), DRY);
    site.truth.iter_mut().for_each(|t| *t = WET);
    for _ in 0..600 {
        site.frame(|c| c != cell);
    }
    assert_eq!(site.condition(cell), WET, "{:?}", site.cell(cell).condition_probs);
}
