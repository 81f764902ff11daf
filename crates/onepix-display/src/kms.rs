//! The DRM/KMS output: the process owns a connector (`HDMI-A-1`, no desktop on it) and shows
//! each frame by a page flip between two XRGB8888 dumb buffers, the flip's completion event
//! carrying the vblank sequence the frame went out at: that counter is the frame clock.
//!
//! drm-rs (Smithay's `drm` crate) makes the ioctls through rustix with pre-generated bindings:
//! nothing is linked or loaded from the system (no libdrm, no bindgen), and a dumb buffer is
//! mapped without `unsafe` here. The few calls the output makes sit behind [`KmsDevice`], so
//! every decision (which connector, mode and CRTC, how rows are copied, how vblank sequences
//! become refresh counts) is tested against a fake device; [`DrmCard`] is the real one.

use crate::frame::Frame;
use crate::output::{DisplayError, FrameOutput, FrameStamp, OutputInfo};
use drm::control::{self, connector, crtc, dumbbuffer::DumbBuffer, framebuffer, Device as _};
use drm::Device as _;
use std::collections::{HashMap, VecDeque};
use std::fs::{File, OpenOptions};
use std::io;
use std::os::fd::{AsFd, BorrowedFd};
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

/// Where the kernel puts the DRM card nodes.
pub const DRI_DIR: &str = "/dev/dri";

/// Whether a connector has a sink attached, as the kernel last saw it.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum KmsConnection {
    /// A sink is attached (its EDID was read, or the driver says so).
    Connected,
    /// Nothing attached.
    Disconnected,
    /// The driver cannot tell.
    Unknown,
}

/// A display mode a connector offers, as the kernel lists it.
#[derive(Debug, Clone, PartialEq)]
pub struct KmsMode {
    /// Position in the connector's mode list (how the device finds it again).
    pub index: usize,
    /// The mode's name, e.g. `1920x1080`.
    pub name: String,
    /// Active width, pixels.
    pub width: u16,
    /// Active height, lines.
    pub height: u16,
    /// Pixel clock, kHz.
    pub clock_khz: u32,
    /// Pixels per line, blanking included.
    pub htotal: u16,
    /// Lines per frame, blanking included.
    pub vtotal: u16,
    /// The sink's EDID marks it preferred (its native mode).
    pub preferred: bool,
    /// Interlaced or double-scanned: a refresh is not one whole frame, so never chosen.
    pub not_progressive: bool,
}

impl KmsMode {
    /// The exact refresh rate from the timings (the kernel's `vrefresh` is rounded: 59.94 → 60).
    pub fn refresh_hz(&self) -> f64 {
        let total = f64::from(self.htotal) * f64::from(self.vtotal);
        if total == 0.0 {
            return 0.0;
        }
        f64::from(self.clock_khz) * 1000.0 / total
    }
}

/// A connector: the parts of its kernel name, its state, its modes and the CRTCs that can
/// drive it.
#[derive(Debug, Clone, PartialEq)]
pub struct KmsConnector {
    /// The connector's object id.
    pub id: u32,
    /// The interface's short name as the kernel spells it (`HDMI-A`, `DP`, `eDP`, `DVI-D` …).
    pub interface: String,
    /// The interface's instance number (the `1` of `HDMI-A-1`).
    pub interface_id: u32,
    /// Whether a sink is attached.
    pub connection: KmsConnection,
    /// The modes the sink offers, in the kernel's order (preferred first).
    pub modes: Vec<KmsMode>,
    /// Bit `i` set: the CRTC at index `i` of the device's CRTC list can drive this connector
    /// (the union over its encoders).
    pub possible_crtcs: u32,
    /// The CRTC driving it now, if any.
    pub current_crtc: Option<u32>,
}

impl KmsConnector {
    /// The kernel's name for it, as `modetest`, xrandr and `/sys/class/drm` show it: `HDMI-A-1`.
    pub fn name(&self) -> String {
        format!("{}-{}", self.interface, self.interface_id)
    }
}

/// An event read from the device.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum KmsEvent {
    /// A queued page flip completed on `crtc` at vblank `sequence`.
    Flip {
        /// The CRTC that flipped.
        crtc: u32,
        /// The CRTC's vblank counter at the flip.
        sequence: u32,
    },
    /// A queued vblank wait completed.
    Vblank {
        /// The vblank counter then.
        sequence: u32,
        /// The token the wait was queued with.
        token: u64,
    },
    /// Any other event (ignored).
    Other,
}

/// A buffer the device created: where frames are written before a flip shows them.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct KmsBuffer {
    /// The device's index for it.
    pub index: usize,
    /// Bytes from one row to the next (at least 4 × width; drivers pad it).
    pub pitch: usize,
}

/// The DRM calls the output makes: the hardware boundary, faked in the tests.
pub trait KmsDevice: Send {
    /// The device node, for messages (`/dev/dri/card0`).
    fn path(&self) -> &Path;
    /// Become DRM master: only the master may set modes and flip.
    fn acquire_master(&mut self) -> io::Result<()>;
    /// The CRTC ids, in the kernel's order (an id's index is its pipe).
    fn crtcs(&mut self) -> io::Result<Vec<u32>>;
    /// Every connector, the one with id `probe` (if any) re-read from its sink: a probe reads
    /// the EDID, slow and maybe flickering, so only the output's own, once at open.
    fn connectors(&mut self, probe: Option<u32>) -> io::Result<Vec<KmsConnector>>;
    /// A connector's state as the kernel last saw it (no probe: cheap enough for every frame).
    fn connection(&mut self, connector: u32) -> io::Result<KmsConnection>;
    /// A `width`×`height` XRGB8888 buffer with its framebuffer.
    fn create_buffer(&mut self, width: u32, height: u32) -> io::Result<KmsBuffer>;
    /// Let `write` fill buffer `index`'s memory (`pitch` × rows bytes).
    fn write_buffer(&mut self, index: usize, write: &mut dyn FnMut(&mut [u8])) -> io::Result<()>;
    /// Set the mode: `crtc` shows buffer `buffer` on `connector` in `mode`.
    fn set_crtc(
        &mut self,
        crtc: u32,
        buffer: usize,
        connector: u32,
        mode: &KmsMode,
    ) -> io::Result<()>;
    /// Queue a flip of `crtc` to buffer `buffer` at the next vblank, with a completion event.
    fn page_flip(&mut self, crtc: u32, buffer: usize) -> io::Result<()>;
    /// Queue an event for vblank `sequence` of pipe `pipe` (at once if it has passed).
    fn queue_vblank(&mut self, pipe: u32, sequence: u32, token: u64) -> io::Result<()>;
    /// The next event, waiting at most `timeout`; `None` if none came.
    fn next_event(&mut self, timeout: Duration) -> io::Result<Option<KmsEvent>>;
}

/// The refresh count from a CRTC's 32-bit vblank sequence: counted from the sequence at open,
/// unwrapped across the counter's wrap.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct VblankClock {
    last: u32,
    refresh: u64,
}

impl VblankClock {
    /// A clock at refresh 0 at vblank `sequence`.
    pub fn new(sequence: u32) -> Self {
        Self {
            last: sequence,
            refresh: 0,
        }
    }

    /// The refresh count of vblank `sequence`: later sequences advance the clock (a gap of
    /// more than one is refreshes nobody presented at, a repeat of the last frame); the same
    /// sequence again keeps the count (two frames in one vblank: the first never shown); an
    /// earlier one, which a flip never reports, counts back without moving the clock.
    pub fn advance(&mut self, sequence: u32) -> u64 {
        // The signed difference: a 32-bit counter at 240 Hz wraps after 207 days.
        let d = sequence.wrapping_sub(self.last) as i32;
        if d >= 0 {
            self.refresh += d as u64;
            self.last = sequence;
            self.refresh
        } else {
            self.refresh.saturating_sub(u64::from(d.unsigned_abs()))
        }
    }

