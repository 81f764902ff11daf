//! The configuration schema shared by `onepix acquire` and `onepix serve`.
//!
//! Every section and field has a default, so an empty file (or no file) is the embedded default:
//! the simulated bench imaging `phantom:logo` on a DET36A. Unknown keys are errors — a typo in a
//! lab's config must not silently fall back to a default.

use onepix_acquire::Plan;
use onepix_sim::scene_file::{SceneChannel, SceneFit};
use onepix_sim::{Extras, Fidelity};
use serde::{Deserialize, Serialize};
use std::path::PathBuf;

/// A whole configuration file.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct Config {
    /// Where runs are stored (`None`: the caller's default — `./onepix-runs` for `acquire`, the
    /// per-user data directory for the daemon).
    pub data_dir: Option<PathBuf>,
    /// The plan `onepix acquire` runs, and the defaults the daemon fills into posted plans.
    pub plan: Option<Plan>,
    /// The pattern sequencer.
    pub modulator: ModulatorConfig,
    /// The photodiode + DAQ.
    pub detector: DetectorConfig,
    /// The simulated optics (used by simulated and emulated devices).
    pub bench: BenchSettings,
    /// The daemon's listener.
    pub daemon: DaemonConfig,
}

/// Which modulator drives the patterns.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum ModulatorKind {
    /// The simulated DMD of the optical bench.
    #[default]
    Simulated,
    /// TI DLPC900 (LightCrafter 6500/9000) over USB HID.
    Dlpc900,
    /// TI DLPC350 (LightCrafter 4500) over USB HID.
    Dlpc350,
}

/// Which detector samples the light.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum DetectorKind {
    /// The simulated photodiode of the optical bench.
    #[default]
    Simulated,
    /// onepix DAQ firmware over a serial port (CDC-ACM).
    DaqSerial,
    /// onepix DAQ firmware over USB bulk endpoints.
    DaqUsb,
    /// LabJack T7 over Ethernet (Modbus TCP + stream), clocked by the DMD's trigger on CIO3.
    LabjackT7,
    /// Red Pitaya STEMlab 125-14 over Ethernet (SCPI), one deep-memory capture per batch.
    Redpitaya,
}

/// The active edge of the DMD's trigger at a Red Pitaya.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum TriggerEdgeName {
    /// Low → high (`EXT_PE`).
    #[default]
    Rising,
    /// High → low (`EXT_NE`).
    Falling,
}

/// How a hardware driver reaches its device.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Transport {
    /// The real device on USB (or a serial path).
    #[default]
    Usb,
    /// The same driver talking to an emulated device lit by the simulated bench.
    Emulated,
}

/// `[modulator]`.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ModulatorConfig {
    /// Device kind.
    pub kind: ModulatorKind,
    /// Transport for hardware kinds.
    pub transport: Transport,
    /// USB vendor id (default TI's 0x0451).
    pub vid: Option<u16>,
    /// USB product id (default 0xC900 for DLPC900, 0x6401 for DLPC350).
    pub pid: Option<u16>,
    /// Platform device path, instead of vid/pid.
    pub path: Option<String>,
    /// The DMD behind a DLPC900; unset: the one the controller reports (0x0206).
    pub dmd: Option<DmdName>,
    /// How long the DLPC900 driver waits for a reply, in milliseconds (default 2000).
    pub timeout_ms: Option<u64>,
    /// The LEDs lit during every pattern (DLPU018 0x1A34 byte 5 bits 6:4; default "white").
    pub illumination: Illumination,
    /// How ERLE lines end: "implicit" (default, smallest) or "marked" (`00 00` after every line,
    /// for firmware that insists on it).
    pub erle_line_ends: ErleLineEnds,
    /// TRIG_OUT_1 of a DLPC900, written at open (DLPU018 0x1A1D): `{ invert = false,
    /// rising_delay_us = 0, falling_delay_us = 0 }`, delays −20..=20000 µs; unset: those reset
    /// values.
    pub trigger_out1: Option<TriggerOutSettings>,
    /// TRIG_OUT_2 of a DLPC900, written at open (0x1A1E), as `trigger_out1`.
    pub trigger_out2: Option<TriggerOutSettings>,
    /// TRIG_IN_1 of a DLPC900 (0x1A35): `{ delay_us = 105 }`, the time from the trigger edge to
    /// the pattern, 105..=65535 µs (default 105, the reset value).
    pub trigger_in1: Option<TriggerIn1Settings>,
    /// TRIG_IN_2 of a DLPC900 (0x1A36): `{ invert = false }` (false: a rising edge starts the
    /// sequence, a falling edge stops it).
    pub trigger_in2: Option<TriggerIn2Settings>,
    /// Faults the emulated controller injects (transport = "emulated" only).
    pub emulation: ModulatorEmulation,
    /// How patterns reach a DLPC900: "on-the-fly" (default, uploaded over USB) or "video" (the
    /// frames of an HDMI / DisplayPort input, nothing uploaded). A DLPC350 needs "video": it
    /// cannot take images over USB.
    pub mode: ModulatorMode,
    /// The video input of `mode = "video"`.
    pub video: VideoSettings,
}

