//! The emulated kit in video-pattern mode: the DLPC900 driver sets the emulated controller up
//! over the modelled USB link, and the patterns reach it as the frames of an in-memory display
//! output cabled into its receiver; the DAQ side is the emulated kit's, unchanged.

use crate::daq::EmulatedDaq;
use crate::dlpc900::EmulatedDlpc900;
use crate::kit::{wire_bench, KitError, KitOptions};
use crate::link::LinkedTransport;
use onepix_daq::{DaqDetector, SerialTransport};
use onepix_display::MemoryOutput;
use onepix_hw::dlpc900::video::{Dlpc900Video, VideoConfig};
use onepix_hw::dlpc900::Dlpc900;
use onepix_sim::BenchConfig;

/// How the video kit is built: the emulated kit's options, the video setup and the output's
/// refresh.
#[derive(Debug, Clone)]
pub struct VideoKitOptions {
    /// Driver, USB link, DAQ and amplifier, as for the on-the-fly kit.
    pub kit: KitOptions,
    /// Receiver input, port and clock, lock wait, frames per batch.
    pub video: VideoConfig,
    /// The output's refresh rate, in hertz.
    pub refresh_hz: f64,
}

impl Default for VideoKitOptions {
    fn default() -> Self {
        Self {
            kit: KitOptions::default(),
            video: VideoConfig::default(),
            refresh_hz: 60.0,
        }
    }
}

/// The video-pattern driver over the emulated controller, its frames on a memory output.
pub type VideoKitModulator = Dlpc900Video<LinkedTransport<EmulatedDlpc900>, MemoryOutput>;

/// The real drivers on emulated devices, patterns over the emulated video cable.
pub struct EmulatedVideoKit {
    /// The DLPC900 driver in video-pattern mode (a real `Modulator`).
    pub modulator: VideoKitModulator,
    /// The serial DAQ driver over the emulated DAQ's pseudo-terminal.
    pub detector: DaqDetector<SerialTransport>,
    /// The emulated controller (inspect what it showed).
    pub dmd: EmulatedDlpc900,
    /// The emulated DAQ.
    pub daq: EmulatedDaq,
}

