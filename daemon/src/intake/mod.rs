//! Frame and pose intake: takes the newest camera frame, validates its header before any
//! pixel is read, and resolves the camera pose at the frame's stamp.
//!
//! Nothing another process wrote is trusted or read twice. A frame's header is copied and
//! judged once, and its payload length is taken once; the returned [`Frame`] keeps both, so
//! a publisher that rewrites its chunk after sending cannot change the stamp or shrink the
//! slice under the warp. Stamps may not lead the host clock by more than a configured
//! margin, poses must lie within configured bounds and move plausibly ([`motion_gate`]),
//! and a run of rejections that only a reset can end (a camera or localiser restarted on an
//! earlier clock, told from a flood of stale poses by [`new_clock`]) resets intake. Every
//! reset and relocalisation warning is rate-limited per kind.
//! Wheel contact samples have an intake of their own ([`contact`], slip samples converted by
//! [`slip`]).

pub mod contact;
pub mod motion_gate;
pub mod new_clock;
pub mod pose_buffer;
pub mod remote;
pub mod sequence_gaps;
pub mod slip;

use std::time::Duration;

use terraspec_ipc::frame::{FrameGeometry, FrameHeader, FrameRejection, Pose, PoseRejection, PoseStamped};
use terraspec_ipc::ports::{FrameReader, FrameSample, Reader};
use terraspec_ipc::services::ServiceNames;
use terraspec_ipc::stats::{MAX_FRAME_REJECTIONS, MAX_POSE_REJECTIONS};
use terraspec_ipc::transport::{IpcNode, OpenError};

use terraspec_core::config::sections::IntakeLimits;
use terraspec_core::geometry::Rigid;
use crate::intake::motion_gate::{Implausible, MotionGate, Verdict};
use crate::intake::new_clock::NewClock;
use crate::intake::pose_buffer::{PoseBuffer, PoseLookup};
use crate::intake::sequence_gaps::SequenceGaps;
use crate::ops::throttle::Throttle;

/// A camera whose sequence falls back to at most this value has restarted: a fresh
/// camera counts from 0 or 1, and a few frames may be lost while it starts.
const RESTART_SEQUENCE_MAX: u64 = 16;

/// Counters of what intake saw; `received = taken + dropped + rejected`.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct IntakeCounters {
    /// Frames taken from the service.
    pub received: u64,
    /// Frames skipped because a newer one was waiting.
    pub dropped: u64,
    /// Frames rejected, by reason.
    pub rejected: [u64; MAX_FRAME_REJECTIONS],
    /// Frames overwritten in shared memory before they were read (sequence gaps).
    pub overwritten: u64,
    /// Pose messages taken.
    pub poses_received: u64,
    /// Poses rejected, by reason.
    pub pose_rejected: [u64; MAX_POSE_REJECTIONS],
    /// Resets of the stamp order and pose buffer.
    pub resets: u64,
    /// Receive calls that failed.
    pub receive_errors: u64,
    /// Cycles that stopped at a receive cap.
    pub receive_capped: u64,
}

/// A validated frame, still in shared memory, with the camera pose at its stamp.
pub struct Frame {
    /// Keeps the chunk borrowed (and mapped) while the frame lives.
    _sample: FrameSample,
    header: FrameHeader,
    pixels: *const u8,
    len: usize,
    /// Its validated geometry.
    pub geometry: FrameGeometry,
    /// Camera (optical frame) in the map frame.
    pub camera_in_map: Rigid,
    /// Robot base in the map frame.
    pub base_in_map: Rigid,
    /// True for the first frame after an intake reset: the map's clock follows it even if
    /// it is older than the map's newest stamp.
    pub after_reset: bool,
}

