//! A small transform buffer, as tf2 keeps one: each frame's parent and its recent
//! transforms (`/tf`), or its one fixed transform (`/tf_static`); a lookup chains a frame up
//! to the map frame at a time, interpolating each moving link between the two transforms
//! that bracket it (linear in position, spherical in rotation).

use std::collections::{HashMap, VecDeque};

use terraspec_core::geometry::Rigid;
use terraspec_ipc::frame::Pose;

/// Transforms kept per moving frame.
const HISTORY: usize = 128;
/// Longest chain followed (a loop in the tree ends here).
const MAX_DEPTH: usize = 16;
/// Frames kept at most (a flood of frame names is refused past it).
const MAX_FRAMES: usize = 256;

/// One frame's link to its parent.
#[derive(Debug, Clone)]
struct Link {
    parent: String,
    /// Oldest first; one entry, stamp ignored, for a static link.
    history: VecDeque<(u64, Pose)>,
    fixed: bool,
}

/// Why a lookup failed.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum LookupError {
    /// A frame on the way has no parent and is not the target.
    #[error("no transform from {0:?} toward the map frame")]
    Unconnected(String),
    /// A moving link has no transform within the tolerance of the time asked.
    #[error("no transform of {frame:?} near the time asked ({off_ms} ms away)")]
    OutOfRange {
        /// The frame.
        frame: String,
        /// How far the nearest transform is (ms).
        off_ms: u64,
    },
    /// The chain is longer than [`MAX_DEPTH`] (a loop).
    #[error("the frame chain loops or is deeper than 16")]
    TooDeep,
}

/// The buffer.
#[derive(Debug, Clone, Default)]
pub struct TfBuffer {
    links: HashMap<String, Link>,
}

impl TfBuffer {
    /// Adds `child`'s transform in `parent` at `stamp_ns` (`fixed`: from `/tf_static`).
    /// Returns false, keeping nothing, for a transform that is not finite, a frame that would
    /// re-parent a fixed link, or a new frame past the buffer's limit.
    pub fn insert(&mut self, parent: &str, child: &str, stamp_ns: u64, pose: Pose, fixed: bool) -> bool {
        if !pose.is_valid() || parent == child {
            return false;
        }
        let pose = normalised(pose);
        if !self.links.contains_key(child) && self.links.len() >= MAX_FRAMES {
            return false;
        }
        let link = self.links.entry(child.to_string()).or_insert_with(|| Link {
            parent: parent.to_string(),
            history: VecDeque::new(),
            fixed,
        });
        if link.fixed && !fixed {
            return false;
        }
        if link.parent != parent || fixed {
            link.parent = parent.to_string();
            link.history.clear();
            link.fixed = fixed;
        }
        if let Some(&(newest, _)) = link.history.back() {
            if stamp_ns < newest {
                return false; // tf2 also refuses transforms older than what it holds
            }
        }
        if link.history.len() == HISTORY {
            link.history.pop_front();
        }
        link.history.push_back((stamp_ns, pose));
        true
    }

    /// The pose of `frame` in `target` at `stamp_ns`, each moving link taken within
    /// `tolerance_ns` of it (interpolated inside its history, held up to the tolerance past
    /// either end).
    pub fn lookup(&self, target: &str, frame: &str, stamp_ns: u64, tolerance_ns: u64) -> Result<Pose, LookupError> {
        let mut pose = Pose::IDENTITY;
        let mut current = frame;
        for _ in 0..MAX_DEPTH {
            if current == target {
                return Ok(pose);
            }
            let link = self.links.get(current).ok_or_else(|| LookupError::Unconnected(current.to_string()))?;
            let step = if link.fixed {
                link.history[0].1
            } else {
                at(&link.history, stamp_ns, tolerance_ns)
                    .map_err(|off_ms| LookupError::OutOfRange { frame: current.to_string(), off_ms })?
            };
            pose = compose(&step, &pose);
            current = &link.parent;
        }
        Err(LookupError::TooDeep)
    }
}

/// The history's pose at `t`, or how far (ms) its nearest end is.
fn at(history: &VecDeque<(u64, Pose)>, t: u64, tolerance_ns: u64) -> Result<Pose, u64> {
    let (Some(&(first, p0)), Some(&(last, p1))) = (history.front(), history.back()) else { return Err(u64::MAX) };
    if t <= first {
        return if first - t <= tolerance_ns { Ok(p0) } else { Err((first - t) / 1_000_000) };
    }
    if t >= last {
        return if t - last <= tolerance_ns { Ok(p1) } else { Err((t - last) / 1_000_000) };
    }
    let after = history.partition_point(|(s, _)| *s < t);
    let (t0, a) = history[after - 1];
    let (t1, b) = history[after];
    let f = if t1 == t0 { 0.0 } else { (t - t0) as f64 / (t1 - t0) as f64 };
    Ok(interpolate(&a, &b, f))
}

fn normalised(p: Pose) -> Pose {
    let n = (p.qx * p.qx + p.qy * p.qy + p.qz * p.qz + p.qw * p.qw).sqrt();
    Pose { qx: p.qx / n, qy: p.qy / n, qz: p.qz / n, qw: p.qw / n, ..p }
}

