//! Emulated DLPC350: pattern mode, LUT mailbox, exposure / frame period, validation, and
//! video-pattern mode — the video port's frames, their lock, and the bit planes a VSYNC-triggered
//! LUT shows from them.
//!
//! The emulator is a second reading of DLPU010 as TI's API source (`dlpc350_api.cpp`) gives
//! it, not a mirror of the driver: it parses every payload itself (the LUT's 24-bit words, the
//! port bytes), and reads frames through its own geometry of the DLP4500's diamond array.

use crate::core::{Fault, Handler, Outcome, Shared};
use crate::dlpc900::OpticsView;
use onepix_core::{
    BitMask, Modulator, Pattern, PatternBatch, Placement, SequenceTiming, TriggerMode,
};
use onepix_display::Frame;
use onepix_hw::dlpc350::commands::PatternEntry;
use onepix_hw::protocol::Command;
use std::sync::Arc;

/// DLPU010: a longer frame period than the exposure leaves at least this gap, µs.
const FRAME_GAP_US: u32 = 230;
/// DLPU010: the shortest 1-bit pattern exposure, µs (4225 Hz).
const MIN_1BIT_EXPOSURE_US: u32 = 235;
/// The DLP4500's mirror array, the pattern-display input's resolution (912 × 1140).
pub const DLP4500_COLUMNS: usize = 912;
/// Rows of the DLP4500's diamond array.
pub const DLP4500_ROWS: usize = 1140;

/// Validation bits the emulator can set (DLPU010 0x1A1A).
pub mod validation {
    /// Exposure or frame period invalid.
    pub const PERIOD: u8 = 0x01;
    /// Pattern LUT invalid (an entry missing or bad).
    pub const LUT: u8 = 0x02;
    /// Frame period shorter than exposure + 230 µs (and not equal).
    pub const GAP: u8 = 0x10;
}

/// One pattern the emulator showed in video-pattern mode.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct VideoShown {
    /// LUT position.
    pub lut_index: usize,
    /// The entry's pattern number (1-bit: bit plane, 0 = G0 … 23 = B7).
    pub pattern_number: u8,
    /// Refresh count of the frame in the buffer it came from (`None`: no frame swapped in yet).
    pub refresh: Option<u64>,
    /// The N×N mask the optics saw (`None` without a view, or a frame that does not decode).
    pub mask: Option<Arc<BitMask>>,
}

/// The video port as DLPU010 describes it: source and port width (0x1A00), pixel format
/// (0x1A02), port clock (0x1A03), channel swap (0x1A37), the lock 0x071C reports, the two frame
/// buffers, and a video-pattern run waiting for frames.
#[derive(Debug, Default)]
struct VideoPort {
    /// 0x1A00 byte: bits 2:0 source (0 parallel), bits 5:3 port width (1 = 24 bits).
    source: u8,
    /// 0x1A02 byte: 0 RGB 4:4:4.
    pixel_format: u8,
    /// 0x1A03 byte: port 1 clock A, B, C.
    port_clock: u8,
    /// 0x1A37 byte: port bit 7, swap bits 2:0.
    channel_swap: u8,
    /// A cable is in the port.
    cabled: bool,
    /// The port has locked to the frames arriving.
    locked: bool,
    /// Active resolution of the last frame.
    resolution: (u16, u16),
    /// Frames the cable delivered.
    frames: u64,
    /// The buffer the port writes: the latest frame and its refresh.
    back: Option<(Arc<Frame>, u64)>,
    /// The buffer the sequence shows: its refresh, and its cells decoded once (`None`: no
    /// view).
    front: Option<(u64, Option<Cells>)>,
    /// The video-pattern run started and not yet through.
    run: Option<VideoRun>,
}

/// A frame's cells as [`diamond_cells`] reads them, or why they do not decode.
type Cells = Result<Vec<u32>, String>;

/// A video-pattern sequence running: its LUT, how many patterns it shows, what it showed.
#[derive(Debug)]
struct VideoRun {
    order: Vec<PatternEntry>,
    to_show: usize,
    position: usize,
    shown: Vec<VideoShown>,
}

/// A pattern LUT entry as DLPU010's table lays out the 24-bit word the API sends low byte
/// first: bits 1:0 trigger type, 7:2 pattern number, 11:8 bit depth, 14:12 LEDs, 16 invert,
/// 17 black fill, 18 buffer swap, 19 trigger out held from the previous.
fn read_lut_word(b: &[u8]) -> PatternEntry {
    let w = b
        .iter()
        .take(3)
        .enumerate()
        .fold(0u32, |w, (i, &byte)| w | u32::from(byte) << (8 * i));
    let bit = |n: u32| w >> n & 1 == 1;
    PatternEntry {
        trigger: (w & 0x3) as u8,
        pattern_number: (w >> 2 & 0x3F) as u8,
        bit_depth: (w >> 8 & 0xF) as u8,
        leds: (w >> 12 & 0x7) as u8,
        invert: bit(16),
        insert_black: bit(17),
        buffer_swap: bit(18),
        trigger_out_previous: bit(19),
    }
}

