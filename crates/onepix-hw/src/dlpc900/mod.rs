//! DLPC900 (LightCrafter 6500 / 9000) driver: a [`Modulator`] in pattern-on-the-fly mode.
//!
//! `load` packs the batch into 24-bit images (patterns sharing edges together, see
//! [`packing`]), stops the sequencer, switches to on-the-fly mode once, writes one LUT entry per
//! pattern without a reply each and the LUT configuration with one (the single round trip of the
//! LUT: a refused entry fails the configuration), then uploads the ERLE-compressed images the
//! controller does not already hold, in reverse index order (as DLPU018 requires), in 504-byte
//! chunks sent without a reply; only the last chunk of each image asks for one. Images are
//! recognised by content hash: a load whose images are resident sends only the LUT. `start`
//! rewrites the LUT timing if it changed and starts the sequence once through.

pub mod commands;
pub mod packing;
pub mod triggers;
pub mod video;

use crate::erle::{self, Image24, LineEnds};
use crate::error::DlpcError;
use crate::protocol::{Request, Session, Target, DEFAULT_TIMEOUT};
use crate::transport::{hid, HidTransport, HidapiTransport, REPORT_LEN};
use commands::*;
use onepix_core::{
    DeviceError, LinkUsage, Modulator, ModulatorInfo, PatternBatch, Placement, SequenceTiming,
    TriggerMode,
};
use packing::{Packing, Slot};
use std::hash::{Hash, Hasher};
use std::time::{Duration, Instant};
use triggers::{TriggerIn1Config, TriggerIn2Config, TriggerOutConfig, TriggerOutput, Triggers};

/// Device name used in errors.
const DEVICE: &str = "DLPC900";

/// Binary patterns one 24-bit image carries.
pub const PATTERNS_PER_IMAGE: usize = 24;

/// Pattern memory in on-the-fly mode for every DMD but the DLP5500: 400 one-bit patterns
/// (DLPU018 0x1A31 "range 1 through 400 for all other DMDs"; TI E2E: "the DDR memory … can
/// store 400 1-bit patterns").
pub const PATTERN_MEMORY: usize = 400;

/// Image indices 0x1A2A/0x1A2C accept: "Image Index (0 – 17)" (DLPU018), so at most 18 images.
pub const MAX_IMAGE_SLOTS: usize = 18;

/// Shortest 1-bit exposure, in microseconds (≈ 9.5 kHz).
pub const MIN_EXPOSURE_US: u32 = 105;

/// Which DMD the controller drives (the DLPC900's DMDs, DLPS037 "Related Documentation").
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum DmdModel {
    /// DLP6500 (LightCrafter 6500): 1920×1080, one controller.
    Dlp6500,
    /// DLP9000 (LightCrafter 9000): 2560×1600, split between a primary (left half) and a
    /// secondary (right half) controller.
    Dlp9000,
    /// DLP670S: 2716×1600, two controllers (1358 columns each).
    Dlp670S,
    /// DLP5500 (0.55" XGA): 1024×768, one controller, a 960-entry LUT.
    Dlp5500,
}

/// A DMD code 0x0206 can report that this driver will not drive, and why.
pub const REFUSED_DMDS: [(u8, &str, &str); 1] = [(
    4,
    "DLP500YX",
    "its mirror array is not pinned from its data sheet (DLPS193) in onepix's sources, so \
     onepix cannot place patterns on it; use a DLP6500, DLP9000, DLP670S or DLP5500",
)];

impl DmdModel {
    /// Every DMD this driver drives.
    pub const ALL: [DmdModel; 4] = [Self::Dlp6500, Self::Dlp9000, Self::Dlp670S, Self::Dlp5500];

    /// Mirror columns.
    pub fn columns(self) -> u32 {
        match self {
            Self::Dlp6500 => 1920,
            Self::Dlp9000 => 2560,
            Self::Dlp670S => 2716,
            Self::Dlp5500 => 1024,
        }
    }

    /// Mirror rows.
    pub fn rows(self) -> u32 {
        match self {
            Self::Dlp6500 => 1080,
            Self::Dlp9000 | Self::Dlp670S => 1600,
            Self::Dlp5500 => 768,
        }
    }

    /// Whether images are split between two controllers.
    pub fn dual_controller(self) -> bool {
        matches!(self, Self::Dlp9000 | Self::Dlp670S)
    }

