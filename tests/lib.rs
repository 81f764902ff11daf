//! Shared helpers for onepix's cross-crate end-to-end tests (the tests themselves are the
//! `[[test]]` targets beside this file).

use onepix_physics::{noise_budget, DetectorSpec};

/// The image SNR the photodiode model predicts for a set of noiseless differential rows.
///
/// Every measurement has σ² from Eqs. 8–11 at its own mean photocurrent. The normalised signal is
/// y_k = (I⁺_k − I⁻_k)/I₀ with I₀ = I⁺_0 itself measured, so to first order
/// var(y_k) = (σ⁺² + σ⁻²)/I₀² + y_k²·σ₀²/I₀² for k ≥ 1 and var(y_0) = σ⁻_0²/I₀² + (I⁻_0/I₀²)²·σ₀²;
/// by Parseval the image SNR is Σy²/Σvar(y).
pub fn predicted_differential_snr_db(
    spec: &DetectorSpec,
    temperature_k: f64,
    reference_rows: &[[f64; 2]],
) -> f64 {
    let dark = spec.dark_current_a(temperature_k);
    let variance = |current: f64| {
        let b = noise_budget(spec, (current - dark).max(0.0), temperature_k);
        b.sigma_total_a * b.sigma_total_a
    };
    let i0 = reference_rows[0][0];
    let var_i0 = variance(i0);
    let (mut signal, mut noise) = (0.0, 0.0);
    for (k, [plus, minus]) in reference_rows.iter().enumerate() {
        let y = (plus - minus) / i0;
        signal += y * y;
        noise += if k == 0 {
            variance(*minus) / (i0 * i0) + (minus / (i0 * i0)).powi(2) * var_i0
        } else {
            (variance(*plus) + variance(*minus)) / (i0 * i0) + y * y * var_i0 / (i0 * i0)
        };
    }
    10.0 * (signal / noise).log10()
}