/// The 24 bit planes of an XRGB8888 pixel as the DLPC350 reads its port: sub-channel A (green)
/// is planes 0–7, B (red) 8–15, C (blue) 16–23 — DLPU010's pattern-number table, G0 … B7.
fn pixel_planes(xrgb: u32) -> u32 {
    let (red, green, blue) = (xrgb >> 16 & 0xFF, xrgb >> 8 & 0xFF, xrgb & 0xFF);
    green | red << 8 | blue << 16
}

/// The 24-plane value of each of `view`'s N×N cells on a DLP4500 frame: the diamond array's
/// row pitch is half its column pitch, so a square cell (i, j) is `m` columns from
/// `origin_column + j·m` by `2·m` rows from `2·(origin_row + i·m)` (`m` the macro-pixel; the
/// view's rows count row pairs). Every cell must be uniform and every mirror outside dark.
pub fn diamond_cells(frame: &Frame, view: OpticsView) -> Result<Vec<u32>, String> {
    let n = view.size;
    let pl = view.placement;
    let m = pl.macro_pixel as usize;
    let (x0, y0) = (pl.origin_column as usize, 2 * pl.origin_row as usize);
    let (x1, y1) = (x0 + n * m, y0 + 2 * n * m);
    let (w, h) = (frame.width(), frame.height());
    if n == 0 || m == 0 || x1 > w || y1 > h {
        return Err(format!(
            "optics view {pl:?} for {n}×{n} does not fit the {w}×{h} diamond array"
        ));
    }
    let mut cells: Vec<Option<u32>> = vec![None; n * n];
    for y in 0..h {
        for (x, &p) in frame.row(y).iter().enumerate() {
            let v = pixel_planes(p);
            if !(x0..x1).contains(&x) || !(y0..y1).contains(&y) {
                if v != 0 {
                    return Err(format!("mirror ({x}, {y}) outside the view is on"));
                }
                continue;
            }
            let (i, j) = ((y - y0) / (2 * m), (x - x0) / m);
            match cells[i * n + j] {
                None => cells[i * n + j] = Some(v),
                Some(c) if c == v => {}
                Some(_) => return Err(format!("cell ({i}, {j}) is not uniform")),
            }
        }
    }
    Ok(cells.into_iter().map(|c| c.unwrap_or(0)).collect())
}

/// The DLPC350 model behind [`EmulatedDlpc350`].
#[derive(Default)]
pub struct Dlpc350Model {
    pattern_mode: bool,
    input_source: u8,
    trigger_mode: u8,
    exposure_us: u32,
    frame_period_us: u32,
    lut_entries: u8,
    repeat: bool,
    mailbox: u8,
    address: u8,
    lut: Vec<Option<PatternEntry>>,
    validation: Option<u8>,
    running: bool,
    shown: Vec<PatternEntry>,
    /// The image-index LUT as written through mailbox 1, by mailbox address.
    image_lut: Vec<Option<u8>>,
    /// Image-index LUT entries the configuration uses (0x1A31 byte 3, plus one).
    image_entries: u8,
    /// The flash image in the frame buffer before a sequence swaps one in: the one selected
    /// last (by the GUI, a splash, a previous sequence).
    buffered_image: u8,
    /// The flash image each shown pattern came from.
    shown_images: Vec<u8>,
    /// Patterns to display (0x1A31 byte 2, plus one).
    patterns_to_show: u16,
    /// The video port and a video-pattern run.
    video: VideoPort,
    /// Where the optics look (the view's rows count pairs of diamond rows).
    view: Option<OpticsView>,
    /// The simulated DMD behind the mirrors, shown every video run's masks.
    sink: Option<Box<dyn Modulator>>,
    /// Patterns shown in video-pattern mode, in order.
    video_shown: Vec<VideoShown>,
}

impl std::fmt::Debug for Dlpc350Model {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Dlpc350Model")
            .field("pattern_mode", &self.pattern_mode)
            .field("running", &self.running)
            .field("lut_entries", &self.lut_entries)
            .field("video", &self.video)
            .field("video_shown", &self.video_shown.len())
            .finish_non_exhaustive()
    }
}

fn nack(code: u8, text: &str) -> Outcome {
    Outcome::Nack(code, text.to_string())
}

impl Dlpc350Model {
    /// Whether pattern display mode is on.
    pub fn pattern_mode(&self) -> bool {
        self.pattern_mode
    }

    /// Exposure and frame period, in microseconds.
    pub fn timing_us(&self) -> (u32, u32) {
        (self.exposure_us, self.frame_period_us)
    }

    /// The pattern LUT as written through the mailbox.
    pub fn lut(&self) -> &[Option<PatternEntry>] {
        &self.lut
    }

    /// Whether the sequencer runs.
    pub fn running(&self) -> bool {
        self.running
    }

    /// Entries shown by every start, in order.
    pub fn shown(&self) -> &[PatternEntry] {
        &self.shown
    }

    /// The flash image each shown pattern's bit plane came from, in display order.
    pub fn shown_images(&self) -> &[u8] {
        &self.shown_images
    }

    /// The image-index LUT as written through mailbox 1.
    pub fn image_lut(&self) -> &[Option<u8>] {
        &self.image_lut
    }

    /// Put flash image `index` in the frame buffer, as selecting it outside a sequence does.
    pub fn select_flash_image(&mut self, index: u8) {
        self.buffered_image = index;
    }

