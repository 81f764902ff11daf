//! Opening the configured devices for a plan.

use crate::bench_ranges::bench_range_errors;
use crate::config::{
    BenchSettings, Config, DetectorKind, DmdName, EmulatedLink, ErleLineEnds, ModulatorConfig,
    ModulatorEmulation, ModulatorKind, ModulatorMode, Transport, TriggerOutSettings, VideoSettings,
    VideoSourceName,
};
use crate::file_access::FileAccess;
use crate::scene_file::decode_scene;
use crate::scene_file::SceneReading;
use onepix_core::{Detector, Modulator};
use onepix_daq::{DaqDetector, SerialTransport, UsbBulkTransport, UsbSelector};
use onepix_display::{FrameOutput, KmsOutput, WindowOutput};
use onepix_emu::link::LinkModel;
use onepix_emu::DaqFaults;
use onepix_emu::{
    Dlpc350VideoKitOptions, EmulatedDlpc350VideoKit, EmulatedKit, EmulatedVideoKit, Fault,
    KitOptions, VideoKitOptions,
};
use onepix_hw::dlpc350::video::{
    Dlpc350Video, VideoConfig as Dlpc350VideoConfig, MAX_FRAMES_PER_BATCH as DLPC350_MAX_FRAMES,
};
use onepix_hw::dlpc350::Dlpc350;
use onepix_hw::dlpc900::triggers::{TriggerOut, Triggers};
use onepix_hw::dlpc900::video::{Dlpc900Video, VideoConfig, VideoSource};
use onepix_hw::dlpc900::{Dlpc900, Dlpc900Config, DmdModel, MIN_EXPOSURE_US, REFUSED_DMDS};
use onepix_hw::erle::LineEnds;
use onepix_hw::protocol::DEFAULT_TIMEOUT;
use onepix_hw::transport::hid::{HidapiTransport, DLPC350_PID, DLPC900_PID, TI_VID};
use onepix_hw::DlpcError;
use onepix_physics::{DetectorSpec, PhysicsError};
use onepix_sim::{BenchConfig, OpticalBench, Scene};
use std::path::Path;

/// The pair an acquisition drives.
pub struct Devices {
    /// The pattern sequencer.
    pub modulator: Box<dyn Modulator>,
    /// The sampler.
    pub detector: Box<dyn Detector>,
    /// A one-line description for logs and run records (`simulated bench (fast, det36a)`).
    pub description: String,
    /// Emulated devices behind the drivers, kept running as long as the pair is in use.
    pub keep_alive: Option<Box<dyn std::any::Any + Send>>,
}

/// The configured devices cannot be opened.
#[derive(Debug, thiserror::Error)]
pub enum RigError {
    /// A value in the configuration is invalid (names the field).
    #[error("{field}: {detail}")]
    Invalid {
        /// The config field, e.g. `bench.scene`.
        field: String,
        /// What is wrong and what is allowed.
        detail: String,
    },
    /// The configured device kind is not available in this build.
    #[error("{what} is not available in this build of onepix: {why}")]
    Unavailable {
        /// The device kind and transport.
        what: String,
        /// Why, and what to use instead.
        why: String,
    },
}

fn invalid(field: &str, detail: impl std::fmt::Display) -> RigError {
    RigError::Invalid {
        field: field.to_string(),
        detail: detail.to_string(),
    }
}

/// Check `[detector.emulation]` for an emulated DAQ on TCP (the T7, the Red Pitaya): TCP delivers
/// bytes intact or not at all, so only trigger faults apply, plus the pulled cable where the
/// emulator has one; a fault it cannot inject is refused rather than silently not rehearsed.
pub(crate) fn check_network_daq_faults(
    faults: &crate::config::EmulationFaults,
    device: &str,
    can_disconnect: bool,
) -> Result<(), RigError> {
    if faults.corrupt_byte_rate != 0.0 {
        return Err(invalid(
            "detector.emulation.corrupt_byte_rate",
            format!("the {device} talks TCP, which delivers bytes intact or not at all; use drop_trigger_rate or extra_trigger_rate"),
        ));
    }
    if faults.stall_after.is_some() {
        return Err(invalid(
            "detector.emulation.stall_after",
            format!("the emulated {device} has no stall; a capture that cannot keep up shows as a typed error of the stream or the capture instead"),
        ));
    }
    if !can_disconnect && faults.disconnect_after.is_some() {
        return Err(invalid(
            "detector.emulation.disconnect_after",
            format!("the emulated {device} has no scheduled disconnect"),
        ));
    }
    for (field, rate) in [
        (
            "detector.emulation.drop_trigger_rate",
            faults.drop_trigger_rate,
        ),
        (
            "detector.emulation.extra_trigger_rate",
            faults.extra_trigger_rate,
        ),
    ] {
        if !(0.0..1.0).contains(&rate) {
            return Err(invalid(
                field,
                format!("{rate} is out of range: allowed 0 ≤ rate < 1"),
            ));
        }
    }
    Ok(())
}

/// Resolve a photodiode: a built-in name or a detector TOML file (a relative path, and the
/// responsivity CSV it names, are taken relative to `base_dir`).
pub fn load_photodiode(name_or_path: &str, base_dir: &Path) -> Result<DetectorSpec, RigError> {
    load_photodiode_in(name_or_path, &FileAccess::unrestricted(base_dir))
}

/// Names of the built-in photodiodes (`det36a`, …).
pub fn builtin_photodiodes() -> Vec<String> {
    DetectorSpec::builtin_names()
        .iter()
        .map(|n| n.to_string())
        .collect()
}

/// [`load_photodiode`] reading files only as `access` allows (the daemon confines them).
pub fn load_photodiode_in(
    name_or_path: &str,
    access: &FileAccess,
) -> Result<DetectorSpec, RigError> {
    if let Ok(spec) = DetectorSpec::builtin(name_or_path) {
        return Ok(spec);
    }
    if let FileAccess::Unrestricted { base_dir } = access {
        if !base_dir.join(name_or_path).is_file() {
            return Err(invalid(
                "detector",
                format!(
                    "{name_or_path} is not a built-in detector ({}) and no such file",
                    DetectorSpec::builtin_names().join(", ")
                ),
            ));
        }
    }
    let file = access.read("detector", name_or_path).map_err(|e| match e {
        RigError::Invalid { field, detail } => RigError::Invalid {
            field,
            detail: format!(
                "{detail} (built-in detectors: {})",
                DetectorSpec::builtin_names().join(", ")
            ),
        },
        other => other,
    })?;
    let text = String::from_utf8(file.bytes)
        .map_err(|_| invalid("detector", format!("{name_or_path:?} is not UTF-8 text")))?;
    let mut read_csv = |name: &str| -> Result<String, String> {
        let csv = access
            .read_beside("responsivity_csv", &file.path, name)
            .map_err(|e| e.to_string())?;
        String::from_utf8(csv.bytes).map_err(|_| "it is not UTF-8 text".to_string())
    };
    DetectorSpec::from_toml_str(&text, &mut read_csv).map_err(|e| {
        let detail = if access.is_confined() {
            detector_error_without_content(&e)
        } else {
            e.to_string()
        };
        invalid(
            "detector",
            format!("{}: {detail}", shown_path(access, &file.path, name_or_path)),
        )
    })
}

