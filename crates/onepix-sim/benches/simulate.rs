//! Whole simulated acquisitions (simulate + reconstruct, through the device traits) per fidelity
//! level and size, against one f32 FWHT of 2^20 measured in the same run: the product goal is a
//! 1024² full differential `fast` acquisition in under 30× that transform.

use criterion::{criterion_group, criterion_main, BenchmarkId, Criterion};
use onepix_physics::DetectorSpec;
use onepix_sim::{simulate, BenchConfig, Fidelity, Scene, SimulationPlan};
use std::hint::black_box;
use std::time::Duration;

fn config(n: usize, fidelity: Fidelity) -> BenchConfig {
    let scene = Scene::phantom("logo", n).expect("built-in phantom");
    let mut c = BenchConfig::new(
        scene,
        DetectorSpec::builtin("det36a").expect("built-in detector"),
    );
    c.fidelity = fidelity;
    c
}

fn fwht_reference(c: &mut Criterion) {
    let mut data: Vec<f32> = (0..1 << 20).map(|i| (i % 7) as f32).collect();
    c.bench_function("fwht_f32_2^20", |b| {
        b.iter(|| onepix_fwht::fwht_parallel(black_box(&mut data), 2).expect("power of two"))
    });
}

/// Issue 3's target side by side: the 1024² full differential `fast` acquisition (simulate +
/// reconstruct + reference + SNRs) and one f32 FWHT of 2^20 on 2 threads, in one group of one
/// run so their ratio is meaningful on a shared machine (goal: < 30×).
fn issue3_target(c: &mut Criterion) {
    let mut group = c.benchmark_group("issue3");
    group.sample_size(20);
    group.measurement_time(Duration::from_secs(8));
    let mut data: Vec<f32> = (0..1 << 20).map(|i| (i % 7) as f32).collect();
    group.bench_function("fwht_f32_2^20", |b| {
        b.iter(|| onepix_fwht::fwht_parallel(black_box(&mut data), 2).expect("power of two"))
    });
    let cfg = config(1024, Fidelity::Fast);
    let plan = SimulationPlan::full(1024);
    group.bench_function("fast_1024_full_differential", |b| {
        b.iter(|| simulate(&cfg, &plan).expect("simulation"))
    });
    group.finish();
}

fn levels(c: &mut Criterion) {
    let mut group = c.benchmark_group("simulate_full_differential");
    group.sample_size(10);
    for fidelity in [Fidelity::Noiseless, Fidelity::Fast, Fidelity::Photon] {
        for n in [64usize, 256, 1024, 2048] {
            group.measurement_time(Duration::from_secs(if n >= 1024 { 8 } else { 3 }));
            let cfg = config(n, fidelity);
            let plan = SimulationPlan::full(n);
            group.bench_with_input(BenchmarkId::new(fidelity.name(), n), &n, |b, _| {
                b.iter(|| simulate(&cfg, &plan).expect("simulation"))
            });
        }
    }
    group.finish();
}

fn paper_vs_fast(c: &mut Criterion) {
    let mut group = c.benchmark_group("paper_vs_fast");
    group.sample_size(10);
    group.measurement_time(Duration::from_secs(5));
    for n in [32usize, 64] {
        for fidelity in [Fidelity::Paper, Fidelity::Fast] {
            let cfg = config(n, fidelity);
            let plan = SimulationPlan::full(n);
            group.bench_with_input(BenchmarkId::new(fidelity.name(), n), &n, |b, _| {
                b.iter(|| simulate(&cfg, &plan).expect("simulation"))
            });
        }
    }
    group.finish();
}

/// The CLI's default order and the compressive studies' subsampled plans: 1024² `fast`, sequency
/// order, full and at ratios 0.5 and 0.1.
fn sequency_plans(c: &mut Criterion) {
    let mut group = c.benchmark_group("sequency_1024");
    group.sample_size(20);
    group.measurement_time(Duration::from_secs(6));
    let cfg = config(1024, Fidelity::Fast);
    for ratio in [1.0, 0.5, 0.1] {
        let plan = SimulationPlan {
            ordering: onepix_core::ordering::Ordering::Sequency,
            ratio,
            ..SimulationPlan::full(1024)
        };
        group.bench_with_input(BenchmarkId::new("ratio", ratio), &ratio, |b, _| {
            b.iter(|| simulate(&cfg, &plan).expect("simulation"))
        });
    }
    group.finish();
}

criterion_group!(
    benches,
    issue3_target,
    fwht_reference,
    levels,
    paper_vs_fast,
    sequency_plans
);
criterion_main!(benches);
