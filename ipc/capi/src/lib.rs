//! C ABI over the terraspec map for C and C++ planners (declared in
//! `ipc/include/terraspec.h`): open the map, wait for an update, read the latest map, look a
//! cell up by map-frame coordinates, close.
//!
//! The library applies the daemon's keyframes and updates itself (through
//! `terraspec_ipc::feed::MapFeed`, the planner-side client the CLI and the tests use too)
//! and hands C a row-major copy, so a C planner
//! written against v1 (`row * width + col`) keeps working on protocols v2 and v3.
//!
//! Every function checks its pointers and never unwinds into C. Every failure returns a
//! reason code (NULL for the open functions) and leaves a sentence saying why for
//! `terraspec_last_error`, per thread.

use std::cell::RefCell;
use std::ffi::{c_char, c_int, CStr, CString};
use std::time::Duration;

use terraspec_ipc::contact::ContactSample;
use terraspec_ipc::feed::MapFeed;
use terraspec_ipc::frame::FrameHeader;
use terraspec_ipc::map::{Cell, MapHeader};
use terraspec_ipc::ports::{FrameSendError, FrameWriter, Writer};
use terraspec_ipc::services::{ServiceNames, DEFAULT_PREFIX};
use terraspec_ipc::transport::{self, IpcNode, OpenError};
use terraspec_ipc::IPC_VERSION;

/// Success.
pub const TERRASPEC_OK: c_int = 0;
/// A null pointer or invalid string.
pub const TERRASPEC_ERR_ARGUMENT: c_int = -1;
/// The services could not be opened.
pub const TERRASPEC_ERR_OPEN: c_int = -2;
/// No map received yet.
pub const TERRASPEC_ERR_NO_MAP: c_int = -3;
/// Nothing new before the timeout.
pub const TERRASPEC_ERR_TIMEOUT: c_int = -4;
/// The point is outside the window.
pub const TERRASPEC_ERR_OUTSIDE: c_int = -5;
/// The daemon speaks another IPC version.
pub const TERRASPEC_ERR_VERSION: c_int = -6;
/// iceoryx2 failed to receive.
pub const TERRASPEC_ERR_RECEIVE: c_int = -7;
/// iceoryx2 failed to loan or send (shared memory exhausted, a frame above `max_bytes`).
pub const TERRASPEC_ERR_SEND: c_int = -8;
/// The library panicked (a bug); `terraspec_last_error` holds the panic message.
pub const TERRASPEC_ERR_PANIC: c_int = -9;
/// The map is published by a process other than terraspecd (its node has another name):
/// refused; `terraspec_last_error` names the node.
pub const TERRASPEC_ERR_IMPOSTOR: c_int = -10;

/// A failed call: its code and why.
struct Failure {
    code: c_int,
    why: String,
}

impl From<FrameSendError> for Failure {
    fn from(e: FrameSendError) -> Failure {
        Failure::new(TERRASPEC_ERR_SEND, e.to_string())
    }
}

impl Failure {
    fn new(code: c_int, why: impl Into<String>) -> Failure {
        Failure { code, why: why.into() }
    }

    /// A closure turning an iceoryx2 error into a failure of `code` while doing `what`.
    fn of<E: std::fmt::Debug>(code: c_int, what: &'static str) -> impl FnOnce(E) -> Failure {
        move |e| Failure::new(code, format!("{what}: {e:?}"))
    }

    /// Records the reason for `terraspec_last_error` and returns the code.
    fn record(self) -> c_int {
        let why = CString::new(self.why.replace('\0', " ")).unwrap_or_default();
        LAST_ERROR.with(|last| *last.borrow_mut() = why);
        self.code
    }
}

thread_local! {
    /// The reason of this thread's last failed call.
    static LAST_ERROR: RefCell<CString> = RefCell::new(CString::default());
}