/// The name shown for a loaded file: the path for the CLI, the client's own name for the
/// daemon (its directories are not the client's business).
fn shown_path(access: &FileAccess, path: &Path, name: &str) -> String {
    if access.is_confined() {
        format!("{name:?}")
    } else {
        path.display().to_string()
    }
}

/// What is wrong with a detector file, naming fields and allowed ranges but never quoting the
/// file's text or values (a client must not be able to read a file through error messages).
fn detector_error_without_content(e: &PhysicsError) -> String {
    match e {
        PhysicsError::OutOfRange { field, allowed, .. } => {
            format!("{field} is out of range: allowed {allowed}")
        }
        PhysicsError::Invalid { field, .. } => format!("{field} is invalid"),
        PhysicsError::Parse { what, .. } => format!(
            "cannot parse {what} (the parser's message is not shown because it quotes the file; check it with `onepix model --detector FILE`)"
        ),
        PhysicsError::TooFewPoints { field, .. } => format!("{field} needs at least 2 points"),
        PhysicsError::NotIncreasing { field, index, .. } => {
            format!("{field}[{index}].wavelength_m must be greater than the previous point's")
        }
        PhysicsError::ReadFailed { detail, .. } => format!("responsivity_csv: {detail}"),
        _ => "is not a valid detector definition (check it with `onepix model --detector FILE`)"
            .to_string(),
    }
}

/// The simulated bench of `[bench]` for an N×N plan (scene and photodiode paths relative to `base_dir`).
pub fn bench_config(
    settings: &BenchSettings,
    size: usize,
    base_dir: &Path,
) -> Result<BenchConfig, RigError> {
    bench_config_in(settings, size, &FileAccess::unrestricted(base_dir))
}

/// [`bench_config`] reading scene and detector files only as `access` allows.
pub fn bench_config_in(
    settings: &BenchSettings,
    size: usize,
    access: &FileAccess,
) -> Result<BenchConfig, RigError> {
    if let Some(e) = bench_range_errors(settings).into_iter().next() {
        return Err(invalid(
            &format!("bench.{}", e.field),
            format!("{}: {}", e.field, e.message),
        ));
    }
    let reading = SceneReading {
        fit: settings.scene_fit,
        channel: settings.scene_channel,
    };
    let scene = load_scene(&settings.scene, size, &reading, access)?;
    let photodiode = load_photodiode_in(&settings.photodiode, access).map_err(|e| match e {
        RigError::Invalid { detail, .. } => invalid("bench.photodiode", detail),
        other => other,
    })?;
    let mut config = BenchConfig::new(scene, photodiode);
    config.source_power_w = settings.source_power_w;
    config.wavelength_m = settings.wavelength_m;
    config.temperature_k = settings.temperature_k;
    config.fidelity = settings.fidelity;
    config.seed = settings.seed;
    config.real_time = settings.real_time;
    config.extras = settings.extras.clone();
    if let Some(memory) = settings.pattern_memory {
        config.pattern_memory = memory;
    }
    config.validate().map_err(|e| invalid("bench", e))?;
    Ok(config)
}

/// A scene: `phantom:NAME`, or a PNG, TIFF, JPEG or `.npy` file read as `access` allows and as
/// `reading` says (a non-square or colour picture is refused without one).
pub fn load_scene(
    spec: &str,
    size: usize,
    reading: &SceneReading,
    access: &FileAccess,
) -> Result<Scene, RigError> {
    if spec.starts_with("phantom:") {
        return Scene::from_spec(spec, size).map_err(|e| invalid("bench.scene", e));
    }
    let file = access.read("bench.scene", spec)?;
    decode_scene(&file.bytes, size, reading).map_err(|why| {
        invalid(
            "bench.scene",
            format!("{} {why}", shown_path(access, &file.path, spec)),
        )
    })
}

/// Open the configured modulator + detector for an N×N plan.
pub fn open_devices(config: &Config, size: usize, base_dir: &Path) -> Result<Devices, RigError> {
    open_devices_in(config, size, &FileAccess::unrestricted(base_dir))
}

/// What a run records of the simulated bench its devices were built from (`bench`: the
/// `[bench]` settings; `photodiode`: the built-in detector's full description, or its file's
/// name): empty for real hardware, whose devices describe themselves.
pub fn simulated_instrument(
    config: &Config,
) -> std::collections::BTreeMap<String, serde_json::Value> {
    let simulated = config.modulator.kind == ModulatorKind::Simulated
        || config.modulator.transport == Transport::Emulated;
    let mut groups = std::collections::BTreeMap::new();
    if simulated {
        let bench = serde_json::to_value(&config.bench).unwrap_or(serde_json::Value::Null);
        let photodiode = DetectorSpec::builtin(&config.bench.photodiode)
            .ok()
            .and_then(|spec| serde_json::to_value(spec).ok())
            .unwrap_or_else(|| serde_json::json!({ "file": config.bench.photodiode }));
        groups.insert("bench".to_owned(), bench);
        groups.insert("photodiode".to_owned(), photodiode);
    }
    groups
}

/// [`open_devices`] reading the bench's scene and detector files only as `access` allows.
pub fn open_devices_in(
    config: &Config,
    size: usize,
    access: &FileAccess,
) -> Result<Devices, RigError> {
    match (config.modulator.kind, config.detector.kind) {
        (ModulatorKind::Simulated, DetectorKind::Simulated) => {
            let bench_config = bench_config_in(&config.bench, size, access)?;
            let description = format!(
                "simulated bench ({}, {}, {})",
                config.bench.fidelity,
                bench_config.detector.name,
                config.bench.scene
            );
            let bench = OpticalBench::new(bench_config).map_err(|e| invalid("bench", e))?;
            let (modulator, detector) = bench.pair();
            Ok(Devices { modulator: Box::new(modulator), detector: Box::new(detector), description, keep_alive: None })
        }
        (ModulatorKind::Simulated, _) | (_, DetectorKind::Simulated) => Err(RigError::Unavailable {
            what: format!("{:?} modulator with {:?} detector", config.modulator.kind, config.detector.kind),
            why: "a simulated device shares its optics with its simulated partner; use kind = \"simulated\" for both, or hardware (or emulated hardware) for both".to_string(),
        }),
        (ModulatorKind::Dlpc350, _) if config.modulator.mode != ModulatorMode::Video => Err(RigError::Unavailable {
            what: "the DLPC350 in on-the-fly mode".to_string(),
            why: "the LightCrafter 4500 shows patterns from its flash or video port and cannot receive new images over USB, so onepix cannot upload Walsh–Hadamard patterns to it; set [modulator] mode = \"video\" to send them as frames over HDMI, or use a DLPC900 (LightCrafter 6500/9000)".to_string(),
        }),
        (ModulatorKind::Dlpc350, _) => match (config.modulator.transport, config.detector.transport) {
            (Transport::Emulated, Transport::Emulated) => open_emulated_kit(config, size, access),
            (Transport::Usb, Transport::Usb) => open_hardware(config),
            _ => Err(RigError::Unavailable {
                what: "an emulated device next to a real one".to_string(),
                why: "the emulated DMD and DAQ share simulated optics; set transport = \"emulated\" on both, or on neither".to_string(),
            }),
        },
        (ModulatorKind::Dlpc900, DetectorKind::LabjackT7)
            if (config.modulator.transport, config.detector.transport)
                == (Transport::Emulated, Transport::Emulated) =>
        {
            crate::labjack::open_emulated_kit(config, size, access)
        }
        (ModulatorKind::Dlpc900, DetectorKind::Redpitaya)
            if (config.modulator.transport, config.detector.transport)
                == (Transport::Emulated, Transport::Emulated) =>
        {
            crate::redpitaya::open_emulated_kit(config, size, access)
        }
        (ModulatorKind::Dlpc900, _) => match (config.modulator.transport, config.detector.transport) {
            (Transport::Emulated, Transport::Emulated) => open_emulated_kit(config, size, access),
            (Transport::Usb, Transport::Usb) => open_hardware(config),
            _ => Err(RigError::Unavailable {
                what: "an emulated device next to a real one".to_string(),
                why: "the emulated DMD and DAQ share simulated optics; set transport = \"emulated\" on both, or on neither".to_string(),
            }),
        },
    }
}

