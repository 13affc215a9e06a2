//! terraspec-sim: the synthetic robot, for the demo, the tests and the benchmarks.
//!
//! A world of material tiles ([`world`], [`tiles`]) that rain turns wet, a renderer through
//! the daemon's own camera model ([`render`]), wheels that measure friction ([`wheels`]), a
//! robot that differs from the daemon's model of it ([`perturb`]), and the drive that
//! publishes it all as a real robot would ([`drive`]). A folder of photos can stand in for
//! the camera ([`images`]).

pub mod drive;
pub mod images;
pub mod perturb;
mod ports;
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
    /// Angle around the centre the drive starts at (rad; 0: (radius, 0)).
    pub phase: f64,
}

impl LoopPath {
    /// Base pose (x, y, yaw) after `t` seconds, starting at angle `phase` heading
    /// counter-clockwise.
    pub fn at(&self, t: f64) -> (f64, f64, f64) {
        let theta = self.phase + self.speed * t / self.radius;
        (self.radius * theta.cos(), self.radius * theta.sin(), theta + std::f64::consts::FRAC_PI_2)
    }
}
