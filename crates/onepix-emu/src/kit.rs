//! The emulated kit: the real DLPC900 driver and the real serial DAQ driver, each talking to an
//! emulated device, both lit by one simulated optical bench — the whole hardware-in-the-loop
//! path minus the photons.
//!
//! Wiring, as on the bench: the emulated DLPC900 decodes the uploaded ERLE images and shows the
//! patterns to the simulated DMD; every shown pattern pulses TRIG_OUT_2 into the emulated DAQ
//! (a pseudo-terminal the serial driver opens by path), which samples the simulated photodiode
//! through a transimpedance amplifier once per trigger.

use crate::daq::{trigger_line, EmulatedDaq, EmulatedDaqConfig, TriggerLight, TriggerLine};
use crate::dlpc900::{EmulatedDlpc900, OpticsView};
use crate::link::{LinkModel, LinkedTransport};
use onepix_core::{
    Detector, DeviceError, DeviceErrorKind, Modulator, ModulatorInfo, PatternBatch, Placement,
    Sample, SequenceTiming,
};
use onepix_daq::{DaqDetector, SerialTransport};
use onepix_hw::dlpc900::{default_placement, Dlpc900, Dlpc900Config, DmdModel};
use onepix_sim::{BenchConfig, OpticalBench, SimulatedDetector, SimulatedModulator};
use std::collections::VecDeque;
use std::sync::{Arc, Mutex};
use std::time::Duration;

/// How the emulated kit is built.
#[derive(Debug, Clone)]
pub struct KitOptions {
    /// The DLPC900 driver's settings; its `dmd` is the DMD behind the emulated controller.
    pub driver: Dlpc900Config,
    /// The USB link between driver and emulated controller ([`LinkModel::NONE`]: free).
    pub link: LinkModel,
    /// The emulated DAQ: ADC, ranges, injected faults. The default here is a 24-bit ±10 V
    /// converter, so quantisation stays far below the photodiode's noise.
    pub daq: EmulatedDaqConfig,
    /// Transimpedance gain between photodiode and ADC, V/A.
    pub tia_gain_v_per_a: f64,
}

impl Default for KitOptions {
    fn default() -> Self {
        Self {
            driver: Dlpc900Config::default(),
            link: LinkModel::NONE,
            daq: EmulatedDaqConfig {
                adc_bits: 24,
                ..EmulatedDaqConfig::default()
            },
            tia_gain_v_per_a: 1e6,
        }
    }
}

