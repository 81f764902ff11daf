//! DLPC900 commands, one type each (DLPU018 chapter 2). Write commands decode an empty reply.

use crate::error::{DlpcError, ProtocolError};
use crate::protocol::{need, Request};

/// Largest chunk of image data one 0x1A2B / 0x1A2D command carries (512-byte command buffer).
pub const MAX_IMAGE_CHUNK: usize = 504;
/// Largest exposure or dark time a LUT entry holds (24 bits), in microseconds.
pub const MAX_TIME_US: u32 = 0xFF_FFFF;

read_byte_command!(
    /// Hardware status (0x1A0A): bit 0 internal initialisation success, others error flags.
    HardwareStatus, 0x1A0A, "0x1A0A hardware status");
read_byte_command!(
    /// System status (0x1A0B): bit 0 internal memory test passed.
    SystemStatus, 0x1A0B, "0x1A0B system status");
read_byte_command!(
    /// Main status (0x1A0C): bit 0 mirrors parked, bit 1 sequencer running, bit 2 video frozen.
    MainStatus, 0x1A0C, "0x1A0C main status");

/// Main status bit 1: the pattern sequencer is running.
pub const MAIN_STATUS_SEQUENCER_RUNNING: u8 = 0x02;

/// A firmware revision: major.minor.patch.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Revision {
    /// Major number (byte 3).
    pub major: u8,
    /// Minor number (byte 2).
    pub minor: u8,
    /// Patch number (bytes 1:0).
    pub patch: u16,
}

impl Revision {
    fn from_le(b: &[u8]) -> Self {
        Self {
            major: b[3],
            minor: b[2],
            patch: u16::from_le_bytes([b[0], b[1]]),
        }
    }
}

impl std::fmt::Display for Revision {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{}.{}.{}", self.major, self.minor, self.patch)
    }
}

/// What 0x0205 reports.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Firmware {
    /// Application software revision.
    pub application: Revision,
    /// API software revision.
    pub api: Revision,
    /// Software configuration revision.
    pub software_config: Revision,
    /// Sequencer configuration revision.
    pub sequencer_config: Revision,
}

/// Firmware version read (0x0205): four u32 revisions.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct FirmwareVersion;

impl Request for FirmwareVersion {
    type Response = Firmware;
    fn command(&self) -> u16 {
        0x0205
    }
    fn name(&self) -> &'static str {
        "0x0205 firmware version"
    }
    fn is_read(&self) -> bool {
        true
    }
    fn payload(&self) -> Vec<u8> {
        Vec::new()
    }
    fn parse_response(&self, data: &[u8]) -> Result<Firmware, ProtocolError> {
        need(data, 16, "16 bytes (four u32 revisions)")?;
        Ok(Firmware {
            application: Revision::from_le(&data[0..4]),
            api: Revision::from_le(&data[4..8]),
            software_config: Revision::from_le(&data[8..12]),
            sequencer_config: Revision::from_le(&data[12..16]),
        })
    }
}

/// What 0x0206 reports: the DMD the firmware was built for and its ASCII tag.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct HardwareInfo {
    /// Byte 0: 1 DLP6500, 2 DLP9000, 3 DLP670S, 4 DLP500YX, 5 DLP5500, 0 unknown.
    pub hardware: u8,
    /// The 31-byte firmware tag, without trailing NULs.
    pub tag: String,
}

/// Hardware configuration and firmware tag read (0x0206): 1 byte + 31 ASCII bytes.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct FirmwareTag;

impl Request for FirmwareTag {
    type Response = HardwareInfo;
    fn command(&self) -> u16 {
        0x0206
    }
    fn name(&self) -> &'static str {
        "0x0206 hardware configuration and firmware tag"
    }
    fn is_read(&self) -> bool {
        true
    }
    fn payload(&self) -> Vec<u8> {
        Vec::new()
    }
    fn parse_response(&self, data: &[u8]) -> Result<HardwareInfo, ProtocolError> {
        need(data, 1, "1 hardware byte + up to 31 tag bytes")?;
        let tag = &data[1..data.len().min(32)];
        let end = tag.iter().position(|&b| b == 0).unwrap_or(tag.len());
        Ok(HardwareInfo {
            hardware: data[0],
            tag: String::from_utf8_lossy(&tag[..end]).into_owned(),
        })
    }
}

