//! The emulated LightCrafter 4500 kit in video-pattern mode: the DLPC350 driver sets the
//! emulated controller up over the modelled USB link, the patterns reach it as the frames of an
//! in-memory display output cabled into its video port, and the DAQ side is the emulated kit's.

use crate::daq::{EmulatedDaq, EmulatedDaqConfig};
use crate::dlpc350::EmulatedDlpc350;
use crate::kit::{wire_bench_at, KitError, KitOptions};
use crate::link::{LinkModel, LinkedTransport};
use onepix_core::Placement;
use onepix_daq::{DaqDetector, SerialTransport};
use onepix_display::MemoryOutput;
use onepix_hw::dlpc350::video::{Dlpc350Video, VideoConfig, COLUMNS, ROWS, ROW_SCALE};
use onepix_hw::dlpc350::Dlpc350;
use onepix_hw::protocol::DEFAULT_TIMEOUT;
use onepix_sim::BenchConfig;

/// How the DLPC350 video kit is built.
#[derive(Debug, Clone)]
pub struct Dlpc350VideoKitOptions {
    /// The USB link between driver and emulated controller ([`LinkModel::NONE`]: free).
    pub link: LinkModel,
    /// The emulated DAQ (the on-the-fly kit's default: a 24-bit ±10 V converter).
    pub daq: EmulatedDaqConfig,
    /// Transimpedance gain between photodiode and ADC, V/A.
    pub tia_gain_v_per_a: f64,
    /// Port settings, lock wait, frames per batch, LEDs.
    pub video: VideoConfig,
    /// The output's refresh rate, in hertz.
    pub refresh_hz: f64,
}

impl Default for Dlpc350VideoKitOptions {
    fn default() -> Self {
        let kit = KitOptions::default();
        Self {
            link: kit.link,
            daq: kit.daq,
            tia_gain_v_per_a: kit.tia_gain_v_per_a,
            video: VideoConfig::default(),
            refresh_hz: 60.0,
        }
    }
}

/// The DLPC350 video-pattern driver over the emulated controller, its frames on a memory
/// output.
pub type Dlpc350VideoKitModulator = Dlpc350Video<LinkedTransport<EmulatedDlpc350>, MemoryOutput>;

/// The real drivers on emulated devices, patterns over the emulated HDMI cable.
pub struct EmulatedDlpc350VideoKit {
    /// The DLPC350 driver in video-pattern mode (a real `Modulator`).
    pub modulator: Dlpc350VideoKitModulator,
    /// The serial DAQ driver over the emulated DAQ's pseudo-terminal.
    pub detector: DaqDetector<SerialTransport>,
    /// The emulated controller (inspect what it showed).
    pub dmd: EmulatedDlpc350,
    /// The emulated DAQ.
    pub daq: EmulatedDaq,
}

/// Where the engine places an N×N pattern on the DLPC350 driver's 912 × 570 square cells: the
/// optics look there.
pub fn dlp4500_placement(size: usize) -> Option<Placement> {
    Placement::centred(u32::try_from(size).ok()?, COLUMNS, ROWS / ROW_SCALE)
}

