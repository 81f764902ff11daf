//! Small image helpers: 8-bit display scaling and grayscale PNG files.

use crate::error::{write_file, StudyError};
use std::path::Path;

/// Map finite values linearly onto 0..=255 (min → 0, max → 255; a flat image is mid-gray).
pub fn autoscale_8bit(image: &[f64]) -> Vec<u8> {
    let (mut lo, mut hi) = (f64::INFINITY, f64::NEG_INFINITY);
    for &v in image.iter().filter(|v| v.is_finite()) {
        lo = lo.min(v);
        hi = hi.max(v);
    }
    if hi <= lo || !hi.is_finite() {
        return vec![128; image.len()];
    }
    image
        .iter()
        .map(|&v| {
            if v.is_finite() {
                (((v - lo) / (hi - lo)) * 255.0).round().clamp(0.0, 255.0) as u8
            } else {
                0
            }
        })
        .collect()
}

/// Write an N×N image as an autoscaled 8-bit grayscale PNG.
pub fn write_gray_png(path: &Path, n: usize, image: &[f64]) -> Result<(), StudyError> {
    let side = u32::try_from(n).map_err(|_| StudyError::range("size", n, "≤ 2048"))?;
    let bytes = crate::plot::encode_png(
        side,
        side,
        &autoscale_8bit(image),
        png::ColorType::Grayscale,
    )?;
    write_file(path, &bytes)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn autoscale_spans_the_range() {
        assert_eq!(autoscale_8bit(&[1.0, 2.0, 3.0]), vec![0, 128, 255]);
        assert_eq!(autoscale_8bit(&[5.0, 5.0]), vec![128, 128]);
    }
}
