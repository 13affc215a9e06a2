//! CDR (OMG XCDR1, plain CDR as ROS 2 sends it): a 4-byte encapsulation header, then
//! every primitive aligned to its own size counted from the end of that header; strings as
//! a u32 length that counts their NUL, sequences as a u32 count. The writer emits little
//! endian; the reader takes either byte order and checks every length against the bytes
//! left before it reads or allocates anything.

/// Encapsulation header of little-endian plain CDR.
const CDR_LE: [u8; 4] = [0x00, 0x01, 0x00, 0x00];
/// Encapsulation header of big-endian plain CDR.
const CDR_BE: [u8; 4] = [0x00, 0x00, 0x00, 0x00];

macro_rules! write_num {
    ($name:ident, $ty:ty) => {
        #[doc = concat!("A `", stringify!($ty), "`, aligned to its size.")]
        pub fn $name(&mut self, v: $ty) {
            self.align(std::mem::size_of::<$ty>());
            self.buf.extend_from_slice(&v.to_le_bytes());
        }
    };
}

/// Builds one CDR message.
#[derive(Debug, Clone)]
pub struct CdrWriter {
    buf: Vec<u8>,
}

impl Default for CdrWriter {
    fn default() -> Self {
        CdrWriter::with_capacity(256)
    }
}

impl CdrWriter {
    /// A writer with room for `capacity` bytes, its encapsulation header written.
    pub fn with_capacity(capacity: usize) -> CdrWriter {
        let mut buf = Vec::with_capacity(capacity.max(4));
        buf.extend_from_slice(&CDR_LE);
        CdrWriter { buf }
    }

    fn align(&mut self, n: usize) {
        let offset = self.buf.len() - 4;
        let pad = (n - offset % n) % n;
        self.buf.resize(self.buf.len() + pad, 0);
    }

    /// A `uint8` (also `bool`, `byte`).
    #[cfg(test)]
    pub fn u8(&mut self, v: u8) {
        self.buf.push(v);
    }

    write_num!(u16, u16);
    write_num!(u32, u32);
    write_num!(i32, i32);
    write_num!(f32, f32);
    write_num!(f64, f64);

    /// A sequence's element count.
    pub fn count(&mut self, n: usize) {
        self.u32(u32::try_from(n).expect("a sequence of at most u32::MAX elements"));
    }

    /// A `string`.
    pub fn string(&mut self, s: &str) {
        self.count(s.len() + 1);
        self.buf.extend_from_slice(s.as_bytes());
        self.buf.push(0);
    }

    /// A `float32[]`.
    pub fn f32_seq(&mut self, values: &[f32]) {
        self.count(values.len());
        self.buf.reserve(values.len() * 4);
        for v in values {
            self.buf.extend_from_slice(&v.to_le_bytes());
        }
    }

    /// A `uint8[]` / `int8[]` / `byte[]` from its bytes.
    pub fn bytes(&mut self, values: &[u8]) {
        self.count(values.len());
        self.buf.extend_from_slice(values);
    }

    /// A `float64[N]` (no count).
    pub fn f64_array(&mut self, values: &[f64]) {
        for v in values {
            self.f64(*v);
        }
    }

    /// The message.
    pub fn finish(self) -> Vec<u8> {
        self.buf
    }
}

/// Why a CDR message was refused.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
pub enum CdrError {
    /// Shorter than its encapsulation header, or not plain CDR.
    #[error("not a plain CDR encapsulation")]
    Encapsulation,
    /// A field ran past the end.
    #[error("truncated")]
    Truncated,
    /// A length larger than the bytes left (or than the caller allows).
    #[error("a length exceeds the message")]
    Length,
    /// A string without its NUL or not UTF-8.
    #[error("a malformed string")]
    String,
    /// Bytes left over after the message.
    #[error("trailing bytes")]
    Trailing,
}

/// Reads one CDR message.
#[derive(Debug, Clone)]
pub struct CdrReader<'a> {
    bytes: &'a [u8],
    pos: usize,
    big_endian: bool,
}

macro_rules! read_num {
    ($name:ident, $ty:ty) => {
        #[doc = concat!("A `", stringify!($ty), "`.")]
        pub fn $name(&mut self) -> Result<$ty, CdrError> {
            const N: usize = std::mem::size_of::<$ty>();
            let raw: [u8; N] = self.take_aligned(N)?.try_into().map_err(|_| CdrError::Truncated)?;
            Ok(if self.big_endian { <$ty>::from_be_bytes(raw) } else { <$ty>::from_le_bytes(raw) })
        }
    };
}

impl<'a> CdrReader<'a> {
    /// Checks the encapsulation header of `bytes`.
    pub fn new(bytes: &'a [u8]) -> Result<CdrReader<'a>, CdrError> {
        let header: [u8; 4] = bytes.get(..4).and_then(|h| h.try_into().ok()).ok_or(CdrError::Encapsulation)?;
        let big_endian = match header[..2] {
            [a, b] if [a, b] == CDR_LE[..2] => false,
            [a, b] if [a, b] == CDR_BE[..2] => true,
            _ => return Err(CdrError::Encapsulation),
        };
        Ok(CdrReader { bytes, pos: 4, big_endian })
    }

    fn take_aligned(&mut self, n: usize) -> Result<&'a [u8], CdrError> {
        let offset = self.pos - 4;
        self.pos += (n - offset % n) % n;
        self.take(n)
    }

