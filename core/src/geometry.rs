//! Rigid transforms and the pinhole camera with radial-tangential distortion.
//!
//! Frames: the map frame (x, y on the ground, z up), the robot base frame (x forward, y
//! left, z up) and the camera optical frame (x right, y down, z forward).

use terraspec_ipc::frame::Pose;

use crate::config::raw::RawCamera;

/// A 3-vector.
pub type Vec3 = [f64; 3];

/// A rigid transform mapping points of a child frame into its parent: `p = R·q + t`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Rigid {
    /// Rotation, row-major.
    pub r: [[f64; 3]; 3],
    /// Translation.
    pub t: Vec3,
}

impl Rigid {
    /// The identity.
    pub const IDENTITY: Rigid = Rigid { r: [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]], t: [0.0; 3] };

    /// From a pose (unit quaternion and position).
    pub fn from_pose(p: &Pose) -> Rigid {
        let (x, y, z, w) = (p.qx, p.qy, p.qz, p.qw);
        let r = [
            [1.0 - 2.0 * (y * y + z * z), 2.0 * (x * y - z * w), 2.0 * (x * z + y * w)],
            [2.0 * (x * y + z * w), 1.0 - 2.0 * (x * x + z * z), 2.0 * (y * z - x * w)],
            [2.0 * (x * z - y * w), 2.0 * (y * z + x * w), 1.0 - 2.0 * (x * x + y * y)],
        ];
        Rigid { r, t: [p.x, p.y, p.z] }
    }

    /// Back to a pose (Shepperd's method).
    pub fn to_pose(&self) -> Pose {
        let r = &self.r;
        let trace = r[0][0] + r[1][1] + r[2][2];
        let (qx, qy, qz, qw) = if trace > 0.0 {
            let s = (trace + 1.0).sqrt() * 2.0;
            ((r[2][1] - r[1][2]) / s, (r[0][2] - r[2][0]) / s, (r[1][0] - r[0][1]) / s, 0.25 * s)
        } else if r[0][0] > r[1][1] && r[0][0] > r[2][2] {
            let s = (1.0 + r[0][0] - r[1][1] - r[2][2]).sqrt() * 2.0;
            (0.25 * s, (r[0][1] + r[1][0]) / s, (r[0][2] + r[2][0]) / s, (r[2][1] - r[1][2]) / s)
        } else if r[1][1] > r[2][2] {
            let s = (1.0 + r[1][1] - r[0][0] - r[2][2]).sqrt() * 2.0;
            ((r[0][1] + r[1][0]) / s, 0.25 * s, (r[1][2] + r[2][1]) / s, (r[0][2] - r[2][0]) / s)
        } else {
            let s = (1.0 + r[2][2] - r[0][0] - r[1][1]).sqrt() * 2.0;
            ((r[0][2] + r[2][0]) / s, (r[1][2] + r[2][1]) / s, 0.25 * s, (r[1][0] - r[0][1]) / s)
        };
        Pose { x: self.t[0], y: self.t[1], z: self.t[2], qx, qy, qz, qw }
    }

    /// Maps a child-frame point into the parent frame.
    pub fn apply(&self, q: Vec3) -> Vec3 {
        let r = &self.r;
        [
            r[0][0] * q[0] + r[0][1] * q[1] + r[0][2] * q[2] + self.t[0],
            r[1][0] * q[0] + r[1][1] * q[1] + r[1][2] * q[2] + self.t[1],
            r[2][0] * q[0] + r[2][1] * q[1] + r[2][2] * q[2] + self.t[2],
        ]
    }

    /// Rotates a child-frame direction into the parent frame.
    pub fn rotate(&self, d: Vec3) -> Vec3 {
        let r = &self.r;
        [
            r[0][0] * d[0] + r[0][1] * d[1] + r[0][2] * d[2],
            r[1][0] * d[0] + r[1][1] * d[1] + r[1][2] * d[2],
            r[2][0] * d[0] + r[2][1] * d[1] + r[2][2] * d[2],
        ]
    }

    /// The inverse transform (parent into child).
    pub fn inverse(&self) -> Rigid {
        let r = &self.r;
        let rt = [[r[0][0], r[1][0], r[2][0]], [r[0][1], r[1][1], r[2][1]], [r[0][2], r[1][2], r[2][2]]];
        let inv = Rigid { r: rt, t: [0.0; 3] };
        let t = inv.rotate(self.t);
        Rigid { r: rt, t: [-t[0], -t[1], -t[2]] }
    }

    /// `self ∘ child`: maps points of `child`'s child frame into `self`'s parent.
    pub fn compose(&self, child: &Rigid) -> Rigid {
        let mut r = [[0.0; 3]; 3];
        for (i, row) in r.iter_mut().enumerate() {
            for (j, v) in row.iter_mut().enumerate() {
                *v = (0..3).map(|k| self.r[i][k] * child.r[k][j]).sum();
            }
        }
        Rigid { r, t: self.apply(child.t) }
    }
}

