//! Recent base poses, interpolated at frame stamps for frames that carry no pose.

use std::collections::VecDeque;

use terraspec_ipc::frame::Pose;

/// Poses kept: at 100 Hz, two seconds of history.
const CAPACITY: usize = 200;

/// A time-ordered buffer of base poses.
#[derive(Debug, Clone)]
pub struct PoseBuffer {
    poses: VecDeque<(u64, Pose)>,
    max_gap_ns: u64,
}

impl PoseBuffer {
    /// An empty buffer that interpolates across gaps of at most `max_gap_ns`.
    pub fn new(max_gap_ns: u64) -> PoseBuffer {
        PoseBuffer { poses: VecDeque::with_capacity(CAPACITY), max_gap_ns }
    }

    /// Adds a pose; invalid poses and poses older than the newest are ignored (returns false).
    pub fn push(&mut self, stamp_ns: u64, pose: Pose) -> bool {
        if !pose.is_valid() || self.poses.back().is_some_and(|(t, _)| *t >= stamp_ns) {
            return false;
        }
        if self.poses.len() == CAPACITY {
            self.poses.pop_front();
        }
        self.poses.push_back((stamp_ns, pose));
        true
    }

    /// The newest pose.
    pub fn latest(&self) -> Option<(u64, Pose)> {
        self.poses.back().copied()
    }

    /// The pose at `stamp_ns`: interpolated between neighbours less than the gap limit
    /// apart, else the nearest pose when it is within the gap limit of the stamp; `None`
    /// when no pose is close enough.
    pub fn at(&self, stamp_ns: u64) -> Option<Pose> {
        let after = self.poses.partition_point(|(t, _)| *t < stamp_ns);
        let near = |(t, p): (u64, Pose)| (t.abs_diff(stamp_ns) <= self.max_gap_ns).then_some(p);
        if after == 0 {
            return self.poses.front().copied().and_then(near);
        }
        if after == self.poses.len() {
            return self.poses.back().copied().and_then(near);
        }
        let (t0, p0) = self.poses[after - 1];
        let (t1, p1) = self.poses[after];
        if t1 - t0 > self.max_gap_ns {
            // Too far apart to interpolate: a neighbour close enough to the stamp still holds.
            let nearest = if stamp_ns - t0 <= t1 - stamp_ns { (t0, p0) } else { (t1, p1) };
            return near(nearest);
        }
        Some(interpolate(&p0, &p1, (stamp_ns - t0) as f64 / (t1 - t0) as f64))
    }
}

/// Linear position and normalised-linear quaternion interpolation (exact enough for the
/// small rotations between two pose messages).
fn interpolate(a: &Pose, b: &Pose, s: f64) -> Pose {
    let lerp = |x: f64, y: f64| x + (y - x) * s;
    let dot = a.qx * b.qx + a.qy * b.qy + a.qz * b.qz + a.qw * b.qw;
    let sign = if dot < 0.0 { -1.0 } else { 1.0 };
    let q = [lerp(a.qx, sign * b.qx), lerp(a.qy, sign * b.qy), lerp(a.qz, sign * b.qz), lerp(a.qw, sign * b.qw)];
    let n = q.iter().map(|v| v * v).sum::<f64>().sqrt();
    Pose {
        x: lerp(a.x, b.x),
        y: lerp(a.y, b.y),
        z: lerp(a.z, b.z),
        qx: q[0] / n,
        qy: q[1] / n,
        qz: q[2] / n,
        qw: q[3] / n,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn interpolates_between_and_holds_near_the_ends() {
        let mut b = PoseBuffer::new(100);
        assert!(b.push(1000, Pose::planar(0.0, 0.0, 0.0)));
        assert!(b.push(1100, Pose::planar(1.0, 2.0, 0.2)));
        let mid = b.at(1050).unwrap();
        assert!((mid.x - 0.5).abs() < 1e-12 && (mid.y - 1.0).abs() < 1e-12);
        assert!((mid.yaw() - 0.1).abs() < 1e-3);
        assert_eq!(b.at(1150).unwrap().x, 1.0);
        assert!(b.at(1300).is_none());
        assert!(b.at(800).is_none());
    }

    #[test]
    fn rejects_out_of_order_and_invalid_poses_and_wide_gaps() {
        let mut b = PoseBuffer::new(100);
        assert!(b.push(1000, Pose::planar(0.0, 0.0, 0.0)));
        assert!(!b.push(900, Pose::planar(0.0, 0.0, 0.0)));
        assert!(!b.push(1200, Pose { qw: 2.0, ..Pose::IDENTITY }));
        assert!(b.push(1500, Pose::planar(5.0, 0.0, 0.0)));
        assert!(b.at(1250).is_none(), "a wide gap is not interpolated, and both ends are too far");
        assert_eq!(b.at(1480).unwrap().x, 5.0, "a close end of a wide gap still holds");
        assert_eq!(b.at(1500).unwrap().x, 5.0, "a pose at the very stamp is used");
    }
}
