//! Owns the CDR byte codec: XCDR1 ("plain CDR", OMG DDS-XTypes §7.4.1 version 1),
//! little-endian, as ROS 2 RMWs put on the wire and rosbag2 stores in bags.
//!
//! Rules implemented here (checked byte-for-byte against the rosbags serializer in
//! `tests/bag_interop.rs`):
//! - a 4-byte encapsulation header `00 01 00 00` (CDR_LE, options 0) starts every payload;
//! - every primitive is aligned to its own size (float64 → 8), offsets measured from the
//!   first byte *after* the header; structs add no alignment of their own;
//! - `string`: u32 length counting the trailing NUL, the UTF-8 bytes, the NUL;
//! - `T[]` (sequence): u32 element count, then the elements; `T[N]`: just the N elements.

use super::DecodeError;

/// The encapsulation header of a little-endian XCDR1 payload.
pub const ENCAPSULATION_LE: [u8; 4] = [0x00, 0x01, 0x00, 0x00];

/// Serialises fields into a CDR payload (header included).
#[derive(Debug, Clone)]
pub struct CdrWriter {
    buf: Vec<u8>,
}

impl Default for CdrWriter {
    fn default() -> Self {
        Self::with_capacity(64)
    }
}

impl CdrWriter {
    /// A writer with the encapsulation header already written and room for `cap` body bytes.
    pub fn with_capacity(cap: usize) -> Self {
        let mut buf = Vec::with_capacity(cap + 4);
        buf.extend_from_slice(&ENCAPSULATION_LE);
        Self { buf }
    }

    /// Pads with zeros so the next body offset is a multiple of `n`.
    pub fn align(&mut self, n: usize) {
        let body = self.buf.len() - 4;
        let pad = (n - body % n) % n;
        self.buf.resize(self.buf.len() + pad, 0);
    }

    /// Appends raw bytes without alignment.
    pub fn bytes(&mut self, b: &[u8]) {
        self.buf.extend_from_slice(b);
    }

    pub fn u32(&mut self, v: u32) {
        self.align(4);
        self.bytes(&v.to_le_bytes());
    }

    /// Writes a CDR string (length includes the NUL terminator).
    pub fn string(&mut self, s: &str) {
        // A length beyond u32 cannot be represented; ROS strings never get there.
        self.u32((s.len() + 1) as u32);
        self.bytes(s.as_bytes());
        self.buf.push(0);
    }

    /// The finished payload, header included.
    pub fn into_bytes(self) -> Vec<u8> {
        self.buf
    }
}

/// Reads fields from a CDR payload body (after the header), tracking the offset for errors.
#[derive(Debug, Clone)]
pub struct CdrReader<'a> {
    body: &'a [u8],
    pos: usize,
}

impl<'a> CdrReader<'a> {
    /// Checks the encapsulation header and returns a reader over the body.
    pub fn new(payload: &'a [u8]) -> Result<Self, DecodeError> {
        match payload.get(..4) {
            Some(h) if h == ENCAPSULATION_LE => Ok(Self {
                body: &payload[4..],
                pos: 0,
            }),
            Some(h) => Err(DecodeError::BadEncapsulation {
                found: [h[0], h[1], h[2], h[3]],
            }),
            None => Err(DecodeError::Truncated {
                field: "encapsulation header",
                offset: 0,
                need: 4,
                remaining: payload.len(),
            }),
        }
    }

    /// Body offset of the next byte.
    pub fn position(&self) -> usize {
        self.pos
    }

    /// Bytes left after the current position.
    pub fn remaining(&self) -> usize {
        self.body.len().saturating_sub(self.pos)
    }

    /// Skips padding so the position is a multiple of `n` (may move past the end; the next
    /// read then reports truncation).
    pub fn align(&mut self, n: usize) {
        self.pos = self.pos.div_ceil(n) * n;
    }

