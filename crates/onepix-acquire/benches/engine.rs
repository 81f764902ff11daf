//! Engine overhead per pattern, end to end (validate → batches → raw file → result files), with an
//! ideal zero-latency device pair and the store on tmpfs when available.

use criterion::{criterion_group, criterion_main, Criterion, Throughput};
use onepix_acquire::testkit::{ideal_pair, IdealScene};
use onepix_acquire::{Engine, EngineOptions, Plan, RunStore};
use onepix_core::{Detector, Modulator};
use std::path::Path;
use std::time::{Duration, Instant};

fn bench_engine(c: &mut Criterion) {
    let dir = if Path::new("/dev/shm").is_dir() {
        tempfile::tempdir_in("/dev/shm")
    } else {
        tempfile::tempdir()
    };
    let Ok(dir) = dir else {
        eprintln!("no temporary directory");
        return;
    };
    let Ok(store) = RunStore::open(dir.path()) else {
        eprintln!("cannot open the store");
        return;
    };
    let mut group = c.benchmark_group("engine");
    group
        .sample_size(20)
        .measurement_time(Duration::from_secs(5));
    for (n, memory) in [(64usize, 65_536usize), (256, 65_536), (256, 400)] {
        let scene = IdealScene::gradient(n);
        let plan = Plan {
            exposure_s: 1e-9,
            ..Plan::new(n)
        };
        group.throughput(Throughput::Elements(2 * (n * n) as u64));
        group.bench_function(format!("{n}x{n}_differential_memory_{memory}"), |b| {
            b.iter_custom(|iters| {
                let mut total = Duration::ZERO;
                for _ in 0..iters {
                    let (m, d) = ideal_pair(scene.clone(), memory);
                    let started = Instant::now();
                    let Ok(v) = plan.validate(&m.describe(), &d.describe()) else {
                        continue;
                    };
                    let ctrl = Engine::start(
                        &store,
                        v,
                        Box::new(m),
                        Box::new(d),
                        EngineOptions::default(),
                    );
                    let Ok(out) = ctrl.and_then(|c| c.join()) else {
                        continue;
                    };
                    total += started.elapsed();
                    assert!(out.error.is_none(), "{:?}", out.error);
                    let _ = store.delete(out.id().as_str());
                }
                total
            });
        });
    }
    group.finish();
}

criterion_group!(benches, bench_engine);
criterion_main!(benches);
