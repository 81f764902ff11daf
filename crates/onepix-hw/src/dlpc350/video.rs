//! The DLPC350's (LightCrafter 4500) video-pattern mode: every 24-bit frame of the video port
//! is 24 binary patterns, so nothing is uploaded over USB.
//!
//! Every command and byte is TI's DLPC350 API's (`dlpc350_api.cpp`, which implements DLPU010):
//! setup stops the sequence (`DLPC350_PatternDisplay(0)`, 0x1A24 = 0), selects video mode
//! (`DLPC350_SetMode(false)`, 0x1A1B = 0), the 24-bit parallel port
//! (`DLPC350_SetInputSource(0, 1)`, 0x1A00 = 0x08) and RGB 4:4:4 (`DLPC350_SetPixelFormat(0)`,
//! 0x1A02 = 0) — optionally the port clock (0x1A03) and channel swap (0x1A37) — then polls the
//! video signal status (`DLPC350_GetVideoSignalStatus`, 0x071C) until bits 1:0 say locked
//! (`DLPC350_isSourceLocked`) and the active resolution is the DMD's 912×1140, and only then
//! switches to pattern display (0x1A1B = 1) from the video port
//! (`DLPC350_SetPatternDisplayMode(true)`, 0x1A22 = 0) triggered by VSYNC
//! (`DLPC350_SetPatternTriggerMode(0)`, 0x1A23 = 0). Each load writes the batch's LUT as
//! `DLPC350_SendPatLut` does (mailbox 2 opened with 0x1A33, offset 0 with 0x1A32, every entry
//! in one 0x1A34 message, mailbox closed): entry `k` is 1-bit pattern number `k mod 24` — bit
//! plane G0–G7, R0–R7, B0–B7 of its frame (DLPU010's pattern-number table) — and the first entry
//! of every frame is triggered (type 0, which VSYNC mode fires on the frame's VSYNC) and swaps
//! the buffer to the new frame, the other 23 continue from the previous (type 3). Then the LUT
//! control (`DLPC350_SetPatternConfig`, 0x1A31: entries, play once, as many patterns as
//! entries), the exposure and pattern period (0x1A29) and the validation
//! (`DLPC350_ValidatePatLutData`, 0x1A1A written, then read until bit 7 clears, bits 4:0 zero).
//! Each start checks that 24 exposures fit one refresh, starts the sequence (0x1A24 = 2),
//! renders the batch 24 patterns a frame and presents the frames one refresh each; the
//! output's frame counter gives away a frame the display path dropped or repeated, and the
//! patterns from it on are reported as not shown ([`Modulator::last_run_report`]).
//!
//! Geometry: the DLP4500's 912 × 1140 diamond array has a row pitch of half its column pitch,
//! so the driver describes it as 912 × 570 square cells (a column by a pair of rows) and draws
//! every macro-pixel of the engine's placement as `macro_pixel` columns × `2 · macro_pixel`
//! rows (docs/dev/decisions.md).

use super::commands::{
    DataChannelSwap, ExposureFramePeriod, InputSourceSelect, Mailbox, MailboxAddress,
    MailboxEntries, OpenMailbox, PatternConfig, PatternEntry, PatternInputSource, PatternStartStop,
    PatternTriggerMode, PixelFormat, PortClock, SetPatternMode, VideoSignal, VideoSignalStatus,
    MIN_FRAME_GAP_US,
};
use super::Dlpc350;
use crate::error::DlpcError;
use crate::protocol::Request;
use crate::transport::{HidTransport, REPORT_LEN};
use crate::video::{check_frame_period, output_error, start_and_present};
use onepix_core::pairing::ModulatorReport;
use onepix_core::{
    DeviceError, LinkUsage, Modulator, ModulatorInfo, PatternBatch, SequenceTiming, TriggerMode,
};
use onepix_display::{Frame, FrameLayout, FrameOutput, PLANES_PER_FRAME};
use std::time::Instant;