    /// The refresh count now.
    pub fn refresh(&self) -> u64 {
        self.refresh
    }

    /// The last vblank sequence seen.
    pub fn sequence(&self) -> u32 {
        self.last
    }
}

/// Copy `frame` into a mapped XRGB8888 buffer whose rows are `pitch` bytes apart, each pixel
/// little-endian (DRM's XRGB8888 is B, G, R, X in memory); the padding past each row is left
/// alone. `false` if the buffer is too small for the frame.
pub fn copy_frame(frame: &Frame, dst: &mut [u8], pitch: usize) -> bool {
    let (w, h) = (frame.width(), frame.height());
    let row_bytes = w * 4;
    if h == 0 || w == 0 {
        return true;
    }
    if pitch < row_bytes || dst.len() < pitch * (h - 1) + row_bytes {
        return false;
    }
    for (y, row) in dst.chunks_mut(pitch).take(h).enumerate() {
        for (out, &p) in row[..row_bytes].chunks_exact_mut(4).zip(frame.row(y)) {
            out.copy_from_slice(&p.to_le_bytes());
        }
    }
    true
}

/// The mode to drive: the preferred one (the first listed when none is marked), or with
/// `refresh_hz` the progressive mode of the preferred size nearest that refresh, within 0.5 Hz.
pub fn choose_mode(
    output: &str,
    modes: &[KmsMode],
    refresh_hz: Option<f64>,
) -> Result<KmsMode, String> {
    let usable: Vec<&KmsMode> = modes
        .iter()
        .filter(|m| !m.not_progressive && m.width > 0 && m.height > 0 && m.refresh_hz() > 0.0)
        .collect();
    let Some(&preferred) = usable
        .iter()
        .find(|m| m.preferred)
        .or_else(|| usable.first())
    else {
        return Err(format!(
            "{output} offers no progressive mode ({} listed): is the receiver on and its EDID readable?",
            modes.len()
        ));
    };
    let Some(want) = refresh_hz else {
        return Ok(preferred.clone());
    };
    let same_size = usable
        .iter()
        .filter(|m| (m.width, m.height) == (preferred.width, preferred.height));
    let nearest = same_size.clone().min_by(|a, b| {
        (a.refresh_hz() - want)
            .abs()
            .total_cmp(&(b.refresh_hz() - want).abs())
    });
    match nearest {
        Some(m) if (m.refresh_hz() - want).abs() <= 0.5 => Ok((*m).clone()),
        _ => Err(format!(
            "{output} has no {}×{} mode at {want} Hz: it offers {}",
            preferred.width,
            preferred.height,
            same_size
                .map(|m| format!("{:.3} Hz", m.refresh_hz()))
                .collect::<Vec<_>>()
                .join(", ")
        )),
    }
}

/// The CRTC to drive `conn` with, and its pipe (index): the one driving it already, else the
/// first its encoders can drive that drives no other connector.
pub fn choose_crtc(
    conn: &KmsConnector,
    all: &[KmsConnector],
    crtcs: &[u32],
) -> Result<(u32, u32), String> {
    let possible = |i: usize| i < 32 && conn.possible_crtcs & (1 << i) != 0;
    if let Some(cur) = conn.current_crtc {
        if let Some(i) = crtcs.iter().position(|&c| c == cur) {
            if possible(i) {
                return Ok((cur, i as u32));
            }
        }
    }
    let busy: Vec<u32> = all
        .iter()
        .filter(|c| c.id != conn.id)
        .filter_map(|c| c.current_crtc)
        .collect();
    crtcs
        .iter()
        .enumerate()
        .find(|&(i, c)| possible(i) && !busy.contains(c))
        .map(|(i, &c)| (c, i as u32))
        .ok_or_else(|| {
            format!(
                "no free CRTC can drive {}: its encoders reach CRTCs {:#b} of {}, all driving other connectors",
                conn.name(),
                conn.possible_crtcs,
                crtcs.len()
            )
        })
}

/// Split a configured output name: `card1-HDMI-A-1` (the `/sys/class/drm` form) pins the
/// card; `HDMI-A-1` leaves it to the search.
pub fn split_output_name(output: &str) -> (Option<PathBuf>, &str) {
    if let Some(rest) = output.strip_prefix("card") {
        if let Some((n, name)) = rest.split_once('-') {
            if !n.is_empty() && n.bytes().all(|b| b.is_ascii_digit()) && !name.is_empty() {
                return (Some(Path::new(DRI_DIR).join(format!("card{n}"))), name);
            }
        }
    }
    (None, output)
}

fn same_name(conn: &KmsConnector, output: &str) -> bool {
    // Kernel names are unique regardless of case; a lab user may type `hdmi-a-1`.
    conn.name().eq_ignore_ascii_case(output)
}

fn lost(output: &str, detail: impl Into<String>) -> DisplayError {
    DisplayError::Disconnected {
        output: output.to_string(),
        detail: detail.into(),
    }
}

fn errno_is(e: &io::Error, errno: rustix::io::Errno) -> bool {
    e.raw_os_error() == Some(errno.raw_os_error())
}

/// What an ioctl failure during output means for the lab user.
fn io_hint(e: &io::Error) -> &'static str {
    use rustix::io::Errno;
    if errno_is(e, Errno::NODEV) {
        " (the device is gone: GPU unplugged or reset)"
    } else if errno_is(e, Errno::ACCESS) || errno_is(e, Errno::PERM) {
        " (DRM master lost: a VT switch or another process took the output)"
    } else {
        ""
    }
}

/// The first of `cards` (in order) with a connector named `output`: each is opened with
/// `open` and its connectors listed; the error names the connector and what each card has.
pub fn find_card<D: KmsDevice>(
    output: &str,
    cards: &[PathBuf],
    mut open: impl FnMut(&Path) -> io::Result<D>,
) -> Result<D, DisplayError> {
    if cards.is_empty() {
        return Err(lost(
            output,
            format!("no DRM device: {DRI_DIR} has no card* node (no GPU with a KMS driver here)"),
        ));
    }
    let mut seen = Vec::new();
    for path in cards {
        match open(path) {
            Ok(mut dev) => match dev.connectors(None) {
                Ok(conns) => {
                    if conns.iter().any(|c| same_name(c, output)) {
                        return Ok(dev);
                    }
                    let names: Vec<String> = conns.iter().map(KmsConnector::name).collect();
                    seen.push(format!(
                        "{} has {}",
                        path.display(),
                        if names.is_empty() {
                            "no connector".to_string()
                        } else {
                            names.join(", ")
                        }
                    ));
                }
                Err(e) => seen.push(format!("{}: {e}", path.display())),
            },
            Err(e) => seen.push(format!(
                "{}: cannot open: {e}{}",
                path.display(),
                open_hint(&e)
            )),
        }
    }
    Err(lost(
        output,
        format!("no DRM card has this connector: {}", seen.join("; ")),
    ))
}

fn open_hint(e: &io::Error) -> &'static str {
    match e.kind() {
        io::ErrorKind::PermissionDenied => " (run as root, or add the user to the video group)",
        _ => "",
    }
}

/// The card nodes under `dir` (`card0`, `card1` …), in number order.
pub fn card_nodes(dir: &Path) -> Vec<PathBuf> {
    let mut cards: Vec<(u32, PathBuf)> = std::fs::read_dir(dir)
        .into_iter()
        .flatten()
        .flatten()
        .filter_map(|e| {
            let name = e.file_name();
            let n = name.to_str()?.strip_prefix("card")?.parse::<u32>().ok()?;
            Some((n, e.path()))
        })
        .collect();
    cards.sort();
    cards.into_iter().map(|(_, p)| p).collect()
}

/// A connector driven through DRM/KMS, one frame per vblank by page flips between two dumb
/// buffers.
pub struct KmsOutput<D: KmsDevice = DrmCard> {
    device: D,
    info: OutputInfo,
    connector: u32,
    crtc: u32,
    pipe: u32,
    buffers: [KmsBuffer; 2],
    /// Which of `buffers` is on the screen.
    front: usize,
    presented: u64,
    clock: VblankClock,
    token: u64,
    /// How long a flip or vblank may take before the output counts as gone.
    timeout: Duration,
}