impl Frame {
    /// The pixels, in place: exactly the length validated, whatever the publisher writes
    /// into its chunk header afterwards.
    pub fn pixels(&self) -> &[u8] {
        // SAFETY: `pixels` and `len` are the payload slice iceoryx2 handed out when the frame
        // was accepted. The chunk stays mapped and borrowed while `self._sample` lives, and
        // its memory does not move or shrink (a publisher can rewrite the chunk's header and
        // bytes, not unmap it), so the range is readable for `&self`'s lifetime. Reading it
        // again through `Sample::payload` would take a length the publisher may have changed.
        unsafe { std::slice::from_raw_parts(self.pixels, self.len) }
    }

    /// The header as validated.
    pub fn header(&self) -> &FrameHeader {
        &self.header
    }
}

/// A frame held back for a bracketing pose.
struct Pending {
    frame: Frame,
    since_ns: u64,
}

/// Frame and pose subscriptions.
pub struct Intake {
    frames: FrameReader,
    poses: Reader<PoseStamped>,
    pose_buffer: PoseBuffer,
    limits: IntakeLimits,
    mount: Rigid,
    last_sequence: Option<u64>,
    last_stamp: u64,
    order_rejects: u32,
    /// Judges base poses' motion.
    pose_gate: MotionGate,
    /// Base poses lost before they were read, per writer.
    pose_gaps: SequenceGaps,
    /// Judges frames' own camera poses' motion.
    camera_gate: MotionGate,
    /// Tells a localiser on a new clock from stale poses.
    new_clock: NewClock,
    reset_pending: bool,
    pending: Option<Pending>,
    warnings: Warnings,
    /// What intake has seen.
    pub counters: IntakeCounters,
}

/// The rate limits of intake's warnings, one per kind.
struct Warnings {
    reset: Throttle,
    pose_clock: Throttle,
    relocalised: Throttle,
    implausible: Throttle,
}

impl Intake {
    /// Subscribes to camera `camera`'s frames and the pose service.
    pub fn open(
        node: &IpcNode,
        names: &ServiceNames,
        camera: &str,
        limits: IntakeLimits,
        mount: Rigid,
    ) -> Result<Intake, OpenError> {
        let frames = FrameReader::open(node, names, camera)?;
        let poses = Reader::open(node, names)?;
        Ok(Intake {
            frames,
            poses,
            pose_buffer: PoseBuffer::new(limits.pose_max_gap_ns, limits.pose_max_lead_ns),
            limits,
            mount,
            last_sequence: None,
            last_stamp: 0,
            order_rejects: 0,
            pose_gate: MotionGate::new(limits.motion),
            pose_gaps: SequenceGaps::default(),
            camera_gate: MotionGate::new(limits.motion),
            new_clock: NewClock::new(limits.reset_after_rejects, limits.motion.window_ns),
            reset_pending: false,
            pending: None,
            warnings: Warnings {
                reset: Throttle::new(limits.log_interval),
                pose_clock: Throttle::new(limits.log_interval),
                relocalised: Throttle::new(limits.log_interval),
                implausible: Throttle::new(limits.log_interval),
            },
            counters: IntakeCounters::default(),
        })
    }

    /// Waits up to `timeout` for a camera to announce a frame (returns early on one).
    pub fn wait(&mut self, timeout: Duration) {
        if let Err(e) = self.frames.wait(timeout) {
            self.counters.receive_errors += 1;
            tracing::debug!(error = ?e, "waiting for a frame event failed");
            std::thread::sleep(timeout);
        }
    }

    /// Moves waiting poses into the buffer (at most the per-cycle cap); `now_ns` is the
    /// host clock.
    pub fn drain_poses(&mut self, now_ns: u64) {
        for _ in 0..self.limits.max_poses_per_cycle {
            match self.poses.receive_from() {
                Ok(Some((message, writer))) => {
                    self.counters.poses_received += 1;
                    let lost = self.pose_gaps.lost(writer, message.sequence);
                    self.counters.pose_rejected[PoseRejection::Overwritten as usize] += lost;
                    if let Err(reason) = self.take_pose(&message, now_ns) {
                        self.counters.pose_rejected[reason as usize] += 1;
                    }
                }
                Ok(None) => return,
                Err(e) => {
                    self.counters.receive_errors += 1;
                    tracing::debug!(error = ?e, "pose receive failed");
                    return;
                }
            }
        }
        self.counters.receive_capped += 1;
    }

