//! Which map cells a frame sees well enough to cut a patch from.
//!
//! For each window cell near the camera, the four ground corners are projected into the
//! image. A cell is rejected when a corner is behind the camera or too close to the border,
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
    limits: RawProjection,
    cos_max_incidence: f64,
    patch_side: f64,
}

impl Projector {
    /// A projector for `camera`, accepting cells within `limits`, for a model patch of
    /// `patch_side` pixels.
    pub fn new(camera: Camera, limits: RawProjection, patch_side: usize) -> Projector {
        let cos_max_incidence = limits.max_incidence_deg.to_radians().cos();
        Projector { camera, limits, cos_max_incidence, patch_side: patch_side as f64 }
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
            *q = self.camera.project(map_to_cam.apply(ground.point(x, y)))?;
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
