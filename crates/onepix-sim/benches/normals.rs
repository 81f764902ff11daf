//! The block normal generator (src/normals.rs) against the ziggurat it replaces: 2^21 standard
//! normals (one 1024² full differential `fast` acquisition) through the dispatching `fill`, each
//! forced path, `next`, and `rand_distr::StandardNormal` on Xoshiro256++, in one group so the
//! ratios are meaningful on a shared machine; into one 16 MiB buffer (DRAM-bound writes) and in
//! chunks of 256 into an L1 buffer (as the simulator reads them). Goal: ≤ 1 ns per normal on one
//! core.

use criterion::{criterion_group, criterion_main, Criterion, Throughput};
use rand::SeedableRng;
use rand_distr::{Distribution, StandardNormal};
use rand_xoshiro::Xoshiro256PlusPlus;
use std::hint::black_box;

// The generator is private to the crate: the bench compiles its source file directly to reach
// the forced paths.
#[allow(dead_code)]
#[path = "../src/normals.rs"]
mod normals;

use normals::{Path, Stream};

const N: usize = 1 << 21;
const KEY: u64 = 0x6f6e_6570_6978_0042;

fn normals_2_21(c: &mut Criterion) {
    let mut group = c.benchmark_group("normals_2^21");
    group.throughput(Throughput::Elements(N as u64));
    let mut out = vec![0.0f64; N];
    group.bench_function("fill_dispatch", |b| {
        b.iter(|| Stream::new(black_box(KEY), 0).fill(black_box(&mut out)))
    });
    for (name, path) in [
        ("fill_scalar", Path::Scalar),
        ("fill_avx2", Path::Avx2),
        ("fill_avx512", Path::Avx512),
    ] {
        if path.available() {
            group.bench_function(name, |b| {
                b.iter(|| Stream::with_path(black_box(KEY), 0, path).fill(black_box(&mut out)))
            });
        }
    }
    // As the simulator reads them: chunks of 256 into a buffer that stays in L1.
    let mut chunk = [0.0f64; 256];
    group.bench_function("fill_dispatch_256_chunks", |b| {
        b.iter(|| {
            let mut s = Stream::new(black_box(KEY), 0);
            for _ in 0..N / chunk.len() {
                s.fill(black_box(&mut chunk));
            }
        })
    });
    group.bench_function("next_dispatch", |b| {
        b.iter(|| {
            let mut s = Stream::new(black_box(KEY), 0);
            for z in out.iter_mut() {
                *z = s.next();
            }
            black_box(&mut out);
        })
    });
    group.bench_function("rand_distr_standard_normal_xoshiro256pp", |b| {
        b.iter(|| {
            let mut rng = Xoshiro256PlusPlus::seed_from_u64(black_box(KEY));
            for z in out.iter_mut() {
                *z = StandardNormal.sample(&mut rng);
            }
            black_box(&mut out);
        })
    });
    group.bench_function("rand_distr_standard_normal_xoshiro256pp_256_chunks", |b| {
        b.iter(|| {
            let mut rng = Xoshiro256PlusPlus::seed_from_u64(black_box(KEY));
            for _ in 0..N / chunk.len() {
                for z in chunk.iter_mut() {
                    *z = StandardNormal.sample(&mut rng);
                }
                black_box(&mut chunk);
            }
        })
    });
    group.finish();
}

criterion_group!(benches, normals_2_21);
criterion_main!(benches);
