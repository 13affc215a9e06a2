//! The fleet's wire encoding (`docs/fleet.md`, "Encoding"): explicit, versioned,
//! little-endian, never a dump of `#[repr(C)]` memory, so a peer in any language reads it.
//!
//! ```text
//! header  magic "TSFL" | version u16 (=1) | kind u8 | flags u8 (bit 0: body deflated;
//!         bit 1: cells carry spectra) | epoch u64 | sequence u64 | part u16 | parts u16 |
//!         counter u32 | resolution f32 | class_count u8 | condition_count u8 | names
//!         (u8 length + UTF-8) per class, then per condition | band_count u8 (only with
//!         flag bit 1; 1 to 64) | cell_count u32 | body_len u32 | body (body_len bytes)
//! cell    gx i32 | gy i32 | class probs u16 × class_count | condition probs u16 ×
//!         condition_count (probability × 65535, rounded) | friction_mean f32 |
//!         friction_std f32 | evidence f32 | measured_evidence f32 | observed_age_ms u32 |
//!         measured_age_ms u32 | observations u32 | measurements u32 | class_id u8 |
//!         condition_id u8 | provenance u8 | flags u8 | spectrum u8 × band_count
//!         (reflectance × 255, rounded; only with flag bit 1)
//! ```
//!
//! A message without spectra is byte for byte what a peer that predates them sends.
//!
//! Decoding judges every length before it reads, caps what a deflated body may inflate to,
//! and refuses trailing bytes; a decoded cell still goes through the daemon's own checks.

use std::io::{Read, Write};

use flate2::read::DeflateDecoder;
use flate2::write::DeflateEncoder;
use flate2::Compression;

use terraspec_ipc::evidence::{EvidenceCell, EvidenceKind};
use terraspec_ipc::{MAX_BANDS, MAX_CLASSES, MAX_CONDITIONS};

/// The first four bytes of every message.
pub const MAGIC: [u8; 4] = *b"TSFL";
/// The encoding's version; a message of another is refused.
pub const VERSION: u16 = 1;
/// Bit of the flags byte: the body is deflate-compressed (RFC 1951).
pub const FLAG_DEFLATE: u8 = 1;
/// Bit of the flags byte: a band count follows the names and each cell ends with its
/// quantised spectrum.
pub const FLAG_SPECTRA: u8 = 2;
/// Most cells one message may carry.
pub const MAX_CELLS: u32 = 65_536;
/// Longest class or condition name (bytes).
pub const MAX_NAME: usize = 24;

/// One message: a robot's own evidence (an update or a part of a keyframe).
#[derive(Debug, Clone, PartialEq)]
pub struct Message {
    /// Update or keyframe.
    pub kind: EvidenceKind,
    /// The sending daemon's epoch.
    pub epoch: u64,
    /// Its map sequence of the message.
    pub sequence: u64,
    /// This part of a keyframe, from 0.
    pub part: u16,
    /// Parts of the keyframe (1 for an update).
    pub parts: u16,
    /// The sender's count of messages it put on the network, from 1 (a gap tells a
    /// receiver it missed one and should ask for a keyframe).
    pub counter: u32,
    /// Cell side (m).
    pub resolution: f32,
    /// The model's class names.
    pub classes: Vec<String>,
    /// The model's condition names.
    pub conditions: Vec<String>,
    /// Spectrum bands each cell carries (0: none; the cells' spectra are not sent).
    pub bands: usize,
    /// The cells.
    pub cells: Vec<EvidenceCell>,
}

