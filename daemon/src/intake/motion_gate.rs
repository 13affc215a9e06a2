//! Could the robot have moved like that? A pose (a base pose, or a frame's camera pose) is
//! judged against the poses accepted before it: speed, acceleration and angular rate
//! beyond `[intake]`'s limits are rejected with their own reasons.
//!
//! Motion is judged over a window (`intake.motion-window-ms`, at least 100 ms), never
//! between two consecutive poses, and displacements first lose an allowance for the
//! localiser's noise (`intake.pose-noise-m`, `pose-noise-deg`): a jittery localiser
//! reporting every 30 ms reads as the slow robot it is, while a pose 900 km away reads as
//! the impossible one it is.
//!
//! A jump the operator means (a relocalisation) is accepted once it persists: a run of
//! rejected poses that agree with each other for `intake.relocalise-after-ms` and at least
//! `relocalise-poses` poses becomes the new history, and [`Verdict::Relocalised`] says how
//! far it moved. One implausible message never moves the window.

use std::collections::VecDeque;

use terraspec_core::config::sections::MotionLimits;
use terraspec_ipc::frame::Pose;

/// Poses of the history kept: enough for the window at any rate the intake caps allow.
const HISTORY: usize = 64;

/// Why a pose is implausible.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Implausible {
    /// Faster than `intake.max-speed-mps`.
    Speed,
    /// Accelerating harder than `intake.max-acceleration-mps2`.
    Acceleration,
    /// Turning faster than `intake.max-angular-rate-dps`.
    AngularRate,
}

/// What the gate made of a pose.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Verdict {
    /// Plausible: it joins the history.
    Accepted,
    /// A jump that persisted: the history now starts with it. `distance_m` is how far
    /// it lies from the last pose of the old history.
    Relocalised {
        /// Distance from the old history's newest pose (m).
        distance_m: f64,
    },
    /// Implausible, and not (yet) a relocalisation.
    Rejected(Implausible),
}

/// A run of accepted poses, newest last.
#[derive(Debug, Clone, Default)]
struct History {
    poses: VecDeque<(u64, Pose)>,
}

impl History {
    fn push(&mut self, stamp_ns: u64, pose: Pose) {
        if self.poses.len() == HISTORY {
            self.poses.pop_front();
        }
        self.poses.push_back((stamp_ns, pose));
    }

    /// The newest pose at least `window_ns` older than `stamp_ns`, else the oldest.
    fn reference(&self, stamp_ns: u64, window_ns: u64) -> Option<(u64, Pose)> {
        let cutoff = stamp_ns.saturating_sub(window_ns);
        let older = self.poses.partition_point(|(t, _)| *t <= cutoff);
        match older {
            0 => self.poses.front().copied(),
            n => Some(self.poses[n - 1]),
        }
    }

    /// Judges `pose` at `stamp_ns` (newer than every pose here) against this history.
    fn judge(&self, stamp_ns: u64, pose: &Pose, limits: &MotionLimits) -> Result<(), Implausible> {
        let Some((t_ref, reference)) = self.reference(stamp_ns, limits.window_ns) else { return Ok(()) };
        let dt = seconds(stamp_ns.saturating_sub(t_ref).max(limits.window_ns));
        let moved = distance(pose, &reference);
        if (moved - limits.noise_m).max(0.0) / dt > limits.max_speed_mps {
            return Err(Implausible::Speed);
        }
        if (rotation(pose, &reference) - limits.noise_rad).max(0.0) / dt > limits.max_angular_rate_rps {
            return Err(Implausible::AngularRate);
        }
        // The velocity over the window before the reference predicts where the pose should
        // be; what it misses by, past the noise of the three poses, takes acceleration.
        // A history shorter than two windows has no velocity to judge by yet.
        let before = self.reference(t_ref, limits.window_ns).filter(|(t, _)| t_ref - t >= limits.window_ns);
        if let Some((t_before, before)) = before {
            let dt_before = seconds(t_ref - t_before);
            let velocity = [
                (reference.x - before.x) / dt_before,
                (reference.y - before.y) / dt_before,
                (reference.z - before.z) / dt_before,
            ];
            let predicted = [reference.x + velocity[0] * dt, reference.y + velocity[1] * dt, reference.z + velocity[2] * dt];
            let miss = ((pose.x - predicted[0]).powi(2) + (pose.y - predicted[1]).powi(2) + (pose.z - predicted[2]).powi(2)).sqrt();
            if 2.0 * (miss - 3.0 * limits.noise_m).max(0.0) / (dt * dt) > limits.max_acceleration_mps2 {
                return Err(Implausible::Acceleration);
            }
        }
        Ok(())
    }

