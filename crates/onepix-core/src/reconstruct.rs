//! Image reconstruction from measurements. (API contract; implementation pending.)

/// Differential (± pairs) or single-ended (H⁺ only plus the all-on pattern) capture.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Capture {
    /// I⁺ and I⁻ measured for every pattern.
    Differential,
    /// Only I⁺ measured; I⁻ inferred from the all-on pattern.
    SingleEnded,
}

/// Error reconstructing an image.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ReconstructError {
    /// Placeholder.
    #[error("{0}")]
    Invalid(String),
}

/// Zero-filled reconstruction of an `n`×`n` image (row-major) from `rows[r] = [I⁺, I⁻]` of pattern `order[r]`.
pub fn reconstruct(
    n: usize,
    order: &[u32],
    rows: &[[f64; 2]],
    capture: Capture,
) -> Result<Vec<f64>, ReconstructError> {
    let _ = (n, order, rows, capture);
    unimplemented!("reconstruction pending")
}
