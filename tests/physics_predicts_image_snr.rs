//! The simulated acquisition's image SNR matches what the physics model predicts from Eqs. 8–12
//! alone — the simulator, the reconstruction and the physics library agree with each other.

use onepix_core::reconstruct::Capture;
use onepix_core::Ordering;
use onepix_e2e::predicted_differential_snr_db;
use onepix_physics::DetectorSpec;
use onepix_sim::{simulate, BenchConfig, Fidelity, Scene, SimulationPlan};

fn run(power_w: f64, temperature_k: f64, seed: u64) -> (f64, f64) {
    let scene = Scene::phantom("logo", 32).unwrap();
    let spec = DetectorSpec::builtin("det36a").unwrap();
    let mut config = BenchConfig::new(scene, spec.clone());
    config.source_power_w = power_w;
    config.temperature_k = temperature_k;
    config.fidelity = Fidelity::Fast;
    config.seed = seed;
    let plan = SimulationPlan {
        size: 32,
        ordering: Ordering::Sequency,
        ratio: 1.0,
        capture: Capture::Differential,
        averages: 1,
    };
    let result = simulate(&config, &plan).unwrap();
    let predicted =
        predicted_differential_snr_db(&spec, temperature_k, &result.reference_measurements());
    (result.snr_db, predicted)
}

#[test]
fn image_snr_matches_the_model_across_power_and_temperature() {
    // Compare noise energy, not dB: the error of the measured all-on I₀ scales the whole image, a
    // single draw per run, so per-run SNRs scatter by tenths of a dB. The mean of the linear
    // noise-to-signal ratio over 64 seeds is unbiased, with a relative standard error of a few %.
    for (power_w, temperature_k) in [
        (42.49e-6, 298.0),
        (8.49e-6, 298.0),
        (0.21e-6, 273.0),
        (0.21e-6, 373.0),
    ] {
        let runs: Vec<(f64, f64)> = (0..64)
            .map(|seed| run(power_w, temperature_k, seed))
            .collect();
        let noise_ratio =
            runs.iter().map(|r| 10f64.powf(-r.0 / 10.0)).sum::<f64>() / runs.len() as f64;
        let simulated = -10.0 * noise_ratio.log10();
        let predicted = runs[0].1;
        eprintln!("P = {power_w} W, T = {temperature_k} K: simulated {simulated:.3} dB, model {predicted:.3} dB");
        assert!(
            (simulated - predicted).abs() < 0.2,
            "P = {power_w} W, T = {temperature_k} K: simulated {simulated:.3} dB, model {predicted:.3} dB"
        );
    }
}

#[test]
fn more_light_is_better_and_heat_hurts_only_in_the_dark() {
    let (bright_cold, _) = run(42.49e-6, 273.0, 3);
    let (bright_hot, _) = run(42.49e-6, 373.0, 3);
    let (dim_cold, _) = run(0.21e-6, 273.0, 3);
    let (dim_hot, _) = run(0.21e-6, 373.0, 3);
    assert!(bright_cold > dim_cold + 10.0);
    assert!(
        (bright_cold - bright_hot).abs() < 1.0,
        "{bright_cold} vs {bright_hot}"
    );
    assert!(dim_cold - dim_hot > 3.0, "{dim_cold} vs {dim_hot}");
}