impl<D: KmsDevice> std::fmt::Debug for KmsOutput<D> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("KmsOutput")
            .field("device", &self.device.path())
            .field("info", &self.info)
            .field("crtc", &self.crtc)
            .field("presented", &self.presented)
            .field("clock", &self.clock)
            .finish_non_exhaustive()
    }
}

impl KmsOutput<DrmCard> {
    /// Drive connector `output` (`HDMI-A-1`, or `card1-HDMI-A-1` to pin the card) on `device`
    /// (default: the first `/dev/dri/card*` that has it), in its preferred mode or the one
    /// nearest `refresh_hz`.
    pub fn open(
        output: &str,
        device: Option<&Path>,
        refresh_hz: Option<f64>,
    ) -> Result<Self, DisplayError> {
        let (pinned, name) = split_output_name(output);
        let card = match device.map(Path::to_path_buf).or(pinned) {
            Some(path) => DrmCard::open(&path).map_err(|e| {
                lost(
                    output,
                    format!("cannot open {}: {e}{}", path.display(), open_hint(&e)),
                )
            })?,
            None => find_card(name, &card_nodes(Path::new(DRI_DIR)), DrmCard::open)?,
        };
        KmsOutput::with_device(card, name, refresh_hz)
    }
}

impl<D: KmsDevice> KmsOutput<D> {
    /// Drive connector `output` of an opened `device`: become master, check the connector,
    /// choose mode and CRTC, set the mode on a black buffer and flip once to a second one, the
    /// flip's vblank being refresh 0.
    pub fn with_device(
        mut device: D,
        output: &str,
        refresh_hz: Option<f64>,
    ) -> Result<Self, DisplayError> {
        let path = device.path().display().to_string();
        device.acquire_master().map_err(|e| {
            use rustix::io::Errno;
            let why = if errno_is(&e, Errno::BUSY) {
                "another process (a desktop's compositor or X server) is DRM master"
            } else if errno_is(&e, Errno::INVAL) {
                // What kernels before 4.x said for a master held elsewhere; now also a node
                // without mode setting.
                "cannot become DRM master (another process holds it, or not a primary node)"
            } else if errno_is(&e, Errno::ACCESS) || errno_is(&e, Errno::PERM) {
                "not allowed to become DRM master (run as root, or be the first to open the card)"
            } else {
                "cannot become DRM master"
            };
            lost(
                output,
                format!(
                    "{why} of {path} ({e}): switch to a text VT (Ctrl+Alt+F3) or stop the display \
                     manager (systemctl stop display-manager), or use display = \":0\" for a \
                     window on the desktop instead"
                ),
            )
        })?;
        let io = |what: &str, e: io::Error| {
            lost(output, format!("{what} on {path}: {e}{}", io_hint(&e)))
        };
        let crtcs = device.crtcs().map_err(|e| io("listing CRTCs", e))?;
        let listed = device
            .connectors(None)
            .map_err(|e| io("listing connectors", e))?;
        // Fresh modes and state for this connector only (as master the probe reads its EDID).
        let conns = match listed.iter().find(|c| same_name(c, output)) {
            Some(c) => device
                .connectors(Some(c.id))
                .map_err(|e| io("probing the connector", e))?,
            None => listed,
        };
        let Some(conn) = conns.iter().find(|c| same_name(c, output)) else {
            let names: Vec<String> = conns.iter().map(KmsConnector::name).collect();
            return Err(lost(
                output,
                format!("{path} has no such connector: it has {}", names.join(", ")),
            ));
        };
        let name = conn.name();
        if conn.connection != KmsConnection::Connected {
            return Err(lost(
                &name,
                format!(
                    "not connected ({:?}) on {path}: cable in, receiver powered?",
                    conn.connection
                ),
            ));
        }
        let mode = choose_mode(&name, &conn.modes, refresh_hz).map_err(|d| lost(&name, d))?;
        let (crtc, pipe) = choose_crtc(conn, &conns, &crtcs).map_err(|d| lost(&name, d))?;
        let connector = conn.id;
        let (w, h) = (u32::from(mode.width), u32::from(mode.height));
        let io =
            |what: &str, e: io::Error| lost(&name, format!("{what} on {path}: {e}{}", io_hint(&e)));
        let a = device
            .create_buffer(w, h)
            .map_err(|e| io("creating a dumb buffer", e))?;
        let b = device
            .create_buffer(w, h)
            .map_err(|e| io("creating a dumb buffer", e))?;
        let black = Frame::black(usize::from(mode.width), usize::from(mode.height));
        for buf in [a, b] {
            let mut fits = true;
            device
                .write_buffer(buf.index, &mut |mem| {
                    fits = copy_frame(&black, mem, buf.pitch)
                })
                .map_err(|e| io("mapping a dumb buffer", e))?;
            if !fits {
                return Err(lost(&name, "the dumb buffer is smaller than the mode"));
            }
        }
        device
            .set_crtc(crtc, a.index, connector, &mode)
            .map_err(|e| io(&format!("setting mode {}", mode.name), e))?;
        let refresh = mode.refresh_hz();
        let mut out = Self {
            device,
            info: OutputInfo {
                name,
                width: usize::from(mode.width),
                height: usize::from(mode.height),
                refresh_hz: refresh,
            },
            connector,
            crtc,
            pipe,
            buffers: [a, b],
            front: 0,
            presented: 0,
            clock: VblankClock::new(0),
            token: 0,
            // Ten refreshes, and at least a second: the first flip after a modeset may wait
            // for the link to train.
            timeout: Duration::from_secs_f64((10.0 / refresh).max(1.0)),
        };
        // One flip before any frame: it proves flips and their events work on this driver
        // and starts the clock at a vblank the output is known to be scanning out.
        out.device
            .page_flip(out.crtc, out.buffers[1].index)
            .map_err(|e| out.io("queueing the first page flip", e))?;
        let seq = out.wait_flip()?;
        out.clock = VblankClock::new(seq);
        out.front = 1;
        Ok(out)
    }

    /// The device behind the output.
    pub fn device(&self) -> &D {
        &self.device
    }

    /// The vblank clock: the refresh count and the last sequence.
    pub fn clock(&self) -> VblankClock {
        self.clock
    }

    fn io(&self, what: &str, e: io::Error) -> DisplayError {
        lost(
            &self.info.name,
            format!(
                "{what} on {}: {e}{}",
                self.device.path().display(),
                io_hint(&e)
            ),
        )
    }

    /// Read events until `wanted` picks one, or `timeout`.
    fn wait_for(
        &mut self,
        what: &str,
        timeout: Duration,
        wanted: impl Fn(&KmsEvent) -> Option<u32>,
    ) -> Result<u32, DisplayError> {
        let deadline = Instant::now() + timeout;
        loop {
            let left = deadline.saturating_duration_since(Instant::now());
            let event = self
                .device
                .next_event(left)
                .map_err(|e| self.io(&format!("waiting for {what}"), e))?;
            match event {
                Some(e) => {
                    if let Some(seq) = wanted(&e) {
                        return Ok(seq);
                    }
                }
                None => {
                    return Err(lost(
                        &self.info.name,
                        format!(
                            "no {what} within {} ms on {}: vblanks stopped (output off, cable \
                             pulled or the CRTC disabled)",
                            timeout.as_millis(),
                            self.device.path().display()
                        ),
                    ))
                }
            }
        }
    }

    fn wait_flip(&mut self) -> Result<u32, DisplayError> {
        let crtc = self.crtc;
        self.wait_for("page-flip event", self.timeout, |e| match *e {
            KmsEvent::Flip { crtc: c, sequence } if c == crtc => Some(sequence),
            _ => None,
        })
    }