    /// LUT entries 0x1A31 accepts: 960 for the DLP5500, 400 for all other DMDs (DLPU018).
    pub fn max_lut_entries(self) -> usize {
        match self {
            Self::Dlp5500 => 960,
            _ => PATTERN_MEMORY,
        }
    }

    /// One-bit patterns one load holds: the LUT's limit, and no more than the 18 images
    /// 0x1A2A can index carry (24 each).
    pub fn pattern_memory(self) -> usize {
        self.max_lut_entries()
            .min(MAX_IMAGE_SLOTS * PATTERNS_PER_IMAGE)
    }

    /// 24-bit image slots the driver uses for this DMD's pattern memory.
    pub fn image_slots(self) -> usize {
        self.pattern_memory().div_ceil(PATTERNS_PER_IMAGE)
    }

    /// The hardware byte 0x0206 reports for this DMD.
    pub fn hardware_code(self) -> u8 {
        match self {
            Self::Dlp6500 => 1,
            Self::Dlp9000 => 2,
            Self::Dlp670S => 3,
            Self::Dlp5500 => 5,
        }
    }

    /// The DMD a 0x0206 hardware code names, if this driver drives it.
    pub fn from_hardware_code(code: u8) -> Option<Self> {
        Self::ALL.into_iter().find(|d| d.hardware_code() == code)
    }

    fn name(self) -> &'static str {
        match self {
            Self::Dlp6500 => "DLPC900 (DLP6500)",
            Self::Dlp9000 => "DLPC900 ×2 (DLP9000)",
            Self::Dlp670S => "DLPC900 ×2 (DLP670S)",
            Self::Dlp5500 => "DLPC900 (DLP5500)",
        }
    }
}

/// Driver settings.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Dlpc900Config {
    /// The DMD attached.
    pub dmd: DmdModel,
    /// Take the DMD the controller reports (0x0206) instead of `dmd`, when it reports one this
    /// driver knows.
    pub detect_dmd: bool,
    /// Reply timeout.
    pub timeout: Duration,
    /// LED select bits written in every LUT entry (7 = all).
    pub leds: u8,
    /// How encoded lines end ([`LineEnds::Implicit`]: smallest; `Marked`: one `00 00` a line).
    pub line_ends: LineEnds,
    /// Group patterns that share edges into one image (else pattern `p` → image `p / 24`).
    pub group_patterns: bool,
    /// Trigger inputs and outputs, written at open.
    pub triggers: Triggers,
}

impl Default for Dlpc900Config {
    fn default() -> Self {
        Self {
            dmd: DmdModel::Dlp6500,
            detect_dmd: false,
            timeout: DEFAULT_TIMEOUT,
            leds: 7,
            line_ends: LineEnds::Implicit,
            group_patterns: true,
            triggers: Triggers::default(),
        }
    }
}

/// What the last successful load sent: the images' bytes and how many were already resident.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct LoadReport {
    /// Images the batch needs.
    pub images: usize,
    /// Images uploaded (the rest were resident).
    pub uploaded: usize,
    /// ERLE bytes uploaded, headers included, both controllers.
    pub image_bytes: u64,
}

/// LUT timing as written to the controller.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
struct LutTiming {
    exposure_us: u32,
    dark_time_us: u32,
    trigger: TriggerMode,
}

/// The DLPC900 driver over any [`HidTransport`].
#[derive(Debug)]
pub struct Dlpc900<T> {
    session: Session<T>,
    config: Dlpc900Config,
    firmware: Firmware,
    hardware: HardwareInfo,
    on_the_fly: bool,
    loaded: Option<(Vec<(u16, u8)>, LutTiming)>,
    running: bool,
    /// Content hash of the image each slot holds, `None` when unknown.
    resident: Vec<Option<u64>>,
    last_load: LoadReport,
    /// The timing of the last start: the next load writes its LUT with it, so a plan's later
    /// batches need no second LUT at start.
    last_timing: LutTiming,
    /// What the link carried since open (bytes of the LUT and image commands, load and display
    /// time).
    link: LinkUsage,
}

/// The placement the engine should use for an `n`×`n` pattern on `dmd`: the largest centred
/// square of whole macro-pixels.
pub fn default_placement(n: u32, dmd: DmdModel) -> Option<Placement> {
    Placement::centred(n, dmd.columns(), dmd.rows())
}