/// Why bytes are not a message.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum WireError {
    /// The bytes do not start with [`MAGIC`].
    #[error("not a terraspec fleet message (bad magic)")]
    Magic,
    /// Another encoding version.
    #[error("encoding version {0} (this side speaks {VERSION})")]
    Version(u16),
    /// A kind other than update or keyframe.
    #[error("unknown kind {0}")]
    Kind(u8),
    /// Unknown flag bits.
    #[error("unknown flags {0:#04x}")]
    Flags(u8),
    /// The message ends before a field it announces.
    #[error("truncated at byte {0}")]
    Truncated(usize),
    /// A count, a name or a part beyond its limit.
    #[error("{0}")]
    Limit(&'static str),
    /// A name that is not UTF-8.
    #[error("a class or condition name is not UTF-8")]
    Name,
    /// The deflated body did not inflate to the announced size.
    #[error("the compressed body is corrupt or not the announced size")]
    Inflate,
    /// Bytes after the message.
    #[error("{0} bytes after the message")]
    Trailing(usize),
}

/// Bytes of one cell on the wire with `classes` classes, `conditions` conditions and
/// `bands` spectrum bands (0: no spectra).
pub fn cell_bytes(classes: usize, conditions: usize, bands: usize) -> usize {
    8 + 2 * (classes + conditions) + 4 * 8 + 4 + bands
}

/// Encodes `m`, deflating the body when `compress`, into `out` (cleared first); its
/// spectra go out when `m.bands` is not 0 (at most [`MAX_BANDS`] of them).
pub fn encode(m: &Message, compress: bool, out: &mut Vec<u8>) {
    let bands = m.bands.min(MAX_BANDS);
    out.clear();
    out.extend_from_slice(&MAGIC);
    out.extend_from_slice(&VERSION.to_le_bytes());
    out.push(m.kind as u8);
    let spectra = if bands > 0 { FLAG_SPECTRA } else { 0 };
    out.push(if compress { FLAG_DEFLATE } else { 0 } | spectra);
    out.extend_from_slice(&m.epoch.to_le_bytes());
    out.extend_from_slice(&m.sequence.to_le_bytes());
    out.extend_from_slice(&m.part.to_le_bytes());
    out.extend_from_slice(&m.parts.to_le_bytes());
    out.extend_from_slice(&m.counter.to_le_bytes());
    out.extend_from_slice(&m.resolution.to_le_bytes());
    out.push(m.classes.len() as u8);
    out.push(m.conditions.len() as u8);
    for name in m.classes.iter().chain(&m.conditions) {
        let bytes = &name.as_bytes()[..name.len().min(MAX_NAME)];
        out.push(bytes.len() as u8);
        out.extend_from_slice(bytes);
    }
    if bands > 0 {
        out.push(bands as u8);
    }
    out.extend_from_slice(&(m.cells.len() as u32).to_le_bytes());
    let mut body = Vec::with_capacity(m.cells.len() * cell_bytes(m.classes.len(), m.conditions.len(), bands));
    for c in &m.cells {
        encode_cell(c, m.classes.len(), m.conditions.len(), &mut body);
        body.extend_from_slice(&c.spectrum[..bands]);
    }
    if compress {
        let mut encoder = DeflateEncoder::new(Vec::with_capacity(body.len() / 2), Compression::fast());
        encoder.write_all(&body).expect("writing to memory");
        body = encoder.finish().expect("writing to memory");
    }
    out.extend_from_slice(&(body.len() as u32).to_le_bytes());
    out.extend_from_slice(&body);
}

fn quantise(p: f32) -> u16 {
    (p.clamp(0.0, 1.0) * 65535.0).round() as u16
}

fn encode_cell(c: &EvidenceCell, classes: usize, conditions: usize, out: &mut Vec<u8>) {
    out.extend_from_slice(&c.gx.to_le_bytes());
    out.extend_from_slice(&c.gy.to_le_bytes());
    for p in c.class_probs[..classes].iter().chain(&c.condition_probs[..conditions]) {
        out.extend_from_slice(&quantise(*p).to_le_bytes());
    }
    for v in [c.friction_mean, c.friction_std, c.evidence, c.measured_evidence] {
        out.extend_from_slice(&v.to_le_bytes());
    }
    for v in [c.observed_age_ms, c.measured_age_ms, c.observations, c.measurements] {
        out.extend_from_slice(&v.to_le_bytes());
    }
    out.extend_from_slice(&[c.class_id, c.condition_id, c.provenance, c.flags]);
}

