//! The publishers of one camera: frames (with their wake-up event), base poses, wheel
//! contacts and, for the synthetic world, ground truth.

use iceoryx2::port::publisher::Publisher;
use terraspec_ipc::contact::ContactSample;
use terraspec_ipc::frame::{FrameHeader, PixelFormat, Pose, PoseStamped};
use terraspec_ipc::ports::{FrameWriter, Truth, Writer};
use terraspec_ipc::services::ServiceNames;
use terraspec_ipc::transport::{Ipc, IpcNode};
use terraspec_ipc::truth::{TruthCell, TruthHeader};

/// Publishers of one camera: frames (+ event), poses, wheel contacts, optionally truth.
pub(crate) struct CameraPorts {
    pub(crate) frames: FrameWriter,
    poses: Writer<PoseStamped>,
    contacts: Writer<ContactSample>,
    pub(crate) truth: Truth<Publisher<Ipc, [TruthCell], TruthHeader>>,
}

impl CameraPorts {
    pub(crate) fn open(
        node: &IpcNode,
        names: &ServiceNames,
        camera: &str,
        frame_bytes: usize,
        truth_cells: usize,
    ) -> anyhow::Result<Self> {
        let frames = FrameWriter::open(node, names, camera, frame_bytes)?;
        let poses = Writer::open(node, names)?;
        let contacts = Writer::open(node, names)?;
        let truth = Truth::writer(node, names, truth_cells)?;
        Ok(CameraPorts { frames, poses, contacts, truth })
    }

    pub(crate) fn send_pose(&self, stamp_ns: u64, pose: Pose) -> anyhow::Result<()> {
        let msg = PoseStamped { version: terraspec_ipc::IPC_VERSION, sequence: 0, stamp_ns, pose };
        self.poses.send(msg).map_err(|e| anyhow::anyhow!("pose not sent: {e:?}"))?;
        Ok(())
    }

    pub(crate) fn send_contacts(&self, samples: &[ContactSample]) -> anyhow::Result<()> {
        for sample in samples {
            self.contacts.send(*sample).map_err(|e| anyhow::anyhow!("contact not sent: {e:?}"))?;
        }
        Ok(())
    }
}

/// The header of an RGB8 frame of `w × h`, without camera metadata.
pub(crate) fn rgb_header(sequence: u64, stamp_ns: u64, w: usize, h: usize) -> FrameHeader {
    FrameHeader {
        version: terraspec_ipc::IPC_VERSION,
        pixel_format: PixelFormat::Rgb8 as u32,
        sequence,
        stamp_ns,
        width: w as u32,
        height: h as u32,
        stride: (w * 3) as u32,
        ..FrameHeader::default()
    }
}
