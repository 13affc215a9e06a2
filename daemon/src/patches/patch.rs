//! Perspective warping of a cell's image quad into the model's H × W RGB patch.
//!
//! The warp reads pixels in place from the frame (any stride and pixel format) and writes
//! RGB bytes straight into the batch tensor. Pixel centres sit at integer coordinates
//! (OpenCV's convention, the same the camera model projects to). When a cell covers many
//! more pixels than the patch, each patch pixel averages an s × s grid of bilinear samples
//! so the patch is not aliased.

use terraspec_ipc::frame::{FrameGeometry, PixelFormat};

/// Most sub-samples per axis and patch pixel.
const MAX_SUPERSAMPLING: usize = 3;

/// A projective map from the unit square to an image quad.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Homography {
    h: [f64; 9],
}

impl Homography {
    /// The map taking (0,0), (1,0), (1,1), (0,1) to `quad[0..4]` (Heckbert's square-to-quad).
    pub fn square_to_quad(quad: &[[f64; 2]; 4]) -> Homography {
        let [[x0, y0], [x1, y1], [x2, y2], [x3, y3]] = *quad;
        let (sx, sy) = (x0 - x1 + x2 - x3, y0 - y1 + y2 - y3);
        if sx.abs() < 1e-12 && sy.abs() < 1e-12 {
            return Homography { h: [x1 - x0, x2 - x1, x0, y1 - y0, y2 - y1, y0, 0.0, 0.0, 1.0] };
        }
        let (dx1, dx2, dy1, dy2) = (x1 - x2, x3 - x2, y1 - y2, y3 - y2);
        let det = dx1 * dy2 - dx2 * dy1;
        let g = (sx * dy2 - dx2 * sy) / det;
        let h = (dx1 * sy - sx * dy1) / det;
        Homography { h: [x1 - x0 + g * x1, x3 - x0 + h * x3, x0, y1 - y0 + g * y1, y3 - y0 + h * y3, y0, g, h, 1.0] }
    }

    /// Maps unit-square point (u, v) into the image.
    #[cfg(any(test, feature = "internals"))]
    pub fn apply(&self, u: f64, v: f64) -> [f64; 2] {
        let h = &self.h;
        let w = h[6] * u + h[7] * v + h[8];
        [(h[0] * u + h[1] * v + h[2]) / w, (h[3] * u + h[4] * v + h[5]) / w]
    }
}

/// Sub-samples per pass of the inner loops: a whole 48-px patch row at one sample per
/// pixel, 24 pixels at 2 × 2, 16 at 3 × 3.
const CHUNK: usize = 48;

/// The frame as the sampling passes see it: clamping limits and the byte steps to the
/// right and lower neighbours (zero on a one-pixel-wide or -high frame, so every tap stays
/// inside).
struct Frame<'a> {
    bytes: &'a [u8],
    stride: usize,
    x_max: f32,
    y_max: f32,
    x0_max: i32,
    y0_max: i32,
    right: usize,
    down: usize,
    /// The largest byte offset a four-byte gather may start at, or `None` when the frame
    /// is too large for 32-bit gather offsets.
    gather_end: Option<i32>,
}

impl<'a> Frame<'a> {
    fn new(bytes: &'a [u8], g: &FrameGeometry, bpp: usize) -> Self {
        Frame {
            bytes,
            stride: g.stride,
            x_max: (g.width - 1) as f32,
            y_max: (g.height - 1) as f32,
            x0_max: g.width.saturating_sub(2) as i32,
            y0_max: g.height.saturating_sub(2) as i32,
            right: if g.width > 1 { bpp } else { 0 },
            down: if g.height > 1 { g.stride } else { 0 },
            gather_end: bytes.len().checked_sub(4).and_then(|end| i32::try_from(end).ok()),
        }
    }

    /// The eight bytes from `offset`, little-endian: a pixel and its right neighbour, in
    /// one load. Bytes past the frame's end read as zero (only bytes after the
    /// neighbour's can be).
    #[inline(always)]
    fn pair(&self, offset: usize) -> u64 {
        match self.bytes.get(offset..offset + 8) {
            Some(b) => u64::from_le_bytes([b[0], b[1], b[2], b[3], b[4], b[5], b[6], b[7]]),
            None => {
                let mut b = [0u8; 8];
                for (d, s) in b.iter_mut().zip(&self.bytes[offset..]) {
                    *d = *s;
                }
                u64::from_le_bytes(b)
            }
        }
    }
}

/// Structure-of-arrays scratch for one chunk of sub-samples along a line of the unit
/// square: the straight-line passes over it (coordinates, interpolation) compile to
/// vector code; only the pixel gathers are scalar.
struct Chunk {
    fx: [f32; CHUNK],
    fy: [f32; CHUNK],
    x0: [i32; CHUNK],
    y0: [i32; CHUNK],
    /// Top-left, top-right, bottom-left and bottom-right tap of each sample, as the four
    /// bytes starting at the tap's pixel.
    taps: [[u32; CHUNK]; 4],
    /// Interpolated red, green and blue of each sample.
    value: [[f32; CHUNK]; 3],
}

