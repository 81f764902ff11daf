//! The bench's precomputed physics and the per-measurement kernels of each fidelity level.
//!
//! Everything that does not depend on the pattern is computed once when the bench is built: the
//! photon rate, responsivity, dark current, noise variances and — the reason `fast` is fast — the
//! FWHTs of the scene's optical weights, from which the mean light of every Walsh–Hadamard half
//! is one table look-up. A measurement is then a handful of multiplications and one normal draw.

use crate::bench::BenchConfig;
use crate::extras::{Extras, OpticalWeights};
use crate::fidelity::{
    photon_skewness, Fidelity, AUTO_SKEWNESS_TOLERANCE, AUTO_VARIANCE_TOLERANCE,
};
use crate::rng::{
    measurement_rng, normal, poisson, stream_key, BlockNormals, PoissonSampler, BLOCK_LEN,
};
use crate::scene::Scene;
use crate::SimError;
use onepix_core::{BitMask, Sample};
use onepix_physics::constants::ELEMENTARY_CHARGE_C;
use std::mem::MaybeUninit;
use std::sync::{Arc, OnceLock};

/// `(D, D₂)` of Walsh half `k` from `[D₀, D₂₀]` and `[D_k, D₂_k]`: Σ H⁺_k·x = (X₀ + X_k)/2 and
/// Σ H⁻_k·x = (X₀ − X_k)/2.
#[inline(always)]
fn walsh_half(c0: [f64; 2], ck: [f64; 2], negative: bool) -> (f64, f64) {
    if negative {
        (0.5 * (c0[0] - ck[0]), 0.5 * (c0[1] - ck[1]))
    } else {
        (0.5 * (c0[0] + ck[0]), 0.5 * (c0[1] + ck[1]))
    }
}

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
const PURPOSE_NORMALS: u64 = 3;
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
    /// D = fwht(on − off).
    pub diff: Vec<f64>,
    /// D₂ = fwht(on² − off²) (a separate vector: both are read in order for natural plans, and
    /// building an interleaved copy cost a 16 MB write at 1024²).
    pub diff_sq: Vec<f64>,
    pub off_sum: f64,
    pub off_sq_sum: f64,
    /// The scene the weights come from (shared, not copied).
    scene: Scene,
    /// Per-pixel on/off weights, built on first use: only masks and `paper` need them, and at
    /// 1024² they are 16 MB the Walsh path never reads.
    weights: OnceLock<OpticalWeights>,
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
    /// Key of the per-block normal streams ([`BlockNormals`]).
    pub normal_key: u64,
    pub drift_key: u64,
    pub threads: usize,
}

/// The measurements `Auto` resolves over: natural indices and how many polarities each has
/// (codes `k << 1 | s` for `s < polarities`).
pub(crate) struct PlanCodes<'a> {
    pub order: &'a [u32],
    pub polarities: u32,
}

/// Write on − off to `d` and on² − off² to `d2` for scene values `o` (uniform illumination:
/// on = fill·O, off = O/contrast, 0 without contrast), returning (Σ off, Σ off²) in index order.
fn uniform_diffs(
    o: &[f64],
    fill: f64,
    contrast: Option<f64>,
    d: &mut [f64],
    d2: &mut [f64],
) -> (f64, f64) {
    let on = |v: f64| if fill == 1.0 { v } else { fill * v };
    match contrast {
        None => {
            for ((d, d2), &v) in d.iter_mut().zip(d2.iter_mut()).zip(o) {
                let a = on(v);
                *d = a;
                *d2 = a * a;
            }
            (0.0, 0.0)
        }
        Some(c) => {
            let (mut s, mut s2) = (0.0, 0.0);
            for ((d, d2), &v) in d.iter_mut().zip(d2.iter_mut()).zip(o) {
                let (a, b) = (on(v), v / c);
                *d = a - b;
                *d2 = a * a - b * b;
                s += b;
                s2 += b * b;
            }
            (s, s2)
        }
    }
}

