//! Config case files: every `valid-*.toml` parses, every `invalid-*.toml` fails naming the
//! key its first line (`# expect: KEY`) promises, with a line number where the key is in
//! the file.

#![allow(clippy::unwrap_used, reason = "a test: a panic is its failure report, helpers included")]

use std::path::Path;

use terraspec_core::config::Config;

fn cases(prefix: &str) -> Vec<std::path::PathBuf> {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("../tests/config_cases");
    let mut files: Vec<_> = std::fs::read_dir(&dir)
        .expect("tests/config_cases exists")
        .map(|e| e.unwrap().path())
        .filter(|p| p.file_name().unwrap().to_str().unwrap().starts_with(prefix))
        .collect();
    files.sort();
    assert!(!files.is_empty(), "no {prefix}*.toml cases");
    files
}

#[test]
fn valid_cases_parse() {
    for file in cases("valid-") {
        Config::load(&file).unwrap_or_else(|e| panic!("{}: {e}", file.display()));
    }
}

#[test]
fn invalid_cases_name_their_key() {
    for file in cases("invalid-") {
        let text = std::fs::read_to_string(&file).unwrap();
        let expected =
            text.lines().next().and_then(|l| l.strip_prefix("# expect: ")).expect("first line names the key");
        let err = Config::load(&file).expect_err(&format!("{} should be rejected", file.display()));
        let shown = err.to_string();
        assert!(shown.contains(expected), "{}: error {shown:?} does not name {expected}", file.display());
        assert!(err.line.is_some(), "{}: no line in {shown:?}", file.display());
    }
}
