//! Exposure and dark times as the controllers take them: whole microseconds in a range.

use crate::error::DlpcError;

/// Whole microseconds of `seconds` (the `field` a user set), in `min_us..=max_us`, or an error
/// naming the field and that range.
pub(crate) fn whole_us(
    field: &'static str,
    seconds: f64,
    min_us: u32,
    max_us: u32,
) -> Result<u32, DlpcError> {
    let us = (seconds * 1e6).round();
    if !(us.is_finite() && us >= f64::from(min_us) && us <= f64::from(max_us)) {
        return Err(DlpcError::invalid(
            field,
            format!("{seconds} s"),
            format!("{min_us} µs ..= {max_us} µs"),
        ));
    }
    Ok(us as u32)
}
