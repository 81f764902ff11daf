//! Tikhonov / denoised completion of the Walsh–Hadamard coefficients.
//!
//! Model: the normalised coefficients `y` of the image have a Gaussian prior with mean `m`
//! (`m_0 = 1`, the DC term fixed by the normalisation, `m_k = 0` otherwise) and covariance `Σ`; a
//! measured one is seen as `y_k + e_k`, `e_k ~ N(0, σ_k²)`. The posterior mean (the Wiener / MAP
//! estimate, also the Tikhonov solution) is SPyRiT's denoised completion:
//!
//! - `z = (Σ_mm + D)⁻¹ (y_m − m_m)`, `D = diag(σ_k²)`,
//! - unmeasured: `ŷ_u = m_u + Σ_um z`,
//! - measured: `ŷ_m = m_m + Σ_mm z`, evaluated as the algebraically equal `y_m − D z` so that
//!   noiseless data are kept exactly (to the jitter) whatever the solver accuracy,
//!
//! and the image is the inverse transform of `ŷ`.
//!
//! Priors ([`Prior`]):
//! - [`Prior::Markov`] (default, used by `Method::Tikhonov`): a separable stationary image-domain
//!   prior, pixel covariance `s²·(C ⊗ C + η·I)` with `C[i][j] = ρ^|i−j|` (ρ = [`DEFAULT_RHO`],
//!   η = [`NUGGET`]), so in the natural-order Walsh–Hadamard domain `Σ = s²·(A ⊗ A + η·N²·I)`,
//!   `A = H C H` (H the N×N Sylvester matrix;
//!   coefficient `k = u·N + v` is row sequency index `u`, column `v`). It couples coefficients, so
//!   unmeasured ones are filled from the measured ones. The system is solved by Jacobi-
//!   preconditioned conjugate gradients (relative residual [`CG_TOLERANCE`] or the iteration
//!   cap); a product with `Σ_mm` costs `O(M·N + M·r)` for `M` measured coefficients in `r`
//!   distinct rows, the final `Σ_·m z = A Z A` `O(N³)`. The scale `s²` is fitted to the data
//!   (empirical Bayes): `s² = Σ max(y_k² − σ_k², 0) / Σ Σ_kk/s²` over the measured `k ≠ 0`.
//!   Noiseless coefficients get `D_k = JITTER · s² · mean(Σ_kk/s²)`.
//! - [`Prior::PowerLaw`]: diagonal `P_k = A · (1 + s_row² + s_col²)^(−p)` in the 2-D sequency of
//!   pattern `k`, `p = 1` by default — the `1/f²` power spectrum of natural and piecewise-constant
//!   scenes, with Walsh sequency standing in for frequency. The amplitude `A` is fitted to the
//!   data as above. Closed form per coefficient: measured `ĉ_k = P_k / (P_k + σ_k²) · y_k`,
//!   unmeasured `ĉ_k = 0` (a diagonal prior carries no information to the others).
//! - [`Prior::Energy`]: diagonal `P_k` given per natural index, e.g. the mean squared normalised
//!   coefficients of a set of images ([`crate::order::LearnedOrder::energy`]); closed form.

use std::sync::Arc;

use onepix_core::ordering::sequency;

use crate::CsError;

/// Default exponent `p` of [`Prior::PowerLaw`].
pub const DEFAULT_EXPONENT: f64 = 1.0;
/// Default pixel correlation `ρ` of neighbouring rows / columns in [`Prior::Markov`].
pub const DEFAULT_RHO: f64 = 0.95;
/// Relative residual `‖r‖/‖b‖` at which the conjugate gradients of [`Prior::Markov`] stop.
pub const CG_TOLERANCE: f64 = 1e-8;
/// Noise variance given to noiseless coefficients in [`Prior::Markov`], relative to the mean
/// prior variance of the measured coefficients (keeps `Σ_mm + D` positive definite).
pub const JITTER: f64 = 1e-12;
/// White "nugget" `η` of [`Prior::Markov`]: pixel covariance `s²·(C ⊗ C + η·I)`. Keeps the prior
/// variance of high-sequency coefficients from vanishing (without it, `tikhonov` lost 4 dB to
/// zero-fill on the logo phantom at full sampling, 42 µW; η = 0.03 was the best of
/// {0, 1e-3, 1e-2, 0.03, 0.1} there and costs ≤ 0.5 dB at 25 %), and improves the conditioning.
pub const NUGGET: f64 = 0.03;