/// A failure to open while doing `what`, said as the transport says it (the service, and
/// what differed or which slots are taken).
fn opening(what: &'static str) -> impl FnOnce(OpenError) -> Failure {
    move |e| Failure::new(TERRASPEC_ERR_OPEN, format!("{what}: {e}"))
}

/// The panic's message, for `TERRASPEC_ERR_PANIC`.
fn panic_failure(payload: Box<dyn std::any::Any + Send>) -> Failure {
    let text = payload
        .downcast_ref::<&str>()
        .map(|s| s.to_string())
        .or_else(|| payload.downcast_ref::<String>().cloned())
        .unwrap_or_else(|| "a panic without a message".into());
    Failure::new(TERRASPEC_ERR_PANIC, format!("terraspec_capi panicked: {text}"))
}

/// An open map subscription (opaque to C).
pub struct TerraspecMap {
    feed: MapFeed,
    /// The row-major copy C reads, and its header.
    shown: Option<(MapHeader, Vec<Cell>)>,
    _node: IpcNode,
}

impl TerraspecMap {
    fn open(prefix: &str) -> Result<TerraspecMap, Failure> {
        let names = ServiceNames::new(prefix);
        let node = transport::create_node("terraspec-capi").map_err(opening("creating the iceoryx2 node"))?;
        let feed = MapFeed::open(&node, &names, false).map_err(opening("subscribing to the map"))?;
        Ok(TerraspecMap { feed, shown: None, _node: node })
    }

    /// Applies every waiting keyframe and update, waiting up to `timeout` for a change;
    /// true if the map C sees changed.
    fn refresh(&mut self, timeout: Duration) -> Result<bool, Failure> {
        if !self.feed.wait_change(timeout).map_err(Failure::of(TERRASPEC_ERR_RECEIVE, "receiving the map"))? {
            return Ok(false);
        }
        let replica = self.feed.replica();
        let Some(header) = replica.row_major_header() else { return Ok(false) };
        let mut cells = self.shown.take().map(|(_, c)| c).unwrap_or_default();
        replica.row_major(&mut cells);
        self.shown = Some((header, cells));
        Ok(true)
    }

    /// Why no newer map arrived within `timeout_ms`: a refused impostor while no map was
    /// ever shown, else a timeout.
    fn nothing_new(&self, timeout_ms: u32) -> Failure {
        match self.refused_impostor() {
            Some(failure) if self.shown.is_none() => failure,
            _ => Failure::new(TERRASPEC_ERR_TIMEOUT, format!("no newer map within {timeout_ms} ms")),
        }
    }

    /// The failure naming the last node other than terraspecd's whose map was refused.
    fn refused_impostor(&self) -> Option<Failure> {
        self.feed.impostor().map(|who| {
            Failure::new(
                TERRASPEC_ERR_IMPOSTOR,
                format!("not terraspecd's map: it is published by {who}, not terraspecd; refusing it"),
            )
        })
    }

    fn shown(&self) -> Result<&(MapHeader, Vec<Cell>), Failure> {
        if let Some(shown) = &self.shown {
            return Ok(shown);
        }
        Err(match self.refused_impostor() {
            Some(failure) => failure,
            None if self.feed.received().foreign_version.is_some() => Failure::new(
                TERRASPEC_ERR_VERSION,
                format!("the daemon publishes another IPC version (this library speaks {IPC_VERSION})"),
            ),
            None => Failure::new(TERRASPEC_ERR_NO_MAP, "no map received yet"),
        })
    }
}

/// Runs `f`, turning a failure or a panic into its code and recorded reason.
fn guarded(f: impl FnOnce() -> Result<c_int, Failure>) -> c_int {
    match std::panic::catch_unwind(std::panic::AssertUnwindSafe(f)) {
        Ok(Ok(code)) => code,
        Ok(Err(failure)) => failure.record(),
        Err(payload) => panic_failure(payload).record(),
    }
}