    fn check_connected(&mut self) -> Result<(), DisplayError> {
        let state = self
            .device
            .connection(self.connector)
            .map_err(|e| self.io("reading the connector", e))?;
        if state == KmsConnection::Disconnected {
            return Err(lost(
                &self.info.name,
                format!(
                    "unplugged (connector on {} disconnected)",
                    self.device.path().display()
                ),
            ));
        }
        Ok(())
    }
}

impl<D: KmsDevice> FrameOutput for KmsOutput<D> {
    fn info(&self) -> &OutputInfo {
        &self.info
    }

    fn present(&mut self, frame: &Frame) -> Result<FrameStamp, DisplayError> {
        self.info.check_size(frame)?;
        self.check_connected()?;
        // The back buffer is not scanned out: its flip away completed before the last
        // present returned.
        let back = 1 - self.front;
        let buf = self.buffers[back];
        let mut fits = true;
        self.device
            .write_buffer(buf.index, &mut |mem| {
                fits = copy_frame(frame, mem, buf.pitch)
            })
            .map_err(|e| self.io("mapping the back buffer", e))?;
        if !fits {
            return Err(lost(
                &self.info.name,
                "the dumb buffer is smaller than the frame",
            ));
        }
        self.device
            .page_flip(self.crtc, buf.index)
            .map_err(|e| self.io("queueing a page flip", e))?;
        let seq = self.wait_flip()?;
        self.front = back;
        self.presented += 1;
        Ok(FrameStamp {
            presented: self.presented,
            refresh: self.clock.advance(seq),
        })
    }

    fn hold(&mut self, refreshes: u64) -> Result<u64, DisplayError> {
        let mut left = refreshes;
        while left > 0 {
            // The counter is 32-bit: wait at most 2³⁰ refreshes (about 100 days at 120 Hz) at
            // a time so a target never looks like the past.
            let step = left.min(1 << 30);
            let target = self.clock.sequence().wrapping_add(step as u32);
            // The wait itself, plus the margin a flip gets.
            // (The mode's refresh is positive: `choose_mode` takes no other.)
            let wait_s = (step as f64 / self.info.refresh_hz).min(1e9);
            let timeout = self.timeout + Duration::from_secs_f64(wait_s);
            let seq = self.vblank_event(target, timeout)?;
            self.clock.advance(seq);
            left -= step;
        }
        Ok(self.clock.refresh())
    }

    fn refresh_now(&mut self) -> Result<u64, DisplayError> {
        // A wait for a vblank that has passed (the last one seen) completes at once, carrying
        // the pipe's current sequence.
        let seq = self.vblank_event(self.clock.sequence(), self.timeout)?;
        Ok(self.clock.advance(seq))
    }
}

impl<D: KmsDevice> KmsOutput<D> {
    /// Queue a vblank event for `target` on the output's pipe and wait for it: its sequence.
    fn vblank_event(&mut self, target: u32, timeout: Duration) -> Result<u32, DisplayError> {
        self.token += 1;
        let token = self.token;
        self.device
            .queue_vblank(self.pipe, target, token)
            .map_err(|e| self.io("queueing a vblank wait", e))?;
        self.wait_for("vblank event", timeout, |e| match *e {
            KmsEvent::Vblank { sequence, token: t } if t == token => Some(sequence),
            _ => None,
        })
    }
}

/// A card node opened read-write, for drm-rs's traits.
struct Card(File);

impl AsFd for Card {
    fn as_fd(&self) -> BorrowedFd<'_> {
        self.0.as_fd()
    }
}

impl drm::Device for Card {}
impl control::Device for Card {}

/// A DRM card node (`/dev/dri/card0`): the real [`KmsDevice`], through drm-rs.
pub struct DrmCard {
    card: Card,
    path: PathBuf,
    /// Each connector's modes as last listed: [`KmsMode::index`] points into them.
    modes: HashMap<u32, Vec<control::Mode>>,
    buffers: Vec<(DumbBuffer, framebuffer::Handle)>,
    events: VecDeque<KmsEvent>,
}

impl std::fmt::Debug for DrmCard {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("DrmCard")
            .field("path", &self.path)
            .field("buffers", &self.buffers.len())
            .finish_non_exhaustive()
    }
}

fn handle<T: From<control::RawResourceHandle>>(id: u32, what: &str) -> io::Result<T> {
    control::from_u32(id)
        .ok_or_else(|| io::Error::new(io::ErrorKind::InvalidInput, format!("{what} id {id}")))
}

fn kms_mode(index: usize, m: &control::Mode) -> KmsMode {
    let (width, height) = m.size();
    KmsMode {
        index,
        name: m.name().to_string_lossy().into_owned(),
        width,
        height,
        clock_khz: m.clock(),
        htotal: m.hsync().2,
        vtotal: m.vsync().2,
        preferred: m.mode_type().contains(control::ModeTypeFlags::PREFERRED),
        not_progressive: m
            .flags()
            .intersects(control::ModeFlags::INTERLACE | control::ModeFlags::DBLSCAN),
    }
}

fn kms_connection(s: connector::State) -> KmsConnection {
    match s {
        connector::State::Connected => KmsConnection::Connected,
        connector::State::Disconnected => KmsConnection::Disconnected,
        connector::State::Unknown => KmsConnection::Unknown,
    }
}

impl DrmCard {
    /// Open a card node read-write.
    pub fn open(path: &Path) -> io::Result<Self> {
        let file = OpenOptions::new().read(true).write(true).open(path)?;
        Ok(Self {
            card: Card(file),
            path: path.to_path_buf(),
            modes: HashMap::new(),
            buffers: Vec::new(),
            events: VecDeque::new(),
        })
    }

    fn buffer(&self, index: usize) -> io::Result<&(DumbBuffer, framebuffer::Handle)> {
        self.buffers.get(index).ok_or_else(|| {
            io::Error::new(io::ErrorKind::InvalidInput, format!("no buffer {index}"))
        })
    }
}

impl KmsDevice for DrmCard {
    fn path(&self) -> &Path {
        &self.path
    }

    fn acquire_master(&mut self) -> io::Result<()> {
        self.card.acquire_master_lock()
    }

    fn crtcs(&mut self) -> io::Result<Vec<u32>> {
        Ok(self
            .card
            .resource_handles()?
            .crtcs()
            .iter()
            .map(|&c| u32::from(c))
            .collect())
    }

    fn connectors(&mut self, probe: Option<u32>) -> io::Result<Vec<KmsConnector>> {
        let res = self.card.resource_handles()?;
        let crtcs = res.crtcs();
        let mut out = Vec::new();
        for &h in res.connectors() {
            let info = self.card.get_connector(h, probe == Some(u32::from(h)))?;
            let mut possible = 0u32;
            for &e in info.encoders() {
                let enc = self.card.get_encoder(e)?;
                for c in res.filter_crtcs(enc.possible_crtcs()) {
                    if let Some(i) = crtcs.iter().position(|&x| x == c) {
                        possible |= 1 << i;
                    }
                }
            }
            let current_crtc = match info.current_encoder() {
                Some(e) => self.card.get_encoder(e)?.crtc().map(u32::from),
                None => None,
            };
            let modes = info.modes().to_vec();
            out.push(KmsConnector {
                id: u32::from(h),
                interface: info.interface().as_str().to_string(),
                interface_id: info.interface_id(),
                connection: kms_connection(info.state()),
                modes: modes
                    .iter()
                    .enumerate()
                    .map(|(i, m)| kms_mode(i, m))
                    .collect(),
                possible_crtcs: possible,
                current_crtc,
            });
            self.modes.insert(u32::from(h), modes);
        }
        Ok(out)
    }

    fn connection(&mut self, id: u32) -> io::Result<KmsConnection> {
        let h: connector::Handle = handle(id, "connector")?;
        Ok(kms_connection(self.card.get_connector(h, false)?.state()))
    }

