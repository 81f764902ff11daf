//! The linear operators of the compressive problems.
//!
//! Images here are in *internal units* `u = N²·x`, `x` the image in the units of
//! [`onepix_core::reconstruct`], so `u` is O(1) whatever N (the zero-fill image of a scene is
//! `O/mean(O)` up to the bench's throughput). With `Q = H/N` the orthonormal (and symmetric)
//! natural-order Walsh–Hadamard matrix, the normalised signal of pattern `k` is
//! `y_k = (Q·u)_k / N`, so the data are `b = N·y` and the sampled operator is `A = S·Q`, `S` the
//! row selection of the measured patterns: `‖A‖ = 1` and `Aᵀ = Qᵀ·Sᵀ = Q·Sᵀ`. One application of
//! `A` or `Aᵀ` is one FWHT.
//!
//! The total variation uses forward differences with Neumann boundaries (the difference across
//! the last row/column is zero), `∇: R^{N²} → R^{2N²}`, and `div = −∇ᵀ`; `‖∇‖² ≤ 8`.

use onepix_fwht::fwht_parallel;

use crate::CsError;

/// `data ← Q·data` (orthonormal FWHT, `Q = H/√len`), one transform.
pub(crate) fn orthonormal_fwht(data: &mut [f64], threads: usize) -> Result<(), CsError> {
    fwht_parallel(data, threads.max(1))?;
    let factor = 1.0 / (data.len() as f64).sqrt();
    data.iter_mut().for_each(|v| *v *= factor);
    Ok(())
}

/// `A = S·Q`: an `n`×`n` image to the orthonormal Walsh–Hadamard coefficients of the measured
/// patterns (natural indices `measured`, in that order).
#[derive(Debug, Clone)]
pub struct SampledHadamard {
    n: usize,
    measured: Vec<u32>,
    threads: usize,
}

impl SampledHadamard {
    /// The operator for an `n`×`n` basis sampled at the natural indices `measured` (distinct, < n²).
    pub fn new(n: usize, measured: &[u32], threads: usize) -> Result<Self, CsError> {
        onepix_core::ordering::check_size(n).map_err(|_| CsError::InvalidSize { size: n })?;
        let count = n * n;
        let mut seen = vec![false; count];
        for (position, &k) in measured.iter().enumerate() {
            let slot = seen.get_mut(k as usize).ok_or(CsError::PatternOutOfRange {
                position,
                pattern: k,
                count,
            })?;
            if *slot {
                return Err(CsError::DuplicatePattern {
                    position,
                    pattern: k,
                });
            }
            *slot = true;
        }
        Ok(Self {
            n,
            measured: measured.to_vec(),
            threads,
        })
    }

    /// Image side N.
    pub fn size(&self) -> usize {
        self.n
    }

    /// Number of measured patterns M.
    pub fn rows(&self) -> usize {
        self.measured.len()
    }

    /// `out = A·image` (length M, in measured order); `image` has n² values.
    ///
    /// # Panics
    /// If `image.len() != n²` or `out.len() != M` (programmer error).
    pub fn apply(&self, image: &[f64], out: &mut [f64]) -> Result<(), CsError> {
        assert_eq!(image.len(), self.n * self.n, "image length");
        assert_eq!(out.len(), self.measured.len(), "output length");
        let mut full = image.to_vec();
        orthonormal_fwht(&mut full, self.threads)?;
        for (o, &k) in out.iter_mut().zip(&self.measured) {
            *o = full[k as usize];
        }
        Ok(())
    }

    /// `image = Aᵀ·coefficients` (coefficients in measured order, image n² values).
    ///
    /// # Panics
    /// If `coefficients.len() != M` or `image.len() != n²` (programmer error).
    pub fn adjoint(&self, coefficients: &[f64], image: &mut [f64]) -> Result<(), CsError> {
        assert_eq!(
            coefficients.len(),
            self.measured.len(),
            "coefficient length"
        );
        assert_eq!(image.len(), self.n * self.n, "image length");
        image.fill(0.0);
        for (&c, &k) in coefficients.iter().zip(&self.measured) {
            image[k as usize] = c;
        }
        orthonormal_fwht(image, self.threads)
    }
}

/// `(gx, gy) = ∇u`: forward differences along columns (x, within a row) and rows (y), Neumann.
///
/// # Panics
/// If any slice is not n² long (programmer error).
pub fn gradient(n: usize, u: &[f64], gx: &mut [f64], gy: &mut [f64]) {
    assert!(u.len() == n * n && gx.len() == n * n && gy.len() == n * n);
    for i in 0..n {
        let row = &u[i * n..(i + 1) * n];
        let gxr = &mut gx[i * n..(i + 1) * n];
        for j in 0..n - 1 {
            gxr[j] = row[j + 1] - row[j];
        }
        gxr[n - 1] = 0.0;
        let gyr = &mut gy[i * n..(i + 1) * n];
        if i + 1 < n {
            let next = &u[(i + 1) * n..(i + 2) * n];
            for j in 0..n {
                gyr[j] = next[j] - row[j];
            }
        } else {
            gyr.fill(0.0);
        }
    }
}

