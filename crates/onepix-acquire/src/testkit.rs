//! Test doubles of the hardware traits: an ideal zero-latency device pair and fault injectors.
//!
//! The ideal pair measures the exact noiseless light `Σ mask·scene` of each pattern (from one
//! FWHT of the scene, so a 256×256 plan is cheap) and delivers it the moment the modulator starts:
//! the engine's benchmarks and tests use it to measure the engine alone. The wrappers inject the
//! faults a real rig shows — dropped, doubled, reordered or stray samples, a detector that hangs,
//! stalls or errors, a modulator that errors — and [`DiskBudget`] makes the run store's disk fill.

use crate::files::WriteFaults;
use onepix_core::{
    BitMask, Detector, DetectorInfo, DeviceError, DeviceErrorKind, Modulator, ModulatorInfo,
    Pattern, PatternBatch, Polarity, Sample, SampleUnit, SequenceTiming, TriggerMode,
};
use std::collections::VecDeque;
use std::io;
use std::path::Path;
use std::sync::atomic::{AtomicI64, Ordering};
use std::sync::{Arc, Condvar, Mutex};
use std::time::Duration;

/// An N×N scene with its Walsh–Hadamard coefficients, for exact noiseless measurements.
#[derive(Debug, Clone, PartialEq)]
pub struct IdealScene {
    n: usize,
    values: Vec<f64>,
    total: f64,
    coefficients: Vec<f64>,
}

impl IdealScene {
    /// A scene of `n`×`n` row-major `values`.
    ///
    /// # Panics
    /// Panics if `n` is not a power of two or `values.len() != n²` (programmer error in a test).
    pub fn new(n: usize, values: Vec<f64>) -> Self {
        assert!(
            n.is_power_of_two() && values.len() == n * n,
            "scene must be n×n with n a power of two"
        );
        let mut coefficients = values.clone();
        // Natural order: coefficient k = Σ_p H_k(p)·O(p), so H±_k·O = (ΣO ± c_k)/2.
        if let Err(e) = onepix_fwht::fwht(&mut coefficients) {
            panic!("scene transform: {e}");
        }
        let total = values.iter().sum();
        Self {
            n,
            values,
            total,
            coefficients,
        }
    }

    /// A deterministic integer-valued test scene (exact in f64 through every sum).
    pub fn gradient(n: usize) -> Self {
        Self::new(
            n,
            (0..n * n)
                .map(|p| ((p * 7 + p / n * 3) % 17) as f64 + 1.0)
                .collect(),
        )
    }

    /// Side N.
    pub fn size(&self) -> usize {
        self.n
    }

    /// The scene values.
    pub fn values(&self) -> &[f64] {
        &self.values
    }

    /// The light a pattern passes: `Σ mask·scene`.
    pub fn measure(&self, pattern: &Pattern) -> f64 {
        match pattern {
            Pattern::Walsh { index, polarity } => {
                let c = self.coefficients[*index as usize];
                match polarity {
                    Polarity::Positive => (self.total + c) / 2.0,
                    Polarity::Negative => (self.total - c) / 2.0,
                }
            }
            Pattern::Mask(m) => m.dot(&self.values),
        }
    }

    /// The same measurement by an explicit mask dot product (slow; for cross-checks).
    pub fn measure_by_mask(&self, index: u32, polarity: Polarity) -> f64 {
        BitMask::walsh(self.n, index as usize, polarity).dot(&self.values)
    }
}

#[derive(Debug, Default)]
struct Wire {
    pending: VecDeque<f64>,
}

#[derive(Debug)]
struct Link {
    wire: Mutex<Wire>,
    cv: Condvar,
}

/// An ideal modulator: shows a batch instantly, one trigger per pattern to its [`IdealDetector`].
#[derive(Debug)]
pub struct IdealModulator {
    info: ModulatorInfo,
    scene: Arc<IdealScene>,
    link: Arc<Link>,
    loaded: Vec<f64>,
    has_batch: bool,
}

/// An ideal detector: samples exactly what its [`IdealModulator`] showed, with no latency.
#[derive(Debug)]
pub struct IdealDetector {
    info: DetectorInfo,
    link: Arc<Link>,
    outstanding: u64,
    next_sequence: u64,
    armed: bool,
}