/// How patterns reach the controller.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum ModulatorMode {
    /// Pattern on-the-fly: images uploaded over USB (DLPU018 display mode 3).
    #[default]
    OnTheFly,
    /// Video pattern: each 24-bit frame of the video input is 24 patterns (display mode 2).
    Video,
}

/// The receiver input a video cable is in.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum VideoSourceName {
    /// The HDMI input (DLPU018 0x1A01 = 1).
    #[default]
    Hdmi,
    /// The DisplayPort input (0x1A01 = 2).
    Displayport,
}

/// `[modulator.video]`: where the frames come from and go to.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct VideoSettings {
    /// The controller's receiver input the cable is in (default "hdmi").
    pub source: VideoSourceName,
    /// The DRM/KMS connector the host drives, e.g. "HDMI-A-1" (the process owns the output;
    /// "card1-HDMI-A-1" pins the card).
    pub output: Option<String>,
    /// The DRM card node of `output`, e.g. "/dev/dri/card1" (default: the first card that has
    /// the connector).
    pub device: Option<String>,
    /// An X11 / Wayland display for a full-screen window instead, e.g. ":0".
    pub display: Option<String>,
    /// Refresh, Hz, 1..=240 (1..=120 for an emulated DLPC350): the emulated output's
    /// (default 60), or the DRM/KMS mode to pick at the connector's preferred size (default:
    /// its preferred mode); a window shows at the session's.
    pub refresh_hz: Option<f64>,
    /// Frames per engine batch, 1..=10000 (default 60: one second at 60 Hz); 1..=5 on a DLPC350
    /// (default 5: its 128-entry LUT holds five frames of 24 patterns).
    pub frames_per_batch: Option<usize>,
}

/// A DLPC900 trigger output's polarity and edge delays.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct TriggerOutSettings {
    /// Invert the output.
    pub invert: bool,
    /// Rising-edge delay after the pattern's display, µs, −20..=20000.
    pub rising_delay_us: i64,
    /// Falling-edge delay, µs, −20..=20000.
    pub falling_delay_us: i64,
}

/// The DLPC900's TRIG_IN_1 delay.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct TriggerIn1Settings {
    /// Time from the trigger's active edge to the pattern's display, µs, 105..=65535.
    pub delay_us: i64,
}

impl Default for TriggerIn1Settings {
    fn default() -> Self {
        Self { delay_us: 105 }
    }
}

/// The DLPC900's TRIG_IN_2 polarity.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct TriggerIn2Settings {
    /// Start the sequence on a falling edge and stop it on a rising one.
    pub invert: bool,
}