/// `out = div(px, py) = −∇ᵀ(px, py)`, the exact negative adjoint of [`gradient`].
///
/// # Panics
/// If any slice is not n² long (programmer error).
pub fn divergence(n: usize, px: &[f64], py: &[f64], out: &mut [f64]) {
    assert!(px.len() == n * n && py.len() == n * n && out.len() == n * n);
    for i in 0..n {
        let o = &mut out[i * n..(i + 1) * n];
        let pxr = &px[i * n..(i + 1) * n];
        // x part: p[j] (if j < n−1) − p[j−1] (if j > 0).
        o[0] = pxr[0];
        for j in 1..n - 1 {
            o[j] = pxr[j] - pxr[j - 1];
        }
        o[n - 1] = -pxr[n - 2];
        let pyr = &py[i * n..(i + 1) * n];
        if i + 1 < n {
            for j in 0..n {
                o[j] += pyr[j];
            }
        }
        if i > 0 {
            let prev = &py[(i - 1) * n..i * n];
            for j in 0..n {
                o[j] -= prev[j];
            }
        }
    }
}

/// Isotropic total variation `Σ √((∂x u)² + (∂y u)²)` (forward differences, Neumann).
///
/// # Panics
/// If `u.len() != n²` (programmer error).
pub fn total_variation(n: usize, u: &[f64]) -> f64 {
    assert_eq!(u.len(), n * n, "image length");
    let mut tv = 0.0;
    for i in 0..n {
        let row = &u[i * n..(i + 1) * n];
        let next = if i + 1 < n {
            Some(&u[(i + 1) * n..(i + 2) * n])
        } else {
            None
        };
        for j in 0..n {
            let dx = if j + 1 < n { row[j + 1] - row[j] } else { 0.0 };
            let dy = next.map_or(0.0, |r| r[j] - row[j]);
            tv += (dx * dx + dy * dy).sqrt();
        }
    }
    tv
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Deterministic pseudo-random values in [−1, 1) (SplitMix64).
    fn values(seed: u64, len: usize) -> Vec<f64> {
        let mut s = seed;
        (0..len)
            .map(|_| {
                s = s.wrapping_add(0x9E37_79B9_7F4A_7C15);
                let mut z = s;
                z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
                z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
                z ^= z >> 31;
                (z >> 11) as f64 / (1u64 << 52) as f64 - 1.0
            })
            .collect()
    }

    #[test]
    fn sampled_hadamard_passes_the_dot_product_test() {
        for n in [2usize, 8, 32] {
            let count = n * n;
            // Every third pattern, in a scrambled order.
            let measured: Vec<u32> = (0..count as u32).filter(|k| k % 3 == 0).rev().collect();
            let op = SampledHadamard::new(n, &measured, 1).unwrap();
            let u = values(1, count);
            let v = values(2, measured.len());
            let mut au = vec![0.0; measured.len()];
            op.apply(&u, &mut au).unwrap();
            let mut atv = vec![0.0; count];
            op.adjoint(&v, &mut atv).unwrap();
            let lhs: f64 = au.iter().zip(&v).map(|(a, b)| a * b).sum();
            let rhs: f64 = u.iter().zip(&atv).map(|(a, b)| a * b).sum();
            assert!(
                (lhs - rhs).abs() <= 1e-12 * lhs.abs().max(1.0),
                "n={n}: {lhs} vs {rhs}"
            );
            // Full sampling: A is orthonormal, AᵀA = I.
            let all: Vec<u32> = (0..count as u32).collect();
            let full = SampledHadamard::new(n, &all, 1).unwrap();
            let mut c = vec![0.0; count];
            full.apply(&u, &mut c).unwrap();
            let mut back = vec![0.0; count];
            full.adjoint(&c, &mut back).unwrap();
            let err = u
                .iter()
                .zip(&back)
                .fold(0.0f64, |m, (a, b)| m.max((a - b).abs()));
            assert!(err <= 1e-13, "n={n}: {err:e}");
        }
    }

    #[test]
    fn divergence_is_minus_the_adjoint_of_the_gradient() {
        for n in [2usize, 5, 16] {
            let count = n * n;
            let u = values(3, count);
            let (px, py) = (values(4, count), values(5, count));
            let (mut gx, mut gy) = (vec![0.0; count], vec![0.0; count]);
            gradient(n, &u, &mut gx, &mut gy);
            let mut div = vec![0.0; count];
            divergence(n, &px, &py, &mut div);
            let lhs: f64 = gx.iter().zip(&px).map(|(a, b)| a * b).sum::<f64>()
                + gy.iter().zip(&py).map(|(a, b)| a * b).sum::<f64>();
            let rhs: f64 = -u.iter().zip(&div).map(|(a, b)| a * b).sum::<f64>();
            assert!((lhs - rhs).abs() <= 1e-12, "n={n}: {lhs} vs {rhs}");
        }
    }

    #[test]
    fn total_variation_of_a_step_is_its_length_times_its_height() {
        let n = 8;
        let u: Vec<f64> = (0..n * n)
            .map(|p| if p % n >= 3 { 2.5 } else { 0.0 })
            .collect();
        assert!((total_variation(n, &u) - 2.5 * n as f64).abs() < 1e-12);
        assert_eq!(total_variation(n, &vec![1.0; n * n]), 0.0);
    }

    #[test]
    fn operator_rejects_bad_patterns() {
        assert!(matches!(
            SampledHadamard::new(4, &[0, 16], 1),
            Err(CsError::PatternOutOfRange { position: 1, .. })
        ));
        assert!(matches!(
            SampledHadamard::new(4, &[0, 3, 3], 1),
            Err(CsError::DuplicatePattern { position: 2, .. })
        ));
        assert!(matches!(
            SampledHadamard::new(3, &[0], 1),
            Err(CsError::InvalidSize { size: 3 })
        ));
    }
}
