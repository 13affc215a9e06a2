//! `terraspec stats`: the daemon's counters and stage latencies, its online friction
//! correction from wheel contacts and, when ground truth is published, the live map's
//! class accuracy and friction error.

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

use anyhow::{Context, Result};
use serde_json::{json, Map, Value};
use terraspec_ipc::contact::ContactRejection;
use terraspec_ipc::correction::CorrectionTable;
use terraspec_ipc::decode_name;
use terraspec_ipc::frame::{FrameRejection, PoseRejection};
use terraspec_ipc::stats::{
    CandidateOutcome, InferencePrecision, InferenceProvider, ProviderCandidate, Stage, StatsSample,
};

use crate::cli::{GlobalArgs, StatsArgs};
use crate::connect::{Connection, DaemonError, TRUTH_GRACE};
use terraspec_eval::{score_map, Score};

/// Pause between checks for a new report in `--watch` (the daemon reports once a second).
const WATCH_POLL: Duration = Duration::from_millis(50);
/// How long to wait for the correction table once the stats arrived (the daemon sends both
/// together, and history hands the last one over at once).
const CORRECTIONS_GRACE: Duration = Duration::from_millis(500);

/// Runs `stats`.
pub fn run(global: &GlobalArgs, args: &StatsArgs) -> Result<()> {
    let conn = super::connect(global)?;
    let sample = conn.latest_stats()?;
    print(&sample, live_score(&conn)?, corrections(&conn)?.as_ref(), args.json);
    if args.watch {
        watch(&conn, sample.uptime_ns, args.json)?;
    }
    Ok(())
}

/// Prints every report newer than `printed_uptime_ns` until Ctrl-C or SIGTERM. A daemon
/// silent for `--timeout` (stopped, or restarting) is waited for, said once on stderr, and
/// its reports are printed again when it is back.
fn watch(conn: &Connection, mut printed_uptime_ns: u64, as_json: bool) -> Result<()> {
    let stop = Arc::new(AtomicBool::new(false));
    for signal in [signal_hook::consts::SIGINT, signal_hook::consts::SIGTERM] {
        signal_hook::flag::register(signal, Arc::clone(&stop)).context("cannot install signal handler")?;
    }
    let prefix = conn.names().prefix().to_string();
    let mut feed = Some(conn.stats_feed()?);
    let mut last_report = Instant::now();
    let mut waiting = false;
    while !stop.load(Ordering::Relaxed) {
        // A daemon that died may leave the feed broken: it is reopened while waiting.
        let latest = match feed.as_ref().map(|f| f.latest()) {
            Some(Ok(latest)) => latest,
            Some(Err(_)) | None => None,
        };
        match latest {
            // The new subscriber first receives the report already printed.
            Some(sample) if sample.uptime_ns == printed_uptime_ns => {}
            Some(sample) => {
                if waiting || sample.uptime_ns < printed_uptime_ns {
                    eprintln!(
                        "terraspecd on prefix '{prefix}' reports again (uptime {:.1} s)",
                        sample.uptime_ns as f64 * 1e-9
                    );
                }
                (last_report, waiting, printed_uptime_ns) = (Instant::now(), false, sample.uptime_ns);
                // A daemon that went away again between its report and the score's map is
                // waited for like a silent one: the report is printed without a score.
                let score = live_score(conn).or_else(absent_daemon)?;
                print(&sample, score, corrections(conn).unwrap_or(None).as_ref(), as_json);
            }
            None if last_report.elapsed() > conn.timeout() => {
                if !waiting {
                    eprintln!(
                        "no stats report from terraspecd on prefix '{prefix}' for {:?}: waiting for it (Ctrl-C ends)",
                        conn.timeout()
                    );
                    waiting = true;
                }
                // Reopened once per timeout, so a restarted daemon's service is found.
                feed = conn.stats_feed().ok();
                last_report = Instant::now();
            }
            None => std::thread::sleep(WATCH_POLL),
        }
    }
    Ok(())
}

/// `None` for a daemon that is not reachable; other errors stay errors.
fn absent_daemon<T>(e: anyhow::Error) -> Result<Option<T>> {
    match e.downcast_ref::<DaemonError>() {
        Some(DaemonError::NotReachable { .. }) => Ok(None),
        _ => Err(e),
    }
}

/// The map's score against the published truth, `None` without truth.
fn live_score(conn: &Connection) -> Result<Option<Score>> {
    let Some(truth) = conn.truth(TRUTH_GRACE.min(conn.timeout()))? else { return Ok(None) };
    Ok(Some(score_map(&conn.latest_map()?, &truth)))
}

