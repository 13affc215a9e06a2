//! A test camera and a test planner over the real IPC contract.

use std::cell::RefCell;
use std::time::Duration;

use iceoryx2::port::subscriber::Subscriber;
use terraspec_ipc::feed::MapFeed;
use terraspec_ipc::frame::{CameraMetadata, FrameHeader, PixelFormat, Pose, PoseStamped};
use terraspec_ipc::map::{Cell, MapHeader, SpectraHeader};
use terraspec_ipc::ports::{FrameSendError, FrameWriter, Query, QueryClientPort, Reader, Writer};
use terraspec_ipc::query::{QueryRequest, QueryResponse};
use terraspec_ipc::services::ServiceNames;
use terraspec_ipc::stats::StatsSample;
use terraspec_ipc::transport::{self, Ipc, IpcNode};

/// Test frames are this size: small enough to be quick, big enough to see many cells.
pub const WIDTH: u32 = 640;
/// See [`WIDTH`].
pub const HEIGHT: u32 = 480;

/// Publishes frames and poses like a camera driver.
pub struct TestCamera {
    frames: FrameWriter,
    poses: Writer<PoseStamped>,
    sequence: u64,
    _node: IpcNode,
}

impl TestCamera {
    /// Opens camera `front` under `prefix`.
    pub fn open(prefix: &str) -> TestCamera {
        let names = ServiceNames::new(prefix);
        let node = transport::create_node("test-camera").expect("node");
        let frames = FrameWriter::open(&node, &names, "front", (WIDTH * HEIGHT * 4) as usize).expect("frames");
        let poses = Writer::open(&node, &names).expect("pose publisher");
        TestCamera { frames, poses, sequence: 0, _node: node }
    }

    /// A valid RGB8 header for the next frame at `stamp_ns`.
    pub fn header(&mut self, stamp_ns: u64) -> FrameHeader {
        self.sequence += 1;
        FrameHeader {
            version: terraspec_ipc::IPC_VERSION,
            pixel_format: PixelFormat::Rgb8 as u32,
            sequence: self.sequence,
            stamp_ns,
            width: WIDTH,
            height: HEIGHT,
            stride: WIDTH * 3,
            camera_pose_valid: 0,
            camera_pose: Pose::IDENTITY,
            meta: CameraMetadata::NONE,
        }
    }

    /// Publishes a base pose.
    pub fn pose(&self, stamp_ns: u64, pose: Pose) {
        let msg = PoseStamped { version: terraspec_ipc::IPC_VERSION, sequence: 0, stamp_ns, pose };
        self.poses.send(msg).expect("pose sent");
    }

    /// Publishes `header` over `len` payload bytes of a textured pattern, and notifies.
    pub fn send(&self, header: FrameHeader, len: usize) {
        let pattern = |px: &mut [std::mem::MaybeUninit<u8>]| {
            for (i, p) in px.iter_mut().enumerate() {
                p.write(((i * 31 + i / 1920 * 17) % 251) as u8);
            }
        };
        // SAFETY: `pattern` writes every byte of the slice.
        unsafe { self.frames.send(len, pattern, || Ok::<_, FrameSendError>(header)) }.expect("frame sent");
    }

    /// Publishes pose and a valid frame at `stamp_ns` with the robot at `pose`.
    pub fn send_valid(&mut self, stamp_ns: u64, pose: Pose) {
        self.pose(stamp_ns, pose);
        let h = self.header(stamp_ns);
        self.send(h, (WIDTH * HEIGHT * 3) as usize);
    }
}

/// An owned copy of one published map.
#[derive(Debug, Clone, PartialEq)]
pub struct MapCopy {
    /// The header.
    pub header: MapHeader,
    /// The cells.
    pub cells: Vec<Cell>,
}

/// Reads the map (keyframes and updates, applied to a replica), spectra and stats like a
/// planner.
pub struct TestPlanner {
    map: RefCell<MapFeed>,
    /// Spectra subscriber.
    pub spectra: Subscriber<Ipc, [f32], SpectraHeader>,
    stats: Reader<StatsSample>,
    query: Query<QueryClientPort>,
    _services: transport::SpectraService,
    _node: IpcNode,
}

impl TestPlanner {
    /// Subscribes under `prefix`.
    pub fn open(prefix: &str) -> TestPlanner {
        let names = ServiceNames::new(prefix);
        let node = transport::create_node("test-planner").expect("node");
        let ss = transport::spectra(&node, &names.spectra()).expect("spectra service");
        TestPlanner {
            map: RefCell::new(MapFeed::open(&node, &names, false).expect("map subscription")),
            spectra: ss.subscriber_builder().create().expect("spectra subscriber"),
            stats: Reader::open(&node, &names).expect("stats subscriber"),
            query: Query::client(&node, &names).expect("query client"),
            _services: ss,
            _node: node,
        }
    }

    /// The map as of the newest keyframe or update received, when it changed since the
    /// last call (cells in the daemon's ring order; use the header's index methods).
    pub fn latest_map(&self) -> Option<MapCopy> {
        let mut feed = self.map.borrow_mut();
        let changed = feed.poll().expect("receive map");
        let received = feed.received();
        assert_eq!((received.rejected, received.foreign_version), (0, None), "malformed or foreign map messages");
        let header = *feed.replica().header().filter(|_| changed)?;
        Some(MapCopy { header, cells: feed.replica().cells().to_vec() })
    }

    /// Keyframes and updates received so far (an update older than a keyframe that
    /// overtook it counts, though the replica had no use for it).
    pub fn applied(&self) -> (u64, u64) {
        let feed = self.map.borrow();
        (feed.received().keyframes, feed.received().updates)
    }

    /// The newest stats report waiting.
    pub fn latest_stats(&self) -> Option<StatsSample> {
        self.stats.latest().expect("receive stats")
    }

    /// Sends `req` and waits (bounded) for the answer.
    pub fn ask(&self, req: QueryRequest, timeout: Duration) -> Option<QueryResponse> {
        let pending = self.query.port().send_copy(req).ok()?;
        let start = std::time::Instant::now();
        while start.elapsed() < timeout {
            if let Ok(Some(r)) = pending.receive() {
                return Some(*r.payload());
            }
            std::thread::sleep(Duration::from_millis(5));
        }
        None
    }
}