    fn create_buffer(&mut self, width: u32, height: u32) -> io::Result<KmsBuffer> {
        let db =
            self.card
                .create_dumb_buffer((width, height), drm::buffer::DrmFourcc::Xrgb8888, 32)?;
        // Depth 24, 32 bits a pixel: the legacy AddFB's XRGB8888.
        let fb = match self.card.add_framebuffer(&db, 24, 32) {
            Ok(fb) => fb,
            Err(e) => {
                // Best effort: the fd's close frees it anyway.
                let _ = self.card.destroy_dumb_buffer(db);
                return Err(e);
            }
        };
        let pitch = drm::buffer::Buffer::pitch(&db) as usize;
        self.buffers.push((db, fb));
        Ok(KmsBuffer {
            index: self.buffers.len() - 1,
            pitch,
        })
    }

    fn write_buffer(&mut self, index: usize, write: &mut dyn FnMut(&mut [u8])) -> io::Result<()> {
        self.buffer(index)?;
        let card = &self.card;
        let (db, _) = &mut self.buffers[index];
        // Mapped for each frame: drm-rs ties a mapping's life to a borrow of its buffer, and a
        // mmap of a dumb buffer costs far less than one refresh.
        let mut map = card.map_dumb_buffer(db)?;
        write(map.as_mut());
        Ok(())
    }

    fn set_crtc(
        &mut self,
        crtc: u32,
        buffer: usize,
        connector: u32,
        mode: &KmsMode,
    ) -> io::Result<()> {
        let fb = self.buffer(buffer)?.1;
        let m = self
            .modes
            .get(&connector)
            .and_then(|ms| ms.get(mode.index))
            .copied()
            .ok_or_else(|| io::Error::new(io::ErrorKind::InvalidInput, "mode not listed"))?;
        let c: crtc::Handle = handle(crtc, "CRTC")?;
        let conn: connector::Handle = handle(connector, "connector")?;
        self.card.set_crtc(c, Some(fb), (0, 0), &[conn], Some(m))
    }

    fn page_flip(&mut self, crtc: u32, buffer: usize) -> io::Result<()> {
        let fb = self.buffer(buffer)?.1;
        let c: crtc::Handle = handle(crtc, "CRTC")?;
        self.card
            .page_flip(c, fb, control::PageFlipFlags::EVENT, None)
    }

    fn queue_vblank(&mut self, pipe: u32, sequence: u32, token: u64) -> io::Result<()> {
        // The pipe goes in the high-CRTC bits (the kernel reads pipe 0 from none set).
        self.card.wait_vblank(
            drm::VblankWaitTarget::Absolute(sequence),
            drm::VblankWaitFlags::EVENT,
            pipe,
            token as usize,
        )?;
        Ok(())
    }

    fn next_event(&mut self, timeout: Duration) -> io::Result<Option<KmsEvent>> {
        use rustix::event::{poll, PollFd, PollFlags, Timespec};
        if let Some(e) = self.events.pop_front() {
            return Ok(Some(e));
        }
        let deadline = Instant::now() + timeout;
        loop {
            let left = deadline.saturating_duration_since(Instant::now());
            let ts = Timespec {
                tv_sec: left.as_secs() as i64,
                tv_nsec: left.subsec_nanos().into(),
            };
            let mut fds = [PollFd::new(&self.card, PollFlags::IN)];
            match poll(&mut fds, Some(&ts)) {
                Ok(0) => return Ok(None),
                Ok(_) => break,
                Err(rustix::io::Errno::INTR) => continue,
                Err(e) => return Err(e.into()),
            }
        }
        for e in self.card.receive_events()? {
            self.events.push_back(match e {
                control::Event::PageFlip(f) => KmsEvent::Flip {
                    crtc: u32::from(f.crtc),
                    sequence: f.frame,
                },
                control::Event::Vblank(v) => KmsEvent::Vblank {
                    sequence: v.frame,
                    token: v.user_data as u64,
                },
                control::Event::Unknown(_) => KmsEvent::Other,
            });
        }
        Ok(Some(self.events.pop_front().unwrap_or(KmsEvent::Other)))
    }
}

