//! Image-quality metrics: SNR, PSNR and SSIM of an image against a reference.
//!
//! Conventions shared by all metrics:
//! - Images are row-major slices; `reference` and `image` must have the same length (`n²` for
//!   SSIM). A length mismatch is a programmer error and panics (see each `# Panics`); callers
//!   holding untrusted shapes check them first.
//! - All accumulation is in f64, also for the `_f32` variants.
//! - Both images are first divided by their common largest magnitude, so squares neither overflow
//!   nor underflow for any finite input (every metric here is invariant to that common scaling).
//! - Finite inputs never give NaN: an image identical to its reference scores `+∞` dB (SSIM 1), a
//!   reference without energy (or range) against a different image `−∞` dB. Non-finite inputs
//!   give NaN.

/// Gaussian window side of SSIM (Wang et al. 2004).
pub const SSIM_WINDOW: usize = 11;
/// Gaussian window standard deviation of SSIM, in pixels.
pub const SSIM_SIGMA_PX: f64 = 1.5;
/// SSIM luminance stabiliser constant K1.
pub const SSIM_K1: f64 = 0.01;
/// SSIM contrast stabiliser constant K2.
pub const SSIM_K2: f64 = 0.03;

/// A pixel type the metrics read (f32 or f64).
trait Pixel: Copy {
    fn to_f64(self) -> f64;
}

impl Pixel for f64 {
    #[inline]
    fn to_f64(self) -> f64 {
        self
    }
}

impl Pixel for f32 {
    #[inline]
    fn to_f64(self) -> f64 {
        self.into()
    }
}

/// Largest |value| over both slices (0 for empty slices).
fn common_scale<T: Pixel>(reference: &[T], image: &[T]) -> f64 {
    reference
        .iter()
        .chain(image)
        .fold(0.0f64, |m, v| m.max(v.to_f64().abs()))
}

/// `(Σ ref², Σ (ref − img)²)` of both images divided by `scale` (which must be > 0).
fn energies<T: Pixel>(reference: &[T], image: &[T], scale: f64) -> (f64, f64) {
    let (mut signal, mut error) = (0.0, 0.0);
    for (&r, &x) in reference.iter().zip(image) {
        let (r, x) = (r.to_f64() / scale, x.to_f64() / scale);
        signal += r * r;
        error += (r - x) * (r - x);
    }
    (signal, error)
}

/// `10·log10(num/den)` with the documented infinities: `den = 0` → +∞, else `num = 0` → −∞.
fn ratio_db(num: f64, den: f64) -> f64 {
    if den == 0.0 {
        f64::INFINITY
    } else if num == 0.0 {
        f64::NEG_INFINITY
    } else {
        10.0 * (num.log10() - den.log10())
    }
}

/// Largest magnitude for which [`snr_impl`]'s unscaled sums can neither overflow nor lose
/// precision to underflow (2^±400: squares stay far inside the normal range for any length).
const UNSCALED_MAX: f64 = 2.582_249_878_086_908_6e120;

/// `(max |value|, Σ ref², Σ (ref − img)²)` unscaled, in one pass with four partial sums per
/// quantity (independent dependency chains: the single-accumulator loop was latency-bound).
fn unscaled_energies<T: Pixel>(reference: &[T], image: &[T]) -> (f64, f64, f64) {
    let (mut m, mut s, mut e) = ([0.0f64; 4], [0.0f64; 4], [0.0f64; 4]);
    let (rc, xc) = (reference.chunks_exact(4), image.chunks_exact(4));
    let (rr, xr) = (rc.remainder(), xc.remainder());
    for (r4, x4) in rc.zip(xc) {
        for j in 0..4 {
            let (r, x) = (r4[j].to_f64(), x4[j].to_f64());
            m[j] = m[j].max(r.abs()).max(x.abs());
            s[j] += r * r;
            e[j] += (r - x) * (r - x);
        }
    }
    for (r, x) in rr.iter().zip(xr) {
        let (r, x) = (r.to_f64(), x.to_f64());
        m[0] = m[0].max(r.abs()).max(x.abs());
        s[0] += r * r;
        e[0] += (r - x) * (r - x);
    }
    (
        m[0].max(m[1]).max(m[2].max(m[3])),
        (s[0] + s[1]) + (s[2] + s[3]),
        (e[0] + e[1]) + (e[2] + e[3]),
    )
}