impl Chunk {
    fn new() -> Self {
        Chunk {
            fx: [0.0; CHUNK],
            fy: [0.0; CHUNK],
            x0: [0; CHUNK],
            y0: [0; CHUNK],
            taps: [[0; CHUNK]; 4],
            value: [[0.0; CHUNK]; 3],
        }
    }

    /// Image position and bilinear weights of samples `first .. first + n` of a line whose
    /// homography numerators and denominator are `line` at sample 0 and grow by `step`.
    #[inline(always)]
    fn locate(&mut self, f: &Frame, line: [f32; 3], step: [f32; 3], first: usize, n: usize) {
        let lanes = self.fx[..n].iter_mut().zip(&mut self.fy[..n]).zip(self.x0[..n].iter_mut().zip(&mut self.y0[..n]));
        for (k, ((fx, fy), (x0, y0))) in lanes.enumerate() {
            let t = (first + k) as f32;
            let inv = 1.0 / (line[2] + step[2] * t);
            let x = ((line[0] + step[0] * t) * inv).clamp(0.0, f.x_max);
            let y = ((line[1] + step[1] * t) * inv).clamp(0.0, f.y_max);
            // Non-negative after the clamp, so truncation is the floor.
            (*x0, *y0) = ((x as i32).min(f.x0_max), (y as i32).min(f.y0_max));
            (*fx, *fy) = (x - *x0 as f32, y - *y0 as f32);
        }
    }

    /// Reads the four taps of the first `n` samples, each row's pair in one load.
    #[inline(always)]
    fn gather<const BPP: usize>(&mut self, f: &Frame, n: usize) {
        let [t00, t01, t10, t11] = &mut self.taps;
        // The right neighbour starts `right` bytes in (none on a one-pixel-wide frame).
        let shift = 8 * f.right as u32;
        for k in 0..n.min(CHUNK) {
            let top = self.y0[k] as usize * f.stride + self.x0[k] as usize * BPP;
            let (upper, lower) = (f.pair(top), f.pair(top + f.down));
            (t00[k], t01[k]) = (upper as u32, (upper >> shift) as u32);
            (t10[k], t11[k]) = (lower as u32, (lower >> shift) as u32);
        }
    }

    /// [`Chunk::locate`], [`Chunk::gather`] and [`Chunk::interpolate`] fused into one
    /// AVX-512 pass, 16 samples a step, the taps loaded with vector gathers. Returns false,
    /// having written nothing useful, when a tap's four-byte read would pass the frame's
    /// end (its last pixels) or the frame is too large for 32-bit offsets.
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx512f")]
    fn sample_avx512<const BPP: usize, const R: usize, const B: usize>(
        &mut self,
        f: &Frame,
        line: [f32; 3],
        step: [f32; 3],
        first: usize,
        n: usize,
    ) -> bool {
        use std::arch::x86_64::*;
        let n = n.min(CHUNK);
        let Some(end) = f.gather_end else { return false };
        let lane = _mm512_setr_ps(0., 1., 2., 3., 4., 5., 6., 7., 8., 9., 10., 11., 12., 13., 14., 15.);
        let [l0, l1, l2] = line.map(|v| _mm512_set1_ps(v));
        let [s0, s1, s2] = step.map(|v| _mm512_set1_ps(v));
        let (zero, x_max, y_max) = (_mm512_setzero_ps(), _mm512_set1_ps(f.x_max), _mm512_set1_ps(f.y_max));
        let (x0_max, y0_max) = (_mm512_set1_epi32(f.x0_max), _mm512_set1_epi32(f.y0_max));
        // Frame offsets fit in i32 (`gather_end` exists), so these casts are exact.
        let (stride, bpp) = (_mm512_set1_epi32(f.stride as i32), _mm512_set1_epi32(BPP as i32));
        let (right, down, end) =
            (_mm512_set1_epi32(f.right as i32), _mm512_set1_epi32(f.down as i32), _mm512_set1_epi32(end));
        let byte = _mm512_set1_epi32(0xff);
        let base = f.bytes.as_ptr().cast::<i32>();
        for k in (0..n).step_by(16) {
            let lanes = (n - k).min(16);
            let mask: __mmask16 = if lanes == 16 { u16::MAX } else { (1 << lanes) - 1 };
            let t = _mm512_add_ps(_mm512_set1_ps((first + k) as f32), lane);
            let inv = _mm512_div_ps(_mm512_set1_ps(1.0), _mm512_fmadd_ps(s2, t, l2));
            let x = _mm512_min_ps(_mm512_max_ps(_mm512_mul_ps(_mm512_fmadd_ps(s0, t, l0), inv), zero), x_max);
            let y = _mm512_min_ps(_mm512_max_ps(_mm512_mul_ps(_mm512_fmadd_ps(s1, t, l1), inv), zero), y_max);
            // Non-negative after the clamp, so truncation is the floor.
            let x0 = _mm512_min_epi32(_mm512_cvttps_epi32(x), x0_max);
            let y0 = _mm512_min_epi32(_mm512_cvttps_epi32(y), y0_max);
            let fx = _mm512_sub_ps(x, _mm512_cvtepi32_ps(x0));
            let fy = _mm512_sub_ps(y, _mm512_cvtepi32_ps(y0));
            let top_left = _mm512_add_epi32(_mm512_mullo_epi32(y0, stride), _mm512_mullo_epi32(x0, bpp));
            let bottom_left = _mm512_add_epi32(top_left, down);
            let bottom_right = _mm512_add_epi32(bottom_left, right);
            // The bottom-right tap's offset is the largest of the four.
            if _mm512_mask_cmple_epi32_mask(mask, bottom_right, end) != mask {
                return false;
            }
            let zero = _mm512_setzero_si512();
            // SAFETY: every masked lane's offset is at most `end`, so its four bytes lie
            // inside `f.bytes`; unmasked lanes read nothing.
            let [t00, t01, t10, t11] =
                [top_left, _mm512_add_epi32(top_left, right), bottom_left, bottom_right].map(|offsets| unsafe {
                    _mm512_mask_i32gather_epi32::<1>(zero, mask, offsets, base)
                });
            for (value, channel) in self.value.iter_mut().zip([R, 1, B]) {
                let shift = _mm_cvtsi32_si128(8 * channel as i32);
                let at = |taps| _mm512_cvtepi32_ps(_mm512_and_si512(_mm512_srl_epi32(taps, shift), byte));
                let (a, b, c, d) = (at(t00), at(t01), at(t10), at(t11));
                let upper = _mm512_fmadd_ps(fx, _mm512_sub_ps(b, a), a);
                let lower = _mm512_fmadd_ps(fx, _mm512_sub_ps(d, c), c);
                let v = _mm512_fmadd_ps(fy, _mm512_sub_ps(lower, upper), upper);
                // SAFETY: lanes k .. k + 16 are written only where `mask` is set, below n ≤ CHUNK.
                unsafe { _mm512_mask_storeu_ps(value[k..].as_mut_ptr(), mask, v) };
            }
        }
        true
    }

