//! Map snapshots on disk: written to a temp file, fsynced, renamed; read back with every
//! field checked.
//!
//! Format (little-endian), version 1:
//! | field | type |
//! | --- | --- |
//! | magic `TSPSNAP\0` | 8 bytes |
//! | format version | u32 |
//! | resolution | f64 |
//! | width, height, bands, classes | 4 × u32 |
//! | class-list CRC-32 | u32 |
//! | origin (gx, gy) | 2 × i64 |
//! | sequence, stamp_ns | 2 × u64 |
//! | robot x, y, yaw | 3 × f64 |
//! | cell states | cells × `size_of::<CellState>()` raw bytes |
//! | spectrum means, then variances | 2 × cells × bands × f32 |
//! | CRC-32 of everything above | u32 |

use std::fs;
use std::io::Write;
use std::path::{Path, PathBuf};

use crate::fusion::CellState;
use crate::terrain_map::TerrainMap;

const MAGIC: &[u8; 8] = b"TSPSNAP\0";
/// Snapshot format version. History: 1 — first format.
pub const SNAPSHOT_VERSION: u32 = 1;
const HEADER_LEN: usize = 8 + 4 + 8 + 16 + 4 + 16 + 16 + 24;

/// What a snapshot must match to be restored.
#[derive(Debug, Clone, PartialEq)]
pub struct MapShape {
    /// Cell edge (m).
    pub resolution: f64,
    /// Cells along x.
    pub width: u32,
    /// Cells along y.
    pub height: u32,
    /// Bands per cell.
    pub bands: u32,
    /// Class names.
    pub classes: Vec<String>,
}

impl MapShape {
    fn classes_crc(&self) -> u32 {
        crc32fast::hash(self.classes.join("\n").as_bytes())
    }
}

/// Why a snapshot was not restored.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum SnapshotError {
    /// The file could not be read or written.
    #[error("snapshot {path}: {cause}")]
    Io {
        /// The file.
        path: String,
        /// The OS error.
        cause: String,
    },
    /// The bytes are not a valid snapshot (truncated, corrupted, foreign).
    #[error("snapshot is corrupt: {0}")]
    Corrupt(String),
    /// A valid snapshot of another version or map shape.
    #[error("snapshot is incompatible: {0}")]
    Incompatible(String),
}

/// The raw bytes of cell states.
fn states_as_bytes(states: &[CellState]) -> &[u8] {
    // SAFETY: CellState is #[repr(C)], made only of integer and float fields with no padding
    // (fusion's tests assert it), so every byte is initialised.
    unsafe { std::slice::from_raw_parts(states.as_ptr().cast::<u8>(), std::mem::size_of_val(states)) }
}

/// Cell states from raw bytes (length a multiple of the state size; the CRC has been checked).
fn states_from_bytes(bytes: &[u8]) -> Vec<CellState> {
    let n = bytes.len() / std::mem::size_of::<CellState>();
    let mut states = vec![CellState::EMPTY; n];
    // SAFETY: every bit pattern is a valid CellState (integers and floats only), and the
    // destination holds exactly `n * size_of::<CellState>()` bytes.
    unsafe {
        std::ptr::copy_nonoverlapping(
            bytes.as_ptr(),
            states.as_mut_ptr().cast::<u8>(),
            n * std::mem::size_of::<CellState>(),
        );
    }
    states
}

/// Encodes the map into snapshot bytes.
pub fn encode(map: &TerrainMap, shape: &MapShape) -> Vec<u8> {
    let (states, mean, var) = map.parts();
    let w = map.window();
    let mut out = Vec::with_capacity(HEADER_LEN + std::mem::size_of_val(states) + 8 * mean.len() + 4);
    out.extend_from_slice(MAGIC);
    out.extend_from_slice(&SNAPSHOT_VERSION.to_le_bytes());
    out.extend_from_slice(&shape.resolution.to_le_bytes());
    for v in [shape.width, shape.height, shape.bands, shape.classes.len() as u32, shape.classes_crc()] {
        out.extend_from_slice(&v.to_le_bytes());
    }
    out.extend_from_slice(&w.origin().0.to_le_bytes());
    out.extend_from_slice(&w.origin().1.to_le_bytes());
    out.extend_from_slice(&map.sequence.to_le_bytes());
    out.extend_from_slice(&map.stamp_ns.to_le_bytes());
    for v in [map.robot.0, map.robot.1, map.robot.2] {
        out.extend_from_slice(&v.to_le_bytes());
    }
    out.extend_from_slice(states_as_bytes(states));
    for v in mean.iter().chain(var) {
        out.extend_from_slice(&v.to_le_bytes());
    }
    let crc = crc32fast::hash(&out);
    out.extend_from_slice(&crc.to_le_bytes());
    out
}

