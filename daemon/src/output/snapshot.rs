//! Map snapshots on disk: written to a temp file, fsynced, renamed; read back with every
//! field checked.
//!
//! Format (little-endian), version 6:
//! | field | type |
//! | --- | --- |
//! | magic `TSPSNAP\0` | 8 bytes |
//! | format version | u32 |
//! | resolution | f64 |
//! | width, height, bands, classes | 4 × u32 |
//! | class-list CRC-32 | u32 |
//! | model id (first 16 bytes of the model file's SHA-256) | 16 bytes |
//! | origin (gx, gy) | 2 × i64 |
//! | sequence, stamp_ns | 2 × u64 |
//! | robot x, y, yaw | 3 × f64 |
//! | field table: count, then per field its name (u8 length + UTF-8), word kind (u8: 0 = u64, 1 = u32, 2 = f32) and word count (u32) | |
//! | cell states: per cell, each field's words in table order | |
//! | spectrum means, then variances | 2 × cells × bands × f32 |
//! | contact layer: word count (u32), then its words ([`ContactLayer::to_words`]) | f64s |
//! | friction learner: word count (u32, 0 without one), then its words ([`LearnedLayer::to_words`]) | f64s |
//! | condition estimator: word count (u32, 0 without one), then its words ([`ConditionLayer::to_words`]) | f64s |
//! | cell appearances: word count (u32, 0 without a learner), then its words ([`LearnedLayer::appearance_words`]: each seen cell's fused embedding) | f64s |
//! | CRC-32 of everything above | u32 |
//!
//! The field table makes a snapshot outlive a change of [`CellState`]: a field the reader
//! does not know is skipped, and one the file lacks keeps its empty value, so a new layer
//! never drops a user's map. Version 1 (no model id, states as raw `#[repr(C)]` bytes) is
//! read as version 2 with the table it implied (`V1_FIELDS`); versions 1 and 2 have no
//! contact layer, which then starts empty, as does one of another shape (another class or
//! condition count, another `contact.max-sources`), with a warning; versions 1 to 3 have no
//! friction learner, which then starts empty, as does one of another shape (another
//! embedding or `learner.dim`) with a warning. Versions 1 to 5 store no cell appearances (a
//! cell has its learned friction again from its next view); versions 1 to 4 have no condition
//! estimator, whose cells then publish their head's condition until their next view. Every
//! restored cell is
//! marked restored (provenance `RESTORED`) until it is observed again. A snapshot of another
//! model with the same classes and bands is restored with a warning (its cells are evidence
//! about the same classes); one of another map geometry, band count or class list is moved
//! aside.

use std::fs;
use std::io::Write;
use std::path::{Path, PathBuf};

use terraspec_ipc::{MAX_CLASSES, MAX_CONDITIONS};

#[cfg(doc)]
use terraspec_map::contact::ContactLayer;
#[cfg(doc)]
use terraspec_map::condition::ConditionLayer;
#[cfg(doc)]
use terraspec_map::learned::LearnedLayer;
use crate::inference::model::ModelInfo;
use terraspec_map::cell::{CellState, RING_LEN};
use terraspec_map::terrain_map::TerrainMap;

const MAGIC: &[u8; 8] = b"TSPSNAP\0";
/// Snapshot format version. History: 1 — raw cell states; 2 — field table and model id;
/// 3 — the contact layer (pairs, fits, source statistics); 4 — the friction learner;
/// 5 — the condition estimator; 6 — the cells' fused appearances (embeddings).
pub const SNAPSHOT_VERSION: u32 = 6;
/// Most contact-layer words a snapshot may hold.
const MAX_CONTACT_WORDS: usize = 1 << 17;
/// Most friction-learner words a snapshot may hold (`learner.max-pairs` at its limit).
const MAX_LEARNER_WORDS: usize = 1 << 23;
/// Most condition-estimator words a snapshot may hold (every cell of a large window).
const MAX_CONDITION_WORDS: usize = 1 << 25;
/// Most appearance words a snapshot may hold (every cell of a large window, 64 wide).
const MAX_APPEARANCE_WORDS: usize = 1 << 26;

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
    /// First 16 bytes of the model file's SHA-256.
    pub model_id: [u8; 16],
}

impl MapShape {
    /// The shape of `map` holding `model`'s classes and bands.
    pub fn of(map: &TerrainMap, model: &ModelInfo) -> MapShape {
        let w = map.window();
        MapShape {
            resolution: w.resolution(),
            width: w.width() as u32,
            height: w.height() as u32,
            bands: model.bands() as u32,
            classes: model.classes.clone(),
            model_id: model.model_id,
        }
    }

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

/// What [`decode`] found besides the map.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Restored {
    /// The format version read.
    pub version: u32,
    /// The model id stored, `None` for a version-1 file (it stored none).
    pub model_id: Option<[u8; 16]>,
}

