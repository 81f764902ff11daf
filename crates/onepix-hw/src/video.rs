//! What the video-pattern drivers ([`crate::dlpc900::video`], [`crate::dlpc350::video`]) share:
//! the rule for how long 24 exposures may take in one refresh, and starting the sequence on a
//! batch's first frame and presenting the rest, with the frame counter's verdict on which of
//! them the controller saw as loaded.

use crate::error::DlpcError;
use onepix_core::pairing::{ModulatorReport, PERIOD_TOLERANCE};
use onepix_core::Pattern;
use onepix_display::{
    first_misshown, DisplayError, Frame, FrameOutput, FrameStamp, PLANES_PER_FRAME,
};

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
    /// The first frame the driver cannot vouch the controller showed as loaded: one the
    /// display path dropped or repeated, or frame 1 when a VSYNC fell during the start.
    pub first_misshown: Option<usize>,
    /// A refresh went by while the start command was in flight.
    pub vsync_during_start: bool,
    /// Refreshes the output spent on the batch, from frame 0's to the last one the controller
    /// saw: the batch's display time is this over the refresh rate.
    pub refreshes: u64,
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

/// Put the first 24 of `patterns` on `output` (rendered by `render` into `frame`), `start` the
/// controller's sequence while that frame is there, and present the rest one refresh each;
/// then hold the last frame until the input has seen as many refreshes as the batch has
/// frames (after a drop the controller still waits for its last frames), and read the frame
/// counter.
///
/// Frame 0 goes out before the start so that whichever VSYNC the started sequence takes
/// first, it takes frame 0: started while another frame is on the output, the controller
/// would show that frame's planes as the first 24 patterns, and no frame counter could tell.
/// The output's live refresh count is read before and after the start command. If it moved, a
/// VSYNC fell while the command was in flight and the controller took frame 0 at that VSYNC or
/// at the next; it cannot tell which, so only frame 0 is vouched for.
pub fn start_and_present<O: FrameOutput>(
    output: &mut O,
    frame: &mut Frame,
    patterns: &[Pattern],
    mut render: impl FnMut(&[Pattern], &mut Frame) -> Result<(), DisplayError>,
    start: impl FnOnce() -> Result<(), DlpcError>,
) -> Result<Presented, DlpcError> {
    let name = output.info().name.clone();
    let display = |e| output_error(&name, e);
    let placement = |e| DlpcError::invalid("placement", e, "inside the frame");
    let frames = patterns.len().div_ceil(PLANES_PER_FRAME);
    let mut chunks = patterns.chunks(PLANES_PER_FRAME);
    let mut stamps = Vec::with_capacity(frames);
    let (first, before_frame_0) = match chunks.next() {
        Some(chunk) => {
            render(chunk, frame).map_err(placement)?;
            let (before, stamp) = present_until_out(output, frame).map_err(display)?;
            (Some(stamp), Some(before))
        }
        None => (None, None),
    };
    let before = output.refresh_now().map_err(display)?;
    start()?;
    let base = output.refresh_now().map_err(display)?;
    let vsync_during_start = base != before;
    if let Some(on_output) = first {
        // The controller takes frame 0 at refresh `base + 1`: frame 1 must not replace it
        // before then.
        output.hold(1).map_err(display)?;
        stamps.push(FrameStamp {
            presented: on_output.presented,
            refresh: base + 1,
        });
    }
    for chunk in chunks {
        render(chunk, frame).map_err(placement)?;
        stamps.push(output.present(frame).map_err(display)?);
    }
    let last = stamps.last().map_or(base, |s| s.refresh);
    let end = if last - base < frames as u64 {
        output
            .hold(frames as u64 - (last - base))
            .map_err(display)?
    } else {
        last
    };
    let unvouched = (vsync_during_start && frames > 1).then_some(1);
    let first_misshown = match (first_misshown(base, &stamps), unvouched) {
        (Some(f), Some(u)) => Some(f.min(u)),
        (f, u) => f.or(u),
    };
    Ok(Presented {
        frames,
        first_misshown,
        vsync_during_start,
        refreshes: end - before_frame_0.unwrap_or(end),
    })
}