/// Device name in errors.
pub const DEVICE: &str = "DLPC350";
/// DLP4500 mirror columns (the video-pattern input's width).
pub const COLUMNS: u32 = 912;
/// DLP4500 mirror rows (the video-pattern input's height).
pub const ROWS: u32 = 1140;
/// Mirror rows per square cell: the diamond array's row pitch is half its column pitch.
pub const ROW_SCALE: u32 = 2;
/// Shortest 1-bit exposure, µs (the DLPC350's 4225 Hz 1-bit rate).
pub const MIN_EXPOSURE_US: u32 = 235;
/// Frames one LUT holds: 128 entries (0x1A31 byte 0) of 24 patterns each.
pub const MAX_FRAMES_PER_BATCH: usize = 128 / PLANES_PER_FRAME;
/// Longest exposure or period accepted, µs (well past a 1 Hz refresh).
const MAX_TIME_US: u32 = 10_000_000;
/// LUT trigger type of a frame's first entry: 0, which VSYNC trigger mode fires on VSYNC.
pub const TRIGGER_VSYNC: u8 = 0;
/// LUT trigger type of the other entries: 3, no trigger, continue from the previous.
pub const TRIGGER_CONTINUE: u8 = 3;

/// Video-pattern settings of the DLPC350.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct VideoConfig {
    /// Port 1 clock to select (0x1A03); `None` keeps the board's (the LightCrafter 4500's
    /// firmware sets the one its HDMI receiver drives).
    pub port_clock: Option<PortClock>,
    /// Port 1 data channel swap to select (0x1A37), 0..=5; `None` keeps the board's.
    pub channel_swap: Option<u8>,
    /// Refreshes to wait for the source lock before giving up (each poll waits one refresh of
    /// the output, which keeps sending frames meanwhile).
    pub lock_refreshes: u64,
    /// Frames one batch spans, 1..=5 (the LUT holds 128 entries, 24 a frame).
    pub frames_per_batch: usize,
    /// LEDs lit during every pattern (LUT bits 14:12: 1 red, 2 green, 4 blue).
    pub leds: u8,
}

impl Default for VideoConfig {
    fn default() -> Self {
        Self {
            port_clock: None,
            channel_swap: None,
            lock_refreshes: 120,
            frames_per_batch: MAX_FRAMES_PER_BATCH,
            leds: 7,
        }
    }
}

impl VideoConfig {
    /// Check every field's range.
    pub fn validate(&self) -> Result<(), DlpcError> {
        if !(1..=MAX_FRAMES_PER_BATCH).contains(&self.frames_per_batch) {
            return Err(DlpcError::invalid(
                "frames_per_batch",
                self.frames_per_batch,
                format!("1..={MAX_FRAMES_PER_BATCH} (the 128-entry LUT holds 24 patterns a frame)"),
            ));
        }
        if self.leds > 7 {
            return Err(DlpcError::invalid("leds", self.leds, "0..=7"));
        }
        if let Some(c) = self.port_clock {
            c.validate()?;
        }
        if let Some(swap) = self.channel_swap {
            DataChannelSwap { port: 0, swap }.validate()?;
        }
        Ok(())
    }
}

/// LUT entry `k` of a video-pattern batch: 1-bit pattern number `k mod 24` (bit plane G0–B7 of
/// its frame), the first of each frame triggered by VSYNC and swapping the buffer to the new
/// frame, a black fill after it when the pattern has a dark time.
pub fn video_lut_entry(k: usize, insert_black: bool, leds: u8) -> PatternEntry {
    let first = k.is_multiple_of(PLANES_PER_FRAME);
    PatternEntry {
        trigger: if first {
            TRIGGER_VSYNC
        } else {
            TRIGGER_CONTINUE
        },
        pattern_number: (k % PLANES_PER_FRAME) as u8,
        bit_depth: 1,
        leds,
        invert: false,
        insert_black,
        buffer_swap: first,
        trigger_out_previous: false,
    }
}