    /// Locates, gathers and interpolates samples `first .. first + n` of a line into
    /// `value`: in one AVX-512 pass where `GATHER` (set only by the AVX-512 build), else
    /// (or where that pass declines) in the three portable passes.
    #[inline(always)]
    fn sample<const BPP: usize, const R: usize, const B: usize, const GATHER: bool>(
        &mut self,
        f: &Frame,
        line: [f32; 3],
        step: [f32; 3],
        first: usize,
        n: usize,
    ) {
        #[cfg(target_arch = "x86_64")]
        // SAFETY: `GATHER` is set only by `warp_patch_avx512`, which runs on CPUs with AVX-512F.
        if GATHER && unsafe { self.sample_avx512::<BPP, R, B>(f, line, step, first, n) } {
            return;
        }
        self.locate(f, line, step, first, n);
        self.gather::<BPP>(f, n);
        self.interpolate::<R, B>(n);
    }

    /// Bilinear red, green and blue (bytes `R`, 1 and `B` of a pixel) of the first `n`
    /// samples.
    #[inline(always)]
    fn interpolate<const R: usize, const B: usize>(&mut self, n: usize) {
        let [t00, t01, t10, t11] = &self.taps;
        for (value, byte) in self.value.iter_mut().zip([R, 1, B]) {
            let shift = 8 * byte as u32;
            let channel = |t: u32| ((t >> shift) & 0xff) as i32 as f32;
            let weights = self.fx[..n].iter().zip(&self.fy[..n]);
            let taps = t00[..n].iter().zip(&t01[..n]).zip(t10[..n].iter().zip(&t11[..n]));
            for ((v, (fx, fy)), ((a, b), (c, d))) in value[..n].iter_mut().zip(weights).zip(taps) {
                let (a, b, c, d) = (channel(*a), channel(*b), channel(*c), channel(*d));
                let upper = a + fx * (b - a);
                let lower = c + fx * (d - c);
                *v = upper + fy * (lower - upper);
            }
        }
    }
}

/// A build of the warp for one vector unit.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum WarpKernel {
    /// Baseline x86-64 (SSE2) or the target's own vectors; scalar tap loads.
    Portable,
    /// AVX2 vector passes, scalar tap loads.
    Avx2,
    /// AVX-512 (F and BW) vector passes, gathered tap loads and packed byte stores.
    Avx512,
}

impl WarpKernel {
    /// Every kernel this CPU can run, narrowest first.
    pub fn available() -> Vec<WarpKernel> {
        let mut kernels = vec![WarpKernel::Portable];
        #[cfg(target_arch = "x86_64")]
        {
            if std::arch::is_x86_feature_detected!("avx2") {
                kernels.push(WarpKernel::Avx2);
            }
            if std::arch::is_x86_feature_detected!("avx512f") && std::arch::is_x86_feature_detected!("avx512bw") {
                kernels.push(WarpKernel::Avx512);
            }
        }
        kernels
    }