/// `[modulator.emulation]`: faults of the emulated DLPC900, for rehearsing a misbehaving
/// controller. Each strikes every time its command comes.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ModulatorEmulation {
    /// Refuse every command with this id (e.g. 0x1A34 = "pattern display LUT definition").
    pub nack_command: Option<u16>,
    /// Error code the refused command reports (0x0100 read-back), 1..=255 (default 1).
    pub nack_code: Option<u8>,
    /// Swallow every command with this id without a reply, so the driver times out.
    pub stall_command: Option<u16>,
    /// Accept this many more USB reports after the kit is opened, then vanish (unplugged).
    pub disconnect_after: Option<usize>,
    /// The USB link modelled between driver and emulated controller: "none" (default, reports
    /// cost no time) or "usb-fs-hid" (64-byte reports at 1 ms each way, a reply 1 ms after its
    /// command, on a virtual clock), so a run's `upload_s` is the link's time to image.
    pub link: EmulatedLink,
    /// With `link = "usb-fs-hid"`: the controller's reply latency instead of 1000 µs,
    /// 0..=100000 µs.
    pub reply_latency_us: Option<u64>,
}

/// A modelled USB link of the emulated controller.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum EmulatedLink {
    /// No model: reports cost no time.
    #[default]
    None,
    /// USB full-speed HID: one 64-byte report per 1 ms frame each way, a reply latency.
    UsbFsHid,
}

/// A DMD a DLPC900 drives.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum DmdName {
    /// DLP6500 (LightCrafter 6500): 1920×1080, one controller.
    Dlp6500,
    /// DLP9000 (LightCrafter 9000): 2560×1600, two controllers.
    Dlp9000,
    /// DLP670S: 2716×1600, two controllers.
    #[serde(rename = "dlp670s")]
    Dlp670S,
    /// DLP500YX: refused (its array is not pinned from its data sheet yet).
    #[serde(rename = "dlp500yx")]
    Dlp500Yx,
    /// DLP5500 (0.55" XGA): 1024×768, one controller.
    Dlp5500,
}

/// LEDs enabled in each LUT entry.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Illumination {
    /// All LEDs off (mirrors move, nothing lit).
    Off,
    /// Red only.
    Red,
    /// Green only.
    Green,
    /// Red and green.
    Yellow,
    /// Blue only.
    Blue,
    /// Blue and red.
    Magenta,
    /// Blue and green.
    Cyan,
    /// All three.
    #[default]
    White,
}

impl Illumination {
    /// The LED select bits (1 red, 2 green, 4 blue).
    pub fn led_bits(self) -> u8 {
        match self {
            Self::Off => 0,
            Self::Red => 1,
            Self::Green => 2,
            Self::Yellow => 3,
            Self::Blue => 4,
            Self::Magenta => 5,
            Self::Cyan => 6,
            Self::White => 7,
        }
    }
}

/// How ERLE lines end in uploaded images.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum ErleLineEnds {
    /// The header's width ends a line; codes may run on (the smallest images).
    #[default]
    Implicit,
    /// `00 00` after every line, no code crossing one.
    Marked,
}

/// `[detector]`.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct DetectorConfig {
    /// Device kind.
    pub kind: DetectorKind,
    /// Transport for hardware kinds.
    pub transport: Transport,
    /// Serial device path (e.g. `/dev/ttyACM0`) for `daq-serial`.
    pub path: Option<String>,
    /// USB vendor id for `daq-usb`.
    pub vid: Option<u16>,
    /// USB product id for `daq-usb`.
    pub pid: Option<u16>,
    /// Faults the emulated DAQ injects (transport = "emulated" only).
    pub emulation: EmulationFaults,
    /// Network address of a LabJack T7 (`HOST[:502]`) or a Red Pitaya (`HOST[:5000]`).
    pub address: Option<String>,
    /// Analog input of a LabJack T7 (`AIN0` … `AIN13`, single-ended).
    pub channel: Option<String>,
    /// Input range, ±V: a LabJack T7's 10, 1, 0.1 or 0.01 (default 10); a Red Pitaya's jumper,
    /// 1 (LV) or 20 (HV) (default 1).
    pub range_v: Option<f64>,
    /// Stream resolution index of a LabJack T7, 0 … 8 (default 0 = index 1).
    pub resolution_index: Option<u32>,
    /// Stream settling time of a LabJack T7, µs (default 0 = automatic).
    pub settling_us: Option<f64>,
    /// Red Pitaya fast input the photodiode is on, 1 or 2 (default 1); the other records the
    /// DMD's per-pattern trigger.
    pub input: Option<u8>,
    /// Red Pitaya deep-memory decimation: 1, 2, 4, 8, 16, 17 … 65536 (default 64, 1.95 MS/s).
    pub decimation: Option<u32>,
    /// The DMD trigger's active edge at a Red Pitaya: "rising" (default) or "falling".
    pub trigger_edge: Option<TriggerEdgeName>,
}