/// The word type of a stored field.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Kind {
    U64 = 0,
    U32 = 1,
    F32 = 2,
}

impl Kind {
    fn from_byte(b: u8) -> Option<Kind> {
        [Kind::U64, Kind::U32, Kind::F32].into_iter().find(|k| *k as u8 == b)
    }

    fn bytes(self) -> usize {
        match self {
            Kind::U64 => 8,
            Kind::U32 | Kind::F32 => 4,
        }
    }
}

/// One field of the table: name, word kind, word count.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
struct FieldSpec {
    name: &'static str,
    kind: Kind,
    count: usize,
}

/// A value stored as little-endian words.
trait Words {
    const KIND: Kind;
    const COUNT: usize;
    fn write(&self, out: &mut Vec<u8>);
    fn read(&mut self, bytes: &[u8]);
}

macro_rules! scalar_words {
    ($t:ty, $kind:ident) => {
        impl Words for $t {
            const KIND: Kind = Kind::$kind;
            const COUNT: usize = 1;
            fn write(&self, out: &mut Vec<u8>) {
                out.extend_from_slice(&self.to_le_bytes());
            }
            fn read(&mut self, bytes: &[u8]) {
                *self = <$t>::from_le_bytes(bytes.try_into().expect("one word"));
            }
        }
    };
}
scalar_words!(u64, U64);
scalar_words!(u32, U32);
scalar_words!(f32, F32);

impl<T: Words, const N: usize> Words for [T; N] {
    const KIND: Kind = T::KIND;
    const COUNT: usize = N * T::COUNT;
    fn write(&self, out: &mut Vec<u8>) {
        self.iter().for_each(|v| v.write(out));
    }
    fn read(&mut self, bytes: &[u8]) {
        let word = T::KIND.bytes();
        self.iter_mut().zip(bytes.chunks_exact(word)).for_each(|(v, b)| v.read(b));
    }
}

/// Generates the field table of [`CellState`] and its writer and reader from one list.
macro_rules! state_fields {
    ($($name:ident),* $(,)?) => {
        /// Every [`CellState`] field this daemon stores, in order.
        fn current_fields() -> Vec<FieldSpec> {
            fn spec<T: Words>(name: &'static str, _: &T) -> FieldSpec {
                FieldSpec { name, kind: T::KIND, count: T::COUNT }
            }
            let s = CellState::EMPTY;
            vec![$(spec(stringify!($name), &s.$name)),*]
        }

        fn write_state(state: &CellState, out: &mut Vec<u8>) {
            $(state.$name.write(out);)*
        }

        /// Reads `bytes` into the field named `name` if this daemon knows it with that kind
        /// and count; returns false (the caller skips it) otherwise.
        fn read_field(state: &mut CellState, field: &FieldSpec, bytes: &[u8]) -> bool {
            fn fits<T: Words>(_: &T, field: &FieldSpec) -> bool {
                field.kind == T::KIND && field.count == T::COUNT
            }
            match field.name {
                $(stringify!($name) if fits(&state.$name, field) => {
                    state.$name.read(bytes);
                    true
                })*
                _ => false,
            }
        }
    };
}

state_fields!(
    last_ns,
    shift_ns,
    friction_mean,
    friction_var,
    class_evidence,
    condition_evidence,
    cusum_up,
    cusum_down,
    cusum_spectrum,
    spectrum_nis,
    ring_z,
    ring_r,
    novelty,
    observations,
    since_reset,
    run_len,
    ring_head,
    restored,
    measured_mean,
    measured_var,
    measured_ns,
    measurements,
    measured_since_reset,
    measured_sources,
    pair_pending,
);

