//! Criterion benches: onepix-fwht (1 and 2 threads) against the plain radix-2 loop, same run.
//!
//! Only the transform call is timed (`iter_custom`); between calls the buffer is rescaled by
//! 1/√n outside the timed region (exact for the even log2 sizes used), so values stay in [-1, 1]
//! in magnitude on average and never overflow.

use criterion::{criterion_group, criterion_main, BenchmarkId, Criterion, Throughput};
use onepix_fwht::{fwht_parallel, reference::fwht_radix2, scale, Float};
use rand::{Rng, SeedableRng};
use rand_xoshiro::Xoshiro256PlusPlus;
use std::hint::black_box;
use std::time::{Duration, Instant};

const LOGS: [u32; 4] = [12, 16, 20, 22];

fn time_transform<T: Float>(
    data: &mut [T],
    renorm: T,
    iters: u64,
    mut f: impl FnMut(&mut [T]),
) -> Duration {
    let mut total = Duration::ZERO;
    for _ in 0..iters {
        let start = Instant::now();
        f(black_box(&mut *data));
        total += start.elapsed();
        scale(data, renorm);
    }
    total
}

fn bench_precision<T: Float>(c: &mut Criterion, name: &str, from_f64: fn(f64) -> T) {
    let mut group = c.benchmark_group(format!("fwht_{name}"));
    let mut rng = Xoshiro256PlusPlus::seed_from_u64(42);
    for log in LOGS {
        let len = 1usize << log;
        let mut data: Vec<T> = (0..len)
            .map(|_| from_f64(rng.random_range(-1.0..1.0)))
            .collect();
        let renorm = from_f64(1.0 / (len as f64).sqrt());
        group.throughput(Throughput::Elements(len as u64));
        if log >= 20 {
            group
                .sample_size(20)
                .measurement_time(Duration::from_secs(3));
        } else {
            group
                .sample_size(50)
                .measurement_time(Duration::from_secs(2));
        }
        for threads in [1usize, 2] {
            group.bench_function(
                BenchmarkId::new(format!("onepix_{threads}t"), format!("2^{log}")),
                |b| {
                    b.iter_custom(|iters| {
                        time_transform(&mut data, renorm, iters, |d| {
                            // Power-of-two length by construction.
                            let _ = fwht_parallel(d, threads);
                        })
                    })
                },
            );
        }
        group.bench_function(BenchmarkId::new("radix2", format!("2^{log}")), |b| {
            b.iter_custom(|iters| {
                time_transform(&mut data, renorm, iters, |d| {
                    let _ = fwht_radix2(d);
                })
            })
        });
    }
    group.finish();
}

fn benches(c: &mut Criterion) {
    bench_precision::<f32>(c, "f32", |x| x as f32);
    bench_precision::<f64>(c, "f64", |x| x);
}

criterion_group!(fwht_benches, benches);
criterion_main!(fwht_benches);