impl Dlpc900<HidapiTransport> {
    /// Open the first attached DLPC900 (0451:c900).
    pub fn open_usb(config: Dlpc900Config) -> Result<Self, DlpcError> {
        let t = HidapiTransport::open(hid::TI_VID, hid::DLPC900_PID).map_err(|source| {
            DlpcError::Transport {
                command: "open",
                source,
            }
        })?;
        Self::new(t, config)
    }

    /// Open the DLPC900 at an OS path.
    pub fn open_usb_path(path: &str, config: Dlpc900Config) -> Result<Self, DlpcError> {
        let t = HidapiTransport::open_path(path).map_err(|source| DlpcError::Transport {
            command: "open",
            source,
        })?;
        Self::new(t, config)
    }
}

/// Whole microseconds of `seconds`, in `min_us..=MAX_TIME_US` (the LUT's 24-bit fields).
fn to_us(field: &'static str, seconds: f64, min_us: u32) -> Result<u32, DlpcError> {
    crate::timing::whole_us(field, seconds, min_us, MAX_TIME_US)
}

impl<T: HidTransport> Dlpc900<T> {
    /// Wrap a transport and check the controller answers (reads its firmware version).
    pub fn new(transport: T, mut config: Dlpc900Config) -> Result<Self, DlpcError> {
        if config.leds > 7 {
            return Err(DlpcError::invalid("leds", config.leds, "0..=7"));
        }
        config.triggers.validate(MIN_EXPOSURE_US as u16)?;
        let mut session = Session::new(transport, Target::Dlpc900, config.timeout);
        let firmware = session.send_command(&FirmwareVersion)?;
        let hardware = session.send_command(&FirmwareTag)?;
        if let Some((code, name, why)) = REFUSED_DMDS
            .iter()
            .find(|(code, _, _)| *code == hardware.hardware)
        {
            return Err(DlpcError::invalid(
                "dmd",
                format!("{name} (0x0206 reports code {code})"),
                format!("a DMD onepix drives: {why}"),
            ));
        }
        if config.detect_dmd {
            if let Some(dmd) = DmdModel::from_hardware_code(hardware.hardware) {
                config.dmd = dmd;
            }
        }
        // Only the DMDs this driver knows are checked; other codes are other hardware.
        if DmdModel::from_hardware_code(hardware.hardware).is_some()
            && hardware.hardware != config.dmd.hardware_code()
        {
            return Err(DlpcError::invalid(
                "dmd",
                format!("{:?}", config.dmd),
                format!(
                    "the attached hardware (0x0206 reports code {}: {})",
                    hardware.hardware, hardware.tag
                ),
            ));
        }
        // DLPU018 asks for a stopped sequence before the trigger commands.
        session.send_command(&PatternStartStop(SequenceAction::Stop))?;
        write_triggers(&mut session, &config.triggers)?;
        Ok(Self {
            session,
            config,
            firmware,
            hardware,
            on_the_fly: false,
            loaded: None,
            running: false,
            resident: vec![None; config.dmd.image_slots()],
            last_load: LoadReport::default(),
            link: LinkUsage::default(),
            last_timing: LutTiming {
                exposure_us: MIN_EXPOSURE_US,
                dark_time_us: 0,
                trigger: TriggerMode::Internal,
            },
        })
    }

    /// The firmware revisions read at open.
    pub fn firmware(&self) -> Firmware {
        self.firmware
    }

    /// The hardware configuration and firmware tag read at open.
    pub fn hardware(&self) -> &HardwareInfo {
        &self.hardware
    }

    /// The driver settings.
    pub fn config(&self) -> Dlpc900Config {
        self.config
    }

    /// What the last successful load sent.
    pub fn last_load(&self) -> LoadReport {
        self.last_load
    }

    /// The time a load takes: wall time plus what a modelled link added.
    fn timed<R>(&mut self, f: impl FnOnce(&mut Self) -> R) -> R {
        let (wall, modelled) = (Instant::now(), self.session.transport().modelled_time());
        let out = f(self);
        let modelled = self
            .session
            .transport()
            .modelled_time()
            .saturating_sub(modelled);
        self.link.upload_s += (wall.elapsed() + modelled).as_secs_f64();
        out
    }

    /// Send any command and wait for its reply.
    pub fn send_command<R: Request>(&mut self, request: &R) -> Result<R::Response, DlpcError> {
        self.session.send_command(request)
    }

    /// The transport underneath (for emulator inspection in tests).
    pub fn transport(&self) -> &T {
        self.session.transport()
    }