/// The field table a version-1 file implied: `CellState` as it was then, raw `#[repr(C)]`.
const V1_FIELDS: &[FieldSpec] = &[
    FieldSpec { name: "last_ns", kind: Kind::U64, count: 1 },
    FieldSpec { name: "shift_ns", kind: Kind::U64, count: 1 },
    FieldSpec { name: "friction_mean", kind: Kind::F32, count: 1 },
    FieldSpec { name: "friction_var", kind: Kind::F32, count: 1 },
    FieldSpec { name: "class_evidence", kind: Kind::F32, count: MAX_CLASSES },
    FieldSpec { name: "cusum_up", kind: Kind::F32, count: 1 },
    FieldSpec { name: "cusum_down", kind: Kind::F32, count: 1 },
    FieldSpec { name: "cusum_spectrum", kind: Kind::F32, count: 1 },
    FieldSpec { name: "spectrum_nis", kind: Kind::F32, count: 1 },
    FieldSpec { name: "ring_z", kind: Kind::F32, count: RING_LEN },
    FieldSpec { name: "ring_r", kind: Kind::F32, count: RING_LEN },
    FieldSpec { name: "novelty", kind: Kind::F32, count: 1 },
    FieldSpec { name: "observations", kind: Kind::U32, count: 1 },
    FieldSpec { name: "since_reset", kind: Kind::U32, count: 1 },
    FieldSpec { name: "run_len", kind: Kind::U32, count: 3 },
    FieldSpec { name: "ring_head", kind: Kind::U32, count: 1 },
    FieldSpec { name: "_pad", kind: Kind::U32, count: 1 },
];

// The condition evidence has the room the wire cell has.
const _: () = assert!(<[f32; MAX_CONDITIONS] as Words>::COUNT == MAX_CONDITIONS);

/// Encodes the map into snapshot bytes.
#[cfg(any(test, feature = "internals"))]
pub fn encode(map: &TerrainMap, shape: &MapShape) -> Vec<u8> {
    let mut out = Vec::new();
    encode_into(map, shape, &mut out);
    out
}

/// Encodes the map into `out` (cleared first). A daemon passes the same buffer every
/// time, so saving every few seconds allocates the ~10 MB once instead of per save.
pub fn encode_into(map: &TerrainMap, shape: &MapShape, out: &mut Vec<u8>) {
    let (states, mean, var) = map.parts();
    let w = map.window();
    let fields = current_fields();
    let state_bytes: usize = fields.iter().map(|f| f.kind.bytes() * f.count).sum();
    out.clear();
    out.reserve(256 + states.len() * state_bytes + 8 * mean.len());
    out.extend_from_slice(MAGIC);
    out.extend_from_slice(&SNAPSHOT_VERSION.to_le_bytes());
    out.extend_from_slice(&shape.resolution.to_le_bytes());
    for v in [shape.width, shape.height, shape.bands, shape.classes.len() as u32, shape.classes_crc()] {
        out.extend_from_slice(&v.to_le_bytes());
    }
    out.extend_from_slice(&shape.model_id);
    out.extend_from_slice(&w.origin().0.to_le_bytes());
    out.extend_from_slice(&w.origin().1.to_le_bytes());
    out.extend_from_slice(&map.sequence.to_le_bytes());
    out.extend_from_slice(&map.stamp_ns.to_le_bytes());
    for v in [map.robot.0, map.robot.1, map.robot.2] {
        out.extend_from_slice(&v.to_le_bytes());
    }
    out.extend_from_slice(&(fields.len() as u32).to_le_bytes());
    for f in &fields {
        out.push(f.name.len() as u8);
        out.extend_from_slice(f.name.as_bytes());
        out.push(f.kind as u8);
        out.extend_from_slice(&(f.count as u32).to_le_bytes());
    }
    for state in states {
        write_state(state, out);
    }
    for v in mean.iter().chain(var) {
        out.extend_from_slice(&v.to_le_bytes());
    }
    let learner = map.learned().map(|l| l.to_words()).unwrap_or_default();
    let conditions = map.conditions().map(|c| c.to_words()).unwrap_or_default();
    let appearances = map.learned().map(|l| l.appearance_words()).unwrap_or_default();
    for words in [map.contacts().to_words(), learner, conditions, appearances] {
        out.extend_from_slice(&(words.len() as u32).to_le_bytes());
        for v in &words {
            out.extend_from_slice(&v.to_le_bytes());
        }
    }
    let crc = crc32fast::hash(out);
    out.extend_from_slice(&crc.to_le_bytes());
}