fn mat_mul(a: [[f64; 3]; 3], b: [[f64; 3]; 3]) -> [[f64; 3]; 3] {
    Rigid { r: a, t: [0.0; 3] }.compose(&Rigid { r: b, t: [0.0; 3] }).r
}

/// The camera-in-base transform from the config's mount position and roll/pitch/yaw.
pub fn mount_transform(cam: &RawCamera) -> Rigid {
    let [roll, pitch, yaw] = cam.mount_rpy;
    // Optical axes expressed in the base frame for a level camera looking along +x.
    let optical = [[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]];
    let (sr, cr) = roll.sin_cos();
    let (sp, cp) = pitch.sin_cos();
    let (sy, cy) = yaw.sin_cos();
    let rz = [[cy, -sy, 0.0], [sy, cy, 0.0], [0.0, 0.0, 1.0]];
    let ry = [[cp, 0.0, sp], [0.0, 1.0, 0.0], [-sp, 0.0, cp]];
    let rx = [[1.0, 0.0, 0.0], [0.0, cr, -sr], [0.0, sr, cr]];
    Rigid { r: mat_mul(mat_mul(mat_mul(rz, ry), rx), optical), t: cam.mount_xyz }
}

/// Widest squared normalised radius a projection is ever trusted at (r = 2, 63° off axis).
const MAX_TRUSTED_R2: f64 = 4.0;
/// The field of view is trusted this much beyond the image corners' rays.
const FIELD_MARGIN: f64 = 1.05;

/// A pinhole camera with OpenCV's radial-tangential distortion `[k1, k2, p1, p2, k3]`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Camera {
    /// Image width (px).
    pub width: f64,
    /// Image height (px).
    pub height: f64,
    /// Focal lengths and principal point (px).
    pub fx: f64,
    /// See `fx`.
    pub fy: f64,
    /// See `fx`.
    pub cx: f64,
    /// See `fx`.
    pub cy: f64,
    /// Distortion coefficients.
    pub distortion: [f64; 5],
}

impl Camera {
    /// From the config's `[camera]` table.
    pub fn from_config(c: &RawCamera) -> Camera {
        Camera {
            width: f64::from(c.width),
            height: f64::from(c.height),
            fx: c.fx,
            fy: c.fy,
            cx: c.cx,
            cy: c.cy,
            distortion: c.distortion,
        }
    }

