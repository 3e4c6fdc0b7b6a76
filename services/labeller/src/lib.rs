//! The synthetic labeller: answers the feedback broker's queries as a person would, from the
//! decoded clip frames and the shown actions only (never simulator state), with the noise
//! models of B-Pref and the paper's robustness settings.
//!
//! `api.rs` is the broker's HTTP contract (queries, answers of every protocol); `judge.rs` reads
//! a clip (what lies under the car, progress from image motion) on `dropj-vision`; `answer.rs`
//! turns what was seen into each protocol's answer and applies the noise; `client.rs` is the
//! HTTP loop of `dropj-labeller run`; `measure.rs` measures the safety judgement on VAE
//! reconstructions of real recordings against the simulator's off-road flags. Nothing here
//! opens the bus.

pub mod answer;
pub mod api;
pub mod client;
pub mod judge;
pub mod measure;

/// Errors of the labeller.
#[derive(Debug, thiserror::Error)]
pub enum LabellerError {
    /// The broker could not be reached or answered outside the contract.
    #[error("broker {url}: {why}")]
    Broker {
        /// The request's URL.
        url: String,
        /// What went wrong.
        why: String,
    },
    /// A world-model checkpoint could not be loaded.
    #[error("checkpoint {0}")]
    Checkpoint(String),
    /// The model failed on a frame.
    #[error("world model: {0}")]
    Model(String),
    /// Recordings could not be read or hold too little.
    #[error("recordings: {0}")]
    Recordings(String),
    /// A file could not be written.
    #[error("{0}")]
    Io(String),
}
