//! CDR as ROS 2 puts it on the wire and in bags (XCDR1, "plain" CDR): a
//! 4-byte encapsulation header (`00 00` big endian, `00 01` little endian,
//! then two option bytes), then the fields in order, each primitive
//! aligned to its own size counted from the first byte after the header.
//! Strings are a u32 length that counts a terminating NUL, then the bytes
//! and the NUL; sequences a u32 count, then the elements; fixed arrays
//! only their elements.
//!
//! The reader checks every length against the bytes left before it
//! slices, and allocates nothing itself: a payload is input from outside
//! (a bag, the bus), and a damaged one must give an error, not a panic
//! or an allocation sized by a garbage count.

/// Why a payload could not be decoded.
#[derive(Clone, Debug, PartialEq, Eq, thiserror::Error)]
#[non_exhaustive]
pub enum CdrError {
    /// Shorter than the 4-byte encapsulation header.
    #[error("{0} bytes: shorter than the CDR encapsulation header")]
    NoHeader(usize),
    /// An encapsulation other than plain CDR (XCDR2, parameter lists).
    #[error("encapsulation {0:02x} {1:02x} is not plain CDR (00 00 or 00 01)")]
    Encapsulation(u8, u8),
    /// A field runs past the end of the payload.
    #[error("byte {offset}: {what} needs {need} bytes, {left} left")]
    Truncated {
        /// Offset from the start of the payload (header included).
        offset: usize,
        /// The field.
        what: &'static str,
        /// Bytes the field needs (alignment included).
        need: usize,
        /// Bytes left.
        left: usize,
    },
    /// A string without its terminating NUL, or not UTF-8.
    #[error("byte {offset}: {what} is not a NUL-terminated UTF-8 string")]
    BadString {
        /// Offset of its length.
        offset: usize,
        /// The field.
        what: &'static str,
    },
    /// Decoded, but the message does not make sense (a size that does
    /// not match its data, an encoding isfm does not read).
    #[error("{0}")]
    Invalid(String),
}

/// Where a CDR reader's payload starts after the encapsulation header.
const HEADER: usize = 4;

/// Reads CDR fields off a payload in order.
pub struct CdrReader<'a> {
    /// The payload after the encapsulation header: alignment counts from
    /// its first byte.
    body: &'a [u8],
    pos: usize,
    little: bool,
}