    fn take(&mut self, n: usize) -> Result<&'a [u8], CdrError> {
        let end = self.pos.checked_add(n).ok_or(CdrError::Length)?;
        let slice = self.bytes.get(self.pos..end).ok_or(CdrError::Truncated)?;
        self.pos = end;
        Ok(slice)
    }

    read_num!(u32, u32);
    read_num!(i32, i32);
    read_num!(f64, f64);
    // Only the definition-driven decoder of the tests reads these.
    #[cfg(test)]
    read_num!(u16, u16);
    #[cfg(test)]
    read_num!(f32, f32);

    /// A `uint8` (also `bool`, `byte`).
    pub fn u8(&mut self) -> Result<u8, CdrError> {
        Ok(self.take(1)?[0])
    }

    /// A sequence count of elements of `element_size` bytes (at least 1 for variable
    /// elements), refused when the bytes left cannot hold that many.
    pub fn count(&mut self, element_size: usize) -> Result<usize, CdrError> {
        let n = self.u32()? as usize;
        if n.saturating_mul(element_size.max(1)) > self.bytes.len() - self.pos {
            return Err(CdrError::Length);
        }
        Ok(n)
    }

    /// A `string`.
    pub fn string(&mut self) -> Result<&'a str, CdrError> {
        let n = self.count(1)?;
        let raw = self.take(n)?;
        let (last, text) = raw.split_last().ok_or(CdrError::String)?;
        if *last != 0 {
            return Err(CdrError::String);
        }
        std::str::from_utf8(text).map_err(|_| CdrError::String)
    }

    /// A `uint8[]` as a slice of the message.
    pub fn bytes(&mut self) -> Result<&'a [u8], CdrError> {
        let n = self.count(1)?;
        self.take(n)
    }

    /// A `float64[]`.
    pub fn f64_seq(&mut self) -> Result<Vec<f64>, CdrError> {
        let n = self.count(8)?;
        (0..n).map(|_| self.f64()).collect()
    }

    /// A `float64[N]`.
    pub fn f64_array<const N: usize>(&mut self) -> Result<[f64; N], CdrError> {
        let mut out = [0.0; N];
        for v in &mut out {
            *v = self.f64()?;
        }
        Ok(out)
    }

    /// Checks nothing is left but the alignment padding a sender may add (under 8 bytes).
    pub fn finish(self) -> Result<(), CdrError> {
        if self.bytes.len() - self.pos < 8 {
            Ok(())
        } else {
            Err(CdrError::Trailing)
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn values_round_trip_aligned_from_the_header() {
        let mut w = CdrWriter::default();
        w.u8(7);
        w.f64(1.5); // 7 bytes of padding first
        w.string("map");
        w.u16(3);
        w.f32_seq(&[1.0, f32::NAN]);
        let bytes = w.finish();
        assert_eq!(&bytes[..4], &CDR_LE);
        assert_eq!(bytes.len(), 4 + 1 + 7 + 8 + 4 + 4 + 2 + 2 + 4 + 8);
        let mut r = CdrReader::new(&bytes).unwrap();
        assert_eq!(r.u8().unwrap(), 7);
        assert_eq!(r.f64().unwrap(), 1.5);
        assert_eq!(r.string().unwrap(), "map");
        assert_eq!(r.u16().unwrap(), 3);
        assert_eq!(r.count(4).unwrap(), 2);
        assert_eq!(r.f32().unwrap(), 1.0);
        assert!(r.f32().unwrap().is_nan());
        r.finish().unwrap();
    }

    #[test]
    fn big_endian_messages_read_too() {
        let bytes = [0, 0, 0, 0, 0, 0, 0, 2, 0, 0, 0, 0, 0x3f, 0xf8, 0, 0, 0, 0, 0, 0];
        let mut r = CdrReader::new(&bytes).unwrap();
        assert_eq!(r.u32().unwrap(), 2);
        assert_eq!(r.f64().unwrap(), 1.5);
    }

    #[test]
    fn lies_about_lengths_are_refused_before_anything_is_allocated() {
        let mut w = CdrWriter::default();
        w.u32(u32::MAX);
        let bytes = w.finish();
        assert_eq!(CdrReader::new(&bytes).unwrap().bytes(), Err(CdrError::Length));
        assert_eq!(CdrReader::new(&bytes).unwrap().f64_seq(), Err(CdrError::Length));
        assert_eq!(CdrReader::new(&bytes).unwrap().string(), Err(CdrError::Length));
        assert_eq!(CdrReader::new(&[0, 1]).unwrap_err(), CdrError::Encapsulation);
        assert_eq!(CdrReader::new(&[0, 7, 0, 0]).unwrap_err(), CdrError::Encapsulation);
        let mut w = CdrWriter::default();
        w.count(2);
        w.u8(b'a');
        w.u8(b'b');
        let no_nul = w.finish();
        assert_eq!(CdrReader::new(&no_nul).unwrap().string(), Err(CdrError::String));
        let mut r = CdrReader::new(&[0, 1, 0, 0, 1]).unwrap();
        assert_eq!(r.u32(), Err(CdrError::Truncated));
    }
}