/// The daemon's latest correction table (`None` from a daemon that sends none).
fn corrections(conn: &Connection) -> Result<Option<CorrectionTable>> {
    conn.corrections_within(CORRECTIONS_GRACE.min(conn.timeout()))
}

fn print(sample: &StatsSample, score: Option<Score>, corrections: Option<&CorrectionTable>, as_json: bool) {
    if as_json {
        println!("{}", Value::Object(flat_record(sample, score, corrections)));
    } else {
        print!("{}", table(sample, score, corrections));
    }
}

/// The (class, condition) names and entry of every correction with pairs.
fn fitted(t: &CorrectionTable) -> impl Iterator<Item = (String, &terraspec_ipc::correction::Correction)> {
    let m = t.condition_count.max(1) as usize;
    (0..t.class_count as usize).flat_map(move |c| {
        (0..m).filter_map(move |k| {
            let e = t.entry(c, k).filter(|e| e.cells > 0.0)?;
            let class = decode_name(&t.class_names[c]);
            let name =
                if m > 1 { format!("{class}_{}", decode_name(&t.condition_names[k])) } else { class.to_string() };
            Some((name, e))
        })
    })
}

/// Every rejection counter by its key: `rejected_<reason>` (frames), `pose_rejected_<reason>`
/// and `contact_rejected_<reason>`.
pub fn rejection_counts(s: &StatsSample) -> impl Iterator<Item = (String, u64)> + '_ {
    let frames = FrameRejection::ALL.into_iter().map(|r| (format!("rejected_{}", r.name()), s.rejected[r as usize]));
    let poses =
        PoseRejection::ALL.into_iter().map(|r| (format!("pose_rejected_{}", r.name()), s.pose_rejected[r as usize]));
    let contacts = ContactRejection::ALL
        .into_iter()
        .map(|r| (format!("contact_rejected_{}", r.name()), s.contact_rejected[r as usize]));
    frames.chain(poses).chain(contacts)
}

