//! DLPC350 (LightCrafter 4500) driver: pattern sequences from flash images through the LUT
//! mailbox, exposure / frame period, validation, start / stop.
//!
//! The DLPC350 cannot take images over USB (patterns come from flash or the video port), so
//! [`Dlpc350`] does not implement [`onepix_core::Modulator`]; it configures sequences of stored
//! bit planes. [`video::Dlpc350Video`] does: in video-pattern mode the patterns arrive as the
//! frames of its video port.

pub mod commands;
pub mod video;

use crate::error::DlpcError;
use crate::protocol::{Request, Session, Target, DEFAULT_TIMEOUT};
use crate::transport::{hid, HidTransport, HidapiTransport};
use commands::*;
use std::time::Duration;

/// How many times `configure` polls a busy validation before giving up.
pub const VALIDATION_POLLS: usize = 50;

/// A pattern sequence from flash.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Dlpc350Sequence {
    /// LUT entries in display order (1..=128). An entry with `buffer_swap` moves on to the next
    /// image of `images`; the first entry shows bit planes of the first.
    pub entries: Vec<PatternEntry>,
    /// Flash image indices the sequence shows, in order (1..=64): the image-index LUT.
    pub images: Vec<u8>,
    /// Exposure, in microseconds.
    pub exposure_us: u32,
    /// Frame period, in microseconds.
    pub frame_period_us: u32,
    /// Repeat forever instead of once.
    pub repeat: bool,
}

/// The DLPC350 driver over any [`HidTransport`].
#[derive(Debug)]
pub struct Dlpc350<T> {
    session: Session<T>,
}

impl Dlpc350<HidapiTransport> {
    /// Open the first attached DLPC350 (0451:6401).
    pub fn open_usb() -> Result<Self, DlpcError> {
        let t = HidapiTransport::open(hid::TI_VID, hid::DLPC350_PID).map_err(|source| {
            DlpcError::Transport {
                command: "open",
                source,
            }
        })?;
        Self::new(t, DEFAULT_TIMEOUT)
    }
}

impl<T: HidTransport> Dlpc350<T> {
    /// Wrap a transport and check the controller answers (reads the main status).
    pub fn new(transport: T, timeout: Duration) -> Result<Self, DlpcError> {
        let mut session = Session::new(transport, Target::Dlpc350, timeout);
        session.send_command(&MainStatus)?;
        Ok(Self { session })
    }

    /// Send any command and wait for its reply.
    pub fn send_command<R: Request>(&mut self, request: &R) -> Result<R::Response, DlpcError> {
        self.session.send_command(request)
    }

    /// The transport underneath.
    pub fn transport(&self) -> &T {
        self.session.transport()
    }

    /// Main status byte (0x1A0C).
    pub fn main_status(&mut self) -> Result<u8, DlpcError> {
        self.session.send_command(&MainStatus)
    }

    /// Stop, switch to pattern mode from flash, set the timing, write the pattern LUT and the
    /// image-index LUT through their mailboxes, and validate (DLPU010's order). Fails with the validation bits if the controller
    /// finds the configuration invalid.
    pub fn configure(&mut self, seq: &Dlpc350Sequence) -> Result<(), DlpcError> {
        let count = seq.entries.len();
        if !(1..=128).contains(&count) {
            return Err(DlpcError::invalid("entries", count, "1..=128"));
        }
        for e in &seq.entries {
            e.validate()?;
        }
        let timing = ExposureFramePeriod {
            exposure_us: seq.exposure_us,
            frame_period_us: seq.frame_period_us,
        };
        timing.validate()?;
        let images = seq.images.len();
        if !(1..=MAX_IMAGE_ENTRIES).contains(&images) {
            return Err(DlpcError::invalid(
                "images",
                images,
                format!("1..={MAX_IMAGE_ENTRIES} flash image indices"),
            ));
        }
        let config = PatternConfig {
            lut_entries: count as u8,
            repeat: seq.repeat,
            patterns_to_show: count as u16,
            image_entries: images as u8,
        };
        config.validate()?;
        self.stop()?;
        self.session.send_command(&SetPatternMode(true))?;
        self.session.send_command(&PatternInputSource(3))?;
        self.session.send_command(&config)?;
        self.session.send_command(&PatternTriggerMode(1))?;
        self.session.send_command(&timing)?;
        self.session.send_command(&OpenMailbox(Mailbox::Pattern))?;
        for (i, e) in seq.entries.iter().enumerate() {
            self.session.send_command(&MailboxAddress(i as u8))?;
            self.session.send_command(&MailboxEntry(*e))?;
        }
        self.session.send_command(&OpenMailbox(Mailbox::Close))?;
        // Without the image-index LUT the mirrors show whichever flash image was selected last.
        self.session
            .send_command(&OpenMailbox(Mailbox::ImageIndex))?;
        self.session.send_command(&MailboxAddress(0))?;
        self.session
            .send_command(&MailboxImageIndices(seq.images.clone()))?;
        self.session.send_command(&OpenMailbox(Mailbox::Close))?;
        self.validate()
    }

    /// Run the controller's validation and wait for its verdict.
    pub fn validate(&mut self) -> Result<(), DlpcError> {
        self.session.send_command(&Validate)?;
        for _ in 0..VALIDATION_POLLS {
            let status = self.session.send_command(&ValidationStatus)?;
            if status & VALIDATION_BUSY != 0 {
                continue;
            }
            if status & VALIDATION_INVALID != 0 {
                return Err(DlpcError::invalid(
                    "validation",
                    format!("{status:#04x}"),
                    "0x00 (bit 0 exposure/frame period, 1 LUT, 2 trigger out 1, 3 post-sector, 4 period gap)",
                ));
            }
            return Ok(());
        }
        Err(DlpcError::invalid(
            "validation",
            "busy",
            format!("done within {VALIDATION_POLLS} polls"),
        ))
    }

    /// Start the sequence (0x1A24 = 2).
    pub fn start(&mut self) -> Result<(), DlpcError> {
        self.session.send_command(&PatternStartStop(2))
    }

    /// Stop the sequence (0x1A24 = 0).
    pub fn stop(&mut self) -> Result<(), DlpcError> {
        self.session.send_command(&PatternStartStop(0))
    }
}
