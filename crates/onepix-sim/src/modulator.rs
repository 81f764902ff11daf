//! The simulated DMD: a [`Modulator`] with the DLPC900's contract (bounded pattern memory,
//! load/start/stop state machine, minimum exposure), lighting the simulated photodiode.

use crate::bench::{Pacing, Pending, Run, Shared};
use crate::model::{Layout, Loaded, MaskEntry, Model, MASK_FLAG};
use onepix_core::{
    DeviceError, DeviceErrorKind, Modulator, ModulatorInfo, Pattern, PatternBatch, Polarity,
    SequenceTiming, TriggerMode,
};
use std::mem::MaybeUninit;
use std::sync::Arc;
use std::time::Instant;

/// Device name used in errors.
const DEVICE: &str = "simulated DMD";

/// Batches from which compiling patterns is split across the bench's threads.
const PARALLEL_COMPILE_MIN: usize = 1 << 40;

/// Walsh code of each pattern ([`Model::walsh_code`]) into `codes`; returns whether any
/// pattern is a mask or out of range (those codes are left meaningless).
fn walsh_codes(
    model: &Model,
    patterns: &[Pattern],
    count: u32,
    codes: &mut [MaybeUninit<u32>],
) -> bool {
    // One loop per layout: natural storage then costs nothing per pattern.
    match &model.layout {
        Layout::Natural => walsh_codes_with(patterns, count, codes, |k| k),
        layout => walsh_codes_with(patterns, count, codes, |k| layout.slot(k)),
    }
}

/// [`walsh_codes`] with the storage slot of a natural index given by `slot`.
#[inline(always)]
fn walsh_codes_with(
    patterns: &[Pattern],
    count: u32,
    codes: &mut [MaybeUninit<u32>],
    slot: impl Fn(u32) -> u32,
) -> bool {
    let mut slow = false;
    for (code, p) in codes.iter_mut().zip(patterns) {
        code.write(match p {
            Pattern::Walsh { index, polarity } if *index < count => {
                slot(*index) << 1 | u32::from(*polarity == Polarity::Negative)
            }
            Pattern::Walsh { .. } => {
                slow = true;
                0
            }
            Pattern::Mask(_) => {
                slow = true;
                0
            }
        });
    }
    slow
}

/// The simulated DMD half of an [`crate::OpticalBench`] pair. Its mirror array is the scene's
/// N×N grid (one mirror per macro-pixel).
#[derive(Debug)]
pub struct SimulatedModulator {
    shared: Arc<Shared>,
}

fn invalid(operation: &str, detail: impl Into<String>) -> DeviceError {
    DeviceError::new(
        DeviceErrorKind::InvalidConfiguration,
        DEVICE,
        operation,
        detail,
    )
}

impl SimulatedModulator {
    pub(crate) fn new(shared: Arc<Shared>) -> Self {
        Self { shared }
    }

    fn min_exposure_s(&self) -> f64 {
        1.0 / self.shared.config.max_pattern_rate_hz
    }

    /// Translate a batch into the compact pattern memory, checking every pattern.
    fn compile(&self, batch: &PatternBatch) -> Result<Loaded, DeviceError> {
        let model = &self.shared.model;
        let n = model.size;
        if batch.size != n {
            return Err(invalid(
                "load",
                format!(
                    "batch size {0}×{0} does not match the simulated {n}×{n} array",
                    batch.size
                ),
            ));
        }
        let memory = self.shared.config.pattern_memory;
        if batch.patterns.is_empty() || batch.patterns.len() > memory {
            return Err(invalid(
                "load",
                format!(
                    "batch of {} patterns: allowed 1..={memory}",
                    batch.patterns.len()
                ),
            ));
        }
        let pl = batch.placement;
        let side = u64::from(pl.macro_pixel) * n as u64;
        if pl.macro_pixel == 0
            || u64::from(pl.origin_column) + side > n as u64
            || u64::from(pl.origin_row) + side > n as u64
        {
            return Err(invalid(
                "load",
                format!(
                    "placement {pl:?} does not fit the {n}×{n} mirror array (macro_pixel ≥ 1, pattern inside the array)"
                ),
            ));
        }
        let count = (n * n) as u32;
        // The common batch (Walsh halves only, all in range) in one branch-free pass, split
        // across the bench's threads; anything else takes the checking pass below.
        let patterns = &batch.patterns[..];
        let len = patterns.len();
        let mut codes: Vec<u32> = Vec::with_capacity(len);
        let half = if len >= PARALLEL_COMPILE_MIN {
            len / 2
        } else {
            0
        };
        let (codes_a, codes_b) = codes.spare_capacity_mut()[..len].split_at_mut(half);
        let (slow_a, slow_b) = model.join(
            || walsh_codes(model, &patterns[..half], count, codes_a),
            || walsh_codes(model, &patterns[half..], count, codes_b),
        );
        // SAFETY: `walsh_codes` wrote every one of the `len` spare slots (each half zips its
        // codes with its patterns, and the halves cover all `len`).
        #[allow(unsafe_code)]
        unsafe {
            codes.set_len(len);
        }
        if !(slow_a || slow_b) {
            return Ok(Loaded {
                codes,
                masks: Vec::new(),
            });
        }
        let mut loaded = Loaded {
            codes,
            masks: Vec::new(),
        };
        loaded.codes.clear();
        for (i, pattern) in batch.patterns.iter().enumerate() {
            let code = match pattern {
                Pattern::Walsh { index, polarity } => {
                    if *index >= count {
                        return Err(invalid(
                            "load",
                            format!(
                                "pattern {i}: Walsh–Hadamard index {index} out of range 0..{count}"
                            ),
                        ));
                    }
                    model.walsh_code(*index, *polarity == Polarity::Negative)
                }
                Pattern::Mask(mask) => {
                    if mask.size() != n {
                        return Err(invalid(
                            "load",
                            format!(
                                "pattern {i}: mask is {0}×{0}, the batch is {n}×{n}",
                                mask.size()
                            ),
                        ));
                    }
                    let (sum_diff, sum_diff_sq) = model.mask_sums(mask);
                    let code = MASK_FLAG | loaded.masks.len() as u32;
                    loaded.masks.push(MaskEntry {
                        mask: Arc::clone(mask),
                        sum_diff,
                        sum_diff_sq,
                    });
                    code
                }
            };
            loaded.codes.push(code);
        }
        Ok(loaded)
    }
}

