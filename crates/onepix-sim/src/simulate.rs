//! A whole simulated acquisition, run through the device traits exactly as the engine would.
//!
//! [`simulate`] does what a real acquisition does — load at most `pattern_memory` patterns per
//! batch, arm, start, read, pair samples by sequence number, average repeats, stop — so the
//! simulator exercises the same contract as hardware, then reconstructs the noisy image and the
//! noiseless reference and compares them.

use crate::model::Loaded;
use crate::{BenchConfig, Fidelity, OpticalBench, SimError};
use onepix_core::ordering::{pattern_count, Ordering};
use onepix_core::reconstruct::{normalised_signal, reconstruct_into, Capture};
use onepix_core::{
    metrics, Detector, Modulator, Pattern, PatternBatch, Placement, Polarity, Sample,
    SequenceTiming, TriggerMode,
};
use std::time::{Duration, Instant};

/// What to acquire: pattern size, order, how many patterns, differential or not, repeats.
#[derive(Debug, Clone, PartialEq)]
pub struct SimulationPlan {
    /// Pattern side N (power of two, equal to the scene's).
    pub size: usize,
    /// Acquisition order of the Walsh–Hadamard patterns.
    pub ordering: Ordering,
    /// Fraction of the N² patterns acquired (the first ones of the order), in (0, 1].
    pub ratio: f64,
    /// Differential (H⁺ and H⁻ per pattern) or single-ended (H⁺ only).
    pub capture: Capture,
    /// Repeats of each pattern, averaged (≥ 1).
    pub averages: u32,
}

impl SimulationPlan {
    /// A full differential acquisition of `size`×`size` in natural order, no averaging.
    pub fn full(size: usize) -> Self {
        Self {
            size,
            ordering: Ordering::Natural,
            ratio: 1.0,
            capture: Capture::Differential,
            averages: 1,
        }
    }
}

/// Everything a simulated acquisition produced.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct SimulationResult {
    /// The M acquired natural indices, in acquisition order.
    pub order: Vec<u32>,
    /// `[I⁺, I⁻]` per acquired pattern in amperes, averaged over repeats (I⁻ is NaN single-ended).
    pub measurements: Vec<[f64; 2]>,
    /// The noiseless mean currents of the same measurements (no read-out, no drift).
    pub reference_measurements: Vec<[f64; 2]>,
    /// The reconstructed image, N×N row-major.
    pub image: Vec<f64>,
    /// The reconstruction of the noiseless measurements.
    pub reference: Vec<f64>,
    /// Image SNR against the reference in dB (±∞ possible, never NaN).
    pub snr_db: f64,
    /// SNR of the normalised signal y against its noiseless counterpart, in dB.
    pub signal_snr_db: f64,
    /// The fidelity level used (`Auto` resolved).
    pub fidelity: Fidelity,
    /// The fidelity level requested.
    pub fidelity_requested: Fidelity,
    /// Patterns the simulated DMD showed (measurements × repeats).
    pub patterns_projected: usize,
    /// Wall-clock time of the whole simulation, in seconds.
    pub elapsed_s: f64,
}

/// The pattern projected at position `j` of the acquisition.
#[inline]
fn pattern_at(order: &[u32], j: usize, per_pattern: usize, polarities: usize) -> Pattern {
    let r = j / per_pattern;
    let polarity = if polarities == 1 || (j % per_pattern) & 1 == 0 {
        Polarity::Positive
    } else {
        Polarity::Negative
    };
    Pattern::Walsh {
        index: order[r],
        polarity,
    }
}

