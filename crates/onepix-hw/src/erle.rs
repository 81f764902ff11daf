//! TI's enhanced run-length encoding (ERLE, DLPU018 §2.4.3.2) of 24-bit images behind the
//! 48-byte splash header (§2.4.2), encoder and decoder.
//!
//! A pixel is a 24-bit value; bit `b` holds binary pattern `b` of the image's group of 24 (the LUT
//! entry's "bit position"). On the wire a pixel is three bytes, most significant first
//! (`v >> 16, v >> 8, v`, named B, G, R by the open-source encoders that work on real
//! controllers; see docs/hardware.md for the naming caveat).
//!
//! Control codes, lengths `n` in one byte (`n < 128`) or two (`0x80 | n & 0x7F, n >> 7`):
//! `00 00` end of line · `00 01 00` end of image · `00 01 n` copy `n` pixels from the line above ·
//! `00 n px…` `n ≥ 2` raw pixels · `n px` repeat one pixel `n` times.

/// Size of the splash header in front of the compressed data.
pub const HEADER_LEN: usize = 48;
/// Header signature `Spld`.
pub const SIGNATURE: [u8; 4] = *b"Spld";
/// Compression type byte of ERLE.
pub const COMPRESSION_ERLE: u8 = 2;
/// Longest run one length field can express.
pub const MAX_RUN: usize = 0x7FFF;
/// Largest image side the decoder accepts.
pub const MAX_SIDE: usize = 4096;

/// Why bytes are not a valid ERLE splash image.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum ErleError {
    /// Shorter than the 48-byte header.
    #[error("image of {len} bytes: the header alone is 48")]
    TooShort {
        /// Bytes given.
        len: usize,
    },
    /// The header does not start with `Spld`.
    #[error("signature {found:02x?}: expected \"Spld\" (53 70 6c 64)")]
    Signature {
        /// Bytes found.
        found: [u8; 4],
    },
    /// Compression byte other than ERLE (2).
    #[error("compression type {found}: only 2 (enhanced RLE) is supported")]
    Compression {
        /// Byte found.
        found: u8,
    },
    /// Width or height outside 1..=4096.
    #[error("image {width}×{height}: each side allowed 1..=4096")]
    Size {
        /// Width found.
        width: usize,
        /// Height found.
        height: usize,
    },
    /// The data ended before the end-of-image code.
    #[error("data ended at byte {offset} before end of image")]
    Truncated {
        /// Offset into the whole image.
        offset: usize,
    },
    /// A control code that breaks the image geometry.
    #[error("byte {offset}: {detail}")]
    Malformed {
        /// Offset into the whole image.
        offset: usize,
        /// What was wrong.
        detail: &'static str,
    },
}

/// A 24-bit image, row-major, one `u32` (low 24 bits) per pixel.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Image24 {
    width: usize,
    height: usize,
    pixels: Vec<u32>,
}

impl Image24 {
    /// An all-zero (all mirrors off) image.
    ///
    /// # Panics
    /// Panics if a side is 0 or above [`MAX_SIDE`] (a programmer error: sides come from the
    /// DMD model).
    pub fn zeros(width: usize, height: usize) -> Self {
        assert!((1..=MAX_SIDE).contains(&width) && (1..=MAX_SIDE).contains(&height));
        Self {
            width,
            height,
            pixels: vec![0; width * height],
        }
    }

    /// Width in pixels.
    pub fn width(&self) -> usize {
        self.width
    }

    /// Height in pixels.
    pub fn height(&self) -> usize {
        self.height
    }

    /// Pixels, row-major.
    pub fn pixels(&self) -> &[u32] {
        &self.pixels
    }

    /// Pixels, row-major, mutably (values above 24 bits are masked by the encoder).
    pub fn pixels_mut(&mut self) -> &mut [u32] {
        &mut self.pixels
    }

    /// Row `y`.
    pub fn row(&self, y: usize) -> &[u32] {
        &self.pixels[y * self.width..(y + 1) * self.width]
    }

    /// Whether bit plane `bit` is on at column `x`, row `y`.
    pub fn bit(&self, bit: u32, x: usize, y: usize) -> bool {
        self.pixels[y * self.width + x] >> bit & 1 == 1
    }

    /// Columns `[x0, x0 + width)` of every row, as a new image (the DLP9000's half frames).
    ///
    /// # Panics
    /// Panics if the columns are outside the image.
    pub fn columns(&self, x0: usize, width: usize) -> Image24 {
        assert!(width >= 1 && x0 + width <= self.width);
        let mut pixels = Vec::with_capacity(width * self.height);
        for y in 0..self.height {
            pixels.extend_from_slice(&self.row(y)[x0..x0 + width]);
        }
        Image24 {
            width,
            height: self.height,
            pixels,
        }
    }
}