/// Every setup command, in the order [`Dlpc350Video::new`] sends them (optional ones left out).
pub fn setup_commands() -> [u16; 8] {
    [
        PatternStartStop(0).command(),
        SetPatternMode(false).command(),
        InputSourceSelect::PARALLEL_24.command(),
        PixelFormat::RGB444.command(),
        VideoSignalStatus.command(),
        SetPatternMode(true).command(),
        PatternInputSource(0).command(),
        PatternTriggerMode(0).command(),
    ]
}

/// The DLPC350 in video-pattern mode: the USB link sets it up, a [`FrameOutput`] carries the
/// patterns.
pub struct Dlpc350Video<T, O> {
    dlpc: Dlpc350<T>,
    output: O,
    config: VideoConfig,
    batch: Option<PatternBatch>,
    /// LUT timing (exposure, dark µs) as last written for the loaded batch.
    lut_timing: Option<(u32, u32)>,
    /// Timing of the last start, used by the next load's LUT.
    last_timing: (u32, u32),
    frame: Frame,
    report: ModulatorReport,
    link: LinkUsage,
    frames_shown: u64,
    runs_misshown: u64,
    signal: VideoSignal,
}

impl<T, O: FrameOutput> std::fmt::Debug for Dlpc350Video<T, O> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Dlpc350Video")
            .field("output", self.output.info())
            .field("config", &self.config)
            .field("signal", &self.signal)
            .field("frames_shown", &self.frames_shown)
            .finish_non_exhaustive()
    }
}

/// Whole microseconds of `seconds`, in `min_us..=MAX_TIME_US`.
fn to_us(field: &'static str, seconds: f64, min_us: u32) -> Result<u32, DlpcError> {
    crate::timing::whole_us(field, seconds, min_us, MAX_TIME_US)
}

impl<T: HidTransport, O: FrameOutput> Dlpc350Video<T, O> {
    /// Set an opened controller up for video-pattern mode on `output` and wait for the source
    /// lock, in the API's order (see the module documentation).
    pub fn new(
        mut dlpc: Dlpc350<T>,
        mut output: O,
        config: VideoConfig,
    ) -> Result<Self, DlpcError> {
        config.validate()?;
        let info = output.info().clone();
        if (info.width, info.height) != (COLUMNS as usize, ROWS as usize) {
            return Err(DlpcError::invalid(
                "output",
                format!("{} at {}×{}", info.name, info.width, info.height),
                format!(
                    "an output in the DLP4500's native mode {COLUMNS}×{ROWS} (one pixel per mirror)"
                ),
            ));
        }
        // DLPU010: pattern display streams from the video port at up to 120 Hz.
        if !(info.refresh_hz.is_finite() && (1.0..=120.0).contains(&info.refresh_hz)) {
            return Err(DlpcError::invalid(
                "output.refresh_hz",
                info.refresh_hz,
                "1..=120 Hz",
            ));
        }
        let started = Instant::now();
        let s = &mut dlpc.session;
        s.send_command(&PatternStartStop(0))?;
        // The input port is set up and locked in video mode, as TI's examples switch sources.
        s.send_command(&SetPatternMode(false))?;
        s.send_command(&InputSourceSelect::PARALLEL_24)?;
        s.send_command(&PixelFormat::RGB444)?;
        if let Some(c) = config.port_clock {
            s.send_command(&c)?;
        }
        if let Some(swap) = config.channel_swap {
            s.send_command(&DataChannelSwap { port: 0, swap })?;
        }
        // A black frame on the output: the port locks to a signal.
        output
            .present(&Frame::black(info.width, info.height))
            .map_err(|e| output_error(&info.name, e))?;
        let mut signal = None;
        for _ in 0..=config.lock_refreshes {
            let s = dlpc.session.send_command(&VideoSignalStatus)?;
            if s.locked() {
                signal = Some(s);
                break;
            }
            output.hold(1).map_err(|e| output_error(&info.name, e))?;
        }
        let Some(signal) = signal else {
            return Err(DlpcError::invalid(
                "video source",
                format!(
                    "not locked after {} refreshes of {}",
                    config.lock_refreshes, info.name
                ),
                "a locked source (0x071C bits 1:0 = 2): check the HDMI cable and the output's mode",
            ));
        };
        if (u32::from(signal.h_res), u32::from(signal.v_res)) != (COLUMNS, ROWS) {
            return Err(DlpcError::invalid(
                "output",
                format!(
                    "{}: the controller sees {}×{}",
                    info.name, signal.h_res, signal.v_res
                ),
                format!("{COLUMNS}×{ROWS}, the resolution pattern display assumes (DLPU010)"),
            ));
        }
        let s = &mut dlpc.session;
        s.send_command(&SetPatternMode(true))?;
        s.send_command(&PatternInputSource(0))?;
        s.send_command(&PatternTriggerMode(0))?;
        let mut link = LinkUsage::default();
        link.upload_s += started.elapsed().as_secs_f64()
            + dlpc.session.transport().modelled_time().as_secs_f64();
        Ok(Self {
            dlpc,
            output,
            config,
            batch: None,
            lut_timing: None,
            last_timing: (MIN_EXPOSURE_US, 0),
            frame: Frame::black(info.width, info.height),
            report: ModulatorReport::default(),
            link,
            frames_shown: 0,
            runs_misshown: 0,
            signal,
        })
    }

