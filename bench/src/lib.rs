//! terraspec-bench: side-by-side figures for terraspec's speed claims
//! (`terraspec-bench <what>`, or `terraspec bench <what>`, which runs this binary).
//!
//! Each benchmark measures a terraspec path and its peer in the same run, so the ratios
//! hold on a noisy machine: iceoryx2 frames against a Unix socket copy (`transport`),
//! ONNX Runtime against the measured FMA peak and PyTorch eager (`inference`), the whole
//! daemon cycle split by stage (`pipeline`) and a planner's read of the latest map
//! (`read`). Figures are medians and 99th percentiles after a warm-up; tables are Markdown
//! (they go straight into `docs/benchmarks.md`), `--json` prints one flat object whose
//! keys name each figure and its unit. Nothing here asserts a timing.

pub mod alloc_count;
pub mod inference;
pub mod onnx;
pub mod peak;
pub mod pipeline;
pub mod read;
pub mod report;
pub mod transport;

use std::path::{Path, PathBuf};

use anyhow::Result;
use clap::{Args, Parser, Subcommand};

use report::Report;

/// The `terraspec-bench` command line.
#[derive(Debug, Parser)]
#[command(
    name = "terraspec-bench",
    version,
    about = "Measure transport, inference, pipeline and planner-read speed against their peers."
)]
pub struct BenchCli {
    /// Service prefix the benchmarks' daemons and ports run under.
    #[arg(long, global = true, env = "TERRASPEC_PREFIX", default_value = terraspec_ipc::services::DEFAULT_PREFIX)]
    pub prefix: String,
    /// What to measure.
    #[command(flatten)]
    pub bench: BenchArgs,
}

/// The benchmark and the options every benchmark reads.
#[derive(Debug, Args)]
pub struct BenchArgs {
    /// Which benchmark.
    #[command(subcommand)]
    pub what: BenchWhat,
    /// Print one flat JSON object (keys name figure and unit) instead of tables.
    #[arg(long, global = true)]
    pub json: bool,
    /// A short run (a few seconds per benchmark), for smoke tests; figures are noisier.
    #[arg(long, global = true)]
    pub quick: bool,
    /// Measured iterations per case (warm-up excluded); each benchmark has its own default.
    #[arg(long, global = true, value_parser = clap::value_parser!(u64).range(10..))]
    pub iterations: Option<u64>,
}

/// The benchmarks.
#[derive(Debug, Subcommand)]
pub enum BenchWhat {
    /// Frame delivery latency, iceoryx2 zero-copy vs a Unix domain socket copy (1, 8, 25 MB).
    Transport,
    /// Patches/s and ms/batch of the model per batch and threads, vs the FMA peak and PyTorch.
    Inference(InferenceArgs),
    /// Frame stamp → map visible to a subscriber, split by stage, on an in-process daemon.
    Pipeline(PipelineArgs),
    /// A planner's event wake-up → one cell of the latest 200 × 200 map read.
    Read(ReadArgs),
    /// This machine's FP32 FMA peak (GFLOP/s), per core and on all cores.
    Peak,
    /// Every benchmark in turn, one merged report.
    All(AllArgs),
}

/// `terraspec bench inference`.
#[derive(Debug, Clone, Args)]
pub struct InferenceArgs {
    /// Model to run (default: the shipped models/terraspec-rsnet-cell.onnx).
    #[arg(long)]
    pub model: Option<PathBuf>,
    /// Batch sizes, comma-separated.
    #[arg(long, value_delimiter = ',', default_values_t = [1usize, 4, 16, 64])]
    pub batches: Vec<usize>,
    /// Most threads (default: all cores); every count from 1 is measured.
    #[arg(long)]
    pub threads: Option<usize>,
    /// `terraspec-train` of the Python environment, for the PyTorch eager baseline
    /// (default: .venv/bin/terraspec-train of the working directory or the source tree).
    #[arg(long)]
    pub pytorch: Option<PathBuf>,
    /// Skip the PyTorch baseline.
    #[arg(long)]
    pub no_pytorch: bool,
}

