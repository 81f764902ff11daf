//! The bench's precomputed physics and the per-measurement kernels of each fidelity level.
//!
//! Everything that does not depend on the pattern is computed once when the bench is built: the
//! photon rate, responsivity, dark current, noise variances and — the reason `fast` is fast — the
//! FWHTs of the scene's optical weights, from which the mean light of every Walsh–Hadamard half
//! is one table look-up. A measurement is then a handful of multiplications and one normal draw.

use crate::bench::BenchConfig;
use crate::extras::Extras;
use crate::fidelity::{
    photon_skewness, Fidelity, AUTO_SKEWNESS_TOLERANCE, AUTO_VARIANCE_TOLERANCE,
};
use crate::rng::{measurement_rng, normal, poisson, stream_key, PoissonSampler};
use crate::SimError;
use onepix_core::{BitMask, Sample};
use onepix_physics::constants::ELEMENTARY_CHARGE_C;
use std::sync::Arc;

/// Below this many photons per second on the detector the paper's photon-matrix term is drawn as
/// a (scaled) Poisson in `fast`; above it a Gaussian of the same mean and variance (skewness < 1 %).
pub const FAST_GAUSSIAN_MIN_PHOTONS: f64 = 1e4;

/// Largest pattern side the literal `paper` level accepts.
pub const PAPER_MAX_SIZE: usize = 64;

/// Code bit marking a pattern as an arbitrary mask (index into [`Loaded::masks`]).
pub(crate) const MASK_FLAG: u32 = 1 << 31;

/// Stream purposes, so the drift walk never shares randomness with the measurement noise.
const PURPOSE_NOISE: u64 = 1;
/// See [`PURPOSE_NOISE`].
pub(crate) const PURPOSE_DRIFT: u64 = 2;

/// A mask pattern's weight sums, computed once at load (the slow path emulated DMDs use).
#[derive(Debug, Clone)]
pub(crate) struct MaskEntry {
    pub mask: Arc<BitMask>,
    /// Σ M·(on − off).
    pub sum_diff: f64,
    /// Σ M·(on² − off²).
    pub sum_diff_sq: f64,
}

/// The content of the simulated pattern memory, in a compact form: one `u32` per pattern.
///
/// Walsh half `k`, polarity `s` is `k << 1 | s` (s = 1 for negative); a mask is
/// `MASK_FLAG | index` into `masks`. N ≤ 2048 keeps `k << 1` below 2²³.
#[derive(Debug, Clone, Default)]
pub(crate) struct Loaded {
    pub codes: Vec<u32>,
    pub masks: Vec<MaskEntry>,
}

/// Precomputed, immutable physics of one bench.
#[derive(Debug)]
pub(crate) struct Model {
    pub size: usize,
    /// The concrete level in use (never `Auto`).
    pub fidelity: Fidelity,
    /// `[fwht(on − off)_k, fwht(on² − off²)_k]`, interleaved so one look-up is one cache line.
    pub coeffs: Vec<[f64; 2]>,
    pub off_sum: f64,
    pub off_sq_sum: f64,
    pub on: Vec<f64>,
    pub off: Vec<f64>,
    /// g = floor(P_inp/E_γ)/N²: photons per second per unit of weight (Eqs. 14–15).
    pub photons_per_weight: f64,
    /// R·E_γ: the current of one photon per second.
    pub photon_current_a: f64,
    /// R·E_γ·g: mean photocurrent per unit of weight.
    pub signal_a_per_weight: f64,
    /// (R·E_γ)²·g: photon-matrix current variance per unit of squared weight.
    pub photon_var_a2_per_weight2: f64,
    pub background_a: f64,
    pub dark_a: f64,
    /// 2qB: shot-noise variance per ampere of mean current (Eqs. 8–9).
    pub shot_a2_per_a: f64,
    pub thermal_a: f64,
    pub electronics_a: f64,
    /// σ_th² + σ_e².
    pub gaussian_var_a2: f64,
    /// τ, the photon-counting window.
    pub window_s: f64,
    pub extras: Extras,
    pub max_photocurrent_a: Option<f64>,
    pub apply_read_out: bool,
    pub drift: bool,
    pub noise_key: u64,
    pub drift_key: u64,
    pub threads: usize,
}