    /// The widest kernel this CPU can run (detected once).
    pub fn best() -> WarpKernel {
        static BEST: std::sync::OnceLock<WarpKernel> = std::sync::OnceLock::new();
        *BEST.get_or_init(|| *WarpKernel::available().last().expect("the portable kernel is always there"))
    }

    /// Lower-case name, as benchmarks and logs print it.
    #[cfg(any(test, feature = "internals"))]
    pub fn name(self) -> &'static str {
        match self {
            WarpKernel::Portable => "portable",
            WarpKernel::Avx2 => "avx2",
            WarpKernel::Avx512 => "avx512",
        }
    }
}

/// Warps `quad` of a validated frame into `out` (H × W × 3 RGB bytes), with the widest
/// kernel the CPU has.
pub fn warp_patch(frame: &[u8], g: &FrameGeometry, quad: &[[f64; 2]; 4], hw: [usize; 2], out: &mut [u8]) {
    warp_patch_with(WarpKernel::best(), frame, g, quad, hw, out);
}

/// [`warp_patch`] with a chosen kernel; one the CPU lacks runs as [`WarpKernel::Portable`].
pub fn warp_patch_with(
    kernel: WarpKernel,
    frame: &[u8],
    g: &FrameGeometry,
    quad: &[[f64; 2]; 4],
    hw: [usize; 2],
    out: &mut [u8],
) {
    #[cfg(target_arch = "x86_64")]
    match kernel {
        WarpKernel::Avx512
            if std::arch::is_x86_feature_detected!("avx512f") && std::arch::is_x86_feature_detected!("avx512bw") =>
        {
            // SAFETY: the CPU supports AVX-512F and AVX-512BW, checked just above.
            return unsafe { warp_patch_avx512(frame, g, quad, hw, out) };
        }
        WarpKernel::Avx2 if std::arch::is_x86_feature_detected!("avx2") => {
            // SAFETY: the CPU supports AVX2, checked just above.
            return unsafe { warp_patch_avx2(frame, g, quad, hw, out) };
        }
        _ => {}
    }
    #[cfg(not(target_arch = "x86_64"))]
    let _ = kernel; // Only x86-64 has kernels beyond the portable one.
    warp_any_layout::<false>(frame, g, quad, hw, out);
}

/// [`warp_any_layout`] compiled for AVX2: the vector passes run eight lanes wide instead
/// of SSE2's four.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
fn warp_patch_avx2(frame: &[u8], g: &FrameGeometry, quad: &[[f64; 2]; 4], hw: [usize; 2], out: &mut [u8]) {
    warp_any_layout::<false>(frame, g, quad, hw, out);
}

/// [`warp_any_layout`] compiled for AVX-512: sixteen-lane vector passes, and the taps
/// gathered sixteen at a time.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f,avx512bw")]
fn warp_patch_avx512(frame: &[u8], g: &FrameGeometry, quad: &[[f64; 2]; 4], hw: [usize; 2], out: &mut [u8]) {
    warp_any_layout::<true>(frame, g, quad, hw, out);
}

/// One monomorphised loop per pixel layout, so the taps' byte offsets are constants;
/// `GATHER` (only in the AVX-512 build) loads the taps with vector gathers.
#[inline(always)]
fn warp_any_layout<const GATHER: bool>(
    frame: &[u8],
    g: &FrameGeometry,
    quad: &[[f64; 2]; 4],
    hw: [usize; 2],
    out: &mut [u8],
) {
    match g.format {
        PixelFormat::Rgb8 => warp::<3, 0, 2, GATHER>(frame, g, quad, hw, out),
        PixelFormat::Bgr8 => warp::<3, 2, 0, GATHER>(frame, g, quad, hw, out),
        PixelFormat::Rgba8 => warp::<4, 0, 2, GATHER>(frame, g, quad, hw, out),
        PixelFormat::Bgra8 => warp::<4, 2, 0, GATHER>(frame, g, quad, hw, out),
    }
}

/// [`warp_patch`] for `BPP` bytes per pixel with red at byte `R` and blue at byte `B`:
/// picks the supersampling (1–3 samples per axis and patch pixel, from the cell's size)
/// and runs the loop built for it.
#[inline(always)]
fn warp<const BPP: usize, const R: usize, const B: usize, const GATHER: bool>(
    frame: &[u8],
    g: &FrameGeometry,
    quad: &[[f64; 2]; 4],
    hw: [usize; 2],
    out: &mut [u8],
) {
    debug_assert_eq!(out.len(), hw[0] * hw[1] * 3);
    let side = crate::patches::projection::quad_area(quad).sqrt();
    let s = ((side / hw[1] as f64).ceil() as usize).clamp(1, MAX_SUPERSAMPLING);
    const _: () = assert!(MAX_SUPERSAMPLING == 3, "one loop per supersampling factor below");
    match s {
        1 => warp_sampled::<BPP, R, B, GATHER, 1>(frame, g, quad, hw, out),
        2 => warp_sampled::<BPP, R, B, GATHER, 2>(frame, g, quad, hw, out),
        _ => warp_sampled::<BPP, R, B, GATHER, 3>(frame, g, quad, hw, out),
    }
}

