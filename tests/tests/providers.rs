//! `inference.provider = "auto"` against a real daemon: a missing plugin and a plugin that
//! disagrees with the CPU EP both fall back to the CPU EP with a warning, never a crash;
//! whatever is chosen is what the stats report.

use terraspec_ipc::stats::{InferenceProvider, StatsSample};
use terraspec_tests::ports::TestPlanner;
use terraspec_tests::{test_model, unique_prefix, wait_for, write_config, DaemonProcess, WATCHDOG};

/// Starts a daemon with `config` and returns its first stats report and its log.
fn start_with(test: &str, config: &str) -> (StatsSample, String) {
    let dir = tempfile::tempdir().unwrap();
    let prefix = unique_prefix(test);
    let path = write_config(dir.path(), config);
    let model = test_model();
    let mut daemon = DaemonProcess::start(
        dir.path(),
        "d",
        &[
            "--config",
            path.to_str().unwrap(),
            "--prefix",
            &prefix,
            "--model",
            model.to_str().unwrap(),
            "--snapshot",
            dir.path().join("map.snapshot").to_str().unwrap(),
        ],
    );
    let planner = TestPlanner::open(&prefix);
    let stats = wait_for("the first stats report", WATCHDOG, || {
        assert!(daemon.is_running(), "the daemon exited:\n{}", daemon.log_text());
        planner.latest_stats()
    });
    (stats, daemon.log_text())
}

#[test]
fn a_missing_plugin_leaves_the_cpu_ep_with_a_warning() {
    let (stats, log) = start_with(
        "no-plugin",
        "[inference]\nprovider = \"auto\"\nopenvino-plugin = \"/nonexistent/libonnxruntime_providers_openvino_plugin.so\"\n",
    );
    assert_eq!(InferenceProvider::from_wire(stats.inference_provider).unwrap_or_default(), InferenceProvider::Cpu);
    assert!(log.contains("OpenVINO is not a candidate") && log.contains("no such file"), "{log}");
}

#[test]
fn a_forced_plugin_that_cannot_serve_leaves_the_cpu_ep_with_its_reason() {
    // Exact agreement is a legal tightening no other kernel meets. Where the plugin offers
    // this CPU a device (Intel), it loads, runs the check batch and is refused for
    // disagreeing; where it offers none (AMD), it fails to load. Either way the CPU EP
    // serves and the log names which of the two happened, so the test holds on every x86
    // CPU. The disagreement rule itself is unit-tested in `provider_check`.
    let (stats, log) = start_with("disagree", "[inference]\nprovider = \"openvino\"\ncheck-max-spectrum-mse = 0.0\n");
    assert_eq!(
        InferenceProvider::from_wire(stats.inference_provider).unwrap_or_default(),
        InferenceProvider::Cpu,
        "{log}"
    );
    let disagreed = log.contains("disagrees with the CPU EP");
    let unavailable = log.contains("provider failed to load; not a candidate") && log.contains("openvino");
    assert!(disagreed ^ unavailable, "neither (or both) reasons logged for refusing OpenVINO:\n{log}");
}

#[test]
fn auto_reports_the_provider_the_check_batch_chose() {
    let (stats, log) = start_with("auto", "[inference]\nprovider = \"auto\"\n");
    let chosen = InferenceProvider::from_wire(stats.inference_provider).unwrap_or_default();
    let line = log
        .lines()
        .map(without_colours)
        .find(|l| l.contains("execution provider chosen by the check batch"))
        .unwrap_or_else(|| panic!("no choice logged:\n{log}"));
    assert!(line.contains(&format!("provider=\"{}\"", chosen.name())), "stats say {chosen:?}, the log: {line}");
}

/// A log line without its ANSI colour sequences.
fn without_colours(line: &str) -> String {
    let mut out = String::with_capacity(line.len());
    let mut chars = line.chars();
    while let Some(c) = chars.next() {
        if c == '\u{1b}' {
            chars.by_ref().find(|c| c.is_ascii_alphabetic());
        } else {
            out.push(c);
        }
    }
    out
}