/// A cursor over bytes that refuses to read past their end.
struct Reader<'a> {
    bytes: &'a [u8],
    at: usize,
}

impl<'a> Reader<'a> {
    fn take(&mut self, n: usize) -> Result<&'a [u8], WireError> {
        let end = self.at.checked_add(n).filter(|e| *e <= self.bytes.len()).ok_or(WireError::Truncated(self.at))?;
        let out = &self.bytes[self.at..end];
        self.at = end;
        Ok(out)
    }

    fn array<const N: usize>(&mut self) -> Result<[u8; N], WireError> {
        Ok(self.take(N)?.try_into().expect("took N bytes"))
    }

    fn u8(&mut self) -> Result<u8, WireError> {
        Ok(self.take(1)?[0])
    }

    fn u16(&mut self) -> Result<u16, WireError> {
        self.array().map(u16::from_le_bytes)
    }

    fn u32(&mut self) -> Result<u32, WireError> {
        self.array().map(u32::from_le_bytes)
    }

    fn i32(&mut self) -> Result<i32, WireError> {
        self.array().map(i32::from_le_bytes)
    }

    fn u64(&mut self) -> Result<u64, WireError> {
        self.array().map(u64::from_le_bytes)
    }

    fn f32(&mut self) -> Result<f32, WireError> {
        self.array().map(f32::from_le_bytes)
    }

    fn name(&mut self) -> Result<String, WireError> {
        let len = self.u8()? as usize;
        if len > MAX_NAME {
            return Err(WireError::Limit("a name is longer than 24 bytes"));
        }
        String::from_utf8(self.take(len)?.to_vec()).map_err(|_| WireError::Name)
    }
}

/// Decodes one message; a deflated body may inflate to at most the announced cells' size.
pub fn decode(bytes: &[u8]) -> Result<Message, WireError> {
    let mut r = Reader { bytes, at: 0 };
    if r.array::<4>().ok() != Some(MAGIC) {
        return Err(WireError::Magic);
    }
    let version = r.u16()?;
    if version != VERSION {
        return Err(WireError::Version(version));
    }
    let kind = match r.u8()? {
        0 => EvidenceKind::Update,
        1 => EvidenceKind::Keyframe,
        k => return Err(WireError::Kind(k)),
    };
    let flags = r.u8()?;
    if flags & !(FLAG_DEFLATE | FLAG_SPECTRA) != 0 {
        return Err(WireError::Flags(flags));
    }
    let (epoch, sequence, part, parts) = (r.u64()?, r.u64()?, r.u16()?, r.u16()?);
    let (counter, resolution) = (r.u32()?, r.f32()?);
    if parts == 0 || part >= parts {
        return Err(WireError::Limit("the part is not below the part count"));
    }
    let (class_count, condition_count) = (r.u8()? as usize, r.u8()? as usize);
    if class_count > MAX_CLASSES || condition_count > MAX_CONDITIONS {
        return Err(WireError::Limit("more classes or conditions than the contract holds"));
    }
    let classes = (0..class_count).map(|_| r.name()).collect::<Result<Vec<_>, _>>()?;
    let conditions = (0..condition_count).map(|_| r.name()).collect::<Result<Vec<_>, _>>()?;
    let bands = if flags & FLAG_SPECTRA != 0 { r.u8()? as usize } else { 0 };
    if flags & FLAG_SPECTRA != 0 && !(1..=MAX_BANDS).contains(&bands) {
        return Err(WireError::Limit("a band count outside 1 to 64"));
    }
    let cell_count = r.u32()?;
    if cell_count > MAX_CELLS {
        return Err(WireError::Limit("more cells than a message may carry"));
    }
    let body_len = r.u32()? as usize;
    let raw = r.take(body_len)?;
    if r.at != bytes.len() {
        return Err(WireError::Trailing(bytes.len() - r.at));
    }
    let want = cell_count as usize * cell_bytes(class_count, condition_count, bands);
    let inflated;
    let body = if flags & FLAG_DEFLATE != 0 {
        let mut out = Vec::with_capacity(want);
        // One byte past the announced size tells a body that inflates to more.
        DeflateDecoder::new(raw).take(want as u64 + 1).read_to_end(&mut out).map_err(|_| WireError::Inflate)?;
        inflated = out;
        &inflated[..]
    } else {
        raw
    };
    if body.len() != want {
        return Err(if flags & FLAG_DEFLATE != 0 { WireError::Inflate } else { WireError::Truncated(r.at) });
    }
    let mut b = Reader { bytes: body, at: 0 };
    let cells =
        (0..cell_count).map(|_| decode_cell(&mut b, class_count, condition_count, bands)).collect::<Result<_, _>>()?;
    Ok(Message { kind, epoch, sequence, part, parts, counter, resolution, classes, conditions, bands, cells })
}