    /// Main status byte (0x1A0C).
    pub fn main_status(&mut self) -> Result<u8, DlpcError> {
        self.session.send_command(&MainStatus)
    }

    /// Hardware status byte (0x1A0A).
    pub fn hardware_status(&mut self) -> Result<u8, DlpcError> {
        self.session.send_command(&HardwareStatus)
    }

    /// System status byte (0x1A0B).
    pub fn system_status(&mut self) -> Result<u8, DlpcError> {
        self.session.send_command(&SystemStatus)
    }

    fn check_placement(&self, batch: &PatternBatch) -> Result<(), DlpcError> {
        let n = batch.size;
        if !n.is_power_of_two() || n < 2 {
            return Err(DlpcError::invalid("size", n, "a power of two ≥ 2"));
        }
        let pl = batch.placement;
        let side = u64::from(pl.macro_pixel) * n as u64;
        let (cols, rows) = (
            u64::from(self.config.dmd.columns()),
            u64::from(self.config.dmd.rows()),
        );
        if pl.macro_pixel == 0
            || u64::from(pl.origin_column) + side > cols
            || u64::from(pl.origin_row) + side > rows
        {
            return Err(DlpcError::invalid(
                "placement",
                format!("{pl:?} for {n}×{n}"),
                format!("macro_pixel ≥ 1 and the pattern inside the {cols}×{rows} array"),
            ));
        }
        Ok(())
    }

    /// Stop the sequencer (0x1A24 = 0).
    fn stop_sequence(&mut self) -> Result<(), DlpcError> {
        self.session
            .send_command(&PatternStartStop(SequenceAction::Stop))?;
        self.running = false;
        Ok(())
    }

    /// One LUT entry per pattern without a reply each, then the configuration with one: the
    /// LUT costs a single round trip, and a refused entry fails it.
    fn write_lut(&mut self, slots: &[(u16, u8)], timing: LutTiming) -> Result<(), DlpcError> {
        let before = self.session.reports_written();
        let written = self.write_lut_entries(slots, timing);
        self.count_upload_reports(before);
        written
    }

    /// Add the reports written since `before` to the upload bytes.
    fn count_upload_reports(&mut self, before: u64) {
        let reports = self.session.reports_written().saturating_sub(before);
        self.link.upload_bytes += reports * REPORT_LEN as u64;
    }

    fn write_lut_entries(
        &mut self,
        slots: &[(u16, u8)],
        timing: LutTiming,
    ) -> Result<(), DlpcError> {
        for (p, &(image_index, bit_position)) in slots.iter().enumerate() {
            let entry = LutEntry {
                pattern_index: p as u16,
                exposure_us: timing.exposure_us,
                clear_after_exposure: true,
                bit_depth: 1,
                leds: self.config.leds,
                wait_for_trigger: timing.trigger == TriggerMode::External,
                dark_time_us: timing.dark_time_us,
                disable_trigger_out_2: false,
                image_index,
                bit_position,
            };
            entry.validate()?;
            self.session.send_no_reply(&LutDefinition(entry))?;
        }
        // DLPU018 0x1A31: bytes 5:2 are the number of patterns to display; NL of them shows the
        // sequence once (0 would repeat it until stopped).
        self.session.send_command(&LutConfiguration {
            entries: slots.len() as u16,
            patterns_to_show: slots.len() as u32,
        })
    }

    fn upload_image(
        &mut self,
        controller: Controller,
        index: u8,
        data: &[u8],
    ) -> Result<(), DlpcError> {
        let before = self.session.reports_written();
        let sent = self.send_image(controller, index, data);
        self.count_upload_reports(before);
        sent
    }

    fn send_image(
        &mut self,
        controller: Controller,
        index: u8,
        data: &[u8],
    ) -> Result<(), DlpcError> {
        self.session.send_command(&InitImageLoad {
            controller,
            image_index: index,
            size_bytes: data.len() as u32,
        })?;
        let chunks: Vec<&[u8]> = data.chunks(MAX_IMAGE_CHUNK).collect();
        let last = chunks.len().saturating_sub(1);
        for (i, chunk) in chunks.into_iter().enumerate() {
            let req = ImageData { controller, chunk };
            if i == last {
                self.session.send_command(&req)?;
            } else {
                self.session.send_no_reply(&req)?;
            }
        }
        Ok(())
    }