fn open_emulated_kit(
    config: &Config,
    size: usize,
    access: &FileAccess,
) -> Result<Devices, RigError> {
    if config.detector.kind != DetectorKind::DaqSerial {
        return Err(RigError::Unavailable {
            what: "an emulated USB-bulk DAQ".to_string(),
            why: "the emulated DAQ speaks over a pseudo-terminal; use detector kind = \"daq-serial\" with transport = \"emulated\"".to_string(),
        });
    }
    let bench = bench_config_in(&config.bench, size, access)?;
    let faults = config.detector.emulation;
    for (field, value) in [
        (
            "detector.emulation.corrupt_byte_rate",
            faults.corrupt_byte_rate,
        ),
        (
            "detector.emulation.drop_trigger_rate",
            faults.drop_trigger_rate,
        ),
        (
            "detector.emulation.extra_trigger_rate",
            faults.extra_trigger_rate,
        ),
    ] {
        if !(0.0..=1.0).contains(&value) {
            return Err(invalid(
                field,
                format!("{value} is out of range: allowed 0 ≤ rate ≤ 1"),
            ));
        }
    }
    let stall_s = faults.stall_s.unwrap_or(1.0);
    if !(stall_s > 0.0 && stall_s <= 60.0) {
        return Err(invalid(
            "detector.emulation.stall_s",
            format!("{stall_s} is out of range: allowed 0 < stall_s ≤ 60 seconds"),
        ));
    }
    let m = config.modulator.emulation;
    if m.nack_code == Some(0) {
        return Err(invalid(
            "modulator.emulation.nack_code",
            "0 is out of range: allowed 1..=255 (0 means success)".to_string(),
        ));
    }
    if m.nack_code.is_some() && m.nack_command.is_none() {
        return Err(invalid(
            "modulator.emulation.nack_code",
            "set without nack_command: name the command id to refuse".to_string(),
        ));
    }
    let dlpc350 = config.modulator.kind == ModulatorKind::Dlpc350;
    let mut options = KitOptions {
        // The DLPC350 kit takes only the link and the DAQ side of these options.
        driver: if dlpc350 {
            Dlpc900Config::default()
        } else {
            dlpc900_config(&config.modulator)?
        },
        link: emulated_link(&config.modulator.emulation)?,
        ..KitOptions::default()
    };
    options.daq.faults = DaqFaults {
        corrupt_byte_rate: faults.corrupt_byte_rate,
        drop_trigger_rate: faults.drop_trigger_rate,
        extra_trigger_rate: faults.extra_trigger_rate,
        seed: faults.seed,
    };
    options.daq.stall_after = faults.stall_after;
    options.daq.stall_s = stall_s;
    options.daq.disconnect_after = faults.disconnect_after;
    if dlpc350 {
        return open_emulated_dlpc350_video_kit(config, bench, options);
    }
    if config.modulator.mode == ModulatorMode::Video {
        return open_emulated_video_kit(config, bench, options);
    }
    let kit = EmulatedKit::open(bench, options).map_err(|e| invalid("modulator", e))?;
    for fault in emulation_faults(&m) {
        kit.dmd.inject(fault);
    }
    let EmulatedKit {
        modulator,
        detector,
        dmd,
        daq,
    } = kit;
    Ok(emulated_devices(
        Box::new(modulator),
        Box::new(detector),
        Box::new((dmd, daq)),
        "DLPC900 driver + serial DAQ driver on the emulated kit".to_string(),
        config,
    ))
}

/// An emulated kit's drivers as the rig's devices: `emulators` (the devices behind the
/// drivers) kept running beside them, described as `what` on the configured bench.
fn emulated_devices(
    modulator: Box<dyn Modulator>,
    detector: Box<dyn Detector>,
    emulators: Box<dyn std::any::Any + Send>,
    what: String,
    config: &Config,
) -> Devices {
    Devices {
        modulator,
        detector,
        description: format!("{what} ({}, {})", config.bench.fidelity, config.bench.scene),
        keep_alive: Some(emulators),
    }
}

/// The faults `[modulator.emulation]` asks the emulated controller to show.
fn emulation_faults(e: &ModulatorEmulation) -> Vec<Fault> {
    let mut faults = Vec::new();
    if let Some(command) = e.nack_command {
        faults.push(Fault::Nack {
            command,
            code: e.nack_code.unwrap_or(1),
        });
    }
    if let Some(command) = e.stall_command {
        faults.push(Fault::Stall { command });
    }
    if let Some(reports) = e.disconnect_after {
        faults.push(Fault::DisconnectAfter { reports });
    }
    faults
}

/// `[modulator.video]` as the driver's video settings.
pub fn video_config(v: &VideoSettings) -> Result<VideoConfig, RigError> {
    let mut video = VideoConfig {
        source: match v.source {
            VideoSourceName::Hdmi => VideoSource::Hdmi,
            VideoSourceName::Displayport => VideoSource::DisplayPort,
        },
        ..VideoConfig::default()
    };
    if let Some(frames) = v.frames_per_batch {
        if !(1..=10_000).contains(&frames) {
            return Err(invalid(
                "modulator.video.frames_per_batch",
                format!("{frames} is out of range: allowed 1..=10000"),
            ));
        }
        video.frames_per_batch = frames;
    }
    Ok(video)
}