fn snr_impl<T: Pixel>(reference: &[T], image: &[T]) -> f64 {
    assert_eq!(
        reference.len(),
        image.len(),
        "snr_db: reference and image lengths differ"
    );
    // Common magnitudes in one pass without a division per value: in this range scaling by the
    // largest magnitude would change only rounding.
    let (max, signal, error) = unscaled_energies(reference, image);
    if max == 0.0 && signal == 0.0 && error == 0.0 {
        return f64::INFINITY;
    }
    if (1.0 / UNSCALED_MAX..=UNSCALED_MAX).contains(&max) {
        return ratio_db(signal, error);
    }
    let scale = common_scale(reference, image);
    if scale == 0.0 {
        return f64::INFINITY;
    }
    let (signal, error) = energies(reference, image, scale);
    ratio_db(signal, error)
}

fn psnr_impl<T: Pixel>(reference: &[T], image: &[T]) -> f64 {
    assert_eq!(
        reference.len(),
        image.len(),
        "psnr_db: reference and image lengths differ"
    );
    let scale = common_scale(reference, image);
    if scale == 0.0 {
        return f64::INFINITY;
    }
    let (lo, hi) = reference
        .iter()
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), v| {
            let v = v.to_f64() / scale;
            (lo.min(v), hi.max(v))
        });
    let peak = hi - lo;
    let (_, error) = energies(reference, image, scale);
    ratio_db(peak * peak, error / reference.len() as f64)
}

/// SNR in dB: `10·log10(Σ ref² / Σ (ref − img)²)`.
///
/// `+∞` when the images are identical (error energy 0, including both all-zero), `−∞` when the
/// reference has zero energy and the error does not. Invariant to scaling both images by the same
/// factor. Empty slices count as identical (`+∞`).
///
/// # Panics
/// Panics if the slices have different lengths.
pub fn snr_db(reference: &[f64], image: &[f64]) -> f64 {
    snr_impl(reference, image)
}

/// [`snr_db`] of f32 images (accumulated in f64).
///
/// # Panics
/// Panics if the slices have different lengths.
pub fn snr_db_f32(reference: &[f32], image: &[f32]) -> f64 {
    snr_impl(reference, image)
}

/// PSNR in dB: `10·log10(peak² / MSE)`, peak = `max(ref) − min(ref)` (the reference's data range).
///
/// `+∞` when the images are identical (MSE 0), `−∞` when the reference is constant (peak 0) and
/// the image differs from it. Empty slices count as identical (`+∞`).
///
/// # Panics
/// Panics if the slices have different lengths.
pub fn psnr_db(reference: &[f64], image: &[f64]) -> f64 {
    psnr_impl(reference, image)
}

/// [`psnr_db`] of f32 images (accumulated in f64).
///
/// # Panics
/// Panics if the slices have different lengths.
pub fn psnr_db_f32(reference: &[f32], image: &[f32]) -> f64 {
    psnr_impl(reference, image)
}

/// Mean structural similarity (Wang et al. 2004) of two `n`×`n` row-major images.
///
/// Gaussian window of side 11 and σ = 1.5 px (normalised to sum 1), K1 = 0.01, K2 = 0.03,
/// `L` = data range `max(ref) − min(ref)` of the reference; the mean is over the `(n − 10)²` window
/// positions that fit inside the image (no padding). Decisions:
/// - `n < 11`: the window shrinks to `n`×`n` (same σ, centred), one position, the whole image.
/// - `L = 0` (constant reference): `L` is taken as the largest magnitude in either image, so the
///   stabilisers stay positive and an image equal to the constant reference scores 1.
/// - A zero denominator (only possible if the stabilisers underflow) makes that factor 1.
/// - Both images all zero (or `n = 0`): 1.
///
/// Filtering is separable with a rolling buffer of 11 filtered rows: O(n²·11) work and
/// O(11·n) memory. The result is in `[−1, 1]`, exactly 1 for identical images.
///
/// # Panics
/// Panics if either slice's length is not `n²`.
pub fn ssim(reference: &[f64], image: &[f64], n: usize) -> f64 {
    ssim_impl(reference, image, n)
}

/// [`ssim`] of f32 images (accumulated in f64).
///
/// # Panics
/// Panics if either slice's length is not `n²`.
pub fn ssim_f32(reference: &[f32], image: &[f32], n: usize) -> f64 {
    ssim_impl(reference, image, n)
}

/// Normalised 1-D Gaussian weights of side `w` centred on `(w − 1)/2`.
fn gaussian_window(w: usize) -> Vec<f64> {
    let centre = (w as f64 - 1.0) / 2.0;
    let mut g: Vec<f64> = (0..w)
        .map(|t| {
            let x = t as f64 - centre;
            (-x * x / (2.0 * SSIM_SIGMA_PX * SSIM_SIGMA_PX)).exp()
        })
        .collect();
    let sum: f64 = g.iter().sum();
    g.iter_mut().for_each(|v| *v /= sum);
    g
}

