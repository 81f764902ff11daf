//! A variance-based acquisition order learned from example images.
//!
//! For each image the normalised Walsh–Hadamard coefficients `y_k = (H·x)_k / (H·x)_0` are
//! computed (the same normalisation the camera's signal has, so images of any brightness count
//! alike) and their second moments `E[y_k²]` averaged over the images. The order is pattern 0
//! (the all-on pattern, needed for `I₀`) first, then descending energy, ties by sequency rank.
//!
//! Energy, not variance about the mean: with one or two images the variance is ~0 everywhere,
//! while the energy is what a zero-filled reconstruction loses by not measuring a coefficient
//! (Parseval), so ordering by it minimises the expected zero-fill error over the image set.

use onepix_core::ordering::Ordering;
use onepix_fwht::fwht;

use crate::CsError;

/// A learned order and the statistics it came from.
#[derive(Debug, Clone, PartialEq)]
pub struct LearnedOrder {
    /// Natural indices, pattern 0 first then descending energy: a full permutation of `0..n²`.
    pub order: Vec<u32>,
    /// `E[y_k²]` per natural index (n² values; `energy[0] = 1`).
    pub energy: Vec<f64>,
    /// Images that contributed.
    pub images: usize,
}

/// Learn the order from `images` (each n² row-major transmittances of an `n`×`n` scene).
pub fn learn_variance_order(images: &[Vec<f64>], n: usize) -> Result<LearnedOrder, CsError> {
    let sequency_order = Ordering::Sequency
        .indices(n)
        .map_err(|_| CsError::InvalidSize { size: n })?;
    let count = n * n;
    if images.is_empty() {
        return Err(CsError::NoImages);
    }
    let mut energy = vec![0.0; count];
    let mut scratch = vec![0.0; count];
    for (index, image) in images.iter().enumerate() {
        if image.len() != count {
            return Err(CsError::ImageLength {
                index,
                len: image.len(),
                expected: count,
            });
        }
        scratch.copy_from_slice(image);
        fwht(&mut scratch)?;
        let dc = scratch[0];
        if !(dc.is_finite() && dc > 0.0) {
            return Err(CsError::DarkImage { index });
        }
        for (e, c) in energy.iter_mut().zip(&scratch) {
            let y = c / dc;
            *e += y * y;
        }
    }
    let scale = 1.0 / images.len() as f64;
    energy.iter_mut().for_each(|e| *e *= scale);
    let mut rank = vec![0u32; count];
    for (r, &k) in sequency_order.iter().enumerate() {
        rank[k as usize] = r as u32;
    }
    let mut order: Vec<u32> = (1..count as u32).collect();
    order.sort_by(|&a, &b| {
        energy[b as usize]
            .total_cmp(&energy[a as usize])
            .then(rank[a as usize].cmp(&rank[b as usize]))
    });
    order.insert(0, 0);
    Ok(LearnedOrder {
        order,
        energy,
        images: images.len(),
    })
}

/// The order as a permutation file [`Ordering::parse_permutation`] reads: a comment header, then
/// one natural index per line.
pub fn format_permutation(order: &[u32], header: &str) -> String {
    let mut text = String::with_capacity(order.len() * 7 + header.len() + 4);
    for line in header.lines() {
        text.push_str("# ");
        text.push_str(line);
        text.push('\n');
    }
    for k in order {
        text.push_str(&k.to_string());
        text.push('\n');
    }
    text
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn learned_order_puts_the_energetic_patterns_first_and_round_trips() {
        let n = 8;
        // Vertical stripes of width 2: only column functions with period 4 carry energy.
        let stripes: Vec<f64> = (0..n * n)
            .map(|p| if (p % n) / 2 % 2 == 0 { 1.0 } else { 0.0 })
            .collect();
        let learned = learn_variance_order(&[stripes.clone(), stripes], n).unwrap();
        assert_eq!(learned.order[0], 0);
        assert_eq!(learned.energy[0], 1.0);
        let second = learned.order[1] as usize;
        assert!(learned.energy[second] > 0.9, "{}", learned.energy[second]);
        assert!(second < n, "a column-only function, got {second}");
        assert!(learned.energy[learned.order[2] as usize] < 1e-20);
        let text = format_permutation(&learned.order, "learned\nfrom 2 images");
        let parsed = Ordering::parse_permutation(&text, n).unwrap();
        assert_eq!(parsed.indices(n).unwrap(), learned.order);
        let mut sorted = learned.order.clone();
        sorted.sort_unstable();
        assert_eq!(sorted, (0..(n * n) as u32).collect::<Vec<_>>());
    }

    #[test]
    fn learning_rejects_bad_images() {
        assert!(matches!(
            learn_variance_order(&[], 4),
            Err(CsError::NoImages)
        ));
        assert!(matches!(
            learn_variance_order(&[vec![1.0; 16], vec![1.0; 3]], 4),
            Err(CsError::ImageLength { index: 1, .. })
        ));
        assert!(matches!(
            learn_variance_order(&[vec![0.0; 16]], 4),
            Err(CsError::DarkImage { index: 0 })
        ));
        assert!(matches!(
            learn_variance_order(&[vec![1.0; 9]], 3),
            Err(CsError::InvalidSize { size: 3 })
        ));
    }
}