/// The emulated kit in video-pattern mode: frames over the emulated cable.
fn open_emulated_video_kit(
    config: &Config,
    bench: BenchConfig,
    kit: KitOptions,
) -> Result<Devices, RigError> {
    let v = &config.modulator.video;
    let refresh_hz = v.refresh_hz.unwrap_or(60.0);
    if !(refresh_hz.is_finite() && (1.0..=240.0).contains(&refresh_hz)) {
        return Err(invalid(
            "modulator.video.refresh_hz",
            format!("{refresh_hz} is out of range: allowed 1..=240 Hz"),
        ));
    }
    let options = VideoKitOptions {
        kit,
        video: video_config(v)?,
        refresh_hz,
    };
    let kit = EmulatedVideoKit::open(bench, options).map_err(|e| invalid("modulator", e))?;
    let EmulatedVideoKit {
        modulator,
        detector,
        dmd,
        daq,
    } = kit;
    Ok(emulated_devices(
        Box::new(modulator),
        Box::new(detector),
        Box::new((dmd, daq)),
        format!("DLPC900 driver in video-pattern mode (emulated {refresh_hz} Hz output) + serial DAQ driver on the emulated kit"),
        config,
    ))
}

/// The DLPC350 video-pattern settings `[modulator]` and `[modulator.video]` ask for; the
/// DLPC900-only fields are refused naming themselves.
pub fn dlpc350_video_config(m: &ModulatorConfig) -> Result<Dlpc350VideoConfig, RigError> {
    if m.dmd.is_some() {
        return Err(invalid(
            "modulator.dmd",
            "set for a DLPC350: the LightCrafter 4500's DMD is always the DLP4500; remove it",
        ));
    }
    for (field, set) in [
        ("modulator.trigger_out1", m.trigger_out1.is_some()),
        ("modulator.trigger_out2", m.trigger_out2.is_some()),
        ("modulator.trigger_in1", m.trigger_in1.is_some()),
        ("modulator.trigger_in2", m.trigger_in2.is_some()),
    ] {
        if set {
            return Err(invalid(
                field,
                "a DLPC900 setting: in video-pattern mode the DLPC350 follows the input's VSYNC; remove it",
            ));
        }
    }
    let v = &m.video;
    if v.source != VideoSourceName::Hdmi {
        return Err(invalid(
            "modulator.video.source",
            "\"displayport\" is refused: the LightCrafter 4500's video input is HDMI; allowed \"hdmi\"",
        ));
    }
    let mut video = Dlpc350VideoConfig {
        leds: m.illumination.led_bits(),
        ..Dlpc350VideoConfig::default()
    };
    if let Some(frames) = v.frames_per_batch {
        if !(1..=DLPC350_MAX_FRAMES).contains(&frames) {
            return Err(invalid(
                "modulator.video.frames_per_batch",
                format!(
                    "{frames} is out of range: allowed 1..={DLPC350_MAX_FRAMES} on a DLPC350 (its 128-entry LUT holds {DLPC350_MAX_FRAMES} frames of 24 patterns)"
                ),
            ));
        }
        video.frames_per_batch = frames;
    }
    if let Some(ms) = m.timeout_ms {
        modulator_timeout(Some(ms))?;
    }
    Ok(video)
}

/// The emulated LightCrafter 4500 in video-pattern mode: frames over the emulated HDMI cable.
fn open_emulated_dlpc350_video_kit(
    config: &Config,
    bench: BenchConfig,
    kit: KitOptions,
) -> Result<Devices, RigError> {
    let m = &config.modulator;
    let refresh_hz = m.video.refresh_hz.unwrap_or(60.0);
    if !(refresh_hz.is_finite() && (1.0..=120.0).contains(&refresh_hz)) {
        return Err(invalid(
            "modulator.video.refresh_hz",
            format!("{refresh_hz} is out of range: allowed 1..=120 Hz on a DLPC350"),
        ));
    }
    let options = Dlpc350VideoKitOptions {
        link: kit.link,
        daq: kit.daq,
        tia_gain_v_per_a: kit.tia_gain_v_per_a,
        video: dlpc350_video_config(m)?,
        refresh_hz,
    };
    let kit = EmulatedDlpc350VideoKit::open(bench, options).map_err(|e| invalid("modulator", e))?;
    for fault in emulation_faults(&m.emulation) {
        kit.dmd.inject_fault(fault);
    }
    let EmulatedDlpc350VideoKit {
        modulator,
        detector,
        dmd,
        daq,
    } = kit;
    Ok(emulated_devices(
        Box::new(modulator),
        Box::new(detector),
        Box::new((dmd, daq)),
        format!("DLPC350 driver in video-pattern mode (emulated {refresh_hz} Hz output) + serial DAQ driver on the emulated LightCrafter 4500 kit"),
        config,
    ))
}

/// The link model `[modulator.emulation]` asks for between the driver and the emulated
/// controller.
pub fn emulated_link(e: &ModulatorEmulation) -> Result<LinkModel, RigError> {
    let mut model = match e.link {
        EmulatedLink::None => LinkModel::NONE,
        EmulatedLink::UsbFsHid => LinkModel::USB_FS_HID,
    };
    match (e.reply_latency_us, e.link) {
        (None, _) => {}
        (Some(us), EmulatedLink::UsbFsHid) if us <= 100_000 => {
            model.reply_latency = std::time::Duration::from_micros(us);
        }
        (Some(us), EmulatedLink::UsbFsHid) => {
            return Err(invalid(
                "modulator.emulation.reply_latency_us",
                format!("{us} is out of range: allowed 0..=100000 µs"),
            ))
        }
        (Some(_), EmulatedLink::None) => {
            return Err(invalid(
                "modulator.emulation.reply_latency_us",
                "set without a link model: add link = \"usb-fs-hid\"",
            ))
        }
    }
    Ok(model)
}

/// The trigger settings of `[modulator]`, checked against DLPU018's ranges.
fn dlpc900_triggers(m: &ModulatorConfig) -> Result<Triggers, RigError> {
    fn int<T: TryFrom<i64>>(field: &str, v: i64, allowed: &str) -> Result<T, RigError> {
        T::try_from(v)
            .map_err(|_| invalid(field, format!("{v} is out of range: allowed {allowed}")))
    }
    let out = |name: &str, t: Option<TriggerOutSettings>| -> Result<TriggerOut, RigError> {
        let t = t.unwrap_or_default();
        let field = |f: &str| format!("modulator.{name}.{f}");
        Ok(TriggerOut {
            invert: t.invert,
            rising_delay_us: int(
                &field("rising_delay_us"),
                t.rising_delay_us,
                "-20..=20000 µs",
            )?,
            falling_delay_us: int(
                &field("falling_delay_us"),
                t.falling_delay_us,
                "-20..=20000 µs",
            )?,
        })
    };
    let triggers = Triggers {
        out1: out("trigger_out1", m.trigger_out1)?,
        out2: out("trigger_out2", m.trigger_out2)?,
        in1_delay_us: int(
            "modulator.trigger_in1.delay_us",
            m.trigger_in1.unwrap_or_default().delay_us,
            "105..=65535 µs",
        )?,
        in2_invert: m.trigger_in2.unwrap_or_default().invert,
    };
    // One reading of the ranges: the driver's, its field names under `modulator.`.
    triggers
        .validate(MIN_EXPOSURE_US as u16)
        .map_err(|e| match e {
            DlpcError::InvalidConfiguration {
                field,
                value,
                allowed,
            } => invalid(
                &format!("modulator.{field}"),
                format!("{value} is out of range: allowed {allowed}"),
            ),
            other => invalid("modulator", other),
        })?;
    Ok(triggers)
}