    fn take_pose(&mut self, message: &PoseStamped, now_ns: u64) -> Result<(), PoseRejection> {
        message.validate(self.limits.frame.max_pose_abs_m)?;
        if message.stamp_ns > now_ns.saturating_add(self.limits.max_stamp_lead_ns) {
            return Err(PoseRejection::FutureStamp);
        }
        let (stamp, pose) = (message.stamp_ns, message.pose);
        if let Some((newest, _)) = self.pose_buffer.newest().filter(|(newest, _)| stamp <= *newest) {
            if !self.new_clock.refused(stamp, now_ns) {
                let stale = newest - stamp > self.limits.pose_max_gap_ns;
                return Err(if stale { PoseRejection::Stale } else { PoseRejection::Stamp });
            }
            if let Some(held) = self.warnings.pose_clock.due(now_ns) {
                tracing::warn!(
                    stamp_ns = stamp,
                    newest_ns = newest,
                    earlier_resets = held,
                    "poses run on an earlier clock (localiser restarted?): pose buffer reset"
                );
            }
            self.counters.resets += 1;
            self.pose_buffer.clear();
            self.pose_gate.clear();
        }
        match self.pose_gate.judge(stamp, &pose) {
            Verdict::Accepted => {}
            Verdict::Relocalised { distance_m } => {
                self.relocalised("base pose", distance_m, now_ns);
                self.pose_buffer.clear();
                for (t, p) in self.pose_gate.history() {
                    self.pose_buffer.push(*t, *p);
                }
                self.new_clock.accepted();
                return Ok(());
            }
            Verdict::Rejected(why) => {
                self.warn_implausible("base pose", why, now_ns);
                return Err(match why {
                    Implausible::Speed => PoseRejection::Speed,
                    Implausible::Acceleration => PoseRejection::Acceleration,
                    Implausible::AngularRate => PoseRejection::AngularRate,
                });
            }
        }
        self.new_clock.accepted();
        self.pose_buffer.push(stamp, pose);
        Ok(())
    }

    fn relocalised(&mut self, what: &'static str, distance_m: f64, now_ns: u64) {
        self.counters.resets += 1;
        if let Some(held) = self.warnings.relocalised.due(now_ns) {
            tracing::warn!(what, distance_m, earlier = held, "relocalised: a jump in the poses persisted and is accepted");
        }
    }

    fn warn_implausible(&mut self, what: &'static str, why: Implausible, now_ns: u64) {
        if let Some(held) = self.warnings.implausible.due(now_ns) {
            tracing::warn!(what, reason = ?why, held_back = held, "implausible motion rejected (counted in the stats)");
        }
    }

    /// The newest pose received.
    #[cfg(any(test, feature = "internals"))]
    pub fn latest_pose(&self) -> Option<(u64, Pose)> {
        self.pose_buffer.newest()
    }

