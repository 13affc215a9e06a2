//! One sink failing or falling behind costs the others nothing: every message still reaches
//! the healthy sink, the failing one is counted, and a detached sink whose worker is stuck
//! drops (and counts) what it cannot hold instead of holding up the loop.

#![allow(clippy::unwrap_used, reason = "a test: a panic is its failure report, helpers included")]

#[path = "support/synthetic_model.rs"]
mod support;

use std::sync::mpsc::{self, Receiver, Sender};
use std::sync::{Arc, Mutex};
use std::time::Duration;

use support::synthetic_model;
use terraspec_core::config::raw::{RawFusion, RawMap};
use terraspec_map::cell::{FusionParams, Observation};
use terraspec_map::terrain_map::TerrainMap;
use terraspecd::output::detached::{Detached, Owned, Wants, Worker};
use terraspecd::output::outputs::{Moment, Outputs, SinkCounters};
use terraspecd::output::sink::{MapSink, MapView, Message, Product, SinkError};
use terraspecd::output::snapshot::MapShape;

/// Refuses everything, like a transport that is down.
struct Refusing;

impl MapSink for Refusing {
    fn name(&self) -> &'static str {
        "refusing"
    }
    fn takes(&self, message: Message) -> bool {
        message == Message::Update
    }
    fn update(&mut self, _: &MapView<'_>) -> Result<(), SinkError> {
        Err(SinkError::transport("update", std::io::Error::other("link down")))
    }
}

/// Records the sequence and cell count of every update.
struct Recording(Arc<Mutex<Vec<(u64, u32)>>>);

impl MapSink for Recording {
    fn name(&self) -> &'static str {
        "recording"
    }
    fn takes(&self, message: Message) -> bool {
        message == Message::Update
    }
    fn update(&mut self, map: &MapView<'_>) -> Result<(), SinkError> {
        self.0.lock().unwrap().push((map.header().sequence, map.header().cell_count));
        Ok(())
    }
}

/// A worker stuck until the test releases it (or 60 s pass: a loop that waited on it would
/// take ten minutes for this test, which the runner's timeout fails).
struct Stuck {
    taken: Sender<()>,
    release: Receiver<()>,
    handled: Sender<u64>,
}

impl Worker for Stuck {
    fn name(&self) -> &'static str {
        "stuck"
    }
    fn wants(&self) -> Wants {
        Wants { updates: true, ..Wants::default() }
    }
    fn handle(&mut self, message: &Owned) -> Result<(), SinkError> {
        let _ = self.taken.send(());
        let _ = self.release.recv_timeout(Duration::from_secs(60));
        if let Owned::Update { header, cells } = message {
            assert_eq!(header.cell_count as usize, cells.len(), "the copy lost cells");
            let _ = self.handled.send(header.sequence);
        }
        Ok(())
    }
}

fn counters(outputs: &Outputs, name: &str) -> SinkCounters {
    outputs.counters().find(|(n, _)| *n == name).map(|(_, c)| c).expect("sink")
}