impl Model {
    /// Precompute the physics for `config` (validated by the caller); `Auto` resolves over
    /// `measurements` (codes), or over every pattern when `None`.
    pub fn new(config: &BenchConfig, measurements: Option<&[u32]>) -> Result<Self, SimError> {
        let n = config.scene.size();
        let pixels = n * n;
        let weights = config.extras.optical_weights(&config.scene);
        let (on, off) = (weights.on, weights.off);
        if on.len() != pixels || off.len() != pixels {
            return Err(SimError::Acquisition {
                detail: format!(
                    "optical weights have {} / {} values for a {n}×{n} scene",
                    on.len(),
                    off.len()
                ),
            });
        }
        let threads = std::thread::available_parallelism()
            .map_or(1, |t| t.get())
            .min(4);
        let mut diff: Vec<f64> = on.iter().zip(&off).map(|(a, b)| a - b).collect();
        let mut diff_sq: Vec<f64> = on.iter().zip(&off).map(|(a, b)| a * a - b * b).collect();
        let fwht_threads = if pixels >= 1 << 16 { threads } else { 1 };
        onepix_fwht::fwht_parallel(&mut diff, fwht_threads)?;
        onepix_fwht::fwht_parallel(&mut diff_sq, fwht_threads)?;
        let coeffs: Vec<[f64; 2]> = diff.iter().zip(&diff_sq).map(|(&a, &b)| [a, b]).collect();
        drop((diff, diff_sq));
        let off_sum: f64 = off.iter().sum();
        let off_sq_sum: f64 = off.iter().map(|w| w * w).sum();

        let det = &config.detector;
        let photon_energy_j = onepix_physics::photon_energy_j(config.wavelength_m);
        // Eq. 14: an integer number of photons per second reaches the DMD.
        let photons_inp = (config.source_power_w / photon_energy_j).floor();
        let photons_per_weight = photons_inp / pixels as f64;
        let responsivity = det.responsivity_a_per_w(config.wavelength_m);
        let photon_current_a = responsivity * photon_energy_j;
        let bandwidth_hz = det.bandwidth_hz;
        let thermal_a = det.thermal_noise_a(config.temperature_k);
        let electronics_a = config
            .extras
            .electronics_sigma_a(config.temperature_k, bandwidth_hz);
        let window_s = config.integration_window_s.unwrap_or(0.5 / bandwidth_hz);
        let mut model = Self {
            size: n,
            fidelity: config.fidelity,
            coeffs,
            off_sum,
            off_sq_sum,
            on,
            off,
            photons_per_weight,
            photon_current_a,
            signal_a_per_weight: photon_current_a * photons_per_weight,
            photon_var_a2_per_weight2: photon_current_a * photon_current_a * photons_per_weight,
            background_a: responsivity * config.extras.background_power_w,
            dark_a: det.dark_current_a(config.temperature_k),
            shot_a2_per_a: 2.0 * ELEMENTARY_CHARGE_C * bandwidth_hz,
            thermal_a,
            electronics_a,
            gaussian_var_a2: thermal_a * thermal_a + electronics_a * electronics_a,
            window_s,
            max_photocurrent_a: det.max_photocurrent_a,
            apply_read_out: !config.extras.is_ideal(),
            drift: config.extras.source_drift.is_some(),
            extras: config.extras.clone(),
            noise_key: stream_key(config.seed, PURPOSE_NOISE),
            drift_key: stream_key(config.seed, PURPOSE_DRIFT),
            threads,
        };
        if model.fidelity == Fidelity::Auto {
            model.fidelity = match measurements {
                Some(codes) => model.resolve_auto(codes.iter().copied()),
                None => model.resolve_auto(0..(pixels as u32) * 2),
            };
        }
        if model.fidelity == Fidelity::Paper && n > PAPER_MAX_SIZE {
            return Err(SimError::PaperTooLarge {
                size: n,
                max: PAPER_MAX_SIZE,
            });
        }
        Ok(model)
    }