    /// What one pass of the LUT shows, as DLPU010 reads: an entry with buffer swap set moves
    /// to the next entry of the image-index LUT (the first swap to its first entry), so a
    /// sequence shows the images that LUT selects; entries before any swap, or a swap to an
    /// entry never written, keep the image already in the buffer.
    fn one_pass(&mut self, n: usize) -> (Vec<PatternEntry>, Vec<u8>) {
        let mut next = 0usize;
        let entries: Vec<PatternEntry> = self.lut.iter().take(n).flatten().copied().collect();
        let mut images = Vec::with_capacity(entries.len());
        for e in &entries {
            if e.buffer_swap {
                let slot = next % usize::from(self.image_entries.max(1));
                if let Some(Some(img)) = self.image_lut.get(slot) {
                    self.buffered_image = *img;
                }
                next += 1;
            }
            images.push(self.buffered_image);
        }
        (entries, images)
    }

    /// Input source and trigger mode bytes last written.
    pub fn source_and_trigger(&self) -> (u8, u8) {
        (self.input_source, self.trigger_mode)
    }

    /// The video port's bytes — 0x1A00, 0x1A02, 0x1A03, 0x1A37 — and whether it is locked.
    pub fn video_port(&self) -> ([u8; 4], bool) {
        let v = &self.video;
        (
            [v.source, v.pixel_format, v.port_clock, v.channel_swap],
            v.locked,
        )
    }

    /// Frames the video cable delivered.
    pub fn video_frames(&self) -> u64 {
        self.video.frames
    }

    /// Patterns shown in video-pattern mode, in display order.
    pub fn video_shown(&self) -> &[VideoShown] {
        &self.video_shown
    }

    /// 0x071C: byte 0 bits 1:0 = 2 when locked, bytes 2:1 and 4:3 the active resolution.
    fn video_signal_status(&self) -> Vec<u8> {
        let v = &self.video;
        let mut data = vec![0u8; 28];
        data[0] = if v.locked { 0x02 } else { 0x00 };
        data[1..3].copy_from_slice(&v.resolution.0.to_le_bytes());
        data[3..5].copy_from_slice(&v.resolution.1.to_le_bytes());
        data
    }

    /// One refresh of the video port: the frame lands in the back buffer and locks the port
    /// when the parallel interface is the source; a running video-pattern sequence then shows,
    /// from the LUT position it reached, the entries up to the next triggered one — this VSYNC's
    /// — an entry with buffer swap first making the new frame the one on the mirrors.
    fn video_refresh(&mut self, frame: &Arc<Frame>, refresh: u64) {
        let v = &mut self.video;
        if !v.cabled {
            return;
        }
        v.frames += 1;
        v.resolution = (
            u16::try_from(frame.width()).unwrap_or(u16::MAX),
            u16::try_from(frame.height()).unwrap_or(u16::MAX),
        );
        v.locked = v.source & 0x07 == 0;
        v.back = Some((Arc::clone(frame), refresh));
        if !(self.pattern_mode && self.running && self.input_source == 0 && v.locked) {
            return;
        }
        let Some(mut run) = v.run.take() else {
            return;
        };
        let mut k = run.position;
        let mut span = Vec::new();
        while run.shown.len() + span.len() < run.to_show {
            let e = run.order[k % run.order.len()];
            if !span.is_empty() && e.trigger != 3 {
                break;
            }
            span.push((k % run.order.len(), e));
            k += 1;
        }
        run.position = k;
        for (lut_index, e) in span {
            if e.buffer_swap {
                if let Some((f, r)) = self.video.back.clone() {
                    let cells = self.view.map(|view| diamond_cells(&f, view));
                    self.video.front = Some((r, cells));
                }
            }
            let (refresh, mask) = match (&self.video.front, self.view) {
                (Some((r, Some(Ok(cells)))), Some(view)) => (
                    Some(*r),
                    Some(Arc::new(cell_mask(cells, view.size, e.pattern_number))),
                ),
                (Some((r, _)), _) => (Some(*r), None),
                (None, _) => (None, None),
            };
            run.shown.push(VideoShown {
                lut_index,
                pattern_number: e.pattern_number,
                refresh,
                mask,
            });
        }
        if run.shown.len() >= run.to_show {
            self.finish_video_run(run);
        } else {
            self.video.run = Some(run);
        }
    }

    /// A video run is through (or stopped): record it and show its masks to the optics, timed
    /// by 0x1A29 (the VSYNC is the controller's own clock: internally timed).
    fn finish_video_run(&mut self, run: VideoRun) {
        self.running = false;
        let (exposure_us, period_us) = (self.exposure_us, self.frame_period_us);
        if let (Some(sink), Some(view)) = (self.sink.as_mut(), self.view) {
            let patterns: Vec<Pattern> = run
                .shown
                .iter()
                .filter_map(|s| s.mask.clone())
                .map(Pattern::Mask)
                .collect();
            if !patterns.is_empty() {
                let batch = PatternBatch {
                    size: view.size,
                    patterns,
                    placement: Placement {
                        origin_column: 0,
                        origin_row: 0,
                        macro_pixel: 1,
                    },
                };
                let timing = SequenceTiming {
                    exposure_s: f64::from(exposure_us) * 1e-6,
                    dark_time_s: f64::from(period_us.saturating_sub(exposure_us)) * 1e-6,
                    trigger: TriggerMode::Internal,
                };
                let _ = sink.stop();
                // A failing optics sink has no host to tell mid-frame: the run's record stays.
                let _ = sink.load(&batch).and_then(|_| sink.start(&timing));
            }
        }
        self.video_shown.extend(run.shown);
    }

