//! Typed errors at the hardware boundary.
//!
//! Shaped like embedded-hal's: one error struct whose [`DeviceError::kind`] lets generic code (the
//! engine's retry policy, the daemon's status codes) react without knowing which driver failed,
//! while the context string keeps what a human needs to fix the wiring.

use std::fmt;

/// What went wrong talking to a device, independent of the driver.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
#[non_exhaustive]
pub enum DeviceErrorKind {
    /// The device did not answer within the allowed time.
    Timeout,
    /// The device went away (unplugged, port closed, emulator stopped).
    Disconnected,
    /// The bytes on the wire did not follow the protocol (bad frame, wrong echo, bad checksum).
    Protocol,
    /// The request is outside what the device supports (too many patterns, bad timing, wrong state).
    InvalidConfiguration,
    /// The device itself reported an error (a nack, an error code).
    DeviceReported,
}

impl fmt::Display for DeviceErrorKind {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let s = match self {
            Self::Timeout => "timeout",
            Self::Disconnected => "disconnected",
            Self::Protocol => "protocol error",
            Self::InvalidConfiguration => "invalid configuration",
            Self::DeviceReported => "device-reported error",
        };
        f.write_str(s)
    }
}

/// An error from a [`crate::Modulator`] or [`crate::Detector`], with the operation that failed.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("{device}: {kind} during {operation}: {detail}")]
pub struct DeviceError {
    kind: DeviceErrorKind,
    device: String,
    operation: String,
    detail: String,
    code: Option<u32>,
}

impl DeviceError {
    /// A new error of `kind` raised by `device` while doing `operation`.
    pub fn new(
        kind: DeviceErrorKind,
        device: impl Into<String>,
        operation: impl Into<String>,
        detail: impl Into<String>,
    ) -> Self {
        Self {
            kind,
            device: device.into(),
            operation: operation.into(),
            detail: detail.into(),
            code: None,
        }
    }

    /// Attach the device's own error code (for [`DeviceErrorKind::DeviceReported`]).
    pub fn with_code(mut self, code: u32) -> Self {
        self.code = Some(code);
        self
    }

    /// The driver-independent kind of failure.
    pub fn kind(&self) -> DeviceErrorKind {
        self.kind
    }

    /// The device's own error code, when it reported one.
    pub fn code(&self) -> Option<u32> {
        self.code
    }

    /// The operation that failed (`load`, `start`, `arm`, `read`, …).
    pub fn operation(&self) -> &str {
        &self.operation
    }

    /// The device that failed.
    pub fn device(&self) -> &str {
        &self.device
    }
}