/// The 48-byte splash header for an ERLE image of `width`×`height` whose whole size (header
/// included) is `total_len` bytes.
pub fn header(width: u16, height: u16, total_len: u32) -> [u8; HEADER_LEN] {
    let mut h = [0u8; HEADER_LEN];
    h[0..4].copy_from_slice(&SIGNATURE);
    h[4..6].copy_from_slice(&width.to_le_bytes());
    h[6..8].copy_from_slice(&height.to_le_bytes());
    h[8..12].copy_from_slice(&total_len.to_le_bytes());
    // Bytes 12..20 reserved (0xFF), 20..24 background colour (black), 24 reserved.
    h[12..20].fill(0xFF);
    h[25] = COMPRESSION_ERLE;
    h[26] = 1;
    h
}

fn push_len(out: &mut Vec<u8>, n: usize) {
    debug_assert!(n <= MAX_RUN);
    if n < 128 {
        out.push(n as u8);
    } else {
        out.push((n & 0x7F) as u8 | 0x80);
        out.push((n >> 7) as u8);
    }
}

#[inline]
fn push_pixel(out: &mut Vec<u8>, v: u32) {
    out.extend_from_slice(&[(v >> 16) as u8, (v >> 8) as u8, v as u8]);
}

fn run_while(len: usize, start: usize, mut same: impl FnMut(usize) -> bool) -> usize {
    let mut j = start;
    while j < len && j - start < MAX_RUN && same(j) {
        j += 1;
    }
    j - start
}

fn encode_row(out: &mut Vec<u8>, row: &[u32], prev: Option<&[u32]>) {
    let w = row.len();
    let up = |j: usize| prev.is_some_and(|p| p[j] == row[j]);
    let mut j = 0;
    while j < w {
        if up(j) {
            let r = run_while(w, j, up);
            out.extend_from_slice(&[0, 1]);
            push_len(out, r);
            j += r;
        } else if j + 1 < w && row[j + 1] == row[j] {
            let v = row[j];
            let r = run_while(w, j, |k| row[k] == v);
            push_len(out, r);
            push_pixel(out, v);
            j += r;
        } else {
            let start = j;
            j += 1;
            while j < w && j - start < MAX_RUN && !up(j) && !(j + 1 < w && row[j + 1] == row[j]) {
                j += 1;
            }
            let n = j - start;
            if n == 1 {
                out.push(1);
            } else {
                out.push(0);
                push_len(out, n);
            }
            for &v in &row[start..j] {
                push_pixel(out, v);
            }
        }
    }
    out.extend_from_slice(&[0, 0]);
}

/// Encode `image` as header + ERLE data + end of image, padded to a multiple of 4 bytes.
pub fn encode(image: &Image24) -> Vec<u8> {
    let mut out = Vec::with_capacity(HEADER_LEN + 8 * image.height);
    out.extend_from_slice(&[0; HEADER_LEN]);
    let masked: Option<Vec<u32>> = image
        .pixels
        .iter()
        .any(|&v| v > 0xFF_FFFF)
        .then(|| image.pixels.iter().map(|&v| v & 0xFF_FFFF).collect());
    let pixels = masked.as_deref().unwrap_or(&image.pixels);
    let w = image.width;
    for y in 0..image.height {
        let row = &pixels[y * w..(y + 1) * w];
        let prev = (y > 0).then(|| &pixels[(y - 1) * w..y * w]);
        encode_row(&mut out, row, prev);
    }
    out.extend_from_slice(&[0, 1, 0]);
    out.resize(out.len().next_multiple_of(4), 0);
    let total = out.len() as u32;
    out[..HEADER_LEN].copy_from_slice(&header(w as u16, image.height as u16, total));
    out
}

struct Reader<'a> {
    bytes: &'a [u8],
    pos: usize,
}

impl Reader<'_> {
    fn byte(&mut self) -> Result<u8, ErleError> {
        let b = *self
            .bytes
            .get(self.pos)
            .ok_or(ErleError::Truncated { offset: self.pos })?;
        self.pos += 1;
        Ok(b)
    }

    fn len_from(&mut self, first: u8) -> Result<usize, ErleError> {
        if first < 128 {
            Ok(usize::from(first))
        } else {
            let second = self.byte()?;
            Ok(usize::from(first & 0x7F) | usize::from(second) << 7)
        }
    }

    fn pixel(&mut self) -> Result<u32, ErleError> {
        let s = self
            .bytes
            .get(self.pos..self.pos + 3)
            .ok_or(ErleError::Truncated { offset: self.pos })?;
        self.pos += 3;
        Ok(u32::from(s[0]) << 16 | u32::from(s[1]) << 8 | u32::from(s[2]))
    }
}

