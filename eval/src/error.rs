//! Why an evaluation stopped or refused: one line meant for people.

use std::path::PathBuf;

/// Errors of an evaluation.
#[derive(Debug, thiserror::Error)]
pub enum EvalError {
    /// The seeds argument does not parse.
    #[error("seeds `{0}`: write a range `0..9` (both ends included), `0..=9`, or a list `0,3,7`")]
    Seeds(String),
    /// An unknown method name.
    #[error("unknown method `{0}` (mpc, oracle, pixel-rule, constant, random, driver)")]
    Method(String),
    /// The environment (simulator) failed or stopped answering.
    #[error("simulator: {0}")]
    Env(String),
    /// Recording failed.
    #[error("recording: {0}")]
    Dataset(#[from] dropj_dataset::DatasetError),
    /// A recording holds something unexpected.
    #[error("{path}: {reason}")]
    Recording {
        /// The file.
        path: PathBuf,
        /// What is wrong.
        reason: String,
    },
}