/// Present `frame` until a refresh has shown it: a frame dropped before any refresh showed it
/// is not on the output, and frame 0 must be there when the sequence starts. A few attempts,
/// then the output is reported as failing.
/// Returns the refresh count before the present that showed it, and its stamp.
fn present_until_out<O: FrameOutput>(
    output: &mut O,
    frame: &Frame,
) -> Result<(u64, FrameStamp), DisplayError> {
    const ATTEMPTS: usize = 3;
    let mut last = None;
    for _ in 0..ATTEMPTS {
        let before = output.refresh_now()?;
        let stamp = output.present(frame)?;
        if stamp.refresh > before {
            return Ok((before, stamp));
        }
        last = Some(stamp);
    }
    Err(DisplayError::Disconnected {
        output: output.info().name.clone(),
        detail: format!(
            "frame 0 was dropped {ATTEMPTS} times in a row (last at refresh {}): the output shows \
             no new frame",
            last.map_or(0, |s| s.refresh)
        ),
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use onepix_core::{Placement, Polarity};
    use onepix_display::{FrameLayout, FrameSink, Glitch, MemoryOutput};
    use std::sync::{Arc, Mutex};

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

    /// Three frames: clean; the second repeated by the display path; a VSYNC during the start
    /// command. The report says the patterns from frame 1 (pattern 24) on were not shown as
    /// loaded in the last two, and frame 0 was on the output whenever the start went out.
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
        let mut frame_0 = Frame::black(8, 8);
        layout.render(&patterns[..24], &mut frame_0).unwrap();
        for (glitch, expected, vsync) in [
            (None, None, false),
            (Some(Glitch::Repeat { presented: 2 }), Some(24), false),
            // Reads: before frame 0, before the start, after it (the VSYNC falls in between).
            (Some(Glitch::RefreshBeforeRead { read: 3 }), Some(24), true),
            // Frame 0 dropped: presented again, so that it is on the output at the start.
            (Some(Glitch::Drop { presented: 1 }), None, false),
        ] {
            let seen = Arc::new(Mutex::new(Vec::new()));
            let mut out = MemoryOutput::new(8, 8, 60.0).with_sink(Box::new(Recorder(seen.clone())));
            if let Some(g) = glitch {
                out.inject(g);
            }
            let base = out.hold(0).unwrap();
            let mut frame = Frame::black(8, 8);
            let on_output_at_start = Mutex::new(None);
            let p = start_and_present(
                &mut out,
                &mut frame,
                &patterns,
                |c, f| layout.render(c, f),
                || {
                    *on_output_at_start.lock().unwrap() = seen.lock().unwrap().last().cloned();
                    Ok(())
                },
            )
            .unwrap();
            assert_eq!(p.frames, 3);
            assert_eq!(p.vsync_during_start, vsync, "{glitch:?}");
            // Frame 0's refresh, the controller's first, frames 1 and 2; plus the extra refresh
            // a repeat or a VSYNC during the start costs (a dropped frame 0 took no refresh).
            let extra = u64::from(matches!(
                glitch,
                Some(Glitch::Repeat { .. } | Glitch::RefreshBeforeRead { .. })
            ));
            assert_eq!(p.refreshes, 4 + extra, "{glitch:?}");
            assert_eq!(p.report().shown_as_loaded, expected, "{glitch:?}");
            // Frame 0 was on the output when the controller was started.
            let at_start = on_output_at_start.lock().unwrap().clone();
            assert_eq!(at_start.as_deref(), Some(&frame_0), "{glitch:?}");
            // The input saw at least one refresh per frame.
            assert!(out.hold(0).unwrap() >= base + 3);
        }
    }

    /// Each refresh's frame, as the controller's input saw it.
    struct Recorder(Arc<Mutex<Vec<Arc<Frame>>>>);

    impl FrameSink for Recorder {
        fn refresh(&mut self, frame: &Arc<Frame>, _refresh: u64) {
            self.0.lock().unwrap().push(frame.clone());
        }
    }
}