/// `terraspec bench pipeline`.
#[derive(Debug, Clone, Args)]
pub struct PipelineArgs {
    /// Model to run (default: the shipped models/terraspec-rsnet-cell.onnx).
    #[arg(long)]
    pub model: Option<PathBuf>,
    /// terraspecd config (default: the embedded default config).
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// Frames per second of the synthetic camera.
    #[arg(long, default_value_t = 10.0)]
    pub fps: f64,
    /// Measured time after the warm-up (default 20 s, 5 s with --quick).
    #[arg(long, value_parser = terraspec_core::units::parse_duration)]
    pub duration: Option<std::time::Duration>,
    /// Asset folder of the synthetic world.
    #[arg(long)]
    pub assets: Option<PathBuf>,
    /// Override `inference.sessions` (0: one multi-threaded session; k: k single-threaded ones).
    #[arg(long)]
    pub sessions: Option<usize>,
    /// Override `schedule.budget-cells` (with `--latency-target-ms 0`: a fixed budget).
    #[arg(long)]
    pub budget_cells: Option<usize>,
    /// Override `schedule.latency-target-ms` (0 keeps the budget fixed).
    #[arg(long)]
    pub latency_target_ms: Option<f64>,
    /// Override `inference.provider` (auto, cpu, openvino, cuda, tensorrt).
    #[arg(long)]
    pub provider: Option<String>,
}

/// `terraspec bench read`.
#[derive(Debug, Clone, Args)]
pub struct ReadArgs {
    /// Map cells along x.
    #[arg(long, default_value_t = 200)]
    pub width: u32,
    /// Map cells along y.
    #[arg(long, default_value_t = 200)]
    pub height: u32,
}

/// `terraspec bench all`.
#[derive(Debug, Clone, Args)]
pub struct AllArgs {
    /// Model for `inference` and `pipeline` (default: the shipped model).
    #[arg(long)]
    pub model: Option<PathBuf>,
    /// Skip the PyTorch baseline.
    #[arg(long)]
    pub no_pytorch: bool,
}

/// Options every benchmark reads.
#[derive(Debug, Clone, Copy)]
pub struct RunOptions {
    /// Short run.
    pub quick: bool,
    /// Measured iterations, when given.
    pub iterations: Option<u64>,
}

impl RunOptions {
    /// `--iterations`, else `quick` or `full` by `--quick`.
    pub fn iterations_or(&self, full: u64, quick: u64) -> u64 {
        self.iterations.unwrap_or(if self.quick { quick } else { full })
    }
}

/// Runs `terraspec-bench …` against services under `prefix`.
pub fn run(prefix: &str, args: &BenchArgs) -> Result<()> {
    let opts = RunOptions { quick: args.quick, iterations: args.iterations };
    let report = match &args.what {
        BenchWhat::Transport => transport::run(prefix, opts)?,
        BenchWhat::Inference(a) => inference::run(a, opts)?,
        BenchWhat::Pipeline(a) => pipeline::run(prefix, a, opts)?,
        BenchWhat::Read(a) => read::run(prefix, a, opts)?,
        BenchWhat::Peak => peak::run(opts)?,
        BenchWhat::All(a) => run_all(prefix, a, opts)?,
    };
    report.print(args.json);
    Ok(())
}

fn run_all(prefix: &str, args: &AllArgs, opts: RunOptions) -> Result<Report> {
    let inference_args = InferenceArgs {
        model: args.model.clone(),
        batches: vec![1, 4, 16, 64],
        threads: None,
        pytorch: None,
        no_pytorch: args.no_pytorch,
    };
    let pipeline_args = PipelineArgs {
        model: args.model.clone(),
        config: None,
        fps: 10.0,
        duration: None,
        assets: None,
        sessions: None,
        budget_cells: None,
        latency_target_ms: None,
        provider: None,
    };
    let mut all = Report::new("terraspec bench all");
    all.merge(transport::run(prefix, opts)?);
    all.merge(read::run(prefix, &ReadArgs { width: 200, height: 200 }, opts)?);
    all.merge(inference::run(&inference_args, opts)?);
    all.merge(pipeline::run(prefix, &pipeline_args, opts)?);
    Ok(all)
}

/// The shipped model, `models/terraspec-rsnet-cell.onnx`, looked up in the working
/// directory and then in the source tree; `explicit` wins when given.
pub fn model_path(explicit: Option<&Path>) -> Result<PathBuf> {
    if let Some(p) = explicit {
        anyhow::ensure!(p.is_file(), "model {} does not exist", p.display());
        return Ok(p.to_path_buf());
    }
    let shipped = Path::new(terraspec_core::config::raw::RawModel::default().path.as_str()).to_path_buf();
    let in_tree = Path::new(env!("CARGO_MANIFEST_DIR")).join("..").join(&shipped);
    [shipped.clone(), in_tree].into_iter().find(|p| p.is_file()).ok_or_else(|| {
        anyhow::anyhow!(
            "the shipped model {} is not there (train and export it, or pass --model FILE, e.g. a contract fixture)",
            shipped.display()
        )
    })
}

/// A unique service prefix below `prefix`, so a benchmark never meets a running daemon.
pub fn bench_prefix(prefix: &str, what: &str) -> String {
    format!("{prefix}-bench-{what}-{}", std::process::id())
}