fn decode_cell(r: &mut Reader<'_>, classes: usize, conditions: usize, bands: usize) -> Result<EvidenceCell, WireError> {
    let mut c = EvidenceCell { gx: r.i32()?, gy: r.i32()?, ..EvidenceCell::default() };
    for p in c.class_probs[..classes].iter_mut().chain(&mut c.condition_probs[..conditions]) {
        *p = f32::from(r.u16()?) / 65535.0;
    }
    renormalise(&mut c.class_probs[..classes]);
    renormalise(&mut c.condition_probs[..conditions]);
    (c.friction_mean, c.friction_std, c.evidence, c.measured_evidence) = (r.f32()?, r.f32()?, r.f32()?, r.f32()?);
    (c.observed_age_ms, c.measured_age_ms, c.observations, c.measurements) = (r.u32()?, r.u32()?, r.u32()?, r.u32()?);
    let [class_id, condition_id, provenance, flags] = r.array()?;
    (c.class_id, c.condition_id, c.provenance, c.flags) = (class_id, condition_id, provenance, flags);
    c.spectrum[..bands].copy_from_slice(r.take(bands)?);
    Ok(c)
}

/// Scales quantised probabilities back to a sum of 1 (all-zero stays zero).
fn renormalise(p: &mut [f32]) {
    let sum: f32 = p.iter().sum();
    if sum > 0.0 {
        p.iter_mut().for_each(|v| *v /= sum);
    }
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;

    /// A keyframe message of `cells` cells with three classes and three conditions.
    pub(crate) fn message(cells: usize) -> Message {
        let cells = (0..cells)
            .map(|i| {
                let mut c = EvidenceCell {
                    gx: i as i32 - 40,
                    gy: -(i as i32),
                    friction_mean: 0.3 + i as f32 * 1e-3,
                    friction_std: 0.05,
                    evidence: 3.5,
                    measured_evidence: (i % 3) as f32,
                    observed_age_ms: 120,
                    measured_age_ms: if i % 3 == 0 { terraspec_ipc::evidence::NEVER } else { 40 },
                    observations: 7,
                    measurements: (i % 3) as u32,
                    class_id: 1,
                    condition_id: 2,
                    provenance: 3,
                    flags: 0,
                    ..EvidenceCell::default()
                };
                c.class_probs[..3].copy_from_slice(&[0.2, 0.7, 0.1]);
                c.condition_probs[..3].copy_from_slice(&[0.1, 0.1, 0.8]);
                c
            })
            .collect();
        Message {
            kind: EvidenceKind::Keyframe,
            epoch: 1_766_000_000_000_000_000,
            sequence: 42,
            part: 1,
            parts: 3,
            counter: 17,
            resolution: 0.25,
            classes: vec!["grass".into(), "asphalt".into(), "gravel".into()],
            conditions: vec!["dry".into(), "wet".into(), "icy".into()],
            bands: 0,
            cells,
        }
    }

    /// [`message`] with a 5-band spectrum in every cell.
    pub(crate) fn spectral_message(cells: usize) -> Message {
        let mut m = message(cells);
        for (i, c) in m.cells.iter_mut().enumerate() {
            c.spectrum[..5].copy_from_slice(&[10, 60, 120 + i as u8, 200, 255]);
        }
        Message { bands: 5, ..m }
    }

    fn assert_close(a: &Message, b: &Message) {
        assert_eq!(
            (a.kind, a.epoch, a.sequence, a.part, a.parts, a.counter, a.bands),
            (b.kind, b.epoch, b.sequence, b.part, b.parts, b.counter, b.bands)
        );
        assert_eq!((&a.classes, &a.conditions, a.cells.len()), (&b.classes, &b.conditions, b.cells.len()));
        for (x, y) in a.cells.iter().zip(&b.cells) {
            for (p, q) in
                x.class_probs.iter().zip(&y.class_probs).chain(x.condition_probs.iter().zip(&y.condition_probs))
            {
                assert!((p - q).abs() < 1e-4, "{p} vs {q}");
            }
            let strip = |c: &EvidenceCell| EvidenceCell { class_probs: [0.0; 16], condition_probs: [0.0; 4], ..*c };
            assert_eq!(strip(x), strip(y));
        }
    }

    #[test]
    fn a_message_round_trips_plain_and_deflated() {
        let m = message(50);
        let mut bytes = Vec::new();
        for compress in [false, true] {
            encode(&m, compress, &mut bytes);
            assert_close(&decode(&bytes).unwrap(), &m);
        }
        let mut plain = Vec::new();
        encode(&m, false, &mut plain);
        assert!(bytes.len() < plain.len() / 2, "deflated {} of {}", bytes.len(), plain.len());
        // 38 fixed header bytes, 33 of names, the cell count and body length, the cells.
        assert_eq!(plain.len(), 38 + 33 + 8 + 50 * cell_bytes(3, 3, 0));
    }

    #[test]
    fn spectra_round_trip_and_a_message_without_them_does_not_send_them() {
        let m = spectral_message(20);
        let mut bytes = Vec::new();
        for compress in [false, true] {
            encode(&m, compress, &mut bytes);
            let back = decode(&bytes).unwrap();
            assert_close(&back, &m);
            assert_eq!(back.cells[3].spectrum[..6], [10, 60, 123, 200, 255, 0]);
        }
        encode(&m, false, &mut bytes);
        // One band-count byte and five bytes a cell more.
        assert_eq!(bytes.len(), 38 + 33 + 1 + 8 + 20 * cell_bytes(3, 3, 5));
        // Bands off: the cells' spectra stay home, and the bytes are a spectra-free message's.
        let mut off = Vec::new();
        encode(&Message { bands: 0, ..m.clone() }, false, &mut off);
        let mut plain = Vec::new();
        encode(&message(20), false, &mut plain);
        assert_eq!(off, plain);
        assert_eq!(decode(&off).unwrap().cells[3].spectrum, [0; MAX_BANDS]);
        // A band count of 0 or beyond the contract behind the spectra flag is refused.
        let at = 38 + 33;
        for bad in [0u8, 65] {
            let mut b = bytes.clone();
            b[at] = bad;
            assert_eq!(decode(&b), Err(WireError::Limit("a band count outside 1 to 64")));
        }
    }

    #[test]
    fn every_truncation_and_every_flipped_header_byte_is_an_error_not_a_panic() {
        let mut bytes = Vec::new();
        encode(&message(4), false, &mut bytes);
        for len in 0..bytes.len() {
            assert!(decode(&bytes[..len]).is_err(), "a message cut at {len} decoded");
        }
        let mut longer = bytes.clone();
        longer.push(0);
        assert_eq!(decode(&longer), Err(WireError::Trailing(1)));
        for at in 0..60 {
            let mut b = bytes.clone();
            b[at] ^= 0xff;
            let _ = decode(&b);
        }
        let mut b = bytes.clone();
        b[4] = 2;
        assert_eq!(decode(&b), Err(WireError::Version(2)));
    }

    /// A small seeded generator (xorshift64*), so the fuzz run is the same every time.
    pub(crate) struct Rng(pub(crate) u64);

    impl Rng {
        pub(crate) fn next(&mut self) -> u64 {
            self.0 ^= self.0 >> 12;
            self.0 ^= self.0 << 25;
            self.0 ^= self.0 >> 27;
            self.0.wrapping_mul(0x2545_f491_4f6c_dd1d)
        }

        pub(crate) fn below(&mut self, n: usize) -> usize {
            (self.next() % n as u64) as usize
        }
    }

    #[test]
    fn ten_thousand_mutated_messages_decode_or_fail_cleanly_and_every_decoded_cell_is_judged() {
        let mut rng = Rng(0x7e55_ec7a);
        let (mut plain, mut packed) = (Vec::new(), Vec::new());
        encode(&message(6), false, &mut plain);
        encode(&spectral_message(6), true, &mut packed);
        let (mut refused, mut decoded, mut cells_refused) = (0, 0, 0);
        for i in 0..10_000 {
            let original = if i % 2 == 0 { &plain } else { &packed };
            let mut b = original.clone();
            // A message of another length than the one encoded can never be well formed.
            let mut resized = false;
            match rng.below(4) {
                // Flip bytes anywhere.
                0 => {
                    for _ in 0..1 + rng.below(8) {
                        let at = rng.below(b.len());
                        b[at] ^= 1 << rng.below(8);
                    }
                }
                // Cut it short or pad it.
                1 => {
                    let len = rng.below(b.len() + 16);
                    b.resize(len, rng.next() as u8);
                    resized = len != original.len();
                }
                // Overwrite a header field with a random word.
                2 => {
                    let at = rng.below(40);
                    let word = rng.next().to_le_bytes();
                    b[at..at + 4].copy_from_slice(&word[..4]);
                }
                // Random bytes behind a valid magic and version.
                _ => {
                    let len = rng.below(400);
                    b = (0..len).map(|_| rng.next() as u8).collect();
                    if b.len() >= 6 {
                        b[..4].copy_from_slice(&MAGIC);
                        b[4..6].copy_from_slice(&VERSION.to_le_bytes());
                    }
                }
            }
            match decode(&b) {
                Err(_) => refused += 1,
                Ok(m) => {
                    assert!(!resized, "a message cut or padded to {} bytes decoded", b.len());
                    decoded += 1;
                    let (k, c) = (m.classes.len(), m.conditions.len());
                    cells_refused += m.cells.iter().filter(|cell| !cell.validate(k, c, m.bands)).count();
                }
            }
        }
        assert_eq!(refused + decoded, 10_000);
        // Most mutations break the message; a flipped bit inside a cell leaves a well-formed
        // message whose cell the daemon's own check refuses.
        assert!(refused > 5_000, "only {refused} of 10,000 mutated messages were refused");
        assert!(decoded > 0 && cells_refused > 0, "{decoded} decoded, {cells_refused} cells refused");
    }

    #[test]
    fn a_body_that_inflates_beyond_its_announced_size_is_refused() {
        let m = message(4);
        let mut bytes = Vec::new();
        encode(&m, true, &mut bytes);
        // The cell count follows the 38 fixed header bytes and the names.
        let names: usize = m.classes.iter().chain(&m.conditions).map(|n| 1 + n.len()).sum();
        let count_at = 38 + names;
        assert_eq!(bytes[count_at..count_at + 4], 4u32.to_le_bytes());
        bytes[count_at..count_at + 4].copy_from_slice(&3u32.to_le_bytes());
        assert_eq!(decode(&bytes), Err(WireError::Inflate));
    }
}
