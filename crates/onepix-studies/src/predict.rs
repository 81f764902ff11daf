//! The photodiode model's prediction of a simulated acquisition's image SNR.
//!
//! Eq. 12 is the SNR of one measurement at the full source power; an acquisition measures each
//! pattern half at its own, lower power (P_inp·ΣM·O/N²), so the image SNR follows from the
//! per-measurement noise of Eqs. 8–11 propagated through y_k = (I⁺_k − I⁻_k)/I₀ and Parseval.

use onepix_physics::{noise_budget, DetectorSpec};

/// Predicted image SNR in dB of a differential acquisition whose noiseless rows are `rows`
/// (`rows[r]` measured for pattern `order[r]`), each row the mean of `averages` repeats.
///
/// To first order, with I₀ = I⁺ of the all-on pattern (itself measured, variance σ₀²):
/// var(y_k) = (σ⁺² + σ⁻²)/I₀² + y_k²·σ₀²/I₀², and for the all-on row itself
/// var(y_0) = σ⁻_0²/I₀² + (I⁻_0/I₀²)²·σ₀². The image SNR is Σy²/Σvar(y) (Parseval). Returns
/// None when there is no all-on row or no signal.
pub fn predicted_image_snr_db(
    spec: &DetectorSpec,
    temperature_k: f64,
    order: &[u32],
    rows: &[[f64; 2]],
    averages: u32,
) -> Option<f64> {
    let dark = spec.dark_current_a(temperature_k);
    let inv_avg = 1.0 / f64::from(averages.max(1));
    let variance = |current: f64| {
        let b = noise_budget(spec, (current - dark).max(0.0), temperature_k);
        b.sigma_total_a * b.sigma_total_a * inv_avg
    };
    let all_on = order.iter().zip(rows).position(|(&k, _)| k == 0)?;
    let i0 = rows[all_on][0];
    if !(i0.is_finite() && i0 > 0.0) {
        return None;
    }
    let var_i0 = variance(i0);
    let (mut signal, mut noise) = (0.0, 0.0);
    for (r, [plus, minus]) in rows.iter().enumerate() {
        let y = (plus - minus) / i0;
        signal += y * y;
        noise += if r == all_on {
            variance(*minus) / (i0 * i0) + (minus / (i0 * i0)).powi(2) * var_i0
        } else {
            (variance(*plus) + variance(*minus)) / (i0 * i0) + y * y * var_i0 / (i0 * i0)
        };
    }
    let snr = 10.0 * (signal / noise).log10();
    snr.is_finite().then_some(snr)
}

/// The noise bandwidth of a measurement integrated over `exposure_s`: a boxcar of length τ has
/// noise bandwidth 1/(2τ), and the detector's own bandwidth caps it. `None` = one sample at the
/// detector's bandwidth (the paper's model).
pub fn effective_bandwidth_hz(detector_bandwidth_hz: f64, exposure_s: Option<f64>) -> f64 {
    match exposure_s {
        Some(t) if t > 0.0 => detector_bandwidth_hz.min(0.5 / t),
        _ => detector_bandwidth_hz,
    }
}

/// `spec` with its noise bandwidth set for an exposure of `exposure_s`.
pub fn with_exposure(spec: &DetectorSpec, exposure_s: Option<f64>) -> DetectorSpec {
    let mut out = spec.clone();
    out.bandwidth_hz = effective_bandwidth_hz(spec.bandwidth_hz, exposure_s);
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn integration_narrows_the_bandwidth_up_to_the_detector_limit() {
        assert_eq!(effective_bandwidth_hz(25e6, None), 25e6);
        assert_eq!(effective_bandwidth_hz(25e6, Some(1e-3)), 500.0);
        assert_eq!(effective_bandwidth_hz(25e6, Some(1e-12)), 25e6);
    }

    #[test]
    fn averaging_four_repeats_gains_six_db() {
        let spec = DetectorSpec::builtin("det36a").unwrap();
        let rows = [[4e-6, 1e-9], [2e-6, 2e-6], [3e-6, 1e-6], [1.5e-6, 2.5e-6]];
        let one = predicted_image_snr_db(&spec, 298.0, &[0, 1, 2, 3], &rows, 1).unwrap();
        let four = predicted_image_snr_db(&spec, 298.0, &[0, 1, 2, 3], &rows, 4).unwrap();
        assert!((four - one - 10.0 * 4f64.log10()).abs() < 1e-9);
        assert!(predicted_image_snr_db(&spec, 298.0, &[1, 2], &rows[..2], 1).is_none());
    }
}