    /// Takes waiting frames (at most the per-cycle cap) and returns the newest valid one
    /// whose pose is known; older ones are counted as dropped, invalid ones as rejected with
    /// `on_reject` told why. A frame a little newer than the newest pose waits for a
    /// bracketing pose across calls. `now_ns` is the host clock.
    pub fn newest_frame(
        &mut self,
        now_ns: u64,
        mut on_reject: impl FnMut(FrameRejection, &FrameHeader),
    ) -> Option<Frame> {
        self.drain_poses(now_ns);
        let mut newest: Option<Frame> = None;
        if let Some(pending) = self.pending.take() {
            match self.resolve(pending.frame, now_ns) {
                Resolved::Ready(frame) => newest = Some(frame),
                Resolved::Wait(frame, _) if now_ns.saturating_sub(pending.since_ns) <= self.limits.pose_wait_ns => {
                    self.pending = Some(Pending { frame, since_ns: pending.since_ns });
                }
                Resolved::Wait(frame, lead_ns) => {
                    // Still no bracketing pose: a short lead is a slow localiser, a long one
                    // (or none at all) means the poses stopped.
                    let reason = if lead_ns <= self.limits.pose_max_gap_ns {
                        FrameRejection::PoseLead
                    } else {
                        FrameRejection::NoPose
                    };
                    self.reject(reason, frame.header, now_ns, &mut on_reject);
                }
                Resolved::Missing(frame) => self.reject(FrameRejection::NoPose, frame.header, now_ns, &mut on_reject),
                Resolved::Implausible(frame) => self.reject(FrameRejection::Motion, frame.header, now_ns, &mut on_reject),
            }
        }
        let mut taken = 0;
        loop {
            if taken == self.limits.max_frames_per_cycle {
                self.counters.receive_capped += 1;
                break;
            }
            let sample = match self.frames.receive() {
                Ok(Some(sample)) => sample,
                Ok(None) => break,
                Err(e) => {
                    self.counters.receive_errors += 1;
                    tracing::debug!(error = ?e, "frame receive failed");
                    break;
                }
            };
            taken += 1;
            self.counters.received += 1;
            let header = *sample.user_header();
            let frame = match self.accept(sample, header, now_ns) {
                Ok(frame) => frame,
                Err(reason) => {
                    self.reject(reason, header, now_ns, &mut on_reject);
                    continue;
                }
            };
            match self.resolve(frame, now_ns) {
                Resolved::Ready(frame) => {
                    if newest.replace(frame).is_some() {
                        self.counters.dropped += 1;
                    }
                    if self.pending.take().is_some() {
                        self.counters.dropped += 1;
                    }
                }
                Resolved::Wait(frame, _) => {
                    if self.pending.replace(Pending { frame, since_ns: now_ns }).is_some() {
                        self.counters.dropped += 1;
                    }
                }
                Resolved::Missing(frame) => self.reject(FrameRejection::NoPose, frame.header, now_ns, &mut on_reject),
                Resolved::Implausible(frame) => self.reject(FrameRejection::Motion, frame.header, now_ns, &mut on_reject),
            }
        }
        if let Some(f) = &newest {
            self.last_stamp = f.header.stamp_ns;
            self.order_rejects = 0;
        }
        newest
    }

    fn reject(
        &mut self,
        reason: FrameRejection,
        header: FrameHeader,
        now_ns: u64,
        on_reject: &mut impl FnMut(FrameRejection, &FrameHeader),
    ) {
        self.counters.rejected[reason as usize] += 1;
        on_reject(reason, &header);
        // Only a reset ends these: a camera on an earlier clock, or poses that stopped.
        if matches!(reason, FrameRejection::Stamp | FrameRejection::NoPose | FrameRejection::PoseLead) {
            self.order_rejects += 1;
            if self.order_rejects >= self.limits.reset_after_rejects {
                let why = format!("{} consecutive '{}' rejections", self.order_rejects, reason.name());
                self.reset(&why, header.stamp_ns, now_ns);
            }
        }
    }

    /// Forgets the newest stamp, the camera sequence, and the poses newer than `stamp_ns`
    /// (the stamp of the frame that shows the clock went back): they belong to the old clock.
    fn reset(&mut self, why: &str, stamp_ns: u64, now_ns: u64) {
        if let Some(held) = self.warnings.reset.due(now_ns) {
            tracing::warn!(
                reason = %why,
                last_stamp_ns = self.last_stamp,
                earlier_resets = held,
                "intake reset: stamp order and pose buffer forgotten"
            );
        }
        self.counters.resets += 1;
        self.last_stamp = 0;
        self.last_sequence = None;
        self.order_rejects = 0;
        self.pose_buffer.forget_after(stamp_ns.saturating_add(self.limits.pose_max_gap_ns));
        // The motion gates start over with the clock: what they held may lie in its future.
        self.pose_gate.clear();
        self.camera_gate.clear();
        self.reset_pending = true;
    }

