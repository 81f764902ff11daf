//! `onepix order learn`: a variance-based acquisition order from a directory of images.

use crate::error::{input, CliError};
use crate::input as read;
use onepix_sim::Scene;
use std::path::{Path, PathBuf};

/// `onepix order` verbs.
#[derive(Debug, clap::Subcommand)]
pub enum OrderCommand {
    /// Learn a variance-based ordering from a directory of images.
    Learn {
        /// Directory of grayscale PNG images (every *.png in it, not recursive).
        #[arg(long, value_name = "DIR")]
        images: PathBuf,
        /// Image side N the order is for (a power of two, 2..=2048); images are resampled to it.
        #[arg(long, value_name = "N")]
        size: usize,
        /// Permutation file to write (read back by `--ordering FILE`).
        #[arg(long, value_name = "FILE")]
        out: PathBuf,
        /// Print a JSON summary.
        #[arg(long)]
        json: bool,
    },
}

/// The *.png files of `dir`, sorted by name.
fn png_files(dir: &Path) -> Result<Vec<PathBuf>, CliError> {
    let entries = std::fs::read_dir(dir).map_err(|e| {
        input(format!(
            "--images {}: cannot read directory: {e}",
            dir.display()
        ))
    })?;
    let mut files = Vec::new();
    for entry in entries {
        let path = entry
            .map_err(|e| input(format!("--images {}: {e}", dir.display())))?
            .path();
        let is_png = path
            .extension()
            .and_then(|e| e.to_str())
            .is_some_and(|e| e.eq_ignore_ascii_case("png"));
        if is_png && path.is_file() {
            files.push(path);
        }
    }
    files.sort();
    if files.is_empty() {
        return Err(input(format!(
            "--images {}: no .png images found: at least one is needed",
            dir.display()
        )));
    }
    Ok(files)
}

/// Run the verb.
pub fn run(command: &OrderCommand) -> Result<(), CliError> {
    let OrderCommand::Learn {
        images,
        size,
        out,
        json,
    } = command;
    read::check_size(*size)?;
    let n = *size;
    let files = png_files(images)?;
    let mut scenes = Vec::with_capacity(files.len());
    for path in &files {
        let scene = Scene::from_png_file(path, n).map_err(|e| input(format!("--images: {e}")))?;
        scenes.push(scene.transmittance().to_vec());
    }
    let learned = onepix_cs::learn_variance_order(&scenes, n).map_err(|e| match e {
        onepix_cs::CsError::DarkImage { index } => input(format!(
            "--images: {} is black (zero total transmittance): it cannot be normalised",
            files[index].display()
        )),
        other => input(format!("--images: {other}")),
    })?;
    let header = format!(
        "onepix variance-based ordering for {n}×{n}: natural Walsh–Hadamard indices, pattern 0 first,\n\
         then descending mean squared normalised coefficient over {} image(s) from {}",
        learned.images,
        images.display()
    );
    let text = onepix_cs::format_permutation(&learned.order, &header);
    if let Some(parent) = out.parent().filter(|p| !p.as_os_str().is_empty()) {
        std::fs::create_dir_all(parent)
            .map_err(|e| input(format!("--out {}: {e}", out.display())))?;
    }
    std::fs::write(out, text).map_err(|e| input(format!("--out {}: {e}", out.display())))?;
    // Fraction of the image set's energy (beyond pattern 0) captured by the first 10% of the order.
    let total: f64 = learned.energy.iter().skip(1).sum();
    let tenth = (n * n).div_ceil(10);
    let captured: f64 = learned.order[1..tenth]
        .iter()
        .map(|&k| learned.energy[k as usize])
        .sum();
    let captured = if total > 0.0 { captured / total } else { 1.0 };
    if *json {
        let summary = serde_json::json!({
            "size": n,
            "images": files.iter().map(|p| p.display().to_string()).collect::<Vec<_>>(),
            "out": out.display().to_string(),
            "patterns": learned.order.len(),
            "energy_fraction_first_10pct": captured,
        });
        println!(
            "{}",
            serde_json::to_string_pretty(&summary).map_err(|e| CliError::Runtime(e.into()))?
        );
    } else {
        println!(
            "learned a {n}×{n} variance order from {} image(s): the first 10% of patterns hold {:.1}% of the AC energy — wrote {}",
            files.len(),
            100.0 * captured,
            out.display()
        );
    }
    Ok(())
}
