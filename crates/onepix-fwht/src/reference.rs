//! Slow, obviously-correct transforms: the test oracle and the benchmark baseline.

use crate::{check_len, Float, FwhtError};

/// Sylvester-order Hadamard entry `H[i][j] = (-1)^popcount(i & j)` as `±1`.
pub fn hadamard_sign(i: usize, j: usize) -> i8 {
    if (i & j).count_ones() & 1 == 0 {
        1
    } else {
        -1
    }
}

/// Naive O(n²) unnormalised Walsh–Hadamard transform (out of place), natural order.
pub fn fwht_naive<T: Float>(data: &[T]) -> Result<Vec<T>, FwhtError> {
    check_len(data.len())?;
    let n = data.len();
    Ok((0..n)
        .map(|i| {
            // Start from the j = 0 term (always +) so no zero constant of type T is needed.
            let mut acc = data[0];
            for (j, &x) in data.iter().enumerate().skip(1) {
                acc = if hadamard_sign(i, j) > 0 {
                    acc + x
                } else {
                    acc - x
                };
            }
            acc
        })
        .collect())
}

/// Plain in-place radix-2 transform, one pass over memory per stage (the speed baseline).
pub fn fwht_radix2<T: Float>(data: &mut [T]) -> Result<(), FwhtError> {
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

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn naive_matches_hand_written_h4() {
        let y = fwht_naive(&[1.0f64, 2.0, 3.0, 4.0]).unwrap();
        // Rows of H4: ++++, +-+-, ++--, +--+.
        assert_eq!(y, vec![10.0, -2.0, -4.0, 0.0]);
    }

    #[test]
    fn radix2_matches_naive_small_sizes() {
        for log in 0..=8 {
            let x: Vec<f64> = (0..1usize << log)
                .map(|i| ((i * 7 + 3) % 11) as f64 - 5.0)
                .collect();
            let mut y = x.clone();
            fwht_radix2(&mut y).unwrap();
            assert_eq!(y, fwht_naive(&x).unwrap(), "2^{log}");
        }
    }

    #[test]
    fn reference_rejects_bad_lengths() {
        assert_eq!(
            fwht_naive::<f32>(&[]),
            Err(FwhtError::NotPowerOfTwo { len: 0 })
        );
        assert_eq!(
            fwht_radix2(&mut [1.0f32; 3]),
            Err(FwhtError::NotPowerOfTwo { len: 3 })
        );
    }
}