impl<'a> CdrReader<'a> {
    /// A reader of `payload` (the encapsulation header included).
    pub fn new(payload: &'a [u8]) -> Result<CdrReader<'a>, CdrError> {
        let (a, b) = match payload {
            [a, b, _, _, ..] => (*a, *b),
            _ => return Err(CdrError::NoHeader(payload.len())),
        };
        let little = match (a, b) {
            (0, 0) => false,
            (0, 1) => true,
            _ => return Err(CdrError::Encapsulation(a, b)),
        };
        Ok(CdrReader {
            body: &payload[HEADER..],
            pos: 0,
            little,
        })
    }

    /// Whether the payload is little endian.
    pub fn little_endian(&self) -> bool {
        self.little
    }

    /// Bytes not yet read.
    pub fn remaining(&self) -> usize {
        self.body.len() - self.pos
    }

    /// The next `n` bytes after padding to `align`.
    fn take(&mut self, align: usize, n: usize, what: &'static str) -> Result<&'a [u8], CdrError> {
        let pad = (align - self.pos % align) % align;
        let left = self.remaining();
        let need = pad.saturating_add(n);
        if need > left {
            return Err(CdrError::Truncated {
                offset: HEADER + self.pos,
                what,
                need,
                left,
            });
        }
        let start = self.pos + pad;
        self.pos = start + n;
        Ok(&self.body[start..start + n])
    }

    fn array<const N: usize>(&mut self, what: &'static str) -> Result<[u8; N], CdrError> {
        let mut a = [0u8; N];
        a.copy_from_slice(self.take(N, N, what)?);
        if !self.little {
            a.reverse();
        }
        Ok(a)
    }

    /// A `uint8` (or `bool`, `char`).
    pub fn u8(&mut self, what: &'static str) -> Result<u8, CdrError> {
        Ok(self.take(1, 1, what)?[0])
    }

    /// A `uint32`.
    pub fn u32(&mut self, what: &'static str) -> Result<u32, CdrError> {
        self.array(what).map(u32::from_le_bytes)
    }

    /// An `int32`.
    pub fn i32(&mut self, what: &'static str) -> Result<i32, CdrError> {
        self.array(what).map(i32::from_le_bytes)
    }

    /// A `float64`.
    pub fn f64(&mut self, what: &'static str) -> Result<f64, CdrError> {
        self.array(what).map(f64::from_le_bytes)
    }

    /// A fixed array `float64[N]`.
    pub fn f64s<const N: usize>(&mut self, what: &'static str) -> Result<[f64; N], CdrError> {
        let mut out = [0.0; N];
        for v in &mut out {
            *v = self.f64(what)?;
        }
        Ok(out)
    }

    /// A `string`: borrowed, without its NUL. A length of 0 (some
    /// writers' empty string) is the empty string.
    pub fn string(&mut self, what: &'static str) -> Result<&'a str, CdrError> {
        let offset = HEADER + self.pos;
        let n = self.u32(what)? as usize;
        if n == 0 {
            return Ok("");
        }
        let bytes = self.take(1, n, what)?;
        match bytes.split_last() {
            Some((0, text)) => {
                std::str::from_utf8(text).map_err(|_| CdrError::BadString { offset, what })
            }
            _ => Err(CdrError::BadString { offset, what }),
        }
    }

    /// A `sequence<uint8>` (`uint8[]`): borrowed.
    pub fn bytes(&mut self, what: &'static str) -> Result<&'a [u8], CdrError> {
        let n = self.u32(what)? as usize;
        self.take(1, n, what)
    }
}

/// Writes CDR fields in order: the little-endian encapsulation header,
/// then each field aligned as [`CdrReader`] reads it.
#[derive(Clone, Debug)]
pub struct CdrWriter {
    out: Vec<u8>,
}

impl Default for CdrWriter {
    fn default() -> Self {
        CdrWriter {
            out: vec![0, 1, 0, 0],
        }
    }
}

impl CdrWriter {
    fn pad(&mut self, align: usize) {
        let pos = self.out.len() - HEADER;
        let pad = (align - pos % align) % align;
        self.out.resize(self.out.len() + pad, 0);
    }

    /// A `uint8`.
    pub fn u8(&mut self, v: u8) {
        self.out.push(v);
    }

    /// A `uint32`.
    pub fn u32(&mut self, v: u32) {
        self.pad(4);
        self.out.extend_from_slice(&v.to_le_bytes());
    }

    /// An `int32`.
    pub fn i32(&mut self, v: i32) {
        self.pad(4);
        self.out.extend_from_slice(&v.to_le_bytes());
    }

    /// A `float64`.
    pub fn f64(&mut self, v: f64) {
        self.pad(8);
        self.out.extend_from_slice(&v.to_le_bytes());
    }

    /// Consecutive `float64`s (a fixed array or a small struct of them).
    pub fn f64s(&mut self, v: &[f64]) {
        for &x in v {
            self.f64(x);
        }
    }

    /// A `string` (length with its NUL).
    pub fn string(&mut self, s: &str) {
        self.u32(u32::try_from(s.len() + 1).unwrap_or(u32::MAX));
        self.out.extend_from_slice(s.as_bytes());
        self.out.push(0);
    }

    /// A `sequence<uint8>`.
    pub fn bytes(&mut self, b: &[u8]) {
        self.u32(u32::try_from(b.len()).unwrap_or(u32::MAX));
        self.out.extend_from_slice(b);
    }

    /// The payload, header included.
    pub fn finish(self) -> Vec<u8> {
        self.out
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// `u8 1, u32 2, f64 3.0, string "ab", u8[] [7, 8]` in either byte
    /// order, laid out by hand.
    fn sample(little: bool) -> Vec<u8> {
        let mut p = vec![0, u8::from(little), 0, 0];
        let u32b = |v: u32| {
            if little {
                v.to_le_bytes()
            } else {
                v.to_be_bytes()
            }
        };
        p.push(1); // u8 at 0
        p.extend_from_slice(&[0, 0, 0]); // pad to 4
        p.extend_from_slice(&u32b(2)); // u32 at 4
        let f = if little {
            3.0f64.to_le_bytes()
        } else {
            3.0f64.to_be_bytes()
        };
        p.extend_from_slice(&f); // f64 at 8, already aligned
        p.extend_from_slice(&u32b(3)); // string length at 16
        p.extend_from_slice(b"ab\0");
        p.push(0); // pad to 24
        p.extend_from_slice(&u32b(2));
        p.extend_from_slice(&[7, 8]);
        p
    }

    fn read(p: &[u8]) -> Result<(u8, u32, f64, String, Vec<u8>), CdrError> {
        let mut r = CdrReader::new(p)?;
        Ok((
            r.u8("a")?,
            r.u32("b")?,
            r.f64("c")?,
            r.string("d")?.to_owned(),
            r.bytes("e")?.to_vec(),
        ))
    }

    #[test]
    fn both_byte_orders_decode_with_alignment_after_the_header() {
        for little in [true, false] {
            let got = read(&sample(little)).expect("decodes");
            assert_eq!(got, (1, 2, 3.0, "ab".to_owned(), vec![7, 8]), "{little}");
        }
    }

    #[test]
    fn the_writer_lays_fields_out_as_by_hand() {
        let mut w = CdrWriter::default();
        w.u8(1);
        w.u32(2);
        w.f64(3.0);
        w.string("ab");
        w.bytes(&[7, 8]);
        assert_eq!(w.finish(), sample(true));
    }

    #[test]
    fn every_truncation_is_an_error_not_a_panic() {
        for little in [true, false] {
            let p = sample(little);
            for cut in 0..p.len() {
                assert!(read(&p[..cut]).is_err(), "cut at {cut}");
            }
        }
        assert_eq!(CdrReader::new(&[0, 1]).err(), Some(CdrError::NoHeader(2)));
        assert!(matches!(
            CdrReader::new(&[0, 7, 0, 0]).err(),
            Some(CdrError::Encapsulation(0, 7))
        ));
    }

    #[test]
    fn a_huge_claimed_length_is_refused_before_any_allocation() {
        let mut p = vec![0, 1, 0, 0];
        p.extend_from_slice(&u32::MAX.to_le_bytes());
        let mut r = CdrReader::new(&p).expect("header");
        let e = r.bytes("data").expect_err("claims 4 GiB");
        assert!(matches!(e, CdrError::Truncated { need, .. } if need == u32::MAX as usize));
        let mut r = CdrReader::new(&p).expect("header");
        assert!(r.string("name").is_err());
    }

    #[test]
    fn a_string_without_its_nul_is_refused() {
        let mut p = vec![0, 1, 0, 0];
        p.extend_from_slice(&2u32.to_le_bytes());
        p.extend_from_slice(b"ab");
        let mut r = CdrReader::new(&p).expect("header");
        assert_eq!(
            r.string("frame_id"),
            Err(CdrError::BadString {
                offset: 4,
                what: "frame_id"
            })
        );
    }
}
