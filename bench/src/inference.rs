//! `bench inference`: the model through the daemon's own engine, against the hardware and
//! against PyTorch.
//!
//! For every batch size and engine layout — one session with 1..cores intra-op threads, and
//! `cores` single-threaded sessions splitting the batch (`inference.sessions`) — it times
//! [`InferenceEngine::run`] and reports ms per batch and patches per second. FLOPs per
//! patch are counted from the ONNX graph ([`super::onnx`]); achieved GFLOP/s is compared
//! with the FMA peak measured by [`super::peak`] on as many cores as the layout uses. The
//! peer is PyTorch eager on the same architecture and threads, from `terraspec-train
//! bench` (run after the engine, never beside it).

use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::{Duration, Instant};

use anyhow::{bail, Context, Result};
use terraspec_core::config::sections::{ChoiceCache, Inference, OpenVinoPrecision, ProviderChoice};
use terraspec_ipc::stats::{InferencePrecision, InferenceProvider};
use terraspecd::inference::provider_check::CheckReport;
use terraspecd::inference::InferenceEngine;

use super::peak::{self, Isa, Peak};
use super::report::{fmt, Report, Table};
use super::{cores, machine_report, model_path, InferenceArgs, RunOptions, Summary};

/// Untimed runs before each measured case (ONNX Runtime plans memory on the first runs of a shape).
const WARMUP_RUNS: usize = 3;
/// Fewest measured runs per case, whatever the time budget.
const MIN_RUNS: usize = 5;

/// One engine layout.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Layout {
    /// One session with this many intra-op threads.
    Threads(usize),
    /// This many single-threaded sessions, each taking a share of the batch.
    Split(usize),
    /// The OpenVINO plugin EP (it schedules its own threads on every core).
    OpenVino(usize),
    /// The OpenVINO runtime driven directly, on this many threads, at this precision.
    OpenVinoDirect(usize, InferencePrecision),
}

impl Layout {
    fn cores_used(self) -> usize {
        match self {
            Layout::Threads(t) | Layout::Split(t) | Layout::OpenVino(t) | Layout::OpenVinoDirect(t, _) => t,
        }
    }

    fn key(self) -> String {
        match self {
            Layout::Threads(t) => format!("t{t}"),
            Layout::Split(_) => "split".into(),
            _ => self.candidate(),
        }
    }

    /// The provider candidate it measures, as `Backend::label` names it.
    fn candidate(self) -> String {
        match self {
            Layout::Threads(_) | Layout::Split(_) => "cpu".into(),
            Layout::OpenVino(_) => "openvino".into(),
            Layout::OpenVinoDirect(_, precision) => format!("openvino_direct_{}", precision.name()),
        }
    }

    fn describe(self) -> String {
        match self {
            Layout::Threads(t) => format!("1 session × {t} thread{}", if t == 1 { "" } else { "s" }),
            Layout::Split(k) => format!("{k} sessions × 1 thread"),
            Layout::OpenVino(_) => "OpenVINO plugin EP".into(),
            Layout::OpenVinoDirect(t, precision) => format!("OpenVINO direct, {} × {t} threads", precision.name()),
        }
    }

    /// The provider it must run on, for the providers that may fall back to the CPU EP.
    fn provider(self) -> Option<(InferenceProvider, InferencePrecision)> {
        match self {
            Layout::Threads(_) | Layout::Split(_) => None,
            Layout::OpenVino(_) => Some((InferenceProvider::OpenVino, InferencePrecision::Unknown)),
            Layout::OpenVinoDirect(_, precision) => Some((InferenceProvider::OpenVinoDirect, precision)),
        }
    }

    fn config(self, max_batch: usize) -> Inference {
        let (intra_threads, sessions, provider) = match self {
            Layout::Threads(t) => (t, 0, ProviderChoice::Cpu),
            Layout::Split(k) => (1, k, ProviderChoice::Cpu),
            Layout::OpenVino(t) => (t, 0, ProviderChoice::OpenVino),
            Layout::OpenVinoDirect(t, _) => (t, 0, ProviderChoice::OpenVinoDirect),
        };
        let openvino_precision = match self {
            Layout::OpenVinoDirect(_, InferencePrecision::Bf16) => OpenVinoPrecision::Bf16,
            _ => OpenVinoPrecision::Fp32,
        };
        // Every layout is measured, never taken from a remembered choice.
        let choice_cache = ChoiceCache::Off;
        Inference {
            intra_threads,
            sessions,
            max_batch,
            provider,
            openvino_precision,
            choice_cache,
            ..Inference::default()
        }
    }
}