    /// Takes `n` bytes.
    pub fn take(&mut self, n: usize, field: &'static str) -> Result<&'a [u8], DecodeError> {
        if n > self.remaining() {
            return Err(DecodeError::Truncated {
                field,
                offset: self.pos,
                need: n,
                remaining: self.remaining(),
            });
        }
        let s = &self.body[self.pos..self.pos + n];
        self.pos += n;
        Ok(s)
    }

    /// Takes exactly `N` bytes after aligning to `N` (primitives).
    pub fn prim<const N: usize>(&mut self, field: &'static str) -> Result<[u8; N], DecodeError> {
        self.align(N);
        let s = self.take(N, field)?;
        let mut out = [0u8; N];
        out.copy_from_slice(s);
        Ok(out)
    }

    pub fn u32(&mut self, field: &'static str) -> Result<u32, DecodeError> {
        Ok(u32::from_le_bytes(self.prim::<4>(field)?))
    }

    /// Reads a sequence count and checks that `count × min_elem` bytes can still follow.
    pub fn seq_len(&mut self, field: &'static str, min_elem: usize) -> Result<usize, DecodeError> {
        let offset = {
            self.align(4);
            self.pos
        };
        let n = self.u32(field)? as usize;
        let need = n.saturating_mul(min_elem);
        if need > self.remaining() {
            return Err(DecodeError::LengthTooLarge {
                field,
                offset,
                count: n,
                remaining: self.remaining(),
            });
        }
        Ok(n)
    }

    /// Reads a CDR string. A length of 0 (no NUL at all) is accepted as "" for robustness.
    pub fn string(&mut self, field: &'static str) -> Result<String, DecodeError> {
        let offset = {
            self.align(4);
            self.pos
        };
        let n = self.u32(field)? as usize;
        if n == 0 {
            return Ok(String::new());
        }
        if n > self.remaining() {
            return Err(DecodeError::LengthTooLarge {
                field,
                offset,
                count: n,
                remaining: self.remaining(),
            });
        }
        let bytes = self.take(n, field)?;
        let (text, nul) = bytes.split_at(n - 1);
        if nul != [0] {
            return Err(DecodeError::BadString {
                field,
                offset,
                reason: "no NUL terminator",
            });
        }
        match std::str::from_utf8(text) {
            Ok(s) => Ok(s.to_owned()),
            Err(_) => Err(DecodeError::BadString {
                field,
                offset,
                reason: "not UTF-8",
            }),
        }
    }
}

/// A type that has a CDR layout: primitives, strings, sequences, fixed arrays and messages.
pub trait CdrField: Sized {
    /// The fewest bytes one value can occupy (used to reject absurd sequence counts before
    /// allocating).
    const MIN_SIZE: usize;
    fn write(&self, w: &mut CdrWriter);
    fn read(r: &mut CdrReader<'_>, field: &'static str) -> Result<Self, DecodeError>;

    /// Writes the elements of a sequence (count already written). Overridden for `u8` to
    /// copy in bulk.
    fn write_elems(items: &[Self], w: &mut CdrWriter) {
        for it in items {
            it.write(w);
        }
    }

