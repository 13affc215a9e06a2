//! `bench peak`: this machine's arithmetic peak per unit, measured, not looked up.
//!
//! The FP32 probes keep 12 independent vector accumulators busy with `vfmadd` (2 FLOPs
//! per lane): enough chains to cover the FMA latency (4–5 cycles) times the FMA units of
//! current x86 cores, so the figure is the throughput limit, not the latency one. They run
//! with AVX2 (8 lanes) and, where the CPU has it, AVX-512F (16 lanes): ONNX Runtime's CPU
//! kernels use the widest of the two, so the FP32 peak is the better of both.
//!
//! Where the CPU has them, two bf16 units are probed too: AVX512-BF16 (`vdpbf16ps`, 12
//! chains, 2 bf16 products per f32 lane: 64 FLOPs an instruction) and AMX-BF16
//! (`tdpbf16ps` on four 16×16 f32 accumulator tiles from two A and two B tiles of
//! 16×32 bf16: 16,384 FLOPs an instruction), which OpenVINO uses for bf16 inference. AMX
//! needs the kernel's permission for tile data (`arch_prctl(ARCH_REQ_XCOMP_PERM)`); without
//! it the unit is reported absent.
//!
//! Each runs on 1 to all cores at once; the all-core figure is what a multi-threaded model
//! run can hope for (clocks drop when every core is busy, so it may be less than cores ×
//! one core).

use std::sync::Barrier;
use std::time::{Duration, Instant};

use anyhow::{Context, Result};

use super::report::{fmt, Report, Table};
use super::{cores, machine_report, RunOptions};

/// Independent accumulator chains of the probe.
const CHAINS: usize = 12;
/// Rounds per timing check while calibrating.
const CALIBRATION_ROUNDS: u64 = 1 << 16;

/// An arithmetic unit the probe can run.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Isa {
    /// 256-bit AVX2 + FMA3, fp32.
    Avx2,
    /// 512-bit AVX-512F, fp32.
    Avx512,
    /// AVX512-BF16 dot products, bf16 in, fp32 out.
    Avx512Bf16,
    /// AMX-BF16 tile matrix multiply, bf16 in, fp32 out.
    AmxBf16,
}

impl Isa {
    /// Every unit, fp32 first, narrowest first.
    pub const ALL: [Isa; 4] = [Isa::Avx2, Isa::Avx512, Isa::Avx512Bf16, Isa::AmxBf16];

    /// FLOPs of one probe round.
    fn flops_per_round(self) -> f64 {
        match self {
            Isa::Avx2 => CHAINS as f64 * 8.0 * 2.0,
            Isa::Avx512 => CHAINS as f64 * 16.0 * 2.0,
            // 16 f32 lanes, each 2 bf16 products and their sums.
            Isa::Avx512Bf16 => CHAINS as f64 * 16.0 * 2.0 * 2.0,
            // Four tdpbf16ps of 16×16 outputs over K = 32.
            Isa::AmxBf16 => 4.0 * 16.0 * 16.0 * 32.0 * 2.0,
        }
    }

    /// True for the units that compute in fp32 (what the CPU EP runs on).
    pub fn is_fp32(self) -> bool {
        matches!(self, Isa::Avx2 | Isa::Avx512)
    }

