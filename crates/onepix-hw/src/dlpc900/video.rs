//! The DLPC900's video-pattern mode (display mode 2): every 24-bit frame of the HDMI or
//! DisplayPort input is 24 binary patterns, so nothing is uploaded over USB.
//!
//! Setup follows DLPU018's order: stop the sequence (0x1A24), video mode (0x1A1B = 0), port
//! and clock (0x1A03), 24-bit parallel input (0x1A00), the IT6535 receiver powered for HDMI or
//! DisplayPort (0x1A01), then main status (0x1A0C) polled until bit 3 says the source is
//! locked, and only then video-pattern mode (0x1A1B = 2): the guide's 0x1A1B note asks for
//! video mode with the source enabled and locked before the switch. Each load writes 24 LUT
//! entries (0x1A34), entry `k` showing bit plane `k` of the frame and entry 0 waiting for VSYNC
//! (byte 5 bit 7), and the LUT configuration (0x1A31) with the batch's pattern count; each
//! start checks that 24 exposures fit one refresh, starts the sequence (0x1A24 = 2), renders
//! the batch 24 patterns a frame and presents the frames one refresh each. The output's frame
//! counter gives away a frame the display path dropped or repeated: the patterns from it on
//! are reported as not shown ([`Modulator::last_run_report`]), so the engine shows them again.

use super::commands::{
    DisplayMode, LutConfiguration, LutDefinition, LutEntry, MainStatus, PatternStartStop,
    SequenceAction, SetDisplayMode,
};
use super::{to_us, Dlpc900, DmdModel, DEVICE, MIN_EXPOSURE_US};
use crate::error::DlpcError;
use crate::protocol::Request;
use crate::transport::{HidTransport, REPORT_LEN};
use crate::video::start_and_present;
use onepix_core::pairing::ModulatorReport;
use onepix_core::{
    DeviceError, LinkUsage, Modulator, ModulatorInfo, PatternBatch, SequenceTiming, TriggerMode,
};
use onepix_display::{Frame, FrameLayout, FrameOutput, PLANES_PER_FRAME};
use std::time::Instant;

/// Main status (0x1A0C) bit 3: the external video source is locked.
pub const MAIN_STATUS_SOURCE_LOCKED: u8 = 0x08;
/// Main status (0x1A0C) bit 4: port 1 syncs are valid.
pub const MAIN_STATUS_PORT1_SYNCS_VALID: u8 = 0x10;

/// Which receiver input the cable is in (0x1A01 IT6535 power mode).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum VideoSource {
    /// 1: powered up for the HDMI input.
    Hdmi = 1,
    /// 2: powered up for the DisplayPort input.
    DisplayPort = 2,
}

/// IT6535 power mode (0x1A01): byte 0 bits 1:0, 0 power down (outputs tri-stated), 1 HDMI,
/// 2 DisplayPort.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct It6535Mode(pub Option<VideoSource>);

impl It6535Mode {
    fn bytes(&self) -> Vec<u8> {
        vec![self.0.map_or(0, |s| s as u8)]
    }
}
write_command!(It6535Mode, 0x1A01, "0x1A01 IT6535 power mode");

/// Parallel interface bit depth of 0x1A00 (bits 4:3).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ParallelBitDepth {
    /// 0: 30 bits.
    Bits30 = 0,
    /// 1: 24 bits (one binary pattern per bit).
    Bits24 = 1,
    /// 2: 20 bits.
    Bits20 = 2,
    /// 3: 16 bits.
    Bits16 = 3,
}

/// Input source selection (0x1A00): bits 2:0 the source (0 the parallel interface), bits 4:3
/// its bit depth.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct InputSource {
    /// Source code: 0 parallel interface, 1 test pattern generator, 2 flash, 3 solid curtain.
    pub source: u8,
    /// Parallel interface bit depth.
    pub bit_depth: ParallelBitDepth,
}

impl InputSource {
    /// The 24-bit parallel interface video-pattern mode reads.
    pub const PARALLEL_24: Self = Self {
        source: 0,
        bit_depth: ParallelBitDepth::Bits24,
    };