    /// The controller underneath.
    pub fn controller(&self) -> &Dlpc350<T> {
        &self.dlpc
    }

    /// The output the frames go to.
    pub fn output(&self) -> &O {
        &self.output
    }

    /// The output, mutably (inject glitches into a memory output in tests).
    pub fn output_mut(&mut self) -> &mut O {
        &mut self.output
    }

    /// The video signal status the lock was read with.
    pub fn signal(&self) -> VideoSignal {
        self.signal
    }

    /// Frames presented by starts since open.
    pub fn frames_shown(&self) -> u64 {
        self.frames_shown
    }

    /// Starts whose frames the display path dropped or repeated.
    pub fn runs_misshown(&self) -> u64 {
        self.runs_misshown
    }

    fn pattern_memory(&self) -> usize {
        PLANES_PER_FRAME * self.config.frames_per_batch
    }

    /// The batch's layout on the frame: the placement counts rows in pairs ([`ROW_SCALE`]).
    fn layout(batch: &PatternBatch) -> FrameLayout {
        FrameLayout {
            width: COLUMNS as usize,
            height: ROWS as usize,
            size: batch.size,
            placement: batch.placement,
        }
    }

    fn timed<R>(&mut self, f: impl FnOnce(&mut Self) -> R) -> R {
        let (wall, modelled) = (Instant::now(), self.dlpc.transport().modelled_time());
        let out = f(self);
        let modelled = self
            .dlpc
            .transport()
            .modelled_time()
            .saturating_sub(modelled);
        self.link.upload_s += (wall.elapsed() + modelled).as_secs_f64();
        out
    }

    /// The batch's LUT, its control, the timing and the validation (the sequence stopped).
    fn write_sequence(
        &mut self,
        patterns: usize,
        (exposure_us, dark_time_us): (u32, u32),
    ) -> Result<(), DlpcError> {
        let before = self.dlpc.session.reports_written();
        let config = PatternConfig {
            lut_entries: patterns as u8,
            repeat: false,
            patterns_to_show: patterns as u16,
            // Irrelevant for the video port (the API's note), and 1 is the least it encodes.
            image_entries: 1,
        };
        config.validate()?;
        let timing = ExposureFramePeriod {
            exposure_us,
            frame_period_us: exposure_us + dark_time_us,
        };
        timing.validate()?;
        let entries: Vec<PatternEntry> = (0..patterns)
            .map(|k| video_lut_entry(k, dark_time_us > 0, self.config.leds))
            .collect();
        for e in &entries {
            e.validate()?;
        }
        let s = &mut self.dlpc.session;
        let result = s
            .send_command(&config)
            .and_then(|_| s.send_command(&timing))
            .and_then(|_| s.send_command(&OpenMailbox(Mailbox::Pattern)))
            .and_then(|_| s.send_command(&MailboxAddress(0)))
            .and_then(|_| s.send_command(&MailboxEntries(entries)))
            .and_then(|_| s.send_command(&OpenMailbox(Mailbox::Close)))
            .and_then(|_| self.dlpc.validate());
        let reports = self.dlpc.session.reports_written().saturating_sub(before);
        self.link.upload_bytes += reports * REPORT_LEN as u64;
        result
    }

