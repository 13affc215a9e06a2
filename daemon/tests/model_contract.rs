//! Model files that are missing, truncated or break the contract are refused with an
//! error naming the file and the fault; the valid fixtures load and run, and an output the
//! contract does not know is ignored.

use terraspec_core::config::sections::{Inference, ProviderChoice};
use terraspec_core::error_chain::Chain;
use terraspec_tests::{fixtures_dir as fixtures, repo_root};
use terraspecd::inference::buffers::Predictions;
use terraspecd::inference::io_table::{IoTableError, Output, OUTPUTS};
use terraspecd::inference::{EngineError, InferenceEngine};

fn load_engine(name: &str) -> Result<InferenceEngine, EngineError> {
    load_path(&fixtures().join(name))
}

fn load_path(path: &std::path::Path) -> Result<InferenceEngine, EngineError> {
    let cfg = Inference { max_batch: 4, provider: ProviderChoice::Cpu, ..Inference::default() };
    InferenceEngine::load(&cfg, path, std::path::Path::new(""), &mut |_| {})
}

/// The engine, or its error with every source.
fn load(name: &str) -> Result<InferenceEngine, String> {
    load_engine(name).map_err(|e| Chain(&e).to_string())
}

/// Every output of a run, in contract order.
fn all_outputs(p: &Predictions<'_>) -> Vec<f32> {
    OUTPUTS.iter().flat_map(|o| p.output(o.kind).iter().copied()).collect()
}

#[test]
fn valid_model_loads_and_predicts_in_range() {
    let mut engine = load("valid.onnx").expect("valid fixture loads");
    let info = engine.info().clone();
    assert_eq!((info.contract, info.context_width(), info.conditions.len()), (3, 4, 3));
    assert_eq!(info.prototypes.len(), info.classes.len());
    let embedding = info.embedding.as_ref().expect("contract 3 describes its embedding");
    let calibration = info.calibration.expect("contract 3 states its temperatures");
    assert!(calibration.class_temperature > 0.0 && calibration.condition_temperature > 0.0);
    let table: Vec<_> = info.io.outputs.iter().map(|e| (e.name(), e.width(), e.required)).collect();
    let b = info.bands();
    assert_eq!(
        table[..4],
        [("spectrum", b, true), ("class_logits", 8, true), ("condition_logits", 3, true), ("friction", 2, true)]
    );
    assert_eq!(table[4..], [("embedding", embedding.width, true)], "{table:?}");
    assert!(embedding.width <= 64);
    assert!(info.io.ignored.is_empty());
    engine.input_mut().iter_mut().enumerate().for_each(|(i, v)| *v = (i % 256) as u8);
    engine.context_mut()[..12].copy_from_slice(&[1.0, 1.0, 0.678, 1.0].repeat(3));
    engine.run(3).expect("runs");
    let p = engine.predictions(3);
    let (spectrum, conditions) = (p.output(Output::Spectrum), p.output(Output::ConditionLogits));
    assert_eq!((spectrum.len(), conditions.len()), (3 * b, 3 * 3));
    assert!(spectrum.iter().all(|v| (0.0..=1.0).contains(v)), "reflectance outside [0, 1]");
    assert!(p.output(Output::Friction).iter().chain(conditions).all(|v| v.is_finite()));
    let width = table[4].1;
    let embedding = p.output(Output::Embedding);
    assert_eq!(embedding.len(), 3 * width, "the embedding has the width its metadata states");
    assert!(embedding.iter().all(|v| v.is_finite()));
}

#[test]
fn a_contract_2_model_still_loads_with_its_embedding_optional() {
    let mut engine = load("valid-v2.onnx").expect("the v2 fixture loads");
    let info = engine.info().clone();
    assert_eq!((info.contract, info.context_width(), info.conditions.len()), (2, 4, 3));
    assert!(info.embedding.is_none() && info.calibration.is_none());
    assert!(info.io.outputs.iter().all(|e| e.required || e.name() == "embedding"), "{:?}", info.io.outputs);
    engine.run(2).expect("runs");
}

