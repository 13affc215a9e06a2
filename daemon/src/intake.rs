//! Frame and pose intake: takes the newest camera frame, validates its header before any
//! pixel is read, and resolves the camera pose at the frame's stamp.
//!
//! The frame stays in shared memory: the returned [`Frame`] borrows the sample, and
//! patches are warped from it in place.

use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::sample::Sample;
use terraspec_ipc::frame::{FrameGeometry, FrameHeader, FrameLimits, FrameRejection, Pose, PoseStamped};
use terraspec_ipc::services::ServiceNames;
use terraspec_ipc::transport::{self, EventListener, Ipc, IpcNode, OpenError};

use crate::geometry::Rigid;
use crate::pose_buffer::PoseBuffer;

/// Counters of what intake saw; `received = taken + dropped + rejected`.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct IntakeCounters {
    /// Frames taken from the service.
    pub received: u64,
    /// Frames skipped because a newer one was waiting.
    pub dropped: u64,
    /// Frames rejected, by reason.
    pub rejected: [u64; FrameRejection::COUNT],
    /// Frames overwritten in shared memory before they were read (sequence gaps).
    pub overwritten: u64,
}

/// A validated frame, still in shared memory, with the camera pose at its stamp.
pub struct Frame {
    sample: Sample<Ipc, [u8], FrameHeader>,
    /// Its validated geometry.
    pub geometry: FrameGeometry,
    /// Camera (optical frame) in the map frame.
    pub camera_in_map: Rigid,
    /// Robot base in the map frame.
    pub base_in_map: Rigid,
}

impl Frame {
    /// The pixels, in place.
    pub fn pixels(&self) -> &[u8] {
        self.sample.payload()
    }

    /// The header.
    pub fn header(&self) -> &FrameHeader {
        self.sample.user_header()
    }
}

/// Frame and pose subscriptions.
pub struct Intake {
    frames: Subscriber<Ipc, [u8], FrameHeader>,
    poses: Subscriber<Ipc, PoseStamped, ()>,
    listener: EventListener,
    pose_buffer: PoseBuffer,
    limits: FrameLimits,
    mount: Rigid,
    last_sequence: Option<u64>,
    last_stamp: u64,
    /// What intake has seen.
    pub counters: IntakeCounters,
    _services: (transport::FrameService, transport::PoseService, transport::EventService),
}

impl Intake {
    /// Subscribes to camera `camera`'s frames and the pose service.
    pub fn open(
        node: &IpcNode,
        names: &ServiceNames,
        camera: &str,
        limits: FrameLimits,
        mount: Rigid,
        pose_max_gap_ns: u64,
    ) -> Result<Intake, OpenError> {
        let frame_service = transport::frames(node, &names.frames(camera))?;
        let pose_service = transport::poses(node, &names.pose())?;
        let events = transport::events(node, &names.frames(camera))?;
        let frames =
            frame_service.subscriber_builder().create().map_err(|e| OpenError::new(&names.frames(camera), e))?;
        let poses = pose_service.subscriber_builder().create().map_err(|e| OpenError::new(&names.pose(), e))?;
        let listener = events.listener_builder().create().map_err(|e| OpenError::new(&names.frames(camera), e))?;
        Ok(Intake {
            frames,
            poses,
            listener,
            pose_buffer: PoseBuffer::new(pose_max_gap_ns),
            limits,
            mount,
            last_sequence: None,
            last_stamp: 0,
            counters: IntakeCounters::default(),
            _services: (frame_service, pose_service, events),
        })
    }

    /// Waits up to `timeout` for a camera to announce a frame (returns early on one).
    pub fn wait(&self, timeout: std::time::Duration) {
        let _ = self.listener.timed_wait(|_| {}, timeout);
    }

    /// Moves every waiting pose into the buffer.
    pub fn drain_poses(&mut self) {
        while let Ok(Some(p)) = self.poses.receive() {
            self.pose_buffer.push(p.stamp_ns, p.pose);
        }
    }

    /// The newest pose received.
    pub fn latest_pose(&self) -> Option<(u64, Pose)> {
        self.pose_buffer.latest()
    }

    /// Takes every waiting frame and returns the newest valid one; older ones are counted
    /// as dropped, invalid ones as rejected with `on_reject` told why.
    pub fn newest_frame(&mut self, mut on_reject: impl FnMut(FrameRejection, &FrameHeader)) -> Option<Frame> {
        self.drain_poses();
        let mut newest: Option<Frame> = None;
        while let Ok(Some(sample)) = self.frames.receive() {
            self.counters.received += 1;
            self.count_gap(sample.user_header().sequence);
            match self.accept(sample) {
                Ok(frame) => {
                    if newest.replace(frame).is_some() {
                        self.counters.dropped += 1;
                    }
                }
                Err((reason, header)) => {
                    self.counters.rejected[reason as usize] += 1;
                    on_reject(reason, &header);
                }
            }
        }
        if let Some(f) = &newest {
            self.last_stamp = f.header().stamp_ns;
        }
        newest
    }

    fn count_gap(&mut self, sequence: u64) {
        if let Some(last) = self.last_sequence {
            if sequence > last + 1 {
                self.counters.overwritten += sequence - last - 1;
            }
        }
        // A smaller sequence is a restarted camera: start counting afresh.
        self.last_sequence = Some(sequence);
    }

    fn accept(&self, sample: Sample<Ipc, [u8], FrameHeader>) -> Result<Frame, (FrameRejection, FrameHeader)> {
        let header = *sample.user_header();
        let geometry = header.validate(sample.payload().len(), &self.limits).map_err(|r| (r, header))?;
        if header.stamp_ns < self.last_stamp {
            return Err((FrameRejection::Stamp, header));
        }
        let (camera_in_map, base_in_map) = if header.camera_pose_valid != 0 {
            let cam = Rigid::from_pose(&header.camera_pose);
            (cam, cam.compose(&self.mount.inverse()))
        } else {
            let base = Rigid::from_pose(&self.pose_buffer.at(header.stamp_ns).ok_or((FrameRejection::NoPose, header))?);
            (base.compose(&self.mount), base)
        };
        Ok(Frame { sample, geometry, camera_in_map, base_in_map })
    }
}