impl EmulatedDlpc350VideoKit {
    /// Build the kit on `bench` (its scene size is the pattern size).
    pub fn open(bench: BenchConfig, options: Dlpc350VideoKitOptions) -> Result<Self, KitError> {
        let size = bench.scene.size();
        let placement = dlp4500_placement(size).ok_or_else(|| {
            KitError::Modulator(format!(
                "a {size}×{size} pattern does not fit the DLP4500's {COLUMNS}×{} cells",
                ROWS / ROW_SCALE
            ))
        })?;
        let wired = wire_bench_at(bench, placement, options.tia_gain_v_per_a)?;
        let daq = EmulatedDaq::spawn(options.daq.clone(), wired.light, wired.triggers)
            .map_err(|e| KitError::Daq(e.to_string()))?;
        let dmd = EmulatedDlpc350::dlpc350().with_optics(wired.view, wired.optics);
        let output = dmd.memory_output(options.refresh_hz);
        let modulator = Dlpc350::new(
            LinkedTransport::new(dmd.clone(), options.link),
            DEFAULT_TIMEOUT,
        )
        .and_then(|d| Dlpc350Video::new(d, output, options.video))
        .map_err(|e| KitError::Modulator(e.to_string()))?;
        let transport =
            SerialTransport::open(daq.path()).map_err(|e| KitError::Daq(e.to_string()))?;
        let detector = DaqDetector::open(transport)?;
        Ok(Self {
            modulator,
            detector,
            dmd,
            daq,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::kit::EmulatedKit;
    use crate::kit_testing::{measurement_bits as bits, noiseless_bench, run_retrying as run};
    use onepix_acquire::{Plan, RunState, RunStore};
    use onepix_core::{Modulator, Pattern, PatternBatch, Polarity, SequenceTiming, TriggerMode};
    use onepix_display::Glitch;
    use std::time::Duration;

    /// 24 patterns in one 60 Hz refresh with the DLPC350's black fill: 460 µs + 230 µs,
    /// 24 × 690 µs = 16.56 ms.
    fn video_plan(n: usize) -> Plan {
        let mut plan = Plan::new(n);
        plan.exposure_s = 460e-6;
        plan.dark_time_s = 230e-6;
        plan
    }

    /// Issue 18 item 4's demonstration: 64×64 differential through the engine on the emulated
    /// LightCrafter 4500 in video mode. Every frame the emulated DLPC350 took from the memory
    /// output decodes, through its own reading of the diamond array (a cell is 8 columns × 16
    /// rows), plane by plane to the plan's masks in order, 24 to a frame; and the measurements
    /// equal the DLPC900 kit's in on-the-fly mode bit for bit: the same noiseless bench behind
    /// both, so equal numbers say the mirrors showed the same masks with the same timing, by
    /// an independent path (uploaded images on the DLPC900, HDMI frames here).
    #[test]
    fn dlpc350_video_mode_64x64_shows_the_plans_masks_and_measures_as_on_the_fly() {
        let n = 64;
        let plan = video_plan(n);
        let dir = tempfile::tempdir().unwrap();
        let store = RunStore::open(dir.path()).unwrap();
        let kit = EmulatedKit::open(noiseless_bench(n), KitOptions::default()).unwrap();
        let on_the_fly = run(
            Box::new(kit.modulator),
            Box::new(kit.detector),
            &plan,
            &store,
        );
        assert_eq!(
            on_the_fly.state(),
            RunState::Completed,
            "{:?}",
            on_the_fly.error
        );

        let kit =
            EmulatedDlpc350VideoKit::open(noiseless_bench(n), Dlpc350VideoKitOptions::default())
                .unwrap();
        assert_eq!(
            kit.modulator.describe().pattern_memory,
            120,
            "five frames a batch"
        );
        let dmd = kit.dmd.clone();
        let video = run(
            Box::new(kit.modulator),
            Box::new(kit.detector),
            &plan,
            &store,
        );
        assert_eq!(video.state(), RunState::Completed, "{:?}", video.error);
        assert_eq!(video.measurements.len(), n * n);
        assert_eq!(video.order, on_the_fly.order);
        assert_eq!(bits(&video), bits(&on_the_fly));

        let expected: Vec<Pattern> = video
            .order
            .iter()
            .flat_map(|&index| {
                [Polarity::Positive, Polarity::Negative]
                    .map(|polarity| Pattern::Walsh { index, polarity })
            })
            .collect();
        let core = dmd.lock();
        let shown = core.handler.video_shown();
        assert_eq!(shown.len(), 2 * n * n);
        for (i, (s, p)) in shown.iter().zip(&expected).enumerate() {
            assert_eq!(
                **s.mask.as_ref().unwrap(),
                p.to_mask(n),
                "pattern {i} (plane {} of refresh {:?})",
                s.pattern_number,
                s.refresh
            );
            assert_eq!(usize::from(s.pattern_number), i % 24, "pattern {i}");
        }
        // 24 patterns a frame, each frame on its own refresh.
        let frames: std::collections::BTreeSet<u64> =
            shown.iter().filter_map(|s| s.refresh).collect();
        assert_eq!(frames.len(), (2 * n * n).div_ceil(24));
        // Set up from the video port, never from flash: no image-index LUT written.
        assert!(core.handler.image_lut().is_empty());
        assert_eq!(core.handler.source_and_trigger(), (0, 0));
    }

    /// A frame the display path repeats, and one it drops: the frame counter gives both away,
    /// the patterns from there on are measured again, and the image is the clean run's.
    #[test]
    fn dlpc350_dropped_and_repeated_frames_are_detected_and_reshown() {
        let n = 16;
        let plan = video_plan(n);
        let dir = tempfile::tempdir().unwrap();
        let store = RunStore::open(dir.path()).unwrap();
        let options = Dlpc350VideoKitOptions {
            video: VideoConfig {
                frames_per_batch: 2,
                ..VideoConfig::default()
            },
            ..Dlpc350VideoKitOptions::default()
        };
        let clean_kit = EmulatedDlpc350VideoKit::open(noiseless_bench(n), options.clone()).unwrap();
        let clean = run(
            Box::new(clean_kit.modulator),
            Box::new(clean_kit.detector),
            &plan,
            &store,
        );
        assert_eq!(clean.state(), RunState::Completed, "{:?}", clean.error);
        // Present 1 is the set-up's black frame, then two a batch: 7 and 13 are the second
        // frames of batches 3 and 6 (a first frame goes out before the start, where a repeat
        // or a drop changes nothing the controller shows).
        for glitch in [
            Glitch::Repeat { presented: 7 },
            Glitch::Drop { presented: 13 },
        ] {
            let mut kit =
                EmulatedDlpc350VideoKit::open(noiseless_bench(n), options.clone()).unwrap();
            kit.modulator.output_mut().inject(glitch);
            let dmd = kit.dmd.clone();
            let out = run(
                Box::new(kit.modulator),
                Box::new(kit.detector),
                &plan,
                &store,
            );
            assert_eq!(
                out.state(),
                RunState::Completed,
                "{glitch:?}: {:?}",
                out.error
            );
            assert!(out.record.counts.patterns_reshown > 0, "{glitch:?}");
            assert_eq!(bits(&out), bits(&clean), "{glitch:?}");
            assert!(
                dmd.lock().handler.video_shown().len() > 2 * n * n,
                "{glitch:?}"
            );
        }
    }

    /// Bad video settings fail naming the field and the allowed range: exposures that do not
    /// fill one refresh, a dark time shorter than the black fill, external triggering, an output
    /// not in the DLP4500's mode or refresh, no cable (no lock).
    #[test]
    fn dlpc350_bad_video_settings_name_their_field_and_range() {
        let open = |output: Option<MemoryOutput>| {
            let emu = EmulatedDlpc350::dlpc350();
            let output = output.unwrap_or_else(|| emu.memory_output(60.0));
            Dlpc350::new(emu, Duration::from_millis(50))
                .and_then(|d| Dlpc350Video::new(d, output, VideoConfig::default()))
        };
        let mut v = open(None).unwrap();
        assert_eq!(v.signal().h_res, 912);
        let placement = dlp4500_placement(4).unwrap();
        let batch = PatternBatch {
            size: 4,
            patterns: (0..30u32)
                .map(|k| Pattern::Walsh {
                    index: k % 16,
                    polarity: Polarity::Positive,
                })
                .collect(),
            placement,
        };
        v.load(&batch).unwrap();
        let timing = |exposure_s: f64, dark_time_s: f64, trigger| SequenceTiming {
            exposure_s,
            dark_time_s,
            trigger,
        };
        let e = v
            .start(&timing(460e-6, 0.0, TriggerMode::Internal))
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("exposure_s + dark_time_s = 460 µs") && e.contains("688 µs ..= 694 µs"),
            "{e}"
        );
        let e = v
            .start(&timing(590e-6, 100e-6, TriggerMode::Internal))
            .unwrap_err()
            .to_string();
        assert!(e.contains("dark_time_s") && e.contains("≥ 230 µs"), "{e}");
        let e = v
            .start(&timing(200e-6, 490e-6, TriggerMode::Internal))
            .unwrap_err()
            .to_string();
        assert!(e.contains("exposure_s") && e.contains("235 µs"), "{e}");
        let e = v
            .start(&timing(460e-6, 230e-6, TriggerMode::External))
            .unwrap_err()
            .to_string();
        assert!(e.contains("trigger") && e.contains("internal"), "{e}");
        v.start(&timing(460e-6, 230e-6, TriggerMode::Internal))
            .unwrap();
        assert_eq!(v.frames_shown(), 2);
        let e = open(Some(MemoryOutput::new(1280, 800, 60.0)))
            .unwrap_err()
            .to_string();
        assert!(e.contains("output") && e.contains("912×1140"), "{e}");
        let e = open(Some(MemoryOutput::new(912, 1140, 144.0)))
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("output.refresh_hz") && e.contains("1..=120"),
            "{e}"
        );
        // An output no cable connects never locks.
        let e = open(Some(MemoryOutput::new(912, 1140, 60.0)))
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("video source") && e.contains("not locked"),
            "{e}"
        );
        // A 64×64 pattern gets 8 columns × 16 rows a cell; 1024×1024 does not fit 570 cells.
        assert_eq!(
            dlp4500_placement(64),
            Some(Placement {
                origin_column: 200,
                origin_row: 29,
                macro_pixel: 8
            })
        );
        assert!(dlp4500_placement(1024).is_none());
    }
}
