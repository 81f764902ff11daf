//! The in-memory output: frames go to a [`FrameSink`] (an emulated controller's video input)
//! on a virtual refresh clock, with drops and repeats injectable, so CI runs the video path.

use crate::frame::Frame;
use crate::output::{DisplayError, FrameOutput, FrameStamp, OutputInfo};
use std::sync::Arc;

/// What the far end of the cable does with each refreshed frame (an emulated controller's video
/// port): called once per refresh with the frame on the output at that refresh.
pub trait FrameSink: Send {
    /// The output refreshed showing `frame`; `refresh` is its refresh count.
    fn refresh(&mut self, frame: &Arc<Frame>, refresh: u64);
}

/// A fault of the display path, injected at one presented frame.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Glitch {
    /// The frame presented `presented`-th misses its refresh: the previous frame goes out once
    /// more first (a compositor or driver missing a flip).
    Repeat {
        /// Which present (1 = the first since open).
        presented: u64,
    },
    /// The frame presented `presented`-th is replaced before any refresh shows it.
    Drop {
        /// Which present (1 = the first since open).
        presented: u64,
    },
    /// A refresh passes just before the `read`-th [`FrameOutput::refresh_now`] reads the
    /// count: a VSYNC while the caller was busy since its last call to the output (a
    /// controller command in flight, say), which the virtual clock would otherwise never have.
    RefreshBeforeRead {
        /// Which read (1 = the first since open).
        read: u64,
    },
}

/// An output that lives in memory: every refresh hands the current frame to its sink.
pub struct MemoryOutput {
    info: OutputInfo,
    sink: Option<Box<dyn FrameSink>>,
    current: Arc<Frame>,
    presented: u64,
    refresh: u64,
    /// `refresh_now` calls so far.
    reads: u64,
    glitches: Vec<Glitch>,
}

impl std::fmt::Debug for MemoryOutput {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("MemoryOutput")
            .field("info", &self.info)
            .field("presented", &self.presented)
            .field("refresh", &self.refresh)
            .field("glitches", &self.glitches)
            .finish_non_exhaustive()
    }
}

impl MemoryOutput {
    /// A `width`×`height` output at `refresh_hz`, showing black, cabled to nothing.
    pub fn new(width: usize, height: usize, refresh_hz: f64) -> Self {
        Self {
            info: OutputInfo {
                name: "memory".into(),
                width,
                height,
                refresh_hz,
            },
            sink: None,
            current: Arc::new(Frame::black(width, height)),
            presented: 0,
            refresh: 0,
            reads: 0,
            glitches: Vec::new(),
        }
    }

    /// Cable the output to `sink`.
    pub fn with_sink(mut self, sink: Box<dyn FrameSink>) -> Self {
        self.sink = Some(sink);
        self
    }

    /// Inject a glitch.
    pub fn inject(&mut self, glitch: Glitch) {
        self.glitches.push(glitch);
    }

    /// The frame on the output now.
    pub fn current(&self) -> &Arc<Frame> {
        &self.current
    }

    fn tick(&mut self) {
        self.refresh += 1;
        if let Some(sink) = self.sink.as_mut() {
            sink.refresh(&self.current, self.refresh);
        }
    }
}

impl FrameOutput for MemoryOutput {
    fn info(&self) -> &OutputInfo {
        &self.info
    }

    fn present(&mut self, frame: &Frame) -> Result<FrameStamp, DisplayError> {
        self.info.check_size(frame)?;
        self.presented += 1;
        let n = self.presented;
        if self.glitches.contains(&Glitch::Drop { presented: n }) {
            return Ok(FrameStamp {
                presented: n,
                refresh: self.refresh,
            });
        }
        if self.glitches.contains(&Glitch::Repeat { presented: n }) {
            self.tick();
        }
        self.current = Arc::new(frame.clone());
        self.tick();
        Ok(FrameStamp {
            presented: n,
            refresh: self.refresh,
        })
    }

    fn hold(&mut self, refreshes: u64) -> Result<u64, DisplayError> {
        for _ in 0..refreshes {
            self.tick();
        }
        Ok(self.refresh)
    }

    fn refresh_now(&mut self) -> Result<u64, DisplayError> {
        self.reads += 1;
        if self
            .glitches
            .contains(&Glitch::RefreshBeforeRead { read: self.reads })
        {
            self.tick();
        }
        Ok(self.refresh)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::output::first_misshown;
    use std::sync::Mutex;

    /// Records the first pixel of each refreshed frame.
    struct Recorder(Arc<Mutex<Vec<(u32, u64)>>>);

    impl FrameSink for Recorder {
        fn refresh(&mut self, frame: &Arc<Frame>, refresh: u64) {
            self.0.lock().unwrap().push((frame.pixels()[0], refresh));
        }
    }

    fn frame(v: u32) -> Frame {
        Frame::from_pixels(2, 1, vec![v, v]).unwrap()
    }

    #[test]
    fn every_refresh_reaches_the_sink_and_glitches_show_in_the_stamps() {
        let seen = Arc::new(Mutex::new(Vec::new()));
        let mut out = MemoryOutput::new(2, 1, 60.0).with_sink(Box::new(Recorder(seen.clone())));
        out.inject(Glitch::Repeat { presented: 2 });
        out.inject(Glitch::Drop { presented: 4 });
        let stamps: Vec<FrameStamp> = (1..=5).map(|v| out.present(&frame(v)).unwrap()).collect();
        assert_eq!(
            stamps.iter().map(|s| s.refresh).collect::<Vec<_>>(),
            vec![1, 3, 4, 4, 5]
        );
        assert_eq!(first_misshown(0, &stamps), Some(1));
        assert_eq!(first_misshown(3, &stamps[2..]), Some(1));
        assert_eq!(out.hold(2).unwrap(), 7);
        // Frame 1 twice (the repeat), never frame 4 (the drop), frame 5 held twice more.
        assert_eq!(
            *seen.lock().unwrap(),
            vec![(1, 1), (1, 2), (2, 3), (3, 4), (5, 5), (5, 6), (5, 7)]
        );
        assert!(out.present(&Frame::black(3, 1)).is_err());
    }

    #[test]
    fn a_refresh_injected_before_a_read_reaches_the_sink_and_the_count() {
        let seen = Arc::new(Mutex::new(Vec::new()));
        let mut out = MemoryOutput::new(2, 1, 60.0).with_sink(Box::new(Recorder(seen.clone())));
        out.inject(Glitch::RefreshBeforeRead { read: 2 });
        assert_eq!(out.present(&frame(7)).unwrap().refresh, 1);
        assert_eq!(out.refresh_now().unwrap(), 1);
        assert_eq!(out.refresh_now().unwrap(), 2, "the injected VSYNC");
        assert_eq!(out.refresh_now().unwrap(), 2);
        assert_eq!(*seen.lock().unwrap(), vec![(7, 1), (7, 2)]);
    }
}
