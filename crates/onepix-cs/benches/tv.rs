//! `tv` per-iteration time against one FWHT of the same size, at 128² and 512², 10% and 25%.
//!
//! Each `tv` sample runs exactly `ITERATIONS` outer iterations (tolerance 0), so time per
//! iteration = sample time / ITERATIONS (plus one zero-fill and residual, ~3 transforms per
//! call); the operator's share is two transforms per iteration. Both TV solvers are measured.

use criterion::{criterion_group, criterion_main, BenchmarkId, Criterion};
use onepix_core::ordering::{pattern_count, Ordering};
use onepix_core::reconstruct::Capture;
use onepix_cs::{reconstruct, Budget, Method, TvSolver};
use std::hint::black_box;

const ITERATIONS: usize = 20;

fn rows_of(scene: &[f64], order: &[u32]) -> Vec<[f64; 2]> {
    let mut c = scene.to_vec();
    onepix_fwht::fwht(&mut c).expect("power of two");
    let total = c[0];
    order
        .iter()
        .map(|&k| {
            let ck = c[k as usize];
            [(total + ck) / 2.0, (total - ck) / 2.0]
        })
        .collect()
}

fn bench(c: &mut Criterion) {
    let mut group = c.benchmark_group("tv");
    group.sample_size(10);
    for n in [128usize, 512] {
        // Piecewise-constant: a bright rectangle and a disc on a dim background.
        let scene: Vec<f64> = (0..n * n)
            .map(|p| {
                let (i, j) = ((p / n) as f64 / n as f64, (p % n) as f64 / n as f64);
                if (0.2..0.5).contains(&i) && (0.1..0.6).contains(&j) {
                    0.8
                } else if (i - 0.7).powi(2) + (j - 0.6).powi(2) < 0.03 {
                    1.0
                } else {
                    0.1
                }
            })
            .collect();
        let order = Ordering::Sequency.indices(n).expect("order");
        let rows = rows_of(&scene, &order);
        let mut data = scene.clone();
        group.bench_with_input(BenchmarkId::new("fwht_f64", n), &n, |b, _| {
            b.iter(|| onepix_fwht::fwht(black_box(&mut data)).expect("power of two"))
        });
        for ratio in [0.1, 0.25] {
            let m = pattern_count(n, ratio).expect("ratio");
            for (solver, label) in [(TvSolver::Fista, "fista"), (TvSolver::ChambollePock, "cp")] {
                let budget = Budget {
                    max_iterations: ITERATIONS,
                    tolerance: 0.0,
                    tv_solver: solver,
                    ..Budget::default()
                };
                let id = format!("{label}/{n}/{}pct/{ITERATIONS}it", (ratio * 100.0) as u32);
                group.bench_function(BenchmarkId::new("tv", id), |b| {
                    b.iter(|| {
                        reconstruct(
                            &Method::Tv { lambda: Some(0.05) },
                            n,
                            &order,
                            black_box(&rows[..m]),
                            Capture::Differential,
                            None,
                            &budget,
                        )
                        .expect("reconstruct")
                    })
                });
            }
        }
    }
    group.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
