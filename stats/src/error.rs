//! The one error type of the statistics: what was wrong with the samples, in words a caller can
//! print as is.

/// Why a test or summary could not be computed.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum StatsError {
    /// A sample (or group) has no values.
    #[error("{what} is empty")]
    Empty { what: String },
    /// A value is NaN or infinite.
    #[error("{what} holds a value that is not finite ({value})")]
    NotFinite { what: String, value: f64 },
    /// Too few values or groups for the test.
    #[error("{what}: need at least {need}, got {got}")]
    TooFew {
        what: String,
        need: usize,
        got: usize,
    },
    /// Paired samples of different lengths.
    #[error("{what}: lengths differ ({a} and {b})")]
    LengthMismatch { what: String, a: usize, b: usize },
    /// Every value is the same, so the statistic is undefined (scipy refuses or returns NaN).
    #[error("{what}: all values are identical, the statistic is undefined")]
    AllIdentical { what: String },
    /// Report use: a metric, method or value that does not fit the table.
    #[error("{0}")]
    Report(String),
    /// Writing a report file failed.
    #[error("cannot write {path}: {message}")]
    Io { path: String, message: String },
}

/// Checks that `x` is non-empty and finite; `what` names it in the error.
pub(crate) fn check_sample(what: &str, x: &[f64]) -> Result<(), StatsError> {
    if x.is_empty() {
        return Err(StatsError::Empty {
            what: what.to_string(),
        });
    }
    if let Some(&value) = x.iter().find(|v| !v.is_finite()) {
        return Err(StatsError::NotFinite {
            what: what.to_string(),
            value,
        });
    }
    Ok(())
}