/// Display modes of 0x1A1B.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum DisplayMode {
    /// 0: video.
    Video = 0,
    /// 1: pre-stored pattern (flash images).
    PreStored = 1,
    /// 2: video pattern.
    VideoPattern = 2,
    /// 3: pattern on-the-fly (images uploaded over USB).
    OnTheFly = 3,
}

impl DisplayMode {
    /// The mode for a byte, if valid.
    pub fn from_byte(b: u8) -> Option<Self> {
        match b {
            0 => Some(Self::Video),
            1 => Some(Self::PreStored),
            2 => Some(Self::VideoPattern),
            3 => Some(Self::OnTheFly),
            _ => None,
        }
    }
}

/// Set the display mode (0x1A1B write). Stop the sequence first.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct SetDisplayMode(pub DisplayMode);

impl SetDisplayMode {
    fn bytes(&self) -> Vec<u8> {
        vec![self.0 as u8]
    }
}
write_command!(SetDisplayMode, 0x1A1B, "0x1A1B display mode");

/// Read the display mode (0x1A1B read).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct GetDisplayMode;

impl Request for GetDisplayMode {
    type Response = DisplayMode;
    fn command(&self) -> u16 {
        0x1A1B
    }
    fn name(&self) -> &'static str {
        "0x1A1B display mode (read)"
    }
    fn is_read(&self) -> bool {
        true
    }
    fn payload(&self) -> Vec<u8> {
        Vec::new()
    }
    fn parse_response(&self, data: &[u8]) -> Result<DisplayMode, ProtocolError> {
        need(data, 1, "1 mode byte")?;
        DisplayMode::from_byte(data[0] & 0x03).ok_or(ProtocolError::Payload {
            len: data.len(),
            expected: "mode 0..=3",
        })
    }
}

/// Sequence actions of 0x1A24.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum SequenceAction {
    /// 0: stop (the next start begins at the first pattern).
    Stop = 0,
    /// 1: pause.
    Pause = 1,
    /// 2: start.
    Start = 2,
}

/// Pattern display start / stop (0x1A24).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct PatternStartStop(pub SequenceAction);

impl PatternStartStop {
    fn bytes(&self) -> Vec<u8> {
        vec![self.0 as u8]
    }
}
write_command!(PatternStartStop, 0x1A24, "0x1A24 pattern start/stop");

/// One pattern display LUT entry (0x1A34 payload, 12 bytes).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct LutEntry {
    /// Position in the LUT (display order), 0..400.
    pub pattern_index: u16,
    /// Exposure, in microseconds (24 bits).
    pub exposure_us: u32,
    /// Clear the pattern after exposure (byte 5 bit 0).
    pub clear_after_exposure: bool,
    /// Bit depth 1..=8 (byte 5 bits 3:1 hold depth − 1).
    pub bit_depth: u8,
    /// LED select bits (byte 5 bits 6:4): 1 red, 2 green, 4 blue.
    pub leds: u8,
    /// Wait for a trigger-in pulse before this pattern (byte 5 bit 7).
    pub wait_for_trigger: bool,
    /// Dark time after the exposure, in microseconds (24 bits).
    pub dark_time_us: u32,
    /// Suppress TRIG_OUT_2 for this pattern (byte 9 bit 0).
    pub disable_trigger_out_2: bool,
    /// Which uploaded 24-bit image holds the pattern (11 bits).
    pub image_index: u16,
    /// Which bit plane of that image (5 bits, 0..=23 for 1-bit patterns).
    pub bit_position: u8,
}

impl LutEntry {
    /// Check every field's range.
    pub fn validate(&self) -> Result<(), DlpcError> {
        if self.exposure_us > MAX_TIME_US {
            return Err(DlpcError::invalid(
                "exposure_us",
                self.exposure_us,
                "0..=16777215 µs",
            ));
        }
        if self.dark_time_us > MAX_TIME_US {
            return Err(DlpcError::invalid(
                "dark_time_us",
                self.dark_time_us,
                "0..=16777215 µs",
            ));
        }
        if !(1..=8).contains(&self.bit_depth) {
            return Err(DlpcError::invalid("bit_depth", self.bit_depth, "1..=8"));
        }
        if self.leds > 7 {
            return Err(DlpcError::invalid("leds", self.leds, "0..=7"));
        }
        if self.image_index > 0x7FF {
            return Err(DlpcError::invalid(
                "image_index",
                self.image_index,
                "0..=2047",
            ));
        }
        if self.bit_position > 23 {
            return Err(DlpcError::invalid(
                "bit_position",
                self.bit_position,
                "0..=23",
            ));
        }
        Ok(())
    }

