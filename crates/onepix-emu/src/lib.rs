//! onepix-emu: the emulated devices — TI DLPC900 / DLPC350 controllers that speak the real USB
//! HID protocol, and the DAQs of onepix-daq ([`daq`]: the pty firmware DAQ, the LabJack T7, the
//! Red Pitaya) — so the real drivers in onepix-hw and onepix-daq run byte for byte in CI.
//!
//! Each emulator implements [`onepix_hw::HidTransport`] from the device side: it reassembles
//! multi-report commands, acks or nacks them as the controller does (error code and text
//! readable with 0x0100 / 0x0101), keeps the mode, LUT and image memory, decodes uploaded ERLE
//! images back to bit planes and, when started, shows exactly those planes in LUT order —
//! recorded, and optionally fed as `Pattern::Mask` batches to a simulated modulator
//! ([`EmulatedDlpc900::with_optics`]). Faults ([`Fault`]) inject nacks, disconnects and stalls.
#![deny(missing_docs)]

pub mod core;
pub mod daq;
pub mod dlpc350;
pub mod dlpc900;
pub mod kit;
pub mod kit_labjack;
pub mod kit_redpitaya;
#[cfg(test)]
mod kit_testing;
pub mod kit_video;
pub mod kit_video_dlpc350;
pub mod link;
pub mod splash;

pub use crate::core::{Fault, Handler, Outcome};

pub use daq::{
    trigger_line, DaqDevice, DaqFaults, EmulatedDaq, EmulatedDaqConfig, EmulatedRedPitaya,
    EmulatedRedPitayaConfig, EmulatedT7, EmulatedT7Config, EmulatorError, EmulatorStats, Pulses,
    RedPitayaFaults, RedPitayaStats, T7Faults, T7Stats, TriggerLight, TriggerLine,
};
pub use dlpc350::EmulatedDlpc350;
pub use dlpc900::{EmulatedDlpc900, OpticsView, Shown};
pub use kit::{EmulatedKit, KitError, KitOptions};
pub use kit_labjack::{EmulatedLabJackKit, LabJackKitOptions};
pub use kit_redpitaya::{EmulatedRedPitayaKit, RedPitayaKitOptions};
pub use kit_video::{EmulatedVideoKit, VideoKitOptions};
pub use kit_video_dlpc350::{Dlpc350VideoKitOptions, EmulatedDlpc350VideoKit};
