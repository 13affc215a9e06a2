//! Which map cells a frame sees well enough to cut a patch from.
//!
//! For each window cell near the camera, the four ground corners are projected into the
//! image. A cell is rejected when a corner is behind the camera, outside the field of view
//! or past the lens model's turning point (where distortion folds outside points back into
//! the image, [`Camera::trusted_r2`]), or too close to the border,
//! when its projection is too small, or when it is too oblique or too far; accepted cells
//! carry their image quad and a quality weight in (0, 1].

use terraspec_core::config::raw::RawProjection;
use terraspec_core::geometry::{Camera, Ground, Rigid, Vec3};
use terraspec_map::window::Window;

/// Cells per side of the blocks culled whole when they lie outside the view.
const BLOCK: i64 = 8;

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
    #[cfg(any(test, feature = "internals"))]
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
        let (x_lo, x_hi, y_lo, y_hi) = (lo.0.max(o.0), hi.0.min(o.0 + w - 1), lo.1.max(o.1), hi.1.min(o.1 + h - 1));
        let cull = ground.is_plane();
        for by in (y_lo..=y_hi).step_by(BLOCK as usize) {
            for bx in (x_lo..=x_hi).step_by(BLOCK as usize) {
                let (bx_end, by_end) = ((bx + BLOCK - 1).min(x_hi), (by + BLOCK - 1).min(y_hi));
                if cull && self.block_out_of_view([bx, by], [bx_end, by_end], window, ground, &map_to_cam) {
                    continue;
                }
                for gy in by..=by_end {
                    for gx in bx..=bx_end {
                        if let Some(c) = self.candidate((gx, gy), window, ground, &map_to_cam, eye) {
                            out.push(c);
                        }
                    }
                }
            }
        }
    }

    /// True when no corner of any cell in `first ..= last` (a block of cells on planar
    /// ground) can project within the trusted radius: the block's four corners all lie
    /// behind the camera, or all beyond one of the planes x = ±R z, y = ±R z through it
    /// (R² = [`Camera::trusted_r2`]). Each is a half-space and the block is their convex
    /// hull, so the block's every point lies there too, and [`Camera::project_within`]
    /// refuses them all.
    fn block_out_of_view(
        &self,
        first: [i64; 2],
        last: [i64; 2],
        window: &Window,
        ground: &dyn Ground,
        map_to_cam: &Rigid,
    ) -> bool {
        let res = window.resolution();
        let (x0, y0, x1, y1) =
            (first[0] as f64 * res, first[1] as f64 * res, (last[0] + 1) as f64 * res, (last[1] + 1) as f64 * res);
        let r = self.trusted_r2.sqrt();
        let corners = [(x0, y0), (x1, y0), (x1, y1), (x0, y1)].map(|(x, y)| map_to_cam.apply(ground.point(x, y)));
        let all = |side: fn(&Vec3, f64) -> bool| corners.iter().all(|p| side(p, r));
        all(|p, _| p[2] <= 1e-6)
            || all(|p, r| p[0] - r * p[2] > 0.0)
            || all(|p, r| -p[0] - r * p[2] > 0.0)
            || all(|p, r| p[1] - r * p[2] > 0.0)
            || all(|p, r| -p[1] - r * p[2] > 0.0)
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
        let v = [eye[0] - centre[0], eye[1] - centre[1], eye[2] - centre[2]];
        let range = (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt();
        let n = ground.normal(cx, cy);
        let cos_incidence = (v[0] * n[0] + v[1] * n[1] + v[2] * n[2]) / range.max(1e-9);
        if range > self.limits.max_range_m
            || cos_incidence < self.cos_max_incidence
            || !ground.visible_from(eye, centre)
        {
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
    use terraspec_core::config::raw::RawCamera;
    use terraspec_core::geometry::{mount_transform, FlatGround};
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

    /// [`FlatGround`] without the plane promise, so projection tests every cell.
    struct Uncullable(FlatGround);

    impl Ground for Uncullable {
        fn point(&self, x: f64, y: f64) -> Vec3 {
            self.0.point(x, y)
        }
        fn normal(&self, x: f64, y: f64) -> Vec3 {
            self.0.normal(x, y)
        }
        fn intersect(&self, origin: Vec3, dir: Vec3) -> Option<Vec3> {
            self.0.intersect(origin, dir)
        }
    }

    #[test]
    fn culling_blocks_outside_the_view_keeps_every_visible_cell() {
        let poses = [
            Pose::planar(0.0, 0.0, 0.0),
            Pose::planar(3.3, -1.7, 2.4),
            // Tilted (a unit quaternion with roll and pitch) and raised 0.4 m.
            Pose { z: 0.4, qx: 0.0499, qy: -0.0698, qz: -0.4777, qw: 0.8746, ..Pose::planar(-5.1, 4.2, 0.0) },
        ];
        for k1 in [0.0, -0.3, 0.2] {
            let raw = RawCamera { distortion: [k1, 0.0, 0.0, 0.0, 0.0], ..RawCamera::default() };
            let projector = Projector::new(Camera::from_config(&raw), RawProjection::default(), 48);
            let window = Window::new(0.25, 160, 160, (-80, -80));
            for pose in &poses {
                let base = Rigid::from_pose(pose);
                let cam_in_map = base.compose(&mount_transform(&raw));
                let ground = FlatGround::under(&base);
                let (mut culled, mut every) = (Vec::new(), Vec::new());
                projector.visible_cells(&cam_in_map, &window, &ground, &mut culled);
                projector.visible_cells(&cam_in_map, &window, &Uncullable(ground), &mut every);
                let key = |c: &Candidate| c.cell;
                culled.sort_by_key(key);
                every.sort_by_key(key);
                assert!(every.len() > 50, "k1 {k1}, {pose:?}: only {} cells visible", every.len());
                assert_eq!(culled, every, "k1 {k1}, {pose:?}: culling changed the visible cells");
            }
        }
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

    /// A plane rising `grade` metres per metre along +x (ahead of a robot at yaw 0), with
    /// ground beyond `horizon_x` hidden from view (a crest the camera cannot see past).
    struct Slope {
        grade: f64,
        horizon_x: f64,
    }

    impl Ground for Slope {
        fn point(&self, x: f64, y: f64) -> Vec3 {
            [x, y, self.grade * x]
        }
        fn normal(&self, _x: f64, _y: f64) -> Vec3 {
            let n = (1.0 + self.grade * self.grade).sqrt();
            [-self.grade / n, 0.0, 1.0 / n]
        }
        fn visible_from(&self, eye: Vec3, point: Vec3) -> bool {
            let n = self.normal(point[0], point[1]);
            let faces = (0..3).map(|i| (eye[i] - point[i]) * n[i]).sum::<f64>() > 0.0;
            faces && point[0] <= self.horizon_x
        }
        fn intersect(&self, origin: Vec3, dir: Vec3) -> Option<Vec3> {
            let (above, closing) = (origin[2] - self.grade * origin[0], dir[2] - self.grade * dir[0]);
            let s = -above / closing;
            (closing < 0.0 && s > 0.0).then(|| [origin[0] + s * dir[0], origin[1] + s * dir[1], origin[2] + s * dir[2]])
        }
    }

    fn visible(ground: &dyn Ground) -> Vec<Candidate> {
        let raw = RawCamera::default();
        let projector = Projector::new(Camera::from_config(&raw), RawProjection::default(), 48);
        let cam_in_map = Rigid::from_pose(&Pose::planar(0.0, 0.0, 0.0)).compose(&mount_transform(&raw));
        let mut out = Vec::new();
        projector.visible_cells(&cam_in_map, &Window::new(0.25, 160, 160, (-80, -80)), ground, &mut out);
        out
    }

    #[test]
    fn incidence_and_visibility_come_from_the_ground() {
        let flat = visible(&FlatGround::ZERO);
        assert!(flat.iter().all(|c| c.cell.0 >= 0), "the camera looks along +x");
        // Ground rising ahead faces the camera: a cell seen at a grazing angle on the level
        // is seen nearer head-on, so it scores a higher quality.
        let uphill = visible(&Slope { grade: 0.15, horizon_x: f64::INFINITY });
        let quality = |cells: &[Candidate], cell: (i64, i64)| cells.iter().find(|c| c.cell == cell).map(|c| c.quality);
        let common: Vec<_> =
            flat.iter().filter_map(|c| Some((quality(&flat, c.cell)?, quality(&uphill, c.cell)?))).collect();
        assert!(common.len() > 20, "{} cells in common", common.len());
        assert!(common.iter().all(|(level, up)| up > level), "{common:?}");
        // Falling away, the same ground is seen at grazing angles: fewer cells pass the
        // incidence limit.
        let downhill = visible(&Slope { grade: -0.1, horizon_x: f64::INFINITY });
        assert!(downhill.len() < flat.len(), "downhill {} vs level {}", downhill.len(), flat.len());
        // Cells the ground hides are never cut, though they lie inside the image.
        let crest = visible(&Slope { grade: 0.15, horizon_x: 2.0 });
        assert!(crest.iter().all(|c| (c.cell.0 as f64 + 0.5) * 0.25 <= 2.0));
        assert!(!crest.is_empty() && crest.len() < uphill.len());
    }
}