/// Runs an open function, boxing its handle; NULL with a recorded reason on failure.
fn opened<T>(f: impl FnOnce() -> Result<T, Failure>) -> *mut T {
    match std::panic::catch_unwind(std::panic::AssertUnwindSafe(f)) {
        Ok(Ok(handle)) => Box::into_raw(Box::new(handle)),
        Ok(Err(failure)) => {
            failure.record();
            std::ptr::null_mut()
        }
        Err(payload) => {
            panic_failure(payload).record();
            std::ptr::null_mut()
        }
    }
}

/// An argument failure: `what` is NULL or not a valid string.
fn bad_argument(what: &str) -> c_int {
    Failure::new(TERRASPEC_ERR_ARGUMENT, format!("{what} is NULL or not valid UTF-8")).record()
}

/// Why this thread's last failing call failed: a NUL-terminated sentence, empty before any
/// failure, valid until this thread's next failing call. Never NULL.
#[no_mangle]
pub extern "C" fn terraspec_last_error() -> *const c_char {
    LAST_ERROR.with(|last| last.borrow().as_ptr())
}

/// Opens the map of the daemon on `prefix` (NULL: the default prefix); NULL on failure.
///
/// # Safety
/// `prefix` is NULL or a NUL-terminated string.
#[no_mangle]
pub unsafe extern "C" fn terraspec_map_open(prefix: *const c_char) -> *mut TerraspecMap {
    // SAFETY: the caller passes NULL or a NUL-terminated string (the function's contract).
    let Some(prefix) = (unsafe { c_str_or(prefix, DEFAULT_PREFIX) }) else {
        bad_argument("prefix");
        return std::ptr::null_mut();
    };
    opened(|| TerraspecMap::open(&prefix))
}

/// Waits up to `timeout_ms` for a newer map; `TERRASPEC_OK` when one arrived, TIMEOUT only
/// once the whole timeout has passed.
///
/// # Safety
/// `map` comes from `terraspec_map_open` and is not closed.
#[no_mangle]
pub unsafe extern "C" fn terraspec_map_wait(map: *mut TerraspecMap, timeout_ms: u32) -> c_int {
    // SAFETY: the caller passes NULL or a handle from terraspec_map_open that is not closed.
    let Some(map) = (unsafe { map.as_mut() }) else { return bad_argument("map") };
    guarded(|| {
        if map.refresh(Duration::from_millis(u64::from(timeout_ms)))? {
            Ok(TERRASPEC_OK)
        } else {
            Err(map.nothing_new(timeout_ms))
        }
    })
}

/// Copies the header of the latest map (its cell order is row-major, as
/// `terraspec_map_cells` hands them out).
///
/// # Safety
/// `map` is open; `header_out` points to writable memory for one `TerraspecMapHeader`.
#[no_mangle]
pub unsafe extern "C" fn terraspec_map_latest(map: *mut TerraspecMap, header_out: *mut MapHeader) -> c_int {
    // SAFETY: the caller passes NULL or an open handle; header_out is checked for NULL here.
    let (Some(map), false) = (unsafe { map.as_mut() }, header_out.is_null()) else {
        return bad_argument("map or header_out");
    };
    guarded(|| {
        map.refresh(Duration::ZERO)?;
        let header = map.shown()?.0;
        // SAFETY: header_out is not NULL and points to writable memory for one header (the contract).
        unsafe { header_out.write(header) };
        Ok(TERRASPEC_OK)
    })
}

/// Points `*cells_out` at the latest map's cells in row-major order (`row * width + col`;
/// valid until the next call on `map`).
///
/// # Safety
/// `map` is open; both out-pointers are writable.
#[no_mangle]
pub unsafe extern "C" fn terraspec_map_cells(
    map: *mut TerraspecMap,
    cells_out: *mut *const Cell,
    count_out: *mut usize,
) -> c_int {
    // SAFETY: the caller passes NULL or an open handle; the out-pointers are checked for NULL here.
    let (Some(map), false) = (unsafe { map.as_mut() }, cells_out.is_null() || count_out.is_null()) else {
        return bad_argument("map, cells_out or count_out");
    };
    guarded(|| {
        let cells = &map.shown()?.1;
        // SAFETY: cells_out is not NULL and writable (the contract).
        unsafe { cells_out.write(cells.as_ptr()) };
        // SAFETY: count_out is not NULL and writable (the contract).
        unsafe { count_out.write(cells.len()) };
        Ok(TERRASPEC_OK)
    })
}

