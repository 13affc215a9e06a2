//! Regression guard: once a batch size has been seen, a model run creates no ONNX Runtime
//! values and allocates nothing on the Rust heap for a model of up to four outputs, four
//! small blocks in ort for one with more (tensors and run options are prepared per size
//! and reused; split sessions run on persistent threads), and a prepared size never mixes
//! up another's outputs.

#![allow(clippy::unwrap_used, reason = "a test: a panic is its failure report, helpers included")]

use terraspec_bench::alloc_count::{thread_allocations as allocations, CountingAllocator};
use terraspec_core::config::sections::{Inference, ProviderChoice};
use terraspecd::inference::io_table::Output;
use terraspecd::inference::InferenceEngine;

#[global_allocator]
static GLOBAL: CountingAllocator = CountingAllocator;

/// Batch sizes a frame's schedule produces: a full batch, a tail and a single cell.
const SIZES: [usize; 3] = [8, 5, 1];
/// Runs counted: 10 of each size in [`SIZES`].
const RUNS: u64 = 10 * SIZES.len() as u64;
/// ort 2.0.0-rc.15 keeps a run's output names and values on the stack for up to four
/// outputs (`STACK_SESSION_OUTPUTS`); a model with more (the shipped one: its fifth is the
/// `embedding`) costs this many small heap allocations per run, in ort, not here.
const ORT_SPILL_PER_RUN: u64 = 4;

/// The heap allocations warmed-up runs may make with a model of `outputs` outputs.
fn allowed(outputs: usize) -> u64 {
    if outputs > 4 {
        RUNS * ORT_SPILL_PER_RUN
    } else {
        0
    }
}

/// (heap allocations of [`RUNS`] runs after one of each size, the model's outputs), with
/// `sessions` split sessions (0 = one multi-threaded session).
fn allocations_of_warmed_up_runs(sessions: usize) -> (u64, usize) {
    let cfg = Inference { max_batch: 8, sessions, provider: ProviderChoice::Cpu, ..Inference::default() };
    let mut engine = InferenceEngine::load(
        &cfg,
        &terraspec_tests::fixtures_dir().join("valid.onnx"),
        std::path::Path::new(""),
        &mut |_| {},
    )
    .unwrap();
    engine.input_mut().iter_mut().enumerate().for_each(|(i, v)| *v = (i * 7 % 251) as u8);
    for n in SIZES {
        engine.run(n).unwrap();
    }
    let before = allocations();
    for _ in 0..10 {
        for n in SIZES {
            engine.run(n).unwrap();
        }
    }
    (allocations() - before, engine.info().io.outputs.len())
}

#[test]
fn a_warmed_up_single_session_run_allocates_nothing() {
    let (allocated, outputs) = allocations_of_warmed_up_runs(0);
    assert_eq!(allocated, allowed(outputs), "{RUNS} warmed-up runs, {outputs} outputs: {allocated} heap allocations");
}

#[test]
fn a_warmed_up_split_run_allocates_nothing() {
    // This counts the calling thread: it runs the first share itself, and posting and
    // collecting the second (once a thread spawn per batch) must not allocate. The worker
    // runs its share with the same `SessionSlot::run` the single-session test covers.
    let (allocated, outputs) = allocations_of_warmed_up_runs(2);
    assert_eq!(
        allocated,
        allowed(outputs),
        "{RUNS} warmed-up runs on 2 sessions, {outputs} outputs: {allocated} heap allocations"
    );
}

#[test]
fn each_batch_size_predicts_the_same_for_the_same_patch() {
    let cfg = Inference { max_batch: 8, sessions: 0, provider: ProviderChoice::Cpu, ..Inference::default() };
    let mut engine = InferenceEngine::load(
        &cfg,
        &terraspec_tests::fixtures_dir().join("valid.onnx"),
        std::path::Path::new(""),
        &mut |_| {},
    )
    .unwrap();
    engine.input_mut().iter_mut().enumerate().for_each(|(i, v)| *v = (i * 13 % 253) as u8);
    let bands = engine.info().bands();
    let mut first_patch = Vec::new();
    for n in SIZES {
        engine.run(n).unwrap();
        first_patch.push(engine.predictions(n).output(Output::Spectrum)[..bands].to_vec());
    }
    for (n, spectrum) in SIZES.iter().zip(&first_patch) {
        let worst = spectrum.iter().zip(&first_patch[0]).map(|(a, b)| (a - b).abs()).fold(0.0, f32::max);
        assert!(worst < 1e-5, "batch {n}: patch 0 differs from batch 8 by {worst}");
    }
}
