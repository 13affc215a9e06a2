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

/// Warps `quad` of a validated frame into `out` (H × W × 3 RGB bytes).
pub fn warp_patch(frame: &[u8], g: &FrameGeometry, quad: &[[f64; 2]; 4], hw: [usize; 2], out: &mut [u8]) {
    #[cfg(target_arch = "x86_64")]
    if std::arch::is_x86_feature_detected!("avx2") {
        // SAFETY: the CPU supports AVX2, checked just above.
        return unsafe { warp_patch_avx2(frame, g, quad, hw, out) };
    }
    warp_any_layout(frame, g, quad, hw, out);
}

/// [`warp_any_layout`] compiled for AVX2: the vector passes run eight lanes wide instead
/// of SSE2's four.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
fn warp_patch_avx2(frame: &[u8], g: &FrameGeometry, quad: &[[f64; 2]; 4], hw: [usize; 2], out: &mut [u8]) {
    warp_any_layout(frame, g, quad, hw, out);
}

/// One monomorphised loop per pixel layout, so the taps' byte offsets are constants.
#[inline(always)]
fn warp_any_layout(frame: &[u8], g: &FrameGeometry, quad: &[[f64; 2]; 4], hw: [usize; 2], out: &mut [u8]) {
    match g.format {
        PixelFormat::Rgb8 => warp::<3, 0, 2>(frame, g, quad, hw, out),
        PixelFormat::Bgr8 => warp::<3, 2, 0>(frame, g, quad, hw, out),
        PixelFormat::Rgba8 => warp::<4, 0, 2>(frame, g, quad, hw, out),
        PixelFormat::Bgra8 => warp::<4, 2, 0>(frame, g, quad, hw, out),
    }
}

/// [`warp_patch`] for `BPP` bytes per pixel with red at byte `R` and blue at byte `B`.
///
/// A patch row of sub-samples lies on one line v = const of the unit square, along which
/// the homography's numerators and denominator are affine in u: each sample costs two
/// multiply-adds and one division, in f32 (a 4096-px frame keeps 1/1000 px). Each chunk
/// of a row is located, gathered and interpolated in separate passes, then summed into
/// its patch pixels.
#[inline(always)]
fn warp<const BPP: usize, const R: usize, const B: usize>(
    frame: &[u8],
    g: &FrameGeometry,
    quad: &[[f64; 2]; 4],
    [h, w]: [usize; 2],
    out: &mut [u8],
) {
    debug_assert_eq!(out.len(), h * w * 3);
    let hom = Homography::square_to_quad(quad).h;
    let side = crate::projection::quad_area(quad).sqrt();
    let s = ((side / w as f64).ceil() as usize).clamp(1, MAX_SUPERSAMPLING);
    let f = Frame::new(frame, g, BPP);
    let norm = 1.0 / (s * s) as f32;
    // Sample t of a sub-sample row sits at u = (t + 0.5) · du.
    let du = 1.0 / (s * w) as f64;
    let step = [(hom[0] * du) as f32, (hom[3] * du) as f32, (hom[6] * du) as f32];
    let pixels_per_chunk = CHUNK / s;
    let mut chunk = Chunk::new();
    for (i, row) in out.chunks_exact_mut(w * 3).enumerate() {
        for (c, pixels) in row.chunks_mut(pixels_per_chunk * 3).enumerate() {
            let (np, first) = (pixels.len() / 3, c * pixels_per_chunk * s);
            let n = np * s;
            let mut acc = [[0.0f32; CHUNK]; 3];
            for si in 0..s {
                let v = (i as f64 + (si as f64 + 0.5) / s as f64) / h as f64;
                let u0 = 0.5 * du;
                let line = [
                    (hom[0] * u0 + hom[1] * v + hom[2]) as f32,
                    (hom[3] * u0 + hom[4] * v + hom[5]) as f32,
                    (hom[6] * u0 + hom[7] * v + hom[8]) as f32,
                ];
                chunk.locate(&f, line, step, first, n);
                chunk.gather::<BPP>(&f, n);
                chunk.interpolate::<R, B>(n);
                for (a, v) in acc.iter_mut().zip(&chunk.value) {
                    for (a, samples) in a[..np].iter_mut().zip(v[..n].chunks_exact(s)) {
                        *a += samples.iter().sum::<f32>();
                    }
                }
            }
            for (p, px) in pixels.chunks_exact_mut(3).enumerate() {
                for (o, a) in px.iter_mut().zip(&acc) {
                    // Non-negative: adding one half and truncating (`as` saturates at 255)
                    // rounds to nearest without a libm call.
                    *o = (a[p] * norm + 0.5) as u8;
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::raw::{RawCamera, RawProjection};
    use crate::geometry::{mount_transform, Camera, FlatGround, Ground, Rigid};
    use crate::projection::Projector;
    use crate::window::Window;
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

    fn visible(p: &Projector, t: &Rigid, w: &Window) -> Vec<crate::projection::Candidate> {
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
    fn assert_cells_are_their_colour(img: &[u8], g: &FrameGeometry, cells: &[crate::projection::Candidate]) {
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
        let side = crate::projection::quad_area(quad).sqrt();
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
                // The dispatched warp (AVX2 where the CPU has it) and the portable build.
                let (mut dispatched, mut portable) = (vec![0u8; 48 * 48 * 3], vec![0u8; 48 * 48 * 3]);
                warp_patch(&img, &g, quad, [48, 48], &mut dispatched);
                warp_any_layout(&img, &g, quad, [48, 48], &mut portable);
                for (path, fast) in [("dispatched", &dispatched), ("portable", &portable)] {
                    let worst = fast.iter().zip(&want).map(|(a, b)| a.abs_diff(*b)).max().unwrap();
                    assert!(worst <= 1, "{path} {format:?} {quad:?}: differs from the plain warp by {worst} levels");
                }
            }
        }
    }

    #[test]
    fn one_pixel_wide_or_high_frames_stay_inside_the_buffer() {
        let quad = [[-3.0, -2.0], [4.0, -2.0], [4.0, 5.0], [-3.0, 5.0]];
        for (w, h) in [(1, 1), (1, 7), (9, 1)] {
            let (img, g) = noise(w, h, PixelFormat::Rgba8, 0, 7);
            let (mut dispatched, mut portable) = (vec![0u8; 8 * 8 * 3], vec![0u8; 8 * 8 * 3]);
            warp_patch(&img, &g, &quad, [8, 8], &mut dispatched);
            warp_any_layout(&img, &g, &quad, [8, 8], &mut portable);
            let want = reference_warp(&img, &g, &quad, [8, 8]);
            for (path, fast) in [("dispatched", &dispatched), ("portable", &portable)] {
                let worst = fast.iter().zip(&want).map(|(a, b)| a.abs_diff(*b)).max().unwrap();
                assert!(worst <= 1, "{path}, {w} × {h} frame: differs from the plain warp by {worst} levels");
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
