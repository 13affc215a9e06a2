//! A model description without a model file, for tests that publish maps but run no
//! inference.

use std::path::PathBuf;

use terraspec_map::novelty::Novelty;
use terraspecd::inference::io_table::IoTable;
use terraspecd::inference::model::ModelInfo;

/// A contract-1 model of `bands` bands (400 nm on, 10 nm apart) and `classes` classes.
pub fn synthetic_model(bands: usize, classes: usize) -> ModelInfo {
    ModelInfo {
        path: PathBuf::from("synthetic.onnx"),
        model_id: [7; 16],
        input_hw: [48, 48],
        classes: (0..classes).map(|i| format!("class{i}")).collect(),
        wavelengths_nm: (0..bands).map(|i| 400.0 + 10.0 * i as f32).collect(),
        prototypes: vec![vec![0.3; bands]; classes],
        preset: "cell".into(),
        metrics: "{}".into(),
        contract: 1,
        context: None,
        conditions: Vec::new(),
        spectral_noise: None,
        novelty: Novelty::Prototypes(vec![vec![0.3; bands]; classes]),
        embedding: None,
        calibration: None,
        io: IoTable::default(),
    }
}