    fn load_inner(&mut self, batch: &PatternBatch) -> Result<(), DlpcError> {
        if self.running {
            let status = self.main_status()?;
            if status & MAIN_STATUS_SEQUENCER_RUNNING != 0 {
                return Err(DlpcError::invalid(
                    "state",
                    "running",
                    "stopped: call stop before load",
                ));
            }
            self.running = false;
        }
        self.loaded = None;
        let count = batch.patterns.len();
        let memory = self.config.dmd.pattern_memory();
        if count == 0 || count > memory {
            return Err(DlpcError::invalid(
                "patterns",
                count,
                format!("1..={memory} per batch"),
            ));
        }
        self.check_placement(batch)?;
        for (i, p) in batch.patterns.iter().enumerate() {
            p.check(batch.size).map_err(|detail| {
                DlpcError::invalid("pattern", i, format!("a valid pattern ({detail})"))
            })?;
        }
        // Pack, hash and encode before touching the controller: a refused batch leaves it as
        // it was.
        let mut packing = if self.config.group_patterns {
            packing::pack(batch, self.config.dmd)
        } else {
            packing::pack_in_order(batch, self.config.dmd)
        };
        if packing.images.len() > self.resident.len() {
            packing = packing::pack_in_order(batch, self.config.dmd);
        }
        let plan = self.place(&packing);
        let dual = self.config.dmd.dual_controller();
        let half = self.config.dmd.columns() as usize / 2;
        let ends = self.config.line_ends;
        // The shortest encoding costs tens of milliseconds an image: spread the images over the
        // machine's cores.
        let todo: Vec<(usize, &Image24)> = packing
            .images
            .iter()
            .enumerate()
            .filter(|(k, _)| !plan.images[*k].2)
            .collect();
        let encode = |img: &Image24| {
            if dual {
                (
                    erle::encode_with(&img.columns(0, half), ends),
                    Some(erle::encode_with(&img.columns(half, half), ends)),
                )
            } else {
                (erle::encode_with(img, ends), None)
            }
        };
        let threads = std::thread::available_parallelism()
            .map_or(1, |n| n.get())
            .clamp(1, todo.len().max(1));
        let mut encoded: Vec<Encoded> = Vec::with_capacity(todo.len());
        if threads <= 1 {
            encoded.extend(todo.iter().map(|(_, img)| encode(img)));
        } else {
            let per = todo.len().div_ceil(threads);
            let mut parts: Vec<Vec<Encoded>> = vec![Vec::new(); todo.len().div_ceil(per)];
            // On the shared rayon pool (docs/architecture.md, Threads); a panicking encoder is
            // a bug and goes on up from the scope.
            rayon_core::scope(|s| {
                for (part, out) in todo.chunks(per).zip(parts.iter_mut()) {
                    let encode = &encode;
                    s.spawn(move |_| *out = part.iter().map(|(_, img)| encode(img)).collect());
                }
            });
            encoded.extend(parts.into_iter().flatten());
        }
        let mut uploads: Vec<Upload> = todo
            .iter()
            .zip(encoded)
            .map(|((k, _), e)| (plan.images[*k].0, plan.images[*k].1, e))
            .collect();
        drop(packing);
        let result = self.send_load(&plan.lut, &mut uploads);
        if result.is_err() {
            // Whatever the controller holds now is unknown.
            self.resident.fill(None);
        }
        result?;
        self.last_load = LoadReport {
            images: plan.images.len(),
            uploaded: uploads.len(),
            image_bytes: uploads
                .iter()
                .map(|(_, _, (p, s))| (p.len() + s.as_ref().map_or(0, Vec::len)) as u64)
                .sum(),
        };
        Ok(())
    }

    /// Decide each image's slot: a resident copy if the controller holds one, else a slot no
    /// image of this batch keeps (empty slots first).
    fn place(&self, packing: &Packing) -> Placed {
        let hashes: Vec<u64> = packing.images.iter().map(content_hash).collect();
        let slots = self.resident.len();
        let mut taken = vec![false; slots];
        let mut images: Vec<Option<(usize, u64, bool)>> = vec![None; hashes.len()];
        for (k, &h) in hashes.iter().enumerate() {
            if let Some(s) = (0..slots).find(|&s| !taken[s] && self.resident[s] == Some(h)) {
                taken[s] = true;
                images[k] = Some((s, h, true));
            }
        }
        let mut free = (0..slots)
            .filter(|&s| !taken[s] && self.resident[s].is_none())
            .chain((0..slots).filter(|&s| !taken[s] && self.resident[s].is_some()));
        let images: Vec<(usize, u64, bool)> = images
            .into_iter()
            .zip(&hashes)
            .map(|(found, &h)| found.unwrap_or_else(|| (free.next().unwrap_or(0), h, false)))
            .collect();
        // `free` cannot run out: at most one image per slot, checked by the caller.
        let lut = packing
            .slots
            .iter()
            .map(|&Slot { image, bit }| (images[image].0 as u16, bit))
            .collect();
        Placed { images, lut }
    }