    /// The 12 payload bytes (fields assumed valid; out-of-range bits are masked).
    pub fn to_bytes(&self) -> [u8; 12] {
        let mut b = [0u8; 12];
        b[0..2].copy_from_slice(&self.pattern_index.to_le_bytes());
        b[2..5].copy_from_slice(&self.exposure_us.to_le_bytes()[..3]);
        b[5] = u8::from(self.clear_after_exposure)
            | (self.bit_depth.saturating_sub(1) & 7) << 1
            | (self.leds & 7) << 4
            | u8::from(self.wait_for_trigger) << 7;
        b[6..9].copy_from_slice(&self.dark_time_us.to_le_bytes()[..3]);
        b[9] = u8::from(self.disable_trigger_out_2);
        let last = (self.image_index & 0x7FF) | u16::from(self.bit_position & 0x1F) << 11;
        b[10..12].copy_from_slice(&last.to_le_bytes());
        b
    }

    /// Decode 12 payload bytes.
    pub fn from_bytes(b: &[u8; 12]) -> Self {
        let last = u16::from_le_bytes([b[10], b[11]]);
        Self {
            pattern_index: u16::from_le_bytes([b[0], b[1]]),
            exposure_us: u32::from_le_bytes([b[2], b[3], b[4], 0]),
            clear_after_exposure: b[5] & 1 == 1,
            bit_depth: (b[5] >> 1 & 7) + 1,
            leds: b[5] >> 4 & 7,
            wait_for_trigger: b[5] >> 7 == 1,
            dark_time_us: u32::from_le_bytes([b[6], b[7], b[8], 0]),
            disable_trigger_out_2: b[9] & 1 == 1,
            image_index: last & 0x7FF,
            bit_position: (last >> 11) as u8,
        }
    }
}

/// Pattern display LUT definition (0x1A34).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct LutDefinition(pub LutEntry);

impl LutDefinition {
    fn bytes(&self) -> Vec<u8> {
        self.0.to_bytes().to_vec()
    }
}
write_command!(LutDefinition, 0x1A34, "0x1A34 pattern LUT definition");

/// Pattern display LUT configuration (0x1A31): u16 entries, u32 patterns to show (0 = repeat).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct LutConfiguration {
    /// Number of LUT entries, 1..=400.
    pub entries: u16,
    /// Number of patterns to display; 0 repeats forever.
    pub patterns_to_show: u32,
}

impl LutConfiguration {
    fn bytes(&self) -> Vec<u8> {
        let mut b = (self.entries & 0x7FF).to_le_bytes().to_vec();
        b.extend_from_slice(&self.patterns_to_show.to_le_bytes());
        b
    }
}
write_command!(LutConfiguration, 0x1A31, "0x1A31 pattern LUT configuration");

/// Which controller of a dual-controller DMD (DLP9000) a command is for.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Controller {
    /// The primary controller (left half of the array on the DLP9000).
    Primary,
    /// The secondary controller (right half).
    Secondary,
}

/// Initialise a pattern image load (0x1A2A primary / 0x1A2C secondary): u16 image index, u32
/// byte count including the 48-byte header.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct InitImageLoad {
    /// Target controller.
    pub controller: Controller,
    /// Image index (bits 4:0).
    pub image_index: u8,
    /// Compressed size including the header, in bytes.
    pub size_bytes: u32,
}

impl Request for InitImageLoad {
    type Response = ();
    fn command(&self) -> u16 {
        match self.controller {
            Controller::Primary => 0x1A2A,
            Controller::Secondary => 0x1A2C,
        }
    }
    fn name(&self) -> &'static str {
        match self.controller {
            Controller::Primary => "0x1A2A initialise image load (primary)",
            Controller::Secondary => "0x1A2C initialise image load (secondary)",
        }
    }
    fn is_read(&self) -> bool {
        false
    }
    fn payload(&self) -> Vec<u8> {
        let mut b = u16::from(self.image_index & 0x1F).to_le_bytes().to_vec();
        b.extend_from_slice(&self.size_bytes.to_le_bytes());
        b
    }
    fn parse_response(&self, _data: &[u8]) -> Result<(), ProtocolError> {
        Ok(())
    }
}

/// One chunk of compressed image data (0x1A2B primary / 0x1A2D secondary): u16 length + data.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ImageData<'a> {
    /// Target controller.
    pub controller: Controller,
    /// At most 504 bytes of the compressed image.
    pub chunk: &'a [u8],
}