    fn load_inner(&mut self, batch: &PatternBatch) -> Result<(), DlpcError> {
        self.batch = None;
        let memory = self.pattern_memory();
        if batch.patterns.is_empty() || batch.patterns.len() > memory {
            return Err(DlpcError::invalid(
                "patterns",
                batch.patterns.len(),
                format!("1..={memory} per batch"),
            ));
        }
        let n = batch.size;
        if !n.is_power_of_two() || n < 2 {
            return Err(DlpcError::invalid("size", n, "a power of two ≥ 2"));
        }
        let pl = batch.placement;
        let side = u64::from(pl.macro_pixel) * n as u64;
        let cells = u64::from(ROWS / ROW_SCALE);
        if pl.macro_pixel == 0
            || u64::from(pl.origin_column) + side > u64::from(COLUMNS)
            || u64::from(pl.origin_row) + side > cells
        {
            return Err(DlpcError::invalid(
                "placement",
                format!("{pl:?} for {n}×{n}"),
                format!(
                    "macro_pixel ≥ 1 and the pattern inside the {COLUMNS}×{cells} cells of \
                     a column by two diamond rows"
                ),
            ));
        }
        for (i, p) in batch.patterns.iter().enumerate() {
            p.check(n).map_err(|detail| {
                DlpcError::invalid("pattern", i, format!("a valid pattern ({detail})"))
            })?;
        }
        Self::layout(batch)
            .check_scaled(ROW_SCALE as usize)
            .map_err(|e| DlpcError::invalid("placement", e, "inside the frame"))?;
        self.dlpc.stop()?;
        let timing = self.last_timing;
        self.write_sequence(batch.patterns.len(), timing)?;
        self.lut_timing = Some(timing);
        self.batch = Some(batch.clone());
        Ok(())
    }

    fn start_inner(&mut self, timing: &SequenceTiming) -> Result<(), DlpcError> {
        if timing.trigger != TriggerMode::Internal {
            return Err(DlpcError::invalid(
                "trigger",
                format!("{:?}", timing.trigger),
                "internal: in video-pattern mode the patterns follow the input's VSYNC",
            ));
        }
        let exposure_us = to_us("exposure_s", timing.exposure_s, MIN_EXPOSURE_US)?;
        let dark_time_us = to_us("dark_time_s", timing.dark_time_s, 0)?;
        if dark_time_us != 0 && dark_time_us < MIN_FRAME_GAP_US {
            return Err(DlpcError::invalid(
                "dark_time_s",
                format!("{} s", timing.dark_time_s),
                format!(
                    "0, or ≥ {MIN_FRAME_GAP_US} µs: the black fill after a pattern takes \
                     {MIN_FRAME_GAP_US} µs (DLPU010 0x1A29)"
                ),
            ));
        }
        check_frame_period(self.output.info().refresh_hz, exposure_us + dark_time_us)?;
        let Some(batch) = self.batch.take() else {
            return Err(DlpcError::invalid(
                "state",
                "nothing loaded",
                "a successful load before start",
            ));
        };
        let wanted = (exposure_us, dark_time_us);
        self.last_timing = wanted;
        if self.lut_timing != Some(wanted) {
            let n = batch.patterns.len();
            let rewritten = self.timed(|d| {
                d.dlpc.stop()?;
                d.write_sequence(n, wanted)
            });
            if let Err(e) = rewritten {
                self.batch = Some(batch);
                return Err(e);
            }
            self.lut_timing = Some(wanted);
        }
        let result = self.show(&batch);
        self.batch = Some(batch);
        result
    }