/// `[detector.emulation]`: faults of the emulated DAQ, for rehearsing what a noisy link does.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct EmulationFaults {
    /// Probability that a byte from the DAQ is corrupted, 0..=1.
    pub corrupt_byte_rate: f64,
    /// Probability that a trigger is seen but not sampled, 0..=1.
    pub drop_trigger_rate: f64,
    /// Probability per pattern that a spurious glitch edge comes before it (between two
    /// patterns), 0..=1: the DAQ counts one trigger too many.
    pub extra_trigger_rate: f64,
    /// The DAQ stops answering for `stall_s` once it has seen this many triggers, then recovers.
    pub stall_after: Option<u64>,
    /// Length of that stall, seconds (0 < s ≤ 60; default 1).
    pub stall_s: Option<f64>,
    /// The DAQ's link closes once it has seen this many triggers (the cable pulled).
    pub disconnect_after: Option<u64>,
    /// Seed of the fault generator.
    pub seed: u64,
}

/// `[bench]`: the simulated optics.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct BenchSettings {
    /// Scene: `phantom:NAME` or a PNG, TIFF, JPEG or `.npy` path (relative to the config file).
    pub scene: String,
    /// How a non-square scene picture is made square: `crop`, `pad` or `stretch` (none: refused).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub scene_fit: Option<SceneFit>,
    /// Which channel of a colour scene is the transmittance: `luma`, `red`, `green` or `blue`
    /// (none: refused).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub scene_channel: Option<SceneChannel>,
    /// Photodiode: `det36a`, `det10c`, or a detector TOML path (relative to the config file).
    pub photodiode: String,
    /// Source power arriving at the DMD (P_inp), W.
    pub source_power_w: f64,
    /// Wavelength, m.
    pub wavelength_m: f64,
    /// Photodiode temperature, K.
    pub temperature_k: f64,
    /// Fidelity level.
    pub fidelity: Fidelity,
    /// Seed of the noise streams.
    pub seed: u64,
    /// Pace patterns at the configured exposure + dark time (true) or as fast as possible.
    pub real_time: bool,
    /// Patterns one simulated DMD upload holds (`None`: the simulator's default, any plan fits).
    pub pattern_memory: Option<usize>,
    /// Non-ideal effects beyond the paper.
    pub extras: Extras,
}

impl Default for BenchSettings {
    fn default() -> Self {
        Self {
            scene: onepix_sim::bench::DEFAULT_SCENE.to_string(),
            scene_fit: None,
            scene_channel: None,
            photodiode: onepix_sim::bench::DEFAULT_PHOTODIODE.to_string(),
            source_power_w: onepix_sim::bench::DEFAULT_SOURCE_POWER_W,
            wavelength_m: onepix_sim::bench::DEFAULT_WAVELENGTH_M,
            temperature_k: onepix_sim::bench::DEFAULT_TEMPERATURE_K,
            fidelity: Fidelity::Fast,
            seed: onepix_sim::bench::DEFAULT_SEED,
            real_time: false,
            pattern_memory: None,
            extras: Extras::default(),
        }
    }
}

