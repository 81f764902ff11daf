//! The binary's two failure classes, which map to exit codes 2 and 1.

/// Why a command failed.
#[derive(Debug)]
pub enum CliError {
    /// Bad usage or input (exit 2): a one-line reason naming the field or file.
    Input(String),
    /// Something failed while doing valid work (exit 1).
    Runtime(anyhow::Error),
}

impl From<anyhow::Error> for CliError {
    fn from(error: anyhow::Error) -> Self {
        Self::Runtime(error)
    }
}

/// Shorthand for an input error.
pub fn input(message: impl std::fmt::Display) -> CliError {
    CliError::Input(message.to_string())
}

impl From<onepix_acquire::files::FileError> for CliError {
    fn from(error: onepix_acquire::files::FileError) -> Self {
        Self::Runtime(error.into())
    }
}