    /// Start the sequence on the batch's first frame and present the rest, one refresh each,
    /// noting from the frame counter which patterns were shown as loaded
    /// ([`start_and_present`]).
    fn show(&mut self, batch: &PatternBatch) -> Result<(), DlpcError> {
        let refresh_hz = self.output.info().refresh_hz;
        let layout = Self::layout(batch);
        let dlpc = &mut self.dlpc;
        let presented = start_and_present(
            &mut self.output,
            &mut self.frame,
            &batch.patterns,
            |chunk, frame| layout.render_scaled(chunk, frame, ROW_SCALE as usize),
            || dlpc.start(),
        )?;
        self.frames_shown += presented.frames as u64;
        if presented.first_misshown.is_some() {
            self.runs_misshown += 1;
        }
        self.report = presented.report();
        self.link.display_s += presented.refreshes as f64 / refresh_hz;
        Ok(())
    }
}

impl<T: HidTransport, O: FrameOutput> Modulator for Dlpc350Video<T, O> {
    fn describe(&self) -> ModulatorInfo {
        let out = self.output.info();
        ModulatorInfo {
            model: format!(
                "DLPC350 (LightCrafter 4500) video-pattern on {} at {} Hz",
                out.name, out.refresh_hz
            ),
            // Square cells: a column by two diamond rows (the engine's placement is in cells).
            columns: COLUMNS,
            rows: ROWS / ROW_SCALE,
            max_pattern_rate_hz: 1e6 / f64::from(MIN_EXPOSURE_US),
            min_exposure_s: f64::from(MIN_EXPOSURE_US) * 1e-6,
            pattern_memory: self.pattern_memory(),
            trigger_modes: vec![TriggerMode::Internal],
        }
    }

    fn load(&mut self, batch: &PatternBatch) -> Result<(), DeviceError> {
        self.timed(|d| d.load_inner(batch))
            .map_err(|e| e.into_device_error(DEVICE, "load"))
    }

    fn start(&mut self, timing: &SequenceTiming) -> Result<(), DeviceError> {
        self.report = ModulatorReport::default();
        self.start_inner(timing)
            .map_err(|e| e.into_device_error(DEVICE, "start"))
    }

    fn stop(&mut self) -> Result<(), DeviceError> {
        self.dlpc
            .stop()
            .map_err(|e| e.into_device_error(DEVICE, "stop"))
    }

    fn link_usage(&self) -> Option<LinkUsage> {
        Some(self.link)
    }

