//! Which map cells a frame sees well enough to cut a patch from.
//!
//! For each window cell near the camera, the four ground corners are projected into the
//! image. A cell is rejected when a corner is behind the camera, outside the field of view
//! or past the lens model's turning point (where distortion folds outside points back into
//! the image, [`Camera::trusted_r2`]), or too close to the border,
//! when its projection is too small, or when it is too oblique or too far; accepted cells
//! carry their image quad and a quality weight in (0, 1].

use crate::config::raw::RawProjection;
use crate::geometry::{Camera, Ground, Rigid};
use crate::window::Window;

/// A cell that can be observed in this frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Candidate {
    /// World cell coordinates.
    pub cell: (i64, i64),
    /// Image positions (px) of the corners, in patch order: top-left (min x, max y),
    /// top-right, bottom-right, bottom-left, so the patch is "north up".
    pub quad: [[f64; 2]; 4],
    /// Quality weight: pixel coverage relative to the patch size, times the cosine of the
    /// incidence angle.
    pub quality: f32,
    /// Distance from the camera to the cell centre (m).
    pub range: f32,
}

/// Projects cells of the window into one camera.
#[derive(Debug, Clone)]
pub struct Projector {
    camera: Camera,
    /// [`Camera::trusted_r2`], computed once.
    trusted_r2: f64,
    limits: RawProjection,
    cos_max_incidence: f64,
    patch_side: f64,
}

impl Projector {
    /// A projector for `camera`, accepting cells within `limits`, for a model patch of
    /// `patch_side` pixels.
    pub fn new(camera: Camera, limits: RawProjection, patch_side: usize) -> Projector {
        let cos_max_incidence = limits.max_incidence_deg.to_radians().cos();
        Projector { camera, trusted_r2: camera.trusted_r2(), limits, cos_max_incidence, patch_side: patch_side as f64 }
    }

    /// The camera model.
    pub fn camera(&self) -> &Camera {
        &self.camera
    }

    /// Appends to `out` every window cell visible from a camera at `cam_in_map`.
    pub fn visible_cells(&self, cam_in_map: &Rigid, window: &Window, ground: &dyn Ground, out: &mut Vec<Candidate>) {
        let map_to_cam = cam_in_map.inverse();
        let eye = cam_in_map.t;
        let reach = self.limits.max_range_m;
        let (lo, hi) =
            (window.world_cell(eye[0] - reach, eye[1] - reach), window.world_cell(eye[0] + reach, eye[1] + reach));
        let (o, w, h) = (window.origin(), window.width() as i64, window.height() as i64);
        for gy in lo.1.max(o.1)..=hi.1.min(o.1 + h - 1) {
            for gx in lo.0.max(o.0)..=hi.0.min(o.0 + w - 1) {
                if let Some(c) = self.candidate((gx, gy), window, ground, &map_to_cam, eye) {
                    out.push(c);
                }
            }
        }
    }

    fn candidate(
        &self,
        cell: (i64, i64),
        window: &Window,
        ground: &dyn Ground,
        map_to_cam: &Rigid,
        eye: [f64; 3],
    ) -> Option<Candidate> {
        let (cx, cy) = window.cell_centre(cell);
        let centre = ground.point(cx, cy);
        let v = [centre[0] - eye[0], centre[1] - eye[1], centre[2] - eye[2]];
        let range = (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt();
        let cos_incidence = v[2].abs() / range.max(1e-9);
        if range > self.limits.max_range_m || cos_incidence < self.cos_max_incidence {
            return None;
        }
        let res = window.resolution();
        let (x0, y0) = (cell.0 as f64 * res, cell.1 as f64 * res);
        let corners = [(x0, y0 + res), (x0 + res, y0 + res), (x0 + res, y0), (x0, y0)];
        let mut quad = [[0.0; 2]; 4];
        let b = self.limits.border_px;
        for (q, (x, y)) in quad.iter_mut().zip(corners) {
            *q = self.camera.project_within(map_to_cam.apply(ground.point(x, y)), self.trusted_r2)?;
            let inside =
                q[0] >= b && q[1] >= b && q[0] <= self.camera.width - 1.0 - b && q[1] <= self.camera.height - 1.0 - b;
            if !inside {
                return None;
            }
        }
        let side = quad_area(&quad).sqrt();
        if side < self.limits.min_pixels {
            return None;
        }
        let coverage = (side / self.patch_side).min(1.0);
        Some(Candidate { cell, quad, quality: (coverage * cos_incidence) as f32, range: range as f32 })
    }
}

/// Area of a quadrilateral (shoelace formula, px²).
pub fn quad_area(q: &[[f64; 2]; 4]) -> f64 {
    let mut twice = 0.0;
    for i in 0..4 {
        let (a, b) = (q[i], q[(i + 1) % 4]);
        twice += a[0] * b[1] - b[0] * a[1];
    }
    twice.abs() * 0.5
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::raw::RawCamera;
    use crate::geometry::{mount_transform, FlatGround};
    use terraspec_ipc::frame::Pose;

    /// Cells a camera with radial distortion `k1` accepts, and how many of them have a corner
    /// whose ray lies past the lens's turning point (r² > 1/(3 |k1|)).
    fn accepted(k1: f64, limit_r2: Option<f64>) -> (usize, usize) {
        let raw = RawCamera { distortion: [k1, 0.0, 0.0, 0.0, 0.0], ..RawCamera::default() };
        let camera = Camera::from_config(&raw);
        let mut projector = Projector::new(camera, RawProjection { max_range_m: 30.0, ..RawProjection::default() }, 48);
        if let Some(r2) = limit_r2 {
            projector.trusted_r2 = r2;
        }
        let cam_in_map = Rigid::from_pose(&Pose::planar(0.0, 0.0, 0.0)).compose(&mount_transform(&raw));
        let window = Window::new(0.25, 240, 240, (-120, -120));
        let mut out = Vec::new();
        projector.visible_cells(&cam_in_map, &window, &FlatGround::ZERO, &mut out);
        let to_cam = cam_in_map.inverse();
        let turn = 1.0 / (3.0 * k1.abs());
        let folded = out
            .iter()
            .filter(|c| {
                let (x0, y0) = (c.cell.0 as f64 * 0.25, c.cell.1 as f64 * 0.25);
                [(x0, y0), (x0 + 0.25, y0), (x0, y0 + 0.25), (x0 + 0.25, y0 + 0.25)].iter().any(|&(x, y)| {
                    let p = to_cam.apply([x, y, 0.0]);
                    (p[0] / p[2]).powi(2) + (p[1] / p[2]).powi(2) > turn
                })
            })
            .count();
        (out.len(), folded)
    }

    #[test]
    fn a_folding_lens_does_not_bring_cells_from_outside_the_view() {
        // Trusting the lens model everywhere (the old behaviour) accepts folded cells...
        let (all, folded_before) = accepted(-0.3, Some(f64::INFINITY));
        assert!(folded_before > 20, "expected folded cells among {all} without the limit: {folded_before}");
        // ...the trusted radius refuses every one, and keeps the rest.
        let (kept, folded) = accepted(-0.3, None);
        assert_eq!(folded, 0, "{folded} of {kept} accepted cells come from outside the view");
        assert_eq!(kept, all - folded_before, "every cell inside the view is kept");
        // An undistorted camera loses nothing to the check.
        assert_eq!(accepted(0.0, None).0, accepted(0.0, Some(f64::INFINITY)).0);
    }
}
