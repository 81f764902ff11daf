//! `onepix plan`: the cheapest plan reaching a target image SNR, verified by simulating it
//! (onepix_studies::plan).

use super::sweep::{print_out, study_error};
use crate::error::CliError;
use crate::input::load_detector;
use onepix_studies::plan::{plan, PlanRequest};

/// Arguments of `onepix plan`.
#[derive(Debug, clap::Args)]
pub struct PlanArgs {
    /// Photodiode: det36a, det10c, or a detector TOML file.
    #[arg(long, default_value = "det36a", value_name = "NAME|FILE.toml")]
    pub detector: String,
    /// Source power P_inp arriving at the DMD, in watts.
    #[arg(long, value_name = "W")]
    pub power_w: f64,
    /// Wavelength in metres.
    #[arg(long, default_value_t = 520e-9, value_name = "M")]
    pub wavelength_m: f64,
    /// Photodiode temperature in kelvin.
    #[arg(long, default_value_t = 298.0, value_name = "K")]
    pub temperature_k: f64,
    /// Target image SNR against the full-sampling noiseless image, in dB.
    #[arg(long, value_name = "DB")]
    pub target_snr_db: f64,
    /// Scene to plan for: phantom:logo|resolution|natural or a PNG file.
    #[arg(long, default_value = "phantom:logo", value_name = "PNG|phantom:NAME")]
    pub scene: String,
    /// Image side N you need (power of two).
    #[arg(long, default_value_t = 64, value_name = "N")]
    pub size: usize,
    /// Highest DMD pattern rate in Hz (default: the DLP7000's binary rate).
    #[arg(long, default_value_t = onepix_sim::bench::DEFAULT_MAX_PATTERN_RATE_HZ, value_name = "HZ")]
    pub dmd_rate_hz: f64,
    /// The DAQ takes one sample per pattern at the detector's bandwidth (no integration over
    /// the exposure): only averaging repeats lowers the noise.
    #[arg(long)]
    pub no_integration: bool,
    /// Plan this many dB above the target to absorb the run-to-run spread.
    #[arg(long, default_value_t = 0.5, value_name = "DB")]
    pub margin_db: f64,
    /// Simulated runs that verify the plan.
    #[arg(long, default_value_t = 3)]
    pub verify_runs: u32,
    /// Print the plan, its verification and every candidate as JSON.
    #[arg(long)]
    pub json: bool,
}

/// Append one line to a String (writing to a String cannot fail).
macro_rules! out {
    ($text:expr, $($arg:tt)*) => {{
        use std::fmt::Write as _;
        let _ = writeln!($text, $($arg)*);
    }};
}

/// Run the verb.
pub fn run(args: &PlanArgs) -> Result<(), CliError> {
    let request = PlanRequest {
        scene: args.scene.clone(),
        size: args.size,
        dmd_rate_hz: args.dmd_rate_hz,
        integrate: !args.no_integration,
        margin_db: args.margin_db,
        verify_runs: args.verify_runs,
        ..PlanRequest::new(
            load_detector(&args.detector)?,
            args.power_w,
            args.wavelength_m,
            args.temperature_k,
            args.target_snr_db,
        )
    };
    let result = plan(&request).map_err(study_error)?;
    if args.json {
        let text =
            serde_json::to_string_pretty(&result).map_err(|e| CliError::Runtime(e.into()))?;
        print_out(&text)?;
        return Ok(());
    }
    let p = &result.plan;
    let mut text = String::new();
    out!(text, "size          {0}×{0}", result.size);
    out!(text, "ordering      {}", p.ordering);
    out!(
        text,
        "ratio         {} ({} patterns, differential)",
        p.ratio,
        p.patterns
    );
    out!(text, "averages      {}", p.averages);
    match p.exposure_s {
        Some(t) => out!(
            text,
            "exposure      {t:.6e} s (integrated, noise bandwidth 1/(2τ))"
        ),
        None => out!(
            text,
            "exposure      one sample per pattern at the detector's bandwidth"
        ),
    }
    out!(text, "sample period {:.6e} s", p.sample_period_s);
    out!(
        text,
        "predicted SNR {:.2} dB (target {:.2} dB)",
        p.predicted_snr_db,
        result.target_snr_db
    );
    out!(text, "predicted time {:.6} s", p.predicted_time_s);
    let runs: Vec<String> = result
        .achieved_snr_db
        .iter()
        .map(|s| format!("{s:.2}"))
        .collect();
    out!(
        text,
        "verified      {} — simulated {} dB",
        if result.verified { "yes" } else { "NO" },
        runs.join(", ")
    );
    print_out(text.trim_end())
}
