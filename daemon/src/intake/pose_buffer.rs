//! Recent base poses, interpolated at frame stamps for frames that carry no pose.

use std::collections::VecDeque;

use terraspec_ipc::frame::Pose;

/// Poses kept: at 100 Hz, two seconds of history.
const CAPACITY: usize = 200;

/// What the buffer knows about the pose at one stamp.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum PoseLookup {
    /// Interpolated between neighbours, or extrapolated at most the lead limit.
    Found(Pose),
    /// Newer than the newest pose by more than the lead limit (or no pose yet): a bracketing
    /// pose may still arrive. `lead_ns` is how far past the newest pose the stamp lies
    /// (`u64::MAX` when the buffer is empty).
    Ahead {
        /// Stamp minus the newest pose's stamp.
        lead_ns: u64,
    },
    /// No pose close enough, and none will come (the stamp lies among the poses known).
    Missing,
}

/// A time-ordered buffer of base poses.
#[derive(Debug, Clone)]
pub struct PoseBuffer {
    poses: VecDeque<(u64, Pose)>,
    max_gap_ns: u64,
    max_lead_ns: u64,
}

impl PoseBuffer {
    /// An empty buffer that interpolates across gaps of at most `max_gap_ns` and holds or
    /// extrapolates a pose at most `max_lead_ns` beyond its end.
    pub fn new(max_gap_ns: u64, max_lead_ns: u64) -> PoseBuffer {
        PoseBuffer { poses: VecDeque::with_capacity(CAPACITY), max_gap_ns, max_lead_ns }
    }

    /// Adds a pose; a pose not newer than the newest is refused (returns false). Values
    /// are the caller's to validate.
    pub fn push(&mut self, stamp_ns: u64, pose: Pose) -> bool {
        if self.poses.back().is_some_and(|(t, _)| *t >= stamp_ns) {
            return false;
        }
        if self.poses.len() == CAPACITY {
            self.poses.pop_front();
        }
        self.poses.push_back((stamp_ns, pose));
        true
    }

    /// Forgets every pose (a localiser restart, or a run of refused poses).
    pub fn clear(&mut self) {
        self.poses.clear();
    }

    /// Forgets the poses stamped after `stamp_ns`.
    pub fn forget_after(&mut self, stamp_ns: u64) {
        let keep = self.poses.partition_point(|(t, _)| *t <= stamp_ns);
        self.poses.truncate(keep);
    }

    /// The newest pose.
    pub fn newest(&self) -> Option<(u64, Pose)> {
        self.poses.back().copied()
    }

    /// The pose at `stamp_ns`: interpolated between neighbours at most the gap limit
    /// apart; else the nearest pose when it is within the lead limit of the stamp (past the
    /// newest pose, extrapolated along the last two); [`PoseLookup::Ahead`] when the stamp
    /// is past the newest pose by more than the lead, however far: the frame may simply have
    /// overtaken its pose on the way in, so only the caller's wait can tell.
    pub fn lookup(&self, stamp_ns: u64) -> PoseLookup {
        let Some(&(newest_t, _)) = self.poses.back() else { return PoseLookup::Ahead { lead_ns: u64::MAX } };
        let after = self.poses.partition_point(|(t, _)| *t < stamp_ns);
        if after == self.poses.len() {
            let lead = stamp_ns - newest_t;
            return if lead <= self.max_lead_ns {
                PoseLookup::Found(self.extrapolate(stamp_ns))
            } else {
                PoseLookup::Ahead { lead_ns: lead }
            };
        }
        let near = |(t, p): (u64, Pose)| {
            if t.abs_diff(stamp_ns) <= self.max_lead_ns {
                PoseLookup::Found(p)
            } else {
                PoseLookup::Missing
            }
        };
        if after == 0 {
            return near(self.poses[0]);
        }
        let (t0, p0) = self.poses[after - 1];
        let (t1, p1) = self.poses[after];
        if t1 - t0 > self.max_gap_ns {
            // Too far apart to interpolate: a neighbour close enough to the stamp still holds.
            let nearest = if stamp_ns - t0 <= t1 - stamp_ns { (t0, p0) } else { (t1, p1) };
            return near(nearest);
        }
        PoseLookup::Found(interpolate(&p0, &p1, (stamp_ns - t0) as f64 / (t1 - t0) as f64))
    }

