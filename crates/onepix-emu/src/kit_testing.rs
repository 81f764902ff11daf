//! Test support shared by the kits: the noiseless bench, an engine run that retries, the
//! measurements' bits, and (for the network-DAQ kits) the same 32×32 acquisition through the
//! real drivers and through the simulated pair, compared within the DAQ's quantisation.

use onepix_acquire::{Engine, EngineOptions, ErrorPolicy, Plan, RunOutcome, RunState, RunStore};
use onepix_core::{Detector, Modulator};
use onepix_sim::{BenchConfig, Fidelity, OpticalBench, Scene};
use std::time::Duration;

/// The noiseless bench on the logo phantom at N×N.
pub(crate) fn noiseless_bench(n: usize) -> BenchConfig {
    let mut config = BenchConfig::new(
        Scene::phantom("logo", n).unwrap(),
        onepix_physics::DetectorSpec::builtin("det36a").unwrap(),
    );
    config.fidelity = Fidelity::Noiseless;
    config
}

/// `plan` through the engine on `modulator` + `detector`, an attempt retried up to 50 times (a
/// glitched display path needs retries), with no previews.
pub(crate) fn run_retrying(
    modulator: Box<dyn Modulator>,
    detector: Box<dyn Detector>,
    plan: &Plan,
    store: &RunStore,
) -> RunOutcome {
    let validated = plan
        .validate(&modulator.describe(), &detector.describe())
        .unwrap();
    let options = EngineOptions {
        policy: ErrorPolicy::Retry { max_attempts: 50 },
        timeout_margin: Duration::from_secs(2),
        preview_interval: None,
        ..EngineOptions::default()
    };
    Engine::start(store, validated, modulator, detector, options)
        .unwrap()
        .join()
        .unwrap()
}

/// The measurements' bits, for comparing two runs bit for bit.
pub(crate) fn measurement_bits(o: &RunOutcome) -> Vec<[u64; 2]> {
    o.measurements
        .iter()
        .map(|r| [r[0].to_bits(), r[1].to_bits()])
        .collect()
}

/// An N×N differential plan through `modulator` + `detector` (measuring volts through a TIA
/// of `gain_v_per_a` with an ADC step of `lsb_v`) equals the simulated bench's in amperes
/// within half a step, never reaching `clip_v`; quantisation must show somewhere.
pub(crate) fn assert_equals_the_bench_within_quantisation(
    n: usize,
    modulator: Box<dyn Modulator>,
    detector: Box<dyn Detector>,
    (gain_v_per_a, lsb_v, clip_v): (f64, f64, f64),
) {
    let dir = tempfile::tempdir().unwrap();
    let store = RunStore::open(dir.path()).unwrap();
    let plan = Plan::new(n);
    let run = |m: Box<dyn Modulator>, d: Box<dyn Detector>| {
        let v = plan.validate(&m.describe(), &d.describe()).unwrap();
        Engine::start(&store, v, m, d, EngineOptions::default())
            .unwrap()
            .join()
            .unwrap()
    };
    let via = run(modulator, detector);
    assert_eq!(via.state(), RunState::Completed, "{:?}", via.error);
    let (m, d) = OpticalBench::new(noiseless_bench(n)).unwrap().pair();
    let direct = run(Box::new(m), Box::new(d));
    assert_eq!(via.order, direct.order);
    assert_eq!(via.measurements.len(), n * n);
    let tolerance_a = 0.5 * lsb_v / gain_v_per_a * (1.0 + 1e-9);
    let mut worst = 0f64;
    for (a, b) in via.measurements.iter().zip(&direct.measurements) {
        for k in 0..2 {
            let err = (a[k] / gain_v_per_a - b[k]).abs();
            worst = worst.max(err);
            assert!(err <= tolerance_a, "{a:?} V vs {b:?} A");
            assert!(a[k] < clip_v, "clipped: {a:?}");
        }
    }
    assert!(worst > 0.0, "quantisation is modelled");
}
