//! `bench peak`: this machine's FP32 fused multiply-add peak, measured, not looked up.
//!
//! The probe keeps 12 independent vector accumulators busy with `vfmadd` (2 FLOPs per
//! lane): enough chains to cover the FMA latency (4–5 cycles) times the FMA units of
//! current x86 cores, so the figure is the throughput limit, not the latency one. It runs
//! with AVX2 (8 lanes) and, where the CPU has it, AVX-512F (16 lanes): ONNX Runtime's
//! kernels use the widest of the two, so the peak is the better of both. It runs on 1 to
//! all cores at once; the all-core figure is what a multi-threaded model run can hope for
//! (clocks drop when every core is busy, so it may be less than cores × one core).

use std::sync::Barrier;
use std::time::{Duration, Instant};

use anyhow::{Context, Result};

use super::report::{fmt, Report, Table};
use super::{cores, machine_report, RunOptions};

/// Independent accumulator chains of the probe.
const CHAINS: usize = 12;
/// Rounds per timing check while calibrating.
const CALIBRATION_ROUNDS: u64 = 1 << 16;

/// A vector instruction set the probe can run.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Isa {
    /// 256-bit AVX2 + FMA3.
    Avx2,
    /// 512-bit AVX-512F.
    Avx512,
}

impl Isa {
    /// Both, narrowest first.
    pub const ALL: [Isa; 2] = [Isa::Avx2, Isa::Avx512];

    /// FLOPs of one probe round: chains × lanes × 2 (multiply and add).
    fn flops_per_round(self) -> f64 {
        let lanes = match self {
            Isa::Avx2 => 8.0,
            Isa::Avx512 => 16.0,
        };
        CHAINS as f64 * lanes * 2.0
    }

    /// Short stable name.
    pub fn name(self) -> &'static str {
        match self {
            Isa::Avx2 => "avx2",
            Isa::Avx512 => "avx512",
        }
    }

    /// True when this CPU runs it.
    pub fn available(self) -> bool {
        #[cfg(target_arch = "x86_64")]
        {
            match self {
                Isa::Avx2 => is_x86_feature_detected!("avx2") && is_x86_feature_detected!("fma"),
                Isa::Avx512 => is_x86_feature_detected!("avx512f"),
            }
        }
        #[cfg(not(target_arch = "x86_64"))]
        {
            false
        }
    }
}

/// Measured peak, GFLOP/s, for each count of busy cores (index 0 = one core).
#[derive(Debug, Clone, PartialEq)]
pub struct Peak {
    /// Per instruction set the CPU has: GFLOP/s summed over `i + 1` threads probing together.
    pub by_isa: Vec<(Isa, Vec<f64>)>,
}

impl Peak {
    /// Peak with `threads` cores busy (clamped to what was measured): the best instruction set.
    pub fn with_threads(&self, threads: usize) -> f64 {
        self.by_isa.iter().map(|(_, g)| g[threads.clamp(1, g.len()) - 1]).fold(f64::NAN, f64::max)
    }

    /// Peak of one instruction set with `threads` cores busy, `None` when the CPU lacks it.
    pub fn of_isa(&self, isa: Isa, threads: usize) -> Option<f64> {
        self.by_isa.iter().find(|(i, _)| *i == isa).map(|(_, g)| g[threads.clamp(1, g.len()) - 1])
    }

    /// Cores measured.
    pub fn max_threads(&self) -> usize {
        self.by_isa.first().map_or(0, |(_, g)| g.len())
    }
}

/// Runs the probe alone, as `bench peak`.
pub fn run(opts: RunOptions) -> Result<Report> {
    let peak = measure(probe_time(opts))?;
    let mut report = machine_report("terraspec bench peak");
    report.header_number("peak_threads_max", peak.max_threads() as f64);
    describe(&peak, &mut report);
    Ok(report)
}

/// How long each probe runs: long enough for turbo clocks to settle.
pub fn probe_time(opts: RunOptions) -> Duration {
    Duration::from_millis(if opts.quick { 150 } else { 600 })
}

/// Adds the peak's table and figures (`peak_t<T>_gflops`, `peak_<isa>_t<T>_gflops`).
pub fn describe(peak: &Peak, report: &mut Report) {
    let mut columns = vec!["busy cores".to_string()];
    columns.extend(peak.by_isa.iter().map(|(isa, _)| format!("{} GFLOP/s", isa.name())));
    columns.extend(["peak GFLOP/s".into(), "peak per core".into()]);
    let columns: Vec<&str> = columns.iter().map(String::as_str).collect();
    let mut table = Table::new("FP32 FMA peak (built-in probe)", &columns);
    for t in 1..=peak.max_threads() {
        let mut row = vec![t.to_string()];
        for (isa, g) in &peak.by_isa {
            report.figure(&format!("peak_{}_t{t}_gflops", isa.name()), g[t - 1]);
            row.push(fmt(g[t - 1]));
        }
        let best = peak.with_threads(t);
        report.figure(&format!("peak_t{t}_gflops"), best);
        row.extend([fmt(best), fmt(best / t as f64)]);
        table.row(row);
    }
    report.table(table);
}