/// Copies the cell of the latest map that holds map-frame point (x, y).
///
/// # Safety
/// `map` is open; `cell_out` is writable.
#[no_mangle]
pub unsafe extern "C" fn terraspec_map_cell_at(map: *mut TerraspecMap, x: f64, y: f64, cell_out: *mut Cell) -> c_int {
    // SAFETY: the caller passes NULL or an open handle; cell_out is checked for NULL here.
    let (Some(map), false) = (unsafe { map.as_mut() }, cell_out.is_null()) else {
        return bad_argument("map or cell_out");
    };
    guarded(|| {
        let (header, cells) = map.shown()?;
        let outside = || Failure::new(TERRASPEC_ERR_OUTSIDE, format!("({x}, {y}) lies outside the map window"));
        let index = header.cell_index(x, y).ok_or_else(outside)?;
        let cell = *cells.get(index).ok_or_else(outside)?;
        // SAFETY: cell_out is not NULL and writable (the contract).
        unsafe { cell_out.write(cell) };
        Ok(TERRASPEC_OK)
    })
}

/// Closes a map opened by `terraspec_map_open`. NULL is allowed.
///
/// # Safety
/// `map` is NULL or open, and is not used afterwards.
#[no_mangle]
pub unsafe extern "C" fn terraspec_map_close(map: *mut TerraspecMap) {
    if !map.is_null() {
        // SAFETY: a non-NULL map came from terraspec_map_open's Box and is not used afterwards.
        drop(unsafe { Box::from_raw(map) });
    }
}

/// A camera driver's frame publisher (opaque to C).
pub struct TerraspecFramePublisher {
    frames: FrameWriter,
    sequence: u64,
    _node: IpcNode,
}

/// Opens a frame publisher for camera `camera` (NULL: `front`) on `prefix` (NULL: the
/// default prefix), for frames of at most `max_bytes` pixel bytes; NULL on failure.
///
/// # Safety
/// `prefix` and `camera` are NULL or NUL-terminated strings.
#[no_mangle]
pub unsafe extern "C" fn terraspec_frames_open(
    prefix: *const c_char,
    camera: *const c_char,
    max_bytes: usize,
) -> *mut TerraspecFramePublisher {
    let (Some(prefix), Some(camera)) =
        // SAFETY: the caller passes NULL or NUL-terminated strings.
        (unsafe { c_str_or(prefix, DEFAULT_PREFIX) }, unsafe { c_str_or(camera, "front") })
    else {
        bad_argument("prefix or camera");
        return std::ptr::null_mut();
    };
    opened(|| {
        let names = ServiceNames::new(&prefix);
        let node = transport::create_node("terraspec-capi-camera").map_err(opening("creating the iceoryx2 node"))?;
        let frames = FrameWriter::open(&node, &names, &camera, max_bytes).map_err(opening("opening the frames"))?;
        Ok(TerraspecFramePublisher { frames, sequence: 0, _node: node })
    })
}