    fn bytes(&self) -> Vec<u8> {
        vec![(self.source & 0x07) | (self.bit_depth as u8) << 3]
    }
}
write_command!(InputSource, 0x1A00, "0x1A00 input source selection");

/// Port and clock configuration (0x1A03): one byte, bits 1:0 data port (0 port 1, 1 port 2,
/// 2 port 1-2 dual pixel, 3 port 2-1 dual pixel), bits 3:2 pixel clock (0 clock 1, 1 clock 2,
/// 2 clock 3), bit 4 data enable (0 DE 1, 1 DE 2), bit 5 VSYNC/HSYNC (0 port 1, 1 port 2).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct PortClock {
    /// Data port, 0..=3.
    pub data_port: u8,
    /// Pixel clock, 0..=2.
    pub pixel_clock: u8,
    /// Data enable, 0..=1.
    pub data_enable: u8,
    /// Syncs, 0..=1.
    pub syncs: u8,
}

impl PortClock {
    /// What the LightCrafter 6500's IT6535 receiver drives: port 1-2 dual pixel, clock 1,
    /// DE 1, syncs on port 1 (byte 0x02, as dlpyc900's video example writes it).
    pub const LCR6500_RECEIVER: Self = Self {
        data_port: 2,
        pixel_clock: 0,
        data_enable: 0,
        syncs: 0,
    };

    /// Check every field's range.
    pub fn validate(&self) -> Result<(), DlpcError> {
        for (field, v, max) in [
            ("port_clock.data_port", self.data_port, 3),
            ("port_clock.pixel_clock", self.pixel_clock, 2),
            ("port_clock.data_enable", self.data_enable, 1),
            ("port_clock.syncs", self.syncs, 1),
        ] {
            if v > max {
                return Err(DlpcError::invalid(field, v, format!("0..={max}")));
            }
        }
        Ok(())
    }

    fn bytes(&self) -> Vec<u8> {
        vec![
            (self.data_port & 3)
                | (self.pixel_clock & 3) << 2
                | (self.data_enable & 1) << 4
                | (self.syncs & 1) << 5,
        ]
    }
}
write_command!(PortClock, 0x1A03, "0x1A03 port and clock configuration");

/// Video-pattern settings.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct VideoConfig {
    /// The receiver input the cable is in.
    pub source: VideoSource,
    /// How the receiver's pixels reach the controller.
    pub port_clock: PortClock,
    /// Refreshes to wait for the source lock before giving up (each main-status poll waits one
    /// refresh of the output, which keeps sending frames meanwhile).
    pub lock_refreshes: u64,
    /// Frames one batch spans (the engine's batch is 24 patterns × this).
    pub frames_per_batch: usize,
}

impl Default for VideoConfig {
    fn default() -> Self {
        Self {
            source: VideoSource::Hdmi,
            port_clock: PortClock::LCR6500_RECEIVER,
            // Two seconds at 60 Hz; DLPU018 notes ≈300 ms for the switch after lock.
            lock_refreshes: 120,
            frames_per_batch: 60,
        }
    }
}

/// The DLPC900 in video-pattern mode: the USB link sets it up, a [`FrameOutput`] carries the
/// patterns.
pub struct Dlpc900Video<T, O> {
    dlpc: Dlpc900<T>,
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
}

impl<T, O: FrameOutput> std::fmt::Debug for Dlpc900Video<T, O> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Dlpc900Video")
            .field("output", self.output.info())
            .field("config", &self.config)
            .field("frames_shown", &self.frames_shown)
            .finish_non_exhaustive()
    }
}

