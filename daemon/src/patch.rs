//! Perspective warping of a cell's image quad into the model's H × W RGB patch.
//!
//! The warp reads pixels in place from the frame (any stride and pixel format) and writes
//! RGB bytes straight into the batch tensor. Pixel centres sit at integer coordinates
//! (OpenCV's convention, the same the camera model projects to). When a cell covers many
//! more pixels than the patch, each patch pixel averages an s × s grid of bilinear samples
//! so the patch is not aliased.

use terraspec_ipc::frame::FrameGeometry;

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

/// Bilinear sample of channel offsets `rgb` at continuous pixel position `p`, clamped to
/// the image.
fn sample(frame: &[u8], g: &FrameGeometry, rgb: [usize; 3], bpp: usize, p: [f64; 2], acc: &mut [f32; 3]) {
    let x = p[0].clamp(0.0, (g.width - 1) as f64);
    let y = p[1].clamp(0.0, (g.height - 1) as f64);
    let (x0, y0) = (x.floor() as usize, y.floor() as usize);
    let (x1, y1) = ((x0 + 1).min(g.width - 1), (y0 + 1).min(g.height - 1));
    let (fx, fy) = ((x - x0 as f64) as f32, (y - y0 as f64) as f32);
    let weights = [(1.0 - fx) * (1.0 - fy), fx * (1.0 - fy), (1.0 - fx) * fy, fx * fy];
    let offsets =
        [y0 * g.stride + x0 * bpp, y0 * g.stride + x1 * bpp, y1 * g.stride + x0 * bpp, y1 * g.stride + x1 * bpp];
    for (w, o) in weights.into_iter().zip(offsets) {
        for (a, c) in acc.iter_mut().zip(rgb) {
            *a += w * f32::from(frame[o + c]);
        }
    }
}

/// Warps `quad` of a validated frame into `out` (H × W × 3 RGB bytes).
pub fn warp_patch(frame: &[u8], g: &FrameGeometry, quad: &[[f64; 2]; 4], [h, w]: [usize; 2], out: &mut [u8]) {
    debug_assert_eq!(out.len(), h * w * 3);
    let hom = Homography::square_to_quad(quad);
    let side = crate::projection::quad_area(quad).sqrt();
    let s = ((side / w as f64).ceil() as usize).clamp(1, MAX_SUPERSAMPLING);
    let (rgb, bpp) = (g.format.rgb_offsets(), g.format.bytes_per_pixel());
    let norm = 1.0 / (s * s) as f32;
    for i in 0..h {
        for j in 0..w {
            let mut acc = [0.0f32; 3];
            for si in 0..s {
                for sj in 0..s {
                    let u = (j as f64 + (sj as f64 + 0.5) / s as f64) / w as f64;
                    let v = (i as f64 + (si as f64 + 0.5) / s as f64) / h as f64;
                    sample(frame, g, rgb, bpp, hom.apply(u, v), &mut acc);
                }
            }
            let o = (i * w + j) * 3;
            for c in 0..3 {
                out[o + c] = (acc[c] * norm).round().clamp(0.0, 255.0) as u8;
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

    /// Renders the ground through the camera: each pixel's colour is `texture(x, y)`.
    fn render(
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
                if let Some(p) = FlatGround.intersect(cam_in_map.t, ray) {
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
        p.visible_cells(t, w, &FlatGround, &mut out);
        out
    }

    #[test]
    fn checkerboard_cells_land_in_the_right_cells() {
        let (cam, t, projector, window) = setup();
        let checker = |x: f64, y: f64| {
            let odd = ((x / RES).floor() as i64 + (y / RES).floor() as i64).rem_euclid(2) == 1;
            if odd {
                [230, 40, 40]
            } else {
                [20, 20, 200]
            }
        };
        let (img, g) = render(&cam, &t, checker, PixelFormat::Bgra8);
        let cells = visible(&projector, &t, &window);
        assert!(cells.len() > 100, "only {} cells visible", cells.len());
        let mut patch = vec![0u8; 48 * 48 * 3];
        for c in &cells {
            warp_patch(&img, &g, &c.quad, [48, 48], &mut patch);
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
