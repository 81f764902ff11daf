//! Noise terms (Eqs. 8–11) and SNR (Eq. 12).

use serde::Serialize;

use crate::constants::ELEMENTARY_CHARGE_C;
use crate::material::non_negative;
use crate::DetectorSpec;

/// The three noise terms and total for a mean photocurrent (Eqs. 8–11) at one operating temperature.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct NoiseBudget {
    /// Mean photocurrent Ī_P \[A\].
    pub photocurrent_a: f64,
    /// Mean dark current Ī_D \[A\].
    pub dark_current_a: f64,
    /// Photocurrent shot noise σ_P = sqrt(2 q Ī_P B) \[A\] (Eq. 8).
    pub sigma_photo_a: f64,
    /// Dark-current shot noise σ_D = sqrt(2 q Ī_D B) \[A\] (Eq. 9).
    pub sigma_dark_a: f64,
    /// Thermal noise σ_th = sqrt(4 k_B T B / R_sh) \[A\] (Eq. 10).
    pub sigma_thermal_a: f64,
    /// Total σ_T = sqrt(σ_P² + σ_D² + σ_th²) \[A\] (Eq. 11).
    pub sigma_total_a: f64,
}

/// The noise budget of a detector for a mean photocurrent at a temperature.
///
/// A negative photocurrent (not a mean of a physical signal) is read as 0 for σ_P.
pub fn noise_budget(spec: &DetectorSpec, photocurrent_a: f64, temperature_k: f64) -> NoiseBudget {
    let two_q_b = 2.0 * ELEMENTARY_CHARGE_C * spec.bandwidth_hz;
    let dark_current_a = spec.dark_current_a(temperature_k);
    let var_photo = two_q_b * non_negative(photocurrent_a);
    let var_dark = two_q_b * dark_current_a;
    let sigma_thermal_a = spec.thermal_noise_a(temperature_k);
    NoiseBudget {
        photocurrent_a,
        dark_current_a,
        sigma_photo_a: var_photo.sqrt(),
        sigma_dark_a: var_dark.sqrt(),
        sigma_thermal_a,
        // from the variances, not re-squared sigmas: one rounding fewer
        sigma_total_a: (var_photo + var_dark + sigma_thermal_a * sigma_thermal_a).sqrt(),
    }
}

/// Eq. 12 in dB; None when the photocurrent is 0 (SNR = −∞), never NaN.
///
/// Also None for any input that would not give a finite number: a photocurrent ≤ 0, a
/// noise ≤ 0 (+∞), or a non-finite argument.
pub fn snr_db(photocurrent_a: f64, sigma_total_a: f64) -> Option<f64> {
    let ok = |x: f64| x.is_finite() && x > 0.0;
    if ok(photocurrent_a) && ok(sigma_total_a) {
        // difference of logs: cannot overflow even for extreme ratios
        Some(20.0 * (photocurrent_a.log10() - sigma_total_a.log10()))
    } else {
        None
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn noise_terms_against_hand_values() {
        // DET36A, I_P = 1 µA, 298 K, B = 25 MHz, I_D = I_s = 0.35 nA, R_sh = 1 GΩ
        let d = DetectorSpec::builtin("det36a").unwrap();
        let nb = noise_budget(&d, 1e-6, 298.0);
        let q = 1.602176634e-19;
        let sp = (2.0 * q * 1e-6 * 25e6_f64).sqrt(); // 2 q I B = 8.01088317e-18 A²
        let sd = (2.0 * q * 0.35e-9 * 25e6_f64).sqrt();
        let st = (4.0 * 1.380649e-23 * 298.0 * 25e6 / 1e9_f64).sqrt();
        assert!(
            (nb.sigma_photo_a - 2.830350e-9).abs() < 1e-15,
            "{}",
            nb.sigma_photo_a
        );
        assert!(
            (nb.sigma_dark_a - 5.295101e-11).abs() < 1e-17,
            "{}",
            nb.sigma_dark_a
        );
        assert!(
            (nb.sigma_thermal_a - 2.028382e-11).abs() < 1e-17,
            "{}",
            nb.sigma_thermal_a
        );
        for (got, want) in [
            (nb.sigma_photo_a, sp),
            (nb.sigma_dark_a, sd),
            (nb.sigma_thermal_a, st),
        ] {
            assert!((got / want - 1.0).abs() < 1e-12);
        }
        let total = (sp * sp + sd * sd + st * st).sqrt();
        assert!((nb.sigma_total_a / total - 1.0).abs() < 1e-12);
        assert!((nb.dark_current_a / 0.35e-9 - 1.0).abs() < 1e-12);
        assert_eq!(nb.photocurrent_a, 1e-6);
        let snr = snr_db(nb.photocurrent_a, nb.sigma_total_a).unwrap();
        assert!((snr - 20.0 * (1e-6 / total).log10()).abs() < 1e-9);
        assert!((snr - 50.96145).abs() < 1e-4, "{snr}");
    }

    #[test]
    fn snr_none_when_not_finite() {
        assert_eq!(snr_db(0.0, 1e-9), None);
        assert_eq!(snr_db(-1e-9, 1e-9), None);
        assert_eq!(snr_db(1e-9, 0.0), None);
        assert_eq!(snr_db(f64::NAN, 1e-9), None);
        assert_eq!(snr_db(1e-9, f64::INFINITY), None);
        assert_eq!(snr_db(1e-6, 1e-9), Some(60.0));
        // extreme ratio stays finite
        assert!(snr_db(f64::MAX, f64::MIN_POSITIVE).unwrap().is_finite());
    }

    #[test]
    fn zero_photocurrent_budget_has_only_dark_and_thermal() {
        let d = DetectorSpec::builtin("det10c").unwrap();
        let nb = noise_budget(&d, 0.0, 298.0);
        assert_eq!(nb.sigma_photo_a, 0.0);
        let expect = (nb.sigma_dark_a.powi(2) + nb.sigma_thermal_a.powi(2)).sqrt();
        assert!((nb.sigma_total_a / expect - 1.0).abs() < 1e-12);
        assert_eq!(snr_db(nb.photocurrent_a, nb.sigma_total_a), None);
    }
}