impl<T: HidTransport, O: FrameOutput> Dlpc900Video<T, O> {
    /// Set an opened controller up for video-pattern mode on `output`, in DLPU018's order, and
    /// wait for the source lock.
    pub fn new(
        mut dlpc: Dlpc900<T>,
        mut output: O,
        config: VideoConfig,
    ) -> Result<Self, DlpcError> {
        let dmd = dlpc.config().dmd;
        if dmd.dual_controller() {
            return Err(DlpcError::invalid(
                "mode",
                format!("video on the {dmd:?}"),
                "a single-controller DMD (DLP6500, DLP5500): onepix drives one video input",
            ));
        }
        let info = output.info().clone();
        if (info.width, info.height) != (dmd.columns() as usize, dmd.rows() as usize) {
            return Err(DlpcError::invalid(
                "output",
                format!("{} at {}×{}", info.name, info.width, info.height),
                format!(
                    "an output in the DMD's native mode {}×{} (one pixel per mirror)",
                    dmd.columns(),
                    dmd.rows()
                ),
            ));
        }
        if !(info.refresh_hz.is_finite() && (1.0..=240.0).contains(&info.refresh_hz)) {
            return Err(DlpcError::invalid(
                "output.refresh_hz",
                info.refresh_hz,
                "1..=240 Hz",
            ));
        }
        if config.frames_per_batch == 0 || config.frames_per_batch > 10_000 {
            return Err(DlpcError::invalid(
                "frames_per_batch",
                config.frames_per_batch,
                "1..=10000",
            ));
        }
        config.port_clock.validate()?;
        let started = Instant::now();
        let s = &mut dlpc.session;
        s.send_command(&PatternStartStop(SequenceAction::Stop))?;
        s.send_command(&SetDisplayMode(DisplayMode::Video))?;
        s.send_command(&config.port_clock)?;
        s.send_command(&InputSource::PARALLEL_24)?;
        s.send_command(&It6535Mode(Some(config.source)))?;
        let display =
            |e| DlpcError::invalid("output", format!("{}: {e}", info.name), "a working output");
        // A black frame on the output: the receiver locks to a signal.
        output
            .present(&Frame::black(info.width, info.height))
            .map_err(display)?;
        let mut locked = false;
        for _ in 0..=config.lock_refreshes {
            if dlpc.session.send_command(&MainStatus)? & MAIN_STATUS_SOURCE_LOCKED != 0 {
                locked = true;
                break;
            }
            output.hold(1).map_err(display)?;
        }
        if !locked {
            return Err(DlpcError::invalid(
                "video source",
                format!(
                    "{:?} not locked after {} refreshes of {}",
                    config.source, config.lock_refreshes, info.name
                ),
                "a locked source (main status 0x1A0C bit 3): check the cable, the receiver input and the output's mode",
            ));
        }
        dlpc.session
            .send_command(&SetDisplayMode(DisplayMode::VideoPattern))?;
        dlpc.on_the_fly = false;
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
        })
    }

    /// The controller underneath.
    pub fn controller(&self) -> &Dlpc900<T> {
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

    /// Frames presented by starts since open.
    pub fn frames_shown(&self) -> u64 {
        self.frames_shown
    }

    /// Starts whose frames the display path dropped or repeated.
    pub fn runs_misshown(&self) -> u64 {
        self.runs_misshown
    }

    /// Check that 24 patterns of `period_us` fit one refresh, and that the gap they leave
    /// before the next VSYNC stays within the engine's trigger-time tolerance (the first
    /// pattern of a frame then comes one period after the last of the previous frame, give or
    /// take [`onepix_core::pairing::PERIOD_TOLERANCE`]; [`crate::video::check_frame_period`]).
    pub fn check_period(&self, period_us: u32) -> Result<(), DlpcError> {
        crate::video::check_frame_period(self.output.info().refresh_hz, period_us)
    }

    /// 24 LUT entries (entry `k` shows plane `k`, entry 0 waits for VSYNC) — fewer for a
    /// batch under 24 — without replies, then the configuration with one, NP = the batch.
    fn write_lut(
        &mut self,
        patterns: usize,
        (exposure_us, dark_time_us): (u32, u32),
    ) -> Result<(), DlpcError> {
        let before = self.dlpc.session.reports_written();
        let entries = patterns.min(PLANES_PER_FRAME);
        let leds = self.dlpc.config().leds;
        let mut result = Ok(());
        for k in 0..entries {
            let entry = video_lut_entry(k as u8, exposure_us, dark_time_us, leds);
            if let Err(e) = entry
                .validate()
                .and_then(|_| self.dlpc.session.send_no_reply(&LutDefinition(entry)))
            {
                result = Err(e);
                break;
            }
        }
        if result.is_ok() {
            result = self.dlpc.session.send_command(&LutConfiguration {
                entries: entries as u16,
                patterns_to_show: patterns as u32,
            });
        }
        let reports = self.dlpc.session.reports_written().saturating_sub(before);
        self.link.upload_bytes += reports * REPORT_LEN as u64;
        result
    }

    fn timed<R>(&mut self, f: impl FnOnce(&mut Self) -> R) -> R {
        let (wall, modelled) = (
            Instant::now(),
            self.dlpc.session.transport().modelled_time(),
        );
        let out = f(self);
        let modelled = self
            .dlpc
            .session
            .transport()
            .modelled_time()
            .saturating_sub(modelled);
        self.link.upload_s += (wall.elapsed() + modelled).as_secs_f64();
        out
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
        self.dlpc.check_placement(batch)?;
        for (i, p) in batch.patterns.iter().enumerate() {
            p.check(batch.size).map_err(|detail| {
                DlpcError::invalid("pattern", i, format!("a valid pattern ({detail})"))
            })?;
        }
        let dmd = self.dlpc.config().dmd;
        let layout = layout(batch, dmd);
        layout
            .check()
            .map_err(|e| DlpcError::invalid("placement", e, "inside the frame"))?;
        self.dlpc
            .session
            .send_command(&PatternStartStop(SequenceAction::Stop))?;
        self.dlpc.running = false;
        let timing = self.last_timing;
        self.write_lut(batch.patterns.len(), timing)?;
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
        self.check_period(exposure_us + dark_time_us)?;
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
                d.dlpc
                    .session
                    .send_command(&PatternStartStop(SequenceAction::Stop))?;
                d.write_lut(n, wanted)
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
        let layout = layout(batch, self.dlpc.config().dmd);
        let dlpc = &mut self.dlpc;
        let presented = start_and_present(
            &mut self.output,
            &mut self.frame,
            &batch.patterns,
            |chunk, frame| layout.render(chunk, frame),
            || {
                dlpc.session
                    .send_command(&PatternStartStop(SequenceAction::Start))?;
                dlpc.running = true;
                Ok(())
            },
        )?;
        self.frames_shown += presented.frames as u64;
        if presented.first_misshown.is_some() {
            self.runs_misshown += 1;
        }
        self.report = presented.report();
        self.link.display_s += presented.refreshes as f64 / refresh_hz;
        Ok(())
    }

    fn pattern_memory(&self) -> usize {
        PLANES_PER_FRAME * self.config.frames_per_batch
    }
}