/// `[daemon]`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct DaemonConfig {
    /// Listen address (default `127.0.0.1:7878`).
    pub bind: String,
    /// Bearer token required on every request but `/health`; may also come from `ONEPIX_TOKEN`.
    pub token: Option<String>,
    /// Directories the daemon reads scene and detector files from (relative to the config
    /// file); `None`: `<data_dir>/scenes`, where uploaded scenes go.
    pub scene_dirs: Option<Vec<PathBuf>>,
    /// Largest scene or detector file the daemon reads or accepts as an upload, bytes.
    pub max_file_bytes: u64,
    /// Extra `Host` header values accepted (`name` or `name:port`), e.g. behind a proxy.
    pub allowed_hosts: Vec<String>,
    /// Extra `Origin` values accepted (`scheme://host[:port]`); the daemon's own always are.
    pub allowed_origins: Vec<String>,
    /// Most runs waiting in the queue; past it a new run is answered 429.
    pub max_queued: usize,
    /// Most open connections; past it a new one is answered 503 and closed.
    pub max_connections: usize,
    /// Longest time a client may take to send a request's headers, s (also the keep-alive
    /// idle time between requests).
    pub header_timeout_s: f64,
}

impl Default for DaemonConfig {
    fn default() -> Self {
        Self {
            bind: "127.0.0.1:7878".to_string(),
            token: None,
            scene_dirs: None,
            max_file_bytes: 64 << 20,
            allowed_hosts: Vec::new(),
            allowed_origins: Vec::new(),
            max_queued: 64,
            max_connections: 512,
            header_timeout_s: 10.0,
        }
    }
}

/// A configuration file that cannot be used.
#[derive(Debug, thiserror::Error)]
pub enum ConfigError {
    /// The file could not be read.
    #[error("cannot read config {path}: {detail}")]
    Read {
        /// The file.
        path: String,
        /// The OS error.
        detail: String,
    },
    /// The TOML is malformed or names an unknown field.
    #[error("config {path}: {detail}")]
    Parse {
        /// The file.
        path: String,
        /// What the parser said (with line and column).
        detail: String,
    },
}

impl Config {
    /// Parse a configuration from TOML text (`origin` names it in errors).
    pub fn from_toml_str(text: &str, origin: &str) -> Result<Config, ConfigError> {
        toml::from_str(text).map_err(|e| ConfigError::Parse {
            path: origin.to_string(),
            detail: e.to_string(),
        })
    }

