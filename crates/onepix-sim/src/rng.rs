//! Random streams and the Poisson sampler the fidelity levels share.
//!
//! Randomness is counter-based, so the values do not depend on how the engine batches patterns,
//! how the detector is read in chunks, or how many threads generate a chunk: same seed, same
//! bytes. Two kinds of stream:
//! - [`BlockNormals`]: the one standard normal every measurement of `fast` (and the Step-7 normal
//!   of `photon`) needs. Measurement counters are grouped in aligned blocks of [`BLOCK_LEN`]; each
//!   block is 8 interleaved lanes of Xoshiro256++ streams keyed by (seed, block, lane) feeding a
//!   SIMD ziggurat (`normals.rs`), and normal `c` depends only on (seed, `c`), never on the CPU
//!   path. Seeding costs once per block instead of once per draw; a read starting inside a block
//!   draws and discards the normals before it (about 1 ns each).
//! - [`measurement_rng`]: a SplitMix64 stream per (seed, measurement counter), for draws whose
//!   count varies with the measurement (Poisson, the paper's photon matrix, drift).

use crate::normals::{self, mix64};
use rand::Rng;
use rand::SeedableRng;
use rand_distr::{Distribution, Poisson, StandardNormal};
use rand_xoshiro::SplitMix64;

/// Largest mean drawn with `rand_distr`'s exact Poisson sampler; above it a rounded normal is used.
///
/// At λ = 10¹⁵ the Poisson skewness is 3·10⁻⁸, so no simulation can tell the normal from the
/// Poisson there, and above 2⁵³ ≈ 9·10¹⁵ an f64 cannot even hold every integer count.
pub const POISSON_EXACT_MAX: f64 = 1e15;

/// A per-stream key derived from the user's seed (separate keys for separate purposes).
#[inline]
pub fn stream_key(seed: u64, purpose: u64) -> u64 {
    mix64(
        mix64(seed ^ 0x6f6e_6570_6978_0001)
            .wrapping_add(purpose.wrapping_mul(0x9e37_79b9_7f4a_7c15)),
    )
}

/// The generator of measurement `counter` under `key`.
#[inline]
pub fn measurement_rng(key: u64, counter: u64) -> SplitMix64 {
    SplitMix64::seed_from_u64(mix64(
        key ^ mix64(counter.wrapping_add(0x2545_f491_4f6c_dd1d)),
    ))
}

/// Measurement counters per [`BlockNormals`] stream.
pub const BLOCK_LEN: u64 = 4096;

// The generator's block is this one.
const _: () = assert!(normals::BLOCK as u64 == BLOCK_LEN);

/// The standard normals of consecutive measurement counters, one per counter (see the module doc).
#[derive(Debug, Clone)]
pub struct BlockNormals(normals::Stream);

impl BlockNormals {
    /// The normals from measurement `counter` on, under `key`.
    pub fn new(key: u64, counter: u64) -> Self {
        Self(normals::Stream::new(key, counter))
    }

    /// The normal of the next counter.
    #[inline(always)]
    pub fn next(&mut self) -> f64 {
        self.0.next()
    }

    /// The normals of the next `out.len()` counters: the values of that many [`Self::next`].
    #[inline]
    pub fn fill(&mut self, out: &mut [f64]) {
        self.0.fill(out)
    }
}

/// One standard normal draw.
#[inline]
pub fn normal<R: Rng + ?Sized>(rng: &mut R) -> f64 {
    StandardNormal.sample(rng)
}

/// One Poisson draw of mean `lambda` (0 for λ ≤ 0 or NaN; a rounded normal above
/// [`POISSON_EXACT_MAX`]).
pub fn poisson<R: Rng + ?Sized>(rng: &mut R, lambda: f64) -> f64 {
    if lambda.is_nan() || lambda <= 0.0 {
        return 0.0;
    }
    if lambda <= POISSON_EXACT_MAX {
        if let Ok(d) = Poisson::new(lambda) {
            return d.sample(rng);
        }
    }
    (lambda + lambda.sqrt() * normal(rng)).round().max(0.0)
}

/// A Poisson sampler for one fixed mean, built once and drawn many times (the paper's photon
/// matrix draws N² pixels from the same mean).
#[derive(Debug, Clone, Copy)]
pub enum PoissonSampler {
    /// λ ≤ 0: always 0.
    Zero,
    /// `rand_distr`'s exact sampler.
    Exact(Poisson<f64>),
    /// Rounded normal above [`POISSON_EXACT_MAX`].
    Normal(f64),
}

impl PoissonSampler {
    /// A sampler of mean `lambda`.
    pub fn new(lambda: f64) -> Self {
        if lambda.is_nan() || lambda <= 0.0 {
            return Self::Zero;
        }
        if lambda <= POISSON_EXACT_MAX {
            if let Ok(d) = Poisson::new(lambda) {
                return Self::Exact(d);
            }
        }
        Self::Normal(lambda)
    }