/// The DLPC900 driver settings `[modulator]` asks for.
pub fn dlpc900_config(m: &ModulatorConfig) -> Result<Dlpc900Config, RigError> {
    let defaults = Dlpc900Config::default();
    let timeout = modulator_timeout(m.timeout_ms)?.unwrap_or(defaults.timeout);
    let dmd = match m.dmd {
        None | Some(DmdName::Dlp6500) => DmdModel::Dlp6500,
        Some(DmdName::Dlp9000) => DmdModel::Dlp9000,
        Some(DmdName::Dlp670S) => DmdModel::Dlp670S,
        Some(DmdName::Dlp5500) => DmdModel::Dlp5500,
        Some(DmdName::Dlp500Yx) => {
            let why = REFUSED_DMDS
                .iter()
                .find(|(_, name, _)| *name == "DLP500YX")
                .map_or("not supported", |(_, _, why)| why);
            return Err(invalid(
                "modulator.dmd",
                format!("\"dlp500yx\" is refused: {why}"),
            ));
        }
    };
    Ok(Dlpc900Config {
        dmd,
        triggers: dlpc900_triggers(m)?,
        detect_dmd: m.dmd.is_none(),
        timeout,
        leds: m.illumination.led_bits(),
        line_ends: match m.erle_line_ends {
            ErleLineEnds::Implicit => LineEnds::Implicit,
            ErleLineEnds::Marked => LineEnds::Marked,
        },
        ..defaults
    })
}

/// `[modulator] timeout_ms` as a duration, checked (`None`: the driver's default).
fn modulator_timeout(ms: Option<u64>) -> Result<Option<std::time::Duration>, RigError> {
    match ms {
        None => Ok(None),
        Some(ms) if (1..=60_000).contains(&ms) => Ok(Some(std::time::Duration::from_millis(ms))),
        Some(ms) => Err(invalid(
            "modulator.timeout_ms",
            format!("{ms} is out of range: allowed 1..=60000"),
        )),
    }
}

/// The output a real controller's video-pattern mode presents on: the X11 window of
/// `[modulator.video] display`, or the DRM/KMS connector of `output` the process owns.
fn open_video_output(m: &ModulatorConfig) -> Result<Box<dyn FrameOutput>, RigError> {
    match (&m.video.display, &m.video.output) {
        (Some(display), _) => Ok(Box::new(WindowOutput::open(display).map_err(|e| {
            invalid("modulator.video.display", e.to_string())
        })?)),
        (None, Some(connector)) => {
            let refresh_hz = match m.video.refresh_hz {
                Some(hz) if !(hz.is_finite() && (1.0..=240.0).contains(&hz)) => {
                    return Err(invalid(
                        "modulator.video.refresh_hz",
                        format!("{hz} is out of range: allowed 1..=240 Hz"),
                    ))
                }
                other => other,
            };
            Ok(Box::new(
                KmsOutput::open(
                    connector,
                    m.video.device.as_deref().map(Path::new),
                    refresh_hz,
                )
                .map_err(|e| invalid("modulator.video.output", e.to_string()))?,
            ))
        }
        (None, None) => Err(invalid(
            "modulator.video",
            "video-pattern mode on real hardware needs output = \"HDMI-A-1\" (a DRM/KMS connector the daemon owns) or display = \":0\" (a window on a desktop)",
        )),
    }
}

/// A real LightCrafter 4500 in video-pattern mode: the window output first (the controller
/// locks to its frames), then the controller over USB.
fn open_dlpc350_hardware(m: &ModulatorConfig) -> Result<Box<dyn Modulator>, RigError> {
    let video = dlpc350_video_config(m)?;
    let output = open_video_output(m)?;
    let timeout = modulator_timeout(m.timeout_ms)?.unwrap_or(DEFAULT_TIMEOUT);
    let transport = match &m.path {
        Some(path) => HidapiTransport::open_path(path),
        None => HidapiTransport::open(m.vid.unwrap_or(TI_VID), m.pid.unwrap_or(DLPC350_PID)),
    };
    let dlpc = transport
        .map_err(|source| DlpcError::Transport {
            command: "open",
            source,
        })
        .and_then(|t| Dlpc350::new(t, timeout))
        .map_err(|e| invalid("modulator", format!("cannot open the DLPC350: {e}")))?;
    let video = Dlpc350Video::new(dlpc, output, video).map_err(|e| {
        invalid(
            "modulator",
            format!("cannot set the DLPC350 up for video: {e}"),
        )
    })?;
    Ok(Box::new(video))
}

fn open_hardware(config: &Config) -> Result<Devices, RigError> {
    let m = &config.modulator;
    let (modulator, name) = if m.kind == ModulatorKind::Dlpc350 {
        (open_dlpc350_hardware(m)?, "DLPC350")
    } else {
        (open_dlpc900_hardware(m)?, "DLPC900")
    };
    open_hardware_detector(config, modulator, name)
}

/// A real DLPC900, in video-pattern mode on a window output when `mode = "video"`.
fn open_dlpc900_hardware(m: &ModulatorConfig) -> Result<Box<dyn Modulator>, RigError> {
    // Video mode needs its output before the controller: the setup shows frames on it.
    let output = match m.mode {
        ModulatorMode::Video => Some(open_video_output(m)?),
        ModulatorMode::OnTheFly => None,
    };
    let dlp_config = dlpc900_config(m)?;
    let modulator = match &m.path {
        Some(path) => Dlpc900::open_usb_path(path, dlp_config),
        None => HidapiTransport::open(m.vid.unwrap_or(TI_VID), m.pid.unwrap_or(DLPC900_PID))
            .map_err(|source| DlpcError::Transport {
                command: "open",
                source,
            })
            .and_then(|t| Dlpc900::new(t, dlp_config)),
    }
    .map_err(|e| invalid("modulator", format!("cannot open the DLPC900: {e}")))?;
    let modulator: Box<dyn Modulator> = match output {
        Some(output) => Box::new(
            Dlpc900Video::new(modulator, output, video_config(&m.video)?).map_err(|e| {
                invalid(
                    "modulator",
                    format!("cannot set the DLPC900 up for video: {e}"),
                )
            })?,
        ),
        None => Box::new(modulator),
    };
    Ok(modulator)
}