impl Model {
    /// Precompute the physics for `config` (validated by the caller); `Auto` resolves over
    /// `measurements`, or over every pattern when `None`.
    pub fn new(
        config: &BenchConfig,
        measurements: Option<PlanCodes<'_>>,
    ) -> Result<Self, SimError> {
        let n = config.scene.size();
        let pixels = n * n;
        let threads = std::thread::available_parallelism()
            .map_or(1, |t| t.get())
            .min(4);
        let weights = OnceLock::new();
        // Zeroed allocations are lazily mapped: the threads below touch their halves first.
        let mut diff = vec![0.0; pixels];
        let mut diff_sq = vec![0.0; pixels];
        crate::mem::advise_huge_pages(&mut diff);
        crate::mem::advise_huge_pages(&mut diff_sq);
        let (off_sum, off_sq_sum);
        if let Some((fill, contrast)) = config.extras.uniform_weights() {
            let o = config.scene.transmittance();
            if pixels >= 1 << 16 && threads > 1 {
                let half = pixels / 2;
                let (d_a, d_b) = diff.split_at_mut(half);
                let (d2_a, d2_b) = diff_sq.split_at_mut(half);
                let ((s_a, s2_a), (s_b, s2_b)) = std::thread::scope(|sc| {
                    let h = sc.spawn(|| uniform_diffs(&o[half..], fill, contrast, d_b, d2_b));
                    let a = uniform_diffs(&o[..half], fill, contrast, d_a, d2_a);
                    (a, h.join().unwrap_or_else(|p| std::panic::resume_unwind(p)))
                });
                off_sum = s_a + s_b;
                off_sq_sum = s2_a + s2_b;
            } else {
                (off_sum, off_sq_sum) = uniform_diffs(o, fill, contrast, &mut diff, &mut diff_sq);
            }
        } else {
            let w = config.extras.optical_weights(&config.scene);
            if w.on.len() != pixels || w.off.len() != pixels {
                return Err(SimError::Acquisition {
                    detail: format!(
                        "optical weights have {} / {} values for a {n}×{n} scene",
                        w.on.len(),
                        w.off.len()
                    ),
                });
            }
            for (((d, d2), a), b) in diff.iter_mut().zip(&mut diff_sq).zip(&w.on).zip(&w.off) {
                *d = a - b;
                *d2 = a * a - b * b;
            }
            off_sum = w.off.iter().sum();
            off_sq_sum = w.off.iter().map(|v| v * v).sum();
            let _ = weights.set(w);
        }
        if pixels >= 1 << 16 && threads > 1 {
            // Two independent transforms: one per thread beats two 2-thread transforms in turn.
            let (a, b) = std::thread::scope(|sc| {
                let h = sc.spawn(|| onepix_fwht::fwht(&mut diff_sq));
                let a = onepix_fwht::fwht(&mut diff);
                (a, h.join())
            });
            a?;
            b.unwrap_or_else(|p| std::panic::resume_unwind(p))?;
        } else {
            onepix_fwht::fwht(&mut diff)?;
            onepix_fwht::fwht(&mut diff_sq)?;
        }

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
            diff,
            diff_sq,
            off_sum,
            off_sq_sum,
            scene: config.scene.clone(),
            weights,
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
            normal_key: stream_key(config.seed, PURPOSE_NORMALS),
            drift_key: stream_key(config.seed, PURPOSE_DRIFT),
            threads,
        };
        if model.fidelity == Fidelity::Auto {
            model.fidelity = match measurements {
                Some(plan) => model.resolve_auto(
                    plan.order
                        .iter()
                        .flat_map(|&k| (0..plan.polarities).map(move |s| k << 1 | s)),
                ),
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

    /// The per-pixel on/off weights (computed on first use).
    pub fn weights(&self) -> &OpticalWeights {
        self.weights
            .get_or_init(|| self.extras.optical_weights(&self.scene))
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
            let k = (code >> 1) as usize;
            walsh_half(
                [self.diff[0], self.diff_sq[0]],
                [self.diff[k], self.diff_sq[k]],
                code & 1 == 1,
            )
        };
        // Rounding in the transform can leave −1e-16 where the exact sum is 0.
        ((self.off_sum + d).max(0.0), (self.off_sq_sum + d2).max(0.0))
    }

    /// A of Walsh half `k` (negative?) from D alone: what the reference rows need.
    #[inline]
    pub fn walsh_a(&self, d0: f64, dk: f64, negative: bool) -> f64 {
        let d = if negative {
            0.5 * (d0 - dk)
        } else {
            0.5 * (d0 + dk)
        };
        (self.off_sum + d).max(0.0)
    }

    /// The mean current of a measurement with weight sum `a` (no drift, no read-out): the
    /// noiseless reference.
    #[inline]
    pub fn mean_current_a(&self, a: f64) -> f64 {
        self.signal_a_per_weight * a + self.background_a + self.dark_a
    }

    /// The weight sums of an arbitrary mask (one pass over its set bits).
    pub fn mask_sums(&self, mask: &BitMask) -> (f64, f64) {
        let w = self.weights();
        let (w_on, w_off) = (&w.on, &w.off);
        let (mut d, mut d2) = (0.0, 0.0);
        for (w, word) in mask.words().iter().enumerate() {
            let mut bits = *word;
            while bits != 0 {
                let p = w * 64 + bits.trailing_zeros() as usize;
                let (on, off) = (w_on[p], w_off[p]);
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

    /// Write every element of `out` with the samples of patterns `codes` (one each, same
    /// length), the first being detector trigger `seq0` and bench measurement `counter0`;
    /// `factors` are the drift factors per measurement (`None` = no drift).
    ///
    /// # Panics
    /// Panics if `codes` and `out` differ in length (a programmer error).
    pub fn fill(
        &self,
        loaded: &Loaded,
        codes: &[u32],
        seq0: u64,
        counter0: u64,
        factors: Option<&[f64]>,
        out: &mut [MaybeUninit<Sample>],
    ) {
        // The detector relies on every element of `out` being written.
        assert_eq!(codes.len(), out.len(), "one code per sample slot");
        let len = codes.len();
        let threads = if len >= 1 << 15 { self.threads } else { 1 };
        if threads <= 1 {
            self.fill_serial(loaded, codes, seq0, counter0, factors, out);
            return;
        }
        // Split at counters that start a normal block, so no thread discards draws.
        let chunk = len.div_ceil(threads) as u64;
        let mut bounds = vec![0usize];
        for t in 1..threads as u64 {
            let at = (counter0 + t * chunk).div_ceil(BLOCK_LEN) * BLOCK_LEN - counter0;
            bounds.push((at as usize).clamp(*bounds.last().unwrap_or(&0), len));
        }
        bounds.push(len);
        std::thread::scope(|s| {
            let (mut codes, mut out) = (codes, out);
            for w in bounds.windows(2) {
                let (from, to) = (w[0], w[1]);
                let (c, rest_c) = codes.split_at(to - from);
                let (o, rest_o) = std::mem::take(&mut out).split_at_mut(to - from);
                (codes, out) = (rest_c, rest_o);
                let f = factors.map(|f| &f[from..to]);
                let off = from as u64;
                if to == len {
                    // The last piece on this thread: one spawn fewer.
                    self.fill_serial(loaded, c, seq0 + off, counter0 + off, f, o);
                } else {
                    s.spawn(move || self.fill_serial(loaded, c, seq0 + off, counter0 + off, f, o));
                }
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
        out: &mut [MaybeUninit<Sample>],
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
                |m, _, a, _, f, c| m.photon_value(a, f, &mut measurement_rng(m.noise_key, c)),
            ),
            Fidelity::Paper => self.fill_with(
                loaded,
                codes,
                seq0,
                counter0,
                factors,
                out,
                |m, code, a, _, f, c| {
                    m.paper_value(loaded, code, a, f, &mut measurement_rng(m.noise_key, c))
                },
            ),
            Fidelity::Fast | Fidelity::Auto
                if loaded.masks.is_empty() && factors.is_none() && !self.apply_read_out =>
            {
                self.fill_fast_walsh(codes, seq0, counter0, out)
            }
            Fidelity::Fast | Fidelity::Auto => {
                let mut z = BlockNormals::new(self.normal_key, counter0);
                self.fill_with(
                    loaded,
                    codes,
                    seq0,
                    counter0,
                    factors,
                    out,
                    // Every counter draws its normal, used or not, so counters stay aligned.
                    |m, _, a, a2, f, c| m.fast_value(a, a2, f, z.next(), c),
                )
            }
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
        out: &mut [MaybeUninit<Sample>],
        mut value: F,
    ) where
        F: FnMut(&Self, u32, f64, f64, f64, u64) -> f64,
    {
        for (i, (&code, slot)) in codes.iter().zip(out.iter_mut()).enumerate() {
            let (a, a2) = self.sums(code, loaded);
            let f = factors.map_or(1.0, |f| f[i]);
            let mut v = value(self, code, a, a2, f, counter0 + i as u64);
            if self.apply_read_out {
                v = self.extras.read_out(v, self.max_photocurrent_a);
            }
            slot.write(Sample {
                sequence: seq0 + i as u64,
                value: v,
            });
        }
    }

    /// The `fast` loop of the common batch (Walsh halves only, no drift, ideal read-out) with
    /// everything hoisted: the same values as the general loop, bit for bit.
    fn fill_fast_walsh(
        &self,
        codes: &[u32],
        seq0: u64,
        counter0: u64,
        out: &mut [MaybeUninit<Sample>],
    ) {
        const CHUNK: usize = 256;
        let (d, d2) = (&self.diff[..], &self.diff_sq[..]);
        let (c0, c20) = (d[0], d2[0]);
        let mut z = BlockNormals::new(self.normal_key, counter0);
        let mut normals = [0.0f64; CHUNK];
        let mut coefs = [[0.0f64; 2]; CHUNK];
        for (j, (codes, out)) in codes.chunks(CHUNK).zip(out.chunks_mut(CHUNK)).enumerate() {
            // The coefficient look-ups first, in a loop of independent loads: in a scattered
            // order (sequency, cake-cutting) each is a cache miss, and this way many are in
            // flight at once instead of one per long iteration.
            let coefs = &mut coefs[..codes.len()];
            for (c, &code) in coefs.iter_mut().zip(codes) {
                let k = (code >> 1) as usize;
                *c = [d[k], d2[k]];
            }
            // The normals next, in their own loop, so the generator's and the arithmetic's
            // dependency chains do not share one long loop body.
            let normals = &mut normals[..codes.len()];
            for x in normals.iter_mut() {
                *x = z.next();
            }
            let base = (j * CHUNK) as u64;
            for (i, (((&code, slot), &zi), &ck)) in codes
                .iter()
                .zip(out.iter_mut())
                .zip(&*normals)
                .zip(&*coefs)
                .enumerate()
            {
                let (dk, d2k) = walsh_half([c0, c20], ck, code & 1 == 1);
                let a = (self.off_sum + dk).max(0.0);
                let a2 = (self.off_sq_sum + d2k).max(0.0);
                let i = base + i as u64;
                slot.write(Sample {
                    sequence: seq0 + i,
                    value: self.fast_value(a, a2, 1.0, zi, counter0 + i),
                });
            }
        }
    }

    /// `fast`: Eq. 19's mean plus the paper's photon-matrix statistics and Step 7's three
    /// Gaussian terms, drawn as one normal of the combined variance; `z` is measurement
    /// `counter`'s standard normal.
    #[inline(always)]
    fn fast_value(&self, a: f64, a2: f64, f: f64, z: f64, counter: u64) -> f64 {
        let photocurrent = f * self.signal_a_per_weight * a + self.background_a;
        let mean = photocurrent + self.dark_a;
        // σ_P² + σ_D² + σ_th² + σ_e², σ_P from this measurement's own mean photocurrent.
        let step7_var = self.shot_a2_per_a * mean + self.gaussian_var_a2;
        let photons = f * self.photons_per_weight * a;
        if photons >= FAST_GAUSSIAN_MIN_PHOTONS || a2 <= 0.0 {
            let var = step7_var + f * self.photon_var_a2_per_weight2 * a2;
            mean + var.sqrt() * z
        } else {
            // Σ_p w_p·Poisson(g): mean g·A, variance g·A₂. A Poisson of mean g·A²/A₂ scaled by
            // A₂/A has both, and is the exact distribution for binary weights.
            let scale = a2 / a;
            let mut rng = measurement_rng(self.noise_key, counter);
            let counted = scale * poisson(&mut rng, photons / scale);
            self.photon_current_a * counted + self.background_a + self.dark_a + step7_var.sqrt() * z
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
        let weights = self.weights();
        let mut photons = 0.0;
        for p in 0..self.size * self.size {
            let w = if Self::pixel_on(code, p, loaded) {
                weights.on[p]
            } else {
                weights.off[p]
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
