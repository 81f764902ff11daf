//! Image-quality metrics. (API contract; implementation pending.)

/// SNR in dB: 10·log10(Σref² / Σ(ref − img)²).
pub fn snr_db(reference: &[f64], image: &[f64]) -> f64 {
    let _ = (reference, image);
    unimplemented!("metrics pending")
}
