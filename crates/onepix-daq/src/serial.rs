//! Serial transport (CDC-ACM, USB-serial adapters, pseudo-terminals) via `serialport` built
//! without libudev, and the port listing behind `onepix devices`.

use crate::transport::{ByteTransport, TransportError};
use serialport::{ClearBuffer, SerialPort};
use std::io::{ErrorKind, Read, Write};
use std::path::{Path, PathBuf};
use std::time::Duration;

/// Baud rate requested when opening; CDC-ACM ignores it and ptys accept any.
pub const DEFAULT_BAUD: u32 = 115_200;

/// Write timeout of a serial port: a DAQ that takes no bytes this long is gone.
pub const WRITE_TIMEOUT: Duration = Duration::from_secs(2);

/// A DAQ on a serial device opened by path.
pub struct SerialTransport {
    name: String,
    port: Box<dyn SerialPort>,
    read_timeout: Duration,
}

impl std::fmt::Debug for SerialTransport {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("SerialTransport")
            .field("name", &self.name)
            .finish_non_exhaustive()
    }
}

impl SerialTransport {
    /// Open `path` (e.g. `/dev/ttyACM0`, or a pty slave) in raw 8N1 mode at [`DEFAULT_BAUD`].
    pub fn open(path: impl AsRef<Path>) -> Result<Self, TransportError> {
        let path = path.as_ref();
        let name = format!("serial {}", path.display());
        let port = serialport::new(path.to_string_lossy(), DEFAULT_BAUD)
            .timeout(WRITE_TIMEOUT)
            .open()
            .map_err(|e| TransportError::Open {
                transport: name.clone(),
                detail: e.to_string(),
            })?;
        // Stale bytes from before we opened belong to nobody's request.
        let _ = port.clear(ClearBuffer::Input);
        Ok(Self {
            name,
            port,
            read_timeout: WRITE_TIMEOUT,
        })
    }

    fn map_io(&self, e: std::io::Error) -> TransportError {
        let transport = self.name.clone();
        let detail = e.to_string();
        match e.kind() {
            // A pty whose master closed, or an unplugged CDC-ACM device: POLLHUP / EIO / ENXIO.
            ErrorKind::BrokenPipe
            | ErrorKind::UnexpectedEof
            | ErrorKind::NotConnected
            | ErrorKind::ConnectionReset
            | ErrorKind::ConnectionAborted
            | ErrorKind::NotFound => TransportError::Disconnected { transport, detail },
            _ if matches!(e.raw_os_error(), Some(5) | Some(6) | Some(19)) => {
                TransportError::Disconnected { transport, detail }
            }
            // serialport turns EIO from poll into a plain "Input/output error" of kind Other.
            ErrorKind::Other if detail.contains("Input/output") => {
                TransportError::Disconnected { transport, detail }
            }
            _ => TransportError::Io { transport, detail },
        }
    }
}

impl ByteTransport for SerialTransport {
    fn name(&self) -> &str {
        &self.name
    }

    fn write_all(&mut self, bytes: &[u8]) -> Result<(), TransportError> {
        if self.read_timeout != WRITE_TIMEOUT {
            self.port
                .set_timeout(WRITE_TIMEOUT)
                .map_err(|e| self.map_io(e.into()))?;
            self.read_timeout = WRITE_TIMEOUT;
        }
        match self.port.write_all(bytes) {
            Ok(()) => Ok(()),
            Err(e) if e.kind() == ErrorKind::TimedOut => Err(TransportError::WriteTimeout {
                transport: self.name.clone(),
                timeout_ms: WRITE_TIMEOUT.as_millis() as u64,
            }),
            Err(e) => Err(self.map_io(e)),
        }
    }

