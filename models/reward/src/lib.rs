//! The reward models of step 4 of *Learning Safe Agent Behaviour from Human Preferences and
//! Justifications via World Models*: the preference ensemble (a Bradley–Terry model on soft
//! labels μ, [`pref`]) that DROP, DROPe and DROPJ train, and the sparse-label classifier
//! ([`sparse`]) of DROS and ReQueST, with their training loops, the in-process API that MPC
//! and ReQueST embed (rewards of a batch of rows, each member's rewards, gradients with respect
//! to the rows), label sets and label files, and versioned checkpoints ([`checkpoint`]).
//!
//! This is what a consumer of a trained reward links. The `dropj-reward` app
//! (`services/reward-trainer/`) adds the command line, online training from the bus, the
//! learning curves and the sheet.
//!
//! The networks are small MLPs whose forward and backward passes are written out in [`mlp`]
//! on the workspace's `gemm` products (the reward app's README, `services/reward-trainer/`,
//! says why not burn). This crate knows nothing of the bus, a command line or a world model.

pub mod checkpoint;
pub mod labels;
pub mod labels_file;
pub mod mlp;
pub mod pref;
pub mod sparse;

pub use labels::{PrefLabels, SparseLabels};
pub use pref::{
    AnswerCheck, PrefAccuracy, PrefEnsemble, PrefTrainConfig, PrefTrainState, Standardizer,
};
pub use sparse::{SparseClassifier, SparseTrainConfig, SparseTrainState};

/// Per-step input width for Car Racing: `[z (32) | c (256) | h (256) | a (3)]`.
pub const CR_INPUT: usize = 547;
/// Per-step input width for Obstacle Car Racing: `[z (64) | c (1024) | h (1024) | a (3)]`.
pub const OCR_INPUT: usize = 2115;

/// Why a request or a label set was refused. Every message is one line meant for people.
#[derive(Debug, Clone, thiserror::Error, PartialEq)]
pub enum RewardError {
    /// Rows of another width than the model's input.
    #[error("{what}: {got} values are not whole rows of the model's input size {expected}")]
    RowSize {
        /// What was fed (e.g. `rows`, `label 3 segment a`).
        what: String,
        /// The input width.
        expected: usize,
        /// The number of values given.
        got: usize,
    },
    /// A segment of another length than the label set's.
    #[error("{what}: {got} steps, but this label set's segments have {expected}")]
    SegmentLength {
        /// Which segment.
        what: String,
        /// The label set's segment length.
        expected: usize,
        /// The segment's.
        got: usize,
    },
    /// μ is not a probability.
    #[error("label {index}: μ = {value} is not a probability in [0, 1]")]
    Mu {
        /// The label's index.
        index: usize,
        /// Its μ.
        value: f32,
    },
    /// A sparse label that is none of the classes −1, 0, +10.
    #[error("label {index}: reward {value} is none of the classes -1, 0, +10")]
    Class {
        /// The label's index.
        index: usize,
        /// The reward given.
        value: f32,
    },
    /// A row holding NaN or ±∞.
    #[error("{what}: value {index} is {value}, not a finite number")]
    NonFinite {
        /// What was fed.
        what: String,
        /// The flat index of the first bad value.
        index: usize,
        /// The value.
        value: f32,
    },
    /// Nothing to train on.
    #[error("the label set is empty: nothing to train on")]
    Empty,
    /// A configuration that cannot be trained (zero batch, zero epochs, …).
    #[error("bad training configuration: {0}")]
    Config(String),
}

/// Refuses rows whose length is not a multiple of `dim` (or is zero) or that hold a
/// non-finite value; returns the row count.
pub fn check_rows(what: &str, rows: &[f32], dim: usize) -> Result<usize, RewardError> {
    if rows.is_empty() || !rows.len().is_multiple_of(dim) {
        return Err(RewardError::RowSize {
            what: what.into(),
            expected: dim,
            got: rows.len(),
        });
    }
    if let Some((index, &value)) = rows.iter().enumerate().find(|(_, v)| !v.is_finite()) {
        return Err(RewardError::NonFinite {
            what: what.into(),
            index,
            value,
        });
    }
    Ok(rows.len() / dim)
}

/// σ(x) = 1 / (1 + e^{−x}), computed without overflow.
pub fn sigmoid(x: f64) -> f64 {
    if x >= 0.0 {
        1.0 / (1.0 + (-x).exp())
    } else {
        let e = x.exp();
        e / (1.0 + e)
    }
}

/// PyTorch's `BCEWithLogits(x, μ)` for one pair: `max(x, 0) − x·μ + ln(1 + e^{−|x|})`.
pub fn bce_with_logits(x: f64, mu: f64) -> f64 {
    x.max(0.0) - x * mu + (-x.abs()).exp().ln_1p()
}