    /// Start from the video port: the port locked, VSYNC triggering, the 24-bit RGB port.
    fn start_video(&mut self) -> Outcome {
        let v = &self.video;
        if !v.locked {
            return nack(5, "video pattern start without a locked source");
        }
        if v.source != 0x08 || v.pixel_format != 0 {
            return nack(
                5,
                "video pattern display reads the 24-bit parallel port in RGB 4:4:4",
            );
        }
        if self.trigger_mode != 0 {
            return nack(
                3,
                "only VSYNC triggering (0x1A23 = 0) is emulated from the video port",
            );
        }
        let order: Vec<PatternEntry> = self
            .lut
            .iter()
            .take(usize::from(self.lut_entries))
            .flatten()
            .copied()
            .collect();
        if order.is_empty() {
            return nack(5, "no pattern LUT entries");
        }
        // Play once shows the patterns to display; repeat runs until stopped.
        let to_show = if self.repeat {
            usize::MAX
        } else {
            usize::from(self.patterns_to_show)
        };
        self.video.run = Some(VideoRun {
            order,
            to_show,
            position: 0,
            shown: Vec::new(),
        });
        self.running = true;
        Outcome::Ack(Vec::new())
    }

    fn validate(&self) -> u8 {
        let mut bits = 0;
        let (e, f) = (self.exposure_us, self.frame_period_us);
        let n = usize::from(self.lut_entries);
        let entries: Vec<Option<PatternEntry>> =
            (0..n).map(|i| self.lut.get(i).copied().flatten()).collect();
        let one_bit = entries.iter().flatten().any(|p| p.bit_depth == 1);
        if e == 0 || f < e || (one_bit && e < MIN_1BIT_EXPOSURE_US) {
            bits |= validation::PERIOD;
        } else if f != e && f < e + FRAME_GAP_US {
            bits |= validation::GAP;
        }
        // DLPU010's LUT rules as the API states them: bit depth 1..=8, a 1-bit pattern number
        // at most 24 (24: the fill); and the first entry triggered, as TI's LightCrafter 4500
        // GUI logic refuses otherwise ("First Item must be triggered").
        let bad = |p: &PatternEntry| {
            !(1..=8).contains(&p.bit_depth) || (p.bit_depth == 1 && p.pattern_number > 24)
        };
        if n == 0
            || entries.iter().any(|p| p.as_ref().is_none_or(bad))
            || entries
                .first()
                .copied()
                .flatten()
                .is_some_and(|p| p.trigger == 3)
        {
            bits |= validation::LUT;
        }
        bits
    }
}

