//! `onepix simulate`: a whole simulated acquisition through the Modulator/Detector traits.

use super::db_json;
use crate::cli::{FidelityArg, SimulateArgs};
use crate::error::{input, CliError};
use crate::{input as read, output};
use onepix_core::reconstruct::Capture;
use onepix_rig::{bench_config, BenchSettings};
use onepix_sim::{simulate, Extras, Fidelity, SimulationPlan};
use std::path::Path;
use std::time::Instant;

fn fidelity(arg: FidelityArg) -> Fidelity {
    match arg {
        FidelityArg::Paper => Fidelity::Paper,
        FidelityArg::Fast => Fidelity::Fast,
        FidelityArg::Photon => Fidelity::Photon,
        FidelityArg::Auto => Fidelity::Auto,
        FidelityArg::Noiseless => Fidelity::Noiseless,
    }
}

fn load_extras(args: &SimulateArgs) -> Result<Extras, CliError> {
    let Some(path) = &args.extras else {
        return Ok(Extras::default());
    };
    let text = std::fs::read_to_string(path)
        .map_err(|e| input(format!("cannot read extras file {}: {e}", path.display())))?;
    let extras: Extras =
        toml::from_str(&text).map_err(|e| input(format!("extras file {}: {e}", path.display())))?;
    extras
        .validate()
        .map_err(|e| input(format!("extras file {}: {e}", path.display())))?;
    Ok(extras)
}

/// Run the verb.
pub fn run(args: &SimulateArgs) -> Result<(), CliError> {
    let started = Instant::now();
    read::check_size(args.size)?;
    let n = args.size;
    if args.averages == 0 || args.averages > 1_000_000 {
        return Err(input(format!(
            "--averages {} is out of range: allowed 1..=1000000",
            args.averages
        )));
    }
    let ordering = read::load_ordering(&args.ordering, n)?;
    let settings = BenchSettings {
        scene: args.scene.clone(),
        photodiode: args.detector.clone(),
        source_power_w: args.power_w,
        wavelength_m: args.wavelength_m,
        temperature_k: args.temperature_k,
        fidelity: fidelity(args.fidelity),
        seed: args.seed,
        real_time: args.real_time,
        pattern_memory: None,
        extras: load_extras(args)?,
    };
    let config = bench_config(&settings, n, Path::new(".")).map_err(input)?;
    let capture = if args.single_ended {
        Capture::SingleEnded
    } else {
        Capture::Differential
    };
    let plan = SimulationPlan {
        size: n,
        ordering: ordering.clone(),
        ratio: args.ratio,
        capture,
        averages: args.averages,
    };
    let result = simulate(&config, &plan).map_err(input)?;

    output::ensure_dir(&args.out)?;
    output::write_image_set(&args.out, n, &result.image)?;
    output::write_image_npy(&args.out.join("reference.npy"), n, &result.reference)?;
    output::write_measurements_npy(&args.out.join("measurements.npy"), &result.measurements)?;
    let run = serde_json::json!({
        "onepix_version": env!("CARGO_PKG_VERSION"),
        "kind": "simulated",
        "inputs": {
            "scene": args.scene,
            "size": n,
            "detector": config.detector,
            "power_w": args.power_w,
            "wavelength_m": args.wavelength_m,
            "temperature_k": args.temperature_k,
            "ordering": ordering.name(),
            "ratio": args.ratio,
            "differential": !args.single_ended,
            "averages": args.averages,
            "fidelity": result.fidelity_requested,
            "seed": args.seed,
            "extras": config.extras,
            "real_time": args.real_time,
        },
        "fidelity": result.fidelity,
        "patterns": result.order.len(),
        "patterns_projected": result.patterns_projected,
        "snr_db": db_json(result.snr_db),
        "signal_snr_db": db_json(result.signal_snr_db),
        "simulation_elapsed_s": result.elapsed_s,
        "elapsed_s": started.elapsed().as_secs_f64(),
        "files": ["image.npy", "image.tiff", "image.png", "reference.npy", "measurements.npy", "run.json"],
    });
    output::write_json(&args.out.join("run.json"), &run)?;
    if args.json {
        println!(
            "{}",
            serde_json::to_string_pretty(&run).map_err(|e| CliError::Runtime(e.into()))?
        );
    } else {
        println!(
            "simulated {n}×{n} {} acquisition of {} ({} patterns, fidelity {}): image SNR {} — wrote {}",
            if args.single_ended { "single-ended" } else { "differential" },
            args.scene,
            result.patterns_projected,
            serde_json::to_value(result.fidelity).ok().and_then(|v| v.as_str().map(str::to_owned)).unwrap_or_default(),
            super::db_text(Some(result.snr_db)),
            args.out.join("image.png").display()
        );
    }
    Ok(())
}