impl EmulatedVideoKit {
    /// Build the video kit on `bench` (its scene size is the pattern size).
    pub fn open(bench: BenchConfig, options: VideoKitOptions) -> Result<Self, KitError> {
        let kit = options.kit;
        let wired = wire_bench(bench, kit.driver.dmd, kit.tia_gain_v_per_a)?;
        let daq = EmulatedDaq::spawn(kit.daq.clone(), wired.light, wired.triggers)
            .map_err(|e| KitError::Daq(e.to_string()))?;
        let dmd = EmulatedDlpc900::dlpc900(kit.driver.dmd).with_optics(wired.view, wired.optics);
        let output = dmd.memory_output(options.video.source as u8, options.refresh_hz);
        let modulator = Dlpc900::new(LinkedTransport::new(dmd.clone(), kit.link), kit.driver)
            .and_then(|d| Dlpc900Video::new(d, output, options.video))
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
    use onepix_core::{Modulator, Pattern, Polarity};
    use onepix_display::Glitch;

    /// A plan whose 24 patterns fill one 60 Hz refresh: 600 µs + 90 µs, 24 × 690 µs = 16.56 ms.
    fn video_plan(n: usize) -> Plan {
        let mut plan = Plan::new(n);
        plan.exposure_s = 600e-6;
        plan.dark_time_s = 90e-6;
        plan
    }

    /// The demonstration: 64×64 differential in video mode. Every frame the emulated
    /// controller took from the memory output decodes, plane by plane, to the plan's masks in
    /// order, 24 to a frame; and the measurements equal on-the-fly mode's, bit for bit, on the
    /// noiseless bench.
    #[test]
    fn video_mode_64x64_shows_the_plans_masks_and_measures_as_on_the_fly() {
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

        let kit = EmulatedVideoKit::open(noiseless_bench(n), VideoKitOptions::default()).unwrap();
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
        let shown = core.handler.shown();
        assert_eq!(shown.len(), 2 * n * n);
        for (i, (s, p)) in shown.iter().zip(&expected).enumerate() {
            assert_eq!(
                **s.mask.as_ref().unwrap(),
                p.to_mask(n),
                "pattern {i} (plane {} of refresh {:?})",
                s.bit_position,
                s.refresh
            );
            assert_eq!(usize::from(s.bit_position), i % 1440 % 24, "pattern {i}");
        }
        // 24 patterns a frame, each frame on its own refresh, and nothing uploaded.
        let frames: std::collections::BTreeSet<u64> =
            shown.iter().filter_map(|s| s.refresh).collect();
        assert_eq!(frames.len(), (2 * n * n).div_ceil(24));
        assert_eq!(core.handler.images_loaded(), 0);
        assert_eq!(core.received_bytes(&[0x1A2A, 0x1A2B]), 0);
    }

    /// Bad video settings fail naming the field and the allowed range: exposures that do not
    /// fill one refresh, external triggering, an output not in the DMD's mode, a DMD with two
    /// controllers, no source lock.
    #[test]
    fn bad_video_settings_name_their_field_and_range() {
        use onepix_core::{PatternBatch, SequenceTiming, TriggerMode};
        use onepix_hw::dlpc900::{default_placement, Dlpc900Config, DmdModel};
        let open = |dmd: DmdModel, output: Option<MemoryOutput>| {
            let emu = EmulatedDlpc900::dlpc900(dmd);
            let output = output.unwrap_or_else(|| emu.memory_output(1, 60.0));
            let config = Dlpc900Config {
                dmd,
                ..Dlpc900Config::default()
            };
            Dlpc900::new(emu, config)
                .and_then(|d| Dlpc900Video::new(d, output, VideoConfig::default()))
        };
        let mut v = open(DmdModel::Dlp6500, None).unwrap();
        let batch = PatternBatch {
            size: 4,
            patterns: (0..30u32)
                .map(|k| Pattern::Walsh {
                    index: k % 16,
                    polarity: Polarity::Positive,
                })
                .collect(),
            placement: default_placement(4, DmdModel::Dlp6500).unwrap(),
        };
        v.load(&batch).unwrap();
        let timing = |exposure_s: f64, trigger| SequenceTiming {
            exposure_s,
            dark_time_s: 0.0,
            trigger,
        };
        let e = v
            .start(&timing(105e-6, TriggerMode::Internal))
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("exposure_s + dark_time_s = 105 µs") && e.contains("688 µs ..= 694 µs"),
            "{e}"
        );
        let e = v
            .start(&timing(700e-6, TriggerMode::Internal))
            .unwrap_err()
            .to_string();
        assert!(e.contains("700 µs"), "{e}");
        let e = v
            .start(&timing(690e-6, TriggerMode::External))
            .unwrap_err()
            .to_string();
        assert!(e.contains("trigger") && e.contains("internal"), "{e}");
        v.start(&timing(690e-6, TriggerMode::Internal)).unwrap();
        assert_eq!(v.frames_shown(), 2);
        let e = open(DmdModel::Dlp6500, Some(MemoryOutput::new(1280, 720, 60.0)))
            .unwrap_err()
            .to_string();
        assert!(e.contains("output") && e.contains("1920×1080"), "{e}");
        let e = open(DmdModel::Dlp9000, None).unwrap_err().to_string();
        assert!(e.contains("mode") && e.contains("single-controller"), "{e}");
        // A cable in the wrong receiver input never locks.
        let emu = EmulatedDlpc900::dlpc900(DmdModel::Dlp6500);
        let output = emu.memory_output(2, 60.0);
        let e = Dlpc900::new(emu, Dlpc900Config::default())
            .and_then(|d| Dlpc900Video::new(d, output, VideoConfig::default()))
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("video source") && e.contains("not locked"),
            "{e}"
        );
    }

    /// A frame the display path repeats, one it drops, and a VSYNC while the start command is
    /// in flight: the frame counter gives the first two away, and the output's refresh count,
    /// read before and after the start, the third (frame 0 is already on the output, so the
    /// controller takes it whichever VSYNC it starts on, but it may take it twice). The
    /// patterns the driver cannot vouch for are measured again, and the image is the clean
    /// run's.
    #[test]
    fn dropped_and_repeated_frames_and_a_vsync_during_the_start_are_reshown() {
        let n = 16;
        let plan = video_plan(n);
        let dir = tempfile::tempdir().unwrap();
        let store = RunStore::open(dir.path()).unwrap();
        let options = VideoKitOptions {
            video: VideoConfig {
                frames_per_batch: 8,
                ..VideoConfig::default()
            },
            ..VideoKitOptions::default()
        };
        let clean_kit = EmulatedVideoKit::open(noiseless_bench(n), options.clone()).unwrap();
        let clean = run(
            Box::new(clean_kit.modulator),
            Box::new(clean_kit.detector),
            &plan,
            &store,
        );
        assert_eq!(clean.state(), RunState::Completed, "{:?}", clean.error);
        // Present 1 is the set-up's black frame; each start reads the refresh count before
        // frame 0, before the start command and after it, so read 3 follows the first start.
        for glitch in [
            Glitch::Repeat { presented: 6 },
            Glitch::Drop { presented: 13 },
            Glitch::RefreshBeforeRead { read: 3 },
        ] {
            let mut kit = EmulatedVideoKit::open(noiseless_bench(n), options.clone()).unwrap();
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
            let c = &out.record.counts;
            assert!(c.patterns_reshown > 0, "{glitch:?}: {c:?}");
            assert_eq!(bits(&out), bits(&clean), "{glitch:?}");
            // The controller really did show other patterns than the plan's in that run.
            let shown = dmd.lock().handler.shown().to_vec();
            assert!(shown.len() > 2 * n * n, "{glitch:?}");
            if let Glitch::RefreshBeforeRead { .. } = glitch {
                // It took frame 0 at the VSYNC during the start and again at the next: its
                // second 24 patterns were frame 0's planes, not the plan's patterns 24..48.
                let masks = |k: std::ops::Range<usize>| {
                    shown[k].iter().map(|s| s.mask.clone()).collect::<Vec<_>>()
                };
                assert_eq!(masks(0..24), masks(24..48));
            }
        }
    }
}