#[test]
fn a_failing_and_a_stuck_sink_cost_the_healthy_one_nothing() {
    let (bands, classes) = (6, 3);
    let info = synthetic_model(bands, classes);
    let mut map = TerrainMap::new(&RawMap { width: 32, height: 32, ..RawMap::default() }, bands);
    let params = FusionParams::from(&RawFusion::default());
    let (release_tx, release) = mpsc::channel();
    let (handled, handled_rx) = mpsc::channel();
    let queue = 2;
    let (taken, taken_rx) = mpsc::channel();
    let stuck = Detached::spawn(Stuck { taken, release, handled }, queue).unwrap();
    let recorded = Arc::new(Mutex::new(Vec::new()));
    let mut outputs = Outputs::new(&info, MapShape::of(&map, &info), 1)
        .with(Box::new(Refusing))
        .with(Box::new(stuck))
        .with(Box::new(Recording(recorded.clone())));

    let (spectrum, probs) = (vec![0.3; bands], vec![1.0 / classes as f32; classes]);
    let origin = map.window().origin();
    let messages = 20u64;
    for step in 0..messages {
        let obs = observation(&spectrum, &probs, 1 + step);
        for i in 0..=(step as i64 % 5) {
            map.fuse((origin.0 + i, origin.1 + step as i64), &obs, &params, &info.novelty, None);
        }
        let at = Moment { now_ns: obs.stamp_ns, wall_ns: 1, stale_after_ns: u64::MAX, params: &params };
        outputs.publish_changes(&mut map, at);
        outputs.poll();
        if step == 0 {
            // The worker holds the first message: from here on its queue fills.
            taken_rx.recv_timeout(Duration::from_secs(30)).unwrap();
        }
    }

    let got = recorded.lock().unwrap().clone();
    assert_eq!(got.len() as u64, messages, "the healthy sink missed messages");
    assert!(got.iter().enumerate().all(|(i, &(seq, cells))| seq == i as u64 + 1 && cells as u64 == i as u64 % 5 + 1));
    let refusing = counters(&outputs, "refusing");
    assert_eq!((refusing.delivered, refusing.failed), (0, messages), "refusals not counted");
    // One message in the stuck worker's hands, `queue` waiting: the rest dropped, counted.
    let stuck = counters(&outputs, "stuck");
    assert_eq!((stuck.delivered, stuck.behind, stuck.failed), (1 + queue as u64, messages - 1 - queue as u64, 0));
    assert_eq!(outputs.failures(), messages + messages - 1 - queue as u64);

    // Released, the worker hands back what it held, in order, and takes messages again.
    for _ in 0..=queue + 1 {
        release_tx.send(()).unwrap();
    }
    let first: Vec<u64> = (0..=queue).map(|_| handled_rx.recv_timeout(Duration::from_secs(30)).unwrap()).collect();
    assert_eq!(first, vec![1, 2, 3]);
    let watchdog = std::time::Instant::now();
    while counters(&outputs, "stuck").delivered < 4 {
        assert!(watchdog.elapsed() < Duration::from_secs(30), "the released worker took no message");
        outputs.poll();
        map.fuse((origin.0, origin.1), &observation(&spectrum, &probs, 100), &params, &info.novelty, None);
        let at = Moment { now_ns: 100, wall_ns: 1, stale_after_ns: u64::MAX, params: &params };
        outputs.publish_changes(&mut map, at);
    }
    let next = handled_rx.recv_timeout(Duration::from_secs(30)).unwrap();
    assert!(next > messages, "an old message came back: {next}");
}

fn observation<'a>(spectrum: &'a [f32], probs: &'a [f32], stamp_ns: u64) -> Observation<'a> {
    Observation {
        stamp_ns,
        quality: 1.0,
        spectrum,
        class_probs: probs,
        condition_probs: &[],
        friction_mean: 0.5,
        friction_log_var: -4.0,
        embedding: &[],
    }
}

/// Keeps the sum of every `Vec<f32>` product named "evidence".
struct EvidenceSum(Arc<Mutex<f32>>);

impl MapSink for EvidenceSum {
    fn name(&self) -> &'static str {
        "evidence"
    }
    fn takes(&self, message: Message) -> bool {
        message == Message::Product
    }
    fn product(&mut self, product: &Product<'_>) -> Result<(), SinkError> {
        if let ("evidence", Some(values)) = (product.name, product.value.downcast_ref::<Vec<f32>>()) {
            *self.0.lock().unwrap() += values.iter().sum::<f32>();
        }
        Ok(())
    }
}

#[test]
fn a_product_reaches_the_sinks_that_take_it_and_only_those() {
    let info = synthetic_model(4, 2);
    let map = TerrainMap::new(&RawMap { width: 8, height: 8, ..RawMap::default() }, 4);
    let sum = Arc::new(Mutex::new(0.0));
    let mut outputs = Outputs::new(&info, MapShape::of(&map, &info), 1)
        .with(Box::new(EvidenceSum(sum.clone())))
        .with(Box::new(Refusing));
    let evidence = vec![0.25f32, 0.5];
    outputs.publish_product(&Product { name: "evidence", value: &evidence });
    outputs.publish_product(&Product { name: "other", value: &7u32 });
    assert_eq!(counters(&outputs, "evidence").delivered, 2);
    assert_eq!(*sum.lock().unwrap(), 0.75, "the product was not read as what it is");
    assert_eq!(counters(&outputs, "refusing"), SinkCounters::default(), "a sink was handed what it does not take");
}
