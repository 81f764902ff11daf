//! Reading user input: measurement files, detector definitions, orderings — with errors that
//! name the file and what is wrong with it (exit 2).

use crate::error::{input, CliError};
use ndarray::Array2;
use ndarray_npy::ReadNpyExt;
use onepix_core::Ordering;
use onepix_physics::DetectorSpec;
use std::fs::File;
use std::path::Path;

/// Largest image side onepix accepts.
pub const MAX_SIZE: usize = 2048;

/// Check an image side: a power of two from 2 to 2048.
pub fn check_size(n: usize) -> Result<(), CliError> {
    if (2..=MAX_SIZE).contains(&n) && n.is_power_of_two() {
        Ok(())
    } else {
        Err(input(format!(
            "--size {n} is not allowed: the image side must be a power of two from 2 to {MAX_SIZE}"
        )))
    }
}

/// Read an M×2 float64 `.npy` of (I⁺, I⁻) rows.
pub fn read_measurements(path: &Path) -> Result<Vec<[f64; 2]>, CliError> {
    let file = File::open(path)
        .map_err(|e| input(format!("cannot read measurements {}: {e}", path.display())))?;
    let array = Array2::<f64>::read_npy(std::io::BufReader::new(file)).map_err(|e| {
        input(format!(
            "measurements {} is not a 2-D float64 .npy array of shape M×2: {e}",
            path.display()
        ))
    })?;
    let (rows, cols) = array.dim();
    if cols != 2 || rows == 0 {
        return Err(input(format!(
            "measurements {} has shape {rows}×{cols}; expected M×2 rows of (I⁺, I⁻) with M ≥ 1",
            path.display()
        )));
    }
    Ok(array.outer_iter().map(|row| [row[0], row[1]]).collect())
}

/// Resolve `--detector`: a built-in name or a TOML file (its responsivity CSV path relative to it).
pub fn load_detector(arg: &str) -> Result<DetectorSpec, CliError> {
    onepix_rig::load_photodiode(arg, Path::new(".")).map_err(|e| input(format!("--{e}")))
}

/// Resolve `--ordering`: a built-in name or a file holding a permutation of natural indices.
pub fn load_ordering(arg: &str, n: usize) -> Result<Ordering, CliError> {
    if let Ok(ordering) = Ordering::from_name(arg) {
        return Ok(ordering);
    }
    let path = Path::new(arg);
    if !path.is_file() {
        return Err(input(format!(
            "--ordering {arg}: not one of natural, sequency, cake-cutting, russian-dolls, and no such file"
        )));
    }
    let text = std::fs::read_to_string(path)
        .map_err(|e| input(format!("cannot read ordering file {}: {e}", path.display())))?;
    Ordering::parse_permutation(&text, n)
        .map_err(|e| input(format!("ordering file {}: {e}", path.display())))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sizes() {
        assert!(check_size(2).is_ok());
        assert!(check_size(2048).is_ok());
        for bad in [0, 1, 3, 48, 4096] {
            assert!(matches!(check_size(bad), Err(CliError::Input(m)) if m.contains("--size")));
        }
    }
}
