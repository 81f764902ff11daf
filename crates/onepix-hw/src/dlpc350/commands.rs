//! DLPC350 commands, one type each (DLPU010 chapter 2).

use crate::error::DlpcError;

read_byte_command!(
    /// Main status (0x1A0C): bit 0 mirrors parked, bit 1 sequencer running, bit 2 buffer frozen,
    /// bit 3 gamma correction on.
    MainStatus, 0x1A0C, "0x1A0C main status");
read_byte_command!(
    /// Validation result (0x1A1A read): bits 0–4 invalid settings, bit 7 validation busy.
    ValidationStatus, 0x1A1A, "0x1A1A validation status");

/// Validation status bit 7: still validating.
pub const VALIDATION_BUSY: u8 = 0x80;
/// Validation status bits 4:0: something is invalid (exposure/frame period, LUT, trigger out 1,
/// post-sector, exposure–frame difference).
pub const VALIDATION_INVALID: u8 = 0x1F;

/// Display mode (0x1A1B): `false` video, `true` pattern display.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct SetPatternMode(pub bool);
impl SetPatternMode {
    fn bytes(&self) -> Vec<u8> {
        vec![u8::from(self.0)]
    }
}
write_command!(SetPatternMode, 0x1A1B, "0x1A1B display mode");

/// Pattern input source (0x1A22): 0 video port, 3 internal flash.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct PatternInputSource(pub u8);
impl PatternInputSource {
    fn bytes(&self) -> Vec<u8> {
        vec![self.0]
    }
}
write_command!(PatternInputSource, 0x1A22, "0x1A22 pattern input source");

/// Pattern trigger mode (0x1A23): 0 VSYNC, 1 internal or external trigger, 2–4 variable exposure.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct PatternTriggerMode(pub u8);
impl PatternTriggerMode {
    fn bytes(&self) -> Vec<u8> {
        vec![self.0]
    }
}
write_command!(PatternTriggerMode, 0x1A23, "0x1A23 pattern trigger mode");

/// Start / pause / stop (0x1A24): 0 stop, 1 pause, 2 start.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct PatternStartStop(pub u8);
impl PatternStartStop {
    fn bytes(&self) -> Vec<u8> {
        vec![self.0]
    }
}
write_command!(PatternStartStop, 0x1A24, "0x1A24 pattern start/stop");

/// Exposure and frame period (0x1A29): u32 exposure µs, u32 frame period µs.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ExposureFramePeriod {
    /// Exposure, in microseconds.
    pub exposure_us: u32,
    /// Frame period, in microseconds (equal to the exposure, or at least 230 µs longer).
    pub frame_period_us: u32,
}

/// The gap DLPU010 requires between exposure and a longer frame period, in microseconds.
pub const MIN_FRAME_GAP_US: u32 = 230;

impl ExposureFramePeriod {
    /// Check the DLPU010 rule: frame period = exposure, or ≥ exposure + 230 µs.
    pub fn validate(&self) -> Result<(), DlpcError> {
        let (e, f) = (self.exposure_us, self.frame_period_us);
        if e == 0 {
            return Err(DlpcError::invalid("exposure_us", e, "≥ 1 µs"));
        }
        if f != e && f < e.saturating_add(MIN_FRAME_GAP_US) {
            return Err(DlpcError::invalid(
                "frame_period_us",
                f,
                format!("= exposure ({e} µs) or ≥ exposure + {MIN_FRAME_GAP_US} µs"),
            ));
        }
        Ok(())
    }
    fn bytes(&self) -> Vec<u8> {
        let mut b = self.exposure_us.to_le_bytes().to_vec();
        b.extend_from_slice(&self.frame_period_us.to_le_bytes());
        b
    }
}
write_command!(
    ExposureFramePeriod,
    0x1A29,
    "0x1A29 exposure and frame period"
);

/// Pattern display LUT control (0x1A31): counts are stored minus one.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct PatternConfig {
    /// LUT entries, 1..=128.
    pub lut_entries: u8,
    /// Repeat the sequence (`false`: run once).
    pub repeat: bool,
    /// Patterns to display (TRIG_OUT_2 period when repeating), 1..=256.
    pub patterns_to_show: u16,
    /// Image index LUT entries, 1..=64 (flash source only).
    pub image_entries: u8,
}