    /// The newest pose carried forward to `stamp_ns` along the last two poses' motion, or
    /// held when they are too far apart to give a velocity.
    fn extrapolate(&self, stamp_ns: u64) -> Pose {
        let n = self.poses.len();
        let (t1, p1) = self.poses[n - 1];
        if n < 2 || stamp_ns == t1 {
            return p1;
        }
        let (t0, p0) = self.poses[n - 2];
        if t1 - t0 > self.max_gap_ns {
            return p1;
        }
        interpolate(&p0, &p1, (stamp_ns - t0) as f64 / (t1 - t0) as f64)
    }
}

/// Linear position and normalised-linear quaternion interpolation (exact enough for the
/// small rotations between two pose messages); `s > 1` extrapolates.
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

    fn found(l: PoseLookup) -> Pose {
        match l {
            PoseLookup::Found(p) => p,
            other => panic!("expected a pose, got {other:?}"),
        }
    }

    #[test]
    fn interpolates_between_and_holds_only_a_short_lead_at_the_ends() {
        let mut b = PoseBuffer::new(100, 50);
        assert!(b.push(1000, Pose::planar(0.0, 0.0, 0.0)));
        assert!(b.push(1100, Pose::planar(1.0, 2.0, 0.2)));
        let mid = found(b.lookup(1050));
        assert!((mid.x - 0.5).abs() < 1e-12 && (mid.y - 1.0).abs() < 1e-12);
        assert!((mid.yaw() - 0.1).abs() < 1e-3);
        let ahead = found(b.lookup(1140));
        assert!((ahead.x - 1.4).abs() < 1e-9, "extrapolated along the motion: {ahead:?}");
        assert_eq!(b.lookup(1160), PoseLookup::Ahead { lead_ns: 60 }, "beyond the lead, a pose may still come");
        assert_eq!(
            b.lookup(1300),
            PoseLookup::Ahead { lead_ns: 200 },
            "beyond the gap too: the frame may have overtaken its pose"
        );
        assert_eq!(found(b.lookup(960)).x, 0.0);
        assert_eq!(b.lookup(900), PoseLookup::Missing, "before the first pose by more than the lead");
    }

    #[test]
    fn refuses_out_of_order_poses_and_does_not_bridge_wide_gaps() {
        let mut b = PoseBuffer::new(100, 50);
        assert!(b.push(1000, Pose::planar(0.0, 0.0, 0.0)));
        assert!(!b.push(900, Pose::planar(0.0, 0.0, 0.0)));
        assert!(!b.push(1000, Pose::planar(0.0, 0.0, 0.0)));
        assert!(b.push(1500, Pose::planar(5.0, 0.0, 0.0)));
        assert_eq!(b.lookup(1250), PoseLookup::Missing, "a wide gap is not interpolated, and both ends are too far");
        assert_eq!(found(b.lookup(1480)).x, 5.0, "a close end of a wide gap still holds");
        assert_eq!(found(b.lookup(1500)).x, 5.0, "a pose at the very stamp is used");
        assert_eq!(found(b.lookup(1520)).x, 5.0, "no velocity across a wide gap: held, not extrapolated");
        b.forget_after(1200);
        assert_eq!(found(b.lookup(1040)).x, 0.0, "poses up to the stamp are kept");
        assert!(b.push(1300, Pose::IDENTITY), "and newer ones accepted again");
        b.clear();
        assert_eq!(b.lookup(1500), PoseLookup::Ahead { lead_ns: u64::MAX }, "no pose yet: one may come");
        assert!(b.push(10, Pose::IDENTITY), "after a clear, older stamps are accepted again");
    }
}
