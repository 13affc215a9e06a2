//! The model-metadata keys of the contract (docs/model-contract.md), one table for Rust and
//! Python: `models/metadata-keys.json` names each key by its constant in
//! `terraspec_train.contract`, and a test on each side checks its constants against it.

/// `terraspec.contract`: contract version: "3" (or "2", "1").
pub const CONTRACT: &str = "terraspec.contract";
/// `terraspec.wavelengths_nm`: the spectrum's band centres (nm).
pub const WAVELENGTHS: &str = "terraspec.wavelengths_nm";
/// `terraspec.classes`: class names, in output order.
pub const CLASSES: &str = "terraspec.classes";
/// `terraspec.class_prototypes`: each class's mean reflectance spectrum.
pub const PROTOTYPES: &str = "terraspec.class_prototypes";
/// `terraspec.input_hw`: patch height and width (px).
pub const INPUT_HW: &str = "terraspec.input_hw";
/// `terraspec.preset`: the RS-Net preset trained.
pub const PRESET: &str = "terraspec.preset";
/// `terraspec.metrics`: evaluation figures (JSON, free-form).
pub const METRICS: &str = "terraspec.metrics";
/// `terraspec.dataset`: the dataset's generator version, seed, hash and sizes.
pub const DATASET: &str = "terraspec.dataset";
/// `terraspec.context_fields`: v2: the `context` input's fields, in column order.
pub const CONTEXT_FIELDS: &str = "terraspec.context_fields";
/// `terraspec.context_reference_exposure`: v2: the exposure (s × gain) `log2_exposure_rel` is relative to.
pub const CONTEXT_REFERENCE_EXPOSURE: &str = "terraspec.context_reference_exposure";
/// `terraspec.conditions`: v2: surface condition names, in output order.
pub const CONDITIONS: &str = "terraspec.conditions";
/// `terraspec.friction_prior`: v2: the literature friction per (class, condition).
pub const FRICTION_PRIOR: &str = "terraspec.friction_prior";
/// `terraspec.residual_covariance`: v2: the spectral residual covariance (bands × bands).
pub const RESIDUAL_COVARIANCE: &str = "terraspec.residual_covariance";
/// `terraspec.novelty`: v2: the novelty calibration (PCA basis, variances, quantiles).
pub const NOVELTY: &str = "terraspec.novelty";
/// `terraspec.embedding`: v3: the embedding output's width, source and per-dimension mean and scale.
pub const EMBEDDING: &str = "terraspec.embedding";
/// `terraspec.calibration`: v3: the temperatures the class and condition logits are divided by.
pub const CALIBRATION: &str = "terraspec.calibration";

/// Every key, with the name of its Python constant (`terraspec_train.contract`).
pub const ALL: [(&str, &str); 16] = [
    ("KEY_CONTRACT", CONTRACT),
    ("KEY_WAVELENGTHS", WAVELENGTHS),
    ("KEY_CLASSES", CLASSES),
    ("KEY_PROTOTYPES", PROTOTYPES),
    ("KEY_INPUT_HW", INPUT_HW),
    ("KEY_PRESET", PRESET),
    ("KEY_METRICS", METRICS),
    ("KEY_DATASET", DATASET),
    ("KEY_CONTEXT_FIELDS", CONTEXT_FIELDS),
    ("KEY_CONTEXT_REF", CONTEXT_REFERENCE_EXPOSURE),
    ("KEY_CONDITIONS", CONDITIONS),
    ("KEY_FRICTION_PRIOR", FRICTION_PRIOR),
    ("KEY_RESIDUAL_COV", RESIDUAL_COVARIANCE),
    ("KEY_NOVELTY", NOVELTY),
    ("KEY_EMBEDDING", EMBEDDING),
    ("KEY_CALIBRATION", CALIBRATION),
];

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_keys_are_the_shared_table() {
        let path = concat!(env!("CARGO_MANIFEST_DIR"), "/../models/metadata-keys.json");
        let table: std::collections::BTreeMap<String, String> =
            serde_json::from_str(&std::fs::read_to_string(path).expect("the shared table")).expect("JSON");
        let ours: std::collections::BTreeMap<String, String> =
            ALL.iter().map(|(name, key)| (name.to_string(), key.to_string())).collect();
        assert_eq!(ours, table, "core/src/metadata_keys.rs and models/metadata-keys.json differ");
    }
}