impl PatternConfig {
    /// Check every count's range.
    pub fn validate(&self) -> Result<(), DlpcError> {
        if !(1..=128).contains(&self.lut_entries) {
            return Err(DlpcError::invalid(
                "lut_entries",
                self.lut_entries,
                "1..=128",
            ));
        }
        if !(1..=256).contains(&self.patterns_to_show) {
            return Err(DlpcError::invalid(
                "patterns_to_show",
                self.patterns_to_show,
                "1..=256",
            ));
        }
        if !(1..=64).contains(&self.image_entries) {
            return Err(DlpcError::invalid(
                "image_entries",
                self.image_entries,
                "1..=64",
            ));
        }
        Ok(())
    }
    fn bytes(&self) -> Vec<u8> {
        vec![
            self.lut_entries.saturating_sub(1) & 0x7F,
            u8::from(self.repeat),
            self.patterns_to_show.saturating_sub(1) as u8,
            self.image_entries.saturating_sub(1) & 0x3F,
        ]
    }
}
write_command!(PatternConfig, 0x1A31, "0x1A31 pattern LUT control");

/// Mailbox offset (0x1A32): where the next 0x1A34 entry goes, 0..=127.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct MailboxAddress(pub u8);
impl MailboxAddress {
    fn bytes(&self) -> Vec<u8> {
        vec![self.0 & 0x7F]
    }
}
write_command!(MailboxAddress, 0x1A32, "0x1A32 mailbox address");

/// Which mailbox 0x1A33 opens.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Mailbox {
    /// 0: close the mailboxes.
    Close = 0,
    /// 1: image index LUT.
    ImageIndex = 1,
    /// 2: pattern definition LUT.
    Pattern = 2,
    /// 3: variable exposure LUT.
    VariableExposure = 3,
}

/// Open or close a mailbox (0x1A33).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct OpenMailbox(pub Mailbox);
impl OpenMailbox {
    fn bytes(&self) -> Vec<u8> {
        vec![self.0 as u8]
    }
}
write_command!(OpenMailbox, 0x1A33, "0x1A33 open mailbox");

/// One pattern LUT entry (0x1A34 with the pattern mailbox open, 3 bytes).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct PatternEntry {
    /// Trigger: 0 internal, 1 external positive, 2 external negative, 3 continue from previous.
    pub trigger: u8,
    /// Bit plane (0..=23 for 1-bit patterns; 24 white fill, 63 none).
    pub pattern_number: u8,
    /// Bit depth 1..=8.
    pub bit_depth: u8,
    /// LED bits: 1 red, 2 green, 4 blue.
    pub leds: u8,
    /// Invert the pattern.
    pub invert: bool,
    /// Insert a black fill after it (costs 230 µs).
    pub insert_black: bool,
    /// Swap the frame buffer before it.
    pub buffer_swap: bool,
    /// Keep TRIG_OUT_1 high from the previous pattern.
    pub trigger_out_previous: bool,
}

impl PatternEntry {
    /// Check every field's range.
    pub fn validate(&self) -> Result<(), DlpcError> {
        if self.trigger > 3 {
            return Err(DlpcError::invalid("trigger", self.trigger, "0..=3"));
        }
        if self.pattern_number > 63 {
            return Err(DlpcError::invalid(
                "pattern_number",
                self.pattern_number,
                "0..=63",
            ));
        }
        if !(1..=8).contains(&self.bit_depth) {
            return Err(DlpcError::invalid("bit_depth", self.bit_depth, "1..=8"));
        }
        if self.leds > 7 {
            return Err(DlpcError::invalid("leds", self.leds, "0..=7"));
        }
        Ok(())
    }

    /// The 3 payload bytes.
    pub fn to_bytes(&self) -> [u8; 3] {
        [
            (self.trigger & 3) | (self.pattern_number & 0x3F) << 2,
            (self.bit_depth & 0x0F) | (self.leds & 7) << 4,
            u8::from(self.invert)
                | u8::from(self.insert_black) << 1
                | u8::from(self.buffer_swap) << 2
                | u8::from(self.trigger_out_previous) << 3,
        ]
    }