impl Drop for DrmCard {
    fn drop(&mut self) {
        // Best effort and in order (framebuffer, then its buffer): closing the fd frees them
        // too, and drops the master so the console takes the output back.
        for (db, fb) in self.buffers.drain(..) {
            let _ = self.card.destroy_framebuffer(fb);
            let _ = self.card.destroy_dumb_buffer(db);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::frame::FrameLayout;
    use crate::output::first_misshown;
    use onepix_core::{Pattern, Placement, Polarity};
    use rustix::io::Errno;
    use std::sync::{Arc, Mutex};

    fn mode(index: usize, w: u16, h: u16, clock_khz: u32, ht: u16, vt: u16, pref: bool) -> KmsMode {
        KmsMode {
            index,
            name: format!("{w}x{h}"),
            width: w,
            height: h,
            clock_khz,
            htotal: ht,
            vtotal: vt,
            preferred: pref,
            not_progressive: false,
        }
    }

    /// What a DLPC900's EDID might offer: 720p first in the list, 1080p60 preferred, 1080p at
    /// 59.94 and 120 Hz, and an interlaced 1080 that must never be chosen.
    fn modes() -> Vec<KmsMode> {
        let mut interlaced = mode(4, 1920, 1080, 74_250, 2200, 1125, false);
        interlaced.not_progressive = true;
        vec![
            mode(0, 1280, 720, 74_250, 1650, 750, false),
            mode(1, 1920, 1080, 148_500, 2200, 1125, true),
            mode(2, 1920, 1080, 148_352, 2200, 1125, false),
            mode(3, 1920, 1080, 297_000, 2200, 1125, false),
            interlaced,
        ]
    }

    fn conn(
        id: u32,
        iface: &str,
        n: u32,
        state: KmsConnection,
        modes: Vec<KmsMode>,
    ) -> KmsConnector {
        KmsConnector {
            id,
            interface: iface.into(),
            interface_id: n,
            connection: state,
            modes,
            possible_crtcs: 0b11,
            current_crtc: None,
        }
    }

    #[derive(Debug, Default)]
    struct State {
        master_error: Option<Errno>,
        flip_error: Option<Errno>,
        crtcs: Vec<u32>,
        conns: Vec<KmsConnector>,
        /// Bytes of row padding the fake driver adds.
        pad: usize,
        buffers: Vec<(KmsBuffer, u32, u32, Vec<u8>)>,
        seq: u32,
        pending: Option<usize>,
        /// Vblanks until each next flip completes (default 1; 2 misses one; 0 lands in the
        /// vblank of the flip before).
        flip_delays: VecDeque<u32>,
        /// (vblank, frame on the screen from then on) at every flip.
        shown: Vec<(u32, Frame)>,
        set_crtc: Vec<(u32, usize, u32, KmsMode)>,
        vblank_pipes: Vec<u32>,
        events: VecDeque<KmsEvent>,
        stalled: bool,
        /// The timeout of every wait for an event.
        timeouts: Vec<Duration>,
        /// The `probe` of every connector listing.
        probes: Vec<Option<u32>>,
    }

    #[derive(Debug, Clone)]
    struct Fake {
        path: PathBuf,
        s: Arc<Mutex<State>>,
    }

    fn err(e: Errno) -> io::Error {
        io::Error::from_raw_os_error(e.raw_os_error())
    }

    impl Fake {
        fn new(path: &str, conns: Vec<KmsConnector>) -> Self {
            Self {
                path: PathBuf::from(path),
                s: Arc::new(Mutex::new(State {
                    crtcs: vec![40, 41],
                    conns,
                    pad: 64,
                    // Near the wrap: the clock must unwrap it.
                    seq: u32::MAX - 2,
                    ..State::default()
                })),
            }
        }

        /// A card with an eDP panel on CRTC 40 and a connected HDMI-A-1 offering `modes()`.
        fn card() -> Self {
            let mut edp = conn(
                30,
                "eDP",
                1,
                KmsConnection::Connected,
                vec![mode(0, 1366, 768, 72_000, 1500, 800, true)],
            );
            edp.current_crtc = Some(40);
            let hdmi = conn(31, "HDMI-A", 1, KmsConnection::Connected, modes());
            let dp = conn(32, "DP", 1, KmsConnection::Disconnected, vec![]);
            Self::new("/dev/dri/card0", vec![edp, hdmi, dp])
        }

        fn state(&self) -> std::sync::MutexGuard<'_, State> {
            self.s.lock().unwrap()
        }
    }

    /// The frame a buffer holds, read back through its pitch.
    fn decode(buf: &KmsBuffer, w: u32, h: u32, mem: &[u8]) -> Frame {
        let mut px = Vec::new();
        for y in 0..h as usize {
            for x in 0..w as usize {
                let o = y * buf.pitch + x * 4;
                px.push(u32::from_le_bytes([
                    mem[o],
                    mem[o + 1],
                    mem[o + 2],
                    mem[o + 3],
                ]));
            }
        }
        Frame::from_pixels(w as usize, h as usize, px).unwrap()
    }

    impl KmsDevice for Fake {
        fn path(&self) -> &Path {
            &self.path
        }

        fn acquire_master(&mut self) -> io::Result<()> {
            match self.state().master_error {
                Some(e) => Err(err(e)),
                None => Ok(()),
            }
        }

        fn crtcs(&mut self) -> io::Result<Vec<u32>> {
            Ok(self.state().crtcs.clone())
        }

        fn connectors(&mut self, probe: Option<u32>) -> io::Result<Vec<KmsConnector>> {
            let mut s = self.state();
            s.probes.push(probe);
            Ok(s.conns.clone())
        }

        fn connection(&mut self, id: u32) -> io::Result<KmsConnection> {
            let s = self.state();
            s.conns
                .iter()
                .find(|c| c.id == id)
                .map(|c| c.connection)
                .ok_or_else(|| err(Errno::NOENT))
        }

        fn create_buffer(&mut self, width: u32, height: u32) -> io::Result<KmsBuffer> {
            let mut s = self.state();
            let pitch = width as usize * 4 + s.pad;
            let buf = KmsBuffer {
                index: s.buffers.len(),
                pitch,
            };
            // Garbage, as a driver's recycled memory may hold: open must blacken it.
            s.buffers
                .push((buf, width, height, vec![0xEE; pitch * height as usize]));
            Ok(buf)
        }

        fn write_buffer(
            &mut self,
            index: usize,
            write: &mut dyn FnMut(&mut [u8]),
        ) -> io::Result<()> {
            let mut s = self.state();
            let b = s.buffers.get_mut(index).ok_or_else(|| err(Errno::INVAL))?;
            write(&mut b.3);
            Ok(())
        }

        fn set_crtc(
            &mut self,
            crtc: u32,
            buffer: usize,
            connector: u32,
            mode: &KmsMode,
        ) -> io::Result<()> {
            self.state()
                .set_crtc
                .push((crtc, buffer, connector, mode.clone()));
            Ok(())
        }

        fn page_flip(&mut self, crtc: u32, buffer: usize) -> io::Result<()> {
            let mut s = self.state();
            if let Some(e) = s.flip_error {
                return Err(err(e));
            }
            if s.pending.is_some() {
                return Err(err(Errno::BUSY));
            }
            // The flip completes at once in the fake: its vblank is `delay` on.
            let delay = s.flip_delays.pop_front().unwrap_or(1);
            s.seq = s.seq.wrapping_add(delay);
            let (b, w, h, mem) = &s.buffers[buffer];
            let frame = decode(b, *w, *h, mem);
            let seq = s.seq;
            s.shown.push((seq, frame));
            s.events.push_back(KmsEvent::Other);
            s.events.push_back(KmsEvent::Flip {
                crtc,
                sequence: seq,
            });
            s.pending = Some(buffer);
            Ok(())
        }

        fn queue_vblank(&mut self, pipe: u32, sequence: u32, token: u64) -> io::Result<()> {
            let mut s = self.state();
            s.vblank_pipes.push(pipe);
            if (sequence.wrapping_sub(s.seq) as i32) > 0 {
                s.seq = sequence;
            }
            let seq = s.seq;
            // A stale wait's event first: the output must skip it by its token.
            s.events.push_back(KmsEvent::Vblank {
                sequence: seq.wrapping_sub(5),
                token: token + 1000,
            });
            s.events.push_back(KmsEvent::Vblank {
                sequence: seq,
                token,
            });
            Ok(())
        }

        fn next_event(&mut self, timeout: Duration) -> io::Result<Option<KmsEvent>> {
            let mut s = self.state();
            s.timeouts.push(timeout);
            if s.stalled {
                return Ok(None);
            }
            let e = s.events.pop_front();
            if matches!(e, Some(KmsEvent::Flip { .. })) {
                s.pending = None;
            }
            Ok(e)
        }
    }

    fn frame_of(w: usize, h: usize, v: u32) -> Frame {
        Frame::from_pixels(
            w,
            h,
            (0..w * h).map(|i| (v + i as u32) & 0xFF_FFFF).collect(),
        )
        .unwrap()
    }

    /// Small modes keep the fake's buffers small.
    fn small_card() -> Fake {
        let fake = Fake::card();
        fake.state().conns[1].modes = vec![mode(0, 8, 4, 3, 10, 5, true)];
        fake
    }

    #[test]
    fn connector_names_are_the_kernels_and_may_pin_the_card() {
        let c = conn(31, "HDMI-A", 1, KmsConnection::Connected, vec![]);
        assert_eq!(c.name(), "HDMI-A-1");
        assert!(same_name(&c, "hdmi-a-1"));
        assert!(!same_name(&c, "HDMI-A-2"));
        assert_eq!(split_output_name("HDMI-A-1"), (None, "HDMI-A-1"));
        assert_eq!(
            split_output_name("card1-HDMI-A-1"),
            (Some(PathBuf::from("/dev/dri/card1")), "HDMI-A-1")
        );
        assert_eq!(split_output_name("cardX-DP-1"), (None, "cardX-DP-1"));
        assert_eq!(split_output_name("card-DP-1"), (None, "card-DP-1"));
    }

    #[test]
    fn the_preferred_mode_or_the_asked_refresh_at_its_size() {
        let m = modes();
        assert!((m[1].refresh_hz() - 60.0).abs() < 1e-12);
        assert!((m[2].refresh_hz() - 59.94).abs() < 1e-3);
        assert_eq!(choose_mode("HDMI-A-1", &m, None).unwrap().index, 1);
        assert_eq!(choose_mode("HDMI-A-1", &m, Some(120.0)).unwrap().index, 3);
        assert_eq!(choose_mode("HDMI-A-1", &m, Some(59.94)).unwrap().index, 2);
        assert_eq!(choose_mode("HDMI-A-1", &m, Some(60.2)).unwrap().index, 1);
        let e = choose_mode("HDMI-A-1", &m, Some(75.0)).unwrap_err();
        assert!(
            e.contains("HDMI-A-1 has no 1920×1080 mode at 75 Hz") && e.contains("120.000 Hz"),
            "{e}"
        );
        // No preferred flag: the first listed; never an interlaced one.
        let unflagged: Vec<KmsMode> = m
            .iter()
            .cloned()
            .map(|mut x| {
                x.preferred = false;
                x
            })
            .collect();
        assert_eq!(choose_mode("HDMI-A-1", &unflagged, None).unwrap().index, 0);
        let e = choose_mode("HDMI-A-1", &m[4..], None).unwrap_err();
        assert!(e.contains("no progressive mode (1 listed)"), "{e}");
        assert!(choose_mode("HDMI-A-1", &[], None).is_err());
    }

    #[test]
    fn the_crtc_driving_it_or_the_first_free_one_it_can_reach() {
        let fake = Fake::card();
        let conns = fake.state().conns.clone();
        let crtcs = [40, 41];
        // CRTC 40 drives the panel: HDMI gets 41, pipe 1.
        assert_eq!(choose_crtc(&conns[1], &conns, &crtcs), Ok((41, 1)));
        let mut driven = conns.clone();
        driven[1].current_crtc = Some(41);
        assert_eq!(choose_crtc(&driven[1], &driven, &crtcs), Ok((41, 1)));
        let mut only_40 = conns.clone();
        only_40[1].possible_crtcs = 0b01;
        let e = choose_crtc(&only_40[1], &only_40, &crtcs).unwrap_err();
        assert!(e.contains("no free CRTC can drive HDMI-A-1"), "{e}");
    }

    #[test]
    fn frames_are_copied_row_by_row_through_the_pitch() {
        let f = Frame::from_pixels(3, 2, vec![0x0011_2233, 1, 2, 3, 4, 0x00AB_CDEF]).unwrap();
        let pitch = 16;
        let mut mem = vec![0x55u8; pitch * 2];
        assert!(copy_frame(&f, &mut mem, pitch));
        assert_eq!(
            &mem[0..4],
            &[0x33, 0x22, 0x11, 0x00],
            "B, G, R, X in memory"
        );
        assert_eq!(&mem[12..16], &[0x55; 4], "the row padding is left alone");
        assert_eq!(
            &mem[16..20],
            &3u32.to_le_bytes(),
            "row 1 starts one pitch on"
        );
        assert_eq!(&mem[24..28], &[0xEF, 0xCD, 0xAB, 0x00]);
        assert!(!copy_frame(&f, &mut mem, 8), "a pitch under a row");
        assert!(
            !copy_frame(&f, &mut mem[..27], pitch),
            "a buffer short of the last row"
        );
        assert!(
            copy_frame(&f, &mut mem[..28], pitch),
            "the last row needs no padding"
        );
    }

    #[test]
    fn the_vblank_clock_unwraps_and_keeps_gaps_and_stalls() {
        let mut c = VblankClock::new(u32::MAX - 1);
        assert_eq!(c.advance(u32::MAX), 1);
        assert_eq!(c.advance(0), 2, "across the wrap");
        assert_eq!(c.advance(2), 4, "a missed vblank is a gap");
        assert_eq!(c.advance(2), 4, "the same vblank twice: no advance");
        assert_eq!(c.advance(1), 3, "an earlier vblank counts back");
        assert_eq!(c.refresh(), 4, "without moving the clock");
        assert_eq!(c.sequence(), 2);
    }

    #[test]
    fn open_sets_the_preferred_mode_on_a_free_crtc_and_starts_the_clock_at_a_flip() {
        let fake = Fake::card();
        let out = KmsOutput::with_device(fake.clone(), "HDMI-A-1", None).unwrap();
        let info = out.info();
        assert_eq!(
            (info.name.as_str(), info.width, info.height),
            ("HDMI-A-1", 1920, 1080)
        );
        assert!((info.refresh_hz - 60.0).abs() < 1e-9);
        let s = fake.state();
        assert_eq!(s.probes, vec![None, Some(31)], "only HDMI-A-1 is probed");
        assert_eq!(s.set_crtc.len(), 1);
        let (crtc, buffer, connector, m) = &s.set_crtc[0];
        assert_eq!((*crtc, *buffer, *connector, m.index), (41, 0, 31, 1));
        assert_eq!(s.buffers.len(), 2);
        assert_eq!(s.buffers[0].0.pitch, 1920 * 4 + 64);
        // Both buffers black (the garbage gone), the second flipped to at open.
        assert_eq!(s.shown.len(), 1);
        assert_eq!(s.shown[0].1, Frame::black(1920, 1080));
        assert_eq!(out.clock(), VblankClock::new(u32::MAX - 1));
        drop(s);
        let out = KmsOutput::with_device(Fake::card(), "HDMI-A-1", Some(120.0)).unwrap();
        assert!((out.info().refresh_hz - 120.0).abs() < 1e-9);
        let e = KmsOutput::with_device(Fake::card(), "HDMI-A-1", Some(75.0)).unwrap_err();
        assert!(e.to_string().contains("at 75 Hz"), "{e}");
    }

    #[test]
    fn each_present_flips_on_the_next_vblank_and_the_screen_is_the_frame() {
        let fake = small_card();
        let mut out = KmsOutput::with_device(fake.clone(), "HDMI-A-1", None).unwrap();
        assert!((out.info().refresh_hz - 60.0).abs() < 1e-9);
        let base = out.hold(0).unwrap();
        assert_eq!(base, 0);
        let frames: Vec<Frame> = (0..4).map(|v| frame_of(8, 4, v * 1000)).collect();
        let stamps: Vec<FrameStamp> = frames.iter().map(|f| out.present(f).unwrap()).collect();
        assert_eq!(
            stamps.iter().map(|s| s.refresh).collect::<Vec<_>>(),
            vec![1, 2, 3, 4]
        );
        assert_eq!(
            stamps.iter().map(|s| s.presented).collect::<Vec<_>>(),
            vec![1, 2, 3, 4]
        );
        assert_eq!(first_misshown(base, &stamps), None);
        let s = fake.state();
        // After the black flip at open, each frame on the screen from its own vblank.
        let shown: Vec<&Frame> = s.shown[1..].iter().map(|(_, f)| f).collect();
        assert_eq!(shown, frames.iter().collect::<Vec<_>>());
        let seqs: Vec<u32> = s.shown.iter().map(|(q, _)| *q).collect();
        assert_eq!(
            seqs,
            vec![u32::MAX - 1, u32::MAX, 0, 1, 2],
            "across the wrap"
        );
    }

    #[test]
    fn a_missed_vblank_is_a_gap_and_two_flips_in_one_vblank_a_drop() {
        let fake = small_card();
        let mut out = KmsOutput::with_device(fake.clone(), "HDMI-A-1", None).unwrap();
        fake.state().flip_delays = [1, 2, 1, 0, 1].into();
        let stamps: Vec<FrameStamp> = (0..5)
            .map(|v| out.present(&frame_of(8, 4, v)).unwrap())
            .collect();
        assert_eq!(
            stamps.iter().map(|s| s.refresh).collect::<Vec<_>>(),
            vec![1, 3, 4, 4, 5]
        );
        assert_eq!(
            first_misshown(0, &stamps),
            Some(1),
            "frame 1 went out a refresh late"
        );
        assert_eq!(
            first_misshown(3, &stamps[2..]),
            Some(1),
            "frame 3 replaced frame 2 unseen"
        );
    }

    #[test]
    fn hold_lets_refreshes_pass_on_the_outputs_pipe() {
        let fake = small_card();
        let mut out = KmsOutput::with_device(fake.clone(), "HDMI-A-1", None).unwrap();
        let f = frame_of(8, 4, 7);
        assert_eq!(out.present(&f).unwrap().refresh, 1);
        assert_eq!(out.hold(0).unwrap(), 1);
        assert_eq!(out.hold(3).unwrap(), 4);
        assert_eq!(
            out.present(&f).unwrap().refresh,
            5,
            "the next frame on the next vblank"
        );
        assert_eq!(fake.state().vblank_pipes, vec![1], "CRTC 41 is pipe 1");
        // A long hold gets its own length on top of a flip's timeout: 120 refreshes at 60 Hz.
        fake.state().timeouts.clear();
        assert_eq!(out.hold(120).unwrap(), 125);
        let longest = fake.state().timeouts.iter().copied().max().unwrap();
        assert!(longest > Duration::from_millis(2900), "{longest:?}");
        assert!(
            fake.state()
                .timeouts
                .iter()
                .all(|&t| t <= Duration::from_secs(3)),
            "and no more"
        );
    }

    /// `refresh_now` reads the pipe's count without letting a refresh pass; a refresh that
    /// went by unseen (the fake's clock moved on its own) shows in it.
    #[test]
    fn refresh_now_reads_the_current_vblank_without_waiting_for_one() {
        let fake = small_card();
        let mut out = KmsOutput::with_device(fake.clone(), "HDMI-A-1", None).unwrap();
        let f = frame_of(8, 4, 7);
        assert_eq!(out.present(&f).unwrap().refresh, 1);
        assert_eq!(out.refresh_now().unwrap(), 1);
        assert_eq!(out.refresh_now().unwrap(), 1);
        let seq = fake.state().seq;
        fake.state().seq = seq.wrapping_add(2);
        assert_eq!(out.refresh_now().unwrap(), 3);
        assert_eq!(out.present(&f).unwrap().refresh, 4);
    }

    #[test]
    fn failures_name_the_output_and_say_what_to_do() {
        let msg = |fake: Fake| {
            KmsOutput::with_device(fake, "HDMI-A-1", None)
                .unwrap_err()
                .to_string()
        };
        let fake = Fake::card();
        fake.state().master_error = Some(Errno::BUSY);
        let e = msg(fake);
        assert!(
            e.contains("HDMI-A-1")
                && e.contains("/dev/dri/card0")
                && e.contains("DRM master")
                && e.contains("text VT")
                && e.contains("display manager"),
            "{e}"
        );
        let fake = Fake::card();
        fake.state().master_error = Some(Errno::ACCESS);
        assert!(msg(fake).contains("run as root"));
        let e = KmsOutput::with_device(Fake::card(), "HDMI-A-2", None)
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("HDMI-A-2") && e.contains("it has eDP-1, HDMI-A-1, DP-1"),
            "{e}"
        );
        let e = KmsOutput::with_device(Fake::card(), "DP-1", None)
            .unwrap_err()
            .to_string();
        assert!(e.contains("output DP-1: not connected"), "{e}");
        let fake = Fake::card();
        fake.state().stalled = true;
        let e = msg(fake);
        assert!(e.contains("no page-flip event within 1000 ms"), "{e}");

        let fake = small_card();
        let mut out = KmsOutput::with_device(fake.clone(), "HDMI-A-1", None).unwrap();
        match out.present(&Frame::black(1920, 1080)) {
            Err(DisplayError::Size {
                output,
                width: 8,
                height: 4,
                ..
            }) => assert_eq!(output, "HDMI-A-1"),
            other => panic!("{other:?}"),
        }
        fake.state().flip_error = Some(Errno::NODEV);
        let e = out.present(&Frame::black(8, 4)).unwrap_err();
        assert!(matches!(e, DisplayError::Disconnected { .. }));
        assert!(e.to_string().contains("the device is gone"), "{e}");
        fake.state().flip_error = None;
        fake.state().conns[1].connection = KmsConnection::Disconnected;
        let e = out.present(&Frame::black(8, 4)).unwrap_err().to_string();
        assert!(e.contains("output HDMI-A-1: unplugged"), "{e}");
        fake.state().conns[1].connection = KmsConnection::Connected;
        fake.state().stalled = true;
        let e = out.hold(2).unwrap_err().to_string();
        assert!(e.contains("no vblank event"), "{e}");
    }

