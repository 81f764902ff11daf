//! Median seconds per in-place transform, one JSON line per (size, precision, threads, impl).
//!
//! Usage: `fwht_timing [--logs 12,16,20,22] [--threads 1,2] [--precision f32,f64] [--baseline]
//! [--budget-ms 400] [--align-offset 0]` (bytes past a 64-byte boundary where the data starts).
//! `impl` is "onepix" or, with `--baseline`, "radix2" (the plain one-pass-per-stage loop).
//! Used by scripts/bench-fwht.sh to compare against FFHT in the same run.

use onepix_fwht::{active_isa, fwht_parallel, reference::fwht_radix2, scale, Float};
use std::time::{Duration, Instant};

fn parse_list(s: &str) -> Result<Vec<usize>, String> {
    s.split(',')
        .map(|v| {
            v.trim()
                .parse::<usize>()
                .map_err(|e| format!("bad list item {v:?}: {e}"))
        })
        .collect()
}

/// Median (and 10th percentile, less sensitive to a shared machine) time of `transform` over repeats after warm-up; values are rescaled by 1/√n after
/// every call (untimed) so they stay finite, like FFHT's Python loop.
fn median_s<T: Float>(
    len: usize,
    offset_bytes: usize,
    budget: Duration,
    to_t: impl Fn(f64) -> T,
    mut transform: impl FnMut(&mut [T]),
) -> (f64, f64) {
    // Place the data at a chosen byte offset from a 64-byte boundary: allocator alignment
    // otherwise varies between runs and split cache-line loads change the timing.
    let size = std::mem::size_of::<T>();
    let mut storage: Vec<T> = vec![to_t(0.0); len + 64 / size];
    let misalign = (storage.as_ptr() as usize) % 64;
    let skip = ((64 + offset_bytes - misalign) % 64) / size;
    let data = &mut storage[skip..skip + len];
    for (i, v) in data.iter_mut().enumerate() {
        let x = (i as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15) >> 11;
        *v = to_t(x as f64 / (1u64 << 53) as f64 * 2.0 - 1.0);
    }
    let renorm = to_t(1.0 / (len as f64).sqrt());
    let mut once = |data: &mut [T]| {
        let start = Instant::now();
        transform(data);
        let t = start.elapsed();
        scale(data, renorm);
        t
    };
    for _ in 0..5 {
        once(data);
    }
    let started = Instant::now();
    let mut times = Vec::new();
    while times.len() < 7 || (started.elapsed() < budget && times.len() < 20_000) {
        times.push(once(data).as_secs_f64());
    }
    times.sort_by(f64::total_cmp);
    (times[times.len() / 2], times[times.len() / 10])
}

fn emit(
    log2: usize,
    precision: &str,
    threads: usize,
    imp: &str,
    isa: &str,
    (median, p10): (f64, f64),
) {
    let ns = median * 1e9 / ((1usize << log2) as f64 * log2.max(1) as f64);
    println!(
        "{{\"log2\":{log2},\"precision\":\"{precision}\",\"threads\":{threads},\"impl\":\"{imp}\",\"isa\":\"{isa}\",\"median_s\":{median:e},\"p10_s\":{p10:e},\"ns_per_element_stage\":{ns:.5}}}"
    );
}

/// Command-line options.
struct Opts {
    logs: Vec<usize>,
    threads: Vec<usize>,
    baseline: bool,
    budget: Duration,
    offset_bytes: usize,
}

fn run<T: Float>(opts: &Opts, precision: &str, to_t: impl Fn(f64) -> T + Copy) {
    for &log2 in &opts.logs {
        let len = 1usize << log2;
        for &t in &opts.threads {
            let m = median_s(len, opts.offset_bytes, opts.budget, to_t, |d| {
                // The length is a power of two by construction, so this cannot fail.
                let _ = fwht_parallel(d, t);
            });
            emit(log2, precision, t, "onepix", active_isa::<T>(), m);
        }
        if opts.baseline {
            let m = median_s(len, opts.offset_bytes, opts.budget, to_t, |d| {
                let _ = fwht_radix2(d);
            });
            emit(log2, precision, 1, "radix2", "scalar", m);
        }
    }
}

fn main() -> Result<(), String> {
    let mut opts = Opts {
        logs: vec![12, 16, 20, 22],
        threads: vec![1, 2],
        baseline: false,
        budget: Duration::from_millis(400),
        offset_bytes: 0,
    };
    let mut precisions = vec!["f32".to_string(), "f64".to_string()];
    let mut args = std::env::args().skip(1);
    while let Some(a) = args.next() {
        let mut value = || args.next().ok_or(format!("{a} needs a value"));
        match a.as_str() {
            "--logs" => opts.logs = parse_list(&value()?)?,
            "--threads" => opts.threads = parse_list(&value()?)?,
            "--budget-ms" => {
                let ms = value()?.parse().map_err(|e| format!("--budget-ms: {e}"))?;
                opts.budget = Duration::from_millis(ms);
            }
            "--align-offset" => {
                opts.offset_bytes = value()?
                    .parse()
                    .map_err(|e| format!("--align-offset: {e}"))?
            }
            "--precision" => precisions = value()?.split(',').map(str::to_string).collect(),
            "--baseline" => opts.baseline = true,
            other => return Err(format!("unknown argument {other:?}")),
        }
    }
    if let Some(bad) = opts.logs.iter().find(|&&l| l > 30) {
        return Err(format!("--logs item {bad} out of range: allowed 0..=30"));
    }
    if opts.offset_bytes >= 64 || opts.offset_bytes & 7 != 0 {
        return Err(format!(
            "--align-offset {} out of range: allowed 0, 8, 16, …, 56 bytes",
            opts.offset_bytes
        ));
    }
    for p in &precisions {
        match p.as_str() {
            "f32" => run::<f32>(&opts, "f32", |x| x as f32),
            "f64" => run::<f64>(&opts, "f64", |x| x),
            other => return Err(format!("--precision {other:?}: allowed f32, f64")),
        }
    }
    Ok(())
}