/// Prior (co)variance of the normalised Walsh–Hadamard coefficients.
#[derive(Debug, Clone, PartialEq)]
pub enum Prior {
    /// Separable stationary image prior `C[i][j] = ρ^|i−j|` per axis (default, ρ = 0.95):
    /// fills unmeasured coefficients from the measured ones.
    Markov {
        /// Correlation `ρ` of neighbouring pixels (finite, in [0, 1)).
        rho: f64,
    },
    /// Diagonal `P_k ∝ (1 + s_row² + s_col²)^(−exponent)`, amplitude fitted to the measurements.
    PowerLaw {
        /// The exponent `p` (finite, ≥ 0).
        exponent: f64,
    },
    /// Diagonal `P_k` per natural index (n² values, finite, ≥ 0).
    Energy(Arc<Vec<f64>>),
}

impl Default for Prior {
    fn default() -> Self {
        Prior::Markov { rho: DEFAULT_RHO }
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

/// The posterior mean of [`complete`] and how its solver ended.
#[derive(Debug, Clone, PartialEq)]
pub(crate) struct Completion {
    /// Posterior-mean coefficients, natural order, n² values.
    pub coefficients: Vec<f64>,
    /// Conjugate-gradient iterations (0 for the closed-form diagonal priors).
    pub iterations: usize,
    /// Whether the solver reached [`CG_TOLERANCE`] (always true for the diagonal priors).
    pub converged: bool,
}

/// The posterior-mean coefficients, natural order, n² values (`y`, `sigma` per measured row).
#[cfg(test)]
pub(crate) fn coefficients(
    n: usize,
    measured: &[u32],
    y: &[f64],
    sigma: &[f64],
    prior: &Prior,
) -> Result<Vec<f64>, CsError> {
    complete(n, measured, y, sigma, prior, 1000).map(|c| c.coefficients)
}

/// The posterior mean under `prior`, at most `max_iterations` CG iterations ([`Prior::Markov`]).
pub(crate) fn complete(
    n: usize,
    measured: &[u32],
    y: &[f64],
    sigma: &[f64],
    prior: &Prior,
    max_iterations: usize,
) -> Result<Completion, CsError> {
    let count = n * n;
    let variance: Vec<f64> = match prior {
        Prior::Markov { rho } => {
            if !(rho.is_finite() && (0.0..1.0).contains(rho)) {
                return Err(CsError::InvalidParameter {
                    field: "prior.rho",
                    value: *rho,
                    allowed: "finite in [0, 1)",
                });
            }
            return markov(n, measured, y, sigma, *rho, max_iterations);
        }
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
    Ok(Completion {
        coefficients: c,
        iterations: 0,
        converged: true,
    })
}

/// `A = H C H` for `C[i][j] = ρ^|i−j|`, N×N row-major (symmetric).
pub fn markov_hadamard(n: usize, rho: f64) -> Vec<f64> {
    let mut a: Vec<f64> = (0..n * n)
        .map(|p| rho.powi((p / n).abs_diff(p % n) as i32))
        .collect();
    // Rows: C·H; C·H transposed is H·C (both symmetric); rows again: H·C·H.
    for pass in 0..2 {
        for row in a.chunks_exact_mut(n) {
            onepix_fwht::fwht(row).expect("power-of-two size");
        }
        if pass == 0 {
            for i in 0..n {
                for j in i + 1..n {
                    a.swap(i * n + j, j * n + i);
                }
            }
        }
    }
    a
}

/// Products with `Σ/s² = A ⊗ A` restricted to the measured coefficients.
struct MarkovOperator<'a> {
    n: usize,
    a: &'a [f64],
    measured: &'a [u32],
    /// Distinct rows `u` of the measured coefficients.
    rows: Vec<usize>,
    /// Scratch `T = Z·A`, only `rows` used.
    t: Vec<f64>,
}

impl<'a> MarkovOperator<'a> {
    fn new(n: usize, a: &'a [f64], measured: &'a [u32]) -> Self {
        let mut seen = vec![false; n];
        for &k in measured {
            seen[k as usize / n] = true;
        }
        let rows = (0..n).filter(|&u| seen[u]).collect();
        Self {
            n,
            a,
            measured,
            rows,
            t: vec![0.0; n * n],
        }
    }

    /// `T = Z·A` on the used rows, `Z` the N×N scatter of `x` (one value per measured coefficient).
    fn load(&mut self, x: &[f64]) {
        let n = self.n;
        for &u in &self.rows {
            self.t[u * n..(u + 1) * n].fill(0.0);
        }
        for (&k, &xk) in self.measured.iter().zip(x) {
            let (u, v) = (k as usize / n, k as usize % n);
            let row = &self.a[v * n..(v + 1) * n];
            for (t, &av) in self.t[u * n..(u + 1) * n].iter_mut().zip(row) {
                *t += xk * av;
            }
        }
    }

    /// `out = (A Z A)` at the measured coefficients.
    fn apply(&mut self, x: &[f64], out: &mut [f64]) {
        self.load(x);
        let n = self.n;
        for (o, &k) in out.iter_mut().zip(self.measured) {
            let (u, v) = (k as usize / n, k as usize % n);
            *o = self
                .rows
                .iter()
                .map(|&i| self.a[u * n + i] * self.t[i * n + v])
                .sum();
        }
    }

    /// `A Z A` at every coefficient, N×N row-major.
    fn apply_full(&mut self, x: &[f64]) -> Vec<f64> {
        self.load(x);
        let n = self.n;
        let mut out = vec![0.0; n * n];
        for u in 0..n {
            let row = &mut out[u * n..(u + 1) * n];
            for &i in &self.rows {
                let a = self.a[u * n + i];
                for (o, &t) in row.iter_mut().zip(&self.t[i * n..(i + 1) * n]) {
                    *o += a * t;
                }
            }
        }
        out
    }
}

/// Denoised completion under [`Prior::Markov`] (see the module documentation).
fn markov(
    n: usize,
    measured: &[u32],
    y: &[f64],
    sigma: &[f64],
    rho: f64,
    max_iterations: usize,
) -> Result<Completion, CsError> {
    let a = markov_hadamard(n, rho);
    // White "nugget" of the pixel covariance: H (η I) H per axis pair adds η·N² on the diagonal.
    let nugget = NUGGET * (n * n) as f64;
    let diag = |k: u32| a[(k as usize / n) * (n + 1)] * a[(k as usize % n) * (n + 1)] + nugget;
    // Data minus the prior mean (1 at DC, 0 elsewhere).
    let b: Vec<f64> = measured
        .iter()
        .zip(y)
        .map(|(&k, &yk)| if k == 0 { yk - 1.0 } else { yk })
        .collect();
    let (mut excess, mut total) = (0.0, 0.0);
    for ((&k, &yk), &sk) in measured.iter().zip(y).zip(sigma) {
        if k != 0 {
            excess += (yk * yk - sk * sk).max(0.0);
            total += diag(k);
        }
    }
    let scale = if total > 0.0 { excess / total } else { 0.0 };
    let mut prior_mean = vec![0.0; n * n];
    prior_mean[0] = 1.0;
    if scale == 0.0 || measured.is_empty() {
        // No signal above the noise: the prior mean (uniform image), DC as measured.
        if let Some(pos) = measured.iter().position(|&k| k == 0) {
            prior_mean[0] = y[pos];
        }
        return Ok(Completion {
            coefficients: prior_mean,
            iterations: 0,
            converged: true,
        });
    }
    // Work with Σ/s²: D/s².
    let mean_diag = measured.iter().map(|&k| diag(k)).sum::<f64>() / measured.len() as f64;
    let d: Vec<f64> = sigma
        .iter()
        .map(|&s| {
            let v = s * s / scale;
            if v > 0.0 {
                v
            } else {
                JITTER * mean_diag
            }
        })
        .collect();
    let precond: Vec<f64> = measured
        .iter()
        .zip(&d)
        .map(|(&k, &dk)| 1.0 / (diag(k) + dk))
        .collect();
    let mut op = MarkovOperator::new(n, &a, measured);
    let m = measured.len();
    // Preconditioned CG on (Σ_mm + D) z = b.
    let b_norm = b.iter().map(|v| v * v).sum::<f64>().sqrt();
    let mut z = vec![0.0; m];
    let mut r = b.clone();
    let mut pz: Vec<f64> = r.iter().zip(&precond).map(|(r, p)| r * p).collect();
    let mut p = pz.clone();
    let mut ap = vec![0.0; m];
    let mut rz: f64 = r.iter().zip(&pz).map(|(a, b)| a * b).sum();
    let mut iterations = 0;
    let mut converged = b_norm == 0.0;
    while !converged && iterations < max_iterations {
        op.apply(&p, &mut ap);
        for ((o, &pk), &dk) in ap.iter_mut().zip(&p).zip(&d) {
            *o += (dk + nugget) * pk;
        }
        let pap: f64 = p.iter().zip(&ap).map(|(a, b)| a * b).sum();
        if pap.is_nan() || pap <= 0.0 {
            break;
        }
        let alpha = rz / pap;
        for i in 0..m {
            z[i] += alpha * p[i];
            r[i] -= alpha * ap[i];
        }
        iterations += 1;
        let r_norm = r.iter().map(|v| v * v).sum::<f64>().sqrt();
        if r_norm <= CG_TOLERANCE * b_norm {
            converged = true;
            break;
        }
        for i in 0..m {
            pz[i] = r[i] * precond[i];
        }
        let rz_next: f64 = r.iter().zip(&pz).map(|(a, b)| a * b).sum();
        let beta = rz_next / rz;
        rz = rz_next;
        for i in 0..m {
            p[i] = pz[i] + beta * p[i];
        }
    }
    let mut c = op.apply_full(&z);
    c[0] += 1.0;
    // Measured: y − D z (= m + Σ_mm z at the exact solution), data-consistent without noise.
    for (((&k, &yk), &dk), &zk) in measured.iter().zip(y).zip(&d).zip(&z) {
        c[k as usize] = yk - dk * zk;
    }
    Ok(Completion {
        coefficients: c,
        iterations,
        converged,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn markov_hadamard_is_h_c_h() {
        let n = 8;
        let rho: f64 = 0.9;
        let a = markov_hadamard(n, rho);
        let h = |i: usize, j: usize| {
            if (i & j).count_ones().is_multiple_of(2) {
                1.0
            } else {
                -1.0
            }
        };
        for u in 0..n {
            for v in 0..n {
                let mut e = 0.0;
                for i in 0..n {
                    for j in 0..n {
                        e += h(u, i) * rho.powi(i.abs_diff(j) as i32) * h(j, v);
                    }
                }
                assert!((a[u * n + v] - e).abs() < 1e-12, "{u},{v}");
            }
        }
    }

    #[test]
    #[allow(clippy::needless_range_loop)]
    fn markov_completion_matches_the_dense_posterior_mean() {
        let n = 4;
        let rho = 0.8;
        let a = markov_hadamard(n, rho);
        let measured = [0u32, 1, 4, 5, 10, 3];
        let y = [1.0, 0.3, -0.2, 0.1, 0.05, -0.02];
        let sigma = [0.0, 0.05, 0.02, 0.0, 0.1, 0.01];
        let got = complete(n, &measured, &y, &sigma, &Prior::Markov { rho }, 100).unwrap();
        assert!(got.converged && got.iterations > 0);
        // Dense: Σ_kl = s²·(A[u_k][u_l]·A[v_k][v_l] + η·N²·δ_kl), s² fitted as in `markov`.
        let cov = |k: usize, l: usize| {
            let white = if k == l { NUGGET * (n * n) as f64 } else { 0.0 };
            a[(k / n) * n + l / n] * a[(k % n) * n + l % n] + white
        };
        let (mut excess, mut total) = (0.0, 0.0);
        for i in 1..measured.len() {
            excess += (y[i] * y[i] - sigma[i] * sigma[i]).max(0.0);
            total += cov(measured[i] as usize, measured[i] as usize);
        }
        let s2 = excess / total;
        let m = measured.len();
        let mut mat: Vec<Vec<f64>> = (0..m)
            .map(|i| {
                let mut row: Vec<f64> = (0..m)
                    .map(|j| s2 * cov(measured[i] as usize, measured[j] as usize))
                    .collect();
                row[i] += sigma[i] * sigma[i];
                row.push(if i == 0 { y[i] - 1.0 } else { y[i] });
                row
            })
            .collect();
        for c in 0..m {
            let p = (c..m)
                .max_by(|&i, &j| mat[i][c].abs().total_cmp(&mat[j][c].abs()))
                .unwrap();
            mat.swap(c, p);
            for r in 0..m {
                if r != c {
                    let f = mat[r][c] / mat[c][c];
                    for k in c..=m {
                        mat[r][k] -= f * mat[c][k];
                    }
                }
            }
        }
        let z: Vec<f64> = (0..m).map(|i| mat[i][m] / mat[i][i]).collect();
        for k in 0..n * n {
            let mean = if k == 0 { 1.0 } else { 0.0 };
            let e = mean
                + (0..m)
                    .map(|j| s2 * cov(k, measured[j] as usize) * z[j])
                    .sum::<f64>();
            assert!(
                (got.coefficients[k] - e).abs() < 1e-9,
                "k={k}: {} vs {e}",
                got.coefficients[k]
            );
        }
        assert!(matches!(
            complete(n, &measured, &y, &sigma, &Prior::Markov { rho: 1.0 }, 10),
            Err(CsError::InvalidParameter {
                field: "prior.rho",
                ..
            })
        ));
    }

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