    fn last_run_report(&self) -> ModulatorReport {
        self.report
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn reports(req: &impl Request) -> Vec<[u8; 64]> {
        req.to_bytes(1, true).unwrap()
    }

    fn first(req: &impl Request) -> [u8; 64] {
        let r = reports(req);
        assert_eq!(r.len(), 1);
        r[0]
    }

    /// The setup commands as TI's dlpc350_api.cpp writes them: `CmdList` gives each command's
    /// CMD2/CMD3 (sent little-endian after the 4-byte header), the functions the data bytes.
    #[test]
    fn setup_commands_are_the_api_sources_bytes() {
        // DLPC350_PatternDisplay(0): PAT_START_STOP {0x1A, 0x24}, data[2] = Action & 3.
        assert_eq!(
            &first(&PatternStartStop(0))[..7],
            &[0x40, 1, 3, 0, 0x24, 0x1A, 0x00]
        );
        // DLPC350_SetMode(false / true): DISP_MODE {0x1A, 0x1B}, data[2] = SLmode.
        assert_eq!(
            &first(&SetPatternMode(false))[..7],
            &[0x40, 1, 3, 0, 0x1B, 0x1A, 0x00]
        );
        assert_eq!(
            &first(&SetPatternMode(true))[..7],
            &[0x40, 1, 3, 0, 0x1B, 0x1A, 0x01]
        );
        // DLPC350_SetInputSource(0, 1): SOURCE_SEL {0x1A, 0x00}, data[2] = 0 | 1 << 3.
        assert_eq!(
            &first(&InputSourceSelect::PARALLEL_24)[..7],
            &[0x40, 1, 3, 0, 0x00, 0x1A, 0x08]
        );
        // DLPC350_SetPixelFormat(0): PIXEL_FORMAT {0x1A, 0x02}, RGB 4:4:4.
        assert_eq!(
            &first(&PixelFormat::RGB444)[..7],
            &[0x40, 1, 3, 0, 0x02, 0x1A, 0x00]
        );
        // DLPC350_SetPortClock(2): CLK_SEL {0x1A, 0x03}; clock 3 does not exist.
        assert_eq!(
            &first(&PortClock(2))[..7],
            &[0x40, 1, 3, 0, 0x03, 0x1A, 0x02]
        );
        assert!(PortClock(3).validate().is_err());
        // DLPC350_SetDataChannelSwap(1, 5): CHANNEL_SWAP {0x1A, 0x37}, port << 7 | swap.
        assert_eq!(
            &first(&DataChannelSwap { port: 1, swap: 5 })[..7],
            &[0x40, 1, 3, 0, 0x37, 0x1A, 0x85]
        );
        // DLPC350_GetVideoSignalStatus: VID_SIG_STAT {0x07, 0x1C}, a read (flags 0xC0).
        assert_eq!(
            &first(&VideoSignalStatus)[..6],
            &[0xC0, 1, 2, 0, 0x1C, 0x07]
        );
        // DLPC350_SetPatternDisplayMode(true): PAT_DISP_MODE {0x1A, 0x22}, external → 0.
        assert_eq!(
            &first(&PatternInputSource(0))[..7],
            &[0x40, 1, 3, 0, 0x22, 0x1A, 0x00]
        );
        // DLPC350_SetPatternTriggerMode(0): PAT_TRIG_MODE {0x1A, 0x23}, VSYNC.
        assert_eq!(
            &first(&PatternTriggerMode(0))[..7],
            &[0x40, 1, 3, 0, 0x23, 0x1A, 0x00]
        );
        assert_eq!(
            setup_commands(),
            [0x1A24, 0x1A1B, 0x1A00, 0x1A02, 0x071C, 0x1A1B, 0x1A22, 0x1A23]
        );
    }

    /// The 28 status bytes `DLPC350_GetVideoSignalStatus` parses: byte 0 bits 1:0 = 2 is
    /// locked (`SOURCE_LOCK_MASK` 0x03, `SOURCE_LOCKED` 0x02), bytes 2:1 HRes, 4:3 VRes.
    #[test]
    fn video_signal_status_reads_lock_and_resolution() {
        let mut data = [0u8; 28];
        data[..5].copy_from_slice(&[0x02, 0x90, 0x03, 0x74, 0x04]);
        let s = VideoSignalStatus.parse_response(&data).unwrap();
        assert!(s.locked());
        assert_eq!((s.h_res, s.v_res), (912, 1140));
        data[0] = 0x03;
        assert!(!VideoSignalStatus.parse_response(&data).unwrap().locked());
        data[0] = 0x01;
        assert!(!VideoSignalStatus.parse_response(&data).unwrap().locked());
        assert!(VideoSignalStatus.parse_response(&data[..27]).is_err());
    }

    /// The LUT words `DLPC350_AddToPatLut` builds — TrigType bits 1:0, PatNum bits 7:2,
    /// BitDepth 11:8, LEDSelect 14:12, InvertPat bit 16, InsertBlack 17, BufSwap 18,
    /// trigOutPrev 19 — sent low byte first by `DLPC350_SendPatLut`, all in one 0x1A34 message.
    #[test]
    fn video_lut_entries_are_the_api_sources_words() {
        // Entry 0: AddToPatLut(0, 0, 1, 7, false, true, true, false) = 0x067100.
        assert_eq!(video_lut_entry(0, true, 7).to_bytes(), [0x00, 0x71, 0x06]);
        // Entry 1: AddToPatLut(3, 1, 1, 7, false, true, false, false) = 0x027107.
        assert_eq!(video_lut_entry(1, true, 7).to_bytes(), [0x07, 0x71, 0x02]);
        // Entry 23, plane B7: AddToPatLut(3, 23, 1, 7, ...) = 0x02715F.
        assert_eq!(video_lut_entry(23, true, 7).to_bytes(), [0x5F, 0x71, 0x02]);
        // Entry 24 starts the next frame: triggered, buffer swap, plane G0 again.
        assert_eq!(video_lut_entry(24, true, 7).to_bytes(), [0x00, 0x71, 0x06]);
        // No dark time: no black fill; green LED only.
        assert_eq!(video_lut_entry(25, false, 2).to_bytes(), [0x07, 0x21, 0x00]);
        // Two entries in one message: length 2 + 6, MBOX_DATA {0x1A, 0x34}.
        let two = MailboxEntries(vec![
            video_lut_entry(0, true, 7),
            video_lut_entry(1, true, 7),
        ]);
        assert_eq!(
            &first(&two)[..12],
            &[0x40, 1, 8, 0, 0x34, 0x1A, 0x00, 0x71, 0x06, 0x07, 0x71, 0x02]
        );
        // A full 5-frame LUT: 360 bytes, length 362 = 0x016A, over 6 reports (58 + 5 × 64).
        let full = MailboxEntries((0..120).map(|k| video_lut_entry(k, true, 7)).collect());
        let r = reports(&full);
        assert_eq!(r.len(), 6);
        assert_eq!(&r[0][..6], &[0x40, 1, 0x6A, 0x01, 0x34, 0x1A]);
        // Entry 24 (frame 1's first) starts at payload byte 72: report 1, byte 72 − 58 = 14.
        assert_eq!(&r[1][14..17], &[0x00, 0x71, 0x06]);
        // DLPC350_SetPatternConfig(120, false, 120, 1): PAT_CONFIG {0x1A, 0x31}, counts − 1.
        let config = PatternConfig {
            lut_entries: 120,
            repeat: false,
            patterns_to_show: 120,
            image_entries: 1,
        };
        assert_eq!(
            &first(&config)[..10],
            &[0x40, 1, 6, 0, 0x31, 0x1A, 119, 0, 119, 0]
        );
        // DLPC350_SetExposure_FramePeriod(460, 690): PAT_EXPO_PRD {0x1A, 0x29}, u32 LE each.
        let timing = ExposureFramePeriod {
            exposure_us: 460,
            frame_period_us: 690,
        };
        assert_eq!(
            &first(&timing)[..14],
            &[0x40, 1, 10, 0, 0x29, 0x1A, 0xCC, 0x01, 0, 0, 0xB2, 0x02, 0, 0]
        );
    }

    #[test]
    fn bad_settings_name_their_field_and_range() {
        let e = VideoConfig {
            frames_per_batch: 6,
            ..VideoConfig::default()
        }
        .validate()
        .unwrap_err()
        .to_string();
        assert!(e.contains("frames_per_batch") && e.contains("1..=5"), "{e}");
        let e = VideoConfig {
            channel_swap: Some(6),
            ..VideoConfig::default()
        }
        .validate()
        .unwrap_err()
        .to_string();
        assert!(
            e.contains("channel_swap.swap") && e.contains("0..=5"),
            "{e}"
        );
        let e = VideoConfig {
            leds: 8,
            ..VideoConfig::default()
        }
        .validate()
        .unwrap_err()
        .to_string();
        assert!(e.contains("leds"), "{e}");
    }
}
