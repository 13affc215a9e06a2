//! The `terraspec` binary without a daemon: usage errors, help, and the bounded, one-line
//! "no daemon" failure with exit code 2 for every command that waits on the daemon.
//!
//! Rendering itself is tested in the binary's unit tests (`commands::render`, `watch`,
//! `spectrum`), which work on synthetic snapshots.

#![allow(clippy::unwrap_used, reason = "a test: a panic is its failure report, helpers included")]

use std::io::Read;
use std::process::{Command, Output, Stdio};
use std::time::{Duration, Instant};

/// Longest a CLI call may take here: its own --timeout is 200 ms, so this only catches hangs.
const WATCHDOG: Duration = Duration::from_secs(30);

/// Runs the binary with `args`, killing it if it outlives the watchdog.
fn terraspec(args: &[&str]) -> Output {
    terraspec_with_prefix_env(args, None)
}

/// Runs the binary with `args` and `TERRASPEC_PREFIX` set to `prefix` (unset for `None`).
fn terraspec_with_prefix_env(args: &[&str], prefix: Option<&str>) -> Output {
    let mut command = Command::new(env!("CARGO_BIN_EXE_terraspec"));
    match prefix {
        Some(p) => command.env("TERRASPEC_PREFIX", p),
        None => command.env_remove("TERRASPEC_PREFIX"),
    };
    let mut child = command
        .args(args)
        .env_remove("RUST_LOG")
        .stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("the terraspec binary starts");
    let started = Instant::now();
    let status = loop {
        if let Some(status) = child.try_wait().unwrap() {
            break status;
        }
        if started.elapsed() > WATCHDOG {
            child.kill().unwrap();
            panic!("terraspec {args:?} hung for {WATCHDOG:?}");
        }
        std::thread::sleep(Duration::from_millis(20));
    };
    let (mut stdout, mut stderr) = (Vec::new(), Vec::new());
    child.stdout.take().unwrap().read_to_end(&mut stdout).unwrap();
    child.stderr.take().unwrap().read_to_end(&mut stderr).unwrap();
    Output { status, stdout, stderr }
}

/// A prefix no daemon publishes on.
fn absent_prefix(test: &str) -> String {
    format!("terraspec-nodaemon-{}-{test}", std::process::id())
}

#[test]
fn help_lists_every_command() {
    let out = terraspec(&["--help"]);
    assert!(out.status.success());
    let help = String::from_utf8(out.stdout).unwrap();
    for command in ["query", "watch", "render", "spectrum", "stats", "--prefix", "--timeout"] {
        assert!(help.contains(command), "help lacks {command}:\n{help}");
    }
}

#[test]
fn usage_errors_exit_2() {
    for args in [
        &["render", "--layer", "class"][..],
        &["render", "--layer", "mood", "-o", "x.png"],
        &["query", "1"],
        &["--timeout", "soon", "stats"],
    ] {
        let out = terraspec(args);
        assert_eq!(out.status.code(), Some(2), "{args:?}");
        assert!(!out.stderr.is_empty(), "{args:?} printed no usage error");
    }
}

#[test]
fn every_daemon_command_fails_fast_with_one_line_when_no_daemon_runs() {
    let png = std::env::temp_dir().join(format!("terraspec-nodaemon-{}.png", std::process::id()));
    let png = png.to_str().unwrap();
    for (name, args) in [
        ("query", &["query", "0", "0"][..]),
        ("watch", &["watch", "--once"]),
        ("render", &["render", "--layer", "friction", "-o", png]),
        ("spectrum", &["spectrum", "1", "-1", "-o", png]),
        ("stats", &["stats", "--json"]),
    ] {
        let prefix = absent_prefix(name);
        let mut all = vec!["--prefix", prefix.as_str(), "--timeout", "200ms"];
        all.extend_from_slice(args);
        let out = terraspec(&all);
        let stderr = String::from_utf8(out.stderr).unwrap();
        assert_eq!(out.status.code(), Some(2), "{name}: {stderr}");
        assert!(stderr.contains(&format!("no terraspecd is publishing on prefix '{prefix}'")), "{name}: {stderr}");
        assert!(stderr.contains("within 200ms"), "{name}: {stderr}");
        assert_eq!(stderr.trim_end().lines().count(), 1, "{name}: not one line: {stderr}");
        assert!(out.stdout.is_empty(), "{name} printed to stdout");
    }
    assert!(!std::path::Path::new(png).exists(), "a PNG was written without a map");
}

#[test]
fn prefix_comes_from_the_environment() {
    let prefix = absent_prefix("env");
    let out = terraspec_with_prefix_env(&["--timeout", "100ms", "stats"], Some(&prefix));
    assert_eq!(out.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&out.stderr).contains(&prefix));
}
