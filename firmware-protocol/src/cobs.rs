//! Consistent Overhead Byte Stuffing: removes every 0x00 from a frame so 0x00 can delimit frames.
//!
//! The encoding is the minimal one (no trailing 0x01 group after a full 254-byte run), as in the
//! C reference given in docs/firmware-protocol.md.

/// COBS failures.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum CobsError {
    /// The output buffer cannot hold the result.
    BufferTooSmall {
        /// Bytes the output needs (an upper bound when encoding).
        needed: usize,
        /// Bytes the output has.
        available: usize,
    },
    /// A group's code byte announces more bytes than remain in the input.
    Truncated {
        /// Offset of the offending code byte in the encoded input.
        offset: usize,
    },
    /// A 0x00 appears inside encoded data, where COBS never puts one.
    ZeroByte {
        /// Offset of the 0x00 in the encoded input.
        offset: usize,
    },
}

impl core::fmt::Display for CobsError {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        match *self {
            Self::BufferTooSmall { needed, available } => write!(
                f,
                "COBS output buffer holds {available} bytes; {needed} needed"
            ),
            Self::Truncated { offset } => write!(
                f,
                "COBS code byte at offset {offset} runs past the end of the frame"
            ),
            Self::ZeroByte { offset } => {
                write!(f, "COBS data holds a 0x00 at offset {offset}; none allowed")
            }
        }
    }
}

#[cfg(feature = "std")]
impl std::error::Error for CobsError {}

/// Upper bound of the COBS encoding of `len` bytes (one code byte per started 254-byte run).
pub const fn max_encoded_len(len: usize) -> usize {
    len + len / 254 + 1
}

/// Streaming COBS encoder writing into a caller's buffer; bytes are pushed one run at a time.
#[derive(Debug)]
pub(crate) struct Encoder<'a> {
    out: &'a mut [u8],
    code_pos: usize,
    pos: usize,
    code: u8,
    // After a full 254-byte group the next group's code byte is only opened if data follows,
    // which keeps the encoding minimal.
    pending_open: bool,
}

impl<'a> Encoder<'a> {
    /// Starts encoding into `out`.
    pub(crate) fn new(out: &'a mut [u8]) -> Result<Self, CobsError> {
        if out.is_empty() {
            return Err(CobsError::BufferTooSmall {
                needed: 1,
                available: 0,
            });
        }
        Ok(Self {
            out,
            code_pos: 0,
            pos: 1,
            code: 1,
            pending_open: false,
        })
    }

    fn put(&mut self, at: usize, b: u8) -> Result<(), CobsError> {
        let available = self.out.len();
        match self.out.get_mut(at) {
            Some(slot) => {
                *slot = b;
                Ok(())
            }
            None => Err(CobsError::BufferTooSmall {
                needed: at + 1,
                available,
            }),
        }
    }

    /// Encodes one byte.
    pub(crate) fn push(&mut self, b: u8) -> Result<(), CobsError> {
        if self.pending_open {
            self.code_pos = self.pos;
            self.pos += 1;
            self.code = 1;
            self.pending_open = false;
        }
        if b == 0 {
            self.put(self.code_pos, self.code)?;
            self.code_pos = self.pos;
            self.pos += 1;
            self.code = 1;
        } else {
            self.put(self.pos, b)?;
            self.pos += 1;
            self.code += 1;
            if self.code == 0xFF {
                self.put(self.code_pos, 0xFF)?;
                self.pending_open = true;
            }
        }
        Ok(())
    }

    /// Encodes a run of bytes.
    pub(crate) fn push_all(&mut self, bytes: &[u8]) -> Result<(), CobsError> {
        bytes.iter().try_for_each(|&b| self.push(b))
    }

    /// Closes the last group; returns the encoded length (no delimiter written).
    pub(crate) fn finish(mut self) -> Result<usize, CobsError> {
        if !self.pending_open {
            self.put(self.code_pos, self.code)?;
        }
        Ok(self.pos)
    }
}

/// COBS-encodes `src` into `dst` (no delimiter appended); returns the encoded length.
pub fn encode(src: &[u8], dst: &mut [u8]) -> Result<usize, CobsError> {
    let mut enc = Encoder::new(dst)?;
    enc.push_all(src)?;
    enc.finish()
}

/// Decodes one COBS frame (without its delimiter) into `dst`; returns the decoded length.
pub fn decode(src: &[u8], dst: &mut [u8]) -> Result<usize, CobsError> {
    let mut r = 0;
    let mut w = 0;
    while r < src.len() {
        let code = src[r];
        if code == 0 {
            return Err(CobsError::ZeroByte { offset: r });
        }
        let run = usize::from(code) - 1;
        let start = r + 1;
        let end = start + run;
        let data = src
            .get(start..end)
            .ok_or(CobsError::Truncated { offset: r })?;
        if let Some(z) = data.iter().position(|&b| b == 0) {
            return Err(CobsError::ZeroByte { offset: start + z });
        }
        let available = dst.len();
        let out = dst.get_mut(w..w + run).ok_or(CobsError::BufferTooSmall {
            needed: w + run,
            available,
        })?;
        out.copy_from_slice(data);
        w += run;
        r = end;
        if code != 0xFF && r < src.len() {
            let slot = dst.get_mut(w).ok_or(CobsError::BufferTooSmall {
                needed: w + 1,
                available,
            })?;
            *slot = 0;
            w += 1;
        }
    }
    Ok(w)
}

