//! `onepix reconstruct`: measurements file → image files.

use crate::cli::ReconstructArgs;
use crate::error::{input, CliError};
use crate::{input as read, output};
use onepix_core::reconstruct::{reconstruct, Capture};
use onepix_cs::{Budget, Method};

/// Parse `--reconstruction` (exit 2 naming the flag and the allowed names).
pub fn parse_method(name: &str) -> Result<Method, CliError> {
    name.parse::<Method>().map_err(|_| {
        input(format!(
            "--reconstruction {name:?} is not a method: allowed {}",
            Method::NAMES.join(", ")
        ))
    })
}

/// Run the verb.
pub fn run(args: &ReconstructArgs) -> Result<(), CliError> {
    read::check_size(args.size)?;
    let n = args.size;
    let rows = read::read_measurements(&args.measurements)?;
    let count = n * n;
    if rows.len() > count {
        return Err(input(format!(
            "measurements {} has {} rows, more than the {count} patterns of a {n}×{n} basis",
            args.measurements.display(),
            rows.len()
        )));
    }
    let ordering = read::load_ordering(&args.ordering, n)?;
    let order = ordering.indices(n).map_err(input)?;
    let capture = if args.single_ended {
        Capture::SingleEnded
    } else {
        Capture::Differential
    };
    let method = parse_method(&args.reconstruction)?;
    let image = if method == Method::Fwht {
        reconstruct(n, &order, &rows, capture).map_err(input)?
    } else {
        onepix_cs::reconstruct(&method, n, &order, &rows, capture, None, &Budget::default())
            .map_err(input)?
            .image
    };
    output::ensure_dir(&args.out)?;
    output::write_image_set(&args.out, n, &image)?;
    println!(
        "reconstructed {n}×{n} from {} of {count} patterns ({}, {}) into {}",
        rows.len(),
        ordering.name(),
        if args.single_ended {
            "single-ended"
        } else {
            "differential"
        },
        args.out.display()
    );
    Ok(())
}