#[test]
fn the_shipped_model_is_contract_3_and_the_committed_v2_model_still_runs() {
    let models = repo_root().join("models");
    let mut v3 = load_path(&models.join("terraspec-rsnet-cell.onnx")).map_err(|e| Chain(&e).to_string()).unwrap();
    let info = v3.info().clone();
    assert_eq!((info.contract, info.embedding.as_ref().map(|e| e.width)), (3, Some(64)));
    let calibration = info.calibration.expect("the shipped model states its temperatures");
    assert!(calibration.class_temperature > 1.0, "{calibration:?}: the class head is tempered, not sharpened");
    v3.run(2).expect("the shipped model runs");
    let mut v2 = load_path(&models.join("terraspec-rsnet-cell-v2.onnx")).map_err(|e| Chain(&e).to_string()).unwrap();
    let info = v2.info().clone();
    assert!(info.contract == 2 && info.calibration.is_none(), "{info:?}");
    let widths: Vec<_> = info.io.outputs.iter().map(|e| (e.name(), e.width())).collect();
    assert!(widths.contains(&("embedding", 160)), "model v2 keeps its add-embedding output: {widths:?}");
    v2.run(2).expect("model v2 runs");
    let embedding = v2.predictions(2).output(Output::Embedding).to_vec();
    assert!(embedding.len() == 2 * 160 && embedding.iter().all(|v| v.is_finite()));
}

#[test]
fn an_output_the_contract_does_not_know_is_ignored_and_changes_nothing() {
    let run = |name: &str| {
        let mut engine = load(name).unwrap_or_else(|e| panic!("{name} loads: {e}"));
        engine.input_mut().iter_mut().enumerate().for_each(|(i, v)| *v = (i * 11 % 256) as u8);
        engine.context_mut().iter_mut().enumerate().for_each(|(i, v)| *v = (i % 4) as f32 * 0.25);
        engine.run(4).expect("runs");
        (engine.info().io.clone(), all_outputs(&engine.predictions(4)))
    };
    let (valid, expected) = run("valid.onnx");
    let (extra, got) = run("extra-output.onnx");
    assert_eq!(extra.ignored, ["debug_features"]);
    assert_eq!(extra.outputs, valid.outputs, "the table holds the contract's outputs only");
    assert_eq!(got, expected, "the extra output changed what the daemon reads");
}

#[test]
fn the_context_input_reaches_the_model() {
    let mut engine = load("valid.onnx").expect("valid fixture loads");
    engine.input_mut().fill(100);
    let mut outputs = Vec::new();
    for context in [[0.0, 0.0, 0.0, 0.0], [2.0, 0.5, -0.5, 1.0]] {
        engine.context_mut()[..4].copy_from_slice(&context);
        engine.run(1).expect("runs");
        outputs.push(all_outputs(&engine.predictions(1)));
    }
    assert_ne!(outputs[0], outputs[1], "the same patch under another exposure predicts the same");
}