    /// Short stable name.
    pub fn name(self) -> &'static str {
        match self {
            Isa::Avx2 => "avx2",
            Isa::Avx512 => "avx512",
            Isa::Avx512Bf16 => "avx512bf16",
            Isa::AmxBf16 => "amxbf16",
        }
    }

    /// True when this CPU (and, for AMX, the kernel) runs it.
    pub fn available(self) -> bool {
        #[cfg(target_arch = "x86_64")]
        {
            match self {
                Isa::Avx2 => is_x86_feature_detected!("avx2") && is_x86_feature_detected!("fma"),
                Isa::Avx512 => is_x86_feature_detected!("avx512f"),
                Isa::Avx512Bf16 => is_x86_feature_detected!("avx512f") && is_x86_feature_detected!("avx512bf16"),
                Isa::AmxBf16 => amx::available(),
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
    /// FP32 peak with `threads` cores busy (clamped to what was measured): the best fp32
    /// unit, which is what the CPU EP's kernels run on.
    pub fn with_threads(&self, threads: usize) -> f64 {
        self.by_isa
            .iter()
            .filter(|(isa, _)| isa.is_fp32())
            .map(|(_, g)| g[threads.clamp(1, g.len()) - 1])
            .fold(f64::NAN, f64::max)
    }

    /// bf16 peak with `threads` cores busy: the best bf16 unit, `None` without one.
    pub fn bf16_with_threads(&self, threads: usize) -> Option<f64> {
        self.by_isa
            .iter()
            .filter(|(isa, _)| !isa.is_fp32())
            .map(|(_, g)| g[threads.clamp(1, g.len()) - 1])
            .reduce(f64::max)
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
    let mut table = Table::new("Peak per unit (built-in probe; peak = best fp32 unit)", &columns);
    for t in 1..=peak.max_threads() {
        let mut row = vec![t.to_string()];
        for (isa, g) in &peak.by_isa {
            report.figure(&format!("peak_{}_t{t}_gflops", isa.name()), g[t - 1]);
            row.push(fmt(g[t - 1]));
        }
        let best = peak.with_threads(t);
        report.figure(&format!("peak_t{t}_gflops"), best);
        if let Some(bf16) = peak.bf16_with_threads(t) {
            report.figure(&format!("peak_bf16_t{t}_gflops"), bf16);
        }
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
        // SAFETY (each arm): the CPU has the instruction set, checked just above.
        Some(match isa {
            // SAFETY: see above.
            Isa::Avx2 => unsafe { fma_rounds_avx2(rounds) },
            // SAFETY: see above.
            Isa::Avx512 => unsafe { fma_rounds_avx512(rounds) },
            // SAFETY: see above.
            Isa::Avx512Bf16 => unsafe { dpbf16_rounds_avx512(rounds) },
            // SAFETY: see above.
            Isa::AmxBf16 => unsafe { amx::tdpbf16_rounds(rounds) },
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

/// The AVX512-BF16 kernel: [`CHAINS`] independent `vdpbf16ps` chains per round.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f,avx512bf16")]
unsafe fn dpbf16_rounds_avx512(rounds: u64) -> f32 {
    use std::arch::x86_64::*;
    // Pairs of bf16 1/1024 (0x3a80): products stay tiny, the sums finite for any rounds.
    let bits = _mm512_set1_epi16(0x3a80);
    // SAFETY: __m512i and __m512bh are both 512-bit vectors: the bits are reinterpreted.
    let pairs: __m512bh = unsafe { std::mem::transmute(bits) };
    let mut acc = [_mm512_setzero_ps(); CHAINS];
    for (i, x) in acc.iter_mut().enumerate() {
        *x = _mm512_set1_ps(i as f32);
    }
    for _ in 0..rounds {
        for x in acc.iter_mut() {
            *x = _mm512_dpbf16_ps(*x, pairs, pairs);
        }
    }
    let mut sum = _mm512_setzero_ps();
    for x in acc {
        sum = _mm512_add_ps(sum, x);
    }
    _mm512_reduce_add_ps(sum)
}

/// The AMX-BF16 probe: tile configuration, the kernel's permission, and the kernel.
#[cfg(target_arch = "x86_64")]
mod amx {
    use std::arch::asm;
    use std::sync::OnceLock;

    /// `arch_prctl` request for permission to use an extended state component.
    const ARCH_REQ_XCOMP_PERM: libc::c_ulong = 0x1023;
    /// The AMX tile-data state component.
    const XFEATURE_XTILEDATA: libc::c_ulong = 18;

    /// Palette 1: eight tiles, each 16 rows of 64 bytes.
    #[repr(C, align(64))]
    struct TileConfig {
        palette: u8,
        start_row: u8,
        reserved: [u8; 14],
        colsb: [u16; 16],
        rows: [u8; 16],
    }

    /// One tile's worth of memory (16 rows × 64 bytes).
    #[repr(C, align(64))]
    struct Tile([u8; 1024]);

    /// True when the CPU has AMX-BF16 tiles and the kernel lets this process use them.
    pub fn available() -> bool {
        static GRANTED: OnceLock<bool> = OnceLock::new();
        *GRANTED.get_or_init(|| {
            // CPUID leaf 7: EDX bit 22 AMX-BF16, bit 24 AMX-TILE.
            let leaf = std::arch::x86_64::__cpuid_count(7, 0);
            let has = leaf.edx & (1 << 22) != 0 && leaf.edx & (1 << 24) != 0;
            // SAFETY: arch_prctl with a request and a component number, no pointers.
            has && unsafe { libc::syscall(libc::SYS_arch_prctl, ARCH_REQ_XCOMP_PERM, XFEATURE_XTILEDATA) } == 0
        })
    }

    /// `rounds` rounds of four `tdpbf16ps` on four accumulator tiles; returns one output.
    ///
    /// # Safety
    /// [`available`] must have returned true.
    pub unsafe fn tdpbf16_rounds(rounds: u64) -> f32 {
        let mut config = TileConfig { palette: 1, start_row: 0, reserved: [0; 14], colsb: [0; 16], rows: [0; 16] };
        config.colsb[..8].fill(64);
        config.rows[..8].fill(16);
        // bf16 1/1024 in every element: products tiny, sums finite.
        let source = Tile([0x80, 0x3a].repeat(512).try_into().expect("1024 bytes"));
        let mut out = Tile([0; 1024]);
        let rounds = rounds.max(1);
        // SAFETY: the CPU has AMX and the kernel granted tile data (the caller's contract);
        // the config, sources and output are 64-byte aligned buffers of the tile shapes
        // configured (16 rows of 64 bytes, stride 64), and the tiles are released after.
        unsafe {
            asm!(
                "ldtilecfg [{config}]",
                "tilezero tmm0",
                "tilezero tmm1",
                "tilezero tmm2",
                "tilezero tmm3",
                "tileloadd tmm4, [{src} + {stride}*1]",
                "tileloadd tmm5, [{src} + {stride}*1]",
                "tileloadd tmm6, [{src} + {stride}*1]",
                "tileloadd tmm7, [{src} + {stride}*1]",
                "2:",
                "tdpbf16ps tmm0, tmm4, tmm6",
                "tdpbf16ps tmm1, tmm4, tmm7",
                "tdpbf16ps tmm2, tmm5, tmm6",
                "tdpbf16ps tmm3, tmm5, tmm7",
                "dec {n}",
                "jnz 2b",
                "tilestored [{out} + {stride}*1], tmm0",
                "tilerelease",
                config = in(reg) &config,
                src = in(reg) source.0.as_ptr(),
                out = in(reg) out.0.as_mut_ptr(),
                stride = in(reg) 64usize,
                n = inout(reg) rounds => _,
                options(nostack),
            );
        }
        f32::from_le_bytes([out.0[0], out.0[1], out.0[2], out.0[3]])
    }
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
        for isa in Isa::ALL {
            assert_eq!(peak.of_isa(isa, 1).is_some(), isa.available(), "{isa:?}");
        }
    }

    #[test]
    #[cfg(target_arch = "x86_64")]
    fn the_bf16_probes_compute_what_their_units_define() {
        // 1/1024 × 1/1024 per product: one vdpbf16ps adds 2 products per lane, one
        // tdpbf16ps adds K = 32 products per output.
        if Isa::Avx512Bf16.available() {
            // SAFETY: available, checked.
            let sum = unsafe { dpbf16_rounds_avx512(1) };
            let start: f32 = (0..CHAINS).map(|i| 16.0 * i as f32).sum();
            let expected = start + (CHAINS * 16 * 2) as f32 / (1024.0 * 1024.0);
            assert!((sum - expected).abs() < 1e-3, "{sum} vs {expected}");
        }
        if Isa::AmxBf16.available() {
            // SAFETY: available, checked.
            let one = unsafe { amx::tdpbf16_rounds(3) };
            assert!((one - 3.0 * 32.0 / (1024.0 * 1024.0)).abs() < 1e-7, "{one}");
        }
    }
}
