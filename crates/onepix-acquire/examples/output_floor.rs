//! The output floor of `onepix simulate --size N`: a process that simulates nothing, only fills
//! the arrays a full differential run writes and writes the same six files the same way (the
//! measurements beside the filling of the images, then four writers, then run.json), with the
//! same atomic, unsynced [`Writer::reproducible`].
//!
//! `scripts/bench-simulate.sh` times it as a whole process right beside `onepix simulate`: what
//! the simulator's process costs above it is the simulation's, what lies below it no simulator
//! that writes these files can go.
//!
//!     cargo run --release -p onepix-acquire --example output_floor -- 1024 OUT_DIR

use onepix_acquire::files::Writer;
use std::path::PathBuf;

/// Values that do not compress, as a noisy simulated image does not: SplitMix64 of the index,
/// mapped to [0, 1).
fn noise(i: u64) -> f64 {
    let mut z = i.wrapping_add(1).wrapping_mul(0x9E37_79B9_7F4A_7C15);
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    (z ^ (z >> 31)) as f64 / 2f64.powi(64)
}

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let usage = "usage: output_floor N OUT_DIR";
    let mut args = std::env::args().skip(1);
    let n: usize = args.next().ok_or(usage)?.parse()?;
    let out = PathBuf::from(args.next().ok_or(usage)?);
    std::fs::create_dir_all(&out)?;
    let pixels = n * n;
    let writer = Writer::reproducible();
    // Filled on both cores, as the simulator fills its rows: the floor is I/O, not this loop.
    let mut rows = vec![[0.0; 2]; pixels];
    let (first, second) = rows.split_at_mut(pixels / 2);
    let fill = |part: &mut [[f64; 2]], from: usize| {
        for (i, row) in (from as u64..).zip(part) {
            *row = [noise(2 * i), noise(2 * i + 1)];
        }
    };
    std::thread::scope(|scope| {
        scope.spawn(|| fill(second, pixels / 2));
        fill(first, 0);
    });
    let (w, out) = (&writer, &out);
    let (image, reference) = std::thread::scope(|scope| {
        let rows_written = scope.spawn(|| w.measurements_npy(&out.join("measurements.npy"), &rows));
        let image: Vec<f64> = (0..pixels as u64).map(|i| noise(i ^ 1 << 40)).collect();
        let reference: Vec<f64> = (0..pixels as u64).map(|i| noise(i ^ 1 << 41)).collect();
        rows_written
            .join()
            .map_err(|_| "the measurements writer panicked")??;
        Ok::<_, Box<dyn std::error::Error>>((image, reference))
    })?;
    writer.images_and_reference(out, n, &image, &reference)?;
    writer.json(
        &out.join("run.json"),
        &serde_json::json!({"kind": "output floor", "size": n}),
    )?;
    Ok(())
}