/// Measures the peak with 1 to all cores busy, each for about `time`, for every
/// instruction set the CPU has.
pub fn measure(time: Duration) -> Result<Peak> {
    let mut by_isa = Vec::new();
    for isa in Isa::ALL.into_iter().filter(|i| i.available()) {
        let rounds = calibrate(isa, time)?;
        let gflops = (1..=cores()).map(|t| run_threads(isa, t, rounds)).collect::<Result<Vec<_>>>()?;
        by_isa.push((isa, gflops));
    }
    anyhow::ensure!(!by_isa.is_empty(), "no FMA probe for this CPU (it needs AVX2 + FMA or AVX-512F)");
    Ok(Peak { by_isa })
}

/// Rounds that take about `time` on one core.
fn calibrate(isa: Isa, time: Duration) -> Result<u64> {
    let start = Instant::now();
    let mut rounds = 0;
    while start.elapsed() < time / 4 {
        std::hint::black_box(probe(isa, CALIBRATION_ROUNDS).context("the FMA probe cannot run")?);
        rounds += CALIBRATION_ROUNDS;
    }
    Ok(((rounds as f64) * time.as_secs_f64() / start.elapsed().as_secs_f64()) as u64)
}

/// GFLOP/s of `threads` threads each running `rounds` rounds together.
fn run_threads(isa: Isa, threads: usize, rounds: u64) -> Result<f64> {
    let barrier = Barrier::new(threads + 1);
    let (elapsed, ok) = std::thread::scope(|scope| {
        let workers: Vec<_> = (0..threads)
            .map(|_| {
                scope.spawn(|| {
                    barrier.wait();
                    probe(isa, rounds)
                })
            })
            .collect();
        barrier.wait();
        let start = Instant::now();
        let results: Vec<Option<f32>> = workers.into_iter().map(|w| w.join().ok().flatten()).collect();
        (start.elapsed(), results.iter().all(Option::is_some))
    });
    anyhow::ensure!(ok, "an FMA probe thread failed");
    Ok(isa.flops_per_round() * rounds as f64 * threads as f64 / elapsed.as_secs_f64() / 1e9)
}

/// Runs `rounds` probe rounds; `None` when the CPU lacks `isa`.
fn probe(isa: Isa, rounds: u64) -> Option<f32> {
    if !isa.available() {
        return None;
    }
    let rounds = std::hint::black_box(rounds);
    #[cfg(target_arch = "x86_64")]
    {
        // SAFETY: the CPU has the instruction set, checked just above.
        Some(unsafe {
            match isa {
                Isa::Avx2 => fma_rounds_avx2(rounds),
                Isa::Avx512 => fma_rounds_avx512(rounds),
            }
        })
    }
    #[cfg(not(target_arch = "x86_64"))]
    {
        let _ = rounds;
        None
    }
}

/// The AVX2 kernel: [`CHAINS`] independent FMA chains per round.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
unsafe fn fma_rounds_avx2(rounds: u64) -> f32 {
    use std::arch::x86_64::*;
    // x ← x·a + b with |a| < 1 stays finite for any number of rounds.
    let (a, b) = (_mm256_set1_ps(0.999_9), _mm256_set1_ps(1.0e-4));
    let mut acc = [_mm256_setzero_ps(); CHAINS];
    for (i, x) in acc.iter_mut().enumerate() {
        *x = _mm256_set1_ps(i as f32);
    }
    for _ in 0..rounds {
        // A fixed-length array loop the compiler fully unrolls into register chains.
        for x in acc.iter_mut() {
            *x = _mm256_fmadd_ps(*x, a, b);
        }
    }
    let mut sum = _mm256_setzero_ps();
    for x in acc {
        sum = _mm256_add_ps(sum, x);
    }
    let mut lanes = [0.0f32; 8];
    // SAFETY: `lanes` holds exactly 8 f32 and the store is unaligned.
    unsafe { _mm256_storeu_ps(lanes.as_mut_ptr(), sum) };
    lanes.iter().sum()
}

/// The AVX-512F kernel: [`CHAINS`] independent FMA chains per round.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f")]
unsafe fn fma_rounds_avx512(rounds: u64) -> f32 {
    use std::arch::x86_64::*;
    let (a, b) = (_mm512_set1_ps(0.999_9), _mm512_set1_ps(1.0e-4));
    let mut acc = [_mm512_setzero_ps(); CHAINS];
    for (i, x) in acc.iter_mut().enumerate() {
        *x = _mm512_set1_ps(i as f32);
    }
    for _ in 0..rounds {
        for x in acc.iter_mut() {
            *x = _mm512_fmadd_ps(*x, a, b);
        }
    }
    let mut sum = _mm512_setzero_ps();
    for x in acc {
        sum = _mm512_add_ps(sum, x);
    }
    _mm512_reduce_add_ps(sum)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    #[cfg(target_arch = "x86_64")]
    fn the_probe_reports_a_positive_peak_per_thread_count() {
        let peak = measure(Duration::from_millis(20)).unwrap();
        assert_eq!(peak.max_threads(), cores());
        assert!(peak.by_isa.iter().all(|(_, g)| g.iter().all(|v| *v > 0.0)));
        assert_eq!(peak.with_threads(999), peak.with_threads(cores()));
    }
}