/// Timing of one (layout, batch) case.
#[derive(Debug, Clone, Copy)]
struct Case {
    layout: Layout,
    batch: usize,
    /// ms per batch.
    ms: Summary,
}

impl Case {
    fn patches_per_s(&self) -> f64 {
        self.batch as f64 / (self.ms.p50 * 1e-3)
    }
}

/// Runs the inference benchmark.
pub fn run(args: &InferenceArgs, opts: RunOptions) -> Result<Report> {
    let model = model_path(args.model.as_deref())?;
    let max_threads = args.threads.unwrap_or_else(cores).max(1);
    let mut batches = args.batches.clone();
    batches.retain(|&b| b > 0);
    batches.sort_unstable();
    batches.dedup();
    anyhow::ensure!(!batches.is_empty(), "--batches names no batch size");
    let mut report = machine_report("terraspec bench inference");
    report.header_text("inference_model", &model.display().to_string());
    report.header_number("inference_threads_max", max_threads as f64);
    let flops = count_model_flops(&model, &mut report);
    let peak = peak::measure(peak::probe_time(opts))?;
    peak::describe(&peak, &mut report);
    let mut layouts: Vec<Layout> = (1..=max_threads).map(Layout::Threads).collect();
    if max_threads > 1 {
        layouts.push(Layout::Split(max_threads));
    }
    let (mut cases, mut input_hw, mut checks) = (Vec::new(), [0, 0], Vec::new());
    for layout in &layouts {
        let (timed, hw) = measure_layout(&model, *layout, &batches, opts, &mut checks)?;
        cases.extend(timed);
        input_hw = hw;
    }
    let mut providers =
        vec![Layout::OpenVino(max_threads), Layout::OpenVinoDirect(max_threads, InferencePrecision::Fp32)];
    if terraspecd::inference::providers::cpu_has_bf16() {
        providers.push(Layout::OpenVinoDirect(max_threads, InferencePrecision::Bf16));
    }
    for layout in providers {
        match measure_layout(&model, layout, &batches, opts, &mut checks) {
            Ok((timed, _)) => cases.extend(timed),
            Err(e) => report.missing(&format!("inference_candidate_{}", layout.candidate()), &format!("{e:#}")),
        }
    }
    describe_providers(&cases, &checks, &batches, &mut report);
    if let Err(e) = measure_start_up(&model, &mut report) {
        report.missing("inference_load", &format!("{e:#}"));
    }
    let pytorch = if args.no_pytorch {
        Err("--no-pytorch".to_string())
    } else {
        pytorch_baseline(args.pytorch.as_deref(), input_hw, &batches, max_threads, opts).map_err(|e| format!("{e:#}"))
    };
    describe(&cases, flops, &peak, pytorch.as_ref().map_err(String::as_str), max_threads, &mut report);
    Ok(report)
}

/// FLOPs per patch from the graph; `None` (with a note) when the graph cannot be counted.
fn count_model_flops(model: &Path, report: &mut Report) -> Option<f64> {
    let counted = std::fs::read(model).context("reading the model").and_then(|bytes| super::onnx::count_flops(&bytes));
    match counted {
        Ok(count) => {
            report.header_number("inference_gflop_per_patch", count.total() / 1e9);
            report.note(&format!(
                "FLOPs counted from the ONNX graph: {} Conv nodes {:.4} GFLOP + {} Gemm/MatMul nodes {:.4} GFLOP per patch (1 FMA = 2 FLOPs).",
                count.conv_nodes,
                count.conv / 1e9,
                count.dense_nodes,
                count.dense / 1e9
            ));
            Some(count.total())
        }
        Err(e) => {
            report.missing("inference_gflop_per_patch", &format!("{e:#}"));
            None
        }
    }
}

fn load(model: &Path, layout: Layout, max_batch: usize) -> Result<InferenceEngine> {
    let mut progress = |line: &str| eprintln!("[bench] {line}");
    let check_batch = model.with_file_name("check-batch.png");
    InferenceEngine::load(&layout.config(max_batch), model, &check_batch, &mut progress)
        .with_context(|| format!("loading {} as {}", model.display(), layout.describe()))
}

