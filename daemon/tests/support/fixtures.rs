//! The model contract fixtures `scripts/test` makes (`terraspec-train make-contract-fixtures`).

use std::path::PathBuf;

/// The fixtures directory; fails loudly when the test runs outside `scripts/test`.
pub fn fixtures() -> PathBuf {
    let dir = std::env::var_os("TERRASPEC_FIXTURES")
        .map(PathBuf::from)
        .expect("TERRASPEC_FIXTURES is not set: run through scripts/test, which makes the model fixtures");
    assert!(dir.join("valid.onnx").is_file(), "{} lacks valid.onnx", dir.display());
    dir
}
