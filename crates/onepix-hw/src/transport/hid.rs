//! hidapi transport (pure-Rust Linux hidraw backend, no system libraries).

use super::{HidTransport, Report, TransportError, REPORT_LEN};
use std::ffi::CString;
use std::time::Duration;

/// TI's USB vendor id.
pub const TI_VID: u16 = 0x0451;
/// DLPC900 (LightCrafter 6500 / 9000) product id.
pub const DLPC900_PID: u16 = 0xC900;
/// DLPC350 (LightCrafter 4500) product id.
pub const DLPC350_PID: u16 = 0x6401;

/// One attached HID device, as `onepix devices` lists it.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct HidDeviceInfo {
    /// USB vendor id.
    pub vid: u16,
    /// USB product id.
    pub pid: u16,
    /// OS path (`/dev/hidrawN` on Linux), usable with [`HidapiTransport::open_path`].
    pub path: String,
    /// Product string, if the device gave one.
    pub product: Option<String>,
    /// Serial number, if the device gave one.
    pub serial: Option<String>,
    /// Which driver talks to it (`dlpc900`, `dlpc350`), `None` for other devices.
    pub driver: Option<&'static str>,
}

fn io(e: hidapi::HidError) -> TransportError {
    TransportError::Io {
        detail: e.to_string(),
    }
}

/// Attached DLP controllers (TI VID with a DLPC900 or DLPC350 PID).
pub fn list_devices() -> Result<Vec<HidDeviceInfo>, TransportError> {
    let api = hidapi::HidApi::new().map_err(io)?;
    let mut out = Vec::new();
    for d in api.device_list() {
        let driver = match (d.vendor_id(), d.product_id()) {
            (TI_VID, DLPC900_PID) => Some("dlpc900"),
            (TI_VID, DLPC350_PID) => Some("dlpc350"),
            _ => None,
        };
        if driver.is_none() {
            continue;
        }
        out.push(HidDeviceInfo {
            vid: d.vendor_id(),
            pid: d.product_id(),
            path: d.path().to_string_lossy().into_owned(),
            product: d.product_string().map(str::to_string),
            serial: d.serial_number().map(str::to_string),
            driver,
        });
    }
    // Several interfaces of one controller appear once each; keep one line per path.
    out.sort_by(|a, b| a.path.cmp(&b.path));
    out.dedup_by(|a, b| a.path == b.path);
    Ok(out)
}

/// A real HID device through hidapi. Writes prepend report id 0 (65 bytes on the wire).
pub struct HidapiTransport {
    device: hidapi::HidDevice,
}

impl std::fmt::Debug for HidapiTransport {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("HidapiTransport").finish_non_exhaustive()
    }
}

impl HidapiTransport {
    /// Open the first device with `vid`:`pid`.
    pub fn open(vid: u16, pid: u16) -> Result<Self, TransportError> {
        let api = hidapi::HidApi::new().map_err(io)?;
        let device = api.open(vid, pid).map_err(|e| TransportError::Io {
            detail: format!(
                "open {vid:04x}:{pid:04x}: {e} (is the udev rule installed? see docs/hardware.md)"
            ),
        })?;
        Ok(Self { device })
    }

    /// Open the device at an OS path (as listed by [`list_devices`]).
    pub fn open_path(path: &str) -> Result<Self, TransportError> {
        let api = hidapi::HidApi::new().map_err(io)?;
        let c = CString::new(path).map_err(|_| TransportError::Io {
            detail: format!("path {path:?} contains a NUL byte"),
        })?;
        let device = api.open_path(&c).map_err(|e| TransportError::Io {
            detail: format!("open {path}: {e}"),
        })?;
        Ok(Self { device })
    }
}

impl HidTransport for HidapiTransport {
    fn write(&mut self, report: &Report) -> Result<(), TransportError> {
        let mut buf = [0u8; REPORT_LEN + 1];
        buf[1..].copy_from_slice(report);
        let n = self
            .device
            .write(&buf)
            .map_err(|e| TransportError::Disconnected {
                detail: e.to_string(),
            })?;
        if n < REPORT_LEN {
            return Err(TransportError::Io {
                detail: format!("short write: {n} of {} bytes", REPORT_LEN + 1),
            });
        }
        Ok(())
    }

    fn read(&mut self, timeout: Duration) -> Result<Report, TransportError> {
        let mut buf = [0u8; REPORT_LEN + 1];
        let ms = i32::try_from(timeout.as_millis()).unwrap_or(i32::MAX);
        let n =
            self.device
                .read_timeout(&mut buf, ms)
                .map_err(|e| TransportError::Disconnected {
                    detail: e.to_string(),
                })?;
        if n == 0 {
            return Err(TransportError::Timeout {
                timeout_ms: timeout.as_millis() as u64,
            });
        }
        // hidraw returns the report without the id for devices with a single unnumbered report.
        let mut report = [0u8; REPORT_LEN];
        let len = n.min(REPORT_LEN);
        report[..len].copy_from_slice(&buf[..len]);
        Ok(report)
    }
}