/// A connected ideal pair for `scene` with room for `pattern_memory` patterns per upload.
pub fn ideal_pair(scene: IdealScene, pattern_memory: usize) -> (IdealModulator, IdealDetector) {
    let link = Arc::new(Link {
        wire: Mutex::new(Wire::default()),
        cv: Condvar::new(),
    });
    let modulator = IdealModulator {
        info: ModulatorInfo {
            model: "ideal modulator".into(),
            columns: 2048,
            rows: 2048,
            max_pattern_rate_hz: 1e12,
            min_exposure_s: 1e-12,
            pattern_memory,
            trigger_modes: vec![TriggerMode::Internal, TriggerMode::External],
        },
        scene: Arc::new(scene),
        link: Arc::clone(&link),
        loaded: Vec::new(),
        has_batch: false,
    };
    let detector = IdealDetector {
        info: DetectorInfo {
            model: "ideal detector".into(),
            max_sample_rate_hz: 1e12,
            adc_bits: 0,
            range_min: f64::MIN,
            range_max: f64::MAX,
            unit: SampleUnit::Ampere,
        },
        link,
        outstanding: 0,
        next_sequence: 0,
        armed: false,
    };
    (modulator, detector)
}

fn wire(link: &Link) -> std::sync::MutexGuard<'_, Wire> {
    link.wire.lock().unwrap_or_else(|e| e.into_inner())
}

fn invalid(device: &str, op: &str, detail: impl Into<String>) -> DeviceError {
    DeviceError::new(DeviceErrorKind::InvalidConfiguration, device, op, detail)
}

impl Modulator for IdealModulator {
    fn describe(&self) -> ModulatorInfo {
        self.info.clone()
    }

    fn load(&mut self, batch: &PatternBatch) -> Result<(), DeviceError> {
        self.has_batch = false;
        if batch.patterns.is_empty() || batch.patterns.len() > self.info.pattern_memory {
            return Err(invalid(
                "ideal modulator",
                "load",
                format!(
                    "{} patterns: allowed 1..={}",
                    batch.patterns.len(),
                    self.info.pattern_memory
                ),
            ));
        }
        if batch.size != self.scene.size() {
            return Err(invalid(
                "ideal modulator",
                "load",
                format!(
                    "batch size {} ≠ scene size {}",
                    batch.size,
                    self.scene.size()
                ),
            ));
        }
        self.loaded.clear();
        for p in &batch.patterns {
            p.check(batch.size)
                .map_err(|e| invalid("ideal modulator", "load", e))?;
            self.loaded.push(self.scene.measure(p));
        }
        self.has_batch = true;
        Ok(())
    }

    fn start(&mut self, timing: &SequenceTiming) -> Result<(), DeviceError> {
        if !self.has_batch {
            return Err(invalid("ideal modulator", "start", "nothing loaded"));
        }
        let bad = |v: f64, min: f64| v.is_nan() || v < min;
        if bad(timing.exposure_s, self.info.min_exposure_s) || bad(timing.dark_time_s, 0.0) {
            return Err(invalid(
                "ideal modulator",
                "start",
                "exposure below minimum or negative dark time",
            ));
        }
        wire(&self.link).pending.extend(self.loaded.iter().copied());
        self.link.cv.notify_all();
        Ok(())
    }

    fn stop(&mut self) -> Result<(), DeviceError> {
        Ok(())
    }
}

impl Detector for IdealDetector {
    fn describe(&self) -> DetectorInfo {
        self.info.clone()
    }

    fn arm(&mut self, triggers: u64) -> Result<(), DeviceError> {
        if self.armed {
            return Err(invalid("ideal detector", "arm", "already armed"));
        }
        if triggers == 0 {
            return Err(invalid(
                "ideal detector",
                "arm",
                "zero triggers: allowed ≥ 1",
            ));
        }
        wire(&self.link).pending.clear();
        self.armed = true;
        self.outstanding = triggers;
        self.next_sequence = 0;
        Ok(())
    }

