//! One module per verb; [`run`] dispatches.

mod acquire;
mod bench;
mod model;
mod reconstruct;
mod simulate;

use crate::cli::{BenchCommand, Cli, Command};
use crate::error::CliError;

/// Run the parsed command line.
pub fn run(cli: Cli) -> Result<(), CliError> {
    match cli.command {
        Command::Acquire(args) => acquire::run(&args),
        Command::Reconstruct(args) => reconstruct::run(&args),
        Command::Simulate(args) => simulate::run(&args),
        Command::Model(args) => model::run(&args),
        Command::Bench(BenchCommand::Fwht(args)) => bench::fwht(&args),
    }
}

/// Format a dB figure that may be ±∞ (JSON gets `null`, text gets `-inf dB`).
pub fn db_text(value: Option<f64>) -> String {
    match value {
        Some(v) if v.is_finite() => format!("{v:.3} dB"),
        Some(v) if v > 0.0 => "+inf dB".to_string(),
        _ => "-inf dB".to_string(),
    }
}

/// A dB figure as JSON: finite numbers as numbers, ±∞ (and NaN) as `null`.
pub fn db_json(value: f64) -> serde_json::Value {
    if value.is_finite() {
        serde_json::json!(value)
    } else {
        serde_json::Value::Null
    }
}
