//! The window output: a full-screen, undecorated X11 window (an X server, or XWayland under a
//! Wayland session), its frames put through the Present extension so each one goes out on a
//! refresh and comes back with that refresh's count (the MSC of its CompleteNotify).
//!
//! x11rb speaks the X protocol in Rust over the socket: nothing is linked or loaded from the
//! system, so the crate builds on a machine with only the Rust toolchain.

use crate::frame::Frame;
use crate::output::{DisplayError, FrameOutput, FrameStamp, OutputInfo};
use x11rb::connection::{Connection, RequestConnection};
use x11rb::protocol::present::{self, ConnectionExt as _};
use x11rb::protocol::xproto::{
    ConnectionExt as _, CreateGCAux, CreateWindowAux, EventMask, ImageFormat, ImageOrder,
    WindowClass,
};
use x11rb::protocol::Event;
use x11rb::rust_connection::RustConnection;
use x11rb::wrapper::ConnectionExt as _;

/// A full-screen window on an X display, presenting one frame per refresh.
pub struct WindowOutput {
    conn: RustConnection,
    window: u32,
    pixmap: u32,
    gc: u32,
    info: OutputInfo,
    presented: u64,
    /// MSC when the output opened: refresh counts are reported from it.
    base_msc: u64,
    last_msc: u64,
    serial: u32,
    lsb_first: bool,
}

impl std::fmt::Debug for WindowOutput {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("WindowOutput")
            .field("info", &self.info)
            .field("presented", &self.presented)
            .finish_non_exhaustive()
    }
}

fn lost(output: &str, e: impl std::fmt::Display) -> DisplayError {
    DisplayError::Disconnected {
        output: output.to_string(),
        detail: e.to_string(),
    }
}

impl WindowOutput {
    /// Open a full-screen window on `display` (e.g. `":0"`), covering its first screen.
    pub fn open(display: &str) -> Result<Self, DisplayError> {
        let (conn, screen_num) = x11rb::connect(Some(display)).map_err(|e| lost(display, e))?;
        let screen = conn.setup().roots[screen_num].clone();
        let lsb_first = conn.setup().image_byte_order == ImageOrder::LSB_FIRST;
        if screen.root_depth != 24 {
            return Err(lost(
                display,
                format!(
                    "root depth {}: a 24-bit screen is needed (Xvfb: -screen 0 1920x1080x24)",
                    screen.root_depth
                ),
            ));
        }
        if conn
            .extension_information(present::X11_EXTENSION_NAME)
            .map_err(|e| lost(display, e))?
            .is_none()
        {
            return Err(lost(display, "the X server has no Present extension"));
        }
        conn.present_query_version(1, 2)
            .map_err(|e| lost(display, e))?
            .reply()
            .map_err(|e| lost(display, e))?;
        let (w, h) = (screen.width_in_pixels, screen.height_in_pixels);
        let window = conn.generate_id().map_err(|e| lost(display, e))?;
        conn.create_window(
            screen.root_depth,
            window,
            screen.root,
            0,
            0,
            w,
            h,
            0,
            WindowClass::INPUT_OUTPUT,
            screen.root_visual,
            // Override-redirect: no window manager decorates, moves or scales it.
            &CreateWindowAux::new()
                .override_redirect(1)
                .background_pixel(0)
                .event_mask(EventMask::EXPOSURE),
        )
        .map_err(|e| lost(display, e))?;
        conn.map_window(window).map_err(|e| lost(display, e))?;
        let pixmap = conn.generate_id().map_err(|e| lost(display, e))?;
        conn.create_pixmap(screen.root_depth, pixmap, window, w, h)
            .map_err(|e| lost(display, e))?;
        let gc = conn.generate_id().map_err(|e| lost(display, e))?;
        conn.create_gc(gc, pixmap, &CreateGCAux::new())
            .map_err(|e| lost(display, e))?;
        let eid = conn.generate_id().map_err(|e| lost(display, e))?;
        conn.present_select_input(eid, window, present::EventMask::COMPLETE_NOTIFY)
            .map_err(|e| lost(display, e))?;
        conn.sync().map_err(|e| lost(display, e))?;
        let mut out = Self {
            conn,
            window,
            pixmap,
            gc,
            info: OutputInfo {
                name: display.to_string(),
                width: usize::from(w),
                height: usize::from(h),
                refresh_hz: 60.0,
            },
            presented: 0,
            base_msc: 0,
            last_msc: 0,
            serial: 0,
            lsb_first,
        };
        // The refresh rate from the server's own clock: ten refreshes' UST.
        let (msc0, ust0) = out.notify(0)?;
        let (msc1, ust1) = out.notify(msc0 + 10)?;
        if ust1 > ust0 && msc1 > msc0 {
            out.info.refresh_hz = (msc1 - msc0) as f64 * 1e6 / (ust1 - ust0) as f64;
        }
        out.base_msc = msc1;
        out.last_msc = msc1;
        Ok(out)
    }

