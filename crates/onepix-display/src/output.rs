//! The `FrameOutput` trait: a full-screen output that shows one frame per display refresh and
//! stamps each with the refresh it went out at.

use crate::frame::Frame;

/// Why a frame could not be shown.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[non_exhaustive]
pub enum DisplayError {
    /// The patterns or their placement do not fit the frame.
    #[error("frame layout: {detail}")]
    Layout {
        /// What does not fit.
        detail: String,
    },
    /// A frame of the wrong size for the output.
    #[error("a {got_width}×{got_height} frame on the {width}×{height} output {output}")]
    Size {
        /// The output's name.
        output: String,
        /// Output width.
        width: usize,
        /// Output height.
        height: usize,
        /// Frame width.
        got_width: usize,
        /// Frame height.
        got_height: usize,
    },
    /// The output is gone (window closed, connector unplugged, receiver disconnected).
    #[error("output {output}: {detail}")]
    Disconnected {
        /// The output's name.
        output: String,
        /// What the system said.
        detail: String,
    },
}

/// What an output is: its name, mode and refresh.
#[derive(Debug, Clone, PartialEq)]
pub struct OutputInfo {
    /// Connector or window name, e.g. `HDMI-A-1`, `:0`, `memory`.
    pub name: String,
    /// Width in pixels.
    pub width: usize,
    /// Height in pixels.
    pub height: usize,
    /// Refresh rate, in hertz.
    pub refresh_hz: f64,
}

impl OutputInfo {
    /// One refresh period, in seconds.
    pub fn frame_period_s(&self) -> f64 {
        1.0 / self.refresh_hz
    }

    /// A frame this output can show: exactly its size, or [`DisplayError::Size`].
    pub fn check_size(&self, frame: &Frame) -> Result<(), DisplayError> {
        if (frame.width(), frame.height()) == (self.width, self.height) {
            return Ok(());
        }
        Err(DisplayError::Size {
            output: self.name.clone(),
            width: self.width,
            height: self.height,
            got_width: frame.width(),
            got_height: frame.height(),
        })
    }
}

/// When a presented frame was shown, by the output's frame counter.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct FrameStamp {
    /// Frames presented since the output was opened, this one included (1 for the first).
    pub presented: u64,
    /// The output's refresh count when the frame went out: consecutive frames have
    /// consecutive counts; a frame shown for an extra refresh (a repeat) leaves a gap of two,
    /// a frame replaced before any refresh showed it (a drop) leaves the count unchanged.
    pub refresh: u64,
}

/// A full-screen output showing one frame per refresh, frame-accurately.
pub trait FrameOutput: Send {
    /// The output's name, mode and refresh.
    fn info(&self) -> &OutputInfo;

    /// Show `frame` from the next refresh on and wait until it is on the output; the stamp
    /// says which refresh took it.
    fn present(&mut self, frame: &Frame) -> Result<FrameStamp, DisplayError>;

    /// Let `refreshes` refreshes pass showing the current frame again (a video input sees a
    /// frame at every refresh, new or not); returns the refresh count after them.
    fn hold(&mut self, refreshes: u64) -> Result<u64, DisplayError>;

    /// The output's refresh count now, read from the output rather than remembered from the
    /// last present or hold: comparing it before and after a controller command tells whether
    /// a refresh (the input's VSYNC) fell while the command was in flight.
    fn refresh_now(&mut self) -> Result<u64, DisplayError>;
}

impl<T: FrameOutput + ?Sized> FrameOutput for Box<T> {
    fn info(&self) -> &OutputInfo {
        (**self).info()
    }

    fn present(&mut self, frame: &Frame) -> Result<FrameStamp, DisplayError> {
        (**self).present(frame)
    }

    fn hold(&mut self, refreshes: u64) -> Result<u64, DisplayError> {
        (**self).hold(refreshes)
    }

    fn refresh_now(&mut self) -> Result<u64, DisplayError> {
        (**self).refresh_now()
    }
}

/// The first frame of `stamps` (one run's frames, in presentation order, the refresh count
/// being `base_refresh` before the first) that did not go out on its own refresh — frame `f` on
/// refresh `base_refresh + 1 + f`: from it on, what the input showed is not what was presented.
/// `None` when every frame took its consecutive refresh.
pub fn first_misshown(base_refresh: u64, stamps: &[FrameStamp]) -> Option<usize> {
    stamps
        .iter()
        .enumerate()
        .position(|(f, s)| s.refresh != base_refresh + 1 + f as u64)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn stamps(refreshes: &[u64]) -> Vec<FrameStamp> {
        refreshes
            .iter()
            .enumerate()
            .map(|(i, &refresh)| FrameStamp {
                presented: i as u64 + 1,
                refresh,
            })
            .collect()
    }

    #[test]
    fn gaps_and_stalls_in_the_refresh_count_are_misshown_frames() {
        assert_eq!(first_misshown(4, &stamps(&[5, 6, 7, 8])), None);
        assert_eq!(
            first_misshown(4, &stamps(&[5, 6, 8, 9])),
            Some(2),
            "a repeat"
        );
        assert_eq!(first_misshown(4, &stamps(&[5, 6, 6, 7])), Some(2), "a drop");
        assert_eq!(
            first_misshown(4, &stamps(&[6, 7])),
            Some(0),
            "the first repeated"
        );
        assert_eq!(
            first_misshown(4, &stamps(&[4, 5])),
            Some(0),
            "the first dropped"
        );
        assert_eq!(first_misshown(4, &[]), None);
    }

    #[test]
    fn frame_period_is_one_over_refresh() {
        let info = OutputInfo {
            name: "memory".into(),
            width: 1,
            height: 1,
            refresh_hz: 120.0,
        };
        assert!((info.frame_period_s() - 1.0 / 120.0).abs() < 1e-15);
    }
}
