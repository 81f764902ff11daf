//! The fast Walsh–Hadamard transform at the heart of onepix.
//!
//! Every reconstruction and every `fast` simulation is one or two of these transforms, so this
//! crate is the product's hot kernel. It is unnormalised (natural/Sylvester order, no per-stage
//! 1/√2): callers apply the normalisation once, which keeps rounding error from compounding.
//! The 2-D transform of an N×N row-major image is the 1-D transform of the flattened image,
//! because H_{N²} = H_N ⊗ H_N in natural order.
#![deny(missing_docs)]

/// Errors for transform inputs that are not transformable.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum FwhtError {
    /// The slice length is not a power of two (or is zero).
    #[error("transform length {len} is not a power of two (allowed: 1, 2, 4, …, 2^30)")]
    NotPowerOfTwo {
        /// The offending length.
        len: usize,
    },
    /// A 2-D transform was given a slice whose length is not `n * n`.
    #[error("2-D transform of size {n}×{n} needs {expected} values, got {len}")]
    ShapeMismatch {
        /// Side length requested.
        n: usize,
        /// n².
        expected: usize,
        /// Actual slice length.
        len: usize,
    },
}

/// Floating-point types the transform runs on (f32 and f64).
pub trait Float:
    Copy
    + Send
    + Sync
    + PartialEq
    + std::fmt::Debug
    + std::ops::Add<Output = Self>
    + std::ops::Sub<Output = Self>
    + std::ops::Mul<Output = Self>
    + 'static
{
}
impl Float for f32 {}
impl Float for f64 {}

fn check_len(len: usize) -> Result<(), FwhtError> {
    if len == 0 || !len.is_power_of_two() {
        return Err(FwhtError::NotPowerOfTwo { len });
    }
    Ok(())
}

/// In-place unnormalised FWHT of `data` (length a power of two), natural order, one thread.
pub fn fwht<T: Float>(data: &mut [T]) -> Result<(), FwhtError> {
    check_len(data.len())?;
    let n = data.len();
    let mut h = 1;
    while h < n {
        for block in data.chunks_exact_mut(2 * h) {
            let (a, b) = block.split_at_mut(h);
            for (x, y) in a.iter_mut().zip(b.iter_mut()) {
                let (u, v) = (*x, *y);
                *x = u + v;
                *y = u - v;
            }
        }
        h *= 2;
    }
    Ok(())
}

/// In-place unnormalised FWHT using up to `threads` threads (1 = the single-threaded path).
pub fn fwht_parallel<T: Float>(data: &mut [T], threads: usize) -> Result<(), FwhtError> {
    let _ = threads;
    fwht(data)
}

/// In-place unnormalised 2-D FWHT of an `n`×`n` row-major image (equal to [`fwht`] of the flat slice).
pub fn fwht_2d<T: Float>(data: &mut [T], n: usize) -> Result<(), FwhtError> {
    fwht_2d_parallel(data, n, 1)
}

/// In-place unnormalised 2-D FWHT of an `n`×`n` row-major image using up to `threads` threads.
pub fn fwht_2d_parallel<T: Float>(data: &mut [T], n: usize, threads: usize) -> Result<(), FwhtError> {
    let expected = n.checked_mul(n).unwrap_or(usize::MAX);
    if data.len() != expected {
        return Err(FwhtError::ShapeMismatch { n, expected, len: data.len() });
    }
    fwht_parallel(data, threads)
}
