//! `terraspecd`'s command line: config checking, the printed default, and start-up errors
//! that name what is at fault.

use std::process::Command;

use terraspec_tests::{bin, fixtures_dir, repo_root};

fn terraspecd(args: &[&str]) -> (Option<i32>, String, String) {
    let out = Command::new(bin("terraspecd")).args(args).current_dir(repo_root()).output().expect("run terraspecd");
    (
        out.status.code(),
        String::from_utf8_lossy(&out.stdout).into_owned(),
        String::from_utf8_lossy(&out.stderr).into_owned(),
    )
}

#[test]
fn check_config_accepts_the_shipped_file_and_names_the_key_of_a_bad_one() {
    let (code, stdout, _) = terraspecd(&["--config", "config/terraspecd.toml", "--check-config"]);
    assert_eq!(code, Some(0));
    assert!(stdout.contains("config OK"));
    let dir = tempfile::tempdir().unwrap();
    let bad = dir.path().join("bad.toml");
    std::fs::write(&bad, "[map]\nresolution = 0.25\n\n[schedule]\nbudget-cells = 0\n").unwrap();
    let (code, _, stderr) = terraspecd(&["--config", bad.to_str().unwrap(), "--check-config"]);
    assert_eq!(code, Some(1));
    assert!(stderr.contains("bad.toml: line 5: schedule.budget-cells: must be within"), "{stderr}");
}

#[test]
fn printed_default_config_is_the_shipped_file() {
    let (code, stdout, _) = terraspecd(&["--print-default-config"]);
    assert_eq!(code, Some(0));
    assert_eq!(stdout, std::fs::read_to_string(repo_root().join("config/terraspecd.toml")).unwrap());
}

#[test]
fn a_model_that_breaks_the_contract_stops_start_up_naming_file_and_fault() {
    let model = fixtures_dir().join("wrong-input-dtype.onnx");
    let (code, _, stderr) =
        terraspecd(&["--model", model.to_str().unwrap(), "--prefix", "tst-badmodel", "--snapshot", ""]);
    assert_eq!(code, Some(1));
    assert!(stderr.contains("wrong-input-dtype.onnx") && stderr.contains("must be uint8"), "{stderr}");
}
