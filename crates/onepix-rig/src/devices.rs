//! Opening the configured devices for a plan.

use crate::config::{BenchSettings, Config, DetectorKind, ModulatorKind};
use onepix_core::{Detector, Modulator};
use onepix_physics::DetectorSpec;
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

/// Resolve a photodiode: a built-in name or a detector TOML file (a relative path, and the
/// responsivity CSV it names, are taken relative to `base_dir`).
pub fn load_photodiode(name_or_path: &str, base_dir: &Path) -> Result<DetectorSpec, RigError> {
    if let Ok(spec) = DetectorSpec::builtin(name_or_path) {
        return Ok(spec);
    }
    let path = base_dir.join(name_or_path);
    if !path.is_file() {
        return Err(invalid(
            "detector",
            format!(
                "{name_or_path} is not a built-in detector ({}) and no such file",
                DetectorSpec::builtin_names().join(", ")
            ),
        ));
    }
    let text = std::fs::read_to_string(&path)
        .map_err(|e| invalid("detector", format!("cannot read {}: {e}", path.display())))?;
    let dir = path.parent().unwrap_or(base_dir).to_path_buf();
    let mut read_csv = |name: &str| -> Result<String, String> {
        let csv = dir.join(name);
        std::fs::read_to_string(&csv).map_err(|e| format!("cannot read {}: {e}", csv.display()))
    };
    DetectorSpec::from_toml_str(&text, &mut read_csv)
        .map_err(|e| invalid("detector", format!("{}: {e}", path.display())))
}

/// The simulated bench of `[bench]` for an N×N plan (scene and photodiode paths relative to `base_dir`).
pub fn bench_config(
    settings: &BenchSettings,
    size: usize,
    base_dir: &Path,
) -> Result<BenchConfig, RigError> {
    let scene_spec = if settings.scene.starts_with("phantom:") {
        settings.scene.clone()
    } else {
        base_dir.join(&settings.scene).display().to_string()
    };
    let scene = Scene::from_spec(&scene_spec, size).map_err(|e| invalid("bench.scene", e))?;
    let photodiode = load_photodiode(&settings.photodiode, base_dir)
        .map_err(|e| invalid("bench.photodiode", e))?;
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

/// Open the configured modulator + detector for an N×N plan.
pub fn open_devices(config: &Config, size: usize, base_dir: &Path) -> Result<Devices, RigError> {
    match (config.modulator.kind, config.detector.kind) {
        (ModulatorKind::Simulated, DetectorKind::Simulated) => {
            let bench_config = bench_config(&config.bench, size, base_dir)?;
            let description = format!(
                "simulated bench ({}, {}, {})",
                config.bench.fidelity,
                bench_config.detector.name,
                config.bench.scene
            );
            let bench = OpticalBench::new(bench_config).map_err(|e| invalid("bench", e))?;
            let (modulator, detector) = bench.pair();
            Ok(Devices { modulator: Box::new(modulator), detector: Box::new(detector), description })
        }
        (ModulatorKind::Simulated, _) | (_, DetectorKind::Simulated) => Err(RigError::Unavailable {
            what: format!("{:?} modulator with {:?} detector", config.modulator.kind, config.detector.kind),
            why: "a simulated device shares its optics with its simulated partner; use kind = \"simulated\" for both, or hardware (or emulated hardware) for both".to_string(),
        }),
        (modulator, detector) => Err(RigError::Unavailable {
            what: format!("{modulator:?} modulator with {detector:?} detector"),
            why: "the hardware drivers are not wired into the rig yet; use kind = \"simulated\"".to_string(),
        }),
    }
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
    fn mixed_simulated_and_hardware_is_refused() {
        let mut config = Config::default();
        config.detector.kind = DetectorKind::DaqSerial;
        assert!(matches!(
            open_devices(&config, 16, Path::new(".")),
            Err(RigError::Unavailable { .. })
        ));
    }
}