#[test]
fn the_novelty_score_matches_the_reference_implementation() {
    let engine = load("valid.onnx").expect("valid fixture loads");
    let novelty = &engine.info().novelty;
    assert!(novelty.is_calibrated(), "a contract-2 model scores novelty with its calibration");
    let path = fixtures().join("novelty-reference.json");
    let text = std::fs::read_to_string(&path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    let reference: serde_json::Value = serde_json::from_str(&text).expect("reference JSON");
    let spectra: Vec<Vec<f32>> = serde_json::from_value(reference["spectra"].clone()).expect("spectra");
    let scores: Vec<f32> = serde_json::from_value(reference["scores"].clone()).expect("scores");
    assert!(spectra.len() >= 10 && spectra.len() == scores.len());
    for (spectrum, expected) in spectra.iter().zip(&scores) {
        let got = novelty.score(spectrum);
        assert!((got - expected).abs() < 2e-3, "daemon {got} against terraspec_train {expected}");
    }
    assert!(scores.iter().any(|s| *s < 0.9) && scores.iter().any(|s| *s > 0.99), "{scores:?}: no spread to test");
}

#[test]
fn a_contract_1_model_still_loads_without_context_or_conditions() {
    let mut engine = load("valid-v1.onnx").expect("the v1 fixture loads");
    let info = engine.info().clone();
    assert_eq!((info.contract, info.context_width(), info.conditions.len()), (1, 0, 0));
    assert!(engine.context_mut().is_empty());
    engine.run(2).expect("runs");
    let p = engine.predictions(2);
    assert_eq!((p.output(Output::Spectrum).len(), p.output(Output::ConditionLogits).len()), (2 * info.bands(), 0));
}

#[test]
fn each_broken_model_names_its_fault() {
    let cases = [
        ("missing-file.onnx", "no such file"),
        ("truncated.onnx", "cannot load"),
        ("wrong-input-name.onnx", "input `rgb` is missing: contract 3 requires it"),
        ("wrong-input-dtype.onnx", "input `rgb` must be uint8"),
        ("missing-metadata.onnx", "metadata `terraspec.classes` is missing"),
        ("bad-metadata.onnx", "class_prototypes"),
        ("wrong-output-shape.onnx", "output `spectrum` has width 64, expected 61"),
        ("wrong-output-name.onnx", "output `class_logits` is missing: contract 3 requires it"),
        ("missing-output.onnx", "output `friction` is missing: contract 3 requires it"),
        ("wrong-context-width.onnx", "input `context` has width 4, expected 5"),
        ("unknown-context-field.onnx", "sun_elevation"),
        ("missing-condition-output.onnx", "output `condition_logits` is missing: contract 3 requires it"),
        ("missing-context-input.onnx", "input `context` is missing: contract 3 requires it"),
        ("bad-friction-prior.onnx", "terraspec.friction_prior"),
        ("bad-novelty.onnx", "`quantiles`"),
        ("bad-covariance.onnx", "`terraspec.residual_covariance`: the covariance is not positive definite"),
        ("missing-embedding.onnx", "output `embedding` is missing: contract 3 requires it"),
        ("bad-embedding-width.onnx", "output `embedding` has width 64, expected 32"),
        ("bad-calibration.onnx", "`terraspec.calibration`: class_temperature must be a positive number"),
    ];
    for (file, fault) in cases {
        let err = load(file).err().unwrap_or_else(|| panic!("{file} should be refused"));
        assert!(err.contains(file), "{file}: error does not name the file: {err}");
        assert!(err.contains(fault), "{file}: expected {fault:?} in {err}");
    }
}

/// A required output the graph lacks, or has under another name, is a load error naming
/// it, with the outputs the graph does have (so a renamed one is seen at a glance).
#[test]
fn a_missing_or_renamed_required_output_is_a_typed_load_error_naming_it() {
    let cases = [
        ("missing-output.onnx", "friction", None),
        ("missing-condition-output.onnx", "condition_logits", None),
        ("missing-embedding.onnx", "embedding", None),
        ("wrong-output-name.onnx", "class_logits", Some("logits")),
    ];
    for (file, output, renamed) in cases {
        match load_engine(file) {
            Err(EngineError::Io {
                contract: 3,
                source: IoTableError::Missing { side: "output", name, found, .. },
                ..
            }) => {
                assert_eq!(name, output, "{file}");
                assert!(!found.iter().any(|f| f == output), "{file}: {found:?}");
                if let Some(renamed) = renamed {
                    assert!(found.iter().any(|f| f == renamed), "{file}: the model's outputs {found:?} lack {renamed}");
                }
            }
            Err(other) => panic!("{file}: {}", Chain(&other)),
            Ok(_) => panic!("{file} should be refused"),
        }
    }
    let err = load("wrong-output-name.onnx").err().expect("refused");
    assert!(err.contains("output `class_logits` is missing") && err.contains("\"logits\""), "{err}");
}

#[test]
fn split_sessions_predict_what_one_session_predicts() {
    let path = fixtures().join("valid.onnx");
    let run = |sessions: usize| {
        let cfg = Inference { max_batch: 5, sessions, provider: ProviderChoice::Cpu, ..Inference::default() };
        let mut engine = InferenceEngine::load(&cfg, &path, std::path::Path::new(""), &mut |_| {}).expect("loads");
        engine.input_mut().iter_mut().enumerate().for_each(|(i, v)| *v = (i * 7 % 256) as u8);
        engine.context_mut().iter_mut().enumerate().for_each(|(i, v)| *v = (i % 5) as f32 * 0.5);
        engine.run(5).expect("runs");
        let p = engine.predictions(5);
        OUTPUTS.map(|o| p.output(o.kind).to_vec())
    };
    let (one, split) = (run(0), run(2));
    let close = |a: &[f32], b: &[f32]| a.len() == b.len() && a.iter().zip(b).all(|(x, y)| (x - y).abs() < 1e-4);
    assert!(one.iter().zip(&split).all(|(a, b)| close(a, b)), "split sessions predict otherwise");
}

#[test]
fn prototypes_are_read_from_the_file_without_onnx_runtime() {
    let protos = terraspec_core::model_file::read_prototypes(&fixtures().join("valid.onnx")).expect("prototypes");
    let engine = load("valid.onnx").expect("loads");
    let names: Vec<&String> = protos.iter().map(|(n, _)| n).collect();
    assert_eq!(names, engine.info().classes.iter().collect::<Vec<_>>());
    assert!(protos.iter().all(|(_, p)| p.len() == engine.info().bands()));
    let err =
        terraspec_core::model_file::read_prototypes(&fixtures().join("missing-metadata.onnx")).unwrap_err().to_string();
    assert!(err.contains("terraspec.classes"), "{err}");
}
