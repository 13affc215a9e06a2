//! The synthetic robot's wheels: where they touch the ground and the friction a drive
//! controller would measure there, with the errors a real one has (noise, dropouts, a
//! miscalibrated wheel).

use terraspec_ipc::contact::{contact_flags, ContactSample};

use crate::tiles::TileSet;
use crate::world::{Rng, World};

/// Wheel contact points in the base frame (x forward, y left; m): front-left, front-right,
/// rear-left, rear-right.
pub const WHEELS: [(f64, f64); 4] = [(0.35, 0.3), (0.35, -0.3), (-0.35, 0.3), (-0.35, -0.3)];

/// How the wheels measure.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct WheelErrors {
    /// Std of each sample's friction error.
    pub std: f64,
    /// Fraction of samples lost.
    pub dropout: f64,
    /// Friction bias of the miscalibrated wheel.
    pub bias: f64,
    /// Index into [`WHEELS`] of the miscalibrated wheel.
    pub biased_wheel: usize,
}

/// The errors the issue that added contacts specifies, and the CLI's defaults: σ 0.02, 20 %
/// of samples lost, the front-left wheel reading 0.03 high.
pub const DEFAULT_ERRORS: WheelErrors = WheelErrors { std: 0.02, dropout: 0.2, bias: 0.03, biased_wheel: 0 };
/// Contact samples per second per wheel by default.
pub const DEFAULT_HZ: f64 = 50.0;

/// The map cells (world cell indices) the wheels drove over, shared with a scorer.
pub type DrivenCells = std::sync::Arc<std::sync::Mutex<std::collections::HashSet<(i64, i64)>>>;

/// The wheels of one drive.
pub struct Wheels {
    errors: WheelErrors,
    rng: Rng,
}

impl Wheels {
    /// Wheels with `errors`, their noise drawn from `seed`.
    pub fn new(errors: WheelErrors, seed: u64) -> Wheels {
        Wheels { errors, rng: Rng::new(seed ^ 0x5eed_0fc0_17ac) }
    }

    /// The map-frame contact points of the base at (x, y, yaw).
    pub fn contact_points(x: f64, y: f64, yaw: f64) -> [(f64, f64); 4] {
        let (s, c) = yaw.sin_cos();
        WHEELS.map(|(fx, fy)| (x + c * fx - s * fy, y + s * fx + c * fy))
    }

    /// The samples the wheels send at `stamp_ns` with the base at (x, y, yaw): the truth of
    /// the cell under each wheel plus its errors; lost samples are left out.
    pub fn measure(
        &mut self,
        base: (f64, f64, f64),
        stamp_ns: u64,
        world: &World,
        tiles: &TileSet,
        resolution: f64,
        out: &mut Vec<ContactSample>,
    ) {
        for (wheel, (x, y)) in Self::contact_points(base.0, base.1, base.2).into_iter().enumerate() {
            let noise = self.rng.normal();
            if self.rng.uniform() < self.errors.dropout {
                continue;
            }
            let Some(truth) = truth_friction(world, tiles, resolution, x, y) else { continue };
            let bias = if wheel == self.errors.biased_wheel { self.errors.bias } else { 0.0 };
            let friction = (f64::from(truth) + bias + self.errors.std * noise).clamp(0.0, 2.0);
            out.push(ContactSample {
                version: terraspec_ipc::IPC_VERSION,
                source: wheel as u32,
                stamp_ns,
                x,
                y,
                friction: friction as f32,
                friction_var: (self.errors.std * self.errors.std).max(1e-8) as f32,
                flags: contact_flags::FRICTION,
                ..ContactSample::default()
            });
        }
    }
}

/// The truth friction of the map cell holding (x, y): what the demo scores a cell against.
fn truth_friction(world: &World, tiles: &TileSet, resolution: f64, x: f64, y: f64) -> Option<f32> {
    let (cx, cy) = (((x / resolution).floor() + 0.5) * resolution, ((y / resolution).floor() + 0.5) * resolution);
    let (class, condition) = world.surface_at(cx, cy)?;
    Some(tiles.tile_at(class, condition, cx, cy).friction)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn contact_points_turn_with_the_base() {
        let p = Wheels::contact_points(1.0, 2.0, std::f64::consts::FRAC_PI_2);
        // Facing +y: front-left is ahead (+y) and to the left (-x).
        assert!((p[0].0 - 0.7).abs() < 1e-9 && (p[0].1 - 2.35).abs() < 1e-9, "{p:?}");
    }
}