    /// Decode 3 payload bytes.
    pub fn from_bytes(b: &[u8; 3]) -> Self {
        Self {
            trigger: b[0] & 3,
            pattern_number: b[0] >> 2,
            bit_depth: b[1] & 0x0F,
            leds: b[1] >> 4 & 7,
            invert: b[2] & 1 == 1,
            insert_black: b[2] >> 1 & 1 == 1,
            buffer_swap: b[2] >> 2 & 1 == 1,
            trigger_out_previous: b[2] >> 3 & 1 == 1,
        }
    }
}

/// Write a pattern LUT entry at the mailbox address (0x1A34).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct MailboxEntry(pub PatternEntry);
impl MailboxEntry {
    fn bytes(&self) -> Vec<u8> {
        self.0.to_bytes().to_vec()
    }
}
write_command!(MailboxEntry, 0x1A34, "0x1A34 mailbox data");

/// Flash image indices written from the mailbox address on, with the image-index mailbox open
/// (0x1A34 after 0x1A33 = 1): one byte per image, in the order the sequence's buffer swaps
/// reach them (DLPU010 "Pattern Display LUT Data"; TI's `DLPC350_SendImageLut`).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct MailboxImageIndices(pub Vec<u8>);
impl MailboxImageIndices {
    fn bytes(&self) -> Vec<u8> {
        self.0.clone()
    }
}
write_command!(
    MailboxImageIndices,
    0x1A34,
    "0x1A34 mailbox data (image indices)"
);

/// Most entries the image-index LUT holds (DLPU010 0x1A31 byte 3: 1 through 64).
pub const MAX_IMAGE_ENTRIES: usize = 64;

/// Start LUT validation (0x1A1A write); read [`ValidationStatus`] until not busy.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Validate;
impl Validate {
    fn bytes(&self) -> Vec<u8> {
        vec![0]
    }
}
write_command!(Validate, 0x1A1A, "0x1A1A validate");

/// Parallel-port bit depth of 0x1A00 bits 5:3 (`DLPC350_SetInputSource`'s `portWidth`).
pub const PORT_WIDTH_24: u8 = 1;

/// Input source selection (0x1A00, `DLPC350_SetInputSource`): byte = source | port width << 3.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct InputSourceSelect {
    /// 0 parallel interface, 1 internal test pattern, 2 flash, 3 FPD-link.
    pub source: u8,
    /// Parallel interface bit depth: 0 30, 1 24, 2 20, 3 16, 4 10, 5 8 bits.
    pub port_width: u8,
}

impl InputSourceSelect {
    /// The 24-bit parallel port video-pattern mode reads (byte 0x08).
    pub const PARALLEL_24: Self = Self {
        source: 0,
        port_width: PORT_WIDTH_24,
    };

    fn bytes(&self) -> Vec<u8> {
        vec![(self.source & 0x07) | (self.port_width & 0x07) << 3]
    }
}
write_command!(InputSourceSelect, 0x1A00, "0x1A00 input source selection");

/// Pixel format (0x1A02, `DLPC350_SetPixelFormat`): 0 RGB 4:4:4, 1 YCrCb 4:4:4, 2 YCrCb 4:2:2.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct PixelFormat(pub u8);
impl PixelFormat {
    /// RGB 4:4:4: every colour bit reaches its bit plane untouched.
    pub const RGB444: Self = Self(0);

    fn bytes(&self) -> Vec<u8> {
        vec![self.0]
    }
}
write_command!(PixelFormat, 0x1A02, "0x1A02 pixel format");

/// Port 1 clock (0x1A03, `DLPC350_SetPortClock`): 0 clock A, 1 clock B, 2 clock C.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct PortClock(pub u8);
impl PortClock {
    /// Check the clock's range.
    pub fn validate(&self) -> Result<(), DlpcError> {
        if self.0 > 2 {
            return Err(DlpcError::invalid(
                "port_clock",
                self.0,
                "0..=2 (clock A, B, C)",
            ));
        }
        Ok(())
    }

    fn bytes(&self) -> Vec<u8> {
        vec![self.0]
    }
}
write_command!(PortClock, 0x1A03, "0x1A03 port clock");