/// Most fields a snapshot's table may list.
const MAX_STORED_FIELDS: usize = 256;
/// Most words one stored field may have.
const MAX_FIELD_WORDS: usize = 4096;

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
    /// A field table; names are kept only when they are this daemon's own (others are
    /// skipped on read, so their text need not outlive the reader).
    fn field_table(&mut self) -> Result<Vec<FieldSpec>, SnapshotError> {
        let known = current_fields();
        let count = self.u32()? as usize;
        if count > MAX_STORED_FIELDS {
            return Err(SnapshotError::Corrupt(format!("{count} fields")));
        }
        let mut fields = Vec::with_capacity(count);
        for _ in 0..count {
            let len = self.take(1)?[0] as usize;
            let name = std::str::from_utf8(self.take(len)?).map_err(|_| SnapshotError::Corrupt("field name".into()))?;
            let kind = Kind::from_byte(self.take(1)?[0]).ok_or_else(|| SnapshotError::Corrupt("field kind".into()))?;
            let count = self.u32()? as usize;
            if count > MAX_FIELD_WORDS {
                return Err(SnapshotError::Corrupt(format!("field {name} has {count} words")));
            }
            let name = known.iter().find(|f| f.name == name).map_or("", |f| f.name);
            fields.push(FieldSpec { name, kind, count });
        }
        Ok(fields)
    }
    /// A u32 count, then that many f64 words (at most [`MAX_CONTACT_WORDS`]).
    /// A word count and that many f64s, at most `max` (`what` names them in the error).
    fn f64s(&mut self, max: usize, what: &str) -> Result<Vec<f64>, SnapshotError> {
        let n = self.u32()? as usize;
        if n > max {
            return Err(SnapshotError::Corrupt(format!("{n} {what} words")));
        }
        let raw = self.take(n * 8)?;
        Ok(raw.chunks_exact(8).map(|c| f64::from_le_bytes(c.try_into().expect("8 bytes"))).collect())
    }
    fn f32s(&mut self, n: usize) -> Result<Vec<f32>, SnapshotError> {
        let raw = self.take(n.checked_mul(4).ok_or_else(|| SnapshotError::Corrupt("size overflow".into()))?)?;
        Ok(raw.chunks_exact(4).map(|c| f32::from_le_bytes(c.try_into().expect("4 bytes"))).collect())
    }
}

