//! A synthetic camera that is not the daemon's twin (`terraspec demo --perturb`): the
//! robot reports its pose with jitter and its frames 30 ms late, the lens distorts (the
//! daemon knows it, as after a calibration), and the camera sits 1 cm / 0.5° away from
//! where the daemon's mount says (a calibration error it does not know). The demo then
//! measures robustness rather than agreement with itself.

use std::time::Duration;

use terraspec_core::config::raw::RawCamera;
use terraspec_ipc::frame::Pose;

use crate::world::Rng;

/// What differs between the synthetic robot and the daemon's model of it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Perturbation {
    /// Std of the reported position's error, per axis (m).
    pub pose_jitter_m: f64,
    /// Std of the reported heading's error (rad).
    pub pose_jitter_rad: f64,
    /// How much later than its exposure a frame is stamped.
    pub latency: Duration,
    /// Radial distortion k1 of the lens (the daemon is told it).
    pub k1: f64,
    /// Offset of the true mount from the configured one, along x and y (m).
    pub mount_offset_m: f64,
    /// Offset of the true mount's pitch and yaw from the configured ones (rad).
    pub mount_offset_rad: f64,
}

impl Perturbation {
    /// Issue 15's set: pose jitter 2 cm / 0.5°, 30 ms latency, k1 = −0.1, mount off by
    /// 1 cm / 0.5°.
    pub const STANDARD: Perturbation = Perturbation {
        pose_jitter_m: 0.02,
        pose_jitter_rad: 0.5 * std::f64::consts::PI / 180.0,
        latency: Duration::from_millis(30),
        k1: -0.1,
        mount_offset_m: 0.01,
        mount_offset_rad: 0.5 * std::f64::consts::PI / 180.0,
    };

    /// The lens, as the camera has it and the daemon is told it.
    pub fn calibrated_lens(&self, camera: &mut RawCamera) {
        camera.distortion[0] = self.k1;
    }

    /// Moves a configured mount to where the camera really is.
    pub fn true_mount(&self, camera: &mut RawCamera) {
        camera.mount_xyz[0] += self.mount_offset_m;
        camera.mount_xyz[1] += self.mount_offset_m;
        camera.mount_rpy[1] += self.mount_offset_rad;
        camera.mount_rpy[2] += self.mount_offset_rad;
    }

    /// The pose the robot reports when it is at planar `(x, y, yaw)`.
    pub fn reported(&self, (x, y, yaw): (f64, f64, f64), rng: &mut Rng) -> Pose {
        let jitter = |std: f64, rng: &mut Rng| std * rng.normal();
        let (dx, dy, dyaw) =
            (jitter(self.pose_jitter_m, rng), jitter(self.pose_jitter_m, rng), jitter(self.pose_jitter_rad, rng));
        Pose::planar(x + dx, y + dy, yaw + dyaw)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_reported_pose_errs_by_the_jitter() {
        let p = Perturbation::STANDARD;
        let mut rng = Rng::new(5);
        let n = 20_000;
        let mut sum_sq = 0.0;
        for _ in 0..n {
            let pose = p.reported((1.0, 2.0, 0.3), &mut rng);
            sum_sq += (pose.x - 1.0).powi(2);
        }
        let std = (sum_sq / n as f64).sqrt();
        assert!((std - p.pose_jitter_m).abs() < 0.002, "position jitter std {std}");
    }

    #[test]
    fn the_true_mount_is_off_by_the_offset_and_the_lens_is_shared() {
        let p = Perturbation::STANDARD;
        let (nominal, mut real) = (RawCamera::default(), RawCamera::default());
        p.true_mount(&mut real);
        assert!((real.mount_xyz[0] - nominal.mount_xyz[0] - 0.01).abs() < 1e-12);
        assert!((real.mount_rpy[1] - nominal.mount_rpy[1] - p.mount_offset_rad).abs() < 1e-12);
        p.calibrated_lens(&mut real);
        assert_eq!(real.distortion[0], -0.1);
    }
}