/// The width and height a splash header announces, after checking signature and compression.
pub fn parse_header(bytes: &[u8]) -> Result<(usize, usize), ErleError> {
    if bytes.len() < HEADER_LEN {
        return Err(ErleError::TooShort { len: bytes.len() });
    }
    let mut found = [0u8; 4];
    found.copy_from_slice(&bytes[0..4]);
    if found != SIGNATURE {
        return Err(ErleError::Signature { found });
    }
    if bytes[25] != COMPRESSION_ERLE {
        return Err(ErleError::Compression { found: bytes[25] });
    }
    let width = usize::from(u16::from_le_bytes([bytes[4], bytes[5]]));
    let height = usize::from(u16::from_le_bytes([bytes[6], bytes[7]]));
    if !(1..=MAX_SIDE).contains(&width) || !(1..=MAX_SIDE).contains(&height) {
        return Err(ErleError::Size { width, height });
    }
    Ok((width, height))
}

/// Decode a splash-header ERLE image. Strict: every line must be complete and the image must
/// end with the end-of-image code after the last line.
pub fn decode(bytes: &[u8]) -> Result<Image24, ErleError> {
    let (width, height) = parse_header(bytes)?;
    let mut image = Image24::zeros(width, height);
    let mut r = Reader {
        bytes,
        pos: HEADER_LEN,
    };
    let (mut x, mut y) = (0usize, 0usize);
    let bad = |offset, detail| ErleError::Malformed { offset, detail };
    loop {
        let at = r.pos;
        let c1 = r.byte()?;
        if c1 == 0 {
            let c2 = r.byte()?;
            match c2 {
                0 => {
                    if x != width {
                        return Err(bad(at, "end of line before the line is complete"));
                    }
                    x = 0;
                    y += 1;
                }
                1 => {
                    let first = r.byte()?;
                    let n = r.len_from(first)?;
                    if n == 0 {
                        if x != 0 || y != height {
                            return Err(bad(at, "end of image before the last line"));
                        }
                        return Ok(image);
                    }
                    if y == 0 {
                        return Err(bad(at, "copy from the previous line on the first line"));
                    }
                    if y >= height || x + n > width {
                        return Err(bad(at, "copy runs past the end of the line"));
                    }
                    let (above, here) = image.pixels.split_at_mut(y * width);
                    here[x..x + n]
                        .copy_from_slice(&above[(y - 1) * width + x..(y - 1) * width + x + n]);
                    x += n;
                }
                _ => {
                    let n = r.len_from(c2)?;
                    if n < 2 {
                        return Err(bad(at, "raw run shorter than 2 pixels"));
                    }
                    if y >= height || x + n > width {
                        return Err(bad(at, "raw run past the end of the line"));
                    }
                    for k in 0..n {
                        image.pixels[y * width + x + k] = r.pixel()?;
                    }
                    x += n;
                }
            }
        } else {
            let n = r.len_from(c1)?;
            if n == 0 {
                return Err(bad(at, "repeat of 0 pixels"));
            }
            let v = r.pixel()?;
            if y >= height || x + n > width {
                return Err(bad(at, "repeat past the end of the line"));
            }
            image.pixels[y * width + x..y * width + x + n].fill(v);
            x += n;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;
    use rand::{Rng, SeedableRng};

    #[test]
    fn all_zero_1080p_size_and_bytes() {
        let img = Image24::zeros(1920, 1080);
        let enc = encode(&img);
        // Line 0: repeat 1920 (2-byte length) + pixel + EOL = 7; 1079 lines of copy 1920 + EOL
        // = 6 each; end of image 3; header 48: 6532, already a multiple of 4.
        assert_eq!(enc.len(), 6532);
        assert_eq!(&enc[0..4], b"Spld");
        assert_eq!(&enc[4..8], &[0x80, 0x07, 0x38, 0x04]);
        assert_eq!(u32::from_le_bytes(enc[8..12].try_into().unwrap()), 6532);
        assert_eq!(enc[25], 2);
        assert_eq!(&enc[48..55], &[0x80, 0x0F, 0, 0, 0, 0, 0]);
        assert_eq!(&enc[55..61], &[0, 1, 0x80, 0x0F, 0, 0]);
        assert_eq!(&enc[enc.len() - 3..], &[0, 1, 0]);
        assert_eq!(decode(&enc).unwrap(), img);
    }

    #[test]
    fn all_one_round_trips() {
        let mut img = Image24::zeros(1920, 1080);
        img.pixels_mut().fill(0xFF_FFFF);
        let enc = encode(&img);
        assert_eq!(enc.len(), 6532);
        assert_eq!(&enc[48..55], &[0x80, 0x0F, 0xFF, 0xFF, 0xFF, 0, 0]);
        assert_eq!(decode(&enc).unwrap(), img);
    }

    #[test]
    fn stripes_round_trip() {
        for period in [1usize, 2, 3, 7, 64] {
            let mut img = Image24::zeros(1920, 1080);
            for y in 0..1080 {
                for x in 0..1920 {
                    let v = if (x / period + y / (period + 1)) % 2 == 0 {
                        0xA5_5A0F
                    } else {
                        0x0F_F0F0
                    };
                    img.pixels_mut()[y * 1920 + x] = v;
                }
            }
            let enc = encode(&img);
            assert_eq!(enc.len() % 4, 0);
            assert_eq!(decode(&enc).unwrap(), img, "period {period}");
        }
    }

    #[test]
    fn random_round_trips() {
        let mut rng = rand_xoshiro::Xoshiro256PlusPlus::seed_from_u64(6);
        let mut img = Image24::zeros(1920, 1080);
        for v in img.pixels_mut() {
            *v = rng.random::<u32>() & 0xFF_FFFF;
        }
        let enc = encode(&img);
        // Incompressible: every line is one raw run of 1920 (3 control bytes) + EOL.
        assert_eq!(
            enc.len(),
            (48 + 1080 * (3 + 1920 * 3 + 2) + 3usize).next_multiple_of(4)
        );
        assert_eq!(decode(&enc).unwrap(), img);
        // Sparse random bits: mixes every code.
        for v in img.pixels_mut() {
            *v = if rng.random::<u8>() < 16 {
                1 << rng.random_range(0..24)
            } else {
                0
            };
        }
        assert_eq!(decode(&encode(&img)).unwrap(), img);
    }

    #[test]
    fn short_codes_match_the_guide_table() {
        // 4×2: line 0 = a a b c, line 1 = a a b d.
        let mut img = Image24::zeros(4, 2);
        img.pixels_mut().copy_from_slice(&[1, 1, 2, 3, 1, 1, 2, 4]);
        let enc = encode(&img);
        let data = &enc[48..];
        assert_eq!(
            &data[..27],
            &[
                2, 0, 0, 1, // repeat 2 × pixel 1
                0, 2, 0, 0, 2, 0, 0, 3, // raw 2 pixels
                0, 0, // end of line
                0, 1, 3, // copy 3 from above
                1, 0, 0, 4, // single pixel as repeat 1
                0, 0, // end of line
                0, 1, 0, // end of image
                0, // pad
            ]
        );
        assert_eq!(decode(&enc).unwrap(), img);
    }

    #[test]
    fn decoder_rejects_bad_headers_and_geometry() {
        let enc = encode(&Image24::zeros(8, 2));
        let mut bad = enc.clone();
        bad[0] = b'X';
        assert!(matches!(decode(&bad), Err(ErleError::Signature { .. })));
        let mut bad = enc.clone();
        bad[25] = 1;
        assert_eq!(decode(&bad), Err(ErleError::Compression { found: 1 }));
        assert!(matches!(
            decode(&enc[..enc.len() - 8]),
            Err(ErleError::Truncated { .. })
        ));
        assert_eq!(decode(&enc[..10]), Err(ErleError::TooShort { len: 10 }));
        let mut bad = enc;
        bad[48] = 9; // repeat 9 on an 8-wide line
        assert!(matches!(decode(&bad), Err(ErleError::Malformed { .. })));
    }

    proptest! {
        #[test]
        fn decoder_never_panics(tail in proptest::collection::vec(any::<u8>(), 0..600), w in 1u16..40, h in 1u16..40) {
            let mut bytes = header(w, h, 0).to_vec();
            bytes.extend_from_slice(&tail);
            let _ = decode(&bytes);
        }

        #[test]
        fn small_images_round_trip(w in 1usize..50, h in 1usize..20, seed in any::<u64>()) {
            let mut rng = rand_xoshiro::Xoshiro256PlusPlus::seed_from_u64(seed);
            let mut img = Image24::zeros(w, h);
            for v in img.pixels_mut() {
                *v = rng.random_range(0..3u32) * 0x10101;
            }
            prop_assert_eq!(decode(&encode(&img)).unwrap(), img);
        }
    }
}
