//! onepix-hw: drivers for the real kit — TI DLPC900 (LightCrafter 6500 / 9000) and DLPC350
//! (LightCrafter 4500) DMD controllers over USB HID.
//!
//! Layers: [`transport`] moves 64-byte HID reports (hidapi, or an emulator implementing
//! [`HidTransport`]); [`protocol`] frames commands (one type per command, see
//! [`protocol::Request`]) and logs every report at `trace` under `onepix_hw::dlpc900` /
//! `onepix_hw::dlpc350`; [`erle`] packs 24 binary patterns per 24-bit image and compresses
//! them; [`dlpc900`] implements [`onepix_core::Modulator`]; [`dlpc350`] drives the LightCrafter
//! 4500's pattern LUT and, like the DLPC900, its video-pattern mode ([`video`]: what the two
//! share). The DAQ driver will live beside them in `daq/`.
#![deny(missing_docs)]

#[macro_use]
mod macros;

pub mod dlpc350;
pub mod dlpc900;
pub mod erle;
pub mod error;
pub mod protocol;
mod timing;
pub mod transport;
pub mod video;

pub use error::{DlpcError, ProtocolError};
pub use transport::{HidTransport, Report, TransportError};