    fn read(&mut self, buf: &mut [u8], timeout: Duration) -> Result<usize, TransportError> {
        if self.read_timeout != timeout {
            self.port
                .set_timeout(timeout)
                .map_err(|e| self.map_io(e.into()))?;
            self.read_timeout = timeout;
        }
        match self.port.read(buf) {
            Ok(0) if !buf.is_empty() => Err(TransportError::Disconnected {
                transport: self.name.clone(),
                detail: "end of file".into(),
            }),
            Ok(n) => Ok(n),
            Err(e) if e.kind() == ErrorKind::TimedOut || e.kind() == ErrorKind::WouldBlock => Ok(0),
            Err(e) if e.kind() == ErrorKind::Interrupted => Ok(0),
            Err(e) => Err(self.map_io(e)),
        }
    }
}

/// A serial port a DAQ may sit on.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct PortInfo {
    /// Device path, e.g. `/dev/ttyACM0`.
    pub path: PathBuf,
    /// What kind of port the OS says it is (`usb`, `pci`, `unknown`), when known.
    pub kind: String,
}

/// Serial ports that could hold a DAQ (for `onepix devices`): CDC-ACM and USB-serial first.
///
/// Uses `serialport::available_ports` (sysfs scan, no libudev) when `/sys/class/tty` exists,
/// and otherwise, or when it finds nothing, the `/dev/ttyACM*` and `/dev/ttyUSB*` nodes.
pub fn list_ports() -> Vec<PortInfo> {
    let mut ports: Vec<PortInfo> = Vec::new();
    // serialport panics when /sys/class/tty is missing (minimal containers): check first.
    if Path::new("/sys/class/tty").is_dir() {
        if let Ok(found) = serialport::available_ports() {
            for p in found {
                let kind = match p.port_type {
                    serialport::SerialPortType::UsbPort(_) => "usb",
                    serialport::SerialPortType::PciPort => "pci",
                    serialport::SerialPortType::BluetoothPort => "bluetooth",
                    serialport::SerialPortType::Unknown => "unknown",
                };
                ports.push(PortInfo {
                    path: PathBuf::from(p.port_name),
                    kind: kind.into(),
                });
            }
        }
    }
    for candidate in scan_dev(Path::new("/dev")) {
        if !ports.iter().any(|p| p.path == candidate) {
            ports.push(PortInfo {
                path: candidate,
                kind: "unknown".into(),
            });
        }
    }
    ports.sort_by_key(|p| (!is_daq_like(&p.path), p.path.clone()));
    ports
}

fn is_daq_like(path: &Path) -> bool {
    let name = path
        .file_name()
        .map(|n| n.to_string_lossy())
        .unwrap_or_default();
    name.starts_with("ttyACM") || name.starts_with("ttyUSB")
}

/// `ttyACM*` and `ttyUSB*` nodes under `dev`, sorted.
fn scan_dev(dev: &Path) -> Vec<PathBuf> {
    let Ok(entries) = std::fs::read_dir(dev) else {
        return Vec::new();
    };
    let mut out: Vec<PathBuf> = entries
        .filter_map(|e| e.ok())
        .map(|e| e.path())
        .filter(|p| is_daq_like(p))
        .collect();
    out.sort();
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn scan_dev_finds_acm_and_usb_nodes_only() {
        let dir = std::env::temp_dir().join(format!("onepix-daq-scan-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        for n in ["ttyACM1", "ttyUSB0", "ttyS0", "ttyACM0", "null"] {
            std::fs::write(dir.join(n), b"").unwrap();
        }
        let found = scan_dev(&dir);
        let names: Vec<_> = found
            .iter()
            .map(|p| p.file_name().unwrap().to_string_lossy().into_owned())
            .collect();
        assert_eq!(names, ["ttyACM0", "ttyACM1", "ttyUSB0"]);
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn list_ports_does_not_panic() {
        let ports = list_ports();
        // DAQ-like ports sort first.
        let first_other = ports.iter().position(|p| !is_daq_like(&p.path));
        if let Some(i) = first_other {
            assert!(ports[i..].iter().all(|p| !is_daq_like(&p.path)));
        }
    }

    #[test]
    fn opening_a_missing_path_is_an_open_error() {
        let err = SerialTransport::open("/dev/onepix-no-such-tty").unwrap_err();
        assert!(matches!(err, TransportError::Open { .. }), "{err}");
    }
}