/// Publishes one frame: `header` (its `version` and `sequence` are filled in here; set
/// `meta.valid` bits for the exposure fields the camera reports) and `len` pixel bytes,
/// copied once into shared memory; then wakes the daemon.
///
/// # Safety
/// `publisher` is open; `header` points to a header; `pixels` to `len` readable bytes.
#[no_mangle]
pub unsafe extern "C" fn terraspec_frame_publish(
    publisher: *mut TerraspecFramePublisher,
    header: *const FrameHeader,
    pixels: *const u8,
    len: usize,
) -> c_int {
    let (Some(publisher), Some(header), false) =
        // SAFETY: the caller passes NULL or an open publisher and NULL or a readable header.
        (unsafe { publisher.as_mut() }, unsafe { header.as_ref() }, pixels.is_null())
    else {
        return bad_argument("publisher, header or pixels");
    };
    // SAFETY: the caller passes `len` readable bytes at `pixels`.
    let pixels = unsafe { std::slice::from_raw_parts(pixels, len) };
    guarded(|| {
        let stamped = FrameHeader { version: IPC_VERSION, sequence: publisher.sequence + 1, ..*header };
        let copy = |out: &mut [std::mem::MaybeUninit<u8>]| {
            // SAFETY: `out` is the loaned payload of exactly `len` bytes, `pixels` holds `len`
            // readable bytes, and the two do not overlap (one is shared memory just loaned).
            unsafe { std::ptr::copy_nonoverlapping(pixels.as_ptr(), out.as_mut_ptr().cast::<u8>(), len) }
        };
        // SAFETY: `copy` writes all `len` bytes of the loaned slice.
        unsafe { publisher.frames.send(len, copy, || Ok::<_, Failure>(stamped)) }?;
        publisher.sequence += 1;
        Ok(TERRASPEC_OK)
    })
}

/// Closes a frame publisher. NULL is allowed.
///
/// # Safety
/// `publisher` is NULL or open, and is not used afterwards.
#[no_mangle]
pub unsafe extern "C" fn terraspec_frames_close(publisher: *mut TerraspecFramePublisher) {
    if !publisher.is_null() {
        // SAFETY: a non-NULL publisher came from terraspec_frames_open's Box and is not used afterwards.
        drop(unsafe { Box::from_raw(publisher) });
    }
}

/// A drive controller's contact-sample publisher (opaque to C).
pub struct TerraspecContactPublisher {
    contacts: Writer<ContactSample>,
    _node: IpcNode,
}

/// Opens the contact-sample publisher on `prefix` (NULL: the default prefix); NULL on
/// failure.
///
/// # Safety
/// `prefix` is NULL or a NUL-terminated string.
#[no_mangle]
pub unsafe extern "C" fn terraspec_contacts_open(prefix: *const c_char) -> *mut TerraspecContactPublisher {
    // SAFETY: the caller passes NULL or a NUL-terminated string.
    let Some(prefix) = (unsafe { c_str_or(prefix, DEFAULT_PREFIX) }) else {
        bad_argument("prefix");
        return std::ptr::null_mut();
    };
    opened(|| {
        let node = transport::create_node("terraspec-capi-contacts").map_err(opening("creating the iceoryx2 node"))?;
        let contacts = Writer::open(&node, &ServiceNames::new(&prefix)).map_err(opening("opening the contacts"))?;
        Ok(TerraspecContactPublisher { contacts, _node: node })
    })
}

/// Publishes one contact sample (its `version` is filled in here, its `sequence` by the writer).
///
/// # Safety
/// `publisher` is open; `sample` points to a sample.
#[no_mangle]
pub unsafe extern "C" fn terraspec_contact_publish(
    publisher: *mut TerraspecContactPublisher,
    sample: *const ContactSample,
) -> c_int {
    // SAFETY: the caller passes NULL or an open publisher and NULL or a readable sample.
    let (Some(publisher), Some(sample)) = (unsafe { publisher.as_mut() }, unsafe { sample.as_ref() }) else {
        return bad_argument("publisher or sample");
    };
    guarded(|| {
        publisher
            .contacts
            .send(ContactSample { version: IPC_VERSION, ..*sample })
            .map(|()| TERRASPEC_OK)
            .map_err(Failure::of(TERRASPEC_ERR_SEND, "sending the contact sample"))
    })
}