impl Request for ImageData<'_> {
    type Response = ();
    fn command(&self) -> u16 {
        match self.controller {
            Controller::Primary => 0x1A2B,
            Controller::Secondary => 0x1A2D,
        }
    }
    fn name(&self) -> &'static str {
        match self.controller {
            Controller::Primary => "0x1A2B image data (primary)",
            Controller::Secondary => "0x1A2D image data (secondary)",
        }
    }
    fn is_read(&self) -> bool {
        false
    }
    fn payload(&self) -> Vec<u8> {
        let mut b = Vec::with_capacity(2 + self.chunk.len());
        b.extend_from_slice(&(self.chunk.len() as u16).to_le_bytes());
        b.extend_from_slice(self.chunk);
        b
    }
    fn parse_response(&self, _data: &[u8]) -> Result<(), ProtocolError> {
        Ok(())
    }
}

/// Power mode (0x0200): 0 normal, 1 standby, 2 software reset.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct PowerMode(pub u8);

impl PowerMode {
    fn bytes(&self) -> Vec<u8> {
        vec![self.0]
    }
}
write_command!(PowerMode, 0x0200, "0x0200 power mode");

/// Idle mode (0x0201): 1 enables the mirror-saving idle mode, 0 disables it.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct IdleMode(pub bool);

impl IdleMode {
    fn bytes(&self) -> Vec<u8> {
        vec![u8::from(self.0)]
    }
}
write_command!(IdleMode, 0x0201, "0x0201 idle mode");

#[cfg(test)]
mod tests {
    use super::*;

    fn first(req: &impl Request, seq: u8, reply: bool) -> [u8; 64] {
        let r = req.to_bytes(seq, reply).unwrap();
        assert_eq!(r.len(), 1);
        r[0]
    }

    #[test]
    fn guide_on_the_fly_example_lut_entries() {
        // DLPU018 "Pattern On-The-Fly example", steps 2 and 3.
        let p0 = LutEntry {
            pattern_index: 0,
            exposure_us: 200,
            clear_after_exposure: true,
            bit_depth: 1,
            leds: 1,
            wait_for_trigger: false,
            dark_time_us: 0,
            disable_trigger_out_2: false,
            image_index: 0,
            bit_position: 0,
        };
        assert_eq!(
            p0.to_bytes(),
            [0x00, 0x00, 0xC8, 0x00, 0x00, 0x11, 0, 0, 0, 0, 0, 0]
        );
        let p1 = LutEntry {
            pattern_index: 1,
            exposure_us: 400,
            bit_depth: 2,
            leds: 2,
            bit_position: 1,
            ..p0
        };
        assert_eq!(
            p1.to_bytes(),
            [0x01, 0x00, 0x90, 0x01, 0x00, 0x23, 0, 0, 0, 0, 0x00, 0x08]
        );
        assert_eq!(LutEntry::from_bytes(&p1.to_bytes()), p1);
        let r = first(&LutDefinition(p1), 5, true);
        assert_eq!(
            &r[..18],
            &[
                0x40, 5, 14, 0, 0x34, 0x1A, 0x01, 0x00, 0x90, 0x01, 0x00, 0x23, 0, 0, 0, 0, 0x00,
                0x08
            ]
        );
    }

    #[test]
    fn lut_entry_every_field_lands_in_its_bits() {
        let e = LutEntry {
            pattern_index: 0x0123,
            exposure_us: 0xABCDEF,
            clear_after_exposure: false,
            bit_depth: 8,
            leds: 7,
            wait_for_trigger: true,
            dark_time_us: 0x123456,
            disable_trigger_out_2: true,
            image_index: 0x7FF,
            bit_position: 23,
        };
        assert_eq!(
            e.to_bytes(),
            [0x23, 0x01, 0xEF, 0xCD, 0xAB, 0xFE, 0x56, 0x34, 0x12, 0x01, 0xFF, 0xBF]
        );
        assert_eq!(LutEntry::from_bytes(&e.to_bytes()), e);
        assert!(LutEntry {
            bit_position: 24,
            ..e
        }
        .validate()
        .is_err());
        assert!(LutEntry {
            exposure_us: 1 << 24,
            ..e
        }
        .validate()
        .is_err());
        assert!(e.validate().is_ok());
    }