    #[test]
    fn the_first_card_with_the_connector_is_the_one_opened() {
        let panel_only = Fake::new(
            "/dev/dri/card0",
            vec![conn(30, "eDP", 1, KmsConnection::Connected, vec![])],
        );
        let cards = vec![
            PathBuf::from("/dev/dri/card0"),
            PathBuf::from("/dev/dri/card1"),
            PathBuf::from("/dev/dri/card2"),
        ];
        let open = |p: &Path| -> io::Result<Fake> {
            match p.to_str() {
                Some("/dev/dri/card0") => Ok(panel_only.clone()),
                Some("/dev/dri/card1") => Err(io::Error::from(io::ErrorKind::PermissionDenied)),
                _ => {
                    let mut f = Fake::card();
                    f.path = p.to_path_buf();
                    Ok(f)
                }
            }
        };
        let found = find_card("HDMI-A-1", &cards, open).unwrap();
        assert_eq!(found.path, PathBuf::from("/dev/dri/card2"));
        let e = find_card("HDMI-A-7", &cards, open).unwrap_err().to_string();
        assert!(
            e.contains("output HDMI-A-7: no DRM card has this connector")
                && e.contains("/dev/dri/card0 has eDP-1")
                && e.contains("/dev/dri/card1: cannot open")
                && e.contains("video group")
                && e.contains("/dev/dri/card2 has eDP-1, HDMI-A-1, DP-1"),
            "{e}"
        );
        let e = find_card("HDMI-A-1", &[], open).unwrap_err().to_string();
        assert!(e.contains("output HDMI-A-1: no DRM device"), "{e}");
    }

