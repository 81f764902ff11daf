//! Errors of message encoding/decoding and of the streaming frame decoder.

use crate::cobs::CobsError;
use crate::message::MessageType;

/// Encoding or decoding a message failed.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Error {
    /// The output buffer cannot hold the encoding.
    BufferTooSmall {
        /// Bytes the encoding needs (an upper bound for a whole COBS frame).
        needed: usize,
        /// Bytes the buffer has.
        available: usize,
    },
    /// The payload length does not fit the message type.
    PayloadLength {
        /// Type whose payload was being decoded.
        msg_type: MessageType,
        /// Length the fields call for.
        expected: usize,
        /// Length received.
        actual: usize,
    },
    /// A numeric field lies outside its allowed range.
    FieldOutOfRange {
        /// Name of the field.
        field: &'static str,
        /// Value found.
        value: i64,
        /// Smallest allowed value.
        min: i64,
        /// Largest allowed value.
        max: i64,
    },
    /// A field breaks a rule that is not a plain range.
    InvalidField {
        /// Name of the field.
        field: &'static str,
        /// The rule it breaks.
        rule: &'static str,
    },
    /// The message type byte names no message of this protocol version.
    UnknownMessageType(u8),
}

impl core::fmt::Display for Error {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        match *self {
            Self::BufferTooSmall { needed, available } => {
                write!(f, "output buffer holds {available} bytes; {needed} needed")
            }
            Self::PayloadLength {
                msg_type,
                expected,
                actual,
            } => write!(
                f,
                "payload of {msg_type:?} is {actual} bytes; expected {expected}"
            ),
            Self::FieldOutOfRange {
                field,
                value,
                min,
                max,
            } => write!(f, "field `{field}` is {value}; allowed {min}..={max}"),
            Self::InvalidField { field, rule } => write!(f, "field `{field}` invalid: {rule}"),
            Self::UnknownMessageType(t) => write!(
                f,
                "message type 0x{t:02X} is unknown; allowed 0x01..=0x05 and 0x81..=0x86"
            ),
        }
    }
}

#[cfg(feature = "std")]
impl std::error::Error for Error {}

impl From<CobsError> for Error {
    fn from(e: CobsError) -> Self {
        match e {
            CobsError::BufferTooSmall { needed, available } => {
                Self::BufferTooSmall { needed, available }
            }
            // Encoding only fails for lack of room; decoding errors never reach this conversion.
            CobsError::Truncated { .. } | CobsError::ZeroByte { .. } => Self::InvalidField {
                field: "frame",
                rule: "malformed COBS",
            },
        }
    }
}

pub(crate) fn check_range(
    field: &'static str,
    value: i64,
    min: i64,
    max: i64,
) -> Result<(), Error> {
    if (min..=max).contains(&value) {
        Ok(())
    } else {
        Err(Error::FieldOutOfRange {
            field,
            value,
            min,
            max,
        })
    }
}

/// A received frame was dropped; each variant is counted in [`crate::DecoderStats`].
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum FrameError {
    /// More bytes arrived before a delimiter than the decoder's buffer holds.
    TooLong {
        /// The decoder's buffer size in bytes.
        capacity: usize,
    },
    /// The bytes between two delimiters are not valid COBS.
    Cobs(CobsError),
    /// Decoded frame shorter than a header plus CRC.
    TooShort {
        /// Decoded length in bytes.
        len: usize,
    },
    /// The CRC-32 over header and payload does not match the frame's last four bytes.
    Crc {
        /// CRC carried by the frame.
        received: u32,
        /// CRC computed over the frame.
        computed: u32,
    },
    /// The header's protocol version is not [`crate::PROTOCOL_VERSION`].
    UnsupportedVersion {
        /// Version byte received.
        version: u8,
    },
    /// The header's payload length disagrees with the frame's size.
    LengthMismatch {
        /// Payload length stated in the header.
        header: usize,
        /// Payload bytes actually present.
        actual: usize,
    },
    /// The header's message type is unknown; `tag` lets a device send a Nack.
    UnknownType {
        /// Type byte received.
        msg_type: u8,
        /// Tag of the frame.
        tag: u16,
    },
    /// Frame intact but its payload does not decode (only from `push_message`/`feed_messages`).
    Payload {
        /// Type of the frame.
        msg_type: MessageType,
        /// Tag of the frame.
        tag: u16,
        /// What is wrong with the payload.
        error: Error,
    },
}

impl core::fmt::Display for FrameError {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        match *self {
            Self::TooLong { capacity } => write!(
                f,
                "frame longer than the decoder's {capacity}-byte buffer; dropped to the next 0x00"
            ),
            Self::Cobs(e) => write!(f, "frame dropped: {e}"),
            Self::TooShort { len } => write!(
                f,
                "frame of {len} bytes is shorter than header + CRC (10 bytes)"
            ),
            Self::Crc { received, computed } => write!(
                f,
                "frame CRC 0x{received:08X} does not match computed 0x{computed:08X}"
            ),
            Self::UnsupportedVersion { version } => write!(
                f,
                "protocol version {version} unsupported; allowed {}",
                crate::PROTOCOL_VERSION
            ),
            Self::LengthMismatch { header, actual } => write!(
                f,
                "header payload length {header} but {actual} payload bytes present"
            ),
            Self::UnknownType { msg_type, tag } => {
                write!(f, "frame with tag {tag}: ")?;
                core::fmt::Display::fmt(&Error::UnknownMessageType(msg_type), f)
            }
            Self::Payload {
                msg_type,
                tag,
                error,
            } => write!(f, "{msg_type:?} frame with tag {tag}: {error}"),
        }
    }
}

#[cfg(feature = "std")]
impl std::error::Error for FrameError {}