    /// `fast` if its predicted error against `photon` stays under the tolerances for the
    /// measurements `codes` (Walsh codes), else `photon`.
    ///
    /// `fast` and `photon` share mean and variance (with τ = 1/(2B)); they differ in shape, the
    /// Poisson skewness. The reconstruction is linear, so an image pixel's error is a ±-weighted
    /// sum of all measurement errors with equal weights, and its skewness is at most
    /// Σκ₃/(Σκ₂)^{3/2} (κ₃ = λ electrons, κ₂ = λ + Gaussian variance): that bound must stay under
    /// [`AUTO_SKEWNESS_TOLERANCE`]. A non-linear read-out (ADC, saturation) turns a skewed sample
    /// into a biased mean, so then every single measurement's skewness must stay under it too.
    /// The variance difference (the paper's photon-matrix term, a window τ ≠ 1/(2B)) must stay
    /// under [`AUTO_VARIANCE_TOLERANCE`] for every measurement.
    pub fn resolve_auto(&self, codes: impl Iterator<Item = u32>) -> Fidelity {
        let electrons_per_a = self.window_s / ELEMENTARY_CHARGE_C;
        let gaussian_electrons = self.gaussian_var_a2.sqrt() * electrons_per_a;
        let gaussian_var_e2 = gaussian_electrons * gaussian_electrons;
        let per_measurement = self.apply_read_out;
        let empty = Loaded::default();
        let (mut sum_k3, mut sum_k2) = (0.0, 0.0);
        for code in codes {
            let (a, a2) = self.sums(code, &empty);
            let mean = self.mean_current_a(a);
            let electrons = mean * electrons_per_a;
            sum_k3 += electrons;
            sum_k2 += electrons + gaussian_var_e2;
            if per_measurement
                && photon_skewness(electrons, gaussian_electrons) > AUTO_SKEWNESS_TOLERANCE
            {
                return Fidelity::Photon;
            }
            let fast_var = self.shot_a2_per_a * mean
                + self.gaussian_var_a2
                + self.photon_var_a2_per_weight2 * a2;
            let photon_var = mean * ELEMENTARY_CHARGE_C / self.window_s + self.gaussian_var_a2;
            if photon_var > 0.0
                && ((fast_var - photon_var) / photon_var).abs() > AUTO_VARIANCE_TOLERANCE
            {
                return Fidelity::Photon;
            }
        }
        if sum_k2 > 0.0 && sum_k3 / (sum_k2 * sum_k2.sqrt()) > AUTO_SKEWNESS_TOLERANCE {
            return Fidelity::Photon;
        }
        Fidelity::Fast
    }

    /// Weight sums `(A, A₂)` seen by the photodiode for pattern `code`: A = Σ w, A₂ = Σ w² with
    /// w = on where the mirror is on and off elsewhere.
    #[inline]
    pub fn sums(&self, code: u32, loaded: &Loaded) -> (f64, f64) {
        let (d, d2) = if code & MASK_FLAG != 0 {
            let m = &loaded.masks[(code & !MASK_FLAG) as usize];
            (m.sum_diff, m.sum_diff_sq)
        } else {
            // Σ H⁺_k·x = (X_0 + X_k)/2 and Σ H⁻_k·x = (X_0 − X_k)/2.
            let c0 = self.coeffs[0];
            let ck = self.coeffs[(code >> 1) as usize];
            if code & 1 == 0 {
                (0.5 * (c0[0] + ck[0]), 0.5 * (c0[1] + ck[1]))
            } else {
                (0.5 * (c0[0] - ck[0]), 0.5 * (c0[1] - ck[1]))
            }
        };
        // Rounding in the transform can leave −1e-16 where the exact sum is 0.
        ((self.off_sum + d).max(0.0), (self.off_sq_sum + d2).max(0.0))
    }

