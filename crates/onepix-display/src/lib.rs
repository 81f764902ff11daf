//! onepix-display: patterns over HDMI / DisplayPort.
//!
//! A DLPC900 or DLPC350 in video-pattern mode takes each 24-bit frame of its video input as 24
//! binary patterns, one per bit plane, so a display output replaces the USB upload. This crate
//! renders a batch's patterns into such frames ([`frame`]), shows them through a
//! [`FrameOutput`] whose frame counter stamps every frame with the display refresh it went out
//! at ([`output`]): the in-memory output the emulated controllers read ([`memory`]) and a
//! full-screen X11 window presented through the Present extension ([`window`]), and a connector
//! the process drives itself through DRM/KMS, one page flip a frame ([`kms`]).
//! A gap or a repeat in those stamps is a frame the display path dropped or repeated: the
//! driver reports the patterns from there on as not shown, so the engine measures them again.
#![deny(missing_docs)]

pub mod frame;
pub mod kms;
pub mod memory;
pub mod output;
pub mod window;

pub use frame::{planes_to_xrgb, xrgb_to_planes, Frame, FrameLayout, PLANES_PER_FRAME};
pub use kms::{DrmCard, KmsOutput};
pub use memory::{FrameSink, Glitch, MemoryOutput};
pub use output::{first_misshown, DisplayError, FrameOutput, FrameStamp, OutputInfo};
pub use window::WindowOutput;