/// The warp with `S` × `S` bilinear samples per patch pixel.
///
/// A patch row of sub-samples lies on one line v = const of the unit square, along which
/// the homography's numerators and denominator are affine in u: each sample costs two
/// multiply-adds and one division, in f32 (a 4096-px frame keeps 1/1000 px). Each chunk
/// of a row is located, gathered and interpolated in separate passes, then summed into
/// its patch pixels.
#[inline(always)]
fn warp_sampled<const BPP: usize, const R: usize, const B: usize, const GATHER: bool, const S: usize>(
    frame: &[u8],
    g: &FrameGeometry,
    quad: &[[f64; 2]; 4],
    [h, w]: [usize; 2],
    out: &mut [u8],
) {
    let hom = Homography::square_to_quad(quad).h;
    let f = Frame::new(frame, g, BPP);
    let norm = 1.0 / (S * S) as f32;
    // Sample t of a sub-sample row sits at u = (t + 0.5) · du.
    let du = 1.0 / (S * w) as f64;
    let step = [(hom[0] * du) as f32, (hom[3] * du) as f32, (hom[6] * du) as f32];
    let pixels_per_chunk = CHUNK / S;
    let mut chunk = Chunk::new();
    for (i, row) in out.chunks_exact_mut(w * 3).enumerate() {
        for (c, pixels) in row.chunks_mut(pixels_per_chunk * 3).enumerate() {
            let (np, first) = (pixels.len() / 3, c * pixels_per_chunk * S);
            let n = np * S;
            let mut acc = [[0.0f32; CHUNK]; 3];
            for si in 0..S {
                let v = (i as f64 + (si as f64 + 0.5) / S as f64) / h as f64;
                let u0 = 0.5 * du;
                let line = [
                    (hom[0] * u0 + hom[1] * v + hom[2]) as f32,
                    (hom[3] * u0 + hom[4] * v + hom[5]) as f32,
                    (hom[6] * u0 + hom[7] * v + hom[8]) as f32,
                ];
                chunk.sample::<BPP, R, B, GATHER>(&f, line, step, first, n);
                for (a, v) in acc.iter_mut().zip(&chunk.value) {
                    for (a, samples) in a[..np].iter_mut().zip(v[..n].chunks_exact(S)) {
                        *a += samples.iter().sum::<f32>();
                    }
                }
            }
            store_rgb::<GATHER>(&acc, norm, pixels);
        }
    }
}

/// Writes the means `acc · norm` of the first `pixels.len() / 3` patch pixels as RGB
/// bytes: with AVX-512 where `WIDE` (set only by the AVX-512 build).
#[inline(always)]
fn store_rgb<const WIDE: bool>(acc: &[[f32; CHUNK]; 3], norm: f32, pixels: &mut [u8]) {
    #[cfg(target_arch = "x86_64")]
    if WIDE {
        // SAFETY: `WIDE` is set only by `warp_patch_avx512`, which runs on CPUs with
        // AVX-512F and AVX-512BW.
        return unsafe { store_rgb_avx512(acc, norm, pixels) };
    }
    for (p, px) in pixels.chunks_exact_mut(3).enumerate() {
        for (o, a) in px.iter_mut().zip(acc) {
            // Non-negative: adding one half and truncating (`as` saturates at 255) rounds
            // to nearest without a libm call.
            *o = (a[p] * norm + 0.5) as u8;
        }
    }
}