    fn send_load(&mut self, lut: &[(u16, u8)], uploads: &mut [Upload]) -> Result<(), DlpcError> {
        self.stop_sequence()?;
        if !self.on_the_fly {
            self.session
                .send_command(&SetDisplayMode(DisplayMode::OnTheFly))?;
            self.on_the_fly = true;
        }
        let timing = self.last_timing;
        self.write_lut(lut, timing)?;
        uploads.sort_by_key(|u| std::cmp::Reverse(u.0));
        for (slot, hash, (primary, secondary)) in uploads.iter() {
            self.resident[*slot] = None;
            self.upload_image(Controller::Primary, *slot as u8, primary)?;
            if let Some(s) = secondary {
                self.upload_image(Controller::Secondary, *slot as u8, s)?;
            }
            self.resident[*slot] = Some(*hash);
        }
        self.loaded = Some((lut.to_vec(), timing));
        Ok(())
    }

    fn start_inner(&mut self, timing: &SequenceTiming) -> Result<(), DlpcError> {
        let exposure_us = to_us("exposure_s", timing.exposure_s, MIN_EXPOSURE_US)?;
        let dark_time_us = to_us("dark_time_s", timing.dark_time_s, 0)?;
        if self.running {
            return Err(DlpcError::invalid(
                "state",
                "running",
                "stopped: the sequence is already running",
            ));
        }
        let Some((lut, written)) = self.loaded.clone() else {
            return Err(DlpcError::invalid(
                "state",
                "nothing loaded",
                "a successful load before start",
            ));
        };
        let wanted = LutTiming {
            exposure_us,
            dark_time_us,
            trigger: timing.trigger,
        };
        self.last_timing = wanted;
        if wanted != written {
            // A LUT rewritten for new timing is upload time too.
            self.timed(|d| {
                d.stop_sequence()?;
                d.write_lut(&lut, wanted)
            })?;
            self.loaded = Some((lut.clone(), wanted));
        }
        self.session
            .send_command(&PatternStartStop(SequenceAction::Start))?;
        self.running = true;
        let period_us = u64::from(wanted.exposure_us) + u64::from(wanted.dark_time_us);
        self.link.display_s += lut.len() as f64 * period_us as f64 * 1e-6;
        Ok(())
    }
}

/// Write every trigger setting (0x1A1D, 0x1A1E, 0x1A35, 0x1A36), each with a reply so a refused
/// value fails the open.
fn write_triggers<T: HidTransport>(
    session: &mut Session<T>,
    triggers: &Triggers,
) -> Result<(), DlpcError> {
    for (output, settings) in [
        (TriggerOutput::One, triggers.out1),
        (TriggerOutput::Two, triggers.out2),
    ] {
        session.send_command(&TriggerOutConfig { output, settings })?;
    }
    session.send_command(&TriggerIn1Config {
        delay_us: triggers.in1_delay_us,
    })?;
    session.send_command(&TriggerIn2Config {
        invert: triggers.in2_invert,
    })
}

/// An image's ERLE bytes: the primary controller's, and the secondary's on a dual-controller DMD.
type Encoded = (Vec<u8>, Option<Vec<u8>>);

/// An image to upload: slot, content hash, bytes.
type Upload = (usize, u64, Encoded);

/// Where a load puts its images: per image (slot, content hash, already resident), and the LUT
/// as (slot, bit) per pattern in display order.
struct Placed {
    images: Vec<(usize, u64, bool)>,
    lut: Vec<(u16, u8)>,
}

/// A content hash of a full-array image (what the controller holds once decoded).
fn content_hash(image: &Image24) -> u64 {
    let mut h = std::hash::DefaultHasher::new();
    (image.width(), image.height()).hash(&mut h);
    image.pixels().hash(&mut h);
    h.finish()
}