/// One flat JSON object: counters, `rejected_<reason>`, `pose_rejected_<reason>`,
/// `contact_rejected_<reason>`, `<stage>_<p50_us|p99_us|max_us|samples>`, per provider
/// candidate `candidate_<provider>_<precision>_<outcome|per_patch_us|spectrum_mse|class_agreement>`, the score keys
/// (null without truth), and per fitted (class, condition) and per contact source the
/// correction keys `correction_<class>[_<condition>]_<offset|scale|residual_std|cells>` and
/// `contact_source_<id>_<samples|variance_scale|bias>`.
pub fn flat_record(s: &StatsSample, score: Option<Score>, corrections: Option<&CorrectionTable>) -> Map<String, Value> {
    let mut m = Map::new();
    let counters: [(&str, Value); 27] = [
        ("uptime_s", json!(s.uptime_ns as f64 * 1e-9)),
        ("frames_received", json!(s.frames_received)),
        ("frames_processed", json!(s.frames_processed)),
        ("frames_dropped", json!(s.frames_dropped)),
        ("rejected_total", json!(s.rejected_total())),
        ("cells_updated", json!(s.cells_updated)),
        ("inference_batches", json!(s.inference_batches)),
        ("inference_patches", json!(s.inference_patches)),
        ("map_sequence", json!(s.map_sequence)),
        ("shifts_detected", json!(s.shifts_detected)),
        ("cells_observed", json!(s.cells_observed)),
        ("cells_total", json!(s.cells_total)),
        ("age_p50_ms", json!(s.age_p50_ms)),
        ("age_p99_ms", json!(s.age_p99_ms)),
        ("frames_overwritten", json!(s.frames_overwritten)),
        ("poses_received", json!(s.poses_received)),
        ("intake_resets", json!(s.intake_resets)),
        ("receive_errors", json!(s.receive_errors)),
        ("receive_capped", json!(s.receive_capped)),
        ("queries_served", json!(s.queries_served)),
        ("queries_bad", json!(s.queries_bad)),
        ("publish_failures", json!(s.publish_failures)),
        ("inference_provider", json!(InferenceProvider::from_wire(s.inference_provider).unwrap_or_default().name())),
        ("inference_precision", json!(InferencePrecision::from_wire(s.inference_precision).unwrap_or_default().name())),
        ("epoch", json!(s.epoch)),
        ("cell_budget", json!(s.cell_budget)),
        ("contacts_received", json!(s.contacts_received)),
    ];
    m.extend(counters.into_iter().map(|(k, v)| (k.to_string(), v)));
    m.extend(rejection_counts(s).map(|(k, v)| (k, json!(v))));
    for c in s.candidates() {
        let (provider, precision) = candidate_names(c);
        let key = format!("{provider}_{precision}");
        m.insert(format!("candidate_{key}_outcome"), json!(outcome_of(c).name()));
        m.insert(format!("candidate_{key}_per_patch_us"), json!(c.per_patch_us));
        m.insert(format!("candidate_{key}_spectrum_mse"), json!(c.spectrum_mse));
        m.insert(format!("candidate_{key}_class_agreement"), json!(c.class_agreement));
    }
    for stage in Stage::ALL {
        let l = &s.stages[stage as usize];
        m.insert(format!("{}_p50_us", stage.name()), json!(l.p50_us));
        m.insert(format!("{}_p99_us", stage.name()), json!(l.p99_us));
        m.insert(format!("{}_max_us", stage.name()), json!(l.max_us));
        m.insert(format!("{}_samples", stage.name()), json!(l.samples));
    }
    // NaN is not JSON; serde_json writes it as null, which is also what "no truth" means.
    m.insert("class_accuracy".into(), json!(score.map(|s| s.class_accuracy)));
    m.insert("friction_mae".into(), json!(score.map(|s| s.friction_mae)));
    m.insert("cells_scored".into(), json!(score.map(|s| s.cells_scored)));
    m.insert("friction_coverage_2sigma".into(), json!(score.map(|s| s.friction_coverage_2sigma)));
    if let Some(t) = corrections {
        m.insert("contacts_fused".into(), json!(t.contacts_fused));
        for (name, e) in fitted(t) {
            m.insert(format!("correction_{name}_offset"), json!(e.offset));
            m.insert(format!("correction_{name}_scale"), json!(e.scale));
            m.insert(format!("correction_{name}_residual_std"), json!(e.residual_std));
            m.insert(format!("correction_{name}_cells"), json!(e.cells));
        }
        for src in t.sources.iter().filter(|s| s.samples > 0) {
            m.insert(format!("contact_source_{}_samples", src.source), json!(src.samples));
            m.insert(format!("contact_source_{}_variance_scale", src.source), json!(src.variance_scale));
            m.insert(format!("contact_source_{}_bias", src.source), json!(src.bias));
        }
        let l = &t.learner;
        m.insert("learner_enabled".into(), json!(l.enabled != 0));
        m.insert("learner_pairs".into(), json!(l.pairs));
        m.insert("learner_learned".into(), json!(l.learned));
        m.insert("learner_effective_pairs".into(), json!(l.effective_pairs));
        m.insert("learner_holdout_mae".into(), json!(finite(l.holdout_mae)));
        m.insert("learner_holdout_coverage_2sigma".into(), json!(finite(l.holdout_coverage_2sigma)));
        m.insert("learner_calibration".into(), json!(l.calibration));
        m.insert("learner_cells_predicted".into(), json!(l.cells_predicted));
    }
    m
}

/// `v`, or `None` (JSON null) when it is NaN or infinite.
fn finite(v: f32) -> Option<f32> {
    v.is_finite().then_some(v)
}

/// A candidate's provider and precision names.
fn candidate_names(c: &ProviderCandidate) -> (&'static str, &'static str) {
    let provider = InferenceProvider::from_wire(c.provider).unwrap_or_default().name();
    (provider, InferencePrecision::from_wire(c.precision).unwrap_or_default().name())
}

fn outcome_of(c: &ProviderCandidate) -> CandidateOutcome {
    CandidateOutcome::from_wire(c.outcome).unwrap_or_default()
}