    /// Read and parse a configuration file.
    pub fn from_file(path: &std::path::Path) -> Result<Config, ConfigError> {
        let text = std::fs::read_to_string(path).map_err(|e| ConfigError::Read {
            path: path.display().to_string(),
            detail: e.to_string(),
        })?;
        Self::from_toml_str(&text, &path.display().to_string())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn empty_file_is_the_simulated_default() {
        let config = Config::from_toml_str("", "empty").unwrap();
        assert_eq!(config, Config::default());
        assert_eq!(config.modulator.kind, ModulatorKind::Simulated);
        assert_eq!(config.bench.scene, "phantom:logo");
        assert_eq!(config.daemon.bind, "127.0.0.1:7878");
    }

    #[test]
    fn hardware_sections_parse() {
        let text = r#"
            data_dir = "/tmp/runs"
            [plan]
            size = 32
            ratio = 0.5
            [modulator]
            kind = "dlpc900"
            transport = "emulated"
            [detector]
            kind = "daq-serial"
            path = "/dev/ttyACM0"
            [bench]
            scene = "phantom:resolution"
            source_power_w = 1e-6
            fidelity = "photon"
            [bench.extras]
            background_power_w = 1e-9
        "#;
        let config = Config::from_toml_str(text, "t").unwrap();
        assert_eq!(config.plan.as_ref().unwrap().size, 32);
        assert_eq!(config.modulator.kind, ModulatorKind::Dlpc900);
        assert_eq!(config.modulator.transport, Transport::Emulated);
        assert_eq!(config.detector.kind, DetectorKind::DaqSerial);
        assert_eq!(config.bench.fidelity, Fidelity::Photon);
        assert_eq!(config.bench.extras.background_power_w, 1e-9);
    }

    #[test]
    fn labjack_t7_section_parses() {
        let text = r#"
            [detector]
            kind = "labjack-t7"
            address = "192.168.1.207"
            channel = "AIN2"
            range_v = 1.0
            resolution_index = 2
            settling_us = 10.0
        "#;
        let config = Config::from_toml_str(text, "t").unwrap();
        assert_eq!(config.detector.kind, DetectorKind::LabjackT7);
        assert_eq!(config.detector.address.as_deref(), Some("192.168.1.207"));
        assert_eq!(config.detector.channel.as_deref(), Some("AIN2"));
        assert_eq!(config.detector.range_v, Some(1.0));
        assert_eq!(config.detector.resolution_index, Some(2));
        assert_eq!(config.detector.settling_us, Some(10.0));
    }

    #[test]
    fn redpitaya_section_parses() {
        let text = r#"
            [detector]
            kind = "redpitaya"
            address = "rp-f0a235.local"
            input = 2
            decimation = 32
            trigger_edge = "falling"
            range_v = 20.0
        "#;
        let config = Config::from_toml_str(text, "t").unwrap();
        let d = &config.detector;
        assert_eq!(d.kind, DetectorKind::Redpitaya);
        assert_eq!(d.address.as_deref(), Some("rp-f0a235.local"));
        assert_eq!((d.input, d.decimation), (Some(2), Some(32)));
        assert_eq!(d.trigger_edge, Some(TriggerEdgeName::Falling));
        assert_eq!(d.range_v, Some(20.0));
        assert!(Config::from_toml_str("[detector]\ntrigger_edge = \"both\"\n", "t").is_err());
    }

    #[test]
    fn the_emulated_link_and_triggers_parse_and_bad_values_name_their_field() {
        let text = r#"
            [modulator]
            kind = "dlpc900"
            transport = "emulated"
            dmd = "dlp670s"
            trigger_out1 = { invert = true, rising_delay_us = -20, falling_delay_us = 500 }
            trigger_in1 = { delay_us = 200 }
            [modulator.emulation]
            link = "usb-fs-hid"
            reply_latency_us = 2000
        "#;
        let config = Config::from_toml_str(text, "t").unwrap();
        let m = &config.modulator;
        assert_eq!(m.emulation.link, EmulatedLink::UsbFsHid);
        assert_eq!(m.emulation.reply_latency_us, Some(2000));
        assert_eq!(m.dmd, Some(DmdName::Dlp670S));
        assert_eq!(
            m.trigger_out1,
            Some(TriggerOutSettings {
                invert: true,
                rising_delay_us: -20,
                falling_delay_us: 500
            })
        );
        assert_eq!(m.trigger_in1, Some(TriggerIn1Settings { delay_us: 200 }));
        assert_eq!(
            Config::default().modulator.emulation.link,
            EmulatedLink::None
        );
        let err = Config::from_toml_str("[modulator.emulation]\nlink = \"usb-hs\"\n", "lab.toml")
            .unwrap_err()
            .to_string();
        assert!(
            err.contains("link") && err.contains("usb-fs-hid") && err.contains("none"),
            "{err}"
        );
        let err = Config::from_toml_str(
            "[modulator]\ntrigger_out2 = { invert = false, rising_delay = 3 }\n",
            "lab.toml",
        )
        .unwrap_err()
        .to_string();
        assert!(
            err.contains("rising_delay") && err.contains("rising_delay_us"),
            "{err}"
        );
    }

    #[test]
    fn unknown_keys_are_errors_naming_them() {
        let err = Config::from_toml_str("[bench]\npower_w = 1\n", "lab.toml")
            .unwrap_err()
            .to_string();
        assert!(err.contains("lab.toml") && err.contains("power_w"), "{err}");
        let err = Config::from_toml_str("[modulator]\nkind = \"dlpc999\"\n", "lab.toml")
            .unwrap_err()
            .to_string();
        assert!(err.contains("dlpc999"), "{err}");
    }
}