    fn distort(&self, x: f64, y: f64) -> (f64, f64) {
        let [k1, k2, p1, p2, k3] = self.distortion;
        let r2 = x * x + y * y;
        let radial = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3));
        (
            x * radial + 2.0 * p1 * x * y + p2 * (r2 + 2.0 * x * x),
            y * radial + p1 * (r2 + 2.0 * y * y) + 2.0 * p2 * x * y,
        )
    }

    /// Projects a camera-frame point to pixel coordinates; `None` behind the camera.
    pub fn project(&self, p: Vec3) -> Option<[f64; 2]> {
        self.project_within(p, f64::INFINITY)
    }

    /// [`Self::project`], but `None` also for a point whose undistorted ray lies farther off
    /// axis than `max_r2` (squared normalised radius, see [`Self::trusted_r2`]).
    pub fn project_within(&self, p: Vec3, max_r2: f64) -> Option<[f64; 2]> {
        if p[2] <= 1e-6 {
            return None;
        }
        let (x, y) = (p[0] / p[2], p[1] / p[2]);
        if x * x + y * y > max_r2 {
            return None;
        }
        let (x, y) = self.distort(x, y);
        Some([self.fx * x + self.cx, self.fy * y + self.cy])
    }

    /// The squared normalised radius within which a projection can be trusted: inside the
    /// image's field of view (its corners' rays, with 5 % to spare) and before the radial
    /// distortion stops growing with the radius. Past that turning point a polynomial lens
    /// model folds points from outside the view back into the image (with k1 = −0.3 at
    /// r² ≈ 1.11), so a cell there would be warped from the wrong image region.
    pub fn trusted_r2(&self) -> f64 {
        let [k1, k2, _, _, k3] = self.distortion;
        // d/dr of r (1 + k1 r² + k2 r⁴ + k3 r⁶), as a function of u = r².
        let slope = |u: f64| 1.0 + u * (3.0 * k1 + u * (5.0 * k2 + u * 7.0 * k3));
        let step = MAX_TRUSTED_R2 / 4000.0;
        let fold = (1..=4000).map(|i| i as f64 * step).find(|&u| slope(u) <= 0.0).map_or(MAX_TRUSTED_R2, |u| u - step);
        // A corner the lens model cannot reach (its ray does not project back onto it) does
        // not bound the field: the fold does.
        let corners =
            [[0.0, 0.0], [self.width - 1.0, 0.0], [0.0, self.height - 1.0], [self.width - 1.0, self.height - 1.0]];
        let field = corners
            .iter()
            .filter_map(|&uv| {
                let r = self.ray(uv);
                let back = self.project(r)?;
                let r2 = r[0] * r[0] + r[1] * r[1];
                (r2.is_finite() && r2 < fold && (back[0] - uv[0]).hypot(back[1] - uv[1]) < 0.5).then_some(r2)
            })
            .fold(0.0, f64::max);
        if field > 0.0 {
            fold.min(FIELD_MARGIN * FIELD_MARGIN * field)
        } else {
            fold
        }
    }

    /// The camera-frame viewing ray (z = 1) through pixel `uv`, undistorted iteratively.
    pub fn ray(&self, uv: [f64; 2]) -> Vec3 {
        let (xd, yd) = ((uv[0] - self.cx) / self.fx, (uv[1] - self.cy) / self.fy);
        let (mut x, mut y) = (xd, yd);
        if self.distortion.iter().any(|&d| d != 0.0) {
            for _ in 0..30 {
                let (dx, dy) = self.distort(x, y);
                x -= dx - xd;
                y -= dy - yd;
            }
        }
        [x, y, 1.0]
    }
}

/// The ground under the map. terraspec assumes the plane z = 0 of the map frame; an
/// elevation source replaces this trait's implementation, nothing else.
pub trait Ground {
    /// The ground point under map-frame (x, y).
    fn point(&self, x: f64, y: f64) -> Vec3;
    /// The ground's upward unit normal at map-frame (x, y): projection measures a cell's
    /// incidence angle against it.
    fn normal(&self, x: f64, y: f64) -> Vec3;
    /// Whether `point` on the ground can be seen from `eye`: the default asks only that
    /// it faces the eye; an elevation model also tests what lies between them.
    fn visible_from(&self, eye: Vec3, point: Vec3) -> bool {
        let n = self.normal(point[0], point[1]);
        (eye[0] - point[0]) * n[0] + (eye[1] - point[1]) * n[1] + (eye[2] - point[2]) * n[2] > 0.0
    }
    /// Where a ray from `origin` along `dir` first meets the ground, if it does.
    fn intersect(&self, origin: Vec3, dir: Vec3) -> Option<Vec3>;
    /// True when every ground point lies on one plane, so that a region of it lies on the
    /// side of a plane through the camera when its corners do (projection culls blocks of
    /// cells that way). An elevation model keeps the default, false.
    fn is_plane(&self) -> bool {
        false
    }
}

/// A flat, level ground plane at height `z` (m, map frame).
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct FlatGround {
    /// Height of the plane.
    pub z: f64,
}

impl FlatGround {
    /// The plane z = 0.
    pub const ZERO: FlatGround = FlatGround { z: 0.0 };

    /// The plane through the robot base's footprint: a robot on a slope or a ramp
    /// localised with a non-zero height sees its ground there, not at z = 0.
    pub fn under(base: &Rigid) -> FlatGround {
        FlatGround { z: base.t[2] }
    }
}

impl Ground for FlatGround {
    fn point(&self, x: f64, y: f64) -> Vec3 {
        [x, y, self.z]
    }