    /// Reads `n` elements of a sequence (count already read and checked).
    fn read_elems(
        r: &mut CdrReader<'_>,
        field: &'static str,
        n: usize,
    ) -> Result<Vec<Self>, DecodeError> {
        let mut out = Vec::with_capacity(n);
        for _ in 0..n {
            out.push(Self::read(r, field)?);
        }
        Ok(out)
    }
}

macro_rules! prim {
    ($($t:ty),*) => {$(
        impl CdrField for $t {
            const MIN_SIZE: usize = std::mem::size_of::<$t>();
            fn write(&self, w: &mut CdrWriter) {
                w.align(std::mem::size_of::<$t>());
                w.bytes(&self.to_le_bytes());
            }
            fn read(r: &mut CdrReader<'_>, field: &'static str) -> Result<Self, DecodeError> {
                Ok(<$t>::from_le_bytes(r.prim::<{ std::mem::size_of::<$t>() }>(field)?))
            }
        }
    )*};
}
prim!(i8, i16, u16, i32, u32, i64, u64, f32, f64);

impl CdrField for u8 {
    const MIN_SIZE: usize = 1;
    fn write(&self, w: &mut CdrWriter) {
        w.bytes(&[*self]);
    }
    fn read(r: &mut CdrReader<'_>, field: &'static str) -> Result<Self, DecodeError> {
        Ok(r.take(1, field)?[0])
    }
    /// `uint8[]` is one `memcpy`, not a per-element loop (image payloads are megabytes).
    fn write_elems(items: &[Self], w: &mut CdrWriter) {
        w.bytes(items);
    }
    fn read_elems(
        r: &mut CdrReader<'_>,
        field: &'static str,
        n: usize,
    ) -> Result<Vec<Self>, DecodeError> {
        Ok(r.take(n, field)?.to_vec())
    }
}

/// ROS `bool`: one byte; any non-zero value reads as true (as rclcpp does).
impl CdrField for bool {
    const MIN_SIZE: usize = 1;
    fn write(&self, w: &mut CdrWriter) {
        w.bytes(&[u8::from(*self)]);
    }
    fn read(r: &mut CdrReader<'_>, field: &'static str) -> Result<Self, DecodeError> {
        Ok(r.take(1, field)?[0] != 0)
    }
}

impl CdrField for String {
    const MIN_SIZE: usize = 4;
    fn write(&self, w: &mut CdrWriter) {
        w.string(self);
    }
    fn read(r: &mut CdrReader<'_>, field: &'static str) -> Result<Self, DecodeError> {
        r.string(field)
    }
}

/// `T[]`: u32 count, then the elements.
impl<T: CdrField> CdrField for Vec<T> {
    const MIN_SIZE: usize = 4;
    fn write(&self, w: &mut CdrWriter) {
        w.u32(self.len() as u32);
        T::write_elems(self, w);
    }
    fn read(r: &mut CdrReader<'_>, field: &'static str) -> Result<Self, DecodeError> {
        let n = r.seq_len(field, T::MIN_SIZE.max(1))?;
        T::read_elems(r, field, n)
    }
}

/// `T[N]`: the N elements, no count.
impl<T: CdrField + Copy + Default, const N: usize> CdrField for [T; N] {
    const MIN_SIZE: usize = T::MIN_SIZE * N;
    fn write(&self, w: &mut CdrWriter) {
        T::write_elems(self, w);
    }
    fn read(r: &mut CdrReader<'_>, field: &'static str) -> Result<Self, DecodeError> {
        let mut out = [T::default(); N];
        for o in out.iter_mut() {
            *o = T::read(r, field)?;
        }
        Ok(out)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn alignment_is_measured_after_the_header() {
        let mut w = CdrWriter::default();
        1u8.write(&mut w);
        2.5f64.write(&mut w);
        let b = w.into_bytes();
        assert_eq!(&b[..4], &ENCAPSULATION_LE);
        assert_eq!(b.len(), 4 + 8 + 8);
        assert_eq!(b[4], 1);
        assert_eq!(&b[5..12], &[0; 7]);
        assert_eq!(f64::from_le_bytes(b[12..20].try_into().unwrap()), 2.5);
    }

    #[test]
    fn string_round_trip_and_errors() {
        let mut w = CdrWriter::default();
        "cam0".to_string().write(&mut w);
        let b = w.into_bytes();
        assert_eq!(&b[4..], &[5, 0, 0, 0, b'c', b'a', b'm', b'0', 0]);
        let mut r = CdrReader::new(&b).unwrap();
        assert_eq!(r.string("s").unwrap(), "cam0");
        // No NUL.
        let bad = [0, 1, 0, 0, 2, 0, 0, 0, b'a', b'b'];
        let e = CdrReader::new(&bad).unwrap().string("x.name").unwrap_err();
        assert!(
            matches!(
                e,
                DecodeError::BadString {
                    field: "x.name",
                    ..
                }
            ),
            "{e}"
        );
        // Not UTF-8.
        let bad = [0, 1, 0, 0, 2, 0, 0, 0, 0xff, 0];
        let e = CdrReader::new(&bad).unwrap().string("x").unwrap_err();
        assert!(e.to_string().contains("UTF-8"), "{e}");
        // Length beyond the buffer.
        let bad = [0, 1, 0, 0, 0xff, 0xff, 0, 0, b'a', 0];
        let e = CdrReader::new(&bad).unwrap().string("x").unwrap_err();
        assert!(
            matches!(e, DecodeError::LengthTooLarge { count: 65535, .. }),
            "{e}"
        );
    }

    #[test]
    fn bad_header_and_huge_sequence() {
        let e = CdrReader::new(&[0, 0, 0, 0]).unwrap_err();
        assert!(matches!(e, DecodeError::BadEncapsulation { .. }));
        let b = [0, 1, 0, 0, 0xff, 0xff, 0xff, 0x7f];
        let e = Vec::<f64>::read(&mut CdrReader::new(&b).unwrap(), "d").unwrap_err();
        assert!(matches!(
            e,
            DecodeError::LengthTooLarge {
                field: "d",
                offset: 0,
                ..
            }
        ));
    }

    #[test]
    fn u8_sequence_round_trip() {
        let v: Vec<u8> = (0..=255).collect();
        let mut w = CdrWriter::default();
        v.write(&mut w);
        let b = w.into_bytes();
        let back = Vec::<u8>::read(&mut CdrReader::new(&b).unwrap(), "data").unwrap();
        assert_eq!(back, v);
    }
}