/// The real DAQ next to a real controller `name`.
fn open_hardware_detector(
    config: &Config,
    modulator: Box<dyn Modulator>,
    name: &str,
) -> Result<Devices, RigError> {
    let d = &config.detector;
    let detector: Box<dyn Detector> = match d.kind {
        DetectorKind::DaqSerial => {
            let path = d.path.as_deref().ok_or_else(|| {
                invalid(
                    "detector.path",
                    "a serial DAQ needs path = \"/dev/ttyACM0\" (see `onepix devices`)",
                )
            })?;
            let transport = SerialTransport::open(path)
                .map_err(|e| invalid("detector.path", format!("cannot open {path}: {e}")))?;
            Box::new(DaqDetector::open(transport).map_err(|e| invalid("detector", e))?)
        }
        DetectorKind::DaqUsb => {
            let (Some(vid), Some(pid)) = (d.vid, d.pid) else {
                return Err(invalid("detector.vid", "a USB-bulk DAQ needs vid and pid"));
            };
            let transport = UsbBulkTransport::open(UsbSelector {
                vid,
                pid,
                interface: None,
            })
            .map_err(|e| {
                invalid(
                    "detector",
                    format!("cannot open USB device {vid:04x}:{pid:04x}: {e}"),
                )
            })?;
            Box::new(DaqDetector::open(transport).map_err(|e| invalid("detector", e))?)
        }
        DetectorKind::LabjackT7 => Box::new(crate::labjack::open_t7(d)?),
        DetectorKind::Redpitaya => Box::new(crate::redpitaya::open_redpitaya(d)?),
        DetectorKind::Simulated => {
            return Err(invalid(
                "detector.kind",
                format!("a real {name} needs a real DAQ (daq-serial or daq-usb)"),
            ))
        }
    };
    Ok(Devices {
        modulator,
        detector,
        description: format!("{name} over USB with {:?} DAQ", d.kind),
        keep_alive: None,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn default_config_opens_the_simulated_pair() {
        let devices = open_devices(&Config::default(), 16, Path::new(".")).unwrap();
        assert_eq!(
            devices.modulator.describe().pattern_memory,
            onepix_sim::bench::DEFAULT_PATTERN_MEMORY
        );
        assert!(devices.description.contains("simulated bench"));
    }

    #[test]
    fn bad_bench_values_name_the_field() {
        let mut config = Config::default();
        config.bench.source_power_w = -1.0;
        let err = open_devices(&config, 16, Path::new("."))
            .err()
            .unwrap()
            .to_string();
        assert!(err.contains("source_power_w"), "{err}");
        let mut config = Config::default();
        config.bench.scene = "phantom:nope".into();
        let err = open_devices(&config, 16, Path::new("."))
            .err()
            .unwrap()
            .to_string();
        assert!(err.contains("bench.scene"), "{err}");
    }

    #[test]
    fn photodiode_from_a_file_relative_to_the_config() {
        let dir = tempfile::tempdir().unwrap();
        std::fs::write(
            dir.path().join("pd.toml"),
            include_str!("../../onepix-physics/src/data/det36a.toml"),
        )
        .unwrap();
        std::fs::write(
            dir.path().join("det36a_responsivity.csv"),
            include_str!("../../onepix-physics/src/data/det36a_responsivity.csv"),
        )
        .unwrap();
        let spec = load_photodiode("pd.toml", dir.path()).unwrap();
        assert_eq!(spec, DetectorSpec::builtin("det36a").unwrap());
        assert!(load_photodiode("missing.toml", dir.path()).is_err());
    }

    #[test]
    fn triggers_and_links_from_toml_out_of_range_values_name_their_field() {
        let toml = r#"
            [modulator]
            kind = "dlpc900"
            trigger_out1 = { invert = true, rising_delay_us = -20, falling_delay_us = 20000 }
            trigger_out2 = { rising_delay_us = 7 }
            trigger_in1 = { delay_us = 300 }
            trigger_in2 = { invert = true }
            [modulator.emulation]
            link = "usb-fs-hid"
        "#;
        let config = Config::from_toml_str(toml, "t").unwrap();
        let c = dlpc900_config(&config.modulator).unwrap();
        assert_eq!(
            c.triggers,
            Triggers {
                out1: TriggerOut {
                    invert: true,
                    rising_delay_us: -20,
                    falling_delay_us: 20_000
                },
                out2: TriggerOut {
                    invert: false,
                    rising_delay_us: 7,
                    falling_delay_us: 0
                },
                in1_delay_us: 300,
                in2_invert: true,
            }
        );
        assert_eq!(
            emulated_link(&config.modulator.emulation).unwrap(),
            LinkModel::USB_FS_HID
        );
        assert_eq!(
            dlpc900_config(&Config::default().modulator)
                .unwrap()
                .triggers,
            Triggers::default()
        );
        for (bad, field) in [
            (
                "trigger_out1 = { rising_delay_us = -21 }",
                "modulator.trigger_out1.rising_delay_us",
            ),
            (
                "trigger_out2 = { falling_delay_us = 20001 }",
                "modulator.trigger_out2.falling_delay_us",
            ),
            (
                "trigger_out2 = { falling_delay_us = 99999999 }",
                "modulator.trigger_out2.falling_delay_us",
            ),
            (
                "trigger_in1 = { delay_us = 50 }",
                "modulator.trigger_in1.delay_us",
            ),
            (
                "trigger_in1 = { delay_us = 70000 }",
                "modulator.trigger_in1.delay_us",
            ),
        ] {
            let config = Config::from_toml_str(&format!("[modulator]\n{bad}\n"), "t").unwrap();
            let err = dlpc900_config(&config.modulator).err().unwrap().to_string();
            assert!(
                err.contains(field) && err.contains("allowed"),
                "{bad}: {err}"
            );
        }
        let mut e = config.modulator.emulation;
        e.reply_latency_us = Some(100_001);
        let err = emulated_link(&e).err().unwrap().to_string();
        assert!(
            err.contains("modulator.emulation.reply_latency_us") && err.contains("100000"),
            "{err}"
        );
        e.link = EmulatedLink::None;
        e.reply_latency_us = Some(10);
        let err = emulated_link(&e).err().unwrap().to_string();
        assert!(err.contains("usb-fs-hid"), "{err}");
    }

    #[test]
    fn each_dlpc900_dmd_is_named_in_toml_and_the_dlp500yx_is_refused_with_its_reason() {
        for (name, dmd) in [
            ("dlp6500", DmdModel::Dlp6500),
            ("dlp9000", DmdModel::Dlp9000),
            ("dlp670s", DmdModel::Dlp670S),
            ("dlp5500", DmdModel::Dlp5500),
        ] {
            let config =
                Config::from_toml_str(&format!("[modulator]\ndmd = \"{name}\"\n"), "t").unwrap();
            assert_eq!(dlpc900_config(&config.modulator).unwrap().dmd, dmd);
        }
        let config = Config::from_toml_str("[modulator]\ndmd = \"dlp500yx\"\n", "t").unwrap();
        let err = dlpc900_config(&config.modulator).err().unwrap().to_string();
        assert!(
            err.contains("modulator.dmd") && err.contains("DLPS193"),
            "{err}"
        );
    }

    #[test]
    fn the_dlpc900_settings_come_from_the_modulator_table() {
        let toml = r#"
            [modulator]
            kind = "dlpc900"
            dmd = "dlp9000"
            timeout_ms = 500
            illumination = "green"
            erle_line_ends = "marked"
        "#;
        let config = Config::from_toml_str(toml, "t").unwrap();
        let c = dlpc900_config(&config.modulator).unwrap();
        assert_eq!(c.dmd, DmdModel::Dlp9000);
        assert!(!c.detect_dmd);
        assert_eq!(c.timeout, std::time::Duration::from_millis(500));
        assert_eq!(c.leds, 2);
        assert_eq!(c.line_ends, LineEnds::Marked);
        // Unset: the controller's own report decides the DMD; defaults elsewhere.
        let c = dlpc900_config(&Config::default().modulator).unwrap();
        assert!(c.detect_dmd);
        assert_eq!((c.leds, c.line_ends), (7, LineEnds::Implicit));
        let mut config = Config::default();
        config.modulator.timeout_ms = Some(0);
        let err = dlpc900_config(&config.modulator).err().unwrap().to_string();
        assert!(err.contains("modulator.timeout_ms"), "{err}");
        assert!(Config::from_toml_str("[modulator]\ndmd = \"dlp1234\"\n", "t").is_err());
    }

    #[test]
    fn mixed_simulated_and_hardware_is_refused() {
        let mut config = Config::default();
        config.detector.kind = DetectorKind::DaqSerial;
        assert!(matches!(
            open_devices(&config, 16, Path::new(".")),
            Err(RigError::Unavailable { .. })
        ));
    }

    #[test]
    fn emulated_kit_opens_the_real_drivers() {
        let config =
            Config::from_toml_str(include_str!("../../../deploy/emulated-kit.toml"), "kit")
                .unwrap();
        let devices = open_devices(&config, 32, Path::new(".")).unwrap();
        assert!(
            devices.modulator.describe().model.contains("DLPC900"),
            "{:?}",
            devices.modulator.describe()
        );
        assert_eq!(devices.modulator.describe().pattern_memory, 400);
        assert_eq!(
            devices.detector.describe().unit,
            onepix_core::SampleUnit::Volt
        );
        assert!(devices.keep_alive.is_some());
    }

    #[test]
    fn dlpc350_and_half_emulated_rigs_are_refused_with_reasons() {
        let mut config =
            Config::from_toml_str(include_str!("../../../deploy/emulated-kit.toml"), "kit")
                .unwrap();
        config.detector.emulation.drop_trigger_rate = 1.5;
        let err = open_devices(&config, 32, Path::new("."))
            .err()
            .unwrap()
            .to_string();
        assert!(err.contains("drop_trigger_rate"), "{err}");
        config.detector.emulation.drop_trigger_rate = 0.0;
        config.detector.transport = Transport::Usb;
        let err = open_devices(&config, 32, Path::new("."))
            .err()
            .unwrap()
            .to_string();
        assert!(err.contains("emulated"), "{err}");
        config.modulator.kind = ModulatorKind::Dlpc350;
        let err = open_devices(&config, 32, Path::new("."))
            .err()
            .unwrap()
            .to_string();
        assert!(err.contains("DLPC350"), "{err}");
    }

    #[test]
    fn every_emulation_fault_is_reachable_from_toml_and_checked() {
        let base = include_str!("../../../deploy/emulated-kit.toml");
        let text = base.replace(
            "drop_trigger_rate = 0.0\nextra_trigger_rate = 0.0",
            "drop_trigger_rate = 0.01\nextra_trigger_rate = 0.001\nstall_after = 5000\n\
             stall_s = 0.5\ndisconnect_after = 100000",
        ) + "\n[modulator.emulation]\nnack_command = 0x1A34\nnack_code = 2\n\
             stall_command = 0x1A24\ndisconnect_after = 9999\n";
        let config = Config::from_toml_str(&text, "kit").unwrap();
        let d = config.detector.emulation;
        assert_eq!(
            (
                d.drop_trigger_rate,
                d.extra_trigger_rate,
                d.stall_after,
                d.stall_s
            ),
            (0.01, 0.001, Some(5000), Some(0.5))
        );
        assert_eq!(d.disconnect_after, Some(100_000));
        let m = config.modulator.emulation;
        assert_eq!(
            (
                m.nack_command,
                m.nack_code,
                m.stall_command,
                m.disconnect_after
            ),
            (Some(0x1A34), Some(2), Some(0x1A24), Some(9999))
        );
        for (field, bad) in [
            ("extra_trigger_rate", "extra_trigger_rate = -0.1"),
            ("corrupt_byte_rate", "corrupt_byte_rate = 2"),
            ("stall_s", "stall_s = 0"),
        ] {
            let key = bad.split(' ').next().unwrap_or_default();
            let text = base
                .lines()
                .filter(|l| !l.starts_with(&format!("{key} ")))
                .collect::<Vec<_>>()
                .join("\n")
                .replace(
                    "[detector.emulation]",
                    &format!("[detector.emulation]\n{bad}"),
                );
            let config = Config::from_toml_str(&text, "kit").unwrap();
            let err = open_devices(&config, 32, Path::new("."))
                .err()
                .unwrap()
                .to_string();
            assert!(
                err.contains(&format!("detector.emulation.{field}")),
                "{err}"
            );
            assert!(err.contains("allowed"), "{err}");
        }
        let text = base.to_owned() + "\n[modulator.emulation]\nnack_code = 3\n";
        let config = Config::from_toml_str(&text, "kit").unwrap();
        let err = open_devices(&config, 32, Path::new("."))
            .err()
            .unwrap()
            .to_string();
        assert!(err.contains("modulator.emulation.nack_code"), "{err}");
    }

    /// `mode = "video"` on the emulated kit opens the DLPC900 driver in video-pattern mode
    /// over the emulated cable; bad video values name their field; on real hardware the
    /// configured output (a DRM/KMS connector or an X display) opens first and its failure
    /// names the field.
    #[test]
    fn video_mode_opens_the_video_kit_and_checks_its_fields() {
        let base = include_str!("../../../deploy/emulated-kit.toml");
        let text = format!(
            "{base}\n[modulator.video]\nsource = \"displayport\"\nrefresh_hz = 120\nframes_per_batch = 4\n"
        )
        .replace(
            "kind = \"dlpc900\"\ntransport = \"emulated\"",
            "kind = \"dlpc900\"\ntransport = \"emulated\"\nmode = \"video\"",
        );
        let config = Config::from_toml_str(&text, "kit").unwrap();
        assert_eq!(config.modulator.mode, ModulatorMode::Video);
        let devices = open_devices(&config, 8, Path::new(".")).unwrap();
        let info = devices.modulator.describe();
        assert!(info.model.contains("video-pattern"), "{}", info.model);
        assert!(info.model.contains("120 Hz"), "{}", info.model);
        assert_eq!(info.pattern_memory, 96);
        assert!(devices.description.contains("video-pattern"));
        drop(devices);
        let mut bad = config.clone();
        bad.modulator.video.refresh_hz = Some(500.0);
        let err = open_devices(&bad, 8, Path::new("."))
            .err()
            .unwrap()
            .to_string();
        assert!(
            err.contains("modulator.video.refresh_hz") && err.contains("1..=240"),
            "{err}"
        );
        let mut bad = config.clone();
        bad.modulator.video.frames_per_batch = Some(0);
        let err = open_devices(&bad, 8, Path::new("."))
            .err()
            .unwrap()
            .to_string();
        assert!(err.contains("modulator.video.frames_per_batch"), "{err}");
        let mut real = config;
        real.modulator.transport = Transport::Usb;
        real.detector.transport = Transport::Usb;
        // Neither output nor display: the field says what to set.
        let err = open_devices(&real, 8, Path::new("."))
            .err()
            .unwrap()
            .to_string();
        assert!(
            err.contains("modulator.video") && err.contains("output = \"HDMI-A-1\""),
            "{err}"
        );
        // A DRM/KMS connector: opened before the controller, so with no DRM device (CI, this
        // machine) the KMS open fails naming the field, the connector and the device.
        real.modulator.video.output = Some("HDMI-A-1".into());
        real.modulator.video.device = Some("/nonexistent/dri/card0".into());
        let err = open_devices(&real, 8, Path::new("."))
            .err()
            .unwrap()
            .to_string();
        assert!(
            err.contains("modulator.video.output")
                && err.contains("output HDMI-A-1: cannot open /nonexistent/dri/card0"),
            "{err}"
        );
        real.modulator.video.device = None;
        let err = open_devices(&real, 8, Path::new("."))
            .err()
            .unwrap()
            .to_string();
        assert!(
            err.contains("modulator.video.output") && err.contains("HDMI-A-1"),
            "{err}"
        );
        if !Path::new(onepix_display::kms::DRI_DIR).exists() {
            assert!(err.contains("no DRM device"), "{err}");
        }
        real.modulator.video.refresh_hz = Some(500.0);
        let err = open_devices(&real, 8, Path::new("."))
            .err()
            .unwrap()
            .to_string();
        assert!(err.contains("modulator.video.refresh_hz"), "{err}");
        real.modulator.video.refresh_hz = Some(120.0);
        // A window on a display that is not there fails naming the field.
        real.modulator.video.display = Some(":1234567".into());
        let err = open_devices(&real, 8, Path::new("."))
            .err()
            .unwrap()
            .to_string();
        assert!(err.contains("modulator.video.display"), "{err}");
    }

    /// `kind = "dlpc350"`, `mode = "video"` on the emulated kit opens the DLPC350 driver in
    /// video-pattern mode over the emulated HDMI cable; bad video values and DLPC900-only
    /// fields name themselves; on-the-fly mode keeps its refusal; real hardware needs a window.
    #[test]
    fn dlpc350_video_mode_opens_the_lightcrafter_4500_kit_and_checks_its_fields() {
        let base = include_str!("../../../deploy/emulated-kit.toml");
        let text = format!("{base}\n[modulator.video]\nrefresh_hz = 120\nframes_per_batch = 2\n")
            .replace(
                "kind = \"dlpc900\"\ntransport = \"emulated\"",
                "kind = \"dlpc350\"\ntransport = \"emulated\"\nmode = \"video\"",
            );
        let config = Config::from_toml_str(&text, "kit").unwrap();
        assert_eq!(config.modulator.kind, ModulatorKind::Dlpc350);
        let devices = open_devices(&config, 8, Path::new(".")).unwrap();
        let info = devices.modulator.describe();
        assert!(
            info.model.contains("DLPC350") && info.model.contains("video-pattern"),
            "{}",
            info.model
        );
        assert!(info.model.contains("120 Hz"), "{}", info.model);
        assert_eq!((info.columns, info.rows), (912, 570));
        assert_eq!(info.pattern_memory, 48);
        assert!(devices.description.contains("LightCrafter 4500"));
        // The opened driver shows a batch: 48 patterns, two frames at the engine's placement.
        let mut modulator = devices.modulator;
        let batch = onepix_core::PatternBatch {
            size: 8,
            patterns: (0..48u32)
                .map(|k| onepix_core::Pattern::Walsh {
                    index: k,
                    polarity: onepix_core::Polarity::Positive,
                })
                .collect(),
            placement: onepix_core::Placement::centred(8, info.columns, info.rows).unwrap(),
        };
        modulator.load(&batch).unwrap();
        modulator
            .start(&onepix_core::SequenceTiming {
                exposure_s: 345e-6,
                dark_time_s: 0.0,
                trigger: onepix_core::TriggerMode::Internal,
            })
            .unwrap();
        assert_eq!(modulator.last_run_report().shown_as_loaded, None);
        drop((modulator, devices.detector, devices.keep_alive));
        let err = |c: &Config| {
            open_devices(c, 8, Path::new("."))
                .err()
                .unwrap()
                .to_string()
        };
        let mut bad = config.clone();
        bad.modulator.video.refresh_hz = Some(144.0);
        let e = err(&bad);
        assert!(
            e.contains("modulator.video.refresh_hz") && e.contains("1..=120"),
            "{e}"
        );
        let mut bad = config.clone();
        bad.modulator.video.frames_per_batch = Some(6);
        let e = err(&bad);
        assert!(
            e.contains("modulator.video.frames_per_batch") && e.contains("1..=5"),
            "{e}"
        );
        let mut bad = config.clone();
        bad.modulator.video.source = VideoSourceName::Displayport;
        let e = err(&bad);
        assert!(
            e.contains("modulator.video.source") && e.contains("hdmi"),
            "{e}"
        );
        let mut bad = config.clone();
        bad.modulator.dmd = Some(DmdName::Dlp6500);
        assert!(err(&bad).contains("modulator.dmd"));
        let mut bad = config.clone();
        bad.modulator.trigger_in1 = Some(Default::default());
        assert!(err(&bad).contains("modulator.trigger_in1"));
        let mut bad = config.clone();
        bad.modulator.timeout_ms = Some(0);
        assert!(err(&bad).contains("modulator.timeout_ms"));
        // On-the-fly mode on a DLPC350 is still refused, pointing at video mode.
        let mut otf = config.clone();
        otf.modulator.mode = ModulatorMode::OnTheFly;
        let e = err(&otf);
        assert!(
            e.contains("DLPC350") && e.contains("mode = \"video\""),
            "{e}"
        );
        // Real hardware: no window, the reason; a display that is not there, the field.
        let mut real = config;
        real.modulator.transport = Transport::Usb;
        real.detector.transport = Transport::Usb;
        let e = err(&real);
        assert!(e.contains("video-pattern mode on real hardware"), "{e}");
        real.modulator.video.display = Some(":1234567".into());
        assert!(err(&real).contains("modulator.video.display"));
        real.detector.transport = Transport::Emulated;
        assert!(err(&real).contains("emulated"));
    }
}