    fn normal(&self, _x: f64, _y: f64) -> Vec3 {
        [0.0, 0.0, 1.0]
    }

    fn is_plane(&self) -> bool {
        true
    }

    fn intersect(&self, origin: Vec3, dir: Vec3) -> Option<Vec3> {
        if dir[2] >= -1e-9 {
            return None;
        }
        let s = (self.z - origin[2]) / dir[2];
        (s > 0.0).then(|| [origin[0] + s * dir[0], origin[1] + s * dir[1], self.z])
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn close(a: Vec3, b: Vec3) -> bool {
        a.iter().zip(b).all(|(x, y)| (x - y).abs() < 1e-9)
    }

    #[test]
    fn pose_round_trip_and_inverse() {
        let pose = Pose::planar(1.0, -2.0, 2.5);
        let t = Rigid::from_pose(&pose);
        assert!(close(t.compose(&t.inverse()).apply([0.3, 0.4, 0.5]), [0.3, 0.4, 0.5]));
        let back = t.to_pose();
        assert!((back.yaw() - 2.5).abs() < 1e-9 && (back.x - 1.0).abs() < 1e-12);
    }

    #[test]
    fn level_mount_looks_forward_and_pitch_looks_down() {
        let mut cam = RawCamera { mount_rpy: [0.0, 0.0, 0.0], mount_xyz: [0.0; 3], ..Default::default() };
        let t = mount_transform(&cam);
        assert!(close(t.rotate([0.0, 0.0, 1.0]), [1.0, 0.0, 0.0]));
        assert!(close(t.rotate([1.0, 0.0, 0.0]), [0.0, -1.0, 0.0]));
        cam.mount_rpy = [0.0, std::f64::consts::FRAC_PI_2, 0.0];
        assert!(close(mount_transform(&cam).rotate([0.0, 0.0, 1.0]), [0.0, 0.0, -1.0]));
    }

    #[test]
    fn a_lens_that_folds_is_trusted_only_up_to_its_turning_point() {
        let plain = Camera::from_config(&RawCamera::default());
        let fov = plain.trusted_r2();
        // 640 px at f = 480: the corner ray is (0.666, 0.5) off axis; 5 % to spare.
        assert!((fov - 1.1025 * (0.666f64.powi(2) + 0.499f64.powi(2))).abs() < 0.01, "{fov}");
        let folding = Camera { distortion: [-0.3, 0.0, 0.0, 0.0, 0.0], ..plain };
        let u = folding.trusted_r2();
        assert!(u <= 1.0 / 0.9 && u > 0.0, "k1 = -0.3 turns at r² = 1/0.9: {u}");
        // A point at r² = 2 (55° off axis, outside the view) folds back into the image...
        let outside = [2f64.sqrt(), 0.0, 1.0];
        let uv = folding.project(outside).unwrap();
        assert!(uv[0] >= 0.0 && uv[0] < plain.width, "it lands at {uv:?}, inside the image");
        // ...and is refused within the trusted radius.
        assert_eq!(folding.project_within(outside, u), None);
        assert!(folding.project_within([0.3, 0.2, 1.0], u).is_some());
    }

    #[test]
    fn distortion_ray_inverts_projection() {
        let cam = Camera { distortion: [-0.2, 0.05, 0.001, -0.001, 0.0], ..Camera::from_config(&RawCamera::default()) };
        for uv in [[10.0, 20.0], [320.0, 240.0], [600.0, 450.0]] {
            let back = cam.project(cam.ray(uv)).unwrap();
            assert!((back[0] - uv[0]).abs() < 1e-3 && (back[1] - uv[1]).abs() < 1e-3, "{uv:?} -> {back:?}");
        }
    }

    #[test]
    fn flat_ground_intersection() {
        assert_eq!(FlatGround::ZERO.intersect([0.0, 0.0, 2.0], [1.0, 0.0, -1.0]), Some([2.0, 0.0, 0.0]));
        assert_eq!(FlatGround { z: 0.5 }.intersect([0.0, 0.0, 2.0], [1.0, 0.0, -1.0]), Some([1.5, 0.0, 0.5]));
        assert_eq!(FlatGround::ZERO.intersect([0.0, 0.0, 2.0], [1.0, 0.0, 0.1]), None);
    }
}