/// CLOCK_MONOTONIC in ns: one clock for every thread and process of this machine, so a
/// stamp written by a publisher can be compared with the time its receiver read it.
pub fn monotonic_ns() -> u64 {
    let mut ts = libc::timespec { tv_sec: 0, tv_nsec: 0 };
    // SAFETY: `ts` is a valid, writable timespec; CLOCK_MONOTONIC always exists on Linux.
    unsafe { libc::clock_gettime(libc::CLOCK_MONOTONIC, &mut ts) };
    ts.tv_sec as u64 * 1_000_000_000 + ts.tv_nsec as u64
}

/// Median, 99th percentile and extremes of a set of durations.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Summary {
    /// Median.
    pub p50: f64,
    /// 99th percentile (nearest rank).
    pub p99: f64,
    /// Smallest.
    pub min: f64,
    /// Largest.
    pub max: f64,
    /// Samples.
    pub n: usize,
}

impl Summary {
    /// Summary of `samples` after dropping the first `warmup` of them; `None` when nothing is left.
    pub fn of(samples: &[f64], warmup: usize) -> Option<Summary> {
        let mut kept: Vec<f64> = samples.iter().skip(warmup).copied().collect();
        if kept.is_empty() {
            return None;
        }
        kept.sort_by(f64::total_cmp);
        let rank = |q: f64| kept[((kept.len() as f64 * q).ceil() as usize).clamp(1, kept.len()) - 1];
        Some(Summary { p50: rank(0.5), p99: rank(0.99), min: kept[0], max: kept[kept.len() - 1], n: kept.len() })
    }

    /// The same summary with every figure multiplied by `factor` (unit changes).
    pub fn scaled(self, factor: f64) -> Summary {
        Summary {
            p50: self.p50 * factor,
            p99: self.p99 * factor,
            min: self.min * factor,
            max: self.max * factor,
            ..self
        }
    }
}

/// Warm-up samples to drop from `n`: a tenth, at least 5 (the caller measures `n + warmup`).
pub fn warmup_of(n: u64) -> u64 {
    (n / 10).max(5)
}

/// The CPU model named in /proc/cpuinfo, or "unknown".
pub fn cpu_model() -> String {
    std::fs::read_to_string("/proc/cpuinfo")
        .ok()
        .and_then(|text| {
            text.lines()
                .find(|l| l.starts_with("model name"))
                .and_then(|l| l.split_once(':'))
                .map(|(_, v)| v.trim().to_string())
        })
        .unwrap_or_else(|| "unknown".into())
}

/// Cores this process may run on.
pub fn cores() -> usize {
    std::thread::available_parallelism().map(|n| n.get()).unwrap_or(1)
}

/// The 1-minute load average: how busy the machine was around the run.
pub fn load_average() -> Option<f64> {
    std::fs::read_to_string("/proc/loadavg").ok()?.split_whitespace().next()?.parse().ok()
}

/// A report whose header names the machine.
pub fn machine_report(title: &str) -> Report {
    let mut r = Report::new(title);
    r.header_text("machine_cpu", &cpu_model());
    r.header_number("machine_cores", cores() as f64);
    if let Some(load) = load_average() {
        r.header_number("machine_loadavg_1m", load);
    }
    r
}

#[cfg(test)]
mod tests {
    use super::*;
    use clap::CommandFactory;

    #[test]
    fn summary_uses_nearest_rank_after_the_warmup() {
        let samples: Vec<f64> = (0..110).map(|i| if i < 10 { 1e9 } else { (i - 9) as f64 }).collect();
        let s = Summary::of(&samples, 10).unwrap();
        assert_eq!((s.p50, s.p99, s.min, s.max, s.n), (50.0, 99.0, 1.0, 100.0, 100));
        assert!(Summary::of(&samples, 110).is_none());
    }

    #[test]
    fn bench_options_parse_before_and_after_the_benchmark() {
        let cli = BenchCli::try_parse_from(["terraspec-bench", "--json", "inference", "--batches", "1,16", "--quick"])
            .unwrap();
        let args = cli.bench;
        assert!(args.json && args.quick);
        match args.what {
            BenchWhat::Inference(a) => assert_eq!(a.batches, vec![1, 16]),
            other => panic!("parsed as {other:?}"),
        }
        assert!(BenchCli::try_parse_from(["terraspec-bench", "transport", "--iterations", "3"]).is_err());
        BenchCli::command().debug_assert();
    }

    #[test]
    fn monotonic_clock_moves_forward() {
        let a = monotonic_ns();
        let b = monotonic_ns();
        assert!(b >= a && a > 0);
    }
}