/// Decodes a COBS frame (without its delimiter) in place; returns the decoded length.
///
/// The decoded bytes never overtake the encoded ones still to be read, so one buffer suffices.
pub fn decode_in_place(buf: &mut [u8]) -> Result<usize, CobsError> {
    let len = buf.len();
    let mut r = 0;
    let mut w = 0;
    while r < len {
        let code = buf[r];
        if code == 0 {
            return Err(CobsError::ZeroByte { offset: r });
        }
        let run = usize::from(code) - 1;
        let start = r + 1;
        let end = start + run;
        if end > len {
            return Err(CobsError::Truncated { offset: r });
        }
        if let Some(z) = buf[start..end].iter().position(|&b| b == 0) {
            return Err(CobsError::ZeroByte { offset: start + z });
        }
        buf.copy_within(start..end, w);
        w += run;
        r = end;
        if code != 0xFF && r < len {
            // w < r here: every group consumed one code byte more than it wrote.
            buf[w] = 0;
            w += 1;
        }
    }
    Ok(w)
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    fn enc(src: &[u8]) -> ([u8; 1100], usize) {
        let mut out = [0u8; 1100];
        let n = encode(src, &mut out).unwrap();
        (out, n)
    }

    #[test]
    fn known_encodings_from_the_literature() {
        // Examples of Cheshire & Baker's COBS as tabulated on its Wikipedia page.
        let cases: [(&[u8], &[u8]); 6] = [
            (&[0x00], &[0x01, 0x01]),
            (&[0x00, 0x00], &[0x01, 0x01, 0x01]),
            (&[0x00, 0x11, 0x00], &[0x01, 0x02, 0x11, 0x01]),
            (&[0x11, 0x22, 0x00, 0x33], &[0x03, 0x11, 0x22, 0x02, 0x33]),
            (&[0x11, 0x22, 0x33, 0x44], &[0x05, 0x11, 0x22, 0x33, 0x44]),
            (&[0x11, 0x00, 0x00, 0x00], &[0x02, 0x11, 0x01, 0x01, 0x01]),
        ];
        for (raw, coded) in cases {
            let (out, n) = enc(raw);
            assert_eq!(&out[..n], coded, "encoding {raw:02x?}");
            let mut back = [0u8; 16];
            let m = decode(coded, &mut back).unwrap();
            assert_eq!(&back[..m], raw);
        }
    }

    #[test]
    fn full_254_run_has_no_trailing_group() {
        let raw: [u8; 254] = core::array::from_fn(|i| (i % 255 + 1) as u8);
        let (out, n) = enc(&raw);
        assert_eq!(n, 255);
        assert_eq!(out[0], 0xFF);
        let raw2: [u8; 255] = core::array::from_fn(|i| (i % 255 + 1) as u8);
        let (out2, n2) = enc(&raw2);
        assert_eq!(n2, 257);
        assert_eq!((out2[0], out2[255], out2[256]), (0xFF, 0x02, raw2[254]));
    }

    #[test]
    fn truncated_and_zero_inputs_are_rejected() {
        let mut dst = [0u8; 8];
        assert_eq!(
            decode(&[0x05, 1, 2], &mut dst),
            Err(CobsError::Truncated { offset: 0 })
        );
        assert_eq!(
            decode(&[0x03, 1, 0], &mut dst),
            Err(CobsError::ZeroByte { offset: 2 })
        );
        let mut buf = [0x04, 1, 2];
        assert_eq!(
            decode_in_place(&mut buf),
            Err(CobsError::Truncated { offset: 0 })
        );
    }

    #[test]
    fn small_output_buffer_is_an_error() {
        let mut out = [0u8; 3];
        assert!(matches!(
            encode(&[1, 2, 3, 4], &mut out),
            Err(CobsError::BufferTooSmall { .. })
        ));
        assert!(matches!(
            decode(&[0x05, 1, 2, 3, 4], &mut out),
            Err(CobsError::BufferTooSmall { .. })
        ));
    }

    proptest! {
        #[test]
        fn round_trip_and_bound(raw in proptest::collection::vec(any::<u8>(), 0..1040)) {
            let (out, n) = enc(&raw);
            prop_assert!(n <= max_encoded_len(raw.len()));
            prop_assert!(out[..n].iter().all(|&b| b != 0));
            let mut back = [0u8; 1100];
            let m = decode(&out[..n], &mut back).unwrap();
            prop_assert_eq!(&back[..m], &raw[..]);
            let mut inplace = out;
            let k = decode_in_place(&mut inplace[..n]).unwrap();
            prop_assert_eq!(&inplace[..k], &raw[..]);
        }

        #[test]
        fn decoders_never_panic(junk in proptest::collection::vec(any::<u8>(), 0..600)) {
            let mut dst = [0u8; 600];
            let a = decode(&junk, &mut dst).map(|n| dst[..n].to_vec());
            let mut buf = junk.clone();
            let b = decode_in_place(&mut buf).map(|n| buf[..n].to_vec());
            prop_assert_eq!(a, b);
        }
    }
}