impl Handler for Dlpc350Model {
    fn handle(&mut self, cmd: &Command) -> Outcome {
        let p = cmd.payload.as_slice();
        let ok = Outcome::Ack(Vec::new());
        let config_change = matches!(
            cmd.command,
            0x1A1B | 0x1A22 | 0x1A23 | 0x1A29 | 0x1A31 | 0x1A34
        ) && !cmd.is_read();
        if config_change && self.running {
            return nack(5, "stop the sequence before changing the configuration");
        }
        if config_change {
            self.validation = None;
        }
        match (cmd.command, cmd.is_read(), p) {
            (0x1A0C, true, _) => Outcome::Ack(vec![u8::from(self.running) << 1]),
            (0x071C, true, _) => Outcome::Ack(self.video_signal_status()),
            (0x1A00, false, [b]) => {
                if self.video.source != *b & 0x3F {
                    // Another source or width: the lock waits for the next frame.
                    self.video.locked = false;
                }
                self.video.source = *b & 0x3F;
                ok
            }
            (0x1A00, true, _) => Outcome::Ack(vec![self.video.source]),
            (0x1A02, false, [f @ 0..=2]) => {
                self.video.pixel_format = *f;
                ok
            }
            (0x1A03, false, [c @ 0..=2]) => {
                self.video.port_clock = *c;
                ok
            }
            (0x1A37, false, [b]) if b & 0x07 <= 5 => {
                self.video.channel_swap = *b & 0x87;
                ok
            }
            (0x1A1A, true, _) => Outcome::Ack(vec![self.validation.unwrap_or(0x80)]),
            (0x1A1A, false, [_]) => {
                self.validation = Some(self.validate());
                ok
            }
            (0x1A1B, false, [m @ (0 | 1)]) => {
                self.pattern_mode = *m == 1;
                ok
            }
            (0x1A22, false, [s]) => {
                self.input_source = *s;
                ok
            }
            (0x1A23, false, [t]) => {
                self.trigger_mode = *t;
                ok
            }
            (0x1A29, false, [a, b, c, d, e, f, g, h]) => {
                self.exposure_us = u32::from_le_bytes([*a, *b, *c, *d]);
                self.frame_period_us = u32::from_le_bytes([*e, *f, *g, *h]);
                ok
            }
            (0x1A31, false, [entries, repeat, to_show, images]) => {
                self.lut_entries = (entries & 0x7F) + 1;
                self.repeat = repeat & 1 == 1;
                self.patterns_to_show = u16::from(*to_show) + 1;
                self.image_entries = (images & 0x3F) + 1;
                ok
            }
            (0x1A32, false, [a]) => {
                self.address = a & 0x7F;
                ok
            }
            (0x1A33, false, [m @ 0..=3]) => {
                self.mailbox = *m;
                ok
            }
            (0x1A34, false, indices) if self.mailbox == 1 && !indices.is_empty() => {
                // One byte per flash image index, from the mailbox address on.
                for &index in indices {
                    let i = usize::from(self.address);
                    if i >= 64 {
                        return nack(6, "image-index LUT entry past 64");
                    }
                    if self.image_lut.len() <= i {
                        self.image_lut.resize(i + 1, None);
                    }
                    self.image_lut[i] = Some(index);
                    self.address = self.address.saturating_add(1);
                }
                ok
            }
            (0x1A34, false, words) if self.mailbox == 2 && !words.is_empty() => {
                // 3 bytes per entry (DLPC350_SendPatLut sends the whole LUT in one message).
                if !words.len().is_multiple_of(3) {
                    return nack(6, "pattern LUT data is not whole 3-byte entries");
                }
                for word in words.chunks_exact(3) {
                    let i = usize::from(self.address);
                    if self.lut.len() <= i {
                        self.lut.resize(i + 1, None);
                    }
                    self.lut[i] = Some(read_lut_word(word));
                    // The mailbox address auto-increments after each entry.
                    self.address = self.address.saturating_add(1) & 0x7F;
                }
                ok
            }
            (0x1A34, false, [_, _, _]) => nack(5, "pattern entry with the pattern mailbox closed"),
            (0x1A24, false, [0]) | (0x1A24, false, [1]) => {
                self.running = false;
                if let Some(run) = self.video.run.take() {
                    // A stopped video run shows the optics what it got through.
                    self.finish_video_run(run);
                }
                ok
            }
            (0x1A24, false, [2]) => {
                if !self.pattern_mode {
                    return nack(5, "start needs pattern display mode");
                }
                if self.validation != Some(0) {
                    return nack(5, "start needs a successful validation");
                }
                if self.input_source == 0 {
                    return self.start_video();
                }
                let (entries, images) = self.one_pass(usize::from(self.lut_entries));
                self.shown.extend(entries);
                self.shown_images.extend(images);
                self.running = self.repeat;
                ok
            }
            (0x0200, false, [_]) => ok,
            (c, _, _) => nack(
                3,
                &format!(
                    "command {c:#06x} with {} payload bytes not emulated",
                    p.len()
                ),
            ),
        }
    }
}

/// An emulated DLPC350 speaking USB HID reports: hand a clone to the driver as its transport.
pub type EmulatedDlpc350 = Shared<Dlpc350Model>;

impl EmulatedDlpc350 {
    /// A controller in video mode with an empty LUT.
    pub fn dlpc350() -> Self {
        Shared::new(Dlpc350Model::default())
    }

    /// Inject a fault.
    pub fn inject_fault(&self, fault: Fault) {
        self.lock().inject(fault);
    }

    /// Let the optics see `view` (its rows count pairs of diamond rows): every pattern shown
    /// from the video port is turned into an N×N mask.
    pub fn with_view(self, view: OpticsView) -> Self {
        self.lock().handler.view = Some(view);
        self
    }

    /// Also load and start `sink` (a simulated DMD on an N×N scene) with the masks of every
    /// video run, so the simulated photodiode sees exactly what the mirrors show.
    pub fn with_optics(self, view: OpticsView, sink: Box<dyn Modulator>) -> Self {
        {
            let mut core = self.lock();
            core.handler.view = Some(view);
            core.handler.sink = Some(sink);
        }
        self
    }

    /// An HDMI cable into the video port: hand it to an output as its sink.
    pub fn video_cable(&self) -> VideoCable {
        self.lock().handler.video.cabled = true;
        VideoCable {
            controller: self.clone(),
        }
    }

    /// A memory output in the DLP4500's native 912 × 1140 mode at `refresh_hz`, cabled in.
    pub fn memory_output(&self, refresh_hz: f64) -> onepix_display::MemoryOutput {
        onepix_display::MemoryOutput::new(DLP4500_COLUMNS, DLP4500_ROWS, refresh_hz)
            .with_sink(Box::new(self.video_cable()))
    }
}

/// Bit `plane` of every cell of [`diamond_cells`] as an N×N mask.
fn cell_mask(cells: &[u32], n: usize, plane: u8) -> BitMask {
    let mut mask = BitMask::zeros(n);
    for i in 0..n {
        for j in 0..n {
            mask.set(i, j, cells[i * n + j] >> plane & 1 == 1);
        }
    }
    mask
}

/// The cable from an output to the emulated controller's video port: every refresh of the
/// output reaches it.
#[derive(Debug, Clone)]
pub struct VideoCable {
    controller: EmulatedDlpc350,
}

