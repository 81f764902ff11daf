//! Tikhonov / denoised completion with a prior diagonal in the Walsh–Hadamard domain.
//!
//! Model: the normalised coefficients `y_k` of the image are independent with prior mean 0
//! (`k ≠ 0`; `y_0 = 1` by the normalisation) and prior variance `P_k`; a measured one is seen as
//! `y_k + e_k`, `e_k ~ N(0, σ_k²)`. The posterior mean (the Wiener / MAP estimate, which is also
//! the Tikhonov solution `min Σ (c_k − y_k)²/σ_k² + Σ c_k²/P_k`) is per coefficient:
//!
//! - measured: `ĉ_k = P_k / (P_k + σ_k²) · y_k` (unchanged when `σ_k = 0`),
//! - unmeasured: `ĉ_k = 0`, the prior mean (a diagonal prior carries no information from the
//!   measured coefficients to the others, so the completion is the prior mean),
//!
//! and the image is the inverse transform of `ĉ`: one FWHT, closed form.
//!
//! Priors ([`Prior`]):
//! - [`Prior::PowerLaw`] (default): `P_k = A · (1 + s_row² + s_col²)^(−p)` in the 2-D sequency of
//!   pattern `k`, `p = 1` by default — the `1/f²` power spectrum of natural and piecewise-constant
//!   scenes, with Walsh sequency standing in for frequency. The amplitude `A` is fitted to the
//!   data (empirical Bayes): `A = Σ max(y_k² − σ_k², 0) / Σ shape_k` over the measured `k ≠ 0`.
//! - [`Prior::Energy`]: `P_k` given per natural index, e.g. the mean squared normalised
//!   coefficients of a set of images ([`crate::order::LearnedOrder::energy`]).

use std::sync::Arc;

use onepix_core::ordering::sequency;

use crate::CsError;

/// Default exponent `p` of [`Prior::PowerLaw`].
pub const DEFAULT_EXPONENT: f64 = 1.0;

/// Prior variance of the normalised Walsh–Hadamard coefficients.
#[derive(Debug, Clone, PartialEq)]
pub enum Prior {
    /// `P_k ∝ (1 + s_row² + s_col²)^(−exponent)`, amplitude fitted to the measurements.
    PowerLaw {
        /// The exponent `p` (finite, ≥ 0).
        exponent: f64,
    },
    /// `P_k` per natural index (n² values, finite, ≥ 0).
    Energy(Arc<Vec<f64>>),
}

impl Default for Prior {
    fn default() -> Self {
        Prior::PowerLaw {
            exponent: DEFAULT_EXPONENT,
        }
    }
}

/// Power-law shape `(1 + s_row² + s_col²)^(−p)` of every natural index of an `n`×`n` basis.
pub fn power_law_shape(n: usize, exponent: f64) -> Vec<f64> {
    let s: Vec<f64> = (0..n).map(|u| sequency(u, n) as f64).collect();
    let mut shape = Vec::with_capacity(n * n);
    for &sr in &s {
        for &sc in &s {
            shape.push((1.0 + sr * sr + sc * sc).powf(-exponent));
        }
    }
    shape
}

/// The posterior-mean coefficients, natural order, n² values (`y`, `sigma` per measured row).
pub(crate) fn coefficients(
    n: usize,
    measured: &[u32],
    y: &[f64],
    sigma: &[f64],
    prior: &Prior,
) -> Result<Vec<f64>, CsError> {
    let count = n * n;
    let variance: Vec<f64> = match prior {
        Prior::PowerLaw { exponent } => {
            if !(exponent.is_finite() && *exponent >= 0.0) {
                return Err(CsError::InvalidParameter {
                    field: "prior.exponent",
                    value: *exponent,
                    allowed: "finite ≥ 0",
                });
            }
            let shape = power_law_shape(n, *exponent);
            let (mut excess, mut total) = (0.0, 0.0);
            for ((&k, &yk), &sk) in measured.iter().zip(y).zip(sigma) {
                if k != 0 {
                    excess += (yk * yk - sk * sk).max(0.0);
                    total += shape[k as usize];
                }
            }
            let amplitude = if total > 0.0 { excess / total } else { 0.0 };
            shape.into_iter().map(|s| amplitude * s).collect()
        }
        Prior::Energy(energy) => {
            if energy.len() != count {
                return Err(CsError::PriorLength {
                    len: energy.len(),
                    expected: count,
                    size: n,
                });
            }
            if let Some(&bad) = energy.iter().find(|e| !(e.is_finite() && **e >= 0.0)) {
                return Err(CsError::InvalidParameter {
                    field: "prior.energy",
                    value: bad,
                    allowed: "finite ≥ 0",
                });
            }
            energy.as_ref().clone()
        }
    };
    let mut c = vec![0.0; count];
    for ((&k, &yk), &sk) in measured.iter().zip(y).zip(sigma) {
        let p = variance[k as usize];
        let noise = sk * sk;
        c[k as usize] = if noise == 0.0 || k == 0 {
            yk
        } else {
            p / (p + noise) * yk
        };
    }
    Ok(c)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn power_law_shape_follows_sequency() {
        let n = 4;
        let shape = power_law_shape(n, 1.0);
        assert_eq!(shape[0], 1.0);
        // Natural 1-D function 1 of length 4 has sequency 3 (+ − + −), 2 has 1 (+ + − −).
        assert!((shape[1] - 1.0 / 10.0).abs() < 1e-15);
        assert!((shape[2] - 1.0 / 2.0).abs() < 1e-15);
        assert!((shape[2 * n + 2] - 1.0 / 3.0).abs() < 1e-15);
    }

    #[test]
    fn wiener_factors_shrink_noisy_coefficients_only() {
        let n = 2;
        let measured = [0u32, 1, 2, 3];
        let y = [1.0, 0.5, 0.2, 0.1];
        let energy = Prior::Energy(Arc::new(vec![1.0, 0.25, 0.01, 0.0]));
        let c = coefficients(n, &measured, &y, &[0.0, 0.5, 0.1, 0.1], &energy).unwrap();
        assert_eq!(c[0], 1.0);
        assert!((c[1] - 0.25).abs() < 1e-15); // 0.25 / (0.25 + 0.25)
        assert!((c[2] - 0.1).abs() < 1e-15); // 0.01 / (0.01 + 0.01)
        assert_eq!(c[3], 0.0);
        let exact = coefficients(n, &measured, &y, &[0.0; 4], &energy).unwrap();
        assert_eq!(exact, y.to_vec());
        assert!(matches!(
            coefficients(
                n,
                &measured,
                &y,
                &[0.0; 4],
                &Prior::Energy(Arc::new(vec![1.0]))
            ),
            Err(CsError::PriorLength { len: 1, .. })
        ));
    }
}