    fn read(
        &mut self,
        out: &mut Vec<Sample>,
        max: usize,
        timeout: Duration,
    ) -> Result<usize, DeviceError> {
        if !self.armed {
            return Err(invalid("ideal detector", "read", "not armed"));
        }
        if self.outstanding == 0 {
            self.armed = false;
            return Ok(0);
        }
        let mut w = wire(&self.link);
        if w.pending.is_empty() {
            w = match self.link.cv.wait_timeout(w, timeout) {
                Ok((g, _)) => g,
                Err(e) => e.into_inner().0,
            };
        }
        let k = (max as u64)
            .min(self.outstanding)
            .min(w.pending.len() as u64) as usize;
        if k == 0 {
            return Err(DeviceError::new(
                DeviceErrorKind::Timeout,
                "ideal detector",
                "read",
                "no trigger within the timeout",
            ));
        }
        out.reserve(k);
        for value in w.pending.drain(..k) {
            out.push(Sample {
                sequence: self.next_sequence,
                value,
            });
            self.next_sequence += 1;
        }
        self.outstanding -= k as u64;
        Ok(k)
    }

    fn disarm(&mut self) -> Result<(), DeviceError> {
        self.armed = false;
        self.outstanding = 0;
        wire(&self.link).pending.clear();
        Ok(())
    }
}

/// A detector fault, applied to the samples of one arm (batch attempt) or of every arm.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum DetectorFault {
    /// Never deliver the sample with this sequence number (a missed trigger).
    Drop {
        /// Sequence number.
        sequence: u64,
    },
    /// Deliver this sample twice.
    Double {
        /// Sequence number.
        sequence: u64,
    },
    /// Deliver this sample after the next one.
    Swap {
        /// Sequence number.
        sequence: u64,
    },
    /// Deliver an extra sample with a sequence number far beyond the batch.
    Stray,
    /// From this sequence number on deliver nothing: every read waits its timeout and fails with
    /// `Timeout` (a detector that stopped answering but honours its timeouts).
    Hang {
        /// First sequence number not delivered.
        after: u64,
    },
    /// From this sequence number on report `Ok(0)` ("all delivered") although triggers are missing.
    Stall {
        /// First sequence number not delivered.
        after: u64,
    },
    /// At this sequence number fail the read with an error of `kind`.
    Fail {
        /// First sequence number not delivered.
        after: u64,
        /// Kind of the error.
        kind: DeviceErrorKind,
    },
}

/// Wraps a detector and injects [`DetectorFault`]s.
pub struct FaultyDetector {
    inner: Box<dyn Detector>,
    faults: Vec<(Option<u64>, DetectorFault)>,
    arms: u64,
    active: Vec<DetectorFault>,
    queue: VecDeque<Sample>,
    held: Option<Sample>,
    buffer: Vec<Sample>,
    halted: Option<DetectorFault>,
    inner_done: bool,
}

impl FaultyDetector {
    /// Wrap `inner` with no faults yet.
    pub fn new(inner: Box<dyn Detector>) -> Self {
        Self {
            inner,
            faults: Vec::new(),
            arms: 0,
            active: Vec::new(),
            queue: VecDeque::new(),
            held: None,
            buffer: Vec::new(),
            halted: None,
            inner_done: false,
        }
    }

    /// Inject `fault` during the `arm`-th arm (1-based: the first batch attempt is arm 1).
    pub fn on_arm(mut self, arm: u64, fault: DetectorFault) -> Self {
        self.faults.push((Some(arm), fault));
        self
    }

    /// Inject `fault` during every arm.
    pub fn always(mut self, fault: DetectorFault) -> Self {
        self.faults.push((None, fault));
        self
    }

    /// How many times the detector was armed.
    pub fn arms(&self) -> u64 {
        self.arms
    }

    fn halt_point(&self) -> Option<(u64, DetectorFault)> {
        self.active.iter().find_map(|f| match *f {
            DetectorFault::Hang { after }
            | DetectorFault::Stall { after }
            | DetectorFault::Fail { after, .. } => Some((after, *f)),
            _ => None,
        })
    }

    fn transform(&mut self, s: Sample) {
        if self.halted.is_some() {
            return;
        }
        if let Some((after, fault)) = self.halt_point() {
            if s.sequence >= after {
                self.halted = Some(fault);
                return;
            }
        }
        let mut copies = 1;
        for f in &self.active {
            match *f {
                DetectorFault::Drop { sequence } if sequence == s.sequence => copies = 0,
                DetectorFault::Double { sequence } if sequence == s.sequence => copies = 2,
                DetectorFault::Swap { sequence } if sequence == s.sequence => {
                    self.held = Some(s);
                    return;
                }
                DetectorFault::Stray if s.sequence == 0 => {
                    self.queue.push_back(Sample {
                        sequence: 1 << 40,
                        value: 0.0,
                    });
                }
                _ => {}
            }
        }
        for _ in 0..copies {
            self.queue.push_back(s);
        }
        if let Some(h) = self.held {
            if h.sequence + 1 == s.sequence {
                self.queue.push_back(h);
                self.held = None;
            }
        }
    }
}