/// The human-readable table.
pub fn table(s: &StatsSample, score: Option<Score>, corrections: Option<&CorrectionTable>) -> String {
    let rejected: Vec<String> = FrameRejection::ALL
        .iter()
        .filter(|r| s.rejected[**r as usize] > 0)
        .map(|r| format!("{} {}", r.name(), s.rejected[*r as usize]))
        .collect();
    let poses_rejected: Vec<String> = PoseRejection::ALL
        .iter()
        .filter(|r| s.pose_rejected[**r as usize] > 0)
        .map(|r| format!("{} {}", r.name(), s.pose_rejected[*r as usize]))
        .collect();
    let mut out = format!("uptime        {:.1} s, map #{}\n", s.uptime_ns as f64 * 1e-9, s.map_sequence);
    out += &format!(
        "frames        {} received, {} processed, {} dropped, {} rejected{}\n",
        s.frames_received,
        s.frames_processed,
        s.frames_dropped,
        s.rejected_total(),
        if rejected.is_empty() { String::new() } else { format!(" ({})", rejected.join(", ")) }
    );
    out += &format!(
        "poses         {} received, {} rejected{}; {} intake resets\n",
        s.poses_received,
        s.pose_rejected.iter().sum::<u64>(),
        if poses_rejected.is_empty() { String::new() } else { format!(" ({})", poses_rejected.join(", ")) },
        s.intake_resets
    );
    let contacts_rejected: Vec<String> = ContactRejection::ALL
        .iter()
        .filter(|r| s.contact_rejected[**r as usize] > 0)
        .map(|r| format!("{} {}", r.name(), s.contact_rejected[*r as usize]))
        .collect();
    out += &format!(
        "contacts      {} received, {} rejected{}\n",
        s.contacts_received,
        s.contact_rejected.iter().sum::<u64>(),
        if contacts_rejected.is_empty() { String::new() } else { format!(" ({})", contacts_rejected.join(", ")) }
    );
    if s.receive_errors + s.publish_failures + s.queries_bad > 0 {
        out += &format!(
            "errors        {} receive, {} publish, {} bad queries\n",
            s.receive_errors, s.publish_failures, s.queries_bad
        );
    }
    out += &format!("cells         {} / {} observed, {} updates\n", s.cells_observed, s.cells_total, s.cells_updated);
    out += &format!("age           p50 {:.0} ms, p99 {:.0} ms\n", s.age_p50_ms, s.age_p99_ms);
    out += &format!(
        "inference     {} batches, {} patches, {} shifts detected ({} {}, budget {} cells)\n",
        s.inference_batches,
        s.inference_patches,
        s.shifts_detected,
        InferenceProvider::from_wire(s.inference_provider).unwrap_or_default().name(),
        InferencePrecision::from_wire(s.inference_precision).unwrap_or_default().name(),
        s.cell_budget
    );
    for c in s.candidates() {
        let measured = match outcome_of(c) {
            CandidateOutcome::FailedToLoad | CandidateOutcome::Unknown => String::new(),
            _ => format!(
                ", {:.1} µs/patch, spectrum MSE {:.2e}, classes {:.1}% as the CPU EP",
                c.per_patch_us,
                c.spectrum_mse,
                100.0 * c.class_agreement
            ),
        };
        let (provider, precision) = candidate_names(c);
        out += &format!("candidate     {provider} {precision} {}{measured}\n", outcome_of(c).name());
    }
    out += &format!("{:<13} {:>10} {:>10} {:>10} {:>8}\n", "stage (ms)", "p50", "p99", "max", "samples");
    for stage in Stage::ALL {
        let l = &s.stages[stage as usize];
        let ms = |us: f32| f64::from(us) * 1e-3;
        out += &format!(
            "{:<13} {:>10.3} {:>10.3} {:>10.3} {:>8}\n",
            stage.name(),
            ms(l.p50_us),
            ms(l.p99_us),
            ms(l.max_us),
            l.samples
        );
    }
    if let Some(t) = corrections {
        out += &correction_table(t);
    }
    if let Some(sc) = score {
        out += &format!(
            "accuracy      {:.1}% of {} scored cells, friction MAE {:.3}, ±2σ coverage {:.1}%\n",
            100.0 * sc.class_accuracy,
            sc.cells_scored,
            sc.friction_mae,
            100.0 * sc.friction_coverage_2sigma
        );
    }
    out
}

/// The correction per fitted (class, condition) and the contact sources' health.
fn correction_table(t: &CorrectionTable) -> String {
    let mut out = format!(
        "correction    {} contact samples fused; measured ≈ offset + scale × model (cells count as corrected from {} cells of their own)\n",
        t.contacts_fused, t.min_cells
    );
    let rows: Vec<_> = fitted(t).collect();
    if rows.is_empty() {
        out += "              no driven cell paired yet\n";
        return out;
    }
    out += &format!("  {:<24} {:>8} {:>7} {:>9} {:>7}\n", "class_condition", "offset", "scale", "resid σ", "cells");
    for (name, e) in rows {
        let applied = if e.cells >= t.min_cells { "" } else { "  (few cells of its own)" };
        out += &format!(
            "  {:<24} {:>+8.3} {:>7.3} {:>9.3} {:>7.1}{applied}\n",
            name, e.offset, e.scale, e.residual_std, e.cells
        );
    }
    for src in t.sources.iter().filter(|s| s.samples > 0) {
        out += &format!(
            "  source {:<5} {:>7} samples, variance ×{:.2}, bias {:+.3}\n",
            src.source, src.samples, src.variance_scale, src.bias
        );
    }
    out += &learner_line(&t.learner);
    out
}

