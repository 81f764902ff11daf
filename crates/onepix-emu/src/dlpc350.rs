//! Emulated DLPC350: pattern mode, LUT mailbox, exposure / frame period, validation.

use crate::core::{Fault, Handler, Outcome, Shared};
use onepix_hw::dlpc350::commands::{PatternEntry, MIN_FRAME_GAP_US};
use onepix_hw::protocol::Command;

/// Validation bits the emulator can set (DLPU010 0x1A1A).
pub mod validation {
    /// Exposure or frame period invalid.
    pub const PERIOD: u8 = 0x01;
    /// Pattern LUT invalid (an entry missing or bad).
    pub const LUT: u8 = 0x02;
    /// Frame period shorter than exposure + 230 µs (and not equal).
    pub const GAP: u8 = 0x10;
}

/// The DLPC350 model behind [`EmulatedDlpc350`].
#[derive(Debug, Default)]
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

    /// Input source and trigger mode bytes last written.
    pub fn source_and_trigger(&self) -> (u8, u8) {
        (self.input_source, self.trigger_mode)
    }

    fn validate(&self) -> u8 {
        let mut bits = 0;
        let (e, f) = (self.exposure_us, self.frame_period_us);
        if e == 0 || f < e {
            bits |= validation::PERIOD;
        } else if f != e && f < e + MIN_FRAME_GAP_US {
            bits |= validation::GAP;
        }
        let n = usize::from(self.lut_entries);
        if n == 0
            || (0..n).any(|i| {
                self.lut
                    .get(i)
                    .copied()
                    .flatten()
                    .is_none_or(|p| p.validate().is_err())
            })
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
            (0x1A31, false, [entries, repeat, _, _]) => {
                self.lut_entries = (entries & 0x7F) + 1;
                self.repeat = repeat & 1 == 1;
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
            (0x1A34, false, [a, b, c]) => {
                if self.mailbox != 2 {
                    return nack(5, "pattern entry with the pattern mailbox closed");
                }
                let i = usize::from(self.address);
                if self.lut.len() <= i {
                    self.lut.resize(i + 1, None);
                }
                self.lut[i] = Some(PatternEntry::from_bytes(&[*a, *b, *c]));
                // The mailbox address auto-increments after each entry.
                self.address = self.address.saturating_add(1) & 0x7F;
                ok
            }
            (0x1A24, false, [0]) | (0x1A24, false, [1]) => {
                self.running = false;
                ok
            }
            (0x1A24, false, [2]) => {
                if !self.pattern_mode {
                    return nack(5, "start needs pattern display mode");
                }
                if self.validation != Some(0) {
                    return nack(5, "start needs a successful validation");
                }
                let n = usize::from(self.lut_entries);
                self.shown
                    .extend(self.lut.iter().take(n).flatten().copied());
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

    #[test]
    fn invalid_timing_is_caught_by_the_driver_and_by_validation() {
        let emu = EmulatedDlpc350::dlpc350();
        let mut d = Dlpc350::new(emu.clone(), Duration::from_millis(10)).unwrap();
        let bad = Dlpc350Sequence {
            entries: vec![entry(0)],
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