/// A little-endian reader over a byte slice that fails instead of panicking.
struct Reader<'a> {
    bytes: &'a [u8],
}

impl<'a> Reader<'a> {
    fn take(&mut self, n: usize) -> Result<&'a [u8], SnapshotError> {
        if self.bytes.len() < n {
            return Err(SnapshotError::Corrupt("truncated".into()));
        }
        let (head, tail) = self.bytes.split_at(n);
        self.bytes = tail;
        Ok(head)
    }
    fn u32(&mut self) -> Result<u32, SnapshotError> {
        Ok(u32::from_le_bytes(self.take(4)?.try_into().expect("4 bytes")))
    }
    fn u64(&mut self) -> Result<u64, SnapshotError> {
        Ok(u64::from_le_bytes(self.take(8)?.try_into().expect("8 bytes")))
    }
    fn f64(&mut self) -> Result<f64, SnapshotError> {
        Ok(f64::from_bits(self.u64()?))
    }
    fn f32s(&mut self, n: usize) -> Result<Vec<f32>, SnapshotError> {
        let raw = self.take(n.checked_mul(4).ok_or_else(|| SnapshotError::Corrupt("size overflow".into()))?)?;
        Ok(raw.chunks_exact(4).map(|c| f32::from_le_bytes(c.try_into().expect("4 bytes"))).collect())
    }
}

/// Decodes snapshot bytes into `map` if they are valid and match `shape`.
pub fn decode(bytes: &[u8], shape: &MapShape, map: &mut TerrainMap) -> Result<(), SnapshotError> {
    if bytes.len() < MAGIC.len() + 4 || &bytes[..8] != MAGIC {
        return Err(SnapshotError::Corrupt("not a terraspec snapshot (bad magic)".into()));
    }
    let (body, crc) = bytes.split_at(bytes.len() - 4);
    if crc32fast::hash(body) != u32::from_le_bytes(crc.try_into().expect("4 bytes")) {
        return Err(SnapshotError::Corrupt("checksum mismatch (truncated or corrupted)".into()));
    }
    let mut r = Reader { bytes: &body[8..] };
    let version = r.u32()?;
    if version != SNAPSHOT_VERSION {
        return Err(SnapshotError::Incompatible(format!(
            "format version {version}, this daemon reads {SNAPSHOT_VERSION}"
        )));
    }
    let found = (r.f64()?, r.u32()?, r.u32()?, r.u32()?, r.u32()?, r.u32()?);
    let want =
        (shape.resolution, shape.width, shape.height, shape.bands, shape.classes.len() as u32, shape.classes_crc());
    if found != want {
        return Err(SnapshotError::Incompatible(format!(
            "map (resolution, width, height, bands, classes, class crc) is {found:?}, the daemon runs {want:?}"
        )));
    }
    let origin = (r.u64()? as i64, r.u64()? as i64);
    let (sequence, stamp_ns) = (r.u64()?, r.u64()?);
    let robot = (r.f64()?, r.f64()?, r.f64()?);
    let cells = shape.width as usize * shape.height as usize;
    let states = states_from_bytes(r.take(cells * std::mem::size_of::<CellState>())?);
    let n = cells * shape.bands as usize;
    let (mean, var) = (r.f32s(n)?, r.f32s(n)?);
    if !r.bytes.is_empty() {
        return Err(SnapshotError::Corrupt(format!("{} trailing bytes", r.bytes.len())));
    }
    if mean.iter().chain(&var).any(|v| !v.is_finite()) {
        return Err(SnapshotError::Corrupt("non-finite spectrum".into()));
    }
    map.restore(origin, states, mean, var);
    map.sequence = sequence;
    map.stamp_ns = stamp_ns;
    map.robot = robot;
    Ok(())
}