impl Modulator for SimulatedModulator {
    fn describe(&self) -> ModulatorInfo {
        let n = self.shared.model.size as u32;
        ModulatorInfo {
            model: "DLPC900 (simulated)".to_string(),
            columns: n,
            rows: n,
            max_pattern_rate_hz: self.shared.config.max_pattern_rate_hz,
            min_exposure_s: self.min_exposure_s(),
            pattern_memory: self.shared.config.pattern_memory,
            trigger_modes: vec![TriggerMode::Internal],
        }
    }

    fn load(&mut self, batch: &PatternBatch) -> Result<(), DeviceError> {
        {
            let mut state = self.shared.lock();
            state.refresh(Instant::now());
            if state.run.is_some() {
                return Err(invalid(
                    "load",
                    "the modulator is running: stop it before loading",
                ));
            }
            state.loaded = None;
        }
        // Compile outside the lock: masks cost a dot product each.
        let loaded = self.compile(batch)?;
        self.shared.lock().loaded = Some(Arc::new(loaded));
        Ok(())
    }

    fn start(&mut self, timing: &SequenceTiming) -> Result<(), DeviceError> {
        let min = self.min_exposure_s();
        let e = timing.exposure_s;
        // A relative slack so exposure = 1/rate computed elsewhere is not refused by rounding.
        if !(e.is_finite() && e >= min * (1.0 - 1e-9)) {
            return Err(invalid(
                "start",
                format!("exposure_s = {e}: allowed ≥ {min} s (finite)"),
            ));
        }
        let d = timing.dark_time_s;
        if !(d.is_finite() && d >= 0.0) {
            return Err(invalid(
                "start",
                format!("dark_time_s = {d}: allowed finite ≥ 0 s"),
            ));
        }
        if timing.trigger != TriggerMode::Internal {
            return Err(invalid(
                "start",
                format!(
                    "trigger mode {:?} not supported: allowed internal",
                    timing.trigger
                ),
            ));
        }
        let now = Instant::now();
        let real_time = self.shared.config.real_time;
        let mut state = self.shared.lock();
        state.refresh(now);
        if state.run.is_some() {
            return Err(invalid("start", "the modulator is already running"));
        }
        let Some(loaded) = state.loaded.clone() else {
            return Err(invalid("start", "no patterns loaded: load a batch first"));
        };
        let len = loaded.codes.len();
        let run_id = state.next_run_id;
        state.next_run_id += 1;
        let pacing = Pacing {
            start: now,
            period_s: e + d,
            exposure_s: e,
            run_id,
        };
        // The armed detector counts the triggers it still expects; the rest go unobserved.
        let mut seen = 0;
        if let Some(armed) = state.armed.as_mut() {
            let outstanding = armed.triggers - armed.assigned;
            seen = (len as u64).min(outstanding) as usize;
            if seen > 0 {
                let seq = armed.assigned;
                armed.assigned += seen as u64;
                let counter = state.next_counter;
                state.next_counter += seen as u64;
                state.pending.push_back(Pending {
                    loaded,
                    next: 0,
                    end: seen,
                    seq,
                    counter,
                    timing: real_time.then_some(pacing),
                });
            }
        }
        if real_time {
            state.run = Some(Run { pacing, len });
        }
        drop(state);
        if seen > 0 {
            self.shared.wake.notify_all();
        }
        Ok(())
    }

    fn stop(&mut self) -> Result<(), DeviceError> {
        let now = Instant::now();
        let mut state = self.shared.lock();
        state.refresh(now);
        if let Some(run) = state.run.take() {
            // Patterns not yet exposed are never shown: their triggers will not come.
            // The DAQ counts only triggers it received, so the next run continues the count.
            let shown = run.pacing.due(now, run.len);
            let mut removed = 0;
            for p in state.pending.iter_mut() {
                if p.timing.is_some_and(|t| t.run_id == run.pacing.run_id) {
                    let end = p.end.min(shown).max(p.next);
                    removed += (p.end - end) as u64;
                    p.end = end;
                }
            }
            if let Some(armed) = state.armed.as_mut() {
                armed.assigned -= removed;
            }
        }
        Ok(())
    }
}
