//! `inference.provider` against a real daemon: a missing plugin or runtime and a plugin that
//! disagrees with the CPU EP all fall back to the CPU EP with a warning, never a crash; the
//! OpenVINO runtime driven directly runs and agrees on any x86-64 CPU; whatever is chosen
//! is what the stats report, with every candidate's check result; a remembered choice
//! skips the check and reports the same candidates.

#![allow(clippy::unwrap_used, reason = "a test: a panic is its failure report, helpers included")]

use terraspec_ipc::stats::{CandidateOutcome, InferencePrecision, InferenceProvider, StatsSample};
use terraspec_tests::ports::TestPlanner;
use terraspec_tests::{small_check_batch, test_model, unique_prefix, wait_for, write_config, DaemonProcess, WATCHDOG};

/// Starts a daemon with `config` and returns its first stats report and its log.
fn start_with(test: &str, config: &str) -> (StatsSample, String) {
    let dir = tempfile::tempdir().unwrap();
    start_in(dir.path(), test, config)
}

/// Rows of the shipped check batch the tests check on (128 patches of its 512): each full
/// check runs every candidate over them four times.
const CHECK_ROWS: u32 = 4;

/// [`start_with`] in `dir`; `config` opens with `[inference]`, and the check runs on the
/// first [`CHECK_ROWS`] rows of the shipped check batch.
fn start_in(dir: &std::path::Path, test: &str, config: &str) -> (StatsSample, String) {
    let prefix = unique_prefix(test);
    let batch = small_check_batch(dir, CHECK_ROWS);
    let body = config.strip_prefix("[inference]\n").expect("a provider test's config opens with [inference]");
    let path = write_config(dir, &format!("[inference]\ncheck-batch = {:?}\n{body}", batch.to_str().unwrap()));
    let model = test_model();
    let mut daemon = DaemonProcess::start(
        dir,
        "d",
        &[
            "--config",
            path.to_str().unwrap(),
            "--prefix",
            &prefix,
            "--model",
            model.to_str().unwrap(),
            "--snapshot",
            dir.join("map.snapshot").to_str().unwrap(),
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
        "[inference]\nprovider = \"openvino\"\nopenvino-plugin = \"/nonexistent/libonnxruntime_providers_openvino_plugin.so\"\n",
    );
    assert_eq!(InferenceProvider::from_wire(stats.inference_provider).unwrap_or_default(), InferenceProvider::Cpu);
    assert!(log.contains("OpenVINO is not a candidate") && log.contains("no such file"), "{log}");
    assert_eq!(stats.candidate_count, 0, "no candidate besides the CPU EP, so no check ran: {stats:?}");
}

/// The stats' candidates as (provider, outcome), checking the chosen one is the provider
/// in use and the CPU EP, the reference, comes first.
fn candidates(stats: &StatsSample) -> Vec<(InferenceProvider, CandidateOutcome)> {
    let list: Vec<_> = stats
        .candidates()
        .iter()
        .map(|c| {
            let provider = InferenceProvider::from_wire(c.provider).unwrap_or_default();
            (provider, CandidateOutcome::from_wire(c.outcome).unwrap_or_default())
        })
        .collect();
    assert_eq!(list.first().map(|c| c.0), Some(InferenceProvider::Cpu), "{list:?}");
    let chosen: Vec<_> = list.iter().filter(|c| c.1 == CandidateOutcome::Chosen).map(|c| c.0).collect();
    assert_eq!(chosen, [InferenceProvider::from_wire(stats.inference_provider).unwrap_or_default()], "{list:?}");
    assert!(stats.candidates()[0].per_patch_us > 0.0, "the CPU EP was timed: {:?}", stats.candidates()[0]);
    list
}

#[test]
fn a_forced_plugin_that_cannot_serve_leaves_the_cpu_ep_with_its_reason() {
    // Exact agreement is a legal tightening no other kernel meets. Where the plugin offers
    // this CPU a device (Intel), it loads, runs the check batch and is refused for
    // disagreeing; where it offers none (AMD), it fails to load. Either way the CPU EP
    // serves and the log names which of the two happened, so the test holds on every x86
    // CPU. The disagreement rule itself is unit-tested in `provider_check`.
    let (stats, log) = start_with(
        "disagree",
        "[inference]\nprovider = \"openvino\"\ncheck-max-spectrum-mse = 0.0\nchoice-cache = \"off\"\n",
    );
    assert_eq!(
        InferenceProvider::from_wire(stats.inference_provider).unwrap_or_default(),
        InferenceProvider::Cpu,
        "{log}"
    );
    let disagreed = log.contains("disagrees with the CPU EP");
    let unavailable = log.contains("provider failed to load; not a candidate") && log.contains("openvino");
    assert!(disagreed ^ unavailable, "neither (or both) reasons logged for refusing OpenVINO:\n{log}");
    let refused = if disagreed { CandidateOutcome::Disagreed } else { CandidateOutcome::FailedToLoad };
    assert_eq!(
        candidates(&stats),
        [(InferenceProvider::Cpu, CandidateOutcome::Chosen), (InferenceProvider::OpenVino, refused)]
    );
}

#[test]
fn auto_reports_the_provider_the_check_batch_chose() {
    let (stats, log) = start_with("auto", "[inference]\nprovider = \"auto\"\nchoice-cache = \"off\"\n");
    let chosen = InferenceProvider::from_wire(stats.inference_provider).unwrap_or_default();
    let line = log
        .lines()
        .map(without_colours)
        .find(|l| l.contains("execution provider chosen by the check batch"))
        .unwrap_or_else(|| panic!("no choice logged:\n{log}"));
    assert!(line.contains(&format!("provider=\"{}\"", chosen.name())), "stats say {chosen:?}, the log: {line}");
    // A choice was logged, so the check ran: the CPU EP and every candidate are listed, the
    // plugin and the direct runtime among them unless they were not found (whether they
    // then loaded on this CPU or not).
    let list = candidates(&stats);
    assert!(list.len() >= 2, "the CPU EP and at least one candidate: {list:?}");
    let found = !log.contains("OpenVINO is not a candidate");
    assert_eq!(list.iter().any(|c| c.0 == InferenceProvider::OpenVino), found, "{list:?}\n{log}");
    let found = !log.contains("the OpenVINO runtime is not a candidate");
    assert_eq!(list.iter().any(|c| c.0 == InferenceProvider::OpenVinoDirect), found, "{list:?}\n{log}");
}

#[test]
fn the_openvino_runtime_driven_directly_runs_and_agrees_on_this_cpu() {
    // Named, it is used whenever it agrees, even where the CPU EP is faster; fp32 on every
    // x86-64 CPU (bf16 is a second candidate only where the CPU has the units).
    let (stats, log) = start_with(
        "direct",
        "[inference]\nprovider = \"openvino-direct\"\nopenvino-precision = \"fp32\"\nchoice-cache = \"off\"\n",
    );
    assert_eq!(
        InferenceProvider::from_wire(stats.inference_provider).unwrap_or_default(),
        InferenceProvider::OpenVinoDirect,
        "{log}"
    );
    assert_eq!(InferencePrecision::from_wire(stats.inference_precision).unwrap_or_default(), InferencePrecision::Fp32);
    assert_eq!(
        candidates(&stats),
        [
            (InferenceProvider::Cpu, CandidateOutcome::Slower),
            (InferenceProvider::OpenVinoDirect, CandidateOutcome::Chosen)
        ]
    );
    let direct = stats.candidates()[1];
    assert!(direct.per_patch_us > 0.0, "{direct:?}");
    assert!(direct.spectrum_mse <= 1e-5 && direct.class_agreement >= 0.995, "{direct:?}");
}

#[test]
fn a_missing_openvino_runtime_leaves_the_cpu_ep_with_a_warning() {
    let (stats, log) = start_with(
        "no-runtime",
        "[inference]\nprovider = \"openvino-direct\"\nopenvino-runtime = \"/nonexistent/libopenvino_c.so\"\n",
    );
    assert_eq!(InferenceProvider::from_wire(stats.inference_provider).unwrap_or_default(), InferenceProvider::Cpu);
    assert!(log.contains("the OpenVINO runtime is not a candidate") && log.contains("no such file"), "{log}");
    assert_eq!(stats.candidate_count, 0, "{stats:?}");
}

#[test]
fn a_remembered_choice_skips_the_check_and_reports_the_same_candidates() {
    let dir = tempfile::tempdir().unwrap();
    let file = dir.path().join("choices.json");
    let config = format!("[inference]\nprovider = \"auto\"\nchoice-cache = {:?}\n", file.to_str().unwrap());
    let (first, log) = start_in(dir.path(), "remember-1", &config);
    assert!(log.contains("execution provider chosen by the check batch"), "{log}");
    let text = std::fs::read_to_string(&file).unwrap();
    assert!(text.contains("\"chosen\"") && text.contains("model: "), "{text}");
    let (second, log) = start_in(dir.path(), "remember-2", &config);
    assert!(log.contains("chosen by an earlier check on this CPU, model and runtimes"), "{log}");
    assert!(!log.contains("execution provider chosen by the check batch"), "{log}");
    assert_eq!(second.inference_provider, first.inference_provider);
    assert_eq!(second.candidates(), first.candidates(), "the remembered reports");
    // Another setting is another key: the check runs again.
    let other = format!("{config}max-batch = 16\n");
    let (_, log) = start_in(dir.path(), "remember-3", &other);
    assert!(log.contains("execution provider chosen by the check batch"), "{log}");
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

#[test]
fn a_remembered_openvino_choice_is_confirmed_on_a_sample_and_used() {
    let dir = tempfile::tempdir().unwrap();
    let file = dir.path().join("choices.json");
    let config = format!(
        "[inference]\nprovider = \"openvino-direct\"\nopenvino-precision = \"fp32\"\nchoice-cache = {:?}\n",
        file.to_str().unwrap()
    );
    let (first, log) = start_in(dir.path(), "confirm-1", &config);
    assert!(log.contains("execution provider chosen by the check batch"), "{log}");
    let (second, log) = start_in(dir.path(), "confirm-2", &config);
    assert!(log.contains("chosen by an earlier check on this CPU, model and runtimes"), "{log}");
    assert!(!log.contains("no longer agrees") && !log.contains("checking again"), "{log}");
    let direct = InferenceProvider::OpenVinoDirect as u32;
    assert_eq!((first.inference_provider, second.inference_provider), (direct, direct));
    assert_eq!(second.candidates(), first.candidates());
}