/// The kit could not be assembled.
#[derive(Debug, thiserror::Error)]
pub enum KitError {
    /// The simulated bench rejected its configuration.
    #[error("simulated bench: {0}")]
    Bench(#[from] onepix_sim::SimError),
    /// The pattern does not fit the DMD.
    #[error("a {size}×{size} pattern does not fit the {dmd:?} mirror array")]
    Placement {
        /// Pattern side.
        size: usize,
        /// The DMD.
        dmd: DmdModel,
    },
    /// The DLPC900 driver failed to open the emulated controller.
    #[error("DLPC900 driver: {0}")]
    Modulator(String),
    /// The emulated DAQ could not be started.
    #[error("emulated DAQ: {0}")]
    Daq(String),
    /// The serial driver could not open the emulated DAQ.
    #[error("DAQ driver: {0}")]
    Detector(#[from] DeviceError),
}

/// The real DLPC900 driver on the emulated controller behind a modelled link.
pub type KitModulator = Dlpc900<LinkedTransport<EmulatedDlpc900>>;

/// The real drivers on emulated devices, and handles to the devices for fault injection.
pub struct EmulatedKit {
    /// The DLPC900 driver (a real `Modulator`) over the emulated controller.
    pub modulator: KitModulator,
    /// The serial DAQ driver (a real `Detector`) over the emulated DAQ's pseudo-terminal.
    pub detector: DaqDetector<SerialTransport>,
    /// The emulated controller (inject faults, inspect what it showed).
    pub dmd: EmulatedDlpc900,
    /// The emulated DAQ (stall, disconnect, counters).
    pub daq: EmulatedDaq,
}

/// Where the DMD's trigger output and the photodiode meet: which simulated sample a DAQ trigger
/// reads.
#[derive(Debug, Default)]
struct Wiring {
    /// Patterns shown by the simulated DMD since the kit was built.
    shown: u64,
    /// Index (in `shown` terms) of the first pattern of the current run: DAQ trigger `seq` after
    /// an arm is pattern `run_start + seq`, because the engine arms the DAQ before each start.
    run_start: u64,
}

/// The simulated DMD as the emulated controller's optics, pulsing the trigger line once per
/// pattern it shows.
struct TriggeringDmd {
    inner: SimulatedModulator,
    line: TriggerLine,
    wiring: Arc<Mutex<Wiring>>,
    loaded: u64,
}

impl Modulator for TriggeringDmd {
    fn describe(&self) -> ModulatorInfo {
        self.inner.describe()
    }

    fn load(&mut self, batch: &PatternBatch) -> Result<(), DeviceError> {
        self.inner.load(batch)?;
        self.loaded = batch.patterns.len() as u64;
        Ok(())
    }

    fn start(&mut self, timing: &SequenceTiming) -> Result<(), DeviceError> {
        self.inner.start(timing)?;
        {
            let mut wiring = self.wiring.lock().unwrap_or_else(|p| p.into_inner());
            wiring.run_start = wiring.shown;
            wiring.shown += self.loaded;
        }
        // The DAQ's clock sees one edge per pattern period, as the DMD shows them.
        let period_ns = ((timing.exposure_s + timing.dark_time_s) * 1e9).round() as u64;
        if !self.line.pulses_every(self.loaded, period_ns) {
            return Err(DeviceError::new(
                DeviceErrorKind::Disconnected,
                "emulated kit",
                "start",
                "the DAQ's trigger input is gone",
            ));
        }
        Ok(())
    }

    fn stop(&mut self) -> Result<(), DeviceError> {
        self.inner.stop()
    }
}

/// The simulated photodiode behind a transimpedance amplifier, read once per DAQ trigger.
struct PhotodiodeLight {
    detector: SimulatedDetector,
    wiring: Arc<Mutex<Wiring>>,
    gain_v_per_a: f64,
    /// Samples read from the simulated detector and not yet used, from `next` on.
    pending: VecDeque<Sample>,
    next: u64,
    scratch: Vec<Sample>,
}

impl PhotodiodeLight {
    fn sample_a(&mut self, pattern: u64) -> f64 {
        // A dropped trigger skips its pattern's sample: discard it, never shift later ones.
        while self.next < pattern {
            if self.take().is_none() {
                return f64::NAN;
            }
        }
        self.take().map_or(f64::NAN, |s| s.value)
    }

    /// The simulated sample of pattern `next` (then `next` moves on), reading more if none is
    /// pending. Refilling and taking are one step: a refill that only queued the sample would
    /// leave it in front of the next pattern's.
    fn take(&mut self) -> Option<Sample> {
        if self.pending.is_empty() && !self.refill() {
            return None;
        }
        let sample = self.pending.pop_front()?;
        self.next += 1;
        Some(sample)
    }

    fn refill(&mut self) -> bool {
        self.scratch.clear();
        match self
            .detector
            .read(&mut self.scratch, 4096, Duration::from_secs(5))
        {
            Ok(n) if n > 0 => {
                self.pending.extend(self.scratch.drain(..));
                true
            }
            _ => false,
        }
    }
}

impl TriggerLight for PhotodiodeLight {
    fn sample_volts(&mut self, trigger: u64) -> f64 {
        let start = self
            .wiring
            .lock()
            .unwrap_or_else(|p| p.into_inner())
            .run_start;
        self.sample_a(start + trigger) * self.gain_v_per_a
    }
}

impl EmulatedKit {
    /// Build the kit on `bench` (its scene size is the pattern size).
    pub fn open(bench: BenchConfig, options: KitOptions) -> Result<EmulatedKit, KitError> {
        let wired = wire_bench(bench, options.driver.dmd, options.tia_gain_v_per_a)?;
        let daq = EmulatedDaq::spawn(options.daq.clone(), wired.light, wired.triggers)
            .map_err(|e| KitError::Daq(e.to_string()))?;
        let (dmd, modulator) =
            open_modulator(wired.view, wired.optics, options.driver, options.link)?;
        let transport =
            SerialTransport::open(daq.path()).map_err(|e| KitError::Daq(e.to_string()))?;
        let detector = DaqDetector::open(transport)?;
        Ok(EmulatedKit {
            modulator,
            detector,
            dmd,
            daq,
        })
    }
}

/// The emulated DLPC900 driving `driver.dmd` with `optics` behind it, and the real driver on
/// it through a `link`.
pub(crate) fn open_modulator(
    view: OpticsView,
    optics: Box<dyn Modulator>,
    driver: Dlpc900Config,
    link: LinkModel,
) -> Result<(EmulatedDlpc900, KitModulator), KitError> {
    let dmd = EmulatedDlpc900::dlpc900(driver.dmd).with_optics(view, optics);
    let modulator = Dlpc900::new(LinkedTransport::new(dmd.clone(), link), driver)
        .map_err(|e| KitError::Modulator(e.to_string()))?;
    Ok((dmd, modulator))
}

/// The bench wired as [`EmulatedKit::open`] wires it, for kits built around other emulated
/// DAQs ([`crate::kit_labjack`]): the pattern side of the bench — the mirror view and the
/// simulated DMD pulsing a trigger line once per shown pattern — and the light side — the
/// photodiode behind the transimpedance amplifier, read once per trigger — with the trigger
/// receiver the DAQ listens on.
pub(crate) struct WiredBench {
    /// The mirrors the patterns land on.
    pub(crate) view: OpticsView,
    /// The simulated DMD behind the emulated controller.
    pub(crate) optics: Box<dyn Modulator>,
    /// The photodiode as a DAQ input, in volts.
    pub(crate) light: Box<dyn TriggerLight>,
    /// The DMD's trigger output as the DAQ sees it.
    pub(crate) triggers: std::sync::mpsc::Receiver<crate::daq::Pulses>,
}

/// Wire `bench` for `dmd` with a `tia_gain_v_per_a` transimpedance amplifier.
pub(crate) fn wire_bench(
    bench: BenchConfig,
    dmd: DmdModel,
    tia_gain_v_per_a: f64,
) -> Result<WiredBench, KitError> {
    let size = bench.scene.size();
    let placement = u32::try_from(size)
        .ok()
        .and_then(|n| default_placement(n, dmd))
        .ok_or(KitError::Placement { size, dmd })?;
    wire_bench_at(bench, placement, tia_gain_v_per_a)
}

/// Wire `bench` with the optics looking at `placement` (the engine's placement of the bench's
/// N×N scene on the modulator).
pub(crate) fn wire_bench_at(
    bench: BenchConfig,
    placement: Placement,
    tia_gain_v_per_a: f64,
) -> Result<WiredBench, KitError> {
    let size = bench.scene.size();
    let bench = OpticalBench::new(bench)?;
    let (sim_dmd, mut sim_detector) = bench.pair();
    // The photodiode sees every pattern the DMD ever shows: arm it once, for good.
    sim_detector.arm(u64::MAX)?;
    let (line, triggers) = trigger_line();
    let wiring = Arc::new(Mutex::new(Wiring::default()));
    let light = PhotodiodeLight {
        detector: sim_detector,
        wiring: Arc::clone(&wiring),
        gain_v_per_a: tia_gain_v_per_a,
        pending: VecDeque::new(),
        next: 0,
        scratch: Vec::new(),
    };
    let optics = TriggeringDmd {
        inner: sim_dmd,
        line,
        wiring,
        loaded: 0,
    };
    Ok(WiredBench {
        view: OpticsView { size, placement },
        optics: Box::new(optics),
        light: Box::new(light),
        triggers,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::daq::DaqFaults;
    use onepix_acquire::{
        Engine, EngineOptions, ErrorPolicy, Plan, RunOutcome, RunState, RunStore,
    };
    use onepix_physics::DetectorSpec;
    use onepix_sim::{Fidelity, Scene};

    fn noiseless_bench(size: usize) -> BenchConfig {
        let mut config = BenchConfig::new(
            Scene::phantom("logo", size).unwrap(),
            DetectorSpec::builtin("det36a").unwrap(),
        );
        config.fidelity = Fidelity::Noiseless;
        config
    }

    fn run(kit: EmulatedKit, plan: &Plan, store: &RunStore) -> RunOutcome {
        run_counted(kit, plan, store).0
    }

    /// Run, and the emulated DAQ's counters at the end.
    fn run_counted(
        kit: EmulatedKit,
        plan: &Plan,
        store: &RunStore,
    ) -> (RunOutcome, crate::daq::EmulatorStats) {
        let validated = plan
            .validate(&kit.modulator.describe(), &kit.detector.describe())
            .unwrap();
        let options = EngineOptions {
            policy: ErrorPolicy::Retry { max_attempts: 50 },
            timeout_margin: Duration::from_secs(2),
            preview_interval: None,
            ..EngineOptions::default()
        };
        let EmulatedKit {
            modulator,
            detector,
            dmd: _dmd,
            daq,
        } = kit;
        let outcome = Engine::start(
            store,
            validated,
            Box::new(modulator),
            Box::new(detector),
            options,
        )
        .unwrap()
        .join()
        .unwrap();
        (outcome, daq.stats())
    }

    /// The reproduction: 4×4, 30 repeats, 1 % dropped triggers, fault seed 2. Before the
    /// fix a drop that found the sample queue empty shifted every later sample by one pattern.
    #[test]
    fn dropped_triggers_never_shift_later_samples() {
        let mut plan = Plan::new(4);
        plan.frames = 30;
        let dir = tempfile::tempdir().unwrap();
        let store = RunStore::open(dir.path()).unwrap();
        let clean = run(
            EmulatedKit::open(noiseless_bench(4), KitOptions::default()).unwrap(),
            &plan,
            &store,
        );
        assert_eq!(clean.state(), RunState::Completed, "{:?}", clean.error);
        let mut options = KitOptions::default();
        options.daq.faults = DaqFaults {
            drop_trigger_rate: 0.01,
            seed: 2,
            ..DaqFaults::default()
        };
        let faulty = run(
            EmulatedKit::open(noiseless_bench(4), options).unwrap(),
            &plan,
            &store,
        );
        assert_eq!(faulty.state(), RunState::Completed, "{:?}", faulty.error);
        assert!(faulty.record.counts.samples_dropped > 0);
        let bits = |o: &RunOutcome| -> Vec<[u64; 2]> {
            o.measurements
                .iter()
                .map(|r| [r[0].to_bits(), r[1].to_bits()])
                .collect()
        };
        assert_eq!(clean.measurements.len(), 16);
        assert_eq!(bits(&faulty), bits(&clean));
        // Every frame, not only the last one.
        for frame in 0..30 {
            let name = format!("frames/measurements-{frame:06}.npy");
            let a = std::fs::read(store.run_dir(clean.id()).join(&name)).unwrap();
            let b = std::fs::read(store.run_dir(faulty.id()).join(&name)).unwrap();
            assert!(a == b, "{name} differs");
        }
    }

    /// Issue 17: run.json's `upload_bytes` are the bytes the emulated controller received for
    /// pattern data and the LUT; on a modelled USB full-speed link `upload_s` is at least those
    /// reports' link time, and `display_s` is patterns × exposure.
    #[test]
    fn run_json_records_the_upload_the_controller_received() {
        let plan = Plan::new(8);
        let dir = tempfile::tempdir().unwrap();
        let store = RunStore::open(dir.path()).unwrap();
        let options = KitOptions {
            link: LinkModel::USB_FS_HID,
            ..KitOptions::default()
        };
        let kit = EmulatedKit::open(noiseless_bench(8), options).unwrap();
        let dmd = kit.dmd.clone();
        let out = run(kit, &plan, &store);
        assert_eq!(out.state(), RunState::Completed, "{:?}", out.error);
        // Read back from run.json, not from memory.
        let stored = store.get(out.id().as_str()).unwrap().results;
        let received = dmd
            .lock()
            .received_bytes(&[0x1A34, 0x1A31, 0x1A2A, 0x1A2B, 0x1A2C, 0x1A2D]);
        assert!(received > 0);
        assert_eq!(stored.upload_bytes, Some(received));
        let patterns = 2 * 8 * 8;
        let display_s = stored.display_s.unwrap();
        assert!(
            (display_s - patterns as f64 * plan.exposure_s).abs() < 1e-12,
            "{display_s}"
        );
        // One 1 ms frame per 64-byte report at least.
        let upload_s = stored.upload_s.unwrap();
        assert!(upload_s >= received as f64 / 64.0 * 1e-3, "{upload_s}");
    }

    /// Glitch edges between patterns shift the DAQ's sequence numbers by one; the trigger times
    /// give them away and only the rejected pairs are shown again.
    #[test]
    fn glitch_edges_are_caught_by_their_times_and_never_accepted() {
        let plan = Plan::new(8);
        let dir = tempfile::tempdir().unwrap();
        let store = RunStore::open(dir.path()).unwrap();
        let clean = run(
            EmulatedKit::open(noiseless_bench(8), KitOptions::default()).unwrap(),
            &plan,
            &store,
        );
        assert_eq!(clean.state(), RunState::Completed, "{:?}", clean.error);
        let mut options = KitOptions::default();
        options.daq.faults = DaqFaults {
            extra_trigger_rate: 0.01,
            drop_trigger_rate: 0.01,
            seed: 5,
            ..DaqFaults::default()
        };
        let kit = EmulatedKit::open(noiseless_bench(8), options).unwrap();
        let (faulty, daq_stats) = run_counted(kit, &plan, &store);
        assert_eq!(faulty.state(), RunState::Completed, "{:?}", faulty.error);
        let c = &faulty.record.counts;
        assert!(daq_stats.glitches_injected > 0, "{daq_stats:?}");
        assert!(c.edges_rejected > 0, "{c:?}");
        assert!(c.patterns_reshown > 0, "{c:?}");
        assert_eq!(
            faulty
                .measurements
                .iter()
                .map(|r| r.map(f64::to_bits))
                .collect::<Vec<_>>(),
            clean
                .measurements
                .iter()
                .map(|r| r.map(f64::to_bits))
                .collect::<Vec<_>>()
        );
    }
}
