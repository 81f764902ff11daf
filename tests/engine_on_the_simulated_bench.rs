//! The engine driving the simulated bench opened from a configuration, end to end: the stored
//! run's image is the direct reconstruction of its stored measurements, and a batched run
//! (small pattern memory) measures the same values as a single-batch one.

use onepix_acquire::{files, Engine, EngineOptions, RunState, RunStore};
use onepix_core::reconstruct::{reconstruct, Capture};
use onepix_core::Ordering;
use onepix_rig::{open_devices, Config};
use std::path::Path;

fn acquire(config: &Config, data: &Path) -> (Vec<[f64; 2]>, Vec<f64>) {
    let store = RunStore::open(data).unwrap();
    let plan = config.plan.clone().unwrap();
    let devices = open_devices(config, plan.size, Path::new(".")).unwrap();
    let validated = plan
        .validate(&devices.modulator.describe(), &devices.detector.describe())
        .unwrap();
    let run = Engine::start(
        &store,
        validated,
        devices.modulator,
        devices.detector,
        EngineOptions::default(),
    )
    .unwrap();
    let outcome = run.join().unwrap();
    assert_eq!(outcome.state(), RunState::Completed, "{:?}", outcome.error);
    let dir = store.run_dir(outcome.id());
    let rows = files::read_npy_f64(&dir.join("measurements.npy")).unwrap();
    let rows: Vec<[f64; 2]> = rows.outer_iter().map(|r| [r[0], r[1]]).collect();
    let image = files::read_npy_f64(&dir.join("image.npy"))
        .unwrap()
        .iter()
        .copied()
        .collect();
    (rows, image)
}

#[test]
fn stored_image_is_the_reconstruction_of_stored_measurements_and_batching_is_invisible() {
    let text = "[plan]\nsize = 16\nordering = \"cake-cutting\"\n[bench]\nseed = 5\n";
    let one_batch = Config::from_toml_str(text, "t").unwrap();
    let mut batched = one_batch.clone();
    batched.bench.pattern_memory = Some(64);
    let (dir_a, dir_b) = (tempfile::tempdir().unwrap(), tempfile::tempdir().unwrap());
    let (rows, image) = acquire(&one_batch, dir_a.path());
    let (rows_batched, _) = acquire(&batched, dir_b.path());
    assert_eq!(rows.len(), 256);
    let order = Ordering::CakeCutting.indices(16).unwrap();
    assert_eq!(
        reconstruct(16, &order, &rows, Capture::Differential).unwrap(),
        image
    );
    assert_eq!(rows, rows_batched);
}

#[test]
fn a_plan_can_ask_for_tv_and_the_stored_image_is_the_tv_reconstruction() {
    let text = "[plan]\nsize = 32\nratio = 0.1\nreconstruction = \"tv\"\n[bench]\nseed = 2\n";
    let config = Config::from_toml_str(text, "t").unwrap();
    let dir = tempfile::tempdir().unwrap();
    let (rows, image) = acquire(&config, dir.path());
    let order = Ordering::Sequency.indices(32).unwrap();
    let zero_filled = reconstruct(32, &order, &rows, Capture::Differential).unwrap();
    let tv = onepix_cs::reconstruct(
        &onepix_cs::Method::Tv { lambda: None },
        32,
        &order,
        &rows,
        Capture::Differential,
        None,
        &onepix_cs::Budget::default(),
    )
    .unwrap()
    .image;
    assert_eq!(image, tv);
    assert_ne!(image, zero_filled);
    // The run record keeps the method, and re-reconstruction from raw samples uses it too.
    let store = RunStore::open(dir.path()).unwrap();
    let run = store.list().unwrap().pop().unwrap();
    assert_eq!(run.plan.reconstruction, "tv");
    let rebuilt = store.reconstruct_from_raw(run.id.as_str()).unwrap();
    assert_eq!(rebuilt.last().unwrap().image.as_ref().unwrap(), &tv);
}