/// What choosing a provider costs a start: loading with `provider = "cpu"`, with `auto`
/// and no remembered choice (every candidate checked) and with `auto` again (the choice
/// remembered by the first), each to a warmed-up engine at the default `[inference]`.
fn measure_start_up(model: &Path, report: &mut Report) -> Result<()> {
    let dir = tempfile::tempdir().context("a folder for the remembered choice")?;
    let check_batch = model.with_file_name("check-batch.png");
    let mut progress = |line: &str| eprintln!("[bench] {line}");
    let mut timed = |cfg: &Inference| -> Result<(f64, String)> {
        let start = Instant::now();
        let engine = InferenceEngine::load(cfg, model, &check_batch, &mut progress)?;
        Ok((start.elapsed().as_secs_f64() * 1e3, engine.backend().label()))
    };
    let cpu = Inference { provider: ProviderChoice::Cpu, choice_cache: ChoiceCache::Off, ..Inference::default() };
    let auto = Inference { choice_cache: ChoiceCache::File(dir.path().join("choices.json")), ..Inference::default() };
    let (cpu_ms, _) = timed(&cpu)?;
    let (first_ms, chosen) = timed(&auto)?;
    let (remembered_ms, again) = timed(&auto)?;
    anyhow::ensure!(chosen == again, "the remembered start chose {again}, the check {chosen}");
    report.figure("inference_load_cpu_ms", cpu_ms);
    report.figure("inference_load_auto_check_ms", first_ms);
    report.figure("inference_load_auto_remembered_ms", remembered_ms);
    report.figure("inference_load_remembered_extra_ms", remembered_ms - cpu_ms);
    report.header_text("inference_auto_choice", &chosen);
    report.note(&format!(
        "Start-up at the default [inference] (max-batch {}): provider = \"cpu\" {} ms; auto with every candidate checked {} ms (chose {chosen}); auto with that choice remembered {} ms.",
        cpu.max_batch,
        fmt(cpu_ms),
        fmt(first_ms),
        fmt(remembered_ms)
    ));
    Ok(())
}

/// Times every batch size on one engine layout; also returns the model's input side.
fn measure_layout(
    model: &Path,
    layout: Layout,
    batches: &[usize],
    opts: RunOptions,
    checks: &mut Vec<CheckReport>,
) -> Result<(Vec<Case>, [usize; 2])> {
    let max_batch = *batches.last().context("no batch sizes")?;
    let mut engine = load(model, layout, max_batch)?;
    if let Some((provider, precision)) = layout.provider() {
        let backend = engine.backend();
        let runs = backend.provider() == provider
            && (precision == InferencePrecision::Unknown || backend.precision() == precision);
        if !runs {
            bail!("{} failed to load or to agree with the CPU EP (see the log above)", layout.describe());
        }
        checks.extend(engine.check_reports().iter().filter(|c| c.provider == provider).cloned());
    }
    fill_patches(engine.input_mut());
    let budget = Duration::from_millis(if opts.quick { 300 } else { 1200 });
    let cases = batches
        .iter()
        .map(|&batch| {
            for _ in 0..WARMUP_RUNS {
                engine.run(batch)?;
            }
            let mut times = Vec::new();
            let start = Instant::now();
            while match opts.iterations {
                Some(n) => (times.len() as u64) < n,
                None => times.len() < MIN_RUNS || start.elapsed() < budget,
            } {
                let t = Instant::now();
                engine.run(batch)?;
                std::hint::black_box(engine.predictions(batch));
                times.push(t.elapsed().as_secs_f64() * 1e3);
            }
            let ms = Summary::of(&times, 0).context("no run was timed")?;
            Ok(Case { layout, batch, ms })
        })
        .collect::<Result<Vec<_>>>()?;
    Ok((cases, engine.info().input_hw))
}

/// Deterministic pseudo-random pixels: the model's cost does not depend on them, but
/// constant input could let a runtime take shortcuts.
fn fill_patches(input: &mut [u8]) {
    let mut state = 0x2545_f491_4f6c_dd1du64;
    for b in input.iter_mut() {
        state ^= state << 13;
        state ^= state >> 7;
        state ^= state << 17;
        *b = (state >> 24) as u8;
    }
}

/// PyTorch eager patches/s by (batch, threads).
type Baseline = Vec<(usize, usize, f64)>;

fn lookup(baseline: &Baseline, batch: usize, threads: usize) -> Option<f64> {
    baseline.iter().find(|(b, t, _)| *b == batch && *t == threads).map(|r| r.2)
}