    /// Wait for the CompleteNotify of `serial`: its (MSC, UST).
    fn complete(&mut self, serial: u32) -> Result<(u64, u64), DisplayError> {
        loop {
            let event = self
                .conn
                .wait_for_event()
                .map_err(|e| lost(&self.info.name, e))?;
            if let Event::PresentCompleteNotify(e) = event {
                if e.serial == serial {
                    return Ok((e.msc, e.ust));
                }
            }
        }
    }

    /// Ask for a notification at `target_msc` (0: now) and wait for it.
    fn notify(&mut self, target_msc: u64) -> Result<(u64, u64), DisplayError> {
        self.serial = self.serial.wrapping_add(1);
        let serial = self.serial;
        self.conn
            .present_notify_msc(self.window, serial, target_msc, 0, 0)
            .map_err(|e| lost(&self.info.name, e))?;
        self.conn.flush().map_err(|e| lost(&self.info.name, e))?;
        self.complete(serial)
    }

    /// Capture rows `y0..y0 + rows` of the window as XRGB8888 words (what a screen shows).
    pub fn capture_rows(&self, y0: usize, rows: usize) -> Result<Vec<u32>, DisplayError> {
        let name = &self.info.name;
        let reply = self
            .conn
            .get_image(
                ImageFormat::Z_PIXMAP,
                self.window,
                0,
                y0 as i16,
                self.info.width as u16,
                rows as u16,
                !0,
            )
            .map_err(|e| lost(name, e))?
            .reply()
            .map_err(|e| lost(name, e))?;
        Ok(reply
            .data
            .chunks_exact(4)
            .map(|b| {
                let b = [b[0], b[1], b[2], b[3]];
                let v = if self.lsb_first {
                    u32::from_le_bytes(b)
                } else {
                    u32::from_be_bytes(b)
                };
                v & 0x00FF_FFFF
            })
            .collect())
    }

    /// Capture the whole window as a frame.
    pub fn capture(&self) -> Result<Frame, DisplayError> {
        let (w, h) = (self.info.width, self.info.height);
        let mut pixels = Vec::with_capacity(w * h);
        let strip = 64;
        let mut y = 0;
        while y < h {
            let rows = strip.min(h - y);
            pixels.extend(self.capture_rows(y, rows)?);
            y += rows;
        }
        Frame::from_pixels(w, h, pixels).ok_or_else(|| lost(&self.info.name, "short capture"))
    }
}

impl FrameOutput for WindowOutput {
    fn info(&self) -> &OutputInfo {
        &self.info
    }

    fn present(&mut self, frame: &Frame) -> Result<FrameStamp, DisplayError> {
        self.info.check_size(frame)?;
        let (w, h) = (self.info.width, self.info.height);
        let name = self.info.name.clone();
        // Strips within the server's request limit.
        let row_bytes = w * 4;
        let max = self.conn.maximum_request_bytes().saturating_sub(64);
        let rows_per = (max / row_bytes).clamp(1, h);
        let mut data = Vec::with_capacity(rows_per * row_bytes);
        let mut y = 0;
        while y < h {
            let rows = rows_per.min(h - y);
            data.clear();
            for &p in &frame.pixels()[y * w..(y + rows) * w] {
                data.extend_from_slice(&if self.lsb_first {
                    p.to_le_bytes()
                } else {
                    p.to_be_bytes()
                });
            }
            self.conn
                .put_image(
                    ImageFormat::Z_PIXMAP,
                    self.pixmap,
                    self.gc,
                    w as u16,
                    rows as u16,
                    0,
                    y as i16,
                    0,
                    24,
                    &data,
                )
                .map_err(|e| lost(&name, e))?;
            y += rows;
        }
        self.serial = self.serial.wrapping_add(1);
        let serial = self.serial;
        // Target MSC 0: the next refresh; the CompleteNotify says which one took it.
        self.conn
            .present_pixmap(
                self.window,
                self.pixmap,
                serial,
                0,
                0,
                0,
                0,
                0,
                0,
                0,
                0,
                0,
                0,
                0,
                &[],
            )
            .map_err(|e| lost(&name, e))?;
        self.conn.flush().map_err(|e| lost(&name, e))?;
        let (msc, _) = self.complete(serial)?;
        self.presented += 1;
        self.last_msc = msc;
        Ok(FrameStamp {
            presented: self.presented,
            refresh: msc.saturating_sub(self.base_msc),
        })
    }