/// `a / b`, or 1 when `b = 0` (both windows flat or both zero-mean with vanished stabilisers).
#[inline]
fn factor(a: f64, b: f64) -> f64 {
    if b == 0.0 {
        1.0
    } else {
        a / b
    }
}

fn ssim_impl<T: Pixel>(reference: &[T], image: &[T], n: usize) -> f64 {
    let count = n.saturating_mul(n);
    assert_eq!(
        reference.len(),
        count,
        "ssim: reference length is not n² for n = {n}"
    );
    assert_eq!(
        image.len(),
        count,
        "ssim: image length is not n² for n = {n}"
    );
    let scale = common_scale(reference, image);
    if n == 0 || scale == 0.0 {
        return 1.0;
    }
    let (lo, hi) = reference
        .iter()
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), v| {
            let v = v.to_f64() / scale;
            (lo.min(v), hi.max(v))
        });
    // In scaled units the largest magnitude is 1, which is the L = 0 fallback.
    let range = if hi - lo > 0.0 { hi - lo } else { 1.0 };
    let c1 = (SSIM_K1 * range).powi(2);
    let c2 = (SSIM_K2 * range).powi(2);

    let w = SSIM_WINDOW.min(n);
    let g = gaussian_window(w);
    let m = n - w + 1;
    // Rolling buffer of horizontally filtered rows: [quantity][slot][column], quantities
    // x, y, x², y², xy; slot = input row mod w.
    const QUANTITIES: usize = 5;
    let mut ring = vec![0.0; QUANTITIES * w * m];
    let mut acc = vec![0.0; QUANTITIES * m];
    let (mut xs, mut ys) = (vec![0.0; n], vec![0.0; n]);
    let mut total = 0.0;
    for row in 0..n {
        for j in 0..n {
            xs[j] = reference[row * n + j].to_f64() / scale;
            ys[j] = image[row * n + j].to_f64() / scale;
        }
        let slot = row % w;
        for c in 0..m {
            let mut h = [0.0; QUANTITIES];
            for (t, &gt) in g.iter().enumerate() {
                let (x, y) = (xs[c + t], ys[c + t]);
                h[0] += gt * x;
                h[1] += gt * y;
                h[2] += gt * x * x;
                h[3] += gt * y * y;
                h[4] += gt * x * y;
            }
            for (q, hq) in h.into_iter().enumerate() {
                ring[(q * w + slot) * m + c] = hq;
            }
        }
        if row + 1 < w {
            continue;
        }
        // Vertical pass for output row (row + 1 − w): input rows row+1−w ..= row.
        let top = row + 1 - w;
        acc.fill(0.0);
        for (t, &gt) in g.iter().enumerate() {
            let slot = (top + t) % w;
            for q in 0..QUANTITIES {
                let src = &ring[(q * w + slot) * m..][..m];
                let dst = &mut acc[q * m..][..m];
                for (d, s) in dst.iter_mut().zip(src) {
                    *d += gt * s;
                }
            }
        }
        for c in 0..m {
            let (mx, my) = (acc[c], acc[m + c]);
            // No clamping of rounding-negative variances: unclamped, identical windows give
            // 2·cov = vx + vy bit for bit, hence exactly 1.
            let vx = acc[2 * m + c] - mx * mx;
            let vy = acc[3 * m + c] - my * my;
            let cov = acc[4 * m + c] - mx * my;
            total += factor(2.0 * mx * my + c1, mx * mx + my * my + c1)
                * factor(2.0 * cov + c2, vx + vy + c2);
        }
    }
    (total / (m * m) as f64).clamp(-1.0, 1.0)
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};
    use rand_xoshiro::Xoshiro256PlusPlus;

    fn random_image(n: usize, seed: u64) -> Vec<f64> {
        let mut rng = Xoshiro256PlusPlus::seed_from_u64(seed);
        // Smooth structure plus texture, values in [0, 1].
        (0..n * n)
            .map(|p| {
                let (i, j) = ((p / n) as f64, (p % n) as f64);
                0.5 + 0.3 * (i / 7.0).sin() * (j / 5.0).cos() + 0.2 * rng.random::<f64>()
            })
            .collect()
    }

    fn with_noise(image: &[f64], amplitude: f64, seed: u64) -> Vec<f64> {
        let mut rng = Xoshiro256PlusPlus::seed_from_u64(seed);
        image
            .iter()
            .map(|v| v + amplitude * rng.random_range(-1.0..1.0))
            .collect()
    }

    #[test]
    fn snr_known_values_and_infinities() {
        let reference = [0.0, 1.0, 2.0, 3.0];
        let image = [0.0, 1.0, 2.0, 4.0];
        // Σref² = 14, Σerr² = 1.
        assert!((snr_db(&reference, &image) - 10.0 * 14f64.log10()).abs() < 1e-12);
        assert_eq!(snr_db(&reference, &reference), f64::INFINITY);
        assert_eq!(snr_db(&[0.0; 4], &[0.0; 4]), f64::INFINITY);
        assert_eq!(snr_db(&[0.0; 4], &image), f64::NEG_INFINITY);
        assert_eq!(snr_db(&[], &[]), f64::INFINITY);
        // Error energy equal to signal energy: 0 dB.
        assert!(snr_db(&[1.0, -1.0], &[0.0, 0.0]).abs() < 1e-15);
        // Extreme finite magnitudes stay finite (no overflow of squares or differences).
        let huge = snr_db(&[f64::MAX, -f64::MAX], &[-f64::MAX, f64::MAX]);
        // Scaled: Σref² = 2, Σerr² = 8.
        assert!((huge - 10.0 * (0.25f64).log10()).abs() < 1e-12, "{huge}");
        let tiny = snr_db(&[1e-320, 2e-320], &[1e-320, 3e-320]);
        assert!(tiny.is_finite(), "{tiny}");
        assert!(snr_db(&[f64::NAN], &[1.0]).is_nan());
    }

    #[test]
    fn snr_one_pass_agrees_with_the_scaled_definition_at_every_magnitude() {
        let reference = random_image(37, 4);
        let image = with_noise(&reference, 0.1, 5);
        let direct = {
            let s: f64 = reference.iter().map(|r| r * r).sum();
            let e: f64 = reference
                .iter()
                .zip(&image)
                .map(|(r, x)| (r - x) * (r - x))
                .sum();
            10.0 * (s / e).log10()
        };
        // 1 and 1e±50 take the one-pass path, 1e±200 the scaled fallback.
        for scale in [1.0, 1e50, 1e-50, 1e200, 1e-200] {
            let r: Vec<f64> = reference.iter().map(|v| v * scale).collect();
            let x: Vec<f64> = image.iter().map(|v| v * scale).collect();
            let got = snr_db(&r, &x);
            assert!(
                (got - direct).abs() < 1e-9,
                "scale {scale}: {got} vs {direct}"
            );
        }
    }

    #[test]
    fn snr_invariant_to_common_scaling() {
        let reference = random_image(32, 1);
        let image = with_noise(&reference, 0.05, 2);
        let base = snr_db(&reference, &image);
        for a in [1e-12, 3.7, -2.0, 1e15] {
            let (r, x): (Vec<f64>, Vec<f64>) = reference
                .iter()
                .zip(&image)
                .map(|(r, x)| (a * r, a * x))
                .unzip();
            assert!((snr_db(&r, &x) - base).abs() < 1e-10, "a={a}");
        }
        let (r32, x32): (Vec<f32>, Vec<f32>) = reference
            .iter()
            .zip(&image)
            .map(|(&r, &x)| (r as f32, x as f32))
            .unzip();
        assert!((snr_db_f32(&r32, &x32) - base).abs() < 1e-3);
    }

    #[test]
    fn psnr_known_values_and_infinities() {
        let reference = [0.0, 1.0, 2.0, 3.0];
        let image = [0.0, 1.0, 2.0, 4.0];
        // peak 3, MSE 1/4: 10·log10(36).
        assert!((psnr_db(&reference, &image) - 10.0 * 36f64.log10()).abs() < 1e-12);
        assert_eq!(psnr_db(&reference, &reference), f64::INFINITY);
        assert_eq!(psnr_db(&[2.0; 3], &[2.0; 3]), f64::INFINITY);
        assert_eq!(psnr_db(&[2.0; 3], &[2.0, 2.0, 1.0]), f64::NEG_INFINITY);
        // 8-bit convention: one grey level off everywhere on a 0..255 reference ≈ 48.13 dB.
        let reference: Vec<f64> = (0..256).map(f64::from).collect();
        let image: Vec<f64> = reference.iter().map(|v| v + 1.0).collect();
        assert!((psnr_db(&reference, &image) - 20.0 * 255f64.log10()).abs() < 1e-12);
        let r32: Vec<f32> = reference.iter().map(|&v| v as f32).collect();
        let x32: Vec<f32> = image.iter().map(|&v| v as f32).collect();
        assert!((psnr_db_f32(&r32, &x32) - 20.0 * 255f64.log10()).abs() < 1e-12);
    }

    #[test]
    fn ssim_identity_noise_and_bounds() {
        for n in [4usize, 11, 16, 64] {
            let reference = random_image(n, 3);
            assert_eq!(ssim(&reference, &reference, n), 1.0, "n={n}");
            let mut previous = 1.0;
            for (s, amplitude) in [0.01, 0.05, 0.2, 0.5, 2.0].into_iter().enumerate() {
                let noisy = with_noise(&reference, amplitude, 10 + s as u64);
                let value = ssim(&reference, &noisy, n);
                assert!((-1.0..=1.0).contains(&value), "n={n}: {value}");
                assert!(
                    value < previous,
                    "n={n} amplitude {amplitude}: {value} ≥ {previous}"
                );
                previous = value;
            }
            // The negated structure is anti-correlated.
            let inverted: Vec<f64> = reference.iter().map(|v| 1.0 - v).collect();
            let value = ssim(&reference, &inverted, n);
            assert!((-1.0..0.5).contains(&value), "n={n}: {value}");
        }
    }

    #[test]
    fn ssim_matches_direct_windowed_definition() {
        // O(n²·121) reference implementation on a small image.
        let n = 20;
        let x = random_image(n, 4);
        let y = with_noise(&x, 0.1, 5);
        let g = gaussian_window(SSIM_WINDOW);
        let lo = x.iter().cloned().fold(f64::INFINITY, f64::min);
        let hi = x.iter().cloned().fold(f64::NEG_INFINITY, f64::max);
        let scale = x.iter().chain(&y).fold(0.0f64, |m, v| m.max(v.abs()));
        let l = (hi - lo) / scale;
        let (c1, c2) = ((SSIM_K1 * l).powi(2), (SSIM_K2 * l).powi(2));
        let m = n - SSIM_WINDOW + 1;
        let mut total = 0.0;
        for i in 0..m {
            for j in 0..m {
                let (mut mx, mut my, mut xx, mut yy, mut xy) = (0.0, 0.0, 0.0, 0.0, 0.0);
                for a in 0..SSIM_WINDOW {
                    for b in 0..SSIM_WINDOW {
                        let w = g[a] * g[b];
                        let (p, q) = (
                            x[(i + a) * n + j + b] / scale,
                            y[(i + a) * n + j + b] / scale,
                        );
                        mx += w * p;
                        my += w * q;
                        xx += w * p * p;
                        yy += w * q * q;
                        xy += w * p * q;
                    }
                }
                let (vx, vy, cov) = (xx - mx * mx, yy - my * my, xy - mx * my);
                total += (2.0 * mx * my + c1) * (2.0 * cov + c2)
                    / ((mx * mx + my * my + c1) * (vx + vy + c2));
            }
        }
        let expected = total / (m * m) as f64;
        assert!((ssim(&x, &y, n) - expected).abs() < 1e-12);
        let (x32, y32): (Vec<f32>, Vec<f32>) = x
            .iter()
            .zip(&y)
            .map(|(&a, &b)| (a as f32, b as f32))
            .unzip();
        assert!((ssim_f32(&x32, &y32, n) - expected).abs() < 1e-5);
    }

    #[test]
    fn ssim_degenerate_inputs_are_finite() {
        assert_eq!(ssim(&[0.0; 16], &[0.0; 16], 4), 1.0);
        assert_eq!(ssim(&[], &[], 0), 1.0);
        // Constant reference: L falls back to the largest magnitude.
        assert_eq!(ssim(&[5.0; 256], &[5.0; 256], 16), 1.0);
        let other = ssim(&[5.0; 256], &random_image(16, 6), 16);
        assert!(other.is_finite() && (-1.0..1.0).contains(&other), "{other}");
        let huge: Vec<f64> = random_image(16, 7).iter().map(|v| v * 1e300).collect();
        let value = ssim(&huge, &with_noise(&huge, 1e299, 8), 16);
        assert!(value.is_finite() && value < 1.0, "{value}");
        // Scale invariance (L scales with the images).
        let x = random_image(32, 9);
        let y = with_noise(&x, 0.1, 10);
        let (xs, ys): (Vec<f64>, Vec<f64>) =
            x.iter().zip(&y).map(|(a, b)| (a * 1e-9, b * 1e-9)).unzip();
        assert!((ssim(&x, &y, 32) - ssim(&xs, &ys, 32)).abs() < 1e-12);
    }

    #[test]
    #[should_panic(expected = "lengths differ")]
    fn snr_panics_on_length_mismatch() {
        snr_db(&[1.0, 2.0], &[1.0]);
    }
}