/// `parent ∘ child`: a pose given in `child`'s frame, expressed in `parent`'s parent.
fn compose(parent: &Pose, child: &Pose) -> Pose {
    Rigid::from_pose(parent).compose(&Rigid::from_pose(child)).to_pose()
}

fn interpolate(a: &Pose, b: &Pose, f: f64) -> Pose {
    let lerp = |x: f64, y: f64| x + (y - x) * f;
    let qa = [a.qx, a.qy, a.qz, a.qw];
    let mut qb = [b.qx, b.qy, b.qz, b.qw];
    let mut dot: f64 = qa.iter().zip(&qb).map(|(x, y)| x * y).sum();
    if dot < 0.0 {
        qb = qb.map(|v| -v);
        dot = -dot;
    }
    let (wa, wb) = if dot > 0.9995 {
        (1.0 - f, f)
    } else {
        let theta = dot.acos();
        ((theta * (1.0 - f)).sin() / theta.sin(), (theta * f).sin() / theta.sin())
    };
    let q: Vec<f64> = qa.iter().zip(&qb).map(|(x, y)| wa * x + wb * y).collect();
    normalised(Pose { x: lerp(a.x, b.x), y: lerp(a.y, b.y), z: lerp(a.z, b.z), qx: q[0], qy: q[1], qz: q[2], qw: q[3] })
}

#[cfg(test)]
mod tests {
    use super::*;

    const MS: u64 = 1_000_000;

    fn close(a: &Pose, b: &Pose) -> bool {
        let d = [a.x - b.x, a.y - b.y, a.z - b.z];
        let dq = (a.qx * b.qx + a.qy * b.qy + a.qz * b.qz + a.qw * b.qw).abs();
        d.iter().all(|v| v.abs() < 1e-9) && (1.0 - dq).abs() < 1e-9
    }

    #[test]
    fn a_chain_composes_static_and_moving_links_at_the_time_asked() {
        let mut tf = TfBuffer::default();
        // base moves along x at 1 m/s, heading +y (yaw 90°); the camera sits 1 m ahead.
        for i in 0..=10u64 {
            assert!(tf.insert(
                "map",
                "base",
                i * 100 * MS,
                Pose::planar(i as f64 * 0.1, 0.0, std::f64::consts::FRAC_PI_2),
                false
            ));
        }
        assert!(tf.insert("base", "camera", 0, Pose::planar(1.0, 0.0, 0.0), true));
        let at = tf.lookup("map", "camera", 250 * MS, 50 * MS).unwrap();
        assert!(close(&at, &Pose::planar(0.25, 1.0, std::f64::consts::FRAC_PI_2)), "{at:?}");
        // Held up to the tolerance past the newest transform, refused beyond it.
        assert!(tf.lookup("map", "camera", 1040 * MS, 50 * MS).is_ok());
        assert_eq!(
            tf.lookup("map", "camera", 1100 * MS, 50 * MS),
            Err(LookupError::OutOfRange { frame: "base".into(), off_ms: 100 })
        );
        assert_eq!(tf.lookup("map", "wheel", 0, 0), Err(LookupError::Unconnected("wheel".into())));
    }

    #[test]
    fn rotation_is_interpolated_on_the_sphere() {
        let mut tf = TfBuffer::default();
        tf.insert("map", "base", 0, Pose::planar(0.0, 0.0, 0.0), false);
        tf.insert("map", "base", 10, Pose::planar(0.0, 0.0, 1.0), false);
        let half = tf.lookup("map", "base", 5, 0).unwrap();
        assert!((half.yaw() - 0.5).abs() < 1e-9, "{}", half.yaw());
    }

    #[test]
    fn loops_floods_bad_values_and_reparenting_a_static_frame_are_refused() {
        let mut tf = TfBuffer::default();
        tf.insert("a", "b", 0, Pose::planar(0.0, 0.0, 0.0), true);
        tf.insert("b", "a", 0, Pose::planar(0.0, 0.0, 0.0), true);
        assert_eq!(tf.lookup("map", "a", 0, 0), Err(LookupError::TooDeep));
        assert!(!tf.insert("c", "b", 0, Pose::planar(0.0, 0.0, 0.0), false), "b is static");
        assert!(!tf.insert("map", "x", 0, Pose { qw: f64::NAN, ..Pose::planar(0.0, 0.0, 0.0) }, false));
        assert!(!tf.insert("map", "map", 0, Pose::planar(0.0, 0.0, 0.0), false));
        for i in 0..2 * MAX_FRAMES {
            tf.insert("map", &format!("f{i}"), 0, Pose::planar(0.0, 0.0, 0.0), false);
        }
        assert_eq!(tf.links.len(), MAX_FRAMES);
        tf.insert("map", "late", 10, Pose::planar(0.0, 0.0, 0.0), false);
        assert!(tf.lookup("map", "late", 10, 0).is_err(), "past the limit, nothing was kept");
    }
}