/// The friction learner's line of the table.
fn learner_line(l: &terraspec_ipc::correction::LearnerSummary) -> String {
    if l.enabled == 0 {
        return "learner       off (a model without an embedding, or learner.enabled = false)\n".into();
    }
    let held_out = match (finite(l.holdout_mae), finite(l.holdout_coverage_2sigma)) {
        (Some(mae), Some(covered)) => format!("held-out MAE {mae:.3}, ±2σ coverage {:.0}%", 100.0 * covered),
        _ => "nothing held out yet".into(),
    };
    format!(
        "learner       {} pairs ({:.1} effective, {} learned since start), {held_out}, variance ×{:.2}; {} cells predicted\n",
        l.pairs, l.effective_pairs, l.learned, l.calibration, l.cells_predicted
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sample() -> StatsSample {
        let mut s = StatsSample { frames_received: 10, frames_processed: 8, cells_observed: 3, ..Default::default() };
        s.rejected[FrameRejection::NoPose as usize] = 2;
        s.stages[Stage::Inference as usize].p50_us = 1500.0;
        s.stages[Stage::Inference as usize].p99_us = 4000.0;
        s
    }

    #[test]
    fn json_record_is_flat_with_every_counter_stage_and_score_key() {
        let score = Score {
            class_accuracy: 0.75,
            friction_mae: 0.05,
            friction_coverage_2sigma: 0.9,
            condition_accuracy: f64::NAN,
            cells_scored: 4,
        };
        let record = flat_record(&sample(), Some(score), None);
        assert!(record.values().all(|v| !v.is_object() && !v.is_array()), "not flat: {record:?}");
        assert_eq!(record["frames_received"], 10);
        assert_eq!(record["rejected_no_pose"], 2);
        assert_eq!(record["rejected_total"], 2);
        assert_eq!(record["inference_p50_us"], 1500.0);
        assert_eq!(record["end_to_end_samples"], 0);
        assert_eq!(record["class_accuracy"], 0.75);
        assert_eq!(record["cells_scored"], 4);
        assert_eq!(record["inference_provider"], "unknown");
        assert_eq!(
            record.len(),
            27 + FrameRejection::COUNT + PoseRejection::COUNT + ContactRejection::COUNT + 4 * Stage::COUNT + 4
        );
    }

    #[test]
    fn json_record_without_truth_has_null_scores() {
        let record = flat_record(&sample(), None, None);
        assert!(record["class_accuracy"].is_null() && record["friction_mae"].is_null());
        let nan = Score {
            class_accuracy: f64::NAN,
            friction_mae: f64::NAN,
            friction_coverage_2sigma: f64::NAN,
            condition_accuracy: f64::NAN,
            cells_scored: 0,
        };
        assert!(flat_record(&sample(), Some(nan), None)["class_accuracy"].is_null());
    }

    #[test]
    fn table_lists_rejections_latencies_and_accuracy() {
        let score = Score {
            class_accuracy: 0.5,
            friction_mae: 0.125,
            friction_coverage_2sigma: 0.875,
            condition_accuracy: f64::NAN,
            cells_scored: 8,
        };
        let text = table(&sample(), Some(score), None);
        assert!(text.contains("2 rejected (no_pose 2)"), "{text}");
        assert!(text.contains("inference          1.500      4.000"), "{text}");
        assert!(text.contains("50.0% of 8 scored cells, friction MAE 0.125, ±2σ coverage 87.5%"), "{text}");
        assert!(!table(&sample(), None, None).contains("accuracy"));
    }

    #[test]
    fn provider_candidates_are_listed_with_what_the_check_measured() {
        let mut s = sample();
        s.candidate_count = 2;
        s.candidates[0] = ProviderCandidate {
            provider: InferenceProvider::Cpu as u32,
            precision: InferencePrecision::Fp32 as u32,
            outcome: CandidateOutcome::Chosen as u32,
            per_patch_us: 812.5,
            class_agreement: 1.0,
            ..Default::default()
        };
        s.candidates[1] = ProviderCandidate {
            provider: InferenceProvider::OpenVino as u32,
            precision: InferencePrecision::Bf16 as u32,
            outcome: CandidateOutcome::FailedToLoad as u32,
            ..Default::default()
        };
        let record = flat_record(&s, None, None);
        assert_eq!(record["candidate_cpu_fp32_outcome"], "chosen");
        assert_eq!(record["candidate_cpu_fp32_per_patch_us"], 812.5);
        assert_eq!(record["candidate_openvino_bf16_outcome"], "failed_to_load");
        let text = table(&s, None, None);
        assert!(
            text.contains(
                "candidate     cpu fp32 chosen, 812.5 µs/patch, spectrum MSE 0.00e0, classes 100.0% as the CPU EP"
            ),
            "{text}"
        );
        assert!(text.contains("candidate     openvino bf16 failed_to_load\n"), "{text}");
    }

    /// A table with asphalt dry fitted from 12 cells, asphalt wet from 2, and two wheels.
    fn corrections() -> CorrectionTable {
        use terraspec_ipc::correction::{Correction, SourceHealth};
        let mut t = CorrectionTable {
            class_count: 2,
            condition_count: 2,
            min_cells: 5.0,
            contacts_fused: 900,
            ..Default::default()
        };
        t.class_names[0] = terraspec_ipc::encode_name("asphalt");
        t.class_names[1] = terraspec_ipc::encode_name("grass");
        t.condition_names[0] = terraspec_ipc::encode_name("dry");
        t.condition_names[1] = terraspec_ipc::encode_name("wet");
        t.entries[0] = Correction { offset: 0.12, scale: 0.9, residual_std: 0.05, cells: 12.0 };
        t.entries[1] = Correction { offset: -0.02, scale: 1.0, residual_std: 0.08, cells: 2.0 };
        t.sources[0] = SourceHealth { source: 7, samples: 450, variance_scale: 1.0, bias: 0.01 };
        t.sources[1] = SourceHealth { source: 9, samples: 450, variance_scale: 6.5, bias: -0.2 };
        t
    }

    #[test]
    fn corrections_are_shown_per_fitted_class_and_condition_and_per_wheel() {
        let t = corrections();
        let text = table(&sample(), None, Some(&t));
        let words = text.split_whitespace().collect::<Vec<_>>().join(" ");
        assert!(words.contains("asphalt_dry +0.120 0.900 0.050 12.0 asphalt_wet"), "{text}");
        assert!(words.contains("asphalt_wet -0.020 1.000 0.080 2.0 (few cells of its own)"), "{text}");
        assert!(!text.contains("grass"), "classes without pairs are left out: {text}");
        assert!(words.contains("source 9 450 samples, variance ×6.50, bias -0.200"), "{text}");
        assert!(words.contains("learner off"), "{text}");
        let record = flat_record(&sample(), None, Some(&t));
        assert_eq!(record["correction_asphalt_dry_offset"], json!(0.12f32));
        assert_eq!(record["correction_asphalt_wet_cells"], 2.0);
        assert_eq!(record["contact_source_9_variance_scale"], 6.5);
        assert!(record.get("correction_grass_dry_offset").is_none());
        assert!(record.values().all(|v| !v.is_object() && !v.is_array()), "not flat");
    }

    #[test]
    fn the_learner_is_shown_with_its_held_out_fit() {
        let mut t = corrections();
        t.learner = terraspec_ipc::correction::LearnerSummary {
            enabled: 1,
            pairs: 120,
            learned: 130,
            effective_pairs: 96.5,
            holdout_mae: 0.031,
            holdout_coverage_2sigma: 0.94,
            calibration: 1.3,
            cells_predicted: 2400,
            reserved: 0,
        };
        let words = table(&sample(), None, Some(&t)).split_whitespace().collect::<Vec<_>>().join(" ");
        let want = "learner 120 pairs (96.5 effective, 130 learned since start), held-out MAE 0.031, ±2σ coverage 94%";
        assert!(words.contains(want), "{words}");
        let record = flat_record(&sample(), None, Some(&t));
        assert_eq!((record["learner_pairs"].clone(), record["learner_enabled"].clone()), (json!(120), json!(true)));
        t.learner.holdout_mae = f32::NAN;
        assert!(flat_record(&sample(), None, Some(&t))["learner_holdout_mae"].is_null());
    }
}