    /// One draw.
    #[inline]
    pub fn draw<R: Rng + ?Sized>(&self, rng: &mut R) -> f64 {
        match self {
            Self::Zero => 0.0,
            Self::Exact(d) => d.sample(rng),
            Self::Normal(l) => (l + l.sqrt() * normal(rng)).round().max(0.0),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn moments(lambda: f64, n: usize) -> (f64, f64) {
        let mut rng = measurement_rng(stream_key(7, 0), lambda.to_bits());
        let draws: Vec<f64> = (0..n).map(|_| poisson(&mut rng, lambda)).collect();
        let mean = draws.iter().sum::<f64>() / n as f64;
        let var = draws.iter().map(|x| (x - mean) * (x - mean)).sum::<f64>() / (n - 1) as f64;
        (mean, var)
    }

    #[test]
    fn poisson_moments_hold_from_tiny_to_1e15_and_beyond() {
        let n = 40_000;
        for lambda in [0.3, 5.0, 40.0, 1e4, 1e9, 1e12, 1e15, 3e15, 1e18] {
            let (mean, var) = moments(lambda, n);
            assert!(mean.is_finite() && var.is_finite());
            // Mean within 5 standard errors; variance within 5 standard errors of a near-normal
            // sample variance (√(2/n) relative), plus the excess kurtosis 1/λ term.
            let se_mean = (lambda / n as f64).sqrt();
            assert!(
                (mean - lambda).abs() < 5.0 * se_mean,
                "λ={lambda} mean={mean}"
            );
            let se_var = lambda * ((2.0 + 1.0 / lambda) / n as f64).sqrt();
            assert!((var - lambda).abs() < 5.0 * se_var, "λ={lambda} var={var}");
        }
    }

    #[test]
    fn poisson_edge_means_are_zero() {
        let mut rng = measurement_rng(1, 2);
        assert_eq!(poisson(&mut rng, 0.0), 0.0);
        assert_eq!(poisson(&mut rng, -1.0), 0.0);
        assert_eq!(poisson(&mut rng, f64::NAN), 0.0);
    }

    #[test]
    fn block_normals_do_not_depend_on_where_a_read_starts() {
        let key = stream_key(3, 1);
        let mut all = BlockNormals::new(key, 0);
        let reference: Vec<f64> = (0..3 * BLOCK_LEN).map(|_| all.next()).collect();
        for start in [
            1,
            17,
            BLOCK_LEN - 1,
            BLOCK_LEN,
            BLOCK_LEN + 5,
            2 * BLOCK_LEN + 100,
        ] {
            let mut part = BlockNormals::new(key, start);
            for (c, expected) in reference.iter().enumerate().skip(start as usize) {
                assert_eq!(
                    part.next().to_bits(),
                    expected.to_bits(),
                    "start {start} c {c}"
                );
            }
        }
        // Blocks are distinct streams and other seeds differ.
        assert_ne!(reference[0], reference[BLOCK_LEN as usize]);
        assert_ne!(BlockNormals::new(stream_key(4, 1), 0).next(), reference[0]);
        // Standard normal moments over the 12 288 draws.
        let n = reference.len() as f64;
        let mean = reference.iter().sum::<f64>() / n;
        let var = reference
            .iter()
            .map(|z| (z - mean) * (z - mean))
            .sum::<f64>()
            / (n - 1.0);
        assert!(mean.abs() < 5.0 / n.sqrt(), "{mean}");
        assert!((var - 1.0).abs() < 5.0 * (2.0 / n).sqrt(), "{var}");
    }

    #[test]
    fn block_normals_from_any_start_match_a_read_from_zero_and_fill_equals_next() {
        let key = stream_key(11, 1);
        let n = 5 * BLOCK_LEN as usize + 77;
        let mut all = BlockNormals::new(key, 0);
        let reference: Vec<f64> = (0..n).map(|_| all.next()).collect();
        let mut filled = vec![0.0; n];
        BlockNormals::new(key, 0).fill(&mut filled);
        assert!(filled
            .iter()
            .zip(&reference)
            .all(|(a, b)| a.to_bits() == b.to_bits()));
        let b = BLOCK_LEN as usize;
        for start in [0, 1, 7, 8, 9, b - 1, b, b + 1, 3 * b + 5, 4 * b + 4095] {
            let mut by_next = BlockNormals::new(key, start as u64);
            let mut by_fill = BlockNormals::new(key, start as u64);
            let mut rest = vec![0.0; n - start];
            // Uneven fill pieces, crossing block boundaries.
            let mut at = 0;
            for len in [3usize, 4096, 1, 8000, 17].into_iter().cycle() {
                let len = len.min(rest.len() - at);
                by_fill.fill(&mut rest[at..at + len]);
                at += len;
                if at == rest.len() {
                    break;
                }
            }
            for (k, z) in rest.iter().enumerate() {
                let c = start + k;
                assert_eq!(
                    z.to_bits(),
                    reference[c].to_bits(),
                    "fill start {start} c {c}"
                );
                assert_eq!(
                    by_next.next().to_bits(),
                    reference[c].to_bits(),
                    "next start {start} c {c}"
                );
            }
        }
        // A far counter (top of the range) works without overflow.
        let mut far = BlockNormals::new(key, u64::MAX - 3);
        assert!((0..3).map(|_| far.next()).all(f64::is_finite));
    }

    #[test]
    fn streams_differ_by_seed_and_counter_and_repeat_exactly() {
        use rand::RngCore;
        let a = measurement_rng(stream_key(1, 0), 5).next_u64();
        assert_eq!(a, measurement_rng(stream_key(1, 0), 5).next_u64());
        assert_ne!(a, measurement_rng(stream_key(2, 0), 5).next_u64());
        assert_ne!(a, measurement_rng(stream_key(1, 0), 6).next_u64());
        assert_ne!(a, measurement_rng(stream_key(1, 1), 5).next_u64());
    }
}