    fn hold(&mut self, refreshes: u64) -> Result<u64, DisplayError> {
        if refreshes > 0 {
            let target = self.last_msc + refreshes;
            let (msc, _) = self.notify(target)?;
            self.last_msc = msc;
        }
        Ok(self.last_msc.saturating_sub(self.base_msc))
    }

    fn refresh_now(&mut self) -> Result<u64, DisplayError> {
        // A notification for MSC 0 completes at once with the current MSC.
        let (msc, _) = self.notify(0)?;
        self.last_msc = msc;
        Ok(msc.saturating_sub(self.base_msc))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::frame::FrameLayout;
    use onepix_core::{Pattern, Placement, Polarity};

    /// Under an X server (scripts/video-window.sh runs it under Xvfb): three frames of 24
    /// Walsh–Hadamard patterns drawn full-screen, each captured back from the screen after its
    /// refresh and decoded plane by plane to the right masks.
    #[test]
    #[ignore = "needs an X display: scripts/video-window.sh runs it under Xvfb"]
    fn window_output_draws_frames_a_capture_decodes() {
        let display = std::env::var("DISPLAY").expect("DISPLAY names an X server");
        let mut out = WindowOutput::open(&display).unwrap();
        let (w, h) = (out.info().width, out.info().height);
        let n = 16;
        let placement = Placement::centred(n as u32, w as u32, h as u32).unwrap();
        let layout = FrameLayout {
            width: w,
            height: h,
            size: n,
            placement,
        };
        let patterns: Vec<Pattern> = (0..72u32)
            .map(|k| Pattern::Walsh {
                index: (k * 7) % 256,
                polarity: if k % 2 == 0 {
                    Polarity::Positive
                } else {
                    Polarity::Negative
                },
            })
            .collect();
        let mut frame = Frame::black(w, h);
        let mut last = out.hold(0).unwrap();
        for (f, chunk) in patterns.chunks(24).enumerate() {
            layout.render(chunk, &mut frame).unwrap();
            let stamp = out.present(&frame).unwrap();
            assert!(stamp.refresh > last, "frame {f}: refresh counts go up");
            last = stamp.refresh;
            let shot = out.capture().unwrap();
            let mp = placement.macro_pixel as usize;
            for (k, p) in chunk.iter().enumerate() {
                let m = p.to_mask(n);
                for i in 0..n {
                    for j in 0..n {
                        for (dy, dx) in [(0, 0), (mp - 1, mp - 1), (mp / 2, 0)] {
                            let x = placement.origin_column as usize + j * mp + dx;
                            let y = placement.origin_row as usize + i * mp + dy;
                            assert_eq!(
                                shot.planes(x, y) >> k & 1 == 1,
                                m.get(i, j),
                                "frame {f} plane {k} at ({i}, {j})"
                            );
                        }
                    }
                }
            }
            // Outside the grid every plane is dark.
            assert_eq!(shot.planes(0, 0), 0);
            assert_eq!(shot.planes(w - 1, h - 1), 0);
            assert_eq!(
                shot, frame,
                "frame {f}: the screen is the frame, pixel for pixel"
            );
        }
        assert_eq!(out.presented, 3);
        assert!(out.info().refresh_hz > 1.0, "{:?}", out.info());
        // The live count is read without waiting for a refresh, and never goes back.
        let now = out.refresh_now().unwrap();
        assert!(
            now >= last,
            "refresh_now {now} after the last frame's {last}"
        );
        let held = out.hold(2).unwrap();
        assert!(held >= now + 2, "held to {held} from {now}");
        assert!(out.refresh_now().unwrap() >= held);
    }
}