/// Runs `terraspec-train bench` for the same input size, batches and threads.
fn pytorch_baseline(
    explicit: Option<&Path>,
    [h, w]: [usize; 2],
    batches: &[usize],
    max_threads: usize,
    opts: RunOptions,
) -> Result<Baseline> {
    if h != w {
        bail!("terraspec-train bench builds square inputs only; the model takes {h}×{w}");
    }
    let program = terraspec_train(explicit)?;
    let out = std::env::temp_dir().join(format!("terraspec-bench-pytorch-{}.json", std::process::id()));
    let list = |v: &mut dyn Iterator<Item = usize>| v.map(|x| x.to_string()).collect::<Vec<_>>().join(",");
    let seconds = if opts.quick { "0.3" } else { "1.0" };
    eprintln!("[bench] PyTorch eager baseline: {} bench (same architecture, {h}×{w})", program.display());
    let output = Command::new(&program)
        .args(["bench", "--sizes", &h.to_string(), "--seconds", seconds])
        .args(["--batches", &list(&mut batches.iter().copied())])
        .args(["--threads", &list(&mut (1..=max_threads))])
        .arg("--json")
        .arg(&out)
        .output()
        .with_context(|| format!("running {}", program.display()))?;
    if !output.status.success() {
        let stderr = String::from_utf8_lossy(&output.stderr);
        let tail: Vec<&str> = stderr.lines().rev().take(3).collect();
        bail!("{} bench failed ({}): {}", program.display(), output.status, tail.join(" / "));
    }
    let text = std::fs::read_to_string(&out).with_context(|| format!("reading {}", out.display()))?;
    let _ = std::fs::remove_file(&out);
    parse_baseline(&text)
}

/// Rows `{"threads", "batch", "torch_img_s"}` of `terraspec-train bench --json`.
fn parse_baseline(text: &str) -> Result<Baseline> {
    let rows: Vec<serde_json::Value> =
        serde_json::from_str(text).context("terraspec-train bench wrote no JSON list")?;
    rows.iter()
        .map(|r| {
            let field =
                |k: &str| r.get(k).and_then(serde_json::Value::as_f64).with_context(|| format!("row without {k}"));
            Ok((field("batch")? as usize, field("threads")? as usize, field("torch_img_s")?))
        })
        .collect()
}

/// `terraspec-train` of the project's Python environment.
fn terraspec_train(explicit: Option<&Path>) -> Result<PathBuf> {
    if let Some(p) = explicit {
        return Ok(p.to_path_buf());
    }
    let relative = Path::new(".venv/bin/terraspec-train");
    let in_tree = Path::new(env!("CARGO_MANIFEST_DIR")).join("..").join(relative);
    [relative.to_path_buf(), in_tree].into_iter().find(|p| p.is_file()).context(
        "no .venv/bin/terraspec-train here or in the source tree (scripts/python-env makes it; or pass --pytorch)",
    )
}

/// The tables and figures.
fn describe(
    cases: &[Case],
    flops: Option<f64>,
    peak: &Peak,
    pytorch: Result<&Baseline, &str>,
    all: usize,
    report: &mut Report,
) {
    let mut table = Table::new(
        &format!("Inference per batch and engine layout ({} cores)", all),
        &[
            "batch",
            "layout",
            "ms/batch p50",
            "ms/batch p99",
            "patches/s",
            "GFLOP/s",
            "of its unit's peak",
            "PyTorch patches/s",
            "× PyTorch",
        ],
    );
    for c in cases {
        let gflops = flops.map_or(f64::NAN, |f| f * c.patches_per_s() / 1e9);
        let fraction = gflops / unit_peak(peak, c.layout);
        let torch = pytorch.ok().and_then(|b| lookup(b, c.batch, c.layout.cores_used())).unwrap_or(f64::NAN);
        let key = format!("inference_b{}_{}", c.batch, c.layout.key());
        report.figure(&format!("{key}_ms_p50"), c.ms.p50);
        report.figure(&format!("{key}_ms_p99"), c.ms.p99);
        report.figure(&format!("{key}_patches_per_s"), c.patches_per_s());
        report.figure(&format!("{key}_fraction_of_peak"), fraction);
        table.row(vec![
            c.batch.to_string(),
            c.layout.describe(),
            fmt(c.ms.p50),
            fmt(c.ms.p99),
            fmt(c.patches_per_s()),
            fmt(gflops),
            percent(fraction),
            fmt(torch),
            ratio(c.patches_per_s() / torch),
        ]);
    }
    report.table(table);
    headline(cases, flops, peak, pytorch, all, report);
    if let Err(why) = pytorch {
        report.note(&format!("PyTorch baseline not measured: {why}"));
    }
}