    #[test]
    fn guide_on_the_fly_example_config_load_and_start() {
        // Step 1: 1A1B 03; step 4: 1A31 02 00 00 00 00 00; step 5: 1A2A 00 00 A9 17 00 00;
        // step 19: 1A24 02.
        let r = first(&SetDisplayMode(DisplayMode::OnTheFly), 1, true);
        assert_eq!(&r[..7], &[0x40, 1, 3, 0, 0x1B, 0x1A, 3]);
        let r = first(
            &LutConfiguration {
                entries: 2,
                patterns_to_show: 0,
            },
            2,
            true,
        );
        assert_eq!(&r[..12], &[0x40, 2, 8, 0, 0x31, 0x1A, 2, 0, 0, 0, 0, 0]);
        let init = InitImageLoad {
            controller: Controller::Primary,
            image_index: 0,
            size_bytes: 6057,
        };
        assert_eq!(
            &first(&init, 3, true)[..12],
            &[0x40, 3, 8, 0, 0x2A, 0x1A, 0, 0, 0xA9, 0x17, 0, 0]
        );
        let sec = InitImageLoad {
            controller: Controller::Secondary,
            image_index: 17,
            size_bytes: 1,
        };
        assert_eq!(
            &first(&sec, 4, true)[..12],
            &[0x40, 4, 8, 0, 0x2C, 0x1A, 17, 0, 1, 0, 0, 0]
        );
        let r = first(&PatternStartStop(SequenceAction::Start), 9, true);
        assert_eq!(&r[..7], &[0x40, 9, 3, 0, 0x24, 0x1A, 2]);
        let r = first(&PatternStartStop(SequenceAction::Stop), 10, false);
        assert_eq!(&r[..7], &[0x00, 10, 3, 0, 0x24, 0x1A, 0]);
    }

    #[test]
    fn image_chunk_of_504_is_eight_reports() {
        let data: Vec<u8> = (0..504u32).map(|i| i as u8).collect();
        let req = ImageData {
            controller: Controller::Primary,
            chunk: &data,
        };
        let r = req.to_bytes(0x11, false).unwrap();
        assert_eq!(r.len(), 8);
        // Length 2 + 2 + 504 = 508 = 0x01FC; chunk length 504 = 0x01F8 (guide: "F8 01").
        assert_eq!(
            &r[0][..8],
            &[0x00, 0x11, 0xFC, 0x01, 0x2B, 0x1A, 0xF8, 0x01]
        );
        assert_eq!(&r[0][8..], &data[..56]);
        assert_eq!(&r[7][..], &data[56 + 6 * 64..]);
        let sec = ImageData {
            controller: Controller::Secondary,
            chunk: &data[..9],
        };
        assert_eq!(
            &sec.to_bytes(1, false).unwrap()[0][..8],
            &[0, 1, 13, 0, 0x2D, 0x1A, 9, 0]
        );
    }

    #[test]
    fn reads_and_their_replies() {
        assert_eq!(
            &first(&FirmwareVersion, 0x22, true)[..6],
            &[0xC0, 0x22, 2, 0, 0x05, 0x02]
        );
        assert_eq!(
            &first(&MainStatus, 1, false)[..6],
            &[0xC0, 1, 2, 0, 0x0C, 0x1A]
        );
        assert_eq!(
            &first(&HardwareStatus, 1, false)[..6],
            &[0xC0, 1, 2, 0, 0x0A, 0x1A]
        );
        assert_eq!(
            &first(&SystemStatus, 1, false)[..6],
            &[0xC0, 1, 2, 0, 0x0B, 0x1A]
        );
        let fw = FirmwareVersion
            .parse_response(&[3, 0, 1, 6, 0, 0, 0, 5, 0, 0, 0, 0, 0, 0, 0, 0])
            .unwrap();
        assert_eq!(fw.application.to_string(), "6.1.3");
        assert_eq!(fw.api.major, 5);
        assert!(FirmwareVersion.parse_response(&[0; 15]).is_err());
        assert_eq!(
            GetDisplayMode.parse_response(&[3]).unwrap(),
            DisplayMode::OnTheFly
        );
        assert!(MainStatus.parse_response(&[]).is_err());
        assert_eq!(
            &first(&PowerMode(1), 2, true)[..7],
            &[0x40, 2, 3, 0, 0x00, 0x02, 1]
        );
        assert_eq!(
            &first(&IdleMode(true), 2, true)[..7],
            &[0x40, 2, 3, 0, 0x01, 0x02, 1]
        );
    }
}