impl onepix_display::FrameSink for VideoCable {
    fn refresh(&mut self, frame: &Arc<Frame>, refresh: u64) {
        self.controller.lock().handler.video_refresh(frame, refresh);
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use onepix_core::DeviceErrorKind;
    use onepix_hw::dlpc350::{Dlpc350, Dlpc350Sequence};
    use onepix_hw::HidTransport;
    use proptest::prelude::*;
    use std::time::Duration;

    fn entry(bit: u8) -> PatternEntry {
        PatternEntry {
            trigger: 0,
            pattern_number: bit,
            bit_depth: 1,
            leds: 7,
            invert: false,
            insert_black: true,
            buffer_swap: bit == 0,
            trigger_out_previous: false,
        }
    }

    #[test]
    fn sequence_goes_through_the_mailbox_and_validates() {
        let emu = EmulatedDlpc350::dlpc350();
        let mut d = Dlpc350::new(emu.clone(), Duration::from_millis(10)).unwrap();
        let seq = Dlpc350Sequence {
            entries: (0..24).map(entry).collect(),
            images: vec![0],
            exposure_us: 1000,
            frame_period_us: 1230,
            repeat: false,
        };
        d.configure(&seq).unwrap();
        d.start().unwrap();
        let core = emu.lock();
        let m = &core.handler;
        assert!(m.pattern_mode());
        assert_eq!(m.timing_us(), (1000, 1230));
        assert_eq!(m.source_and_trigger(), (3, 1));
        assert_eq!(m.shown(), seq.entries.as_slice());
        assert!(!m.running());
    }

    /// Issue 17: the driver chose flash as the source but never wrote the image-index LUT, so
    /// the mirrors showed whichever image was selected last. Now the LUT picks them.
    #[test]
    fn the_sequence_shows_the_images_its_image_lut_selects() {
        let emu = EmulatedDlpc350::dlpc350();
        emu.lock().handler.select_flash_image(5);
        let mut d = Dlpc350::new(emu.clone(), Duration::from_millis(10)).unwrap();
        // 48 bit planes from two flash images: a buffer swap before plane 0 of each.
        let entries: Vec<PatternEntry> = (0..48).map(|i| entry(i % 24)).collect();
        let seq = Dlpc350Sequence {
            entries,
            images: vec![2, 7],
            exposure_us: 1000,
            frame_period_us: 1000,
            repeat: false,
        };
        d.configure(&seq).unwrap();
        d.start().unwrap();
        let core = emu.lock();
        assert_eq!(core.handler.image_lut(), &[Some(2), Some(7)]);
        let shown = core.handler.shown_images();
        assert_eq!(shown.len(), 48);
        assert!(shown[..24].iter().all(|&i| i == 2), "{shown:?}");
        assert!(shown[24..].iter().all(|&i| i == 7), "{shown:?}");
        // The image selected last (5) is not shown.
        assert!(!shown.contains(&5));
        // The image-index LUT went through mailbox 1, as DLPU010 lays it out.
        let seen: Vec<u16> = core.commands_seen().iter().map(|c| c.0).collect();
        let open_images = seen
            .windows(3)
            .position(|w| w == [0x1A33, 0x1A32, 0x1A34])
            .is_some();
        assert!(open_images, "{seen:04x?}");
    }

    /// The same configuration without the image-index LUT (what the driver sent before): the
    /// emulator shows the image already in the buffer, as the controller does.
    #[test]
    fn without_an_image_lut_the_last_selected_image_is_shown() {
        use onepix_hw::dlpc350::commands::*;
        let emu = EmulatedDlpc350::dlpc350();
        emu.lock().handler.select_flash_image(5);
        let mut d = Dlpc350::new(emu.clone(), Duration::from_millis(10)).unwrap();
        d.send_command(&SetPatternMode(true)).unwrap();
        d.send_command(&PatternInputSource(3)).unwrap();
        d.send_command(&PatternConfig {
            lut_entries: 2,
            repeat: false,
            patterns_to_show: 2,
            image_entries: 1,
        })
        .unwrap();
        d.send_command(&ExposureFramePeriod {
            exposure_us: 1000,
            frame_period_us: 1000,
        })
        .unwrap();
        d.send_command(&OpenMailbox(Mailbox::Pattern)).unwrap();
        for i in 0..2u8 {
            d.send_command(&MailboxAddress(i)).unwrap();
            d.send_command(&MailboxEntry(entry(i))).unwrap();
        }
        d.send_command(&OpenMailbox(Mailbox::Close)).unwrap();
        d.validate().unwrap();
        d.start().unwrap();
        assert_eq!(emu.lock().handler.shown_images(), &[5, 5]);
    }

    #[test]
    fn invalid_timing_is_caught_by_the_driver_and_by_validation() {
        let emu = EmulatedDlpc350::dlpc350();
        let mut d = Dlpc350::new(emu.clone(), Duration::from_millis(10)).unwrap();
        let bad = Dlpc350Sequence {
            entries: vec![entry(0)],
            images: vec![0],
            exposure_us: 1000,
            frame_period_us: 1100,
            repeat: false,
        };
        assert!(d.configure(&bad).is_err());
        // Bypass the driver's check: the controller's validation flags the gap.
        d.send_command(&onepix_hw::dlpc350::commands::ExposureFramePeriod {
            exposure_us: 1000,
            frame_period_us: 1100,
        })
        .unwrap();
        let err = d.validate().unwrap_err();
        // Gap (bit 4) and the empty LUT (bit 1).
        assert!(err.to_string().contains("0x12"), "{err}");
        assert_eq!(err.kind(), DeviceErrorKind::InvalidConfiguration);
        let err = d.start().unwrap_err();
        assert!(
            matches!(err, onepix_hw::DlpcError::Nack { code: Some(5), .. }),
            "{err}"
        );
    }

    #[test]
    fn faults_reach_the_driver() {
        let emu = EmulatedDlpc350::dlpc350();
        let mut d = Dlpc350::new(emu.clone(), Duration::from_millis(10)).unwrap();
        emu.inject_fault(Fault::Stall { command: 0x1A24 });
        assert_eq!(d.stop().unwrap_err().kind(), DeviceErrorKind::Timeout);
        emu.lock().clear_faults();
        emu.inject_fault(Fault::Nack {
            command: 0x1A33,
            code: 6,
        });
        let seq = Dlpc350Sequence {
            entries: vec![entry(0)],
            images: vec![0],
            exposure_us: 500,
            frame_period_us: 500,
            repeat: true,
        };
        let err = d.configure(&seq).unwrap_err();
        assert!(
            matches!(err, onepix_hw::DlpcError::Nack { code: Some(6), .. }),
            "{err}"
        );
    }

    fn raw(emu: &mut EmulatedDlpc350, flags: u8, command: u16, payload: &[u8]) -> (u8, Vec<u8>) {
        for r in onepix_hw::protocol::frame(flags, 7, command, payload).unwrap() {
            emu.write(&r).unwrap();
        }
        let first = emu.read(Duration::ZERO).unwrap();
        let len = usize::from(u16::from_le_bytes([first[2], first[3]]));
        (first[0], first[4..4 + len.min(60)].to_vec())
    }

    fn acked(emu: &mut EmulatedDlpc350, command: u16, payload: &[u8]) -> bool {
        raw(emu, 0x40, command, payload).0 & 0x20 == 0
    }

    /// The emulator's own reading, from raw bytes laid out as TI's API writes them: the port
    /// locks to frames only with the parallel interface as source (0x1A00 bits 2:0 = 0), and
    /// 0x071C reports it in bits 1:0 (= 2) with the frame's resolution; a video-pattern start
    /// needs a validation, the lock, the 24-bit RGB port and VSYNC triggering; a LUT whose first
    /// entry is not triggered fails validation (bit 1).
    #[test]
    fn video_pattern_start_needs_validation_lock_and_the_24_bit_port() {
        use onepix_display::{Frame, FrameOutput};
        let mut emu = EmulatedDlpc350::dlpc350();
        let mut out = emu.memory_output(60.0);
        let black = Frame::black(912, 1140);
        // Test pattern generator as the source: frames arrive, nothing locks.
        assert!(acked(&mut emu, 0x1A00, &[0x01]));
        out.present(&black).unwrap();
        let (_, status) = raw(&mut emu, 0xC0, 0x071C, &[]);
        assert_eq!(status.len(), 28);
        assert_eq!(status[0] & 0x03, 0);
        // Parallel, 24 bits (0x08): the next frame locks, at 912 × 1140 (0x0390, 0x0474).
        assert!(acked(&mut emu, 0x1A00, &[0x08]));
        out.present(&black).unwrap();
        let (_, status) = raw(&mut emu, 0xC0, 0x071C, &[]);
        assert_eq!(&status[..5], &[0x02, 0x90, 0x03, 0x74, 0x04]);
        // Pattern mode from the video port, VSYNC, one entry 0x067100 (G0, triggered, swap).
        assert!(acked(&mut emu, 0x1A1B, &[1]));
        assert!(acked(&mut emu, 0x1A22, &[0]));
        assert!(acked(&mut emu, 0x1A23, &[0]));
        assert!(acked(&mut emu, 0x1A31, &[0, 0, 0, 0]));
        assert!(acked(&mut emu, 0x1A29, &[0xCC, 1, 0, 0, 0xB2, 2, 0, 0]));
        assert!(acked(&mut emu, 0x1A33, &[2]));
        assert!(acked(&mut emu, 0x1A32, &[0]));
        // Untriggered first entry (type 3, 0x067103): validation bit 1.
        assert!(acked(&mut emu, 0x1A34, &[0x03, 0x71, 0x06]));
        assert!(acked(&mut emu, 0x1A33, &[0]));
        // Not validated yet: start refused.
        assert!(!acked(&mut emu, 0x1A24, &[2]));
        assert!(acked(&mut emu, 0x1A1A, &[0]));
        assert_eq!(raw(&mut emu, 0xC0, 0x1A1A, &[]).1[0], validation::LUT);
        assert!(!acked(&mut emu, 0x1A24, &[2]));
        assert!(acked(&mut emu, 0x1A33, &[2]));
        assert!(acked(&mut emu, 0x1A32, &[0]));
        assert!(acked(&mut emu, 0x1A34, &[0x00, 0x71, 0x06]));
        assert!(acked(&mut emu, 0x1A33, &[0]));
        assert!(acked(&mut emu, 0x1A1A, &[0]));
        assert_eq!(raw(&mut emu, 0xC0, 0x1A1A, &[]).1[0], 0);
        // A 30-bit port (0x00) drops the lock until the next frame, and is not what
        // video-pattern display reads even once locked again.
        assert!(acked(&mut emu, 0x1A00, &[0x00]));
        assert!(!acked(&mut emu, 0x1A24, &[2]));
        out.present(&black).unwrap();
        assert!(!acked(&mut emu, 0x1A24, &[2]));
        assert!(acked(&mut emu, 0x1A00, &[0x08]));
        out.present(&black).unwrap();
        assert!(acked(&mut emu, 0x1A24, &[2]));
        assert!(emu.lock().handler.running());
        out.present(&black).unwrap();
        let core = emu.lock();
        assert!(!core.handler.running(), "once through: one pattern shown");
        assert_eq!(core.handler.video_shown().len(), 1);
        assert_eq!(core.handler.video_port(), ([0x08, 0, 0, 0], true));
    }

    /// The diamond geometry, read by the emulator itself: a cell of the view is `m` columns by
    /// `2·m` rows from row `2·origin_row`; a frame lit in R0 over exactly the cells' mirrors
    /// shows plane 8 (R0) all on and planes 0 (G0) and 16 (B0) all off; lighting only the top
    /// half of a cell's rows makes the cell non-uniform (no mask); a mirror lit one row below the
    /// view is outside it. Buffer swap: an entry without it shows the frame swapped in before.
    #[test]
    fn video_frames_are_read_as_cells_of_two_diamond_rows() {
        use onepix_core::Placement;
        use onepix_display::{Frame, FrameOutput};
        let n = 2;
        let placement = Placement {
            origin_column: 100,
            origin_row: 50,
            macro_pixel: 10,
        };
        let mut emu = EmulatedDlpc350::dlpc350().with_view(OpticsView { size: n, placement });
        let mut out = emu.memory_output(60.0);
        let lit = |rows: std::ops::Range<usize>| {
            let mut pixels = vec![0u32; 912 * 1140];
            for y in rows {
                pixels[y * 912 + 100..y * 912 + 110].fill(0x01_00_00);
            }
            Frame::from_pixels(912, 1140, pixels).unwrap()
        };
        assert!(acked(&mut emu, 0x1A00, &[0x08]));
        out.present(&Frame::black(912, 1140)).unwrap();
        for (c, p) in [
            (0x1A1B, &[1u8][..]),
            (0x1A22, &[0]),
            (0x1A23, &[0]),
            // 4 entries, play once, 4 patterns.
            (0x1A31, &[3, 0, 3, 0]),
            (0x1A29, &[0xCC, 1, 0, 0, 0xB2, 2, 0, 0]),
            (0x1A33, &[2]),
            (0x1A32, &[0]),
            // Frame 1: R0 (8, triggered, swap), G0 (0), B0 (16); frame 2: R0 without a swap.
            (
                0x1A34,
                &[
                    0x20, 0x71, 0x06, 0x03, 0x71, 0x02, 0x43, 0x71, 0x02, 0x20, 0x71, 0x02,
                ],
            ),
            (0x1A33, &[0]),
            (0x1A1A, &[0]),
            (0x1A24, &[2]),
        ] {
            assert!(acked(&mut emu, c, p), "{c:#06x}");
        }
        // Rows 2·50 = 100 .. 100 + 2·2·10 = 140, columns 100..110: the left column of cells.
        out.present(&lit(100..140)).unwrap();
        // The next frame is lit outside the view, but the last entry does not swap it in.
        out.present(&lit(140..141)).unwrap();
        {
            let core = emu.lock();
            let shown = core.handler.video_shown();
            assert_eq!(shown.len(), 4);
            let on = |i: usize| shown[i].mask.as_ref().map(|m| m.count_on());
            assert_eq!(
                (on(0), on(1), on(2), on(3)),
                (Some(2), Some(0), Some(0), Some(2))
            );
            assert_eq!(
                shown.iter().map(|s| s.pattern_number).collect::<Vec<_>>(),
                [8, 0, 16, 8]
            );
            // The left column of cells: (0, 0) and (1, 0).
            let m = shown[0].mask.as_ref().unwrap();
            assert!(m.get(0, 0) && m.get(1, 0) && !m.get(0, 1));
            assert_eq!(shown[3].refresh, shown[0].refresh);
        }
        // Half a cell's rows lit: not uniform; one row past the view: outside.
        let frame = lit(100..110);
        let view = OpticsView { size: n, placement };
        let e = diamond_cells(&frame, view).unwrap_err();
        assert!(e.contains("not uniform"), "{e}");
        let e = diamond_cells(&lit(100..141), view).unwrap_err();
        assert!(e.contains("outside"), "{e}");
        assert_eq!(
            diamond_cells(&lit(120..140), view).unwrap(),
            [0, 0, 1 << 8, 0]
        );
    }

    proptest! {
        #[test]
        fn emulator_packet_parser_never_panics(bytes in proptest::collection::vec(any::<u8>(), 64..=64 * 16)) {
            let mut emu = EmulatedDlpc350::dlpc350();
            for c in bytes.chunks_exact(64) {
                let r: [u8; 64] = c.try_into().unwrap();
                let _ = emu.write(&r);
                let _ = emu.read(Duration::ZERO);
            }
        }
    }
}