/// Run `plan` on a bench built from `config`, through the simulated Modulator + Detector.
///
/// Differential sequence per pattern k: H⁺_k then H⁻_k, the pair repeated `averages` times;
/// single-ended: H⁺_k only. `Auto` resolves over this plan's measurements.
pub fn simulate(config: &BenchConfig, plan: &SimulationPlan) -> Result<SimulationResult, SimError> {
    let started = Instant::now();
    let n = plan.size;
    if config.scene.size() != n {
        return Err(SimError::SizeMismatch {
            scene_size: config.scene.size(),
            plan_size: n,
        });
    }
    if plan.averages == 0 {
        return Err(SimError::out_of_range("averages", 0.0, "≥ 1"));
    }
    let m = pattern_count(n, plan.ratio)?;
    let mut order = plan.ordering.indices(n)?;
    order.truncate(m);
    let polarities = match plan.capture {
        Capture::Differential => 2,
        Capture::SingleEnded => 1,
    };
    let codes: Vec<u32> = order
        .iter()
        .flat_map(|&k| (0..polarities as u32).map(move |s| k << 1 | s))
        .collect();
    let bench = OpticalBench::build(config.clone(), Some(&codes))?;
    drop(codes);
    let (mut dmd, mut det) = bench.pair();

    let per_pattern = polarities * plan.averages as usize;
    let total = m.checked_mul(per_pattern).ok_or_else(|| {
        SimError::out_of_range(
            "averages",
            f64::from(plan.averages),
            "a plan of at most usize::MAX patterns",
        )
    })?;
    let info = dmd.describe();
    let placement = Placement::centred(n as u32, info.columns, info.rows).ok_or_else(|| {
        SimError::Acquisition {
            detail: format!(
                "{n}×{n} patterns do not fit the {}×{} array",
                info.columns, info.rows
            ),
        }
    })?;
    let exposure_s = info.min_exposure_s;
    let timing = SequenceTiming {
        exposure_s,
        dark_time_s: 0.0,
        trigger: TriggerMode::Internal,
    };
    let batch_len = info.pattern_memory.min(total).max(1);
    let mut batch = PatternBatch {
        size: n,
        patterns: Vec::with_capacity(batch_len),
        placement,
    };
    let mut samples: Vec<Sample> = Vec::with_capacity(total);
    det.arm(total as u64)?;
    let mut begin = 0;
    while begin < total {
        let end = (begin + batch_len).min(total);
        batch.patterns.clear();
        batch
            .patterns
            .extend((begin..end).map(|j| pattern_at(&order, j, per_pattern, polarities)));
        dmd.load(&batch)?;
        dmd.start(&timing)?;
        let timeout = if config.real_time {
            Duration::from_secs_f64((end - begin) as f64 * exposure_s + 1.0)
        } else {
            Duration::from_secs(1)
        };
        while samples.len() < end {
            let want = end - samples.len();
            let got = det.read(&mut samples, want, timeout)?;
            if got == 0 {
                return Err(SimError::Acquisition {
                    detail: format!(
                        "detector finished after {} of {total} samples",
                        samples.len()
                    ),
                });
            }
        }
        dmd.stop()?;
        begin = end;
    }
    det.disarm()?;
    drop(batch);

    if let Some((i, s)) = samples
        .iter()
        .enumerate()
        .find(|(i, s)| s.sequence != *i as u64)
    {
        return Err(SimError::Acquisition {
            detail: format!(
                "sample {i} carries sequence number {} (dropped or doubled trigger)",
                s.sequence
            ),
        });
    }
    let measurements: Vec<[f64; 2]> = match (polarities, plan.averages) {
        // The common cases as plain loops: this pass touches every sample.
        (2, 1) => samples
            .chunks_exact(2)
            .map(|c| [c[0].value, c[1].value])
            .collect(),
        (1, 1) => samples.iter().map(|s| [s.value, f64::NAN]).collect(),
        _ => {
            let inv_avg = 1.0 / f64::from(plan.averages);
            samples
                .chunks_exact(per_pattern)
                .map(|c| {
                    let mut row = [0.0, f64::NAN];
                    for (s, slot) in row.iter_mut().enumerate().take(polarities) {
                        let sum: f64 = c.iter().skip(s).step_by(polarities).map(|x| x.value).sum();
                        *slot = sum * inv_avg;
                    }
                    row
                })
                .collect()
        }
    };
    drop(samples);
    let model = bench.model();
    let empty = Loaded::default();
    let reference_measurements: Vec<[f64; 2]> = order
        .iter()
        .map(|&k| {
            let plus = model.mean_current_a(model.sums(k << 1, &empty).0);
            let minus = match plan.capture {
                Capture::Differential => model.mean_current_a(model.sums(k << 1 | 1, &empty).0),
                Capture::SingleEnded => f64::NAN,
            };
            [plus, minus]
        })
        .collect();

    let threads = if n * n >= 1 << 16 { 2 } else { 1 };
    let mut image = vec![0.0; n * n];
    reconstruct_into(n, &order, &measurements, plan.capture, threads, &mut image)?;
    let mut reference = vec![0.0; n * n];
    reconstruct_into(
        n,
        &order,
        &reference_measurements,
        plan.capture,
        threads,
        &mut reference,
    )?;
    let y = normalised_signal(&order, &measurements, plan.capture)?;
    let y_ref = normalised_signal(&order, &reference_measurements, plan.capture)?;
    Ok(SimulationResult {
        snr_db: metrics::snr_db(&reference, &image),
        signal_snr_db: metrics::snr_db(&y_ref, &y),
        order,
        measurements,
        reference_measurements,
        image,
        reference,
        fidelity: bench.fidelity(),
        fidelity_requested: config.fidelity,
        patterns_projected: total,
        elapsed_s: started.elapsed().as_secs_f64(),
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::bench::test_util::*;
    use crate::Scene;
    use onepix_physics::DetectorSpec;
    use std::sync::Arc;

    fn plan(n: usize) -> SimulationPlan {
        SimulationPlan::full(n)
    }

    fn bits(rows: &[[f64; 2]]) -> Vec<[u64; 2]> {
        rows.iter()
            .map(|r| [r[0].to_bits(), r[1].to_bits()])
            .collect()
    }

    #[test]
    fn batching_does_not_change_a_bit() {
        let mut c = config(gray_scene(16));
        c.seed = 42;
        let one = simulate(&c, &plan(16)).unwrap();
        c.pattern_memory = 100;
        let batched = simulate(&c, &plan(16)).unwrap();
        assert_eq!(one.patterns_projected, 512);
        assert_eq!(bits(&one.measurements), bits(&batched.measurements));
        assert_eq!(one.image, batched.image);
    }

    #[test]
    fn same_seed_same_bytes_different_seed_different() {
        let mut c = config(gray_scene(8));
        for f in [Fidelity::Fast, Fidelity::Photon, Fidelity::Paper] {
            c.fidelity = f;
            c.seed = 1;
            let a = simulate(&c, &plan(8)).unwrap();
            let b = simulate(&c, &plan(8)).unwrap();
            c.seed = 2;
            let d = simulate(&c, &plan(8)).unwrap();
            assert_eq!(bits(&a.measurements), bits(&b.measurements), "{f}");
            assert_ne!(bits(&a.measurements), bits(&d.measurements), "{f}");
            assert_eq!(a.fidelity, f);
        }
    }

    fn orderings(n: usize) -> Vec<Ordering> {
        let mut reversed: Vec<u32> = (0..(n * n) as u32).collect();
        reversed.reverse();
        let mut all = Ordering::BUILT_IN.to_vec();
        all.push(Ordering::Custom(Arc::new(reversed)));
        all
    }

    #[test]
    fn noiseless_full_sampling_recovers_o_over_sum_o_for_each_ordering() {
        let n = 16;
        let scene = gray_scene(n);
        let sum_o: f64 = scene.transmittance().iter().sum();
        for cold in [false, true] {
            let mut c = config(scene.clone());
            c.fidelity = Fidelity::Noiseless;
            // At 150 K the dark current is ~1e-20 A: I₀ carries no dark and the scale is exactly O/ΣO.
            c.temperature_k = if cold { 150.0 } else { 298.0 };
            let dark = c.detector.dark_current_a(c.temperature_k);
            for ordering in orderings(n) {
                let p = SimulationPlan {
                    ordering: ordering.clone(),
                    ..plan(n)
                };
                let r = simulate(&c, &p).unwrap();
                let row0 = r.order.iter().position(|&k| k == 0).unwrap();
                let i0 = r.measurements[row0][0];
                // Dark cancels in I⁺ − I⁻ and only enters through I₀ (Eq. 20).
                let scale = (i0 - dark) / i0;
                for (p, (&img, &o)) in r.image.iter().zip(scene.transmittance()).enumerate() {
                    let expected = o / sum_o * scale;
                    assert!(
                        (img - expected).abs() <= 1e-12 * (1.0 / sum_o),
                        "{} p={p}",
                        ordering.name()
                    );
                    if cold {
                        assert!((img - o / sum_o).abs() <= 1e-12 / sum_o);
                    }
                }
                assert_eq!(r.snr_db, f64::INFINITY);
                assert_eq!(r.fidelity, Fidelity::Noiseless);
            }
        }
    }

    #[test]
    fn image_snr_equals_signal_snr_at_full_and_quarter_sampling() {
        let mut c = config(Scene::phantom("logo", 32).unwrap());
        c.source_power_w = 0.21e-6;
        for (ratio, ordering) in [
            (1.0, Ordering::Natural),
            (0.25, Ordering::Sequency),
            (0.25, Ordering::CakeCutting),
        ] {
            for capture in [Capture::Differential, Capture::SingleEnded] {
                let p = SimulationPlan {
                    ratio,
                    ordering: ordering.clone(),
                    capture,
                    ..plan(32)
                };
                let r = simulate(&c, &p).unwrap();
                assert_eq!(r.order.len(), (1024.0 * ratio) as usize);
                assert!(r.snr_db.is_finite());
                assert!(
                    (r.snr_db - r.signal_snr_db).abs() < 0.01,
                    "{ratio} {capture:?}: {} vs {}",
                    r.snr_db,
                    r.signal_snr_db
                );
                if capture == Capture::SingleEnded {
                    assert!(r.measurements.iter().all(|m| m[1].is_nan()));
                    assert_eq!(r.patterns_projected, r.order.len());
                }
            }
        }
    }

    #[test]
    fn plan_errors_are_typed() {
        let c = config(gray_scene(8));
        assert!(matches!(
            simulate(&c, &plan(16)),
            Err(SimError::SizeMismatch {
                scene_size: 8,
                plan_size: 16
            })
        ));
        let p = SimulationPlan {
            averages: 0,
            ..plan(8)
        };
        assert!(simulate(&c, &p)
            .unwrap_err()
            .to_string()
            .contains("averages"));
        let p = SimulationPlan {
            ratio: 0.0,
            ..plan(8)
        };
        assert!(matches!(simulate(&c, &p), Err(SimError::Ordering(_))));
    }

    #[test]
    fn averaging_four_repeats_gains_six_db() {
        let mut c = config(Scene::phantom("logo", 32).unwrap());
        c.source_power_w = 0.21e-6;
        let once = simulate(&c, &plan(32)).unwrap();
        let four = simulate(
            &c,
            &SimulationPlan {
                averages: 4,
                ..plan(32)
            },
        )
        .unwrap();
        assert_eq!(four.patterns_projected, 4 * 2048);
        let gain = four.snr_db - once.snr_db;
        assert!((gain - 6.02).abs() < 1.0, "gain {gain} dB");
    }

    /// A detector where photon statistics are visible: no thermal noise, almost no dark current.
    fn quiet_detector() -> DetectorSpec {
        let mut d = DetectorSpec::builtin("det36a").unwrap();
        d.shunt_resistance_ohm = 1e30;
        d.saturation_current_298k_a = 1e-25;
        d
    }

    #[test]
    fn auto_picks_fast_in_daylight_and_photon_in_the_dark() {
        let mut c = config(gray_scene(8));
        c.fidelity = Fidelity::Auto;
        let r = simulate(&c, &plan(8)).unwrap();
        assert_eq!(
            (r.fidelity, r.fidelity_requested),
            (Fidelity::Fast, Fidelity::Auto)
        );
        c.detector = quiet_detector();
        c.source_power_w = 1e-9;
        let r = simulate(&c, &plan(8)).unwrap();
        assert_eq!(
            (r.fidelity, r.fidelity_requested),
            (Fidelity::Photon, Fidelity::Auto)
        );
        // A counting window other than 1/(2B) changes the variance: photon too.
        let mut c = config(gray_scene(8));
        c.fidelity = Fidelity::Auto;
        c.integration_window_s = Some(1e-6);
        assert_eq!(simulate(&c, &plan(8)).unwrap().fidelity, Fidelity::Photon);
        assert_eq!(OpticalBench::new(c).unwrap().fidelity(), Fidelity::Photon);
    }

    #[test]
    fn photon_counts_are_never_negative_where_fast_goes_negative() {
        let mut c = config(gray_scene(8));
        c.detector = quiet_detector();
        // ≈0.5 electron per window on the brightest pattern.
        c.source_power_w = 2e-11;
        c.fidelity = Fidelity::Photon;
        let window = 0.5 / c.detector.bandwidth_hz;
        let q = onepix_physics::constants::ELEMENTARY_CHARGE_C;
        let mut zeros = 0;
        for seed in 0..20 {
            c.seed = seed;
            let r = simulate_or_zero(&c);
            for v in r.iter() {
                let electrons = v * window / q;
                assert!(electrons > -1e-3, "negative count {electrons}");
                assert!(
                    (electrons - electrons.round()).abs() < 1e-3,
                    "non-integer count {electrons}"
                );
                zeros += usize::from(electrons.round() == 0.0);
            }
        }
        assert!(zeros > 0);
        c.fidelity = Fidelity::Fast;
        let fast = simulate_or_zero(&c);
        assert!(
            fast.iter().any(|&v| v < 0.0),
            "the Gaussian model predicts negative currents here"
        );
    }

    /// The raw samples of a plan (reconstruction may legitimately fail when I₀ counts 0 electrons).
    fn simulate_or_zero(c: &BenchConfig) -> Vec<f64> {
        let bench = OpticalBench::new(c.clone()).unwrap();
        let (mut dmd, mut det) = bench.pair();
        let n = c.scene.size();
        let order: Vec<u32> = (0..(n * n) as u32).collect();
        let patterns: Vec<Pattern> = (0..2 * n * n)
            .map(|j| pattern_at(&order, j, 2, 2))
            .collect();
        det.arm(patterns.len() as u64).unwrap();
        dmd.load(&PatternBatch {
            size: n,
            patterns,
            placement: Placement::centred(n as u32, n as u32, n as u32).unwrap(),
        })
        .unwrap();
        dmd.start(&SequenceTiming {
            exposure_s: 1e-3,
            dark_time_s: 0.0,
            trigger: TriggerMode::Internal,
        })
        .unwrap();
        let mut out = Vec::new();
        while det.read(&mut out, usize::MAX, Duration::ZERO).unwrap() > 0 {}
        out.iter().map(|s| s.value).collect()
    }

    #[test]
    fn photon_converges_to_fast_at_high_counts() {
        // 42.49 µW on DET36A: ~10⁵ electrons per window, skewness < 0.3 %.
        let n = 32;
        let mut c = config(gray_scene(n));
        let bench = OpticalBench::new(c.clone()).unwrap();
        let model = bench.model();
        let empty = Loaded::default();
        let (mut sum_z, mut sum_z2, mut count) = (0.0, 0.0, 0.0);
        let (mut sum_zf, mut sum_zf2) = (0.0, 0.0);
        for seed in 0..40 {
            c.seed = seed;
            c.fidelity = Fidelity::Photon;
            let photon = simulate_or_zero(&c);
            c.fidelity = Fidelity::Fast;
            let fast = simulate_or_zero(&c);
            for (j, (p, f)) in photon.iter().zip(&fast).enumerate() {
                let code = ((j / 2) as u32) << 1 | (j % 2) as u32;
                let (a, a2) = model.sums(code, &empty);
                let mean = model.mean_current_a(a);
                let var = model.shot_a2_per_a * mean
                    + model.gaussian_var_a2
                    + model.photon_var_a2_per_weight2 * a2;
                let z = (p - mean) / var.sqrt();
                let zf = (f - mean) / var.sqrt();
                sum_z += z;
                sum_z2 += z * z;
                sum_zf += zf;
                sum_zf2 += zf * zf;
                count += 1.0;
            }
        }
        let (mz, sz) = (
            sum_z / count,
            (sum_z2 / count - (sum_z / count).powi(2)).sqrt(),
        );
        let (mf, sf) = (
            sum_zf / count,
            (sum_zf2 / count - (sum_zf / count).powi(2)).sqrt(),
        );
        // 81 920 standardised residuals each: mean within 0.01 σ (2.9 standard errors), σ within 1 %.
        assert!(
            mz.abs() < 0.01 && (sz - 1.0).abs() < 0.01,
            "photon: mean {mz} σ {sz}"
        );
        assert!(
            mf.abs() < 0.01 && (sf - 1.0).abs() < 0.01,
            "fast: mean {mf} σ {sf}"
        );
    }

    #[test]
    fn temperature_matters_little_at_42_uw_and_much_at_0_21_uw() {
        let n = 64;
        let scene = Scene::phantom("logo", n).unwrap();
        let mut c = config(scene);
        let mut snr = |power_w: f64, temperature_k: f64| {
            c.source_power_w = power_w;
            c.temperature_k = temperature_k;
            simulate(&c, &plan(n)).unwrap().snr_db
        };
        let (hi_273, hi_373) = (snr(42.49e-6, 273.0), snr(42.49e-6, 373.0));
        let (lo_273, lo_373) = (snr(0.21e-6, 273.0), snr(0.21e-6, 373.0));
        eprintln!("SNR 42.49 µW: {hi_273:.2} dB at 273 K, {hi_373:.2} dB at 373 K; 0.21 µW: {lo_273:.2} / {lo_373:.2} dB");
        assert!((hi_273 - hi_373).abs() < 1.0, "{hi_273} vs {hi_373}");
        assert!(lo_273 - lo_373 > 5.0, "{lo_273} vs {lo_373}");
        assert!(hi_273 > lo_273 + 20.0);
    }

    #[test]
    fn extremes_stay_finite_or_fail_clearly() {
        // P_inp = 0: only dark current, I₀ is the dark current; the reference is all zero → −∞.
        let mut c = config(gray_scene(8));
        c.source_power_w = 0.0;
        let r = simulate(&c, &plan(8)).unwrap();
        assert!(r.image.iter().all(|v| v.is_finite()));
        assert_eq!(r.snr_db, f64::NEG_INFINITY);
        assert!(!r.signal_snr_db.is_nan());
        let dark = c.detector.dark_current_a(298.0);
        assert!((r.reference_measurements[0][0] - dark).abs() <= 1e-15 * dark);
        // Noiseless at 0 W and 1 K: no current at all, I₀ = 0 → a clear reconstruction error.
        c.fidelity = Fidelity::Noiseless;
        c.temperature_k = 1.0;
        let err = simulate(&c, &plan(8)).unwrap_err();
        assert!(err.to_string().contains("I₀"), "{err}");
        // λ outside the detector's range: zero photocurrent, finite output.
        let mut c = config(gray_scene(8));
        c.wavelength_m = 2000e-9;
        let r = simulate(&c, &plan(8)).unwrap();
        assert!(r
            .measurements
            .iter()
            .all(|m| m[0].is_finite() && m[1].is_finite()));
        assert_eq!(
            r.reference_measurements[5][0],
            c.detector.dark_current_a(298.0)
        );
        // 1 K and 400 K.
        for t in [1.0, 400.0] {
            let mut c = config(gray_scene(8));
            c.temperature_k = t;
            for f in [Fidelity::Fast, Fidelity::Photon, Fidelity::Paper] {
                c.fidelity = f;
                let r = simulate(&c, &plan(8)).unwrap();
                assert!(
                    r.snr_db.is_finite() && r.image.iter().all(|v| v.is_finite()),
                    "{t} K {f}"
                );
            }
        }
        // N = 2.
        let r = simulate(&config(gray_scene(2)), &plan(2)).unwrap();
        assert_eq!(r.image.len(), 4);
        // ~1e15 electrons per window (kilowatts on the DMD): finite, mean right to 1e-6.
        let mut c = config(Scene::uniform(4, 1.0).unwrap());
        c.fidelity = Fidelity::Photon;
        c.source_power_w = 3.2e4;
        let r = simulate(&c, &plan(4)).unwrap();
        let window = 0.5 / c.detector.bandwidth_hz;
        let electrons = r.reference_measurements[0][0] * window
            / onepix_physics::constants::ELEMENTARY_CHARGE_C;
        assert!(electrons > 1e15 && electrons < 2e15, "{electrons}");
        for (m, rf) in r.measurements.iter().zip(&r.reference_measurements) {
            assert!(m[0].is_finite() && (m[0] - rf[0]).abs() <= 1e-6 * rf[0]);
        }
    }

    /// Per-measurement sample means and variances of `runs` seeds from `first_seed`.
    fn moments(c: &BenchConfig, first_seed: u64, runs: u64) -> (Vec<f64>, Vec<f64>) {
        let n = c.scene.size();
        let m = 2 * n * n;
        let (mut sum, mut sum2) = (vec![0.0; m], vec![0.0; m]);
        let mut c = c.clone();
        let shift = c.detector.dark_current_a(c.temperature_k);
        for seed in first_seed..first_seed + runs {
            c.seed = seed;
            let r = simulate(&c, &plan(n)).unwrap();
            for (j, v) in r.measurements.iter().flatten().enumerate() {
                let x = v - shift;
                sum[j] += x;
                sum2[j] += x * x;
            }
        }
        let k = runs as f64;
        let mean: Vec<f64> = sum.iter().map(|s| s / k).collect();
        let var = sum2
            .iter()
            .zip(&mean)
            .map(|(s2, mu)| (s2 - k * mu * mu) / (k - 1.0))
            .collect();
        (mean.iter().map(|mu| mu + shift).collect(), var)
    }

    /// Bonferroni-corrected two-sample tests over every measurement (family-wise α = 1e-3 for
    /// the means and again for the variances, 128 tests each: per-test α = 7.8e-6, |z| < 4.47).
    fn assert_same_distribution(c: &BenchConfig, label: &str) -> (Vec<f64>, Vec<f64>) {
        const RUNS: u64 = 400;
        const Z: f64 = 4.47;
        let mut fast_c = c.clone();
        fast_c.fidelity = Fidelity::Fast;
        let mut paper_c = c.clone();
        paper_c.fidelity = Fidelity::Paper;
        let (mf, vf) = moments(&fast_c, 0, RUNS);
        let (mp, vp) = moments(&paper_c, 10_000, RUNS);
        let k = RUNS as f64;
        // ln(s₁²/s₂²) of near-normal samples has standard deviation √(2/(k−1) + 2/(k−1)).
        let sd_log_ratio = (4.0 / (k - 1.0)).sqrt();
        let (mut worst_z, mut worst_f) = (0.0f64, 0.0f64);
        for j in 0..mf.len() {
            let z = (mf[j] - mp[j]) / ((vf[j] + vp[j]) / k).sqrt();
            let f = (vf[j] / vp[j]).ln() / sd_log_ratio;
            assert!(
                z.abs() < Z,
                "{label}: measurement {j} means {} vs {} (z = {z})",
                mf[j],
                mp[j]
            );
            assert!(
                f.abs() < Z,
                "{label}: measurement {j} variances {} vs {} (z = {f})",
                vf[j],
                vp[j]
            );
            worst_z = worst_z.max(z.abs());
            worst_f = worst_f.max(f.abs());
        }
        eprintln!("{label}: worst |z| of means {worst_z:.2}, of log variance ratios {worst_f:.2} (limit {Z})");
        (vp, vf)
    }

    #[test]
    fn fast_and_paper_draw_from_the_same_distribution() {
        let n = 8;
        // Realistic: 42.49 µW on DET36A. The photon matrix's variance is ~1e-8 of Step 7's.
        let c = config(gray_scene(n));
        assert_same_distribution(&c, "42.49 µW DET36A");

        // Photon matrix visible: B = 0.5 Hz makes the paper's per-second photon counts the
        // counting window (τ = 1/(2B) = 1 s); no dark current, no thermal noise; ≈50 photons
        // per pixel per second, so Σ over a pattern is a few hundred photons.
        let mut c = config(gray_scene(n));
        c.detector.bandwidth_hz = 0.5;
        c.detector.saturation_current_298k_a = 0.0;
        c.detector.shunt_resistance_ohm = 1e30;
        let e = onepix_physics::photon_energy_j(c.wavelength_m);
        c.source_power_w = 50.0 * (n * n) as f64 * e * 1.000_001;
        let (vp, _) = assert_same_distribution(&c, "50 photons/pixel, B = 0.5 Hz");
        // The photon-matrix term is a large part of the variance: Step 7 alone would be smaller.
        let bench = OpticalBench::new(c.clone()).unwrap();
        let model = bench.model();
        let (a, _) = model.sums(0, &Loaded::default());
        let step7_only = model.shot_a2_per_a * model.mean_current_a(a) + model.gaussian_var_a2;
        let ratio = vp[0] / step7_only;
        eprintln!("all-on pattern: paper variance / Step-7-only variance = {ratio:.3}");
        assert!(ratio > 1.3, "{ratio}");
    }

    #[test]
    fn n_2048_noiseless_and_fast() {
        let scene = Scene::phantom("logo", 2048).unwrap();
        let mut c = config(scene);
        c.fidelity = Fidelity::Noiseless;
        let r = simulate(&c, &plan(2048)).unwrap();
        assert_eq!(r.patterns_projected, 2 * 2048 * 2048);
        assert_eq!(r.snr_db, f64::INFINITY);
        c.fidelity = Fidelity::Fast;
        let r = simulate(&c, &plan(2048)).unwrap();
        // 42.49 µW spread over 4M macro-pixels: noise-dominated (≈ −4 dB) but finite.
        assert!(r.snr_db.is_finite(), "{}", r.snr_db);
        assert!((r.snr_db - r.signal_snr_db).abs() < 0.01);
    }
}