    /// The mean current of a measurement with weight sum `a` (no drift, no read-out): the
    /// noiseless reference.
    #[inline]
    pub fn mean_current_a(&self, a: f64) -> f64 {
        self.signal_a_per_weight * a + self.background_a + self.dark_a
    }

    /// The weight sums of an arbitrary mask (one pass over its set bits).
    pub fn mask_sums(&self, mask: &BitMask) -> (f64, f64) {
        let (mut d, mut d2) = (0.0, 0.0);
        for (w, word) in mask.words().iter().enumerate() {
            let mut bits = *word;
            while bits != 0 {
                let p = w * 64 + bits.trailing_zeros() as usize;
                let (on, off) = (self.on[p], self.off[p]);
                d += on - off;
                d2 += on * on - off * off;
                bits &= bits - 1;
            }
        }
        (d, d2)
    }

    /// Whether the mirror at flat pixel `p` is on in pattern `code`.
    #[inline]
    fn pixel_on(code: u32, p: usize, loaded: &Loaded) -> bool {
        if code & MASK_FLAG != 0 {
            let m = &loaded.masks[(code & !MASK_FLAG) as usize].mask;
            m.words()[p / 64] >> (p % 64) & 1 == 1
        } else {
            let even = ((code >> 1) as usize & p).count_ones() & 1 == 0;
            even == (code & 1 == 0)
        }
    }

    /// Fill `out` with the samples of patterns `codes` (one each), the first being detector
    /// trigger `seq0` and bench measurement `counter0`; `factors` are the drift factors per
    /// measurement (`None` = no drift).
    pub fn fill(
        &self,
        loaded: &Loaded,
        codes: &[u32],
        seq0: u64,
        counter0: u64,
        factors: Option<&[f64]>,
        out: &mut [Sample],
    ) {
        debug_assert_eq!(codes.len(), out.len());
        let len = codes.len();
        let threads = if len >= 1 << 15 { self.threads } else { 1 };
        if threads <= 1 {
            self.fill_serial(loaded, codes, seq0, counter0, factors, out);
            return;
        }
        let chunk = len.div_ceil(threads);
        std::thread::scope(|s| {
            for (i, (c, o)) in codes.chunks(chunk).zip(out.chunks_mut(chunk)).enumerate() {
                let off = (i * chunk) as u64;
                let f = factors.map(|f| &f[i * chunk..i * chunk + c.len()]);
                s.spawn(move || self.fill_serial(loaded, c, seq0 + off, counter0 + off, f, o));
            }
        });
    }

    fn fill_serial(
        &self,
        loaded: &Loaded,
        codes: &[u32],
        seq0: u64,
        counter0: u64,
        factors: Option<&[f64]>,
        out: &mut [Sample],
    ) {
        // One match outside the loop so each level's loop is tight.
        match self.fidelity {
            Fidelity::Noiseless => self.fill_with(
                loaded,
                codes,
                seq0,
                counter0,
                None,
                out,
                |m, _, a, _, _, _| m.mean_current_a(a),
            ),
            Fidelity::Photon => self.fill_with(
                loaded,
                codes,
                seq0,
                counter0,
                factors,
                out,
                |m, _, a, _, f, rng| m.photon_value(a, f, rng),
            ),
            Fidelity::Paper => self.fill_with(
                loaded,
                codes,
                seq0,
                counter0,
                factors,
                out,
                |m, code, a, _, f, rng| m.paper_value(loaded, code, a, f, rng),
            ),
            Fidelity::Fast | Fidelity::Auto => self.fill_with(
                loaded,
                codes,
                seq0,
                counter0,
                factors,
                out,
                |m, _, a, a2, f, rng| m.fast_value(a, a2, f, rng),
            ),
        }
    }