/// Per batch, the best layout on all cores against the all-core peak and PyTorch on all cores.
fn headline(
    cases: &[Case],
    flops: Option<f64>,
    peak: &Peak,
    pytorch: Result<&Baseline, &str>,
    all: usize,
    report: &mut Report,
) {
    let mut table = Table::new(
        &format!("Best layout on all {all} cores, per batch"),
        &["batch", "best layout", "patches/s", "of peak", "PyTorch patches/s", "× PyTorch"],
    );
    let mut batches: Vec<usize> = cases.iter().map(|c| c.batch).collect();
    batches.dedup();
    batches.sort_unstable();
    batches.dedup();
    for batch in batches {
        let best = cases
            .iter()
            .filter(|c| c.batch == batch && c.layout.cores_used() == all)
            .max_by(|a, b| a.patches_per_s().total_cmp(&b.patches_per_s()));
        let Some(best) = best else { continue };
        let rate = best.patches_per_s();
        let fraction = flops.map_or(f64::NAN, |f| f * rate / 1e9 / unit_peak(peak, best.layout));
        let torch = pytorch.ok().and_then(|b| lookup(b, batch, all)).unwrap_or(f64::NAN);
        report.figure(&format!("inference_b{batch}_patches_per_s"), rate);
        report.figure(&format!("inference_b{batch}_fraction_of_peak"), fraction);
        if let (Some(f), Some(avx2), None) = (flops, peak.of_isa(Isa::Avx2, all), best.layout.provider()) {
            report.figure(&format!("inference_b{batch}_fraction_of_avx2_peak"), f * rate / 1e9 / avx2);
        }
        report.figure(
            &format!("inference_b{batch}_best_sessions"),
            match best.layout {
                Layout::Split(k) => k as f64,
                _ => 0.0,
            },
        );
        report.figure(&format!("inference_b{batch}_pytorch_patches_per_s"), torch);
        report.figure(&format!("inference_b{batch}_ratio_vs_pytorch"), rate / torch);
        table.row(vec![
            batch.to_string(),
            best.layout.describe(),
            fmt(rate),
            percent(fraction),
            fmt(torch),
            ratio(rate / torch),
        ]);
    }
    report.table(table);
}

/// The peak of the unit a layout computes on: the bf16 units for the OpenVINO plugin where
/// the CPU has them (it then runs bf16) and for the direct runtime at bf16, the best fp32
/// unit otherwise.
fn unit_peak(peak: &Peak, layout: Layout) -> f64 {
    let cores = layout.cores_used();
    match layout {
        Layout::OpenVino(_) if terraspecd::inference::providers::cpu_has_bf16() => {
            peak.bf16_with_threads(cores).unwrap_or_else(|| peak.with_threads(cores))
        }
        Layout::OpenVinoDirect(_, InferencePrecision::Bf16) => {
            peak.bf16_with_threads(cores).unwrap_or_else(|| peak.with_threads(cores))
        }
        _ => peak.with_threads(cores),
    }
}