    fn span_ns(&self) -> u64 {
        match (self.poses.front(), self.poses.back()) {
            (Some((first, _)), Some((last, _))) => last - first,
            _ => 0,
        }
    }
}

/// The gate of one pose stream.
#[derive(Debug, Clone)]
pub struct MotionGate {
    limits: MotionLimits,
    accepted: History,
    /// Rejected poses that agree with each other: a relocalisation in the making.
    jump: History,
}

impl MotionGate {
    /// A gate with no history (its first pose is accepted).
    pub fn new(limits: MotionLimits) -> MotionGate {
        MotionGate { limits, accepted: History::default(), jump: History::default() }
    }

    /// Judges a pose at `stamp_ns`. One older than the newest accepted starts the history
    /// over (it runs on another clock: the caller judged the order and reset for it).
    pub fn judge(&mut self, stamp_ns: u64, pose: &Pose) -> Verdict {
        if self.accepted.poses.back().is_some_and(|(t, _)| *t > stamp_ns) {
            self.clear();
        }
        let limits = self.limits;
        let reason = match self.accepted.judge(stamp_ns, pose, &limits) {
            Ok(()) => {
                self.accepted.push(stamp_ns, *pose);
                self.jump = History::default();
                return Verdict::Accepted;
            }
            Err(reason) => reason,
        };
        if self.jump.judge(stamp_ns, pose, &limits).is_err() {
            self.jump = History::default();
        }
        self.jump.push(stamp_ns, *pose);
        if self.jump.poses.len() >= limits.relocalise_poses && self.jump.span_ns() >= limits.relocalise_after_ns {
            let distance_m = self.accepted.poses.back().map_or(0.0, |(_, last)| distance(pose, last));
            self.accepted = std::mem::take(&mut self.jump);
            return Verdict::Relocalised { distance_m };
        }
        Verdict::Rejected(reason)
    }

    /// Whether the gate has no history yet (its next pose would be accepted unjudged).
    pub fn is_empty(&self) -> bool {
        self.accepted.poses.is_empty()
    }

    /// Starts an empty gate's history with a pose known from elsewhere (a frame's camera
    /// pose is judged against the base poses until frames have a history of their own).
    pub fn seed(&mut self, stamp_ns: u64, pose: Pose) {
        if self.is_empty() {
            self.accepted.push(stamp_ns, pose);
        }
    }

    /// The poses of a relocalisation just accepted (oldest first), for the pose buffer.
    pub fn history(&self) -> impl Iterator<Item = &(u64, Pose)> {
        self.accepted.poses.iter()
    }

    /// Forgets every pose (a localiser restart on a new clock).
    pub fn clear(&mut self) {
        self.accepted = History::default();
        self.jump = History::default();
    }
}

fn seconds(ns: u64) -> f64 {
    ns as f64 * 1e-9
}

fn distance(a: &Pose, b: &Pose) -> f64 {
    ((a.x - b.x).powi(2) + (a.y - b.y).powi(2) + (a.z - b.z).powi(2)).sqrt()
}

/// The angle of the rotation between two orientations (rad, 0..π).
fn rotation(a: &Pose, b: &Pose) -> f64 {
    let dot = (a.qx * b.qx + a.qy * b.qy + a.qz * b.qz + a.qw * b.qw).abs().min(1.0);
    2.0 * dot.acos()
}

#[cfg(test)]
mod tests {
    use super::*;

    const MS: u64 = 1_000_000;

    fn limits() -> MotionLimits {
        MotionLimits {
            max_speed_mps: 20.0,
            max_acceleration_mps2: 20.0,
            max_angular_rate_rps: 6.0,
            window_ns: 200 * MS,
            noise_m: 0.25,
            noise_rad: 0.1,
            relocalise_after_ns: 1000 * MS,
            relocalise_poses: 5,
        }
    }

    /// A deterministic heavy-tailed jitter: mostly small, now and then a 10 cm outlier.
    fn jitter(i: u64, scale: f64) -> f64 {
        let h = i.wrapping_mul(0x9E37_79B9_7F4A_7C15).rotate_left(17) as f64 / u64::MAX as f64;
        let t = (h - 0.5) * 2.0;
        scale * t * if i.is_multiple_of(23) { 5.0 } else { 1.0 }
    }