/// Writes `bytes` to `path` atomically: temp file in the same folder, fsync, rename, and
/// fsync of the folder so the rename survives a power cut.
pub fn write_atomic(path: &Path, bytes: &[u8]) -> Result<(), SnapshotError> {
    let io = |e: std::io::Error| SnapshotError::Io { path: path.display().to_string(), cause: e.to_string() };
    let dir = path.parent().filter(|p| !p.as_os_str().is_empty()).unwrap_or(Path::new("."));
    fs::create_dir_all(dir).map_err(io)?;
    let (tmp, mut file) = create_temp(dir, path).map_err(io)?;
    let written = file.write_all(bytes).and_then(|()| file.sync_all()).and_then(|()| fs::rename(&tmp, path));
    if let Err(e) = written {
        let _ = fs::remove_file(&tmp);
        return Err(io(e));
    }
    if let Ok(d) = fs::File::open(dir) {
        let _ = d.sync_all();
    }
    Ok(())
}

/// Temp files tried before giving up: each name is new, so only a process racing to
/// pre-create every one of them could exhaust this.
const TEMP_ATTEMPTS: u32 = 16;

/// Creates a fresh temp file beside `path`: a name no earlier run used (pid and a counter),
/// `create_new` so an existing file or symlink planted there is never followed, mode 0600.
fn create_temp(dir: &Path, path: &Path) -> std::io::Result<(PathBuf, fs::File)> {
    use std::os::unix::fs::OpenOptionsExt;
    use std::sync::atomic::{AtomicU64, Ordering};
    static COUNTER: AtomicU64 = AtomicU64::new(0);
    let name = path.file_name().and_then(|n| n.to_str()).unwrap_or("snapshot");
    let mut last = None;
    for _ in 0..TEMP_ATTEMPTS {
        let n = COUNTER.fetch_add(1, Ordering::Relaxed);
        let tmp = dir.join(format!(".{name}.{}.{n}.tmp", std::process::id()));
        match fs::OpenOptions::new().write(true).create_new(true).mode(0o600).open(&tmp) {
            Ok(file) => return Ok((tmp, file)),
            Err(e) if e.kind() == std::io::ErrorKind::AlreadyExists => last = Some(e),
            Err(e) => return Err(e),
        }
    }
    Err(last.unwrap_or_else(|| std::io::Error::other("no temp file name left")))
}

/// Loads the snapshot at `path` into `map`. A missing file is `Ok(false)`; a bad one is
/// moved aside to `<path>.rejected-<unix seconds>` and reported, and `map` stays fresh.
pub fn restore(path: &Path, shape: &MapShape, map: &mut TerrainMap) -> Result<bool, (SnapshotError, Option<PathBuf>)> {
    let bytes = match fs::read(path) {
        Ok(b) => b,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(false),
        Err(e) => return Err((SnapshotError::Io { path: path.display().to_string(), cause: e.to_string() }, None)),
    };
    let mut candidate = map.clone();
    match decode(&bytes, shape, &mut candidate) {
        Ok(()) => {
            *map = candidate;
            Ok(true)
        }
        Err(e) => {
            let secs =
                std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).map(|d| d.as_secs()).unwrap_or(0);
            let aside = path.with_extension(format!("rejected-{secs}"));
            let moved = fs::rename(path, &aside).ok().map(|_| aside);
            Err((e, moved))
        }
    }
}

#[cfg(test)]
mod tests {
    use std::os::unix::fs::PermissionsExt;

    use super::*;

    #[test]
    fn the_temp_file_is_new_private_and_never_a_planted_symlink() {
        let dir = tempfile::tempdir().unwrap();
        let victim = dir.path().join("victim");
        fs::write(&victim, b"keep me").unwrap();
        let target = dir.path().join("map.snapshot");
        // What the old fixed temp name was, and the names this process will try next.
        let mut planted = vec![dir.path().join(".map.snapshot.tmp")];
        planted.extend((0..4).map(|n| dir.path().join(format!(".map.snapshot.{}.{n}.tmp", std::process::id()))));
        for link in &planted {
            std::os::unix::fs::symlink(&victim, link).unwrap();
        }
        write_atomic(&target, b"snapshot bytes").unwrap();
        assert_eq!(fs::read(&victim).unwrap(), b"keep me", "a planted symlink was followed");
        assert_eq!(fs::read(&target).unwrap(), b"snapshot bytes");
        assert_eq!(fs::metadata(&target).unwrap().permissions().mode() & 0o777, 0o600);
    }
}