/// The frame layout of `batch` on `dmd`'s array (one input pixel per mirror).
fn layout(batch: &PatternBatch, dmd: DmdModel) -> FrameLayout {
    FrameLayout {
        width: dmd.columns() as usize,
        height: dmd.rows() as usize,
        size: batch.size,
        placement: batch.placement,
    }
}

/// LUT entry `k` of video-pattern mode: 1-bit plane `k` of the frame, entry 0 waiting for the
/// frame's VSYNC (0x1A34 byte 5 bit 7), the image index unused ("not applicable in video
/// pattern mode", DLPU018).
pub fn video_lut_entry(k: u8, exposure_us: u32, dark_time_us: u32, leds: u8) -> LutEntry {
    LutEntry {
        pattern_index: u16::from(k),
        exposure_us,
        clear_after_exposure: true,
        bit_depth: 1,
        leds,
        wait_for_trigger: k == 0,
        dark_time_us,
        disable_trigger_out_2: false,
        image_index: 0,
        bit_position: k,
    }
}

impl<T: HidTransport, O: FrameOutput> Modulator for Dlpc900Video<T, O> {
    fn describe(&self) -> ModulatorInfo {
        let mut info = self.dlpc.describe();
        let out = self.output.info();
        info.model = format!(
            "{} video-pattern on {} at {} Hz",
            info.model, out.name, out.refresh_hz
        );
        info.pattern_memory = self.pattern_memory();
        info.trigger_modes = vec![TriggerMode::Internal];
        info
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
            .session
            .send_command(&PatternStartStop(SequenceAction::Stop))
            .map(|_| self.dlpc.running = false)
            .map_err(|e| e.into_device_error(DEVICE, "stop"))
    }

