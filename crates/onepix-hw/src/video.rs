//! What the video-pattern drivers ([`crate::dlpc900::video`], [`crate::dlpc350::video`]) share:
//! the rule for how long 24 exposures may take in one refresh, and presenting a batch's frames
//! with the frame counter's verdict on which of them the controller saw as loaded.

use crate::error::DlpcError;
use onepix_core::pairing::{ModulatorReport, PERIOD_TOLERANCE};
use onepix_core::Pattern;
use onepix_display::{first_misshown, DisplayError, Frame, FrameOutput, PLANES_PER_FRAME};

/// Check that 24 patterns of `period_us` fit one refresh at `refresh_hz`, and that the gap they
/// leave before the next VSYNC stays within the engine's trigger-time tolerance (the first
/// pattern of a frame then comes one period after the last of the previous frame, give or take
/// [`PERIOD_TOLERANCE`]).
pub fn check_frame_period(refresh_hz: f64, period_us: u32) -> Result<(), DlpcError> {
    let frame_us = 1e6 / refresh_hz;
    let planes = PLANES_PER_FRAME as f64;
    let longest = (frame_us / planes).floor();
    let shortest = (frame_us / (planes + PERIOD_TOLERANCE)).ceil();
    let p = f64::from(period_us);
    if !(shortest..=longest).contains(&p) {
        return Err(DlpcError::invalid(
            "exposure_s + dark_time_s",
            format!("{period_us} µs"),
            format!(
                "{shortest} µs ..= {longest} µs at {refresh_hz} Hz: 24 patterns fill one refresh of \
                 {frame_us:.1} µs, leaving under a quarter period before the next VSYNC"
            ),
        ));
    }
    Ok(())
}

/// An output failure as the driver reports it: the output by name, what was expected.
pub fn output_error(name: &str, e: DisplayError) -> DlpcError {
    DlpcError::invalid("output", format!("{name}: {e}"), "a working output")
}

/// What presenting one batch's frames gave.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Presented {
    /// Frames the batch took (24 patterns each, the last one partly filled).
    pub frames: usize,
    /// The first frame the display path dropped or repeated, if one was.
    pub first_misshown: Option<usize>,
}

impl Presented {
    /// The run report: the patterns from the first misshown frame on were not shown as loaded.
    pub fn report(&self) -> ModulatorReport {
        ModulatorReport {
            patterns_shown: None,
            shown_as_loaded: self.first_misshown.map(|f| (f * PLANES_PER_FRAME) as u64),
        }
    }
}

/// Present `patterns` on `output`, 24 a frame rendered by `render` into `frame`, one refresh
/// each, counting from the refresh `base` the output had reached before the sequence started;
/// then hold the last frame until the input has seen as many refreshes as the batch has frames
/// (after a drop the controller still waits for its last frames), and read the frame counter.
pub fn present_frames<O: FrameOutput>(
    output: &mut O,
    frame: &mut Frame,
    patterns: &[Pattern],
    base: u64,
    mut render: impl FnMut(&[Pattern], &mut Frame) -> Result<(), DisplayError>,
) -> Result<Presented, DlpcError> {
    let name = output.info().name.clone();
    let frames = patterns.len().div_ceil(PLANES_PER_FRAME);
    let mut stamps = Vec::with_capacity(frames);
    for chunk in patterns.chunks(PLANES_PER_FRAME) {
        render(chunk, frame).map_err(|e| DlpcError::invalid("placement", e, "inside the frame"))?;
        stamps.push(output.present(frame).map_err(|e| output_error(&name, e))?);
    }
    let seen = stamps.last().map_or(base, |s| s.refresh) - base;
    if seen < frames as u64 {
        output
            .hold(frames as u64 - seen)
            .map_err(|e| output_error(&name, e))?;
    }
    Ok(Presented {
        frames,
        first_misshown: first_misshown(base, &stamps),
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use onepix_core::{Placement, Polarity};
    use onepix_display::{FrameLayout, Glitch, MemoryOutput};

    /// 24 patterns of 690 µs fill a 60 Hz refresh (16 667 µs); the tolerance's floor is 688 µs.
    #[test]
    fn the_frame_period_rule_at_60_hz() {
        assert!(check_frame_period(60.0, 690).is_ok());
        assert!(check_frame_period(60.0, 694).is_ok());
        assert!(check_frame_period(60.0, 688).is_ok());
        let e = check_frame_period(60.0, 695).unwrap_err().to_string();
        assert!(e.contains("688 µs ..= 694 µs"), "{e}");
        assert!(check_frame_period(60.0, 687).is_err());
    }

    /// Three frames, the second repeated by the display path: the report says the patterns
    /// from frame 1 (pattern 24) on were not shown as loaded.
    #[test]
    fn a_repeated_frame_marks_its_patterns_and_the_rest_misshown() {
        let layout = FrameLayout {
            width: 8,
            height: 8,
            size: 4,
            placement: Placement {
                origin_column: 0,
                origin_row: 0,
                macro_pixel: 2,
            },
        };
        let patterns: Vec<Pattern> = (0..60u32)
            .map(|k| Pattern::Walsh {
                index: k % 16,
                polarity: Polarity::Positive,
            })
            .collect();
        for (glitch, expected) in [
            (None, None),
            (Some(Glitch::Repeat { presented: 2 }), Some(24)),
        ] {
            let mut out = MemoryOutput::new(8, 8, 60.0);
            if let Some(g) = glitch {
                out.inject(g);
            }
            let base = out.hold(0).unwrap();
            let mut frame = Frame::black(8, 8);
            let p = present_frames(&mut out, &mut frame, &patterns, base, |c, f| {
                layout.render(c, f)
            })
            .unwrap();
            assert_eq!(p.frames, 3);
            assert_eq!(p.report().shown_as_loaded, expected, "{glitch:?}");
            // The input saw at least one refresh per frame.
            assert!(out.hold(0).unwrap() >= base + 3);
        }
    }
}