/// Data channel swap (0x1A37, `DLPC350_SetDataChannelSwap`): byte = port << 7 | swap. The
/// controller reads sub-channel A as green, B as red, C as blue; swap 0 keeps ABC, 1 CAB, 2
/// BCA, 3 ACB, 4 BAC, 5 CBA.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct DataChannelSwap {
    /// 0 port 1 (parallel), 1 port 2 (FPD-link).
    pub port: u8,
    /// Sub-channel mapping, 0..=5.
    pub swap: u8,
}

impl DataChannelSwap {
    /// Check every field's range.
    pub fn validate(&self) -> Result<(), DlpcError> {
        if self.port > 1 {
            return Err(DlpcError::invalid("channel_swap.port", self.port, "0..=1"));
        }
        if self.swap > 5 {
            return Err(DlpcError::invalid("channel_swap.swap", self.swap, "0..=5"));
        }
        Ok(())
    }

    fn bytes(&self) -> Vec<u8> {
        vec![(self.port & 1) << 7 | (self.swap & 0x07)]
    }
}
write_command!(DataChannelSwap, 0x1A37, "0x1A37 data channel swap");

/// Video signal status bits 1:0 (`SOURCE_LOCK_MASK` of TI's dlpc350_api.cpp).
pub const SOURCE_LOCK_MASK: u8 = 0x03;
/// Video signal status bits 1:0 of a locked source (`SOURCE_LOCKED`).
pub const SOURCE_LOCKED: u8 = 0x02;

/// Video signal status (0x071C read, 28 bytes; `DLPC350_GetVideoSignalStatus`).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct VideoSignalStatus;

/// What 0x071C reports: the lock bits and the active resolution of the incoming signal.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct VideoSignal {
    /// Byte 0 bits 1:0 ([`SOURCE_LOCKED`] when locked).
    pub status: u8,
    /// Bytes 2:1, horizontal resolution.
    pub h_res: u16,
    /// Bytes 4:3, vertical resolution.
    pub v_res: u16,
}

impl VideoSignal {
    /// The source is locked (`DLPC350_isSourceLocked`).
    pub fn locked(&self) -> bool {
        self.status & SOURCE_LOCK_MASK == SOURCE_LOCKED
    }
}

impl crate::protocol::Request for VideoSignalStatus {
    type Response = VideoSignal;
    fn command(&self) -> u16 {
        0x071C
    }
    fn name(&self) -> &'static str {
        "0x071C video signal status"
    }
    fn is_read(&self) -> bool {
        true
    }
    fn payload(&self) -> Vec<u8> {
        Vec::new()
    }
    fn parse_response(&self, data: &[u8]) -> Result<VideoSignal, crate::error::ProtocolError> {
        crate::protocol::need(data, 28, "28 video signal status bytes")?;
        Ok(VideoSignal {
            status: data[0] & SOURCE_LOCK_MASK,
            h_res: u16::from_le_bytes([data[1], data[2]]),
            v_res: u16::from_le_bytes([data[3], data[4]]),
        })
    }
}

/// Pattern LUT entries from the mailbox address on, in one message (0x1A34 with the pattern
/// mailbox open, 3 bytes each: what `DLPC350_SendPatLut` sends).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct MailboxEntries(pub Vec<PatternEntry>);
impl MailboxEntries {
    fn bytes(&self) -> Vec<u8> {
        self.0.iter().flat_map(|e| e.to_bytes()).collect()
    }
}
write_command!(MailboxEntries, 0x1A34, "0x1A34 mailbox data (pattern LUT)");

#[cfg(test)]
mod tests {
    use super::*;
    use crate::protocol::Request;

    fn first(req: &impl Request) -> [u8; 64] {
        req.to_bytes(1, true).unwrap()[0]
    }