    fn count_gap(&mut self, sequence: u64, stamp_ns: u64, now_ns: u64) {
        if let Some(last) = self.last_sequence {
            if sequence <= last && sequence <= RESTART_SEQUENCE_MAX {
                self.reset(&format!("camera restarted (sequence {last} -> {sequence})"), stamp_ns, now_ns);
            } else if let Some(gap) = sequence.checked_sub(last).and_then(|d| d.checked_sub(1)) {
                self.counters.overwritten = self.counters.overwritten.saturating_add(gap);
            }
        }
        self.last_sequence = Some(sequence);
    }

    /// Judges the header copy and the stamp; the pose comes next. A camera restart (its
    /// sequence falling back) is judged on a header that passed its checks only, so a
    /// rejected frame (another version, a lying size) never resets intake.
    fn accept(
        &mut self,
        sample: FrameSample,
        header: FrameHeader,
        now_ns: u64,
    ) -> Result<Frame, FrameRejection> {
        let payload = sample.payload();
        let (pixels, len) = (payload.as_ptr(), payload.len());
        let geometry = header.validate(len, &self.limits.frame)?;
        if header.stamp_ns > now_ns.saturating_add(self.limits.max_stamp_lead_ns) {
            return Err(FrameRejection::FutureStamp);
        }
        self.count_gap(header.sequence, header.stamp_ns, now_ns);
        if header.stamp_ns < self.last_stamp {
            return Err(FrameRejection::Stamp);
        }
        let identity = Rigid::from_pose(&Pose::IDENTITY);
        Ok(Frame {
            _sample: sample,
            header,
            pixels,
            len,
            geometry,
            camera_in_map: identity,
            base_in_map: identity,
            after_reset: false,
        })
    }

    /// Finds the frame's camera and base pose; a frame's own camera pose must move
    /// plausibly.
    fn resolve(&mut self, mut frame: Frame, now_ns: u64) -> Resolved {
        let header = frame.header;
        let (camera, base) = if header.camera_pose_valid != 0 {
            if let Some((t, base)) = self.pose_buffer.newest().filter(|_| self.camera_gate.is_empty()) {
                // No camera pose judged yet: the base poses say where the camera is.
                let camera = Rigid::from_pose(&base).compose(&self.mount).to_pose();
                self.camera_gate.seed(t.min(header.stamp_ns), camera);
            }
            match self.camera_gate.judge(header.stamp_ns, &header.camera_pose) {
                Verdict::Accepted => {}
                Verdict::Relocalised { distance_m } => self.relocalised("camera pose", distance_m, now_ns),
                Verdict::Rejected(why) => {
                    self.warn_implausible("camera pose", why, now_ns);
                    return Resolved::Implausible(frame);
                }
            }
            let cam = Rigid::from_pose(&header.camera_pose);
            (cam, cam.compose(&self.mount.inverse()))
        } else {
            match self.pose_buffer.lookup(header.stamp_ns) {
                PoseLookup::Found(pose) => {
                    let base = Rigid::from_pose(&pose);
                    (base.compose(&self.mount), base)
                }
                PoseLookup::Ahead { lead_ns } => return Resolved::Wait(frame, lead_ns),
                PoseLookup::Missing => return Resolved::Missing(frame),
            }
        };
        frame.camera_in_map = camera;
        frame.base_in_map = base;
        frame.after_reset = std::mem::take(&mut self.reset_pending);
        Resolved::Ready(frame)
    }
}

/// Where a frame's pose stands.
enum Resolved {
    /// The pose is known.
    Ready(Frame),
    /// Past the newest pose by the given lead (ns): wait for one.
    Wait(Frame, u64),
    /// Among the poses known, but none close enough.
    Missing(Frame),
    /// Its own camera pose moved implausibly.
    Implausible(Frame),
}