impl Detector for FaultyDetector {
    fn describe(&self) -> DetectorInfo {
        self.inner.describe()
    }

    fn arm(&mut self, triggers: u64) -> Result<(), DeviceError> {
        self.inner.arm(triggers)?;
        self.arms += 1;
        let arm = self.arms;
        self.active = self
            .faults
            .iter()
            .filter(|(a, _)| a.is_none_or(|a| a == arm))
            .map(|(_, f)| *f)
            .collect();
        self.queue.clear();
        self.held = None;
        self.halted = None;
        self.inner_done = false;
        Ok(())
    }

    fn read(
        &mut self,
        out: &mut Vec<Sample>,
        max: usize,
        timeout: Duration,
    ) -> Result<usize, DeviceError> {
        if self.queue.is_empty() && !self.inner_done && self.halted.is_none() {
            self.buffer.clear();
            let n = self.inner.read(&mut self.buffer, max.max(1), timeout)?;
            if n == 0 {
                self.inner_done = true;
                if let Some(h) = self.held.take() {
                    self.queue.push_back(h);
                }
            }
            let samples = std::mem::take(&mut self.buffer);
            for s in &samples {
                self.transform(*s);
            }
            self.buffer = samples;
        }
        if self.queue.is_empty() {
            match self.halted {
                Some(DetectorFault::Hang { .. }) => {
                    std::thread::sleep(timeout);
                    return Err(DeviceError::new(
                        DeviceErrorKind::Timeout,
                        "faulty detector",
                        "read",
                        "no sample within the timeout (injected hang)",
                    ));
                }
                Some(DetectorFault::Fail { kind, .. }) => {
                    return Err(DeviceError::new(
                        kind,
                        "faulty detector",
                        "read",
                        "injected failure",
                    ));
                }
                Some(_) => return Ok(0),
                None if self.inner_done => return Ok(0),
                None => {}
            }
        }
        let k = max.min(self.queue.len());
        out.extend(self.queue.drain(..k));
        Ok(k)
    }

    fn disarm(&mut self) -> Result<(), DeviceError> {
        self.queue.clear();
        self.held = None;
        self.halted = None;
        self.inner.disarm()
    }
}

/// Which modulator call a [`ModulatorFault`] hits.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ModulatorOp {
    /// [`Modulator::load`].
    Load,
    /// [`Modulator::start`].
    Start,
}

/// A modulator fault: the `call`-th (1-based) call of `op`, or every call, fails with `kind`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ModulatorFault {
    /// The call that fails.
    pub op: ModulatorOp,
    /// 1-based call number, or `None` for every call.
    pub call: Option<u64>,
    /// Kind of the error.
    pub kind: DeviceErrorKind,
}

/// Wraps a modulator and injects [`ModulatorFault`]s.
pub struct FaultyModulator {
    inner: Box<dyn Modulator>,
    faults: Vec<ModulatorFault>,
    loads: u64,
    starts: u64,
}

impl FaultyModulator {
    /// Wrap `inner` with `faults`.
    pub fn new(inner: Box<dyn Modulator>, faults: Vec<ModulatorFault>) -> Self {
        Self {
            inner,
            faults,
            loads: 0,
            starts: 0,
        }
    }

    fn check(&self, op: ModulatorOp, call: u64) -> Result<(), DeviceError> {
        match self
            .faults
            .iter()
            .find(|f| f.op == op && f.call.is_none_or(|c| c == call))
        {
            Some(f) => Err(DeviceError::new(
                f.kind,
                "faulty modulator",
                if op == ModulatorOp::Load {
                    "load"
                } else {
                    "start"
                },
                format!("injected failure on call {call}"),
            )),
            None => Ok(()),
        }
    }
}

impl Modulator for FaultyModulator {
    fn describe(&self) -> ModulatorInfo {
        self.inner.describe()
    }

    fn load(&mut self, batch: &PatternBatch) -> Result<(), DeviceError> {
        self.loads += 1;
        self.check(ModulatorOp::Load, self.loads)?;
        self.inner.load(batch)
    }