    #[allow(clippy::too_many_arguments)]
    #[inline(always)]
    fn fill_with<F>(
        &self,
        loaded: &Loaded,
        codes: &[u32],
        seq0: u64,
        counter0: u64,
        factors: Option<&[f64]>,
        out: &mut [Sample],
        value: F,
    ) where
        F: Fn(&Self, u32, f64, f64, f64, &mut rand_xoshiro::SplitMix64) -> f64,
    {
        for (i, (&code, slot)) in codes.iter().zip(out.iter_mut()).enumerate() {
            let (a, a2) = self.sums(code, loaded);
            let f = factors.map_or(1.0, |f| f[i]);
            let mut rng = measurement_rng(self.noise_key, counter0 + i as u64);
            let mut v = value(self, code, a, a2, f, &mut rng);
            if self.apply_read_out {
                v = self.extras.read_out(v, self.max_photocurrent_a);
            }
            *slot = Sample {
                sequence: seq0 + i as u64,
                value: v,
            };
        }
    }

    /// `fast`: Eq. 19's mean plus the paper's photon-matrix statistics and Step 7's three
    /// Gaussian terms, drawn as one normal of the combined variance.
    #[inline(always)]
    fn fast_value(&self, a: f64, a2: f64, f: f64, rng: &mut rand_xoshiro::SplitMix64) -> f64 {
        let photocurrent = f * self.signal_a_per_weight * a + self.background_a;
        let mean = photocurrent + self.dark_a;
        // σ_P² + σ_D² + σ_th² + σ_e², σ_P from this measurement's own mean photocurrent.
        let step7_var = self.shot_a2_per_a * mean + self.gaussian_var_a2;
        let photons = f * self.photons_per_weight * a;
        if photons >= FAST_GAUSSIAN_MIN_PHOTONS || a2 <= 0.0 {
            let var = step7_var + f * self.photon_var_a2_per_weight2 * a2;
            mean + var.sqrt() * normal(rng)
        } else {
            // Σ_p w_p·Poisson(g): mean g·A, variance g·A₂. A Poisson of mean g·A²/A₂ scaled by
            // A₂/A has both, and is the exact distribution for binary weights.
            let scale = a2 / a;
            let counted = scale * poisson(rng, photons / scale);
            self.photon_current_a * counted
                + self.background_a
                + self.dark_a
                + step7_var.sqrt() * normal(rng)
        }
    }

    /// `photon`: Poisson electrons over τ (signal + background + dark), then Gaussian thermal
    /// and electronics noise.
    #[inline(always)]
    fn photon_value(&self, a: f64, f: f64, rng: &mut rand_xoshiro::SplitMix64) -> f64 {
        let mean = f * self.signal_a_per_weight * a + self.background_a + self.dark_a;
        let electrons = poisson(rng, mean * self.window_s / ELEMENTARY_CHARGE_C);
        let counted = electrons * ELEMENTARY_CHARGE_C / self.window_s;
        if self.gaussian_var_a2 > 0.0 {
            counted + self.gaussian_var_a2.sqrt() * normal(rng)
        } else {
            counted
        }
    }

    /// `paper`: Steps 1–7 literally — a Poisson photon matrix (Eq. 15), masked (16), projected on
    /// the object (17), to power (18) and current (19), plus three Gaussian noise draws (Step 7).
    fn paper_value(
        &self,
        loaded: &Loaded,
        code: u32,
        a: f64,
        f: f64,
        rng: &mut rand_xoshiro::SplitMix64,
    ) -> f64 {
        let pixel = PoissonSampler::new(f * self.photons_per_weight);
        let mut photons = 0.0;
        for p in 0..self.size * self.size {
            let w = if Self::pixel_on(code, p, loaded) {
                self.on[p]
            } else {
                self.off[p]
            };
            let b = pixel.draw(rng);
            photons += b * w;
        }
        let current = self.photon_current_a * photons + self.background_a + self.dark_a;
        let mean_photocurrent = f * self.signal_a_per_weight * a + self.background_a;
        let sigma_p = (self.shot_a2_per_a * mean_photocurrent).sqrt();
        let sigma_d = (self.shot_a2_per_a * self.dark_a).sqrt();
        current
            + sigma_p * normal(rng)
            + sigma_d * normal(rng)
            + self.thermal_a * normal(rng)
            + self.electronics_a * normal(rng)
    }
}