/// [`store_rgb`] sixteen pixels a step: the three channels packed into one word per
/// pixel, the words' fourth bytes squeezed out, and 48 bytes stored at once.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f,avx512bw")]
fn store_rgb_avx512(acc: &[[f32; CHUNK]; 3], norm: f32, pixels: &mut [u8]) {
    use std::arch::x86_64::*;
    let np = (pixels.len() / 3).min(CHUNK);
    let (scale, half) = (_mm512_set1_ps(norm), _mm512_set1_ps(0.5));
    // Within each 128-bit lane, bytes 0-2, 4-6, 8-10, 12-14 to the lane's first 12 bytes.
    let squeeze = _mm512_broadcast_i32x4(_mm_setr_epi8(0, 1, 2, 4, 5, 6, 8, 9, 10, 12, 13, 14, -1, -1, -1, -1));
    // Then the lanes' first three words side by side.
    let gather_words = _mm512_setr_epi32(0, 1, 2, 4, 5, 6, 8, 9, 10, 12, 13, 14, 0, 0, 0, 0);
    for k in (0..np).step_by(16) {
        let lanes = (np - k).min(16);
        let mask: __mmask16 = if lanes == 16 { u16::MAX } else { (1 << lanes) - 1 };
        let channel = |a: &[f32; CHUNK]| {
            // SAFETY: lanes below `lanes` lie inside the CHUNK-long arrays (k + lanes ≤ np ≤ CHUNK).
            let v = unsafe { _mm512_maskz_loadu_ps(mask, a[k..].as_ptr()) };
            // In [0.5, 255.5] for a mean of bytes: truncation rounds to nearest, and the
            // clamp keeps any rounding excess inside the byte.
            _mm512_min_epi32(_mm512_cvttps_epi32(_mm512_fmadd_ps(v, scale, half)), _mm512_set1_epi32(255))
        };
        let (r, g, b) = (channel(&acc[0]), channel(&acc[1]), channel(&acc[2]));
        let words = _mm512_or_si512(r, _mm512_or_si512(_mm512_slli_epi32::<8>(g), _mm512_slli_epi32::<16>(b)));
        let packed = _mm512_permutexvar_epi32(gather_words, _mm512_shuffle_epi8(words, squeeze));
        let bytes: __mmask64 = (1u64 << (3 * lanes)) - 1;
        // SAFETY: 3 · lanes bytes from 3k lie inside `pixels` (k + lanes ≤ np).
        unsafe { _mm512_mask_storeu_epi8(pixels[3 * k..].as_mut_ptr().cast(), bytes, packed) };
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use terraspec_core::config::raw::{RawCamera, RawProjection};
    use terraspec_core::geometry::{mount_transform, Camera, FlatGround, Ground, Rigid};
    use crate::patches::projection::Projector;
    use terraspec_map::window::Window;
    use terraspec_ipc::frame::{PixelFormat, Pose};

    const RES: f64 = 0.25;

    /// Renders the ground z = 0 through the camera: each pixel's colour is `texture(x, y)`.
    fn render(
        cam: &Camera,
        cam_in_map: &Rigid,
        texture: impl Fn(f64, f64) -> [u8; 3],
        format: PixelFormat,
    ) -> (Vec<u8>, FrameGeometry) {
        render_on(&FlatGround::ZERO, cam, cam_in_map, texture, format)
    }

    /// Renders `ground` through the camera: each pixel's colour is `texture(x, y)`.
    fn render_on(
        ground: &dyn Ground,
        cam: &Camera,
        cam_in_map: &Rigid,
        texture: impl Fn(f64, f64) -> [u8; 3],
        format: PixelFormat,
    ) -> (Vec<u8>, FrameGeometry) {
        let (w, h) = (cam.width as usize, cam.height as usize);
        let bpp = format.bytes_per_pixel();
        let stride = w * bpp + 8;
        let mut img = vec![0u8; stride * h];
        for py in 0..h {
            for px in 0..w {
                let ray = cam_in_map.rotate(cam.ray([px as f64, py as f64]));
                if let Some(p) = ground.intersect(cam_in_map.t, ray) {
                    let c = texture(p[0], p[1]);
                    let o = py * stride + px * bpp;
                    for (k, off) in format.rgb_offsets().into_iter().enumerate() {
                        img[o + off] = c[k];
                    }
                }
            }
        }
        (img, FrameGeometry { width: w, height: h, stride, format })
    }

    fn setup() -> (Camera, Rigid, Projector, Window) {
        let raw = RawCamera::default();
        let cam = Camera::from_config(&raw);
        let base = Rigid::from_pose(&Pose::planar(1.0, 2.0, 0.3));
        let cam_in_map = base.compose(&mount_transform(&raw));
        let limits = RawProjection::default();
        let window = Window::new(RES, 80, 80, (-36, -32));
        (cam, cam_in_map, Projector::new(cam, limits, 48), window)
    }

    fn visible(p: &Projector, t: &Rigid, w: &Window) -> Vec<crate::patches::projection::Candidate> {
        let mut out = Vec::new();
        p.visible_cells(t, w, &FlatGround::ZERO, &mut out);
        out
    }

    /// A checkerboard of the map's cells.
    fn checker(x: f64, y: f64) -> [u8; 3] {
        let odd = ((x / RES).floor() as i64 + (y / RES).floor() as i64).rem_euclid(2) == 1;
        if odd {
            [230, 40, 40]
        } else {
            [20, 20, 200]
        }
    }

    #[test]
    fn checkerboard_cells_land_in_the_right_cells() {
        let (cam, t, projector, window) = setup();
        let (img, g) = render(&cam, &t, checker, PixelFormat::Bgra8);
        let cells = visible(&projector, &t, &window);
        assert!(cells.len() > 100, "only {} cells visible", cells.len());
        assert_cells_are_their_colour(&img, &g, &cells);
    }

    #[test]
    fn a_robot_above_z_0_sees_its_ground_at_its_own_height() {
        // The robot stands on a platform 0.3 m up (its pose says so): the ground plane
        // through its footprint puts every patch on its cell, z = 0 would misplace them.
        let (cam, _, projector, window) = setup();
        let raw = RawCamera::default();
        let base = Rigid::from_pose(&Pose { z: 0.3, ..Pose::planar(1.0, 2.0, 0.3) });
        let t = base.compose(&mount_transform(&raw));
        let ground = FlatGround::under(&base);
        let (img, g) = render_on(&ground, &cam, &t, checker, PixelFormat::Bgra8);
        let mut cells = Vec::new();
        projector.visible_cells(&t, &window, &ground, &mut cells);
        assert!(cells.len() > 100, "only {} cells visible", cells.len());
        assert_cells_are_their_colour(&img, &g, &cells);
        let mut at_zero = Vec::new();
        projector.visible_cells(&t, &window, &FlatGround::ZERO, &mut at_zero);
        let mut patch = vec![0u8; 48 * 48 * 3];
        let wrong = at_zero
            .iter()
            .filter(|c| {
                warp_patch(&img, &g, &c.quad, [48, 48], &mut patch);
                let want = if (c.cell.0 + c.cell.1).rem_euclid(2) == 1 { [230, 40, 40] } else { [20, 20, 200] };
                let o = (24 * 48 + 24) * 3;
                (0..3).map(|k| (i32::from(patch[o + k]) - want[k]).abs()).sum::<i32>() > 60
            })
            .count();
        assert!(
            wrong * 4 > at_zero.len(),
            "the z = 0 plane misplaces patches: only {wrong} of {} wrong",
            at_zero.len()
        );
    }

    /// Every patch, away from its edge, has its own cell's checkerboard colour.
    fn assert_cells_are_their_colour(img: &[u8], g: &FrameGeometry, cells: &[crate::patches::projection::Candidate]) {
        let mut patch = vec![0u8; 48 * 48 * 3];
        for c in cells {
            warp_patch(img, g, &c.quad, [48, 48], &mut patch);
            let want = if (c.cell.0 + c.cell.1).rem_euclid(2) == 1 { [230, 40, 40] } else { [20, 20, 200] };
            // Away from the edge by 2.5 image pixels (bilinear taps plus supersampling), the patch must be the cell's own colour.
            let q = &c.quad;
            let side = (0..4)
                .map(|k| (q[k][0] - q[(k + 1) % 4][0]).hypot(q[k][1] - q[(k + 1) % 4][1]))
                .fold(f64::MAX, f64::min);
            let margin = (2.5 * 48.0 / side).ceil() as usize + 1;
            for i in margin..48 - margin {
                for j in margin..48 - margin {
                    let o = (i * 48 + j) * 3;
                    let d: i32 = (0..3).map(|k| (i32::from(patch[o + k]) - want[k]).abs()).sum();
                    assert!(d < 60, "cell {:?} pixel ({i},{j}) = {:?}", c.cell, &patch[o..o + 3]);
                }
            }
        }
    }

    #[test]
    fn warping_round_trips_within_a_pixel() {
        let (cam, t, projector, window) = setup();
        // Inside each cell, red encodes the position along x and green along -y.
        let ramp = |x: f64, y: f64| {
            let (fx, fy) = ((x / RES).rem_euclid(1.0), (y / RES).rem_euclid(1.0));
            [(fx * 255.0) as u8, ((1.0 - fy) * 255.0) as u8, 0]
        };
        let (img, g) = render(&cam, &t, ramp, PixelFormat::Rgb8);
        let mut patch = vec![0u8; 48 * 48 * 3];
        let per_pixel = 255.0 / 48.0;
        let near: Vec<_> = visible(&projector, &t, &window).into_iter().filter(|c| c.quality > 0.5).collect();
        assert!(!near.is_empty());
        for c in near {
            warp_patch(&img, &g, &c.quad, [48, 48], &mut patch);
            for (i, j) in [(10, 10), (24, 30), (38, 12)] {
                let o = (i * 48 + j) * 3;
                let (u, v) = ((j as f64 + 0.5) / 48.0 * 255.0, (i as f64 + 0.5) / 48.0 * 255.0);
                let (du, dv) = ((f64::from(patch[o]) - u).abs(), (f64::from(patch[o + 1]) - v).abs());
                assert!(du < per_pixel && dv < per_pixel, "cell {:?} ({i},{j}): off by {du:.1},{dv:.1} levels", c.cell);
            }
        }
    }

    /// The warp written the plain way (f64, one homography per sample, generic layout):
    /// the oracle for the optimised loop.
    fn reference_warp(frame: &[u8], g: &FrameGeometry, quad: &[[f64; 2]; 4], [h, w]: [usize; 2]) -> Vec<u8> {
        let hom = Homography::square_to_quad(quad);
        let side = crate::patches::projection::quad_area(quad).sqrt();
        let s = ((side / w as f64).ceil() as usize).clamp(1, MAX_SUPERSAMPLING);
        let (rgb, bpp) = (g.format.rgb_offsets(), g.format.bytes_per_pixel());
        let mut out = vec![0u8; h * w * 3];
        for i in 0..h {
            for j in 0..w {
                let mut acc = [0.0f64; 3];
                for si in 0..s {
                    for sj in 0..s {
                        let u = (j as f64 + (sj as f64 + 0.5) / s as f64) / w as f64;
                        let v = (i as f64 + (si as f64 + 0.5) / s as f64) / h as f64;
                        let [x, y] = hom.apply(u, v);
                        let x = x.clamp(0.0, (g.width - 1) as f64);
                        let y = y.clamp(0.0, (g.height - 1) as f64);
                        let (x0, y0) = (x.floor() as usize, y.floor() as usize);
                        let (x1, y1) = ((x0 + 1).min(g.width - 1), (y0 + 1).min(g.height - 1));
                        let (fx, fy) = (x - x0 as f64, y - y0 as f64);
                        let taps = [
                            (x0, y0, (1.0 - fx) * (1.0 - fy)),
                            (x1, y0, fx * (1.0 - fy)),
                            (x0, y1, (1.0 - fx) * fy),
                            (x1, y1, fx * fy),
                        ];
                        for (tx, ty, wt) in taps {
                            for (a, c) in acc.iter_mut().zip(rgb) {
                                *a += wt * f64::from(frame[ty * g.stride + tx * bpp + c]);
                            }
                        }
                    }
                }
                for c in 0..3 {
                    out[(i * w + j) * 3 + c] = (acc[c] / (s * s) as f64).round().clamp(0.0, 255.0) as u8;
                }
            }
        }
        out
    }

    /// A frame of xorshift noise with `pad` bytes after each row but the last.
    fn noise(width: usize, height: usize, format: PixelFormat, pad: usize, seed: u64) -> (Vec<u8>, FrameGeometry) {
        let stride = width * format.bytes_per_pixel() + pad;
        let mut state = seed | 1;
        let bytes = (0..(height - 1) * stride + width * format.bytes_per_pixel())
            .map(|_| {
                state ^= state << 13;
                state ^= state >> 7;
                state ^= state << 17;
                (state >> 40) as u8
            })
            .collect();
        (bytes, FrameGeometry { width, height, stride, format })
    }

    #[test]
    fn matches_the_plain_warp_for_every_layout_and_quads_crossing_the_border() {
        let formats = [PixelFormat::Rgb8, PixelFormat::Bgr8, PixelFormat::Rgba8, PixelFormat::Bgra8];
        let quads = [
            [[100.0, 100.0], [260.0, 110.0], [280.0, 240.0], [90.0, 230.0]], // 3 × 3 supersampled
            [[300.5, 50.25], [330.0, 52.0], [333.0, 80.0], [298.0, 79.0]],   // one tap per pixel
            [[-40.0, -30.0], [60.0, -25.0], [70.0, 55.0], [-35.0, 60.0]],    // over the top-left corner
            [[600.0, 440.0], [700.0, 445.0], [690.0, 520.0], [605.0, 515.0]], // over the bottom-right
            [[10.0, 200.0], [90.0, 150.0], [140.0, 260.0], [20.0, 300.0]],   // rotated, perspective
        ];
        for (n, format) in formats.into_iter().enumerate() {
            let (img, g) = noise(640, 480, format, 5 * n, 42 + n as u64);
            for quad in &quads {
                let want = reference_warp(&img, &g, quad, [48, 48]);
                // Every kernel this CPU runs, the dispatched one included.
                for kernel in WarpKernel::available() {
                    let mut fast = vec![0u8; 48 * 48 * 3];
                    warp_patch_with(kernel, &img, &g, quad, [48, 48], &mut fast);
                    let worst = fast.iter().zip(&want).map(|(a, b)| a.abs_diff(*b)).max().unwrap();
                    assert!(
                        worst <= 1,
                        "{kernel:?} {format:?} {quad:?}: differs from the plain warp by {worst} levels"
                    );
                }
            }
        }
    }

    #[test]
    fn one_pixel_wide_or_high_frames_stay_inside_the_buffer() {
        let quad = [[-3.0, -2.0], [4.0, -2.0], [4.0, 5.0], [-3.0, 5.0]];
        for (w, h) in [(1, 1), (1, 7), (9, 1)] {
            let (img, g) = noise(w, h, PixelFormat::Rgba8, 0, 7);
            let want = reference_warp(&img, &g, &quad, [8, 8]);
            for kernel in WarpKernel::available() {
                let mut fast = vec![0u8; 8 * 8 * 3];
                warp_patch_with(kernel, &img, &g, &quad, [8, 8], &mut fast);
                let worst = fast.iter().zip(&want).map(|(a, b)| a.abs_diff(*b)).max().unwrap();
                assert!(worst <= 1, "{kernel:?}, {w} × {h} frame: differs from the plain warp by {worst} levels");
            }
        }
    }

    #[test]
    fn square_to_quad_hits_the_corners() {
        let quad = [[10.0, 20.0], [50.0, 22.0], [60.0, 70.0], [5.0, 65.0]];
        let h = Homography::square_to_quad(&quad);
        for (uv, q) in [(0.0, 0.0), (1.0, 0.0), (1.0, 1.0), (0.0, 1.0)].into_iter().zip(quad) {
            let p = h.apply(uv.0, uv.1);
            assert!((p[0] - q[0]).abs() < 1e-9 && (p[1] - q[1]).abs() < 1e-9);
        }
    }
}