/// Pack a batch into 24-bit images in display order: pattern `p` → bit `p % 24` of image
/// `p / 24`, each pattern pixel a `macro_pixel`² block of mirrors at the placement, every other
/// mirror off (the plain layout; `load` groups patterns by shared edges, [`packing::pack`]).
///
/// # Panics
/// Panics if a pattern or the placement does not fit (checked by `load` first).
pub fn pack_images(batch: &PatternBatch, dmd: DmdModel) -> Vec<Image24> {
    packing::pack_in_order(batch, dmd).images
}

impl<T: HidTransport> Modulator for Dlpc900<T> {
    fn describe(&self) -> ModulatorInfo {
        ModulatorInfo {
            model: format!(
                "{} firmware {}",
                self.config.dmd.name(),
                self.firmware.application
            ),
            columns: self.config.dmd.columns(),
            rows: self.config.dmd.rows(),
            max_pattern_rate_hz: 1e6 / f64::from(MIN_EXPOSURE_US),
            min_exposure_s: f64::from(MIN_EXPOSURE_US) * 1e-6,
            pattern_memory: self.config.dmd.pattern_memory(),
            trigger_modes: vec![TriggerMode::Internal, TriggerMode::External],
        }
    }

    fn load(&mut self, batch: &PatternBatch) -> Result<(), DeviceError> {
        self.timed(|d| d.load_inner(batch))
            .map_err(|e| e.into_device_error(DEVICE, "load"))
    }

    fn start(&mut self, timing: &SequenceTiming) -> Result<(), DeviceError> {
        self.start_inner(timing)
            .map_err(|e| e.into_device_error(DEVICE, "start"))
    }

    fn stop(&mut self) -> Result<(), DeviceError> {
        self.stop_sequence()
            .map_err(|e| e.into_device_error(DEVICE, "stop"))
    }

    fn link_usage(&self) -> Option<LinkUsage> {
        Some(self.link)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use onepix_core::{Pattern, Polarity};

    #[test]
    fn packing_puts_pattern_p_in_bit_p_of_its_image() {
        let n = 4usize;
        let patterns: Vec<Pattern> = (0..26u32)
            .map(|k| Pattern::Walsh {
                index: k % 16,
                polarity: if k < 16 {
                    Polarity::Positive
                } else {
                    Polarity::Negative
                },
            })
            .collect();
        let placement = default_placement(n as u32, DmdModel::Dlp6500).unwrap();
        assert_eq!(
            placement,
            Placement {
                origin_column: 420,
                origin_row: 0,
                macro_pixel: 270
            }
        );
        let batch = PatternBatch {
            size: n,
            patterns: patterns.clone(),
            placement,
        };
        let images = pack_images(&batch, DmdModel::Dlp6500);
        assert_eq!(images.len(), 2);
        for (p, pat) in patterns.iter().enumerate() {
            let m = pat.to_mask(n);
            let img = &images[p / 24];
            for i in 0..n {
                for j in 0..n {
                    for (dy, dx) in [(0, 0), (269, 269), (135, 0)] {
                        let (x, y) = (420 + j * 270 + dx, i * 270 + dy);
                        assert_eq!(
                            img.bit((p % 24) as u32, x, y),
                            m.get(i, j),
                            "p={p} i={i} j={j}"
                        );
                    }
                }
            }
            // Outside the square every mirror is off.
            assert!(!img.bit((p % 24) as u32, 419, 5));
            assert!(!img.bit((p % 24) as u32, 1500, 1079));
        }
        // Image 1 carries only 2 patterns.
        assert!(images[1].pixels().iter().all(|&v| v < 4));
    }

    #[test]
    fn time_conversion_bounds() {
        assert_eq!(to_us("exposure_s", 105e-6, MIN_EXPOSURE_US).unwrap(), 105);
        assert!(to_us("exposure_s", 104e-6, MIN_EXPOSURE_US).is_err());
        assert!(to_us("exposure_s", f64::NAN, MIN_EXPOSURE_US).is_err());
        assert!(to_us("dark_time_s", -1e-6, 0).is_err());
        assert_eq!(to_us("dark_time_s", 16.777215, 0).unwrap(), MAX_TIME_US);
        assert!(to_us("dark_time_s", 16.8, 0).is_err());
        let e = to_us("exposure_s", 1e-6, MIN_EXPOSURE_US)
            .unwrap_err()
            .to_string();
        assert!(e.contains("exposure_s") && e.contains("105 µs"), "{e}");
    }
}
