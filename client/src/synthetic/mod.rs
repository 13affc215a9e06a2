//! The synthetic robot: a world of material tiles, a camera renderer using the daemon's
//! camera model, and a path to drive.

pub mod perturb;
pub mod render;
pub mod tiles;
pub mod wheels;
pub mod world;

/// A circular drive around the world's centre.
#[derive(Debug, Clone, Copy)]
pub struct LoopPath {
    /// Radius (m).
    pub radius: f64,
    /// Speed along the path (m/s).
    pub speed: f64,
}

impl LoopPath {
    /// Base pose (x, y, yaw) after `t` seconds, starting at (radius, 0) heading +y.
    pub fn at(&self, t: f64) -> (f64, f64, f64) {
        let theta = self.speed * t / self.radius;
        (self.radius * theta.cos(), self.radius * theta.sin(), theta + std::f64::consts::FRAC_PI_2)
    }
}