/// Closes a contact publisher. NULL is allowed.
///
/// # Safety
/// `publisher` is NULL or open, and is not used afterwards.
#[no_mangle]
pub unsafe extern "C" fn terraspec_contacts_close(publisher: *mut TerraspecContactPublisher) {
    if !publisher.is_null() {
        // SAFETY: a non-NULL publisher came from terraspec_contacts_open's Box and is not used afterwards.
        drop(unsafe { Box::from_raw(publisher) });
    }
}

/// `s` as a string, `default` when NULL; `None` when not UTF-8.
///
/// # Safety
/// `s` is NULL or a NUL-terminated string.
unsafe fn c_str_or(s: *const c_char, default: &str) -> Option<String> {
    if s.is_null() {
        return Some(default.to_string());
    }
    // SAFETY: the caller passes a NUL-terminated string.
    unsafe { CStr::from_ptr(s) }.to_str().ok().map(str::to_string)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn frames_and_contacts_published_through_the_c_abi_arrive_whole() {
        use terraspec_ipc::contact::contact_flags;
        use terraspec_ipc::frame::{meta_flags, CameraMetadata, PixelFormat, Pose};
        let prefix = format!("capi-pub-{}", std::process::id());
        let names = ServiceNames::new(&prefix);
        let node = transport::create_node("fake-daemon").unwrap();
        let frames = transport::frames(&node, &names.frames("front")).unwrap().subscriber_builder().create().unwrap();
        let contacts = transport::contacts(&node, &names.contact()).unwrap().subscriber_builder().create().unwrap();
        let c_prefix = std::ffi::CString::new(prefix).unwrap();
        // SAFETY: valid NUL-terminated strings (camera NULL: "front"); closed below.
        let camera = unsafe { terraspec_frames_open(c_prefix.as_ptr(), std::ptr::null(), 64) };
        // SAFETY: as above.
        let drive = unsafe { terraspec_contacts_open(c_prefix.as_ptr()) };
        assert!(!camera.is_null() && !drive.is_null());
        let meta = CameraMetadata { valid: meta_flags::EXPOSURE, exposure_s: 0.004, ..CameraMetadata::NONE };
        let header = FrameHeader {
            pixel_format: PixelFormat::Rgb8 as u32,
            stamp_ns: 5,
            width: 4,
            height: 2,
            stride: 12,
            camera_pose: Pose::IDENTITY,
            meta,
            ..Default::default()
        };
        let pixels: Vec<u8> = (0..24).collect();
        // SAFETY: `camera` is open; the header and 24 pixel bytes are readable.
        assert_eq!(unsafe { terraspec_frame_publish(camera, &header, pixels.as_ptr(), 24) }, TERRASPEC_OK);
        // SAFETY: as above, with a frame larger than the publisher was opened for.
        assert_eq!(unsafe { terraspec_frame_publish(camera, &header, [0u8; 65].as_ptr(), 65) }, TERRASPEC_ERR_SEND);
        let got = frames.receive().unwrap().expect("the frame");
        assert_eq!(*got.user_header(), FrameHeader { version: IPC_VERSION, sequence: 1, ..header });
        assert_eq!(got.payload(), &pixels[..]);
        let sample = ContactSample {
            x: 1.0,
            friction: 0.6,
            friction_var: 1e-3,
            flags: contact_flags::FRICTION,
            stamp_ns: 9,
            ..Default::default()
        };
        // SAFETY: `drive` is open and the sample readable.
        assert_eq!(unsafe { terraspec_contact_publish(drive, &sample) }, TERRASPEC_OK);
        assert_eq!(
            *contacts.receive().unwrap().expect("the contact").payload(),
            ContactSample { version: IPC_VERSION, sequence: 1, ..sample },
            "the version and the writer's count filled in"
        );
        // SAFETY: NULL pointers are refused, not read.
        assert_eq!(unsafe { terraspec_contact_publish(drive, std::ptr::null()) }, TERRASPEC_ERR_ARGUMENT);
        assert!(last_error().contains("sample"), "{}", last_error());
        // SAFETY: `camera` is open; 65 readable bytes, more than it was opened for.
        assert_eq!(unsafe { terraspec_frame_publish(camera, &header, [0u8; 65].as_ptr(), 65) }, TERRASPEC_ERR_SEND);
        assert!(last_error().starts_with("loaning shared memory for the frame"), "{}", last_error());
        // SAFETY: `camera` is open and not used afterwards.
        unsafe { terraspec_frames_close(camera) };
        // SAFETY: `drive` is open and not used afterwards.
        unsafe { terraspec_contacts_close(drive) };
    }

    /// This thread's last error, as C reads it.
    fn last_error() -> String {
        // SAFETY: terraspec_last_error never returns NULL and its string lives until the
        // next failing call on this thread.
        unsafe { CStr::from_ptr(terraspec_last_error()) }.to_string_lossy().into_owned()
    }

    #[test]
    fn every_failure_leaves_its_reason_and_a_panic_its_own_code() {
        // SAFETY: NULL handles are refused, not read.
        assert_eq!(unsafe { terraspec_map_wait(std::ptr::null_mut(), 1) }, TERRASPEC_ERR_ARGUMENT);
        assert!(last_error().contains("map is NULL"), "{}", last_error());
        let invalid = [0xffu8, 0xfe, 0];
        // SAFETY: a NUL-terminated string that is not UTF-8.
        assert!(unsafe { terraspec_map_open(invalid.as_ptr().cast()) }.is_null());
        assert!(last_error().contains("prefix"), "{}", last_error());
        assert_eq!(guarded(|| panic!("a bug")), TERRASPEC_ERR_PANIC);
        assert_eq!(last_error(), "terraspec_capi panicked: a bug");
        assert!(opened(|| -> Result<u8, Failure> { Err(Failure::new(TERRASPEC_ERR_OPEN, "no service")) }).is_null());
        assert_eq!(last_error(), "no service");
        let other_thread = std::thread::spawn(last_error).join().unwrap();
        assert_eq!(other_thread, "", "reasons are per thread");
    }

    #[test]
    fn wait_lasts_the_whole_timeout_when_a_leftover_event_wakes_it() {
        let prefix = format!("capi-wait-{}", std::process::id());
        let names = ServiceNames::new(&prefix);
        let node = transport::create_node(terraspec_ipc::publisher::DAEMON_NODE).unwrap();
        let map_service = transport::map(&node, &names.map()).unwrap();
        let events = transport::events(&node, &names.map()).unwrap();
        let publisher = map_service.publisher_builder().initial_max_slice_len(4).create().unwrap();
        let notifier = events.notifier_builder().create().unwrap();
        let c_prefix = std::ffi::CString::new(prefix).unwrap();
        // SAFETY: a valid NUL-terminated string; the handle is closed below.
        let map = unsafe { terraspec_map_open(c_prefix.as_ptr()) };
        assert!(!map.is_null());
        let mut sample = publisher.loan_slice_uninit(4).unwrap().write_from_fn(|_| Cell::default());
        *sample.user_header_mut() = MapHeader { width: 2, height: 2, cell_count: 4, sequence: 1, ..Default::default() };
        sample.send().unwrap();
        // Two events for one map: the second is still pending after the first wait.
        notifier.notify().unwrap();
        notifier.notify().unwrap();
        // SAFETY: `map` is open.
        assert_eq!(unsafe { terraspec_map_wait(map, 1000) }, TERRASPEC_OK);
        let start = std::time::Instant::now();
        // SAFETY: `map` is open.
        let status = unsafe { terraspec_map_wait(map, 300) };
        let waited = start.elapsed();
        assert_eq!(status, TERRASPEC_ERR_TIMEOUT);
        assert!(waited >= Duration::from_millis(300), "TIMEOUT after {waited:?} of a 300 ms wait");
        // SAFETY: `map` is open and not used afterwards.
        unsafe { terraspec_map_close(map) };
    }
}