/// Decodes snapshot bytes into `map` if they are valid and match `shape` (a version-1 file
/// too); every observed cell comes back marked restored.
pub fn decode(bytes: &[u8], shape: &MapShape, map: &mut TerrainMap) -> Result<Restored, SnapshotError> {
    if bytes.len() < MAGIC.len() + 4 || &bytes[..8] != MAGIC {
        return Err(SnapshotError::Corrupt("not a terraspec snapshot (bad magic)".into()));
    }
    let (body, crc) = bytes.split_at(bytes.len() - 4);
    if crc32fast::hash(body) != u32::from_le_bytes(crc.try_into().expect("4 bytes")) {
        return Err(SnapshotError::Corrupt("checksum mismatch (truncated or corrupted)".into()));
    }
    let mut r = Reader { bytes: &body[8..] };
    let version = r.u32()?;
    if !(1..=SNAPSHOT_VERSION).contains(&version) {
        return Err(SnapshotError::Incompatible(format!(
            "format version {version}, this daemon reads 1 to {SNAPSHOT_VERSION}"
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
    let model_id = if version == 1 { None } else { Some(r.take(16)?.try_into().expect("16 bytes")) };
    let origin = (r.u64()? as i64, r.u64()? as i64);
    let (sequence, stamp_ns) = (r.u64()?, r.u64()?);
    let robot = (r.f64()?, r.f64()?, r.f64()?);
    let fields = if version == 1 { V1_FIELDS.to_vec() } else { r.field_table()? };
    let cells = shape.width as usize * shape.height as usize;
    let mut states = vec![CellState::EMPTY; cells];
    for state in &mut states {
        for field in &fields {
            let words = r.take(field.kind.bytes() * field.count)?;
            read_field(state, field, words);
        }
        state.restored = u32::from(state.is_observed());
    }
    let n = cells * shape.bands as usize;
    let (mean, var) = (r.f32s(n)?, r.f32s(n)?);
    let contacts = if version >= 3 { Some(r.f64s(MAX_CONTACT_WORDS, "contact-layer")?) } else { None };
    let learner = if version >= 4 { r.f64s(MAX_LEARNER_WORDS, "friction-learner")? } else { Vec::new() };
    let conditions = if version >= 5 { r.f64s(MAX_CONDITION_WORDS, "condition-estimator")? } else { Vec::new() };
    let appearances = if version >= 6 { r.f64s(MAX_APPEARANCE_WORDS, "appearance")? } else { Vec::new() };
    if !r.bytes.is_empty() {
        return Err(SnapshotError::Corrupt(format!("{} trailing bytes", r.bytes.len())));
    }
    if mean.iter().chain(&var).any(|v| !v.is_finite()) {
        return Err(SnapshotError::Corrupt("non-finite spectrum".into()));
    }
    map.restore(origin, states, mean, var);
    if let Some(words) = contacts {
        if !map.contacts_mut().restore_words(&words) {
            tracing::warn!(
                words = words.len(),
                "the snapshot's contact layer has another shape or a bad value: corrections start afresh"
            );
        }
    }
    restore_learner(map, &learner);
    restore_appearances(map, &appearances);
    restore_conditions(map, &conditions);
    map.sequence = sequence;
    map.stamp_ns = stamp_ns;
    map.robot = robot;
    Ok(Restored { version, model_id })
}

/// Restores the friction learner from its snapshot `words` (none: it starts empty).
fn restore_learner(map: &mut TerrainMap, words: &[f64]) {
    if words.is_empty() {
        return;
    }
    match map.learned_mut().map(|layer| layer.restore_words(words)) {
        Some(true) => {}
        Some(false) => tracing::warn!(
            words = words.len(),
            "the snapshot's friction learner has another shape or a bad value: it starts afresh"
        ),
        None => tracing::info!("the snapshot holds a friction learner this daemon does not run: left out"),
    }
}

/// Restores the cells' fused appearances from their snapshot `words` (none: each returns
/// with the cell's next view).
fn restore_appearances(map: &mut TerrainMap, words: &[f64]) {
    if words.is_empty() {
        return;
    }
    if map.learned_mut().is_some_and(|layer| !layer.restore_appearances(words)) {
        tracing::warn!(
            words = words.len(),
            "the snapshot's cell appearances have another width or a bad value: they return with each cell's next view"
        );
    }
}

/// Restores the condition estimator from its snapshot `words` (none: its cells publish
/// their head's condition until their next view).
fn restore_conditions(map: &mut TerrainMap, words: &[f64]) {
    if words.is_empty() {
        return;
    }
    match map.conditions_mut().map(|layer| layer.restore_words(words)) {
        Some(true) => {}
        Some(false) => tracing::warn!(
            words = words.len(),
            "the snapshot's condition estimator has another shape or a bad value: it starts afresh"
        ),
        None => tracing::info!("the snapshot holds a condition estimator this daemon does not run: left out"),
    }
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

/// Loads the snapshot at `path` into `map`. A missing file is `Ok(None)`; a bad one is
/// moved aside to `<path>.rejected-<unix seconds>` and reported, and `map` stays fresh.
pub fn restore(
    path: &Path,
    shape: &MapShape,
    map: &mut TerrainMap,
) -> Result<Option<Restored>, (SnapshotError, Option<PathBuf>)> {
    let bytes = match fs::read(path) {
        Ok(b) => b,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(None),
        Err(e) => return Err((SnapshotError::Io { path: path.display().to_string(), cause: e.to_string() }, None)),
    };
    let mut candidate = map.clone();
    match decode(&bytes, shape, &mut candidate) {
        Ok(found) => {
            *map = candidate;
            Ok(Some(found))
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

    use terraspec_core::config::raw::RawMap;

    const BANDS: usize = 2;

    /// `bytes` as a daemon of format `version` wrote it: without their CRC, the word counts
    /// of their last `sections` f64 sections and those sections' `words` words in all,
    /// stamped `version` and given their CRC again.
    fn older(bytes: &[u8], sections: usize, words: usize, version: u32) -> Vec<u8> {
        let mut out = bytes[..bytes.len() - 4 - 4 * sections - 8 * words].to_vec();
        out[8..12].copy_from_slice(&version.to_le_bytes());
        let crc = crc32fast::hash(&out);
        out.extend_from_slice(&crc.to_le_bytes());
        out
    }

    fn shape() -> MapShape {
        MapShape {
            resolution: 0.5,
            width: 3,
            height: 2,
            bands: BANDS as u32,
            classes: vec!["a".into(), "b".into()],
            model_id: [9; 16],
        }
    }

    fn empty_map() -> TerrainMap {
        TerrainMap::new(&RawMap { resolution: 0.5, width: 3, height: 2 }, BANDS)
    }

    /// A map whose cell 4 holds every kind of value.
    fn observed_map() -> TerrainMap {
        let mut map = empty_map();
        let mut states = vec![CellState::EMPTY; 6];
        let s = &mut states[4];
        (s.last_ns, s.shift_ns, s.friction_mean, s.friction_var) = (123_456_789_000, 99, 0.61, 0.004);
        s.class_evidence[1] = 3.5;
        s.condition_evidence[2] = 1.25;
        (s.cusum_up, s.novelty, s.observations, s.since_reset, s.run_len, s.ring_head) =
            (0.3, 0.02, 12, 5, [1, 2, 3], 2);
        s.ring_z = [0.6, 0.62, 0.0, 0.0];
        let mean = (0..12).map(|i| i as f32 * 0.01).collect();
        map.restore((-3, 7), states, mean, vec![0.001; 12]);
        map.sequence = 41;
        map
    }

    /// What a version-1 daemon wrote for `map`: raw `#[repr(C)]` states, no model id.
    fn encode_v1(map: &TerrainMap, shape: &MapShape) -> Vec<u8> {
        let (states, mean, var) = map.parts();
        let mut out = MAGIC.to_vec();
        out.extend_from_slice(&1u32.to_le_bytes());
        out.extend_from_slice(&shape.resolution.to_le_bytes());
        for v in [shape.width, shape.height, shape.bands, shape.classes.len() as u32, shape.classes_crc()] {
            out.extend_from_slice(&v.to_le_bytes());
        }
        for v in [map.window().origin().0, map.window().origin().1] {
            out.extend_from_slice(&v.to_le_bytes());
        }
        out.extend_from_slice(&map.sequence.to_le_bytes());
        out.extend_from_slice(&map.stamp_ns.to_le_bytes());
        out.extend_from_slice(&[0u8; 24]);
        for s in states {
            for v in [s.last_ns, s.shift_ns] {
                v.write(&mut out);
            }
            for v in [s.friction_mean, s.friction_var] {
                v.write(&mut out);
            }
            s.class_evidence.write(&mut out);
            for v in [s.cusum_up, s.cusum_down, s.cusum_spectrum, s.spectrum_nis] {
                v.write(&mut out);
            }
            s.ring_z.write(&mut out);
            s.ring_r.write(&mut out);
            s.novelty.write(&mut out);
            for v in [s.observations, s.since_reset] {
                v.write(&mut out);
            }
            s.run_len.write(&mut out);
            for v in [s.ring_head, 0] {
                v.write(&mut out);
            }
        }
        for v in mean.iter().chain(var) {
            out.extend_from_slice(&v.to_le_bytes());
        }
        let crc = crc32fast::hash(&out);
        out.extend_from_slice(&crc.to_le_bytes());
        out
    }

    /// A contact layer for [`shape`]'s two classes and four conditions.
    fn layer() -> terraspec_map::contact::ContactLayer {
        use terraspec_core::config::raw::RawContact;
        let params = terraspec_map::contact::ContactParams::new(&RawContact::default());
        terraspec_map::contact::ContactLayer::new(params, 2, 4)
    }

    #[test]
    fn the_contact_layer_round_trips_and_a_version_2_file_starts_it_empty() {
        use terraspec_map::contact::ContactMeasurement;
        let mut map = observed_map();
        map = map.with_contacts(layer());
        let (x, y) = map.window().cell_centre(map.window().world_of_slot(4));
        for (i, source) in [0u32, 1, 0, 1].into_iter().enumerate() {
            let stamp_ns = 123_456_789_000 + i as u64;
            let m = ContactMeasurement { source, stamp_ns, x, y, friction: 0.7, variance: 4e-4 };
            assert!(map.fuse_contact(&m));
        }
        map.settle_contacts(130_000_000_000);
        let table = map.contacts().table([10, 11]);
        assert_eq!(table.entry(1, 2).map(|e| e.cells), Some(1.0), "cell 4 (class 1, condition 2) paired");
        let bytes = encode(&map, &shape());
        let mut back = empty_map().with_contacts(layer());
        decode(&bytes, &shape(), &mut back).unwrap();
        assert_eq!(back.contacts(), map.contacts());
        assert_eq!(back.parts().0[4].measurements, 4);
        // The same file as a version-2 daemon wrote it: no contact, learner, condition or
        // appearance section (CRC, four counts, the contact words).
        let words = map.contacts().to_words().len();
        let v2 = older(&bytes, 4, words, 2);
        let mut old = empty_map().with_contacts(layer());
        assert_eq!(decode(&v2, &shape(), &mut old).unwrap().version, 2);
        assert_eq!(old.contacts(), &layer(), "a version-2 file has no corrections to restore");
        // A layer of another shape is not forced onto this one.
        let mut other = empty_map();
        decode(&bytes, &shape(), &mut other).unwrap();
        assert_eq!(other.contacts().table([]).contacts_fused, 0);
    }

    /// A friction learner for [`shape`]'s six cells: embeddings of 3, standardised after 8 views.
    fn learned_layer() -> terraspec_map::learned::LearnedLayer {
        use terraspec_core::config::raw::RawLearner;
        use terraspec_map::learner::{FrictionLearner, LearnerParams};
        let params = LearnerParams::new(&RawLearner { warmup_views: 8, ..RawLearner::default() });
        let learner = FrictionLearner::new(params, 3, 4).expect("an embedding");
        terraspec_map::learned::LearnedLayer::new(learner, 6, 6)
    }

    #[test]
    fn the_friction_learner_round_trips_and_an_older_file_starts_it_empty() {
        use terraspec_core::config::raw::RawFusion;
        use terraspec_map::cell::{FusionParams, Observation};
        use terraspec_map::contact::ContactMeasurement;
        use terraspec_map::novelty::Novelty;
        let mut map = empty_map().with_contacts(layer()).with_learned(Some(learned_layer()));
        let params = FusionParams::from(&RawFusion::default());
        let mut stamp_ns = 100_000_000_000;
        for (slot, look) in [(1usize, [1.0, 0.0, 0.5]), (4, [0.0, 1.0, 0.2])] {
            let cell = map.window().world_of_slot(slot);
            for _ in 0..4 {
                stamp_ns += 1_000_000;
                let obs = Observation {
                    stamp_ns,
                    quality: 1.0,
                    spectrum: &[0.3, 0.3],
                    class_probs: &[0.2, 0.8],
                    condition_probs: &[0.7, 0.1, 0.1, 0.1],
                    friction_mean: 0.5,
                    friction_log_var: -5.0,
                    embedding: &look,
                };
                map.fuse(cell, &obs, &params, &Novelty::Prototypes(Vec::new()), None).expect("inside");
            }
            let (x, y) = map.window().cell_centre(cell);
            let m = ContactMeasurement { source: 0, stamp_ns, x, y, friction: 0.8, variance: 4e-4 };
            assert!(map.fuse_contact(&m));
        }
        map.settle_contacts(stamp_ns + 10_000_000_000);
        let report = map.learner_report().expect("a learner");
        assert_eq!(report.learned, 2, "both driven cells taught the learner: {report:?}");
        let bytes = encode(&map, &shape());
        let mut back = empty_map().with_contacts(layer()).with_learned(Some(learned_layer()));
        decode(&bytes, &shape(), &mut back).unwrap();
        assert_eq!(back.learner_report().map(|r| (r.pairs, r.learned)), Some((2, 2)));
        assert_eq!(back.learned().map(|l| l.to_words()), map.learned().map(|l| l.to_words()));
        let appearances = map.learned().map(|l| l.appearance_words()).expect("a learner");
        assert!(appearances.len() > 1, "seen cells have appearances");
        assert_eq!(back.learned().map(|l| l.appearance_words()), Some(appearances.clone()));
        // A daemon without a learner restores the rest and leaves the learner out.
        let mut plain = empty_map().with_contacts(layer());
        decode(&bytes, &shape(), &mut plain).unwrap();
        assert_eq!(plain.contacts(), map.contacts());
        // A version-5 file (no appearance section) restores the learner, every appearance
        // returning with its cell's next view.
        let v5 = older(&bytes, 1, appearances.len(), 5);
        let mut old = empty_map().with_contacts(layer()).with_learned(Some(learned_layer()));
        assert_eq!(decode(&v5, &shape(), &mut old).unwrap().version, 5);
        assert_eq!(old.learner_report().map(|r| r.learned), Some(2));
        assert_eq!(old.learned().map(|l| l.appearance_words()), Some(vec![appearances[0]]), "width only");
        // A version-3 file (no learner, condition or appearance section) starts the learner empty.
        let learner_words = map.learned().map_or(0, |l| l.to_words().len());
        let v3 = older(&bytes, 3, learner_words + appearances.len(), 3);
        let mut old = empty_map().with_contacts(layer()).with_learned(Some(learned_layer()));
        assert_eq!(decode(&v3, &shape(), &mut old).unwrap().version, 3);
        assert_eq!(old.learner_report().map(|r| r.learned), Some(0));
    }

    /// A condition estimator for [`shape`]'s six cells (dry, wet, icy).
    fn condition_layer() -> terraspec_map::condition::ConditionLayer {
        use terraspec_core::config::raw::RawCondition;
        let names: Vec<String> = ["dry", "wet", "icy"].iter().map(|s| s.to_string()).collect();
        terraspec_map::condition::ConditionLayer::new(&RawCondition::default(), &names, 3, 2, 0.5).expect("a head")
    }

    #[test]
    fn the_condition_estimator_round_trips_and_a_version_4_file_starts_it_empty() {
        use terraspec_core::config::raw::RawFusion;
        use terraspec_map::cell::{FusionParams, Observation};
        use terraspec_map::novelty::Novelty;
        let mut map = empty_map().with_conditions(Some(condition_layer()));
        let novelty = Novelty::Prototypes(Vec::new());
        let params = FusionParams::from(&RawFusion::default());
        for k in 0..8u64 {
            let stamp_ns = 1_000_000_000 + k * 100_000_000;
            for (cell, wet) in [((-1, 0), 0.9f32), ((0, 0), 0.1), ((1, -1), 0.5)] {
                let (spectrum, classes) = ([0.3; BANDS], [0.7, 0.3]);
                let conditions = [1.0 - wet, wet, 0.0];
                let obs = Observation {
                    stamp_ns,
                    quality: 1.0,
                    spectrum: &spectrum,
                    class_probs: &classes,
                    condition_probs: &conditions,
                    friction_mean: 0.6,
                    friction_log_var: -5.0,
                    embedding: &[],
                };
                map.fuse(cell, &obs, &params, &novelty, None).expect("inside");
            }
            map.stamp_ns = stamp_ns;
            map.refresh_conditions(stamp_ns);
        }
        let words = map.conditions().map(|c| c.to_words()).expect("an estimator");
        assert!(words.len() > 2, "cells tracked");
        let bytes = encode(&map, &shape());
        let mut back = empty_map().with_conditions(Some(condition_layer()));
        decode(&bytes, &shape(), &mut back).unwrap();
        assert_eq!(back.conditions().map(|c| c.to_words()), Some(words.clone()));
        // A version-4 file (no condition or appearance section) starts the estimator empty.
        let v4 = older(&bytes, 2, words.len(), 4);
        let mut old = empty_map().with_conditions(Some(condition_layer()));
        assert_eq!(decode(&v4, &shape(), &mut old).unwrap().version, 4);
        assert_eq!(old.conditions().map(|c| c.to_words().len()), Some(2), "only the header: no cell");
    }

    #[test]
    fn a_snapshot_round_trips_and_marks_its_cells_restored() {
        let map = observed_map();
        let mut back = empty_map();
        let found = decode(&encode(&map, &shape()), &shape(), &mut back).unwrap();
        assert_eq!(found, Restored { version: SNAPSHOT_VERSION, model_id: Some([9; 16]) });
        let want = CellState { restored: 1, ..map.parts().0[4] };
        assert_eq!(back.parts().0[4], want);
        assert_eq!(back.parts().0[0], CellState::EMPTY, "an unobserved cell is not marked restored");
        assert_eq!((back.parts().1, back.window().origin(), back.sequence), (map.parts().1, (-3, 7), 41));
    }

    #[test]
    fn a_version_1_snapshot_is_migrated() {
        let mut map = observed_map();
        let mut states = map.parts().0.to_vec();
        states[4].condition_evidence = [0.0; MAX_CONDITIONS];
        let (mean, var) = (map.parts().1.to_vec(), map.parts().2.to_vec());
        map.restore((-3, 7), states, mean, var);
        let mut back = empty_map();
        let found = decode(&encode_v1(&map, &shape()), &shape(), &mut back).unwrap();
        assert_eq!(found, Restored { version: 1, model_id: None });
        assert_eq!(back.parts().0[4], CellState { restored: 1, ..map.parts().0[4] });
        assert_eq!(back.parts().1, map.parts().1);
    }

    #[test]
    fn fields_the_reader_does_not_know_are_skipped_and_missing_ones_stay_empty() {
        let map = observed_map();
        let mut bytes = encode(&map, &shape());
        bytes.truncate(bytes.len() - 4);
        // Rename `condition_evidence` in the table to a field from a later daemon.
        let at = bytes.windows(18).position(|w| w == b"condition_evidence").unwrap();
        bytes[at..at + 18].copy_from_slice(b"future_layer_xyz_q");
        let crc = crc32fast::hash(&bytes);
        bytes.extend_from_slice(&crc.to_le_bytes());
        let mut back = empty_map();
        decode(&bytes, &shape(), &mut back).unwrap();
        let want = CellState { restored: 1, condition_evidence: [0.0; MAX_CONDITIONS], ..map.parts().0[4] };
        assert_eq!(back.parts().0[4], want);
    }

    #[test]
    fn another_model_is_reported_and_another_class_list_refused() {
        let bytes = encode(&observed_map(), &shape());
        let other_model = MapShape { model_id: [1; 16], ..shape() };
        assert_eq!(decode(&bytes, &other_model, &mut empty_map()).unwrap().model_id, Some([9; 16]));
        let other_classes = MapShape { classes: vec!["a".into(), "c".into()], ..shape() };
        assert!(matches!(decode(&bytes, &other_classes, &mut empty_map()), Err(SnapshotError::Incompatible(_))));
    }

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