    fn link_usage(&self) -> Option<LinkUsage> {
        Some(self.link)
    }

    fn last_run_report(&self) -> ModulatorReport {
        self.report
    }
}

/// Every setup command's name, for docs and tests: the order [`Dlpc900Video::new`] sends them.
pub fn setup_commands() -> [u16; 7] {
    [
        PatternStartStop(SequenceAction::Stop).command(),
        SetDisplayMode(DisplayMode::Video).command(),
        PortClock::LCR6500_RECEIVER.command(),
        InputSource::PARALLEL_24.command(),
        It6535Mode(None).command(),
        MainStatus.command(),
        SetDisplayMode(DisplayMode::VideoPattern).command(),
    ]
}

#[cfg(test)]
mod tests {
    use super::*;

    fn first(req: &impl Request) -> [u8; 64] {
        let r = req.to_bytes(3, true).unwrap();
        assert_eq!(r.len(), 1);
        r[0]
    }

    /// The setup commands' reports as DLPU018 lays them out, byte for byte.
    #[test]
    fn setup_commands_are_the_guides_bytes() {
        // 0x1A00: source 0 (parallel), bit depth 1 (24 bits) in bits 4:3 → 0x08, the reset
        // value DLPU018's default table gives ("24-bit parallel interface").
        assert_eq!(
            &first(&InputSource::PARALLEL_24)[..7],
            &[0x40, 3, 3, 0, 0x00, 0x1A, 0x08]
        );
        // 0x1A01: 1 HDMI, 2 DisplayPort, 0 power down.
        assert_eq!(
            &first(&It6535Mode(Some(VideoSource::Hdmi)))[..7],
            &[0x40, 3, 3, 0, 0x01, 0x1A, 0x01]
        );
        assert_eq!(
            &first(&It6535Mode(Some(VideoSource::DisplayPort)))[..7],
            &[0x40, 3, 3, 0, 0x01, 0x1A, 0x02]
        );
        assert_eq!(
            &first(&It6535Mode(None))[..7],
            &[0x40, 3, 3, 0, 0x01, 0x1A, 0]
        );
        // 0x1A03: port 1-2 dual pixel (2), clock 1, DE 1, syncs port 1 → 0x02; every field in
        // its bits: port 3, clock 2 (bits 3:2), DE 2 (bit 4), syncs port 2 (bit 5) → 0x3B.
        assert_eq!(
            &first(&PortClock::LCR6500_RECEIVER)[..7],
            &[0x40, 3, 3, 0, 0x03, 0x1A, 0x02]
        );
        let all = PortClock {
            data_port: 3,
            pixel_clock: 2,
            data_enable: 1,
            syncs: 1,
        };
        assert_eq!(&first(&all)[..7], &[0x40, 3, 3, 0, 0x03, 0x1A, 0x3B]);
        assert!(PortClock {
            pixel_clock: 3,
            ..all
        }
        .validate()
        .is_err());
        // 0x1A1B = 2, video pattern mode.
        assert_eq!(
            &first(&SetDisplayMode(DisplayMode::VideoPattern))[..7],
            &[0x40, 3, 3, 0, 0x1B, 0x1A, 0x02]
        );
        assert_eq!(
            setup_commands(),
            [0x1A24, 0x1A1B, 0x1A03, 0x1A00, 0x1A01, 0x1A0C, 0x1A1B]
        );
    }

    /// LUT entry 0 waits for VSYNC and shows plane 0; entry 23 shows plane 23 (bits 15:11 of
    /// bytes 11:10 = 23 → 0xB8 in byte 11) without waiting.
    #[test]
    fn video_lut_entries_pick_the_frames_planes() {
        let e0 = video_lut_entry(0, 600, 90, 7);
        assert_eq!(
            e0.to_bytes(),
            [0x00, 0x00, 0x58, 0x02, 0x00, 0xF1, 0x5A, 0, 0, 0, 0x00, 0x00]
        );
        let e23 = video_lut_entry(23, 600, 90, 7);
        assert_eq!(
            e23.to_bytes(),
            [0x17, 0x00, 0x58, 0x02, 0x00, 0x71, 0x5A, 0, 0, 0, 0x00, 0xB8]
        );
    }
}
