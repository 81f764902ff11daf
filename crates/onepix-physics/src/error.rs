//! The crate's typed error.

/// Everything that can be wrong with physics input: values, tables, detector files.
#[derive(Debug, thiserror::Error, Clone, PartialEq)]
pub enum PhysicsError {
    /// A numeric value outside its allowed range (NaN and ±∞ included).
    #[error("{field} = {} is out of range: allowed {allowed}", fmt_num(*value))]
    OutOfRange {
        /// The field, e.g. `power_w` or `responsivity\[3\].a_per_w`.
        field: String,
        /// The rejected value.
        value: f64,
        /// The allowed range in words, with units.
        allowed: String,
    },
    /// A non-numeric field that is invalid (e.g. an empty name).
    #[error("{field} is invalid: {detail}")]
    Invalid {
        /// The field.
        field: String,
        /// What is wrong with it.
        detail: String,
    },
    /// Malformed TOML or CSV text; `detail` carries the line where known.
    #[error("cannot parse {what}: {detail}")]
    Parse {
        /// What was being parsed, e.g. `detector TOML` or `responsivity CSV`.
        what: String,
        /// The reason, with line information where possible.
        detail: String,
    },
    /// A responsivity table with fewer than two points.
    #[error("{field} needs at least 2 points, found {count}")]
    TooFewPoints {
        /// The table field.
        field: String,
        /// How many points it has.
        count: usize,
    },
    /// Table wavelengths not strictly increasing.
    #[error(
        "{field}[{index}].wavelength_m = {} must be greater than the previous point's {} (wavelengths strictly increasing)",
        fmt_num(*value_m),
        fmt_num(*previous_m)
    )]
    NotIncreasing {
        /// The table field.
        field: String,
        /// Index of the offending point (0-based).
        index: usize,
        /// The previous point's wavelength \[m\].
        previous_m: f64,
        /// The offending wavelength \[m\].
        value_m: f64,
    },
    /// The caller's reader could not provide a referenced CSV file.
    #[error("cannot read responsivity_csv `{path}`: {detail}")]
    ReadFailed {
        /// The path as written in the TOML.
        path: String,
        /// The reader's message.
        detail: String,
    },
    /// `DetectorSpec::builtin` with a name that is not built in.
    #[error("unknown detector `{name}`: known detectors are {}", known.join(", "))]
    UnknownDetector {
        /// The name asked for.
        name: String,
        /// The built-in names.
        known: Vec<String>,
    },
}

impl PhysicsError {
    /// Shorthand for [`PhysicsError::OutOfRange`].
    pub(crate) fn out_of_range(
        field: impl Into<String>,
        value: f64,
        allowed: impl Into<String>,
    ) -> Self {
        PhysicsError::OutOfRange {
            field: field.into(),
            value,
            allowed: allowed.into(),
        }
    }
}

/// Plain decimals for everyday magnitudes, exponent form for the tiny and huge SI values
/// (3e-7 m reads better than 0.0000003).
pub(crate) fn fmt_num(v: f64) -> String {
    let a = v.abs();
    if v == 0.0 || !v.is_finite() || (1e-3..1e6).contains(&a) {
        format!("{v}")
    } else {
        format!("{v:e}")
    }
}
