//! The byte-stream transport the driver is generic over, its error type, frame tracing, and an
//! in-memory pair for tests.
//!
//! The protocol only needs an ordered byte stream (frame boundaries are the 0x00 delimiters), so
//! serial ports, USB bulk endpoint pairs and the test pair all fit one two-method trait, the way
//! probe-rs keeps each probe driver generic over a tiny USB trait.

use std::collections::VecDeque;
use std::sync::{Arc, Condvar, Mutex, MutexGuard};
use std::time::{Duration, Instant};

/// `tracing` target of every frame sent to or received from a DAQ.
pub const TRACE_TARGET: &str = "onepix_hw::daq";

/// What went wrong moving bytes, independent of the transport.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[non_exhaustive]
pub enum TransportError {
    /// The device went away (port closed, unplugged, emulator stopped).
    #[error("{transport}: disconnected: {detail}")]
    Disconnected {
        /// The transport's name.
        transport: String,
        /// What the OS said.
        detail: String,
    },
    /// A write did not complete within the transport's write timeout.
    #[error("{transport}: write timed out after {timeout_ms} ms")]
    WriteTimeout {
        /// The transport's name.
        transport: String,
        /// The write timeout, milliseconds.
        timeout_ms: u64,
    },
    /// No device matched, or it cannot be opened.
    #[error("{transport}: cannot open: {detail}")]
    Open {
        /// The transport's name (path, vid:pid).
        transport: String,
        /// Why.
        detail: String,
    },
    /// Any other I/O failure.
    #[error("{transport}: I/O error: {detail}")]
    Io {
        /// The transport's name.
        transport: String,
        /// What the OS said.
        detail: String,
    },
}

/// An ordered, reliable-in-order (but possibly corrupting) byte stream to a DAQ.
pub trait ByteTransport: Send {
    /// A short name for messages and errors (`serial /dev/ttyACM0`, `usb 1209:0001`).
    fn name(&self) -> &str;

    /// Write every byte of `bytes`.
    fn write_all(&mut self, bytes: &[u8]) -> Result<(), TransportError>;

    /// Read what is available into `buf`, waiting at most `timeout` for the first byte.
    ///
    /// Returns `Ok(0)` when nothing arrived within `timeout`; a closed device is
    /// [`TransportError::Disconnected`], never `Ok(0)`.
    fn read(&mut self, buf: &mut [u8], timeout: Duration) -> Result<usize, TransportError>;
}

impl<T: ByteTransport + ?Sized> ByteTransport for Box<T> {
    fn name(&self) -> &str {
        (**self).name()
    }
    fn write_all(&mut self, bytes: &[u8]) -> Result<(), TransportError> {
        (**self).write_all(bytes)
    }
    fn read(&mut self, buf: &mut [u8], timeout: Duration) -> Result<usize, TransportError> {
        (**self).read(buf, timeout)
    }
}

/// Lowercase hex bytes separated by spaces, as in the DMD drivers' traces.
pub fn hex(bytes: &[u8]) -> String {
    use std::fmt::Write;
    let mut s = String::with_capacity(bytes.len() * 3);
    for (i, b) in bytes.iter().enumerate() {
        if i > 0 {
            s.push(' ');
        }
        let _ = write!(s, "{b:02x}");
    }
    s
}

/// Trace one frame at `trace` under [`TRACE_TARGET`]; `dir` is `tx` or `rx`.
pub(crate) fn trace_frame(dir: &str, frame: &[u8]) {
    // The macro formats its arguments only when the event is enabled, so `hex` costs nothing
    // otherwise; one callsite for both directions keeps their enablement identical.
    tracing::trace!(target: "onepix_hw::daq", "{dir} {}", hex(frame));
}

#[derive(Debug, Default)]
struct Pipe {
    bytes: VecDeque<u8>,
    closed: bool,
}

#[derive(Debug, Default)]
struct PipeShared {
    pipe: Mutex<Pipe>,
    ready: Condvar,
}

impl PipeShared {
    fn lock(&self) -> MutexGuard<'_, Pipe> {
        // A panicking peer thread (a failed test) must not turn into a second panic here.
        self.pipe.lock().unwrap_or_else(|p| p.into_inner())
    }
}