    #[test]
    fn card_nodes_are_listed_in_number_order() {
        let dir = std::env::temp_dir().join(format!("onepix-kms-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        for n in ["card10", "card2", "renderD128", "card0", "cardx", "by-path"] {
            std::fs::write(dir.join(n), b"").unwrap();
        }
        let names: Vec<String> = card_nodes(&dir)
            .iter()
            .map(|p| p.file_name().unwrap().to_string_lossy().into_owned())
            .collect();
        std::fs::remove_dir_all(&dir).unwrap();
        assert_eq!(names, vec!["card0", "card2", "card10"]);
        assert!(card_nodes(Path::new("/nonexistent/dri")).is_empty());
    }

    /// On a machine without a DRM device (CI, this one), opening fails naming the connector
    /// and the device; never run where /dev/dri exists, where it would take over a screen.
    #[test]
    fn opening_a_missing_device_or_card_names_it() {
        let e = KmsOutput::open("HDMI-A-1", Some(Path::new("/nonexistent/dri/card9")), None)
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("output HDMI-A-1: cannot open /nonexistent/dri/card9"),
            "{e}"
        );
        let e = KmsOutput::open("card9-HDMI-A-1", None, None)
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("card9-HDMI-A-1") && e.contains("/dev/dri/card9"),
            "{e}"
        );
        if !Path::new(DRI_DIR).exists() {
            let e = KmsOutput::open("HDMI-A-1", None, None)
                .unwrap_err()
                .to_string();
            assert!(e.contains("output HDMI-A-1: no DRM device"), "{e}");
        }
    }

    /// On a real card, as root on a text VT with the connector plugged into a receiver
    /// (`ONEPIX_KMS_OUTPUT=HDMI-A-1 cargo test -p onepix-display --lib -- --ignored kms`): 120
    /// frames of 24 Walsh–Hadamard patterns, each on its own vblank, then a hold of 60.
    #[test]
    #[ignore = "needs a DRM card and a connector the process may own: ONEPIX_KMS_OUTPUT=HDMI-A-1"]
    fn kms_output_shows_frames_on_a_real_card() {
        let output =
            std::env::var("ONEPIX_KMS_OUTPUT").expect("ONEPIX_KMS_OUTPUT names a connector");
        let device = std::env::var("ONEPIX_KMS_DEVICE").ok();
        let mut out = KmsOutput::open(&output, device.as_deref().map(Path::new), None).unwrap();
        let (w, h) = (out.info().width, out.info().height);
        eprintln!("{:?}", out.info());
        let n = 16;
        let placement = Placement::centred(n as u32, w as u32, h as u32).unwrap();
        let layout = FrameLayout {
            width: w,
            height: h,
            size: n,
            placement,
        };
        let mut frame = Frame::black(w, h);
        let base = out.hold(0).unwrap();
        let mut stamps = Vec::new();
        for f in 0..120u32 {
            let patterns: Vec<Pattern> = (0..24)
                .map(|k| Pattern::Walsh {
                    index: (f * 24 + k) % 256,
                    polarity: if f % 2 == 0 {
                        Polarity::Positive
                    } else {
                        Polarity::Negative
                    },
                })
                .collect();
            layout.render(&patterns, &mut frame).unwrap();
            stamps.push(out.present(&frame).unwrap());
        }
        assert_eq!(first_misshown(base, &stamps), None, "{stamps:?}");
        let last = stamps.last().unwrap().refresh;
        assert_eq!(out.hold(60).unwrap(), last + 60);
    }
}
