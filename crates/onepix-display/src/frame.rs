//! One video frame carrying 24 binary patterns, and how the patterns map to its colour bits.
//!
//! Pixels are XRGB8888 words (`0x00RRGGBB`), what a DRM dumb buffer, an X11 image and a
//! softbuffer surface all hold. Bit plane `k` of the controller's 24-bit input is green bit `k`
//! for `k` in 0..8, red bit `k − 8` for 8..16 and blue bit `k − 16` for 16..24: the order of
//! DLPU010's video-pattern bit-plane table (G0–G7, R0–R7, B0–B7), which DLPU018's 0x1A34
//! "bit position (frame in video pattern mode)" counts the same way.

use crate::output::DisplayError;
use onepix_core::{Pattern, Placement};

/// Binary patterns one 24-bit frame carries.
pub const PLANES_PER_FRAME: usize = 24;

/// The XRGB8888 word whose colour bits carry the plane word `planes` (bit `k` = plane `k`).
pub fn planes_to_xrgb(planes: u32) -> u32 {
    let green = planes & 0xFF;
    let red = (planes >> 8) & 0xFF;
    let blue = (planes >> 16) & 0xFF;
    red << 16 | green << 8 | blue
}

/// The plane word (bit `k` = plane `k`) an XRGB8888 pixel carries; the X byte is ignored.
pub fn xrgb_to_planes(xrgb: u32) -> u32 {
    let red = (xrgb >> 16) & 0xFF;
    let green = (xrgb >> 8) & 0xFF;
    let blue = xrgb & 0xFF;
    green | red << 8 | blue << 16
}

/// A full-screen frame of XRGB8888 pixels, row-major.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Frame {
    width: usize,
    height: usize,
    pixels: Vec<u32>,
}

impl Frame {
    /// An all-black frame.
    pub fn black(width: usize, height: usize) -> Self {
        Self {
            width,
            height,
            pixels: vec![0; width * height],
        }
    }

    /// A frame from XRGB8888 pixels (e.g. a screen capture), or `None` if the count is wrong.
    pub fn from_pixels(width: usize, height: usize, pixels: Vec<u32>) -> Option<Self> {
        (pixels.len() == width * height).then_some(Self {
            width,
            height,
            pixels,
        })
    }

    /// Width in pixels.
    pub fn width(&self) -> usize {
        self.width
    }

    /// Height in pixels.
    pub fn height(&self) -> usize {
        self.height
    }

    /// The XRGB8888 pixels, row-major.
    pub fn pixels(&self) -> &[u32] {
        &self.pixels
    }

    /// Row `y` of XRGB8888 pixels.
    pub fn row(&self, y: usize) -> &[u32] {
        &self.pixels[y * self.width..(y + 1) * self.width]
    }

    /// The plane word of pixel (`x`, `y`): bit `k` is pattern `k`'s mirror.
    pub fn planes(&self, x: usize, y: usize) -> u32 {
        xrgb_to_planes(self.pixels[y * self.width + x])
    }
}

/// Where a batch's N×N patterns land on the frame: the DMD's array seen through the video port
/// (one input pixel per mirror), and the placement the engine chose.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct FrameLayout {
    /// Frame width, pixels (the DMD's mirror columns).
    pub width: usize,
    /// Frame height, pixels (the DMD's mirror rows).
    pub height: usize,
    /// Pattern side N.
    pub size: usize,
    /// Where the N×N grid lies.
    pub placement: Placement,
}

impl FrameLayout {
    /// Check that the grid fits the frame.
    pub fn check(&self) -> Result<(), DisplayError> {
        self.check_scaled(1)
    }

    /// Check that the grid fits the frame when every placement row spans `row_scale` frame
    /// rows (see [`FrameLayout::render_scaled`]).
    pub fn check_scaled(&self, row_scale: usize) -> Result<(), DisplayError> {
        let pl = self.placement;
        let side = pl.macro_pixel as usize * self.size;
        if self.size == 0
            || pl.macro_pixel == 0
            || row_scale == 0
            || pl.origin_column as usize + side > self.width
            || (pl.origin_row as usize + side) * row_scale > self.height
        {
            return Err(DisplayError::Layout {
                detail: format!(
                    "{}×{} patterns at {pl:?}{} do not fit a {}×{} frame",
                    self.size,
                    self.size,
                    if row_scale == 1 {
                        String::new()
                    } else {
                        format!(" with {row_scale} frame rows per placement row")
                    },
                    self.width,
                    self.height
                ),
            });
        }
        Ok(())
    }