    #[test]
    fn packets_match_the_guide_layouts() {
        let r = first(&ExposureFramePeriod {
            exposure_us: 0x0001_86A0,
            frame_period_us: 0x0001_8780,
        });
        assert_eq!(
            &r[..14],
            &[0x40, 1, 10, 0, 0x29, 0x1A, 0xA0, 0x86, 1, 0, 0x80, 0x87, 1, 0]
        );
        let r = first(&PatternConfig {
            lut_entries: 3,
            repeat: false,
            patterns_to_show: 3,
            image_entries: 1,
        });
        assert_eq!(&r[..10], &[0x40, 1, 6, 0, 0x31, 0x1A, 2, 0, 2, 0]);
        assert_eq!(
            &first(&OpenMailbox(Mailbox::Pattern))[..7],
            &[0x40, 1, 3, 0, 0x33, 0x1A, 2]
        );
        assert_eq!(
            &first(&MailboxAddress(5))[..7],
            &[0x40, 1, 3, 0, 0x32, 0x1A, 5]
        );
        assert_eq!(&first(&Validate)[..7], &[0x40, 1, 3, 0, 0x1A, 0x1A, 0]);
        assert_eq!(&first(&ValidationStatus)[..6], &[0xC0, 1, 2, 0, 0x1A, 0x1A]);
        assert_eq!(
            &first(&SetPatternMode(true))[..7],
            &[0x40, 1, 3, 0, 0x1B, 0x1A, 1]
        );
        assert_eq!(
            &first(&PatternInputSource(3))[..7],
            &[0x40, 1, 3, 0, 0x22, 0x1A, 3]
        );
        assert_eq!(&first(&MainStatus)[..6], &[0xC0, 1, 2, 0, 0x0C, 0x1A]);
    }

    #[test]
    fn pattern_entry_bits() {
        // Pycrafter4500's example: external positive trigger, bit plane 7, 1-bit, all LEDs.
        let e = PatternEntry {
            trigger: 1,
            pattern_number: 7,
            bit_depth: 1,
            leds: 7,
            invert: false,
            insert_black: true,
            buffer_swap: true,
            trigger_out_previous: false,
        };
        assert_eq!(e.to_bytes(), [0x1D, 0x71, 0x06]);
        assert_eq!(PatternEntry::from_bytes(&e.to_bytes()), e);
        let r = first(&MailboxEntry(e));
        assert_eq!(&r[..9], &[0x40, 1, 5, 0, 0x34, 0x1A, 0x1D, 0x71, 0x06]);
        assert!(PatternEntry {
            pattern_number: 64,
            ..e
        }
        .validate()
        .is_err());
        assert!(PatternEntry { bit_depth: 0, ..e }.validate().is_err());
    }

    #[test]
    fn image_index_lut_goes_through_mailbox_1() {
        // TI E2E "problem in setup pattern display LUT using i2c": open mailbox 1 (0x77 01),
        // offset 0 (0x76 00), indices 3 and 4 (0x78 03 04), close (0x77 00) — the I2C
        // sub-addresses of USB 0x1A33, 0x1A32 and 0x1A34 (DLPU010).
        assert_eq!(
            &first(&OpenMailbox(Mailbox::ImageIndex))[..7],
            &[0x40, 1, 3, 0, 0x33, 0x1A, 1]
        );
        assert_eq!(
            &first(&MailboxAddress(0))[..7],
            &[0x40, 1, 3, 0, 0x32, 0x1A, 0]
        );
        assert_eq!(
            &first(&MailboxImageIndices(vec![3, 4]))[..8],
            &[0x40, 1, 4, 0, 0x34, 0x1A, 3, 4]
        );
        assert_eq!(
            &first(&OpenMailbox(Mailbox::Close))[..7],
            &[0x40, 1, 3, 0, 0x33, 0x1A, 0]
        );
        // 0x1A31 byte 3: image-index LUT entries minus one.
        let r = first(&PatternConfig {
            lut_entries: 24,
            repeat: false,
            patterns_to_show: 24,
            image_entries: 2,
        });
        assert_eq!(&r[..10], &[0x40, 1, 6, 0, 0x31, 0x1A, 23, 0, 23, 1]);
    }

    #[test]
    fn timing_rule() {
        assert!(ExposureFramePeriod {
            exposure_us: 1000,
            frame_period_us: 1000
        }
        .validate()
        .is_ok());
        assert!(ExposureFramePeriod {
            exposure_us: 1000,
            frame_period_us: 1230
        }
        .validate()
        .is_ok());
        let e = ExposureFramePeriod {
            exposure_us: 1000,
            frame_period_us: 1100,
        }
        .validate()
        .unwrap_err();
        assert!(e.to_string().contains("frame_period_us"));
        assert!(PatternConfig {
            lut_entries: 0,
            repeat: false,
            patterns_to_show: 1,
            image_entries: 1
        }
        .validate()
        .is_err());
    }
}