/// One end of an in-memory byte pipe pair: what one end writes, the other reads.
///
/// Dropping or [`close`](MemoryTransport::close)-ing an end makes the other end's reads fail
/// with [`TransportError::Disconnected`] once the bytes already sent are drained.
#[derive(Debug)]
pub struct MemoryTransport {
    name: String,
    rx: Arc<PipeShared>,
    tx: Arc<PipeShared>,
}

/// A connected pair of in-memory transports: (host end, device end).
pub fn memory_pair() -> (MemoryTransport, MemoryTransport) {
    let a = Arc::new(PipeShared::default());
    let b = Arc::new(PipeShared::default());
    (
        MemoryTransport {
            name: "memory host".into(),
            rx: a.clone(),
            tx: b.clone(),
        },
        MemoryTransport {
            name: "memory device".into(),
            rx: b,
            tx: a,
        },
    )
}

impl MemoryTransport {
    /// Close both directions, as unplugging a cable does.
    pub fn close(&self) {
        for side in [&self.rx, &self.tx] {
            side.lock().closed = true;
            side.ready.notify_all();
        }
    }

    /// Bytes written by the peer and not yet read.
    pub fn pending(&self) -> usize {
        self.rx.lock().bytes.len()
    }

    fn disconnected(&self) -> TransportError {
        TransportError::Disconnected {
            transport: self.name.clone(),
            detail: "peer closed the in-memory pipe".into(),
        }
    }
}

impl Drop for MemoryTransport {
    fn drop(&mut self) {
        self.close();
    }
}

impl ByteTransport for MemoryTransport {
    fn name(&self) -> &str {
        &self.name
    }

    fn write_all(&mut self, bytes: &[u8]) -> Result<(), TransportError> {
        let mut pipe = self.tx.lock();
        if pipe.closed {
            return Err(self.disconnected());
        }
        pipe.bytes.extend(bytes);
        drop(pipe);
        self.tx.ready.notify_all();
        Ok(())
    }

    fn read(&mut self, buf: &mut [u8], timeout: Duration) -> Result<usize, TransportError> {
        let deadline = Instant::now() + timeout;
        let mut pipe = self.rx.lock();
        loop {
            if !pipe.bytes.is_empty() {
                let n = buf.len().min(pipe.bytes.len());
                for (dst, src) in buf.iter_mut().zip(pipe.bytes.drain(..n)) {
                    *dst = src;
                }
                return Ok(n);
            }
            if pipe.closed {
                return Err(self.disconnected());
            }
            let now = Instant::now();
            if now >= deadline || buf.is_empty() {
                return Ok(0);
            }
            pipe = self
                .rx
                .ready
                .wait_timeout(pipe, deadline - now)
                .map(|(g, _)| g)
                .unwrap_or_else(|p| p.into_inner().0);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn memory_pair_carries_bytes_both_ways() {
        let (mut host, mut dev) = memory_pair();
        host.write_all(&[1, 2, 3]).unwrap();
        dev.write_all(&[9]).unwrap();
        let mut buf = [0u8; 8];
        assert_eq!(dev.read(&mut buf, Duration::from_millis(10)).unwrap(), 3);
        assert_eq!(&buf[..3], &[1, 2, 3]);
        assert_eq!(host.read(&mut buf, Duration::from_millis(10)).unwrap(), 1);
        assert_eq!(buf[0], 9);
    }

    #[test]
    fn memory_read_times_out_with_zero() {
        let (mut host, _dev) = memory_pair();
        let mut buf = [0u8; 8];
        assert_eq!(host.read(&mut buf, Duration::from_millis(5)).unwrap(), 0);
    }

    #[test]
    fn memory_close_drains_then_disconnects() {
        let (mut host, mut dev) = memory_pair();
        dev.write_all(&[7, 8]).unwrap();
        drop(dev);
        let mut buf = [0u8; 8];
        assert_eq!(host.read(&mut buf, Duration::from_millis(5)).unwrap(), 2);
        let err = host.read(&mut buf, Duration::from_millis(5)).unwrap_err();
        assert!(matches!(err, TransportError::Disconnected { .. }), "{err}");
        let err = host.write_all(&[1]).unwrap_err();
        assert!(matches!(err, TransportError::Disconnected { .. }), "{err}");
    }

    #[test]
    fn hex_is_lowercase_and_spaced() {
        assert_eq!(hex(&[0x00, 0xab, 0x1f]), "00 ab 1f");
        assert_eq!(hex(&[]), "");
    }
}