    /// Two poses per 100 ms frame, 30 ms apart, driving at 2 m/s and turning at 0.5 rad/s,
    /// with jitter of 2 cm (10 cm outliers) and 0.5°.
    fn drive(gate: &mut MotionGate, from_ms: u64, to_ms: u64) -> Vec<Verdict> {
        let mut verdicts = Vec::new();
        for frame in (from_ms..to_ms).step_by(100) {
            for t_ms in [frame, frame + 30] {
                let (t, i) = (t_ms as f64 / 1000.0, t_ms);
                let yaw = 0.5 * t + jitter(i + 7, 0.5f64.to_radians());
                let pose = Pose::planar(2.0 * t + jitter(i, 0.02), jitter(i + 3, 0.02), yaw);
                verdicts.push(gate.judge(t_ms * MS, &pose));
            }
        }
        verdicts
    }

    #[test]
    fn a_jittery_robot_driving_normally_is_never_rejected() {
        let mut gate = MotionGate::new(limits());
        let verdicts = drive(&mut gate, 0, 60_000);
        let rejected: Vec<_> = verdicts.iter().filter(|v| **v != Verdict::Accepted).collect();
        assert!(rejected.is_empty(), "{} of {} rejected: {:?}", rejected.len(), verdicts.len(), &rejected[..rejected.len().min(5)]);
    }

    #[test]
    fn one_far_pose_is_rejected_for_speed_and_the_history_holds() {
        let mut gate = MotionGate::new(limits());
        drive(&mut gate, 0, 2_000);
        let far = Pose::planar(-9e5, 0.0, 0.0);
        assert_eq!(gate.judge(2_010 * MS, &far), Verdict::Rejected(Implausible::Speed));
        assert!(drive(&mut gate, 2_100, 3_000).iter().all(|v| *v == Verdict::Accepted));
    }

    #[test]
    fn a_spin_is_rejected_for_angular_rate() {
        let mut gate = MotionGate::new(limits());
        drive(&mut gate, 0, 2_000);
        let flipped = Pose::planar(4.0, 0.0, 1.0 + std::f64::consts::PI);
        assert_eq!(gate.judge(2_010 * MS, &flipped), Verdict::Rejected(Implausible::AngularRate));
    }

    #[test]
    fn a_sudden_stop_beyond_the_limit_is_rejected_for_acceleration() {
        let mut gate = MotionGate::new(limits());
        // Cruising at 15 m/s (within the speed limit), then standing still 200 ms later.
        for i in 0..20u64 {
            assert_eq!(gate.judge(i * 100 * MS, &Pose::planar(1.5 * i as f64, 0.0, 0.0)), Verdict::Accepted);
        }
        let stopped = Pose::planar(1.5 * 19.0, 0.0, 0.0);
        assert_eq!(gate.judge(2_100 * MS, &stopped), Verdict::Rejected(Implausible::Acceleration));
    }

    #[test]
    fn a_jump_that_persists_is_a_relocalisation_and_one_that_does_not_is_dropped() {
        let mut gate = MotionGate::new(limits());
        drive(&mut gate, 0, 1_000);
        // Three poses at the new place, then back: no relocalisation.
        for i in 0..3u64 {
            let v = gate.judge((1_000 + 100 * i) * MS, &Pose::planar(500.0, 0.0, 0.0));
            assert_eq!(v, Verdict::Rejected(Implausible::Speed));
        }
        assert!(drive(&mut gate, 1_300, 1_500).iter().all(|v| *v == Verdict::Accepted));
        // Standing at the new place for a second: accepted on the first pose past the span.
        let mut verdicts = Vec::new();
        for i in 0..=12u64 {
            verdicts.push(gate.judge((1_600 + 100 * i) * MS, &Pose::planar(500.0, 10.0, 0.0)));
        }
        let at = verdicts.iter().position(|v| matches!(v, Verdict::Relocalised { .. })).expect("relocalised");
        assert_eq!(at, 10, "{verdicts:?}");
        let Verdict::Relocalised { distance_m } = verdicts[at] else { unreachable!() };
        assert!((distance_m - 497.1).abs() < 1.0, "{distance_m}");
        assert_eq!(verdicts[at + 1..], [Verdict::Accepted, Verdict::Accepted]);
        assert_eq!(gate.history().count(), 13);
    }
}
