//! Driver errors, layered: transport → protocol → controller-reported, mapped to
//! [`onepix_core::DeviceError`] kinds at the `Modulator` boundary.

use crate::transport::TransportError;
use onepix_core::{DeviceError, DeviceErrorKind};

/// Bytes that do not follow the DLPC USB protocol.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum ProtocolError {
    /// A length field outside what the protocol allows.
    #[error("length field {length}: allowed {allowed}")]
    BadLength {
        /// The value found.
        length: usize,
        /// The allowed range.
        allowed: &'static str,
    },
    /// The reply's sequence byte is not the one sent.
    #[error("reply sequence {got:#04x}, expected {expected:#04x}")]
    Sequence {
        /// Sequence byte sent.
        expected: u8,
        /// Sequence byte received.
        got: u8,
    },
    /// A reply payload too short or malformed for its command.
    #[error("reply payload of {len} bytes: expected {expected}")]
    Payload {
        /// Bytes received.
        len: usize,
        /// What the command needs.
        expected: &'static str,
    },
    /// A request payload larger than one command buffer.
    #[error("payload of {len} bytes: allowed at most {max}")]
    TooLong {
        /// Bytes requested.
        len: usize,
        /// Largest payload.
        max: usize,
    },
}

/// An error from a DLPC900 / DLPC350 driver, naming the command that failed.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum DlpcError {
    /// The transport failed while sending or receiving `command`.
    #[error("{command}: {source}")]
    Transport {
        /// Command being exchanged.
        command: &'static str,
        /// The transport failure.
        source: TransportError,
    },
    /// The controller's bytes did not follow the protocol.
    #[error("{command}: {source}")]
    Protocol {
        /// Command being exchanged.
        command: &'static str,
        /// What was wrong.
        source: ProtocolError,
    },
    /// The controller set the error flag (nack); code and text read back with 0x0100 / 0x0101.
    #[error("{command}: controller refused it (error code {}: {text})", code.map_or("unknown".to_string(), |c| c.to_string()))]
    Nack {
        /// Command refused.
        command: &'static str,
        /// Error code read back, when the read-back worked.
        code: Option<u8>,
        /// Error text read back (or the code's meaning).
        text: String,
    },
    /// A value outside what the controller supports, or a call in the wrong state.
    #[error("{field} = {value}: allowed {allowed}")]
    InvalidConfiguration {
        /// The field or state at fault.
        field: &'static str,
        /// Its value.
        value: String,
        /// What is allowed.
        allowed: String,
    },
}

impl DlpcError {
    /// The driver-independent kind.
    pub fn kind(&self) -> DeviceErrorKind {
        match self {
            Self::Transport {
                source: TransportError::Timeout { .. },
                ..
            } => DeviceErrorKind::Timeout,
            Self::Transport { .. } => DeviceErrorKind::Disconnected,
            Self::Protocol { .. } => DeviceErrorKind::Protocol,
            Self::Nack { .. } => DeviceErrorKind::DeviceReported,
            Self::InvalidConfiguration { .. } => DeviceErrorKind::InvalidConfiguration,
        }
    }

    /// As a [`DeviceError`] of `device` during `operation` (the controller's code attached).
    pub fn into_device_error(self, device: &str, operation: &str) -> DeviceError {
        let kind = self.kind();
        let code = match &self {
            Self::Nack { code: Some(c), .. } => Some(u32::from(*c)),
            _ => None,
        };
        let e = DeviceError::new(kind, device, operation, self.to_string());
        match code {
            Some(c) => e.with_code(c),
            None => e,
        }
    }

    pub(crate) fn invalid(
        field: &'static str,
        value: impl ToString,
        allowed: impl Into<String>,
    ) -> Self {
        Self::InvalidConfiguration {
            field,
            value: value.to_string(),
            allowed: allowed.into(),
        }
    }
}

/// Meaning of a DLPC900 error code (DLPU018, "Read Error Code" 0x0100).
pub fn error_code_meaning(code: u8) -> &'static str {
    match code {
        0 => "no error",
        1 => "batch file checksum error",
        2 => "device failure",
        3 => "invalid command number",
        4 => "incompatible controller and DMD",
        5 => "command not allowed in current mode",
        6 => "invalid command parameter",
        7 => "item referred by the parameter is not present",
        8 => "out of resource (RAM or flash)",
        9 => "invalid BMP compression type",
        10 => "pattern bit number out of range",
        11 => "pattern BMP not present in flash",
        12 => "pattern dark time is out of range",
        13 => "signal delay parameter is out of range",
        14 => "pattern exposure time is out of range",
        15 => "pattern number is out of range",
        16 => "invalid pattern definition",
        17 => "pattern image memory address is out of range",
        255 => "internal error",
        _ => "reserved code",
    }
}