    fn start(&mut self, timing: &SequenceTiming) -> Result<(), DeviceError> {
        self.starts += 1;
        self.check(ModulatorOp::Start, self.starts)?;
        self.inner.start(timing)
    }

    fn stop(&mut self) -> Result<(), DeviceError> {
        self.inner.stop()
    }
}

/// A disk with `bytes` of free space: writes beyond it fail like a full disk.
#[derive(Debug)]
pub struct DiskBudget {
    remaining: AtomicI64,
    only: Option<String>,
}

impl DiskBudget {
    /// A budget of `bytes` for every file.
    pub fn new(bytes: i64) -> Self {
        Self {
            remaining: AtomicI64::new(bytes),
            only: None,
        }
    }

    /// A budget that applies only to files named `name` (e.g. `samples.raw`).
    pub fn only_file(bytes: i64, name: &str) -> Self {
        Self {
            remaining: AtomicI64::new(bytes),
            only: Some(name.to_owned()),
        }
    }

    /// Free up space: set the remaining budget.
    pub fn set(&self, bytes: i64) {
        self.remaining.store(bytes, Ordering::SeqCst);
    }
}

impl WriteFaults for DiskBudget {
    fn before_write(&self, path: &Path, bytes: usize) -> io::Result<()> {
        if let Some(only) = &self.only {
            if path.file_name().and_then(|n| n.to_str()) != Some(only.as_str()) {
                return Ok(());
            }
        }
        let bytes = i64::try_from(bytes).unwrap_or(i64::MAX);
        let before = self.remaining.fetch_sub(bytes, Ordering::SeqCst);
        if before < bytes {
            self.remaining.fetch_add(bytes, Ordering::SeqCst);
            return Err(io::Error::other(
                "No space left on device (injected by DiskBudget)",
            ));
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use onepix_core::Placement;

    #[test]
    fn ideal_measurements_match_mask_dot_products() {
        let scene = IdealScene::gradient(8);
        for k in [0u32, 1, 7, 9, 63] {
            for pol in [Polarity::Positive, Polarity::Negative] {
                assert_eq!(
                    scene.measure(&Pattern::Walsh {
                        index: k,
                        polarity: pol
                    }),
                    scene.measure_by_mask(k, pol)
                );
            }
        }
    }

    #[test]
    fn ideal_pair_delivers_in_order_then_done() {
        let scene = IdealScene::gradient(4);
        let expected = scene.measure(&Pattern::Walsh {
            index: 3,
            polarity: Polarity::Negative,
        });
        let (mut m, mut d) = ideal_pair(scene, 8);
        let batch = PatternBatch {
            size: 4,
            patterns: vec![
                Pattern::Walsh {
                    index: 0,
                    polarity: Polarity::Positive,
                },
                Pattern::Walsh {
                    index: 3,
                    polarity: Polarity::Negative,
                },
            ],
            placement: Placement::centred(4, 2048, 2048).unwrap(),
        };
        m.load(&batch).unwrap();
        d.arm(2).unwrap();
        m.start(&SequenceTiming {
            exposure_s: 1e-4,
            dark_time_s: 0.0,
            trigger: TriggerMode::Internal,
        })
        .unwrap();
        let mut out = Vec::new();
        assert_eq!(d.read(&mut out, 10, Duration::from_millis(10)).unwrap(), 2);
        assert_eq!(
            out[1],
            Sample {
                sequence: 1,
                value: expected
            }
        );
        assert_eq!(out[0].value, 146.0);
        assert_eq!(d.read(&mut out, 10, Duration::from_millis(10)).unwrap(), 0);
        assert!(d.arm(1).is_ok());
        assert_eq!(
            d.read(&mut out, 10, Duration::from_millis(1))
                .unwrap_err()
                .kind(),
            DeviceErrorKind::Timeout
        );
    }

    #[test]
    fn disk_budget_fails_past_its_size() {
        let b = DiskBudget::only_file(10, "a");
        assert!(b.before_write(Path::new("/x/b"), 100).is_ok());
        assert!(b.before_write(Path::new("/x/a"), 6).is_ok());
        assert!(b.before_write(Path::new("/x/a"), 6).is_err());
        assert!(b.before_write(Path::new("/x/a"), 4).is_ok());
    }
}
