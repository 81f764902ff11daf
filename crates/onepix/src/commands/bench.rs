//! `onepix bench fwht`: how long one in-place transform takes on this machine.

use crate::cli::{BenchFwhtArgs, Precision};
use crate::error::{input, CliError};
use onepix_fwht::{fwht_parallel, Float};
use std::time::{Duration, Instant};

/// Largest transform the verb times (2^28 f64 values are 2 GiB).
const MAX_LOG2: u32 = 28;

/// Run the verb.
pub fn fwht(args: &BenchFwhtArgs) -> Result<(), CliError> {
    if !(1..=MAX_LOG2).contains(&args.log2) {
        return Err(input(format!(
            "--log2 {} is out of range: allowed 1..={MAX_LOG2}",
            args.log2
        )));
    }
    if args.threads == 0 || args.threads > 1024 {
        return Err(input(format!(
            "--threads {} is out of range: allowed 1..=1024",
            args.threads
        )));
    }
    let len = 1usize << args.log2;
    let median_s = match args.precision {
        Precision::F32 => median_seconds::<f32>(
            len,
            args.threads,
            |i| pseudo_random(i) as f32,
            |v, s| v * s as f32,
        ),
        Precision::F64 => median_seconds::<f64>(len, args.threads, pseudo_random, |v, s| v * s),
    }?;
    let precision = match args.precision {
        Precision::F32 => "f32",
        Precision::F64 => "f64",
    };
    if args.json {
        println!(
            "{}",
            serde_json::json!({"median_s": median_s, "log2": args.log2, "precision": precision, "threads": args.threads})
        );
    } else {
        let ns_per_element_stage = median_s * 1e9 / (len as f64 * f64::from(args.log2));
        println!(
            "fwht 2^{} {precision} threads={}: median {:.6e} s ({ns_per_element_stage:.4} ns per element per stage)",
            args.log2, args.threads, median_s
        );
    }
    Ok(())
}

/// Deterministic values in [-1, 1) (a hash of the index), so runs are comparable.
fn pseudo_random(i: usize) -> f64 {
    let mut x = (i as u64).wrapping_add(0x9E37_79B9_7F4A_7C15);
    x = (x ^ (x >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    x = (x ^ (x >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    x ^= x >> 31;
    (x >> 11) as f64 / (1u64 << 52) as f64 - 1.0
}

fn median_seconds<T: Float>(
    len: usize,
    threads: usize,
    value: impl Fn(usize) -> T,
    scale: impl Fn(T, f64) -> T,
) -> Result<f64, CliError> {
    let mut data: Vec<T> = (0..len).map(value).collect();
    // Each transform multiplies the norm by √n; rescaling between (untimed) keeps values finite.
    let renorm = 1.0 / (len as f64).sqrt();
    let run = |data: &mut Vec<T>| -> Result<Duration, CliError> {
        let start = Instant::now();
        fwht_parallel(data, threads).map_err(input)?;
        let elapsed = start.elapsed();
        data.iter_mut().for_each(|v| *v = scale(*v, renorm));
        Ok(elapsed)
    };
    for _ in 0..3 {
        run(&mut data)?;
    }
    let budget = Duration::from_millis(500);
    let started = Instant::now();
    let mut times = Vec::new();
    while times.len() < 5 || (started.elapsed() < budget && times.len() < 1000) {
        times.push(run(&mut data)?.as_secs_f64());
    }
    times.sort_by(f64::total_cmp);
    Ok(times[times.len() / 2])
}