    /// Frames a batch of `patterns` needs (24 a frame, the last one partly filled).
    pub fn frames_for(patterns: usize) -> usize {
        patterns.div_ceil(PLANES_PER_FRAME)
    }

    /// Render up to 24 patterns into `frame` (resized to the layout): pattern `k` in plane `k`,
    /// every pattern pixel a `macro_pixel`² block, every pixel outside the grid black and the
    /// planes past the last pattern dark.
    pub fn render(&self, patterns: &[Pattern], frame: &mut Frame) -> Result<(), DisplayError> {
        self.render_scaled(patterns, frame, 1)
    }

    /// [`FrameLayout::render`] with every placement row `row_scale` frame rows tall: the
    /// placement's `origin_row` and the macro-pixel's height count in units of `row_scale`
    /// frame rows, its width and `origin_column` in frame columns. A macro-pixel is then
    /// `macro_pixel` columns × `row_scale · macro_pixel` rows — square on an array whose row
    /// pitch is `1 / row_scale` of its column pitch (2 on the DLP4500's diamond array).
    pub fn render_scaled(
        &self,
        patterns: &[Pattern],
        frame: &mut Frame,
        row_scale: usize,
    ) -> Result<(), DisplayError> {
        self.check_scaled(row_scale)?;
        if patterns.len() > PLANES_PER_FRAME {
            return Err(DisplayError::Layout {
                detail: format!("{} patterns: a frame carries at most 24", patterns.len()),
            });
        }
        let n = self.size;
        let mut words = vec![0u32; n * n];
        for (k, p) in patterns.iter().enumerate() {
            p.check(n).map_err(|detail| DisplayError::Layout {
                detail: format!("pattern {k}: {detail}"),
            })?;
            let mask = p.to_mask(n);
            for i in 0..n {
                for j in 0..n {
                    if mask.get(i, j) {
                        words[i * n + j] |= 1 << k;
                    }
                }
            }
        }
        frame.width = self.width;
        frame.height = self.height;
        frame.pixels.clear();
        frame.pixels.resize(self.width * self.height, 0);
        let pl = self.placement;
        let (ox, oy, mp) = (
            pl.origin_column as usize,
            pl.origin_row as usize * row_scale,
            pl.macro_pixel as usize,
        );
        let rows = mp * row_scale;
        // One rendered row per grid row, copied to its macro-pixel's mirror rows.
        let mut line = vec![0u32; n * mp];
        for i in 0..n {
            for j in 0..n {
                line[j * mp..(j + 1) * mp].fill(planes_to_xrgb(words[i * n + j]));
            }
            for dy in 0..rows {
                let y = oy + i * rows + dy;
                let start = y * self.width + ox;
                frame.pixels[start..start + n * mp].copy_from_slice(&line);
            }
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use onepix_core::Polarity;

    #[test]
    fn planes_go_to_green_red_blue_in_that_order() {
        assert_eq!(planes_to_xrgb(1), 0x00_00_01_00, "plane 0 is G0");
        assert_eq!(planes_to_xrgb(1 << 7), 0x00_00_80_00, "plane 7 is G7");
        assert_eq!(planes_to_xrgb(1 << 8), 0x00_01_00_00, "plane 8 is R0");
        assert_eq!(planes_to_xrgb(1 << 16), 0x00_00_00_01, "plane 16 is B0");
        assert_eq!(planes_to_xrgb(1 << 23), 0x00_00_00_80, "plane 23 is B7");
        for w in [0, 1, 0xABCDEF, 0xFFFFFF, 0x123456] {
            assert_eq!(xrgb_to_planes(planes_to_xrgb(w)), w);
        }
        assert_eq!(xrgb_to_planes(0xFF00_0000), 0, "the X byte carries nothing");
    }

    #[test]
    fn each_pattern_lands_in_its_plane_and_nothing_outside_the_grid() {
        let n = 4;
        let layout = FrameLayout {
            width: 40,
            height: 20,
            size: n,
            placement: Placement {
                origin_column: 10,
                origin_row: 2,
                macro_pixel: 4,
            },
        };
        let patterns: Vec<Pattern> = (0..24u32)
            .map(|k| Pattern::Walsh {
                index: k % 16,
                polarity: if k < 16 {
                    Polarity::Positive
                } else {
                    Polarity::Negative
                },
            })
            .collect();
        let mut frame = Frame::black(1, 1);
        layout.render(&patterns, &mut frame).unwrap();
        assert_eq!((frame.width(), frame.height()), (40, 20));
        for (k, p) in patterns.iter().enumerate() {
            let m = p.to_mask(n);
            for i in 0..n {
                for j in 0..n {
                    for (dy, dx) in [(0, 0), (3, 3), (1, 2)] {
                        let (x, y) = (10 + j * 4 + dx, 2 + i * 4 + dy);
                        assert_eq!(frame.planes(x, y) >> k & 1 == 1, m.get(i, j), "k={k}");
                    }
                }
            }
        }
        assert_eq!(frame.planes(9, 5), 0);
        assert_eq!(frame.planes(26, 5), 0);
        assert_eq!(frame.planes(12, 1), 0);
        assert_eq!(frame.planes(12, 18), 0);
        // A partial frame leaves the later planes dark.
        layout.render(&patterns[..3], &mut frame).unwrap();
        assert!(frame.pixels().iter().all(|&p| xrgb_to_planes(p) < 8));
    }

    /// Two frame rows per placement row (the DLP4500's diamond array): pattern pixel (i, j)
    /// is `mp` columns × `2·mp` rows from row `2·origin_row`, and nothing else is lit.
    #[test]
    fn scaled_rows_stretch_each_macro_pixel_twice_as_tall() {
        let n = 4;
        let layout = FrameLayout {
            width: 30,
            height: 40,
            size: n,
            placement: Placement {
                origin_column: 5,
                origin_row: 3,
                macro_pixel: 3,
            },
        };
        let patterns: Vec<Pattern> = (0..24u32)
            .map(|k| Pattern::Walsh {
                index: k % 16,
                polarity: Polarity::Positive,
            })
            .collect();
        let mut frame = Frame::black(1, 1);
        layout.render_scaled(&patterns, &mut frame, 2).unwrap();
        for y in 0..40 {
            for x in 0..30 {
                let inside = (5..17).contains(&x) && (6..30).contains(&y);
                let expected = if inside {
                    let (i, j) = ((y - 6) / 6, (x - 5) / 3);
                    patterns
                        .iter()
                        .enumerate()
                        .fold(0u32, |w, (k, p)| w | u32::from(p.to_mask(n).get(i, j)) << k)
                } else {
                    0
                };
                assert_eq!(frame.planes(x, y), expected, "({x}, {y})");
            }
        }
        // 3 + 4·3 = 15 placement rows are 30 frame rows: a 29-row frame is too short.
        let short = FrameLayout {
            height: 29,
            ..layout
        };
        let e = short.render_scaled(&patterns, &mut frame, 2).unwrap_err();
        assert!(
            e.to_string().contains("2 frame rows per placement row"),
            "{e}"
        );
        assert!(short.check().is_ok());
    }

    #[test]
    fn bad_layouts_and_batches_are_refused() {
        let mut layout = FrameLayout {
            width: 16,
            height: 16,
            size: 4,
            placement: Placement {
                origin_column: 1,
                origin_row: 0,
                macro_pixel: 4,
            },
        };
        let mut f = Frame::black(16, 16);
        let e = layout.render(&[], &mut f).unwrap_err().to_string();
        assert!(e.contains("do not fit"), "{e}");
        layout.placement.origin_column = 0;
        let many = vec![
            Pattern::Walsh {
                index: 0,
                polarity: Polarity::Positive
            };
            25
        ];
        assert!(layout.render(&many, &mut f).is_err());
        assert_eq!(FrameLayout::frames_for(8192), 342);
        assert_eq!(FrameLayout::frames_for(24), 1);
    }
}