/// Per batch, every provider candidate's fastest layout against the fastest CPU-EP layout
/// of the same run, and the check-batch agreement that let each in. The unprefixed
/// `inference_check_*` keys describe the candidate fastest at the engine's configured
/// batch (or the largest measured one).
fn describe_providers(cases: &[Case], checks: &[CheckReport], batches: &[usize], report: &mut Report) {
    let mut names: Vec<String> = cases.iter().map(|c| c.layout.candidate()).collect();
    names.dedup();
    let mut header = vec!["batch".to_string()];
    header.extend(names.iter().map(|n| format!("{n} ms")));
    header.extend(["best provider".to_string(), "× CPU EP".to_string()]);
    let header: Vec<&str> = header.iter().map(String::as_str).collect();
    let mut table = Table::new("Execution providers per batch (fastest layout of each, same run)", &header);
    let configured = Inference::default().max_batch;
    let reference = if batches.contains(&configured) { configured } else { *batches.last().unwrap_or(&configured) };
    let mut chosen_at_reference = "cpu".to_string();
    for &batch in batches {
        let of = |name: &str| {
            cases
                .iter()
                .filter(|c| c.batch == batch && c.layout.candidate() == name)
                .map(|c| c.ms.p50)
                .min_by(f64::total_cmp)
        };
        let Some(cpu) = of("cpu") else { continue };
        let mut row = vec![batch.to_string()];
        let mut best = ("cpu".to_string(), cpu);
        for name in &names {
            let ms = of(name);
            if let Some(ms) = ms {
                report.figure(&format!("inference_candidate_{name}_b{batch}_ms_p50"), ms);
                if ms < best.1 {
                    best = (name.clone(), ms);
                }
            }
            row.push(ms.map_or("—".into(), fmt));
        }
        report.figure(&format!("inference_b{batch}_best_ratio_vs_cpu"), cpu / best.1);
        report.header_text(&format!("inference_b{batch}_best_provider"), &best.0);
        row.extend([best.0.clone(), ratio(cpu / best.1)]);
        table.row(row);
        if batch == reference {
            chosen_at_reference = best.0;
        }
    }
    report.table(table);
    for check in checks {
        let name = candidate_name(check);
        report.figure(&format!("inference_check_{name}_spectrum_mse_delta"), check.spectrum_mse_delta);
        report.figure(&format!("inference_check_{name}_class_agreement"), check.class_agreement);
        report.note(&format!(
            "{name} against the CPU EP on the committed check batch ({} patches): spectrum MSE difference {:.3e}, classes equal on {:.2} % ({}).",
            check.patches,
            check.spectrum_mse_delta,
            check.class_agreement * 100.0,
            if check.agrees() { "agrees" } else { "disagrees" }
        ));
    }
    let chosen = checks.iter().find(|c| candidate_name(c) == chosen_at_reference);
    let (mse, agreement) = chosen.map_or((0.0, 1.0), |c| (c.spectrum_mse_delta, c.class_agreement));
    report.header_text("inference_check_provider", &chosen_at_reference);
    report.figure("inference_check_spectrum_mse_delta", mse);
    report.figure("inference_check_class_agreement", agreement);
    if let Some(patches) = checks.first().map(|c| c.patches) {
        report.figure("inference_check_patches", patches as f64);
    }
}

/// A check report's candidate name, as [`Layout::candidate`] spells it.
fn candidate_name(check: &CheckReport) -> String {
    match check.provider {
        InferenceProvider::OpenVinoDirect => format!("{}_{}", check.provider.name(), check.precision.name()),
        other => other.name().to_string(),
    }
}

fn percent(fraction: f64) -> String {
    if fraction.is_finite() {
        format!("{:.1} %", fraction * 100.0)
    } else {
        "—".into()
    }
}

fn ratio(r: f64) -> String {
    if r.is_finite() {
        format!("{}×", fmt(r))
    } else {
        "—".into()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_python_bench_json_is_read_by_batch_and_threads() {
        let text = r#"[{"input": "48x48", "threads": 1, "batch": 1, "torch_img_s": 50.5, "ort_img_s": 120.0},
                       {"input": "48x48", "threads": 2, "batch": 16, "torch_img_s": 190.0, "ort_img_s": 400.0}]"#;
        let rows = parse_baseline(text).unwrap();
        assert_eq!(lookup(&rows, 16, 2), Some(190.0));
        assert_eq!(lookup(&rows, 16, 1), None);
        assert!(parse_baseline("{}").is_err());
    }

    #[test]
    fn layouts_map_onto_the_engine_config() {
        let c = Layout::Split(2).config(16);
        assert_eq!((c.intra_threads, c.sessions, c.max_batch), (1, 2, 16));
        let c = Layout::Threads(2).config(4);
        assert_eq!((c.intra_threads, c.sessions), (2, 0));
        assert_eq!(Layout::Threads(2).key(), "t2");
        let direct = Layout::OpenVinoDirect(2, InferencePrecision::Bf16);
        let c = direct.config(32);
        assert_eq!(
            (c.provider, c.openvino_precision, c.choice_cache),
            (ProviderChoice::OpenVinoDirect, OpenVinoPrecision::Bf16, ChoiceCache::Off)
        );
        assert_eq!(
            (direct.key(), Layout::Split(2).candidate()),
            ("openvino_direct_bf16".to_string(), "cpu".to_string())
        );
    }
}
